//! fv-render execution, in pipeline order: `kpencil` (K stage) → `slicestore` → the slice stage
//! (`slicestage`: fixed groups of slices; each slice evaluated by a source — `slice` on the 4EF
//! path's zoomed grid, `pixels` at every pixel's ray for the exact image; Fourier, spatial kernels
//! (`spatial`) or the exact function) → `composite` (shade, tf, over) → `warp` (4EF path only) →
//! `film` (PNG/EXR). [`render`] runs a [`RenderPlan`] end to end on a file or an exact function.

pub mod analytic;
pub mod composite;
pub mod coverage;
pub mod dist;
pub mod film;
pub mod kpencil;
pub mod lod;
pub mod lodk;
pub mod pixels;
pub mod shade;
pub mod sheet;
pub mod slice;
pub mod slicestage;
pub mod slicestore;
pub mod spatial;
pub mod tf;
pub mod warp;

use crate::plan::kstage::KStage;
use crate::plan::{ImageStage, RenderPlan, Resampler, WARP_KERNEL};
use crate::store::Fvs;
use crate::synth::Field;
use crate::Result;
use composite::Compositor;
use coverage::Coverage;
use film::Planes;
use slicestage::GridWork;
use slicestore::SliceStore;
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
    /// Stored tile bytes the K stage read from the file (`Fvs::bytes_read`).
    pub bytes_read: u64,
    pub slices_composited: usize,
    pub slices_skipped: usize,
    pub stopped_early: bool,
    /// Exact image: crossings whose density bounds were tested, and those not evaluated because
    /// the bounds showed they add nothing (empty-space skipping).
    pub crossings_tested: u64,
    pub crossings_skipped: u64,
}

/// What to render: a prepared file (its K stage may need a scratch directory) or an exact function
/// with its value range (the `--analytic` ground truth, sampled where a render of the file samples).
#[derive(Clone, Copy)]
pub enum Input<'a> {
    File { fvs: &'a Fvs, scratch: &'a Path },
    Field { field: &'a dyn Field, range: [f64; 2] },
}

/// Renders `input` with `plan`: the one entry point for files and exact functions. Runs on a
/// thread pool of exactly the plan's thread count (the plan's memory assumes it).
pub fn render(plan: &RenderPlan, input: Input, look: &Appearance, quiet: bool) -> Result<(Planes, RenderReport)> {
    let pool = crate::util::thread_pool(plan.threads())?;
    pool.install(|| render_in_pool(plan, input, look, quiet))
}

/// Renders a `.fvs` file with the plan's resampler.
pub fn render_file(
    fvs: &Fvs,
    plan: &RenderPlan,
    look: &Appearance,
    scratch: &Path,
    quiet: bool,
) -> Result<(Planes, RenderReport)> {
    render(plan, Input::File { fvs, scratch }, look, quiet)
}

/// Renders an exact function (the `--analytic` ground truth) at the plan's sample positions.
pub fn render_field(
    field: &dyn Field,
    plan: &RenderPlan,
    look: &Appearance,
    value_range: [f64; 2],
    quiet: bool,
) -> Result<(Planes, RenderReport)> {
    render(plan, Input::Field { field, range: value_range }, look, quiet)
}

/// How one process of a distributed render takes part ([`dist`]): its K stage (every process
/// calls it at the same point; it may exchange with the others) and the rows of the accumulator
/// image it composites (the others' rows are treated as finished).
pub trait Share: Sync {
    fn k_stage(&self, fvs: &Fvs, k: &KStage, scratch: &Path, pb: &indicatif::ProgressBar) -> Result<SliceStore>;
    fn rows(&self) -> std::ops::Range<usize>;
}

/// The slice stage's accumulators of `input` with `plan` on a pool of the plan's thread count,
/// before [`finish`]; with a `share`, only its rows are composited (a distributed render, [`dist`]).
pub fn accumulate(
    plan: &RenderPlan,
    input: Input,
    look: &Appearance,
    quiet: bool,
    share: Option<&dyn Share>,
) -> Result<(Vec<f32>, Compositor, RenderReport)> {
    let pool = crate::util::thread_pool(plan.threads())?;
    pool.install(|| accumulate_in_pool(plan, input, look, quiet, share))
}

fn render_in_pool(plan: &RenderPlan, input: Input, look: &Appearance, quiet: bool) -> Result<(Planes, RenderReport)> {
    let (acc, comp, mut report) = accumulate_in_pool(plan, input, look, quiet, None)?;
    let t = Instant::now();
    let img = finish(plan, &comp, acc);
    report.seconds_warp = t.elapsed().as_secs_f64();
    Ok((img, report))
}

fn accumulate_in_pool(
    plan: &RenderPlan,
    input: Input,
    look: &Appearance,
    quiet: bool,
    share: Option<&dyn Share>,
) -> Result<(Vec<f32>, Compositor, RenderReport)> {
    let mut report = RenderReport::default();
    let (mean, range) = match input {
        Input::File { fvs, .. } => (fvs.header().mean, [fvs.header().value_min, fvs.header().value_max]),
        Input::Field { range, .. } => (0.0, range),
    };
    let data_range = range[1] - range[0];
    let lut = look.tf.lut((range[0] - 0.5 * data_range) as f32, (range[1] + 0.5 * data_range) as f32, 4096)?;
    let comp = Compositor::new(plan, lut, look.shading, mean, data_range, look.iso_rgb, look.tf.unit_step());
    // Skip slices whose neighbourhood the transfer function maps to zero opacity (DVR only: an iso
    // crossing needs both bracketing samples). The margin covers sinc ringing (≤ 14% of a jump).
    let summary = match input {
        Input::File { fvs, .. } => Some(fvs.summary()),
        Input::Field { .. } => None,
    };
    let dims = plan.geom().dims;
    let skip = |m: usize| -> bool {
        let Some(summary) = summary else { return false };
        if plan.comp().iso.is_some() {
            return false;
        }
        let k = plan.slice_k(m);
        let ka = plan.k_axis();
        let mut lo = [0usize; 3];
        let mut hi = dims;
        // a level of detail blurs along K over a few coarse voxels (plan::lod)
        let reach = plan.lod().map_or(0, |l| l.k_reach(ka)) as i64;
        lo[ka] = (k.floor() as i64 - 2 - reach).max(0) as usize;
        hi[ka] = ((k.floor() as i64 + 4 + reach) as usize).min(dims[ka]);
        match summary.range_in_box(lo, hi) {
            Some([a, b]) => {
                let margin = 0.15 * data_range;
                comp.lut.max_alpha_in((a as f64 - margin) as f32, (b as f64 + margin) as f32) <= 0.0
            }
            None => false,
        }
    };
    let mut cov = coverage(plan);
    let k_stage = |fvs: &Fvs, scratch: &Path, pb: &indicatif::ProgressBar| match share {
        Some(s) => s.k_stage(fvs, plan.k_stage(), scratch, pb),
        None => kpencil::run(fvs, plan.k_stage(), scratch, pb),
    };
    let pb = crate::util::progress(0, "K stage", quiet);
    let t0 = Instant::now();
    let acc = if cov.finished() {
        // A picture that shows none of the volume needs no K stage (nothing would be composited).
        report.slices_skipped = plan.slice_count();
        let [w, h] = plan.target_size();
        comp.new_image(w, h)
    } else {
        if let Some(s) = share {
            cov.keep_rows(plan.target_size()[1], s.rows());
        }
        match (input, plan.resampler()) {
            (Input::File { fvs, scratch }, Resampler::Fourier) => {
                let read0 = fvs.bytes_read();
                let store = k_stage(fvs, scratch, &pb)?;
                report.seconds_k_stage = t0.elapsed().as_secs_f64();
                report.bytes_read = fvs.bytes_read() - read0;
                match (plan.image(), plan.lod().is_some()) {
                    (ImageStage::Warp(_), false) => {
                        let src = slice::FourierSource::new(plan, &store)?;
                        let work = GridWork { plan, src: &src, comp: &comp };
                        slicestage::run(plan, &work, &comp, cov, &skip, &mut report, quiet)?
                    }
                    (ImageStage::Exact(_), false) => {
                        let src = pixels::FourierPoints::new(plan, &store)?;
                        exact(plan, &src, &comp, cov, &skip, &mut report, quiet)?
                    }
                    // coarse slices of a level of detail
                    (ImageStage::Warp(_), true) => {
                        let src = lod::LodSlices::new(plan, &store)?;
                        let work = GridWork { plan, src: &src, comp: &comp };
                        slicestage::run(plan, &work, &comp, cov, &skip, &mut report, quiet)?
                    }
                    (ImageStage::Exact(_), true) => {
                        let src = lod::LodPoints::new(plan, &store)?;
                        exact(plan, &src, &comp, cov, &skip, &mut report, quiet)?
                    }
                }
            }
            (Input::File { fvs, scratch }, Resampler::Spatial(kernel)) => {
                let read0 = fvs.bytes_read();
                let src = spatial::SpatialSource::new(plan, kernel, k_stage(fvs, scratch, &pb)?)?;
                report.seconds_k_stage = t0.elapsed().as_secs_f64();
                report.bytes_read = fvs.bytes_read() - read0;
                match plan.image() {
                    ImageStage::Warp(_) => {
                        let work = GridWork { plan, src: &src, comp: &comp };
                        slicestage::run(plan, &work, &comp, cov, &skip, &mut report, quiet)?
                    }
                    ImageStage::Exact(_) => exact(plan, &src, &comp, cov, &skip, &mut report, quiet)?,
                }
            }
            (Input::Field { field, .. }, _) => match plan.image() {
                ImageStage::Warp(_) => {
                    let src = slice::AnalyticSource { field, plan, mean: 0.0 };
                    let work = GridWork { plan, src: &src, comp: &comp };
                    slicestage::run(plan, &work, &comp, cov, &skip, &mut report, quiet)?
                }
                ImageStage::Exact(_) => {
                    let src = pixels::AnalyticPoints { field, plan };
                    exact(plan, &src, &comp, cov, &skip, &mut report, quiet)?
                }
            },
        }
    };
    pb.finish_and_clear();
    Ok((acc, comp, report))
}

/// The slice stage of the exact image over a point source.
fn exact<S: pixels::PointSource>(
    plan: &RenderPlan,
    src: &S,
    comp: &Compositor,
    cov: Coverage,
    skip: &(dyn Fn(usize) -> bool + Sync),
    report: &mut RenderReport,
    quiet: bool,
) -> Result<Vec<f32>> {
    let work = pixels::ExactWork::new(plan, src, comp)
        .ok_or_else(|| crate::Error::usage("the exact image needs per-pixel rays in the plan"))?;
    let acc = slicestage::run(plan, &work, comp, cov, skip, report, quiet)?;
    [report.crossings_tested, report.crossings_skipped] = work.skip_counts();
    Ok(acc)
}

/// The pixels the slice stage must fill before any slice is composited: those the warp reads
/// (4EF path), or every pixel of the picture (exact image).
pub fn coverage(plan: &RenderPlan) -> Coverage {
    match plan.image() {
        ImageStage::Warp(lay) => Coverage::new(
            lay.size[0],
            lay.size[1],
            lay.intermediate_from_image,
            plan.width(),
            plan.height(),
            WARP_KERNEL.support(),
        ),
        ImageStage::Exact(_) => Coverage::all(plan.width(), plan.height()),
    }
}

/// Turns the accumulators into output channels: warped to the final image (4EF path), or as they
/// are (exact image).
pub fn finish(plan: &RenderPlan, comp: &Compositor, acc: Vec<f32>) -> Planes {
    let [w, h] = plan.target_size();
    let nch = comp.nch;
    let iso = plan.comp().iso.is_some();
    let (aov_normal, aov_depth) = (plan.comp().aov_normal, plan.comp().aov_depth);
    let mut names: Vec<String> = ["R", "G", "B", "A"].iter().map(|s| s.to_string()).collect();
    if aov_normal {
        names.extend(["N.X", "N.Y", "N.Z"].iter().map(|s| s.to_string()));
    }
    if aov_depth {
        names.push("Z".into());
    }
    let mut ch: Vec<Vec<f32>> = vec![vec![0.0; w * h]; names.len()];
    for (p, px) in acc.chunks_exact(nch).enumerate() {
        for c in 0..4 {
            ch[c][p] = px[c];
        }
        let a = px[3];
        let mut o = 4;
        if aov_normal {
            let n = glam::Vec3::from_slice(&px[comp.ch_normal..comp.ch_normal + 3]);
            let n = if n.length() > 0.0 { n.normalize() } else { glam::Vec3::ZERO };
            ch[o][p] = n.x;
            ch[o + 1][p] = n.y;
            ch[o + 2][p] = n.z;
            o += 3;
        }
        if aov_depth {
            let z = px[comp.ch_depth];
            ch[o][p] = if iso {
                z
            } else if a > 0.0 {
                z / a
            } else {
                0.0
            };
        }
    }
    drop(acc);
    let src = Planes { w, h, names, ch };
    let mut img = match plan.image() {
        ImageStage::Warp(lay) => {
            warp::warp(&src, lay.intermediate_from_image, plan.width(), plan.height(), WARP_KERNEL)
        }
        ImageStage::Exact(_) => return src,
    };
    drop(src);
    if aov_normal {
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
