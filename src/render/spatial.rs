//! The spatial-domain baselines (`--resample linear|catmull-rom|bspline|cubic-4ef`): the same pipeline,
//! but the K-resampling, the shear and the zoom are done with a spatial kernel and its analytic
//! derivative (NUMERICS §2, samples outside the volume are the zero border). Consumes the `.fvs`
//! file: the stored volume is first recovered exactly (an inverse transform along K with no resampling,
//! then a native-size inverse 2D per slice, computed on demand and cached for the few slices a kernel
//! touches); produces the same per-slice fields as the Fourier source, on the same sample positions:
//! on the zoomed grid of the 4EF path ([`SliceSource`]) or at each pixel's ray crossing of the
//! exact image ([`PointSource`]: the slab at k, then the kernel's taps around each (i, j)).

use crate::plan::RenderPlan;
use crate::render::pixels::{PointSource, Sample};
use crate::render::slice::{reset_fields, Placement, SliceSource};
use crate::render::slicestore::SliceStore;
use crate::resample::Kernel;
use crate::spectral::slice2d::{SliceFields as Wanted, SliceOut, SlicePlan, SliceSpec};
use crate::{Result, C32};
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, Mutex};

pub struct SpatialSource<'a> {
    plan: &'a RenderPlan,
    kernel: Kernel,
    store: SliceStore,
    native: SlicePlan,
    scale: f32,
    /// Spatial slices (stored K index → [J][I] values minus the mean), a small cache.
    cache: Mutex<HashMap<usize, Arc<Vec<f32>>>>,
    cache_cap: usize,
}

impl<'a> SpatialSource<'a> {
    /// `store`: the plan's K stage for a spatial kernel, the identity (every stored slice, density
    /// only), as `render::kpencil::run` (or a distributed K stage) computed it.
    pub fn new(plan: &'a RenderPlan, kernel: Kernel, store: SliceStore) -> Result<Self> {
        let k = plan.k_stage();
        let spec = SliceSpec { n_fast: k.n_i(), n_slow: k.n_j(), m_fast: k.n_i(), m_slow: k.n_j() };
        let n = plan.geom().dims;
        Ok(SpatialSource {
            plan,
            kernel,
            store,
            native: SlicePlan::new(spec, Wanted { d: true, d_fast: false, d_slow: false, e: false })?,
            scale: (1.0 / (n[0] as f64 * n[1] as f64 * n[2] as f64)) as f32,
            cache: Mutex::new(HashMap::new()),
            cache_cap: 4 * kernel.support() + 2 * plan.memory().in_flight + 4,
        })
    }

    /// The spatial stored slice at K index n (zero outside [0, N_K)).
    fn spatial(&self, n: i64, scratch: &mut Vec<C32>) -> Result<Option<Arc<Vec<f32>>>> {
        if n < 0 || n >= self.plan.k_stage().n_k() as i64 {
            return Ok(None);
        }
        let n = n as usize;
        if let Some(s) = self.cache.lock().expect("cache lock").get(&n) {
            return Ok(Some(s.clone()));
        }
        let mut buf = Vec::new();
        let spec = self.store.slice(n, &mut buf)?;
        let spec = &spec[..self.store.slice_elems()];
        let mut out = SliceOut::default();
        self.native.execute(spec, None, 0.0, 0.0, 0..self.plan.k_stage().n_j(), self.scale, &mut out, scratch)?;
        let s = Arc::new(out.d);
        let mut c = self.cache.lock().expect("cache lock");
        if c.len() >= self.cache_cap {
            // Slices are visited monotonically in k: drop the one farthest from n.
            if let Some(&far) = c.keys().max_by_key(|&&q| (q as i64 - n as i64).abs()) {
                c.remove(&far);
            }
        }
        c.insert(n, s.clone());
        Ok(Some(s))
    }
}

/// The stored volume interpolated along K at one slice position: values `[J][I]` and ∂K.
#[derive(Default)]
pub struct Slab {
    v: Vec<f32>,
    dk: Vec<f32>,
}

impl SpatialSource<'_> {
    /// The slab at stored K position `k` (and its K derivative when `grad`), by the kernel's taps
    /// along K over the stored slices (zero outside the stored volume).
    fn slab(&self, k: f64, grad: bool, out: &mut Slab, scratch: &mut Vec<C32>) -> Result<()> {
        let ks = self.plan.k_stage();
        let len = ks.n_i() * ks.n_j();
        let s2 = 2 * self.kernel.support();
        let mut wk = [0.0f32; 6];
        let mut dwk = [0.0f32; 6];
        let k0 = self.kernel.weights(k, &mut wk[..s2], Some(&mut dwk[..s2]));
        out.v.clear();
        out.v.resize(len, 0.0);
        out.dk.clear();
        if grad {
            out.dk.resize(len, 0.0);
        }
        for t in 0..s2 {
            if let Some(s) = self.spatial(k0 + t as i64, scratch)? {
                let (w, dw) = (wk[t], dwk[t]);
                for (o, v) in out.v.iter_mut().zip(s.iter()) {
                    *o += w * v;
                }
                if grad {
                    for (o, v) in out.dk.iter_mut().zip(s.iter()) {
                        *o += dw * v;
                    }
                }
            }
        }
        Ok(())
    }
}

impl PointSource for SpatialSource<'_> {
    type Grid = Slab;

    fn scratch(&self) -> Vec<C32> {
        vec![C32::new(0.0, 0.0); self.native.scratch_len()]
    }

    fn prepare(&self, _m: usize, k: f64, _j: &[[f64; 2]], grid: &mut Slab, scratch: &mut Vec<C32>) -> Result<()> {
        self.slab(k, self.plan.comp().need_gradient, grid, scratch)
    }

    /// The kernel's separable taps around (i, j) on the slab (zero outside the stored slice).
    fn sample(&self, slab: &Slab, i: f64, j: f64, grad: bool) -> Sample {
        let ks = self.plan.k_stage();
        let (ni, nj) = (ks.n_i() as i64, ks.n_j() as i64);
        let s2 = 2 * self.kernel.support();
        let (mut wi, mut dwi, mut wj, mut dwj) = ([0.0f32; 6], [0.0f32; 6], [0.0f32; 6], [0.0f32; 6]);
        let i0 = self.kernel.weights(i, &mut wi[..s2], Some(&mut dwi[..s2]));
        let j0 = self.kernel.weights(j, &mut wj[..s2], Some(&mut dwj[..s2]));
        let mut s = Sample::default();
        for b in 0..s2 {
            let jj = j0 + b as i64;
            if jj < 0 || jj >= nj {
                continue;
            }
            let row = jj as usize * ni as usize;
            let (mut hv, mut hd, mut hk) = (0.0f32, 0.0f32, 0.0f32);
            for a in 0..s2 {
                let ii = i0 + a as i64;
                if ii < 0 || ii >= ni {
                    continue;
                }
                let x = slab.v[row + ii as usize];
                hv += wi[a] * x;
                if grad {
                    hd += dwi[a] * x;
                    hk += wi[a] * slab.dk[row + ii as usize];
                }
            }
            s.d += wj[b] * hv;
            if grad {
                s.g[0] += wj[b] * hd;
                s.g[1] += dwj[b] * hv;
                s.g[2] += wj[b] * hk;
            }
        }
        s
    }
}

impl SliceSource for SpatialSource<'_> {
    fn scratch(&self) -> Vec<C32> {
        vec![C32::new(0.0, 0.0); self.native.scratch_len()]
    }

    fn fields(
        &self,
        p: &Placement,
        rows: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
        scratch: &mut Vec<C32>,
    ) -> Result<()> {
        let rp = self.plan;
        let (ni, nj) = (rp.k_stage().n_i(), rp.k_stage().n_j());
        let s2 = 2 * self.kernel.support();
        let grad = rp.comp().need_gradient;
        let zeta = rp.zoomed().map_or([1.0; 2], |z| z.zeta);
        // 1. Along K: the slab at k_m, and its K derivative.
        let mut slab = Slab::default();
        self.slab(p.k, grad, &mut slab, scratch)?;
        let Slab { v: slab, dk: slab_k } = slab;
        // 2. Per column: the I taps (same for every row).
        let cols = p.cols.clone();
        let w = cols.len();
        let mut ci0 = vec![0i64; cols.len()];
        let mut cwi = vec![0.0f32; cols.len() * s2];
        let mut cdwi = vec![0.0f32; cols.len() * s2];
        for (c, mf) in cols.clone().enumerate() {
            let i = (mf as f64 - p.a[0]) / zeta[0];
            ci0[c] = self.kernel.weights(i, &mut cwi[c * s2..(c + 1) * s2], Some(&mut cdwi[c * s2..(c + 1) * s2]));
        }
        reset_fields(out, rows.len(), cols.clone(), grad);
        let mut wj = vec![0.0f32; s2];
        let mut dwj = vec![0.0f32; s2];
        for (r, ms) in rows.enumerate() {
            if !mask.map_or(true, |m| m[r]) {
                continue;
            }
            let j = (ms as f64 - p.a[1]) / zeta[1];
            let j0 = self.kernel.weights(j, &mut wj, Some(&mut dwj));
            for t in 0..s2 {
                let jj = j0 + t as i64;
                if jj < 0 || jj >= nj as i64 {
                    continue;
                }
                let row = &slab[jj as usize * ni..(jj as usize + 1) * ni];
                let row_k = if grad { &slab_k[jj as usize * ni..(jj as usize + 1) * ni] } else { &[][..] };
                for c in 0..cols.len() {
                    let (mut hv, mut hd, mut hk) = (0.0f32, 0.0f32, 0.0f32);
                    for q in 0..s2 {
                        let ii = ci0[c] + q as i64;
                        if ii < 0 || ii >= ni as i64 {
                            continue;
                        }
                        let x = row[ii as usize];
                        hv += cwi[c * s2 + q] * x;
                        if grad {
                            hd += cdwi[c * s2 + q] * x;
                            hk += cwi[c * s2 + q] * row_k[ii as usize];
                        }
                    }
                    let o = r * w + c;
                    out.d[o] += wj[t] * hv;
                    if grad {
                        out.d_fast[o] += wj[t] * hd;
                        out.d_slow[o] += dwj[t] * hv;
                        out.e[o] += wj[t] * hk;
                    }
                }
            }
        }
        Ok(())
    }
}
