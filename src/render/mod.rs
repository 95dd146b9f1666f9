//! fv-render execution, in pipeline order: `kpencil` (K stage) → `slicestore` → `slice` (sources of
//! per-slice fields: Fourier, spatial kernels, analytic) → `composite` (shade, tf, over) → `warp` →
//! `film` (PNG/EXR). [`render_file`] and [`render_field`] run a [`RenderPlan`] end to end.

pub mod analytic;
pub mod composite;
pub mod coverage;
pub mod film;
pub mod kpencil;
pub mod shade;
pub mod sheet;
pub mod slice;
pub mod slicestore;
pub mod spatial;
pub mod tf;
pub mod warp;

use crate::plan::{RenderPlan, Resampler, WARP_KERNEL};
use crate::spectral::slice2d::SliceOut;
use crate::store::Fvs;
use crate::synth::Field;
use crate::{interrupt, Result, C32};
use composite::{Compositor, SliceFields};
use coverage::Coverage;
use film::Planes;
use rayon::prelude::*;
use slice::{placement, SliceSource};
use std::path::Path;
use std::time::Instant;

/// How the picture looks (everything that is not geometry).
pub struct Appearance {
    pub tf: tf::TransferFunction,
    pub shading: Option<shade::Shading>,
    pub background: [f32; 3],
    /// Surface colour of `--iso` hits (linear RGB).
    pub iso_rgb: [f32; 3],
}

/// What a render did, for `fv-bench` and `-v` output.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RenderReport {
    pub seconds_k_stage: f64,
    pub seconds_slices: f64,
    pub seconds_warp: f64,
    pub slices_composited: usize,
    pub slices_skipped: usize,
    /// Slice rows evaluated, and the rows the composited slices span (the rest were finished).
    pub rows_evaluated: usize,
    pub rows_spanned: usize,
    pub stopped_early: bool,
}

/// Renders a `.fvs` file with the plan's resampler.
pub fn render_file(
    fvs: &Fvs,
    plan: &RenderPlan,
    look: &Appearance,
    scratch: &Path,
    quiet: bool,
) -> Result<(Planes, RenderReport)> {
    let h = fvs.header();
    let mut report = RenderReport::default();
    let pb = crate::util::progress(0, "K stage", quiet);
    let t0 = Instant::now();
    let data_range = h.value_max - h.value_min;
    let lut = look.tf.lut((h.value_min - 0.5 * data_range) as f32, (h.value_max + 0.5 * data_range) as f32, 4096)?;
    let comp = Compositor::new(plan, lut, look.shading, h.mean, data_range, look.iso_rgb, look.tf.unit_step());
    // Skip slices whose neighbourhood the transfer function maps to zero opacity (DVR only: an iso
    // crossing needs both bracketing samples). The margin covers sinc ringing (≤ 14% of a jump).
    let summary = fvs.summary();
    let margin = 0.15 * data_range;
    let skip = |m: usize| -> bool {
        if plan.iso.is_some() {
            return false;
        }
        let k = plan.slice_k(m);
        let ka = plan.k_axis;
        let mut lo = [0usize; 3];
        let mut hi = h.dims;
        lo[ka] = (k.floor() as i64 - 2).max(0) as usize;
        hi[ka] = ((k.floor() as i64 + 4) as usize).min(h.dims[ka]);
        match summary.range_in_box(lo, hi) {
            Some([a, b]) => comp.lut.max_alpha_in((a as f64 - margin) as f32, (b as f64 + margin) as f32) <= 0.0,
            None => false,
        }
    };
    let cov = coverage(plan);
    let inter = match plan.resampler {
        // A picture that shows none of the volume needs no K stage (nothing would be composited).
        _ if cov.finished() => {
            report.slices_skipped = plan.slice_count();
            comp.new_image(plan.inter_w, plan.inter_h)
        }
        Resampler::Fourier => {
            let store = kpencil::run(fvs, plan, scratch, &pb)?;
            report.seconds_k_stage = t0.elapsed().as_secs_f64();
            let src = slice::FourierSource::new(plan, &store)?;
            slice_stage(plan, &src, &comp, cov, &skip, &mut report, quiet)?
        }
        Resampler::Spatial(kernel) => {
            let src = spatial::SpatialSource::new(fvs, plan, kernel, scratch, &pb)?;
            report.seconds_k_stage = t0.elapsed().as_secs_f64();
            slice_stage(plan, &src, &comp, cov, &skip, &mut report, quiet)?
        }
    };
    pb.finish_and_clear();
    let t = Instant::now();
    let img = finish(plan, &comp, inter);
    report.seconds_warp = t.elapsed().as_secs_f64();
    Ok((img, report))
}

/// Renders an exact function (the `--analytic` ground truth) at the plan's sample positions.
pub fn render_field(
    field: &dyn Field,
    plan: &RenderPlan,
    look: &Appearance,
    value_range: [f64; 2],
    quiet: bool,
) -> Result<(Planes, RenderReport)> {
    let mut report = RenderReport::default();
    let data_range = value_range[1] - value_range[0];
    let lut =
        look.tf.lut((value_range[0] - 0.5 * data_range) as f32, (value_range[1] + 0.5 * data_range) as f32, 4096)?;
    let comp = Compositor::new(plan, lut, look.shading, 0.0, data_range, look.iso_rgb, look.tf.unit_step());
    let src = slice::AnalyticSource { field, plan, mean: 0.0 };
    let inter = slice_stage(plan, &src, &comp, coverage(plan), &|_| false, &mut report, quiet)?;
    let t = Instant::now();
    let img = finish(plan, &comp, inter);
    report.seconds_warp = t.elapsed().as_secs_f64();
    Ok((img, report))
}

/// A slice to compute: its placement (columns narrowed to the unfinished ones), the rows to evaluate
/// and which of them are needed.
struct Job {
    p: slice::Placement,
    rows: std::ops::Range<usize>,
    mask: Vec<bool>,
}

/// Narrows slice m to the rows and columns that still have an unfinished pixel; None if none.
fn job_for(plan: &RenderPlan, cov: &Coverage, m: usize) -> Option<Job> {
    let mut p = placement(plan, m);
    if p.cols.is_empty() || p.rows.is_empty() {
        return None;
    }
    let (o0, o1) = (p.off[0], p.off[1]);
    let u0 = (p.cols.start as i64 + o0) as usize;
    let u1 = (p.cols.end as i64 + o0) as usize;
    let mut mask = Vec::with_capacity(p.rows.len());
    let (mut c0, mut c1) = (usize::MAX, 0usize);
    for ms in p.rows.clone() {
        let v = (ms as i64 + o1) as usize;
        match cov.window(v, u0, u1) {
            Some(r) => {
                c0 = c0.min(r.start);
                c1 = c1.max(r.end);
                mask.push(true);
            }
            None => mask.push(false),
        }
    }
    let first = mask.iter().position(|&x| x)?;
    let last = mask.iter().rposition(|&x| x).unwrap_or(first);
    let rows = p.rows.start + first..p.rows.start + last + 1;
    mask.truncate(last + 1);
    mask.drain(..first);
    p.cols = (c0 as i64 - o0) as usize..(c1 as i64 - o0) as usize;
    Some(Job { p, rows, mask })
}

/// The intermediate pixels the warp reads, before any slice is composited.
fn coverage(plan: &RenderPlan) -> Coverage {
    Coverage::new(
        plan.inter_w,
        plan.inter_h,
        plan.intermediate_from_image,
        plan.width,
        plan.height,
        WARP_KERNEL.support(),
    )
}

/// Composites every used slice front to back into a new intermediate image, narrowing each slice by
/// `cov` (the pixels still needed) and updating it.
fn slice_stage(
    plan: &RenderPlan,
    src: &dyn SliceSource,
    comp: &Compositor,
    mut cov: Coverage,
    skip: &(dyn Fn(usize) -> bool + Sync),
    report: &mut RenderReport,
    quiet: bool,
) -> Result<Vec<f32>> {
    let t = Instant::now();
    let (w, h) = (plan.inter_w, plan.inter_h);
    let mut inter = comp.new_image(w, h);
    let order: Vec<usize> = if plan.front_to_back_increasing_k {
        (plan.slice_first..plan.slice_end).collect()
    } else {
        (plan.slice_first..plan.slice_end).rev().collect()
    };
    let pb = crate::util::progress(order.len() as u64, "slices", quiet);
    let batch = plan.memory.batch.max(1);
    // Output buffers reused across batches, one per slice in flight.
    let mut outs: Vec<SliceOut> = (0..batch).map(|_| SliceOut::default()).collect();
    for (ci, chunk) in order.chunks(batch).enumerate() {
        interrupt::check()?;
        if cov.finished() {
            // Early termination (at fixed batch boundaries, so independent of the thread count).
            report.stopped_early = true;
            report.slices_skipped += order.len() - ci * batch;
            break;
        }
        let mut jobs = Vec::with_capacity(chunk.len());
        for &m in chunk {
            match if skip(m) { None } else { job_for(plan, &cov, m) } {
                Some(j) => jobs.push(j),
                None => report.slices_skipped += 1,
            }
        }
        let results: Vec<Result<()>> = jobs
            .par_iter()
            .zip(outs.par_iter_mut())
            .map_init(
                || src.scratch(),
                |s: &mut Vec<C32>, (j, o)| src.fields(&j.p, j.rows.clone(), Some(&j.mask), o, s),
            )
            .collect();
        for ((j, o), r) in jobs.iter().zip(&outs).zip(results) {
            r?;
            let f = SliceFields {
                d: &o.d,
                gi: &o.d_fast,
                gj: &o.d_slow,
                gk: &o.e,
                stride: o.stride,
                col0: o.col0,
                row0: j.rows.start,
                rows: j.rows.len(),
                off: j.p.off,
                cols: j.p.cols.clone(),
                k: j.p.k,
            };
            comp.composite(&mut inter, &mut cov.done, w, &f);
            let v0 = (j.rows.start as i64 + j.p.off[1]) as usize;
            cov.shrink(v0..v0 + j.rows.len());
            report.slices_composited += 1;
            report.rows_evaluated += j.mask.iter().filter(|&&x| x).count();
            report.rows_spanned += j.p.rows.len();
        }
        pb.inc(chunk.len() as u64);
    }
    pb.finish_and_clear();
    report.seconds_slices = t.elapsed().as_secs_f64();
    Ok(inter)
}

/// Turns the intermediate accumulators into output channels and warps them to the final image.
fn finish(plan: &RenderPlan, comp: &Compositor, inter: Vec<f32>) -> Planes {
    let (w, h) = (plan.inter_w, plan.inter_h);
    let nch = comp.nch;
    let mut names: Vec<String> = ["R", "G", "B", "A"].iter().map(|s| s.to_string()).collect();
    if plan.aov_normal {
        names.extend(["N.X", "N.Y", "N.Z"].iter().map(|s| s.to_string()));
    }
    if plan.aov_depth {
        names.push("Z".into());
    }
    let mut ch: Vec<Vec<f32>> = vec![vec![0.0; w * h]; names.len()];
    for (p, px) in inter.chunks_exact(nch).enumerate() {
        for c in 0..4 {
            ch[c][p] = px[c];
        }
        let a = px[3];
        let mut o = 4;
        if plan.aov_normal {
            let n = glam::Vec3::from_slice(&px[comp.ch_normal..comp.ch_normal + 3]);
            let n = if n.length() > 0.0 { n.normalize() } else { glam::Vec3::ZERO };
            ch[o][p] = n.x;
            ch[o + 1][p] = n.y;
            ch[o + 2][p] = n.z;
            o += 3;
        }
        if plan.aov_depth {
            let z = px[comp.ch_depth];
            ch[o][p] = if plan.iso.is_some() {
                z
            } else if a > 0.0 {
                z / a
            } else {
                0.0
            };
        }
    }
    let src = Planes { w, h, names, ch };
    let mut img = warp::warp(&src, plan.intermediate_from_image, plan.width, plan.height, WARP_KERNEL);
    if plan.aov_normal {
        // The filter shortens normals near edges; renormalise where something was hit.
        let n0 = 4;
        for p in 0..img.w * img.h {
            let n = glam::Vec3::new(img.ch[n0][p], img.ch[n0 + 1][p], img.ch[n0 + 2][p]);
            let n = if img.ch[3][p] > 0.0 && n.length() > 1e-6 { n.normalize() } else { glam::Vec3::ZERO };
            img.ch[n0][p] = n.x;
            img.ch[n0 + 1][p] = n.y;
            img.ch[n0 + 2][p] = n.z;
        }
    }
    img
}

/// Writes the picture: `.png` (8-bit sRGB over the background, or 16-bit) or `.exr` (linear float,
/// premultiplied RGBA and AOVs).
pub fn write_output(path: &Path, img: &Planes, look: &Appearance, sixteen_bit: bool) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) {
        Some(e) if e == "png" => film::write_png(path, img, look.background, sixteen_bit),
        Some(e) if e == "exr" => film::write_exr(path, img),
        _ => Err(crate::Error::usage(format!("{}: output must end in .png or .exr", path.display()))),
    }
}
