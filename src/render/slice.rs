//! Slice stage. Consumes the plan and, per resampled slice m, a source of its fields; produces the
//! placement of the slice in the intermediate image and the real fields on its padded grid for
//! `render::composite`. Sources: [`FourierSource`] (zero padding, fractional shear as a phase ramp,
//! ∂I and ∂J by the derivative theorem, inverse 2D: `spectral::slice2d`; or, when the plan chose
//! it, the chirp-z evaluation of only the visible window: `spectral::window2d`), [`AnalyticSource`] (the
//! exact function at the same sample positions: the ground truth) and the spatial-kernel baselines in
//! `render::spatial`.

use crate::plan::{RenderPlan, SliceEval};
use crate::render::slicestore::SliceStore;
use crate::spectral::slice2d::{SliceFields as Wanted, SliceOut, SlicePlan, SliceSpec};
use crate::spectral::window2d::{WindowPlan, WindowSpec};
use crate::synth::Field;
use crate::{Result, C32};
use std::ops::Range;

/// Where slice m's padded grid sits: slice pixel (mf, ms) holds the volume at stored
/// (i, j) = ((mf − a_i)/ζ_i, (ms − a_j)/ζ_j), k = k_m, and lands on intermediate pixel (mf + off_i, ms + off_j).
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    pub m: usize,
    pub k: f64,
    pub a: [f64; 2],
    pub off: [i64; 2],
    /// Slice columns / rows whose positions lie inside the original extent (and inside the image).
    pub cols: Range<usize>,
    pub rows: Range<usize>,
}

/// Slice m's placement on the 4EF path's zoomed grid (an empty placement on the exact path).
pub fn placement(plan: &RenderPlan, m: usize) -> Placement {
    let g = plan.geom();
    let k = plan.slice_k(m);
    let (Some(zg), Some(lay)) = (plan.zoomed(), plan.warp_layout()) else {
        return Placement { m, k, a: [0.0; 2], off: [0; 2], cols: 0..0, rows: 0..0 };
    };
    let c = plan.fac().slice_offset(g, k);
    let mut a = [0.0; 2];
    let mut off = [0i64; 2];
    let mut ranges = [0..0, 0..0];
    let sizes = zg.m;
    let inter = lay.size;
    for t in 0..2 {
        let ax = plan.perm()[t];
        let z = zg.zeta[t];
        let big_a = z * c[t];
        let sd = big_a.floor();
        a[t] = big_a - sd;
        off[t] = sd as i64 - lay.origin[t];
        let b = g.border[ax] as f64;
        let lo = (z * b + a[t] - 1e-9).ceil().max(0.0);
        let hi = (z * (b + g.dims_orig[ax] as f64 - 1.0) + a[t] + 1e-9).floor();
        // keep inside the slice grid and inside the intermediate image
        let lo = lo.max(-(off[t] as f64)) as i64;
        let hi = (hi.min(sizes[t] as f64 - 1.0).min(inter[t] as f64 - 1.0 - off[t] as f64)) as i64;
        ranges[t] = if hi >= lo { lo as usize..(hi + 1) as usize } else { 0..0 };
    }
    let [cols, rows] = ranges;
    Placement { m, k, a, off, cols, rows }
}

/// Produces the fields of a slice: density and (when wanted) ∂I, ∂J, ∂K per stored sample, in the
/// layout `out.stride` / `out.col0` declare (covering at least the columns `p.cols`), densities
/// without the mean.
pub trait SliceSource: Sync {
    /// Per-thread scratch, allocated once.
    fn scratch(&self) -> Vec<C32>;
    /// `mask` (one entry per row of `rows`): only rows marked true are needed; the others may be left
    /// unspecified.
    fn fields(
        &self,
        p: &Placement,
        rows: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
        scratch: &mut Vec<C32>,
    ) -> Result<()>;
}

/// The Fourier slice evaluation of the plan: zero padding of the whole slice, or chirp-z on the window.
enum Transform {
    Pad(Box<SlicePlan>),
    Window(Box<WindowPlan>),
}

pub struct FourierSource<'a> {
    store: &'a SliceStore,
    transform: Transform,
    scale: f32,
    gradient: bool,
}

impl<'a> FourierSource<'a> {
    pub fn new(rp: &RenderPlan, store: &'a SliceStore) -> Result<Self> {
        let g = rp.comp().need_gradient;
        let fields = Wanted { d: true, d_fast: g, d_slow: g, e: g };
        let zg = rp.zoomed().ok_or_else(|| crate::Error::usage("the zoomed-grid slice source needs --warp 4ef"))?;
        let (n_i, n_j) = (rp.samples().n_i(), rp.samples().n_j());
        let transform = match zg.eval {
            SliceEval::ChirpZ => {
                let spec = WindowSpec {
                    n_fast: n_i,
                    n_slow: n_j,
                    zeta_fast: zg.zeta[0],
                    zeta_slow: zg.zeta[1],
                    max_cols: zg.window[0].max(1),
                    max_rows: zg.window[1].max(1),
                };
                Transform::Window(Box::new(WindowPlan::new(spec, fields)?))
            }
            _ => {
                let spec = SliceSpec { n_fast: n_i, n_slow: n_j, m_fast: zg.m[0], m_slow: zg.m[1] };
                Transform::Pad(Box::new(SlicePlan::new(spec, fields)?))
            }
        };
        let n = rp.geom().dims;
        Ok(FourierSource {
            store,
            transform,
            scale: (1.0 / (n[0] as f64 * n[1] as f64 * n[2] as f64)) as f32,
            gradient: g,
        })
    }
}

impl FourierSource<'_> {
    fn transform_len(&self) -> usize {
        match &self.transform {
            Transform::Pad(p) => p.scratch_len(),
            Transform::Window(w) => w.scratch_len(),
        }
    }
}

impl SliceSource for FourierSource<'_> {
    fn scratch(&self) -> Vec<C32> {
        // [transform scratch | the slice's spectra when read from the scratch file]
        vec![C32::new(0.0, 0.0); self.transform_len() + self.store.buffer_len()]
    }
    fn fields(
        &self,
        p: &Placement,
        rows: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
        scratch: &mut Vec<C32>,
    ) -> Result<()> {
        let at = self.transform_len().min(scratch.len());
        let (scratch, buf) = scratch.split_at_mut(at);
        let spec = self.store.slice_in(p.m, buf)?;
        let (n, v) = (self.store.slice_elems(), self.store.vol_stride());
        let (d, e) = if self.gradient { (&spec[..n], Some(&spec[v..v + n])) } else { (&spec[..n], None) };
        match &self.transform {
            Transform::Pad(sp) => sp.execute_masked(d, e, p.a[0], p.a[1], rows, mask, self.scale, out, scratch),
            Transform::Window(wp) => {
                wp.execute(d, e, p.a[0], p.a[1], rows, p.cols.clone(), mask, self.scale, out, scratch)
            }
        }
    }
}

/// Sets `out` to the windowed layout `[rows][cols]` and zeroes it: the density always, the three
/// derivative fields when `gradient` (the others are left empty, as `SlicePlan::execute` leaves
/// fields it was not asked for).
pub(crate) fn reset_fields(out: &mut SliceOut, rows: usize, cols: Range<usize>, gradient: bool) {
    out.stride = cols.len();
    out.col0 = cols.start;
    let len = rows * cols.len();
    for (v, wanted) in
        [(&mut out.d, true), (&mut out.d_fast, gradient), (&mut out.d_slow, gradient), (&mut out.e, gradient)]
    {
        v.clear();
        if wanted {
            v.resize(len, 0.0);
        }
    }
}

/// The exact function and its exact gradient at every sample position (`--analytic`).
pub struct AnalyticSource<'a> {
    pub field: &'a dyn Field,
    pub plan: &'a RenderPlan,
    /// Subtracted from the values, as fv-prep subtracts the mean (the compositor adds it back).
    pub mean: f64,
}

impl SliceSource for AnalyticSource<'_> {
    fn scratch(&self) -> Vec<C32> {
        Vec::new()
    }
    fn fields(
        &self,
        p: &Placement,
        rows: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
        _scratch: &mut Vec<C32>,
    ) -> Result<()> {
        let rp = self.plan;
        let g = rp.geom();
        let w = p.cols.len();
        let grad = rp.comp().need_gradient;
        let zeta = rp.zoomed().map_or([1.0; 2], |z| z.zeta);
        reset_fields(out, rows.len(), p.cols.clone(), grad);
        let perm = rp.perm();
        let kk = p.k - g.border[perm[2]] as f64;
        for (r, ms) in rows.clone().enumerate() {
            if !mask.map_or(true, |m| m[r]) {
                continue;
            }
            let j = (ms as f64 - p.a[1]) / zeta[1] - g.border[perm[1]] as f64;
            for mf in p.cols.clone() {
                let i = (mf as f64 - p.a[0]) / zeta[0] - g.border[perm[0]] as f64;
                let mut idx = [0.0; 3];
                idx[perm[0]] = i;
                idx[perm[1]] = j;
                idx[perm[2]] = kk;
                let o = r * w + (mf - p.cols.start);
                out.d[o] = (self.field.value(idx) - self.mean) as f32;
                if grad {
                    let gr = self.field.gradient(idx);
                    out.d_fast[o] = gr[perm[0]] as f32;
                    out.d_slow[o] = gr[perm[1]] as f32;
                    out.e[o] = gr[perm[2]] as f32;
                }
            }
        }
        Ok(())
    }
}
