//! The slice stage's schedule. Consumes the plan's composited slices (front to back) and a
//! [`SliceWork`] (how one slice is evaluated and composited: on the zoomed grid of the 4EF path,
//! [`GridWork`], or at every pixel's ray, `render::pixels`); produces the accumulator image.
//!
//! Slices go in fixed groups of [`GROUP`](crate::plan::GROUP) consecutive slices. Within a group,
//! up to `in_flight` slices are evaluated at once (the expensive, independent part), then
//! composited in order straight into the accumulators (a [`SliceWork`] may composite the slices
//! evaluated together in one pass, [`SliceWork::composite_wave`]), each pixel front to back until it is
//! finished (DVR: opaque; iso: hit). Which pixels a slice evaluates is decided from the coverage at
//! the start of its group only, and evaluating a pixel that is not needed never changes a value
//! (the compositor skips finished pixels itself), so every pixel sees the same operations in the
//! same order for any thread count: the result is bit-identical.

use crate::plan::RenderPlan;
use crate::render::composite::{Compositor, GridSamples};
use crate::render::coverage::Coverage;
use crate::render::slice::{placement, Placement, SliceSource};
use crate::render::RenderReport;
use crate::spectral::slice2d::SliceOut;
use crate::{interrupt, Result, C32};
use rayon::prelude::*;
use std::ops::Range;
use std::time::Instant;

/// One slice of a wave to composite: its index m, its evaluated buffer and the consecutive
/// previous slices' (m, buffer), most recent first.
pub type WaveSlice<'a, B> = (usize, &'a B, Vec<(usize, &'a B)>);

/// One slice's evaluation and compositing.
pub trait SliceWork: Sync {
    /// What an evaluated slice holds (reused across slices).
    type Buf: Send + Sync + Default;
    /// Per-thread scratch, allocated once.
    fn scratch(&self) -> Vec<C32>;
    /// Evaluates slice m into `buf`, skipping what `cov` (the coverage at the start of the group)
    /// says no pixel needs. Returns false when nothing of the slice is needed.
    fn evaluate(&self, m: usize, cov: &Coverage, buf: &mut Self::Buf, scratch: &mut Vec<C32>) -> Result<bool>;
    /// Previous slices (in traversal order) that `composite` reads: their buffers are kept.
    fn history(&self) -> usize {
        0
    }
    /// Composites an evaluated slice into the accumulators `img` given `done` (finished before
    /// the group; pixels finished since are recognised from `img` itself). `prev` holds the previous slices in
    /// traversal order that were evaluated, most recent first (consecutive only, at most
    /// [`history`](Self::history)). Returns the rows of `img` touched.
    fn composite(
        &self,
        m: usize,
        buf: &Self::Buf,
        prev: &[(usize, &Self::Buf)],
        img: &mut [f32],
        done: &[u8],
    ) -> Range<usize>;
    /// Composites a wave's evaluated slices, in traversal order, each with its previous slices as
    /// [`composite`](Self::composite) takes them: the same result as compositing them one after
    /// the other (which is what this default does). Returns the rows of `img` touched.
    fn composite_wave(&self, wave: &[WaveSlice<'_, Self::Buf>], img: &mut [f32], done: &[u8]) -> Range<usize> {
        let mut touched: Option<Range<usize>> = None;
        for (m, buf, prev) in wave {
            touched = widen(touched, self.composite(*m, buf, prev, img, done));
        }
        touched.unwrap_or(0..0)
    }
    /// After the last slice: completes what composite left pending in the accumulators.
    fn finish(&self, _acc: &mut [f32]) {}
}

/// The smallest range holding `touched` and `rows` (an empty `rows` adds nothing).
fn widen(touched: Option<Range<usize>>, rows: Range<usize>) -> Option<Range<usize>> {
    if rows.is_empty() {
        return touched;
    }
    Some(match touched {
        None => rows,
        Some(t) => t.start.min(rows.start)..t.end.max(rows.end),
    })
}

/// Runs the slice stage: every slice of the plan, front to back, in fixed groups.
pub fn run<W: SliceWork>(
    plan: &RenderPlan,
    work: &W,
    comp: &Compositor,
    mut cov: Coverage,
    skip: &(dyn Fn(usize) -> bool + Sync),
    report: &mut RenderReport,
    quiet: bool,
) -> Result<Vec<f32>> {
    let t = Instant::now();
    let [w, h] = plan.target_size();
    let nch = comp.nch;
    let mut acc = comp.new_image(w, h);
    let k = plan.samples();
    let order: Vec<usize> =
        if plan.comp().k_increasing { (k.first()..k.end()).collect() } else { (k.first()..k.end()).rev().collect() };
    let pb = crate::util::progress(order.len() as u64, "slices", quiet);
    let in_flight = plan.memory().in_flight.max(1);
    let group = plan.comp().group.max(1);
    let keep = work.history();
    // in_flight slots for a wave, and the kept previous slices
    let mut bufs: Vec<W::Buf> = (0..in_flight + keep).map(|_| W::Buf::default()).collect();
    // one scratch per slice of a wave, kept for the whole stage: rayon's `map_init` may call its
    // init once per item, which allocated (and the kernel zeroed) a fresh scratch for every slice
    let mut scratches: Vec<Vec<C32>> = (0..in_flight).map(|_| work.scratch()).collect();
    // previous composited slices (m, slot), most recent first
    let mut prev: Vec<(usize, usize)> = Vec::new();
    for (gi, grp) in order.chunks(group).enumerate() {
        interrupt::check()?;
        if cov.finished() {
            report.stopped_early = true;
            report.slices_skipped += order.len() - gi * group;
            break;
        }
        let mut touched: Option<Range<usize>> = None;
        for wave in grp.chunks(in_flight) {
            let ms: Vec<usize> = wave.iter().copied().filter(|&m| !skip(m)).collect();
            report.slices_skipped += wave.len() - ms.len();
            // free slots: all but the kept previous slices'
            let mut slots: Vec<(usize, &mut W::Buf)> = bufs
                .iter_mut()
                .enumerate()
                .filter(|(s, _)| !prev.iter().any(|&(_, p)| p == *s))
                .take(ms.len())
                .collect();
            let cov_ref = &cov;
            let results: Vec<Result<bool>> = slots
                .par_iter_mut()
                .zip(ms.par_iter())
                .zip(scratches.par_iter_mut())
                .map(|(((_, b), &m), s)| work.evaluate(m, cov_ref, b, s))
                .collect();
            let used: Vec<usize> = slots.iter().map(|(s, _)| *s).collect();
            drop(slots);
            // the wave's slices to composite, each with its consecutive previous slices
            let mut todo: Vec<(usize, usize, Vec<(usize, usize)>)> = Vec::with_capacity(ms.len());
            for ((&m, r), slot) in ms.iter().zip(results).zip(used) {
                if !r? {
                    report.slices_skipped += 1;
                    prev.clear();
                    continue;
                }
                let mut pv: Vec<(usize, usize)> = Vec::with_capacity(prev.len());
                let mut want = m;
                for &(pm, s) in &prev {
                    if pm.abs_diff(want) != 1 {
                        break;
                    }
                    pv.push((pm, s));
                    want = pm;
                }
                todo.push((m, slot, pv));
                report.slices_composited += 1;
                // the new slot is fresh (not a kept one), so `prev` holds distinct slots
                prev.insert(0, (m, slot));
                prev.truncate(keep);
            }
            let wave_bufs: Vec<WaveSlice<'_, W::Buf>> = todo
                .iter()
                .map(|(m, slot, pv)| (*m, &bufs[*slot], pv.iter().map(|&(pm, s)| (pm, &bufs[s])).collect()))
                .collect();
            let rows = work.composite_wave(&wave_bufs, &mut acc, &cov.done);
            touched = widen(touched, rows);
            pb.inc(wave.len() as u64);
        }
        // the group's end: the coverage follows the accumulators
        if let Some(rows) = touched {
            for v in rows.clone() {
                let row = &acc[v * w * nch..(v + 1) * w * nch];
                for (u, px) in row.chunks_exact(nch).enumerate() {
                    if comp.finished(px) {
                        cov.done[v * w + u] = 1;
                    }
                }
            }
            cov.shrink(rows);
        }
    }
    work.finish(&mut acc);
    pb.finish_and_clear();
    report.seconds_slices = t.elapsed().as_secs_f64();
    Ok(acc)
}

/// The 4EF path: each slice on its zoomed grid, placed in the intermediate image at an integer
/// offset (the thesis's shear-warp), by any [`SliceSource`].
pub struct GridWork<'a> {
    pub plan: &'a RenderPlan,
    pub src: &'a dyn SliceSource,
    pub comp: &'a Compositor,
}

/// An evaluated slice of the 4EF path.
#[derive(Default)]
pub struct GridBuf {
    p: Option<Placement>,
    rows: Range<usize>,
    out: SliceOut,
}

impl SliceWork for GridWork<'_> {
    type Buf = GridBuf;

    fn scratch(&self) -> Vec<C32> {
        self.src.scratch()
    }

    fn evaluate(&self, m: usize, cov: &Coverage, buf: &mut GridBuf, scratch: &mut Vec<C32>) -> Result<bool> {
        let p = placement(self.plan, m);
        buf.p = None;
        if p.cols.is_empty() || p.rows.is_empty() {
            return Ok(false);
        }
        // Only rows with an unfinished pixel are evaluated. The evaluated window itself (rows and
        // columns) is the slice's static placement: a chirp-z's values depend on where its window
        // starts, so the window must not follow the coverage.
        let (u0, u1) = ((p.cols.start as i64 + p.off[0]) as usize, (p.cols.end as i64 + p.off[0]) as usize);
        let mask: Vec<bool> =
            p.rows.clone().map(|ms| cov.window((ms as i64 + p.off[1]) as usize, u0, u1).is_some()).collect();
        let Some(first) = mask.iter().position(|&x| x) else { return Ok(false) };
        self.src.fields(&p, p.rows.clone(), Some(&mask), &mut buf.out, scratch)?;
        let _ = first;
        buf.rows = p.rows.clone();
        buf.p = Some(p);
        Ok(true)
    }

    fn composite(
        &self,
        _m: usize,
        buf: &GridBuf,
        _prev: &[(usize, &GridBuf)],
        img: &mut [f32],
        done: &[u8],
    ) -> Range<usize> {
        let Some(p) = &buf.p else { return 0..0 };
        let o = &buf.out;
        let f = GridSamples {
            d: &o.d,
            d_i: &o.d_fast,
            d_j: &o.d_slow,
            d_k: &o.e,
            stride: o.stride,
            col0: o.col0,
            row0: buf.rows.start,
            rows: buf.rows.len(),
            off: p.off,
            cols: p.cols.clone(),
            k: p.k,
        };
        let w = self.plan.target_size()[0];
        self.comp.composite(img, done, w, &f);
        let h = self.plan.target_size()[1] as i64;
        let v0 = (buf.rows.start as i64 + p.off[1]).clamp(0, h) as usize;
        let v1 = (buf.rows.end as i64 + p.off[1]).clamp(0, h) as usize;
        v0..v1
    }
}
