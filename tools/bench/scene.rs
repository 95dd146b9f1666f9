//! Render scenes of the benchmark: an exact field sampled in memory and prepared into a temporary
//! `.fvs` (as fv-prep does), rendered with any resampler (`render_file`) or exactly
//! (`render_field`), and the error measures: image RMS and the angular error of the normal AOV
//! against the analytic gradient at the render's own hit point (from the depth AOV).

use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, Warp, ZoomIn};
use fv::prep::{PrepOptions, PrepPlan};
use fv::render::{self, film::Planes, shade::Shading, tf::TfPoint, tf::TransferFunction, Appearance, RenderReport};
use fv::spectral::Window;
use fv::store::Fvs;
use fv::synth::Field;
use fv::view::ViewSpec;
use glam::DVec3;
use std::path::Path;
use std::time::Instant;

pub const RESAMPLERS: [&str; 5] = ["fourier", "linear", "catmull-rom", "bspline", "cubic-4ef"];

pub use fv::volume::mem::MemVolume;

/// Samples a field at its integer voxels (f32, as fv-synth writes it).
pub fn sample(field: &dyn Field) -> MemVolume {
    MemVolume::from_field(field)
}

/// A prepared volume.
pub struct Prepared {
    pub fvs: Fvs,
    pub geom: StoredGeom,
    pub range: [f64; 2],
    pub prep_seconds: f64,
}

pub fn prepare(vol: &mut MemVolume, border: usize, window: Window, path: &Path) -> Result<Prepared, String> {
    let opts = PrepOptions { border, window, mem: 1 << 30, ..Default::default() };
    let plan = PrepPlan::new(&vol.meta, &opts).map_err(|e| e.to_string())?;
    let t = Instant::now();
    fv::prep::run(vol, &plan, path, true).map_err(|e| e.to_string())?;
    let prep_seconds = t.elapsed().as_secs_f64();
    let fvs = Fvs::open(path).map_err(|e| e.to_string())?;
    let h = fvs.header();
    let geom = StoredGeom::from(h);
    let range = [h.value_min, h.value_max];
    Ok(Prepared { fvs, geom, range, prep_seconds })
}

pub fn prepare_field(
    field: &dyn Field,
    border: usize,
    window: Window,
    dir: &Path,
    name: &str,
) -> Result<Prepared, String> {
    let mut vol = sample(field);
    prepare(&mut vol, border, window, &dir.join(format!("{name}-b{border}-{window:?}.fvs")))
}

/// Iso-surface look (white surface, shaded) or a DVR look (grey ramp with a low opacity).
pub fn look(range: [f64; 2], iso: bool) -> Result<Appearance, String> {
    let tf = if iso {
        TransferFunction::preset("grey", range[0], range[1]).map_err(|e| e.to_string())?
    } else {
        let pt = |value: f64, a: f32| TfPoint { value, rgba: [1.0, 1.0, 1.0, a] };
        let span = (range[1] - range[0]).max(1e-12);
        TransferFunction::new(
            vec![
                pt(range[0], 0.0),
                pt(range[0] + 0.3 * span, 0.0),
                pt(range[0] + 0.7 * span, 0.08),
                pt(range[1], 0.15),
            ],
            1.0,
            Path::new("fv-bench dvr"),
        )
        .map_err(|e| e.to_string())?
    };
    Ok(Appearance { tf, shading: Some(Shading::default()), background: [0.0; 3], iso_rgb: [1.0; 3] })
}

#[derive(Clone, Debug)]
pub struct View {
    pub dir: [f64; 3],
    pub zoom: f64,
    pub step: f64,
    pub iso: Option<f64>,
    pub zoom_in: ZoomIn,
    /// The image stage: `Warp::Exact` (fv-render's default) or the thesis's 4EF warp.
    pub warp: Warp,
    pub threads: usize,
    pub size: Option<[usize; 2]>,
}

impl View {
    pub fn options(&self, resampler: Resampler) -> RenderOptions {
        RenderOptions {
            view: ViewSpec {
                dir: self.dir,
                up: None,
                center: None,
                zoom: self.zoom,
                size: self.size,
                projection: fv::view::Projection::Orthographic,
            },
            step: self.step,
            iso: self.iso,
            shading: true,
            aov_normal: true,
            aov_depth: true,
            resampler,
            warp: self.warp,
            zoom_in: self.zoom_in,
            slice_eval: SliceEval::Auto,
            mem: 4 << 30,
            threads: if self.threads == 0 { fv::util::all_threads() } else { self.threads },
            space_skip: true,
        }
    }
}

pub struct Rendered {
    pub img: Planes,
    pub report: RenderReport,
    pub plan: RenderPlan,
    pub seconds: f64,
}

fn resampler(name: &str) -> Result<Resampler, String> {
    Resampler::from_name(name).ok_or_else(|| format!("unknown resampler {name}"))
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, String> {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())
}

/// Renders a prepared file with resampler `name`, `runs` times; the reported time is the median.
pub fn render_fvs(
    p: &Prepared,
    v: &View,
    name: &str,
    look: &Appearance,
    scratch: &Path,
    runs: usize,
) -> Result<(Rendered, Vec<f64>), String> {
    let plan = RenderPlan::new(&p.geom, &v.options(resampler(name)?)).map_err(|e| e.to_string())?;
    let pool = pool(v.threads)?;
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let (img, report) =
            pool.install(|| render::render_file(&p.fvs, &plan, look, scratch, true)).map_err(|e| e.to_string())?;
        times.push(t.elapsed().as_secs_f64());
        last = Some((img, report));
    }
    let (img, report) = last.expect("at least one run");
    let seconds = median(&times);
    Ok((Rendered { img, report, plan, seconds }, times))
}

/// Renders the exact field at the sample positions of a file prepared with `border` (fv's
/// `--analytic`): with `Warp::Exact`, the function where every pixel's own ray crosses each slice;
/// with `Warp::Cubic4ef`, on the intermediate image's grid, then warped like the file's render.
pub fn render_exact(
    field: &dyn Field,
    border: usize,
    v: &View,
    look: &Appearance,
    range: [f64; 2],
) -> Result<Rendered, String> {
    let geom = StoredGeom::like_prep(field.dims(), field.spacing(), border);
    let plan = RenderPlan::new(&geom, &v.options(Resampler::Fourier)).map_err(|e| e.to_string())?;
    let pool = pool(v.threads)?;
    let t = Instant::now();
    let (img, report) =
        pool.install(|| render::render_field(field, &plan, look, range, true)).map_err(|e| e.to_string())?;
    Ok(Rendered { img, report, plan, seconds: t.elapsed().as_secs_f64() })
}

pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// RMS over the RGBA channels (premultiplied, linear) of two images of the same size.
pub fn rms_rgba(a: &Planes, b: &Planes) -> f64 {
    if a.w != b.w || a.h != b.h {
        return f64::NAN;
    }
    let mut s = 0.0;
    for c in 0..4 {
        for (x, y) in a.ch[c].iter().zip(&b.ch[c]) {
            let d = (*x - *y) as f64;
            s += d * d;
        }
    }
    (s / (4 * a.w * a.h) as f64).sqrt()
}

/// True if every channel of every pixel is finite.
pub fn all_finite(a: &Planes) -> bool {
    a.ch.iter().all(|c| c.iter().all(|v| v.is_finite()))
}

/// Angular error statistics of the normal AOV against the analytic gradient at the hit point
/// (image pixel centre on the image plane + depth along the view direction), over pixels with
/// alpha ≥ 0.99 and a non-zero normal. Returns (per-pixel degrees or NaN for no hit, stats).
pub struct AngleStats {
    pub deg: Vec<f64>,
    pub w: usize,
    pub h: usize,
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
    pub hits: usize,
    /// Median |f(hit) − iso| over the hits: how well the reconstructed hit point lies on the surface.
    pub iso_residual: f64,
}

pub fn angle_errors(r: &Rendered, field: &dyn Field) -> Result<AngleStats, String> {
    let img = &r.img;
    let ch = |n: &str| img.index(n).ok_or_else(|| format!("render has no channel {n}"));
    let (a, nx, ny, nz, z) = (ch("A")?, ch("N.X")?, ch("N.Y")?, ch("N.Z")?, ch("Z")?);
    let cam = r.plan.cam();
    let sp = field.spacing();
    let mut deg = vec![f64::NAN; img.w * img.h];
    let mut vals = Vec::new();
    let mut resid = Vec::new();
    let iso = r.plan.comp().iso.unwrap_or(f64::NAN);
    for y in 0..img.h {
        for x in 0..img.w {
            let p = y * img.w + x;
            let n = DVec3::new(img.ch[nx][p] as f64, img.ch[ny][p] as f64, img.ch[nz][p] as f64);
            if img.ch[a][p] < 0.99 || n.length() < 0.5 {
                continue;
            }
            let world = cam.plane_point(x as f64 + 0.5, y as f64 + 0.5) + cam.d * img.ch[z][p] as f64;
            let idx = [world.x / sp[0], world.y / sp[1], world.z / sp[2]];
            resid.push((field.value(idx) - iso).abs());
            let g = field.gradient(idx);
            let gw = DVec3::new(g[0] / sp[0], g[1] / sp[1], g[2] / sp[2]);
            if gw.length() == 0.0 || !gw.is_finite() {
                continue;
            }
            let c = (n.normalize().dot(gw.normalize())).clamp(-1.0, 1.0);
            let d = c.acos().to_degrees();
            deg[p] = d;
            vals.push(d);
        }
    }
    let hits = vals.len();
    let mean = if hits > 0 { vals.iter().sum::<f64>() / hits as f64 } else { f64::NAN };
    vals.sort_by(f64::total_cmp);
    let q = |f: f64| if hits > 0 { vals[((hits - 1) as f64 * f).round() as usize] } else { f64::NAN };
    let iso_residual = super::scene::median(&resid);
    Ok(AngleStats { w: img.w, h: img.h, mean, p95: q(0.95), max: q(1.0), hits, deg, iso_residual })
}

/// The grey image of the thesis's Fig. 6.12: 255 = 20° (clamped), no hit = 0.
pub fn angle_image(s: &AngleStats) -> Vec<u8> {
    s.deg.iter().map(|&d| if d.is_nan() { 0 } else { (d / 20.0 * 255.0).round().clamp(0.0, 255.0) as u8 }).collect()
}

/// Angular error of the normal AOV against the exact render's normal at the same pixel: the exact
/// render samples the analytic gradient at the same ray positions (the thesis's "synthetic gradient
/// calculated parallel to the rendering", §6.2.4), and both pass the same warp. Pixels count where
/// both hit (alpha ≥ 0.99) the same surface (depths within one voxel spacing `tol`).
pub fn angle_errors_vs(r: &Rendered, exact: &Rendered, tol: f64) -> Result<AngleStats, String> {
    let (a, b) = (&r.img, &exact.img);
    if a.w != b.w || a.h != b.h {
        return Err(format!("image sizes differ: {}x{} vs {}x{}", a.w, a.h, b.w, b.h));
    }
    let ch = |p: &Planes, n: &str| p.index(n).ok_or_else(|| format!("render has no channel {n}"));
    let ia = [ch(a, "A")?, ch(a, "N.X")?, ch(a, "N.Y")?, ch(a, "N.Z")?, ch(a, "Z")?];
    let ib = [ch(b, "A")?, ch(b, "N.X")?, ch(b, "N.Y")?, ch(b, "N.Z")?, ch(b, "Z")?];
    let n_of = |p: &Planes, i: &[usize; 5], q: usize| {
        DVec3::new(p.ch[i[1]][q] as f64, p.ch[i[2]][q] as f64, p.ch[i[3]][q] as f64)
    };
    let mut deg = vec![f64::NAN; a.w * a.h];
    let mut vals = Vec::new();
    let mut resid = Vec::new();
    for q in 0..a.w * a.h {
        let (na, nb) = (n_of(a, &ia, q), n_of(b, &ib, q));
        if a.ch[ia[0]][q] < 0.99 || b.ch[ib[0]][q] < 0.99 || na.length() < 0.5 || nb.length() < 0.5 {
            continue;
        }
        let dz = (a.ch[ia[4]][q] - b.ch[ib[4]][q]).abs() as f64;
        if dz > tol {
            continue;
        }
        resid.push(dz);
        let d = na.normalize().dot(nb.normalize()).clamp(-1.0, 1.0).acos().to_degrees();
        deg[q] = d;
        vals.push(d);
    }
    let hits = vals.len();
    let mean = if hits > 0 { vals.iter().sum::<f64>() / hits as f64 } else { f64::NAN };
    vals.sort_by(f64::total_cmp);
    let qf = |f: f64| if hits > 0 { vals[((hits - 1) as f64 * f).round() as usize] } else { f64::NAN };
    Ok(AngleStats { w: a.w, h: a.h, mean, p95: qf(0.95), max: qf(1.0), hits, deg, iso_residual: median(&resid) })
}

/// RMS over the RGBA channels of a render against the ray-cast reference (same size).
pub fn rms_vs_ref(a: &Planes, r: &super::raycast::Reference) -> f64 {
    if a.w != r.w || a.h != r.h {
        return f64::NAN;
    }
    let mut s = 0.0;
    for c in 0..4 {
        for (x, y) in a.ch[c].iter().zip(&r.rgba) {
            let d = *x as f64 - y[c];
            s += d * d;
        }
    }
    (s / (4 * a.w * a.h) as f64).sqrt()
}

/// Full scale of the RGBA error images: 255 = this absolute error (clamped).
pub const ERR_IMAGE_FULL_SCALE: f64 = 0.1;

/// The per-pixel error image against the reference: max over R, G, B, A of |render − reference|,
/// 255 = [`ERR_IMAGE_FULL_SCALE`] (clamped).
pub fn error_image(a: &Planes, r: &super::raycast::Reference) -> Vec<u8> {
    (0..a.w * a.h)
        .map(|p| {
            let e = (0..4).map(|c| (a.ch[c][p] as f64 - r.rgba[p][c]).abs()).fold(0.0, f64::max);
            (e / ERR_IMAGE_FULL_SCALE * 255.0).round().clamp(0.0, 255.0) as u8
        })
        .collect()
}

/// Iso render against the ray-cast reference's first crossing: over the pixels where both hit
/// (render alpha ≥ 0.99 with a non-zero normal; reference crossing found), the angle between the
/// normal AOV and the exact normal at the true crossing, and |depth AOV − true depth| (world
/// units); plus the pixels where only one of them hits.
pub struct IsoVsRef {
    pub deg: Vec<f64>,
    pub w: usize,
    pub h: usize,
    pub mean_deg: f64,
    pub median_deg: f64,
    pub mean_depth: f64,
    pub median_depth: f64,
    pub both: usize,
    pub only_render: usize,
    pub only_reference: usize,
}

pub fn iso_vs_ref(img: &Planes, r: &super::raycast::Reference) -> Result<IsoVsRef, String> {
    if img.w != r.w || img.h != r.h {
        return Err(format!("image sizes differ: {}x{} vs {}x{}", img.w, img.h, r.w, r.h));
    }
    let ch = |n: &str| img.index(n).ok_or_else(|| format!("render has no channel {n}"));
    let (a, nx, ny, nz, z) = (ch("A")?, ch("N.X")?, ch("N.Y")?, ch("N.Z")?, ch("Z")?);
    let mut deg = vec![f64::NAN; img.w * img.h];
    let (mut angles, mut depths) = (Vec::new(), Vec::new());
    let (mut only_render, mut only_reference) = (0, 0);
    for p in 0..img.w * img.h {
        let n = DVec3::new(img.ch[nx][p] as f64, img.ch[ny][p] as f64, img.ch[nz][p] as f64);
        let hit = img.ch[a][p] >= 0.99 && n.length() >= 0.5;
        let ref_hit = r.depth[p].is_finite();
        match (hit, ref_hit) {
            (true, true) => {
                let d = n.normalize().dot(DVec3::from_array(r.normal[p])).clamp(-1.0, 1.0).acos().to_degrees();
                deg[p] = d;
                angles.push(d);
                depths.push((img.ch[z][p] as f64 - r.depth[p]).abs());
            }
            (true, false) => only_render += 1,
            (false, true) => only_reference += 1,
            (false, false) => {}
        }
    }
    let mean = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    Ok(IsoVsRef {
        w: img.w,
        h: img.h,
        mean_deg: mean(&angles),
        median_deg: median(&angles),
        mean_depth: mean(&depths),
        median_depth: median(&depths),
        both: angles.len(),
        only_render,
        only_reference,
        deg,
    })
}

/// The grey normal-error image against the reference: 255 = 20° (clamped), no common hit = 0.
pub fn iso_error_image(s: &IsoVsRef) -> Vec<u8> {
    s.deg.iter().map(|&d| if d.is_nan() { 0 } else { (d / 20.0 * 255.0).round().clamp(0.0, 255.0) as u8 }).collect()
}

/// The reference's look for `look`: same TF, shading, surface colour and early termination.
pub fn ref_look(look: &Appearance) -> super::raycast::Look<'_> {
    super::raycast::Look {
        tf: &look.tf,
        shading: look.shading,
        iso_rgb: look.iso_rgb,
        opaque: fv::render::composite::OPAQUE as f64,
    }
}
