//! Slice sources at a level of detail (#12, recipe `plan::lod`). The K stage (`render::lodk`) leaves
//! coarse slices: the kept terms on an M_I × M_J grid over the same period as the stored N_I × N_J
//! slice. Everything outside the sources works in stored units, so these wrap the Fourier sources:
//! a stored coordinate t becomes the coarse t·M/N before the evaluation, and the derivatives the
//! evaluation returns per coarse sample become per stored sample (× M/N). Values need no change
//! (the coarse spectrum keeps the stored scale). Consumes the plan and the slice store; produces
//! what `render::pixels` (exact image) and `render::slicestage` (4EF path) consume.

use crate::plan::RenderPlan;
use crate::render::pixels::{FourierPoints, PointGrid, PointSource, Sample};
use crate::render::slice::{FourierSource, Placement, SliceSource};
use crate::render::slicestore::SliceStore;
use crate::spectral::slice2d::SliceOut;
use crate::{Error, Result, C32};
use std::ops::Range;

/// M/N of the plan's I and J axes.
fn ratios(plan: &RenderPlan) -> Result<[f64; 2]> {
    let lod = plan.lod().ok_or_else(|| Error::usage("the level-of-detail sources need a plan with a level"))?;
    let perm = plan.perm();
    Ok([lod.ratio(perm[0]), lod.ratio(perm[1])])
}

/// The exact image's Fourier point source on coarse slices.
pub struct LodPoints<'a> {
    inner: FourierPoints<'a>,
    r: [f64; 2],
    rf: [f32; 2],
}

impl<'a> LodPoints<'a> {
    pub fn new(plan: &RenderPlan, store: &'a SliceStore) -> Result<Self> {
        let r = ratios(plan)?;
        Ok(LodPoints { inner: FourierPoints::new(plan, store)?, r, rf: r.map(|v| v as f32) })
    }
}

impl PointSource for LodPoints<'_> {
    type Grid = PointGrid;

    fn scratch(&self) -> Vec<C32> {
        self.inner.scratch()
    }

    fn prepare(
        &self,
        m: usize,
        k: f64,
        j_ranges: &[[f64; 2]],
        grid: &mut PointGrid,
        scratch: &mut Vec<C32>,
    ) -> Result<()> {
        let coarse: Vec<[f64; 2]> = j_ranges.iter().map(|r| [r[0] * self.r[1], r[1] * self.r[1]]).collect();
        self.inner.prepare(m, k, &coarse, grid, scratch)
    }

    #[inline]
    fn sample(&self, grid: &PointGrid, i: f64, j: f64, grad: bool) -> Sample {
        let mut s = self.inner.sample(grid, i * self.r[0], j * self.r[1], grad);
        s.g[0] *= self.rf[0];
        s.g[1] *= self.rf[1];
        s
    }
}

/// The 4EF path's Fourier slice source on coarse slices (zero padding of the coarse slice to the
/// zoomed grid: pixel m_f holds stored i = (m_f − a)/ζ with ζ = m/N, i.e. coarse (m_f − a)·M/m).
pub struct LodSlices<'a> {
    inner: FourierSource<'a>,
    rf: [f32; 2],
}

impl<'a> LodSlices<'a> {
    pub fn new(plan: &RenderPlan, store: &'a SliceStore) -> Result<Self> {
        let r = ratios(plan)?;
        Ok(LodSlices { inner: FourierSource::new(plan, store)?, rf: r.map(|v| v as f32) })
    }
}

impl SliceSource for LodSlices<'_> {
    fn scratch(&self) -> Vec<C32> {
        self.inner.scratch()
    }

    fn fields(
        &self,
        p: &Placement,
        rows: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
        scratch: &mut Vec<C32>,
    ) -> Result<()> {
        self.inner.fields(p, rows, mask, out, scratch)?;
        for v in &mut out.d_fast {
            *v *= self.rf[0];
        }
        for v in &mut out.d_slow {
            *v *= self.rf[1];
        }
        Ok(())
    }
}
