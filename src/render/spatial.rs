//! The spatial-domain baselines (`--resample linear|catmull-rom|bspline|cubic-4ef`): the same pipeline,
//! but the K-resampling, the shear and the zoom are done with a spatial kernel and its analytic
//! derivative (NUMERICS §2, samples outside the volume are the zero border). Consumes the `.fvs`
//! file: the stored volume is first recovered exactly (an inverse transform along K with no resampling,
//! then a native-size inverse 2D per slice, computed on demand and cached for the few slices a kernel
//! touches); produces the same per-slice fields as the Fourier source, on the same sample positions.

use crate::plan::RenderPlan;
use crate::render::slice::{reset_fields, Placement, SliceSource};
use crate::render::slicestore::SliceStore;
use crate::resample::Kernel;
use crate::spectral::slice2d::{SliceFields as Wanted, SliceOut, SlicePlan, SliceSpec};
use crate::store::Fvs;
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
    pub fn new(
        fvs: &Fvs,
        plan: &'a RenderPlan,
        kernel: Kernel,
        scratch: &std::path::Path,
        pb: &indicatif::ProgressBar,
    ) -> Result<Self> {
        // The identity K "resampling": every stored slice, density only.
        let mut native = plan.clone();
        native.k_pad = plan.n_k;
        native.slice_first = 0;
        native.slice_end = plan.n_k;
        native.need_gradient = false;
        let bytes = (plan.h_i * plan.n_j * plan.n_k * 8) as u64;
        native.memory.slices_in_ram = bytes.saturating_mul(2) <= plan.mem;
        let store = crate::render::kpencil::run(fvs, &native, scratch, pb)?;
        let spec = SliceSpec { n_fast: plan.n_i, n_slow: plan.n_j, m_fast: plan.n_i, m_slow: plan.n_j };
        let n = plan.geom.dims;
        Ok(SpatialSource {
            plan,
            kernel,
            store,
            native: SlicePlan::new(spec, Wanted { d: true, d_fast: false, d_slow: false, e: false })?,
            scale: (1.0 / (n[0] as f64 * n[1] as f64 * n[2] as f64)) as f32,
            cache: Mutex::new(HashMap::new()),
            cache_cap: 4 * kernel.support() + 2 * plan.memory.batch + 4,
        })
    }

    /// The spatial stored slice at K index n (zero outside [0, N_K)).
    fn spatial(&self, n: i64, scratch: &mut Vec<C32>) -> Result<Option<Arc<Vec<f32>>>> {
        if n < 0 || n >= self.plan.n_k as i64 {
            return Ok(None);
        }
        let n = n as usize;
        if let Some(s) = self.cache.lock().expect("cache lock").get(&n) {
            return Ok(Some(s.clone()));
        }
        let mut buf = Vec::new();
        let spec = self.store.slice(n, &mut buf)?;
        let mut out = SliceOut::default();
        self.native.execute(spec, None, 0.0, 0.0, 0..self.plan.n_j, self.scale, &mut out, scratch)?;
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
        let (ni, nj) = (rp.n_i, rp.n_j);
        let s2 = 2 * self.kernel.support();
        let grad = rp.need_gradient;
        // 1. Along K: the slab at k_m, and its K derivative.
        let mut wk = vec![0.0f32; s2];
        let mut dwk = vec![0.0f32; s2];
        let k0 = self.kernel.weights(p.k, &mut wk, Some(&mut dwk));
        let mut slab = vec![0.0f32; ni * nj];
        let mut slab_k = if grad { vec![0.0f32; ni * nj] } else { Vec::new() };
        for t in 0..s2 {
            if let Some(s) = self.spatial(k0 + t as i64, scratch)? {
                let (w, dw) = (wk[t], dwk[t]);
                for (o, v) in slab.iter_mut().zip(s.iter()) {
                    *o += w * v;
                }
                if grad {
                    for (o, v) in slab_k.iter_mut().zip(s.iter()) {
                        *o += dw * v;
                    }
                }
            }
        }
        // 2. Per column: the I taps (same for every row).
        let cols = p.cols.clone();
        let w = cols.len();
        let mut ci0 = vec![0i64; cols.len()];
        let mut cwi = vec![0.0f32; cols.len() * s2];
        let mut cdwi = vec![0.0f32; cols.len() * s2];
        for (c, mf) in cols.clone().enumerate() {
            let i = (mf as f64 - p.a[0]) / rp.zeta[0];
            ci0[c] = self.kernel.weights(i, &mut cwi[c * s2..(c + 1) * s2], Some(&mut cdwi[c * s2..(c + 1) * s2]));
        }
        reset_fields(out, rows.len(), cols.clone(), grad);
        let mut wj = vec![0.0f32; s2];
        let mut dwj = vec![0.0f32; s2];
        for (r, ms) in rows.enumerate() {
            if !mask.map_or(true, |m| m[r]) {
                continue;
            }
            let j = (ms as f64 - p.a[1]) / rp.zeta[1];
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
