//! RenderPlan: everything a view needs, computed once and printable (`--print-plan`), before any
//! I/O or FFT, built from stage recipes that are read-only once built:
//! - the sampling along the principal axis K and the K-stage recipe ([`KStage`]: which pencils are
//!   read and resampled, the kept slices, memory, FLOPs, bytes read);
//! - the slice evaluation ([`SliceStage`]: on the zoomed grid of the intermediate image, or at each
//!   pixel's ray crossing);
//! - compositing ([`Compositing`]: DVR or iso, gradients, fixed slice groups, the true step);
//! - the image stage ([`ImageStage`]: the exact image of per-pixel rays, or the 4EF warp of an
//!   intermediate image, [`image`]);
//! - the memory of every phase ([`MemoryPlan`]) checked against `--mem`.
//! Execution (`render`) takes the plan by reference and never changes it.

pub mod image;
pub mod kstage;
pub mod lod;

pub use image::{image_corners, Rays, WarpLayout};
pub use kstage::{BoxPart, KStage};
pub use lod::{Lod, LodChoice};

use crate::budget::{bytes, Phase};
use crate::factor::{Factorization, StoredGeom};
use crate::resample::Kernel;
use crate::spectral::next_smooth;
use crate::spectral::points::PointSpec;
use crate::view::{Camera, ViewSpec};
use crate::{Error, Result};

/// Which reconstruction does the K-resampling, the shear and the zoom.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Resampler {
    /// Zero padding, phase ramps and the derivative theorem (sinc quality).
    Fourier,
    /// A spatial-domain kernel and its analytic derivative (the baselines).
    Spatial(#[serde(skip)] Kernel),
}

impl Resampler {
    pub fn from_name(s: &str) -> Option<Resampler> {
        if s == "fourier" {
            return Some(Resampler::Fourier);
        }
        Kernel::from_name(s).map(Resampler::Spatial)
    }
    pub fn name(&self) -> &'static str {
        match self {
            Resampler::Fourier => "fourier",
            Resampler::Spatial(k) => k.name(),
        }
    }
}

/// Where the zoom happens in the 4EF warp path (thesis §6.2.5): on the slices (zero padding, the
/// default) or in the warp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ZoomIn {
    Slices,
    Warp,
}

/// How the Fourier slice stage of the 4EF warp path evaluates each slice on the zoomed grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum SliceEval {
    /// The cheaper of the two by the plan's FLOP estimate (the default).
    Auto,
    /// Zero padding to the whole zoomed slice, inverse FFTs (thesis §4.4.3).
    ZeroPad,
    /// Chirp-z on only the window the picture shows (NUMERICS §5); magnification only.
    ChirpZ,
}

impl SliceEval {
    pub fn from_name(s: &str) -> Option<SliceEval> {
        match s {
            "auto" => Some(SliceEval::Auto),
            "zero-pad" => Some(SliceEval::ZeroPad),
            "chirp-z" => Some(SliceEval::ChirpZ),
            _ => None,
        }
    }
}

/// How composited samples become the picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Warp {
    /// Each slice evaluated where every pixel's own ray crosses it and composited straight into the
    /// image (no image resampling at all).
    Exact,
    /// The thesis's intermediate image, warped to the picture with the 6×6-tap D0 C3 4EF filter.
    Cubic4ef,
}

impl Warp {
    pub fn from_name(s: &str) -> Option<Warp> {
        match s {
            "exact" => Some(Warp::Exact),
            "4ef" => Some(Warp::Cubic4ef),
            _ => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Warp::Exact => "exact",
            Warp::Cubic4ef => "4ef",
        }
    }
}

/// FLOP estimates per slice of the two slice evaluations (NUMERICS §7 convention: 5 n log₂ n per
/// complex FFT of length n, weighted by [`fft_cost_factor`], plus the gathers), for `nfields`
/// output fields (1 or 4), stored n_i × n_j, padded m_i × m_j, a window of `cols × rows`.
pub fn slice_eval_costs(n: [usize; 2], m: [usize; 2], window: [usize; 2], nfields: usize) -> [f64; 2] {
    let fft = |len: usize| 5.0 * len as f64 * (len.max(2) as f64).log2() * fft_cost_factor(len);
    let (ni, nj) = (n[0], n[1]);
    // the window's columns enter through the fast chirp-z length; zero padding inverts whole rows
    let rows = window[1] as f64;
    let pairs = (nfields / 2) as f64;
    let single = (nfields % 2) as f64;
    // zero padding: a full-length column FFT per nonzero fast column and field, then a fast FFT
    // per wanted row and field pair (a c2r costs about half)
    let cf = (ni.min(m[0]) / 2 + 1) as f64;
    let pad = nfields as f64 * cf * (fft(m[1]) + 8.0 * m[1] as f64)
        + rows * (pairs + 0.5 * single) * (fft(m[0]) + 8.0 * m[0] as f64);
    // chirp-z: two FFTs of P per line; slow transforms: density, ∂slow and e (∂fast is a scalar)
    let hf = (ni / 2 + 1) as f64;
    let slow_fields = if nfields >= 4 { 3.0 } else { 1.0 };
    let p_s = next_smooth(nj + 1 + window[1].max(1) - 1);
    let p_f2 = next_smooth(ni + 1 + window[0].max(1) - 1);
    let p_f1 = next_smooth(ni / 2 + 1 + window[0].max(1) - 1);
    let czt = slow_fields * hf * (2.0 * fft(p_s) + 12.0 * p_s as f64)
        + rows * (pairs * (2.0 * fft(p_f2) + 12.0 * p_f2 as f64) + single * (2.0 * fft(p_f1) + 12.0 * p_f1 as f64));
    [pad, czt]
}

#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    pub view: ViewSpec,
    /// Distance between samples along a ray, in units of the smallest spacing (in perspective: the
    /// largest distance of any ray; rays nearer the principal axis sample more finely).
    pub step: f64,
    /// Iso-surface value (original units): the shaded first crossing; None = direct volume rendering.
    pub iso: Option<f64>,
    pub shading: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    pub resampler: Resampler,
    pub warp: Warp,
    /// The 4EF path only: where the zoom happens.
    pub zoom_in: ZoomIn,
    /// The 4EF path only: how the Fourier slices are evaluated on the zoomed grid.
    pub slice_eval: SliceEval,
    /// Peak resident memory budget of the whole process, bytes.
    pub mem: u64,
    /// Worker threads, ≥ 1 (the caller resolves "all cores"). Never changes the output.
    pub threads: usize,
    /// Empty-space skipping in the exact image: a crossing whose density its tap window bounds
    /// inside the transfer function's transparent range (DVR) or away from the iso value on the
    /// previous crossing's side (shaded iso) is not evaluated (see `render::pixels`). Never
    /// changes the output; off only to measure it.
    pub space_skip: bool,
}

/// Largest number of resampled slices we accept (K′); beyond it the step is absurdly small.
pub const MAX_SLICES: usize = 1 << 20;
/// Largest padded slice side (I′, J′).
pub const MAX_SLICE_SIDE: usize = 1 << 16;

/// The warp's reconstruction kernel (its support decides which intermediate pixels matter).
pub const WARP_KERNEL: Kernel = Kernel::Cubic4ef;

/// Slices composited per group: fixed, so that neither the thread count nor the number of MPI
/// ranks changes which slices are grouped (and hence the rounding of "over").
pub const GROUP: usize = 8;

/// Oversampling and taps of the exact image's Fourier slice evaluation (`spectral::points`):
/// 8 taps at σ ≥ 1.5 reach ≈ 2e-6 of the slice's scale (tested there).
pub const POINT_SIGMA: f64 = 1.5;
pub const POINT_TAPS: usize = 8;

/// Previous slices the exact image keeps for an iso hit's normal: the gradient at the root is
/// the Lagrange interpolant of the gradients at the 2·ISO_HISTORY crossings around it (quintic;
/// the linear interpolation between the two bracketing crossings is 100× less accurate at step 0.5).
pub const ISO_HISTORY: usize = 3;

/// Smallest |d_K| of a ray (cosine of its angle to the principal axis) a perspective view may
/// have: flatter rays would need too many slices.
pub const MIN_RAY_COS: f64 = 0.25;

/// Relative cost per point (per n·log₂n) of a complex FFT of smooth length n with rustfft on this
/// kind of machine (AVX), from measurements of every smooth length 16..1200 (docs/BENCHMARKS.md):
/// lengths whose factors 5 and 7 outnumber their factors 2 (450 = 2·3²·5², 490, 500) run 2–3× slower
/// than neighbours such as 448 = 2⁶·7 or 432 = 2⁴·3³; odd lengths about 1.6×.
pub fn fft_cost_factor(n: usize) -> f64 {
    let mut m = n;
    let mut e = [0u32; 4];
    for (i, p) in [2usize, 3, 5, 7].into_iter().enumerate() {
        while m > 1 && m % p == 0 {
            m /= p;
            e[i] += 1;
        }
    }
    if n.is_power_of_two() {
        1.0
    } else if e[0] == 0 {
        1.9
    } else if e[2] + e[3] > e[0] {
        2.8
    } else {
        1.3
    }
}

/// The padded slice length for a target of `t` output pixels over `n` stored samples: the smooth
/// length in [max(⌈0.98·t⌉, n if t ≥ n), 1.25·t] with the least estimated slice-stage cost per row
/// (the fast-axis FFTs, ~2 transform points per pixel, plus ~5 FFT-point equivalents of gathering
/// and compositing per pixel). Never below the stored size when magnifying (that would drop data
/// frequencies); the exact zoom ζ = m/n is compensated in the warp.
pub fn fast_slice_len(t: usize, n: usize) -> usize {
    let t = t.max(1);
    let lo = ((0.98 * t as f64).ceil() as usize).max(if t >= n { n } else { 1 }).max(1);
    let hi = (1.25 * t as f64).ceil() as usize;
    let cost = |m: usize| {
        let lg = (m.max(2) as f64).log2();
        m as f64 * (2.0 * 0.1 * fft_cost_factor(m) * lg + 5.0 * 0.1 * 9.0)
    };
    let mut best = next_smooth(lo);
    let mut m = best;
    while m <= hi {
        if cost(m) < cost(best) {
            best = m;
        }
        m = next_smooth(m + 1);
    }
    best
}

/// The zoomed slice grid of the 4EF path: padded sizes I′ × J′, exact zooms ζ (zero padding: ζ =
/// I′/N_I, compensated in the warp; chirp-z: the requested zoom itself, I′ = ⌈ζ·N_I⌉ only the extent
/// of the grid), the evaluation chosen (never Auto), the largest window (columns, rows) of a slice
/// it is asked for, and the estimated FLOPs per slice of [zero padding, chirp-z].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ZoomedGrid {
    pub m: [usize; 2],
    pub zeta: [f64; 2],
    pub eval: SliceEval,
    pub window: [usize; 2],
    pub flops: [f64; 2],
}

/// How each slice is evaluated.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub enum SliceStage {
    /// On the zoomed grid of the intermediate image (the 4EF path).
    Zoomed(ZoomedGrid),
    /// At every pixel's ray crossing (the exact image), Fourier: the deapodized oversampled grid and
    /// the ES kernel's taps (`spectral::points`).
    Points(#[serde(skip)] PointSpec),
    /// At every pixel's ray crossing, with the spatial kernel of the resampler (exact image).
    KernelPoints,
}

/// How composited samples become the picture.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub enum ImageStage {
    Warp(WarpLayout),
    Exact(Rays),
}

/// The compositing recipe.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Compositing {
    /// Iso value (original units): the shaded first crossing; None = direct volume rendering.
    pub iso: Option<f64>,
    pub shading: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    /// Gradients are computed (shading, iso normals or the normal AOV need them).
    pub need_gradient: bool,
    /// Consecutive slices per group: the slices whose evaluation shares the coverage at the
    /// group's start (then composited front to back into the accumulators).
    pub group: usize,
    /// True world distance between samples along a ray (perspective: along the flattest ray), and
    /// its ratio to the unit step s.
    pub step_world: f64,
    pub step_ratio: f64,
    /// Front to back is increasing stored k.
    pub k_increasing: bool,
    /// Iso state channels per pixel: the previous sample, and its gradient (4EF path) or a
    /// pending-hit flag (exact image, whose hits wait for the slices after them).
    pub iso_state: usize,
    /// The exact image skips the crossings its density bounds decide (Fourier points at full
    /// resolution; DVR: where the transfer function is transparent; iso: on the previous
    /// crossing's side of the iso value, shaded only, because a skipped crossing that turns out to
    /// precede a hit is re-evaluated from the gradient stencil's kept slices).
    pub space_skip: bool,
}

impl Compositing {
    /// Accumulator channels per pixel: RGBA, plus iso state and AOV accumulators.
    pub fn channels(&self) -> usize {
        let mut c = 4;
        if self.iso.is_some() {
            c += self.iso_state;
        }
        if self.aov_normal {
            c += 3;
        }
        if self.aov_depth {
            c += 1;
        }
        c
    }

    pub fn output_channels(&self) -> usize {
        4 + if self.aov_normal { 3 } else { 0 } + if self.aov_depth { 1 } else { 0 }
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MemoryPlan {
    /// Slices evaluated in parallel (≤ the group size and the thread count).
    pub in_flight: usize,
    pub phases: Vec<Phase>,
    pub peak: u64,
}

#[derive(Clone, Debug)]
pub struct RenderPlan {
    geom: StoredGeom,
    cam: Camera,
    fac: Factorization,
    resampler: Resampler,
    warp: Warp,
    /// The composited slice positions along K (for the Fourier resampler also what the K stage
    /// computes).
    samples: KStage,
    /// What the K stage computes: the resampled slices (Fourier) or the stored ones (spatial).
    k_stage: KStage,
    slices: SliceStage,
    image: ImageStage,
    comp: Compositing,
    width: usize,
    height: usize,
    threads: usize,
    mem: u64,
    memory: MemoryPlan,
}

/// `--print-plan --json`: the recipes, with the figures users read most at the top level.
impl serde::Serialize for RenderPlan {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        #[derive(serde::Serialize)]
        struct Memory<'a> {
            k_band: usize,
            slices_in_ram: bool,
            slice_store_bytes: u64,
            in_flight: usize,
            phases: &'a [Phase],
            peak: u64,
        }
        #[derive(serde::Serialize)]
        struct Json<'a> {
            resampler: &'static str,
            warp: &'static str,
            width: usize,
            height: usize,
            perspective: bool,
            k_axis: usize,
            perm: [usize; 3],
            shear: [f64; 2],
            n_k: usize,
            k_pad: usize,
            slice_first: usize,
            slice_end: usize,
            n_i: usize,
            n_j: usize,
            iso: Option<f64>,
            need_gradient: bool,
            step_world: f64,
            step_ratio: f64,
            lod: Option<&'a Lod>,
            samples: &'a KStage,
            k_stage: &'a KStage,
            slices: &'a SliceStage,
            image: &'a ImageStage,
            compositing: &'a Compositing,
            threads: usize,
            mem: u64,
            memory: Memory<'a>,
        }
        let k = &self.samples;
        Json {
            resampler: self.resampler.name(),
            warp: self.warp.name(),
            width: self.width,
            height: self.height,
            perspective: self.cam.eye.is_some(),
            k_axis: self.k_axis(),
            perm: self.perm(),
            shear: self.fac.shear,
            n_k: k.n_k(),
            k_pad: k.k_pad(),
            slice_first: k.first(),
            slice_end: k.end(),
            n_i: k.n_i(),
            n_j: k.n_j(),
            iso: self.comp.iso,
            need_gradient: self.comp.need_gradient,
            step_world: self.comp.step_world,
            step_ratio: self.comp.step_ratio,
            lod: self.lod(),
            samples: &self.samples,
            k_stage: &self.k_stage,
            slices: &self.slices,
            image: &self.image,
            compositing: &self.comp,
            threads: self.threads,
            mem: self.mem,
            memory: Memory {
                k_band: self.k_stage.band(),
                slices_in_ram: self.k_stage.in_ram(),
                slice_store_bytes: self.k_stage.store_bytes(),
                in_flight: self.memory.in_flight,
                phases: &self.memory.phases,
                peak: self.memory.peak,
            },
        }
        .serialize(s)
    }
}

impl RenderPlan {
    /// The plan at full resolution (every stored term).
    pub fn new(geom: &StoredGeom, opts: &RenderOptions) -> Result<RenderPlan> {
        RenderPlan::with_lod(geom, opts, LodChoice::Level(0))
    }

    /// The plan at the level of detail `lod` chooses (`plan::lod`: the spectrum cropped to what
    /// the picture can show; `--step` then counts coarse voxels).
    pub fn with_lod(geom: &StoredGeom, opts: &RenderOptions, lod: LodChoice) -> Result<RenderPlan> {
        if !(opts.step.is_finite() && opts.step > 0.0) {
            return Err(Error::usage(format!("--step {} must be a positive number", opts.step)));
        }
        if opts.threads == 0 {
            return Err(Error::usage("the thread count must be at least 1"));
        }
        let cam = Camera::new(&opts.view, &geom.volume_box())?;
        match opts.warp {
            Warp::Cubic4ef if cam.eye.is_some() => {
                return Err(Error::usage(
                    "a perspective camera needs --warp exact (the 4EF warp of an intermediate image is orthographic)",
                ))
            }
            Warp::Exact if opts.zoom_in != ZoomIn::Slices || opts.slice_eval != SliceEval::Auto => {
                return Err(Error::usage("--zoom-in and --slice-eval apply to --warp 4ef only"))
            }
            _ => {}
        }
        let lod = Lod::resolve(lod, geom, &cam, opts)?;
        let rays = Rays::new(&cam, geom);
        let fac = match cam.eye {
            None => Factorization::new(&cam, geom),
            Some(_) => {
                let axis_cos = std::array::from_fn(|a| {
                    let (lo, _, sign) = rays.axis_rate_range(a, geom.spacing);
                    (lo * geom.spacing[a], sign)
                });
                let centre = rays.world_dir_at(0.5 * rays.width as f64, 0.5 * rays.height as f64);
                let (fac, cos) = Factorization::for_rays(axis_cos, centre, geom);
                if !(cos >= MIN_RAY_COS) {
                    return Err(Error::usage(format!(
                        "the field of view is too wide for slice-based rendering: some ray makes {:.1}° with every \
                         volume axis (at most {:.1}°); use a narrower --perspective angle, a larger --size zoom-out, \
                         or move the eye back",
                        if cos.is_finite() { cos.clamp(0.0, 1.0).acos().to_degrees() } else { 90.0 },
                        MIN_RAY_COS.acos().to_degrees()
                    )));
                }
                fac
            }
        };
        let perm = fac.perm;
        let k_axis = perm[2];
        let n_k = geom.dims[k_axis];
        // Stored k per unit world length along the flattest ray: |d_K|/s_K (NUMERICS §7).
        let rate_k = match cam.eye {
            None => (cam.d[k_axis] / geom.spacing[k_axis]).abs(),
            Some(_) => rays.axis_rate_range(k_axis, geom.spacing).0,
        };
        let world_per_k = 1.0 / rate_k;
        // K′ = N_K · (world per k) / (step · s), then smooth; the true step follows from it.
        let coarse_step = opts.step * lod.as_ref().map_or(1.0, |l| l.factor);
        let k_target = (n_k as f64 * world_per_k / (coarse_step * cam.s)).round().max(1.0);
        if !(k_target <= MAX_SLICES as f64) {
            return Err(Error::usage(format!(
                "--step {} needs {k_target} slices along the principal axis (at most {MAX_SLICES}); use a larger step",
                opts.step
            )));
        }
        let k_pad = if geom.dims_orig[k_axis] == 1 {
            // A one-sample axis is a slab of zero thickness at k = b: make K′ a multiple of N_K so
            // that a resampled slice lies exactly on it (N_K is smooth, so the product is too).
            n_k * next_smooth((k_target / n_k as f64).round().max(1.0) as usize)
        } else {
            next_smooth(k_target as usize)
        };
        let step_world = world_per_k * n_k as f64 / k_pad as f64;
        let need_gradient = opts.shading || opts.aov_normal;
        let mut samples = KStage::new(geom, perm, k_pad, need_gradient);
        let full_resolution = lod.is_none();
        if let Some(l) = lod {
            samples = samples.cropped(l);
        }
        let k_stage = match opts.resampler {
            Resampler::Fourier => samples.clone(),
            Resampler::Spatial(_) => KStage::native(geom, perm),
        };
        let (slices, image) = match opts.warp {
            Warp::Cubic4ef => {
                let (grid, layout) = zoomed_layout(geom, &cam, &fac, opts, need_gradient)?;
                (SliceStage::Zoomed(grid), ImageStage::Warp(layout))
            }
            Warp::Exact => {
                let s = match opts.resampler {
                    Resampler::Fourier => SliceStage::Points(PointSpec {
                        n_fast: samples.n_i(),
                        n_slow: samples.n_j(),
                        sigma: POINT_SIGMA,
                        width: POINT_TAPS,
                    }),
                    Resampler::Spatial(_) => SliceStage::KernelPoints,
                };
                (s, ImageStage::Exact(rays))
            }
        };
        let comp = Compositing {
            iso: opts.iso,
            shading: opts.shading,
            aov_normal: opts.aov_normal,
            aov_depth: opts.aov_depth,
            need_gradient,
            group: GROUP,
            step_world,
            step_ratio: step_world / cam.s,
            k_increasing: fac.k_increasing,
            iso_state: match opts.warp {
                Warp::Cubic4ef => 1 + if need_gradient { 3 } else { 0 },
                Warp::Exact => 2,
            },
            space_skip: opts.space_skip
                && (opts.iso.is_none() || need_gradient)
                && full_resolution
                && matches!(slices, SliceStage::Points(_)),
        };
        let mut plan = RenderPlan {
            geom: *geom,
            width: cam.width,
            height: cam.height,
            cam,
            fac,
            resampler: opts.resampler,
            warp: opts.warp,
            samples,
            k_stage,
            slices,
            image,
            comp,
            threads: opts.threads,
            mem: opts.mem,
            memory: MemoryPlan { in_flight: 1, phases: vec![], peak: 0 },
        };
        let (memory, band, in_ram) = plan.plan_memory()?;
        plan.memory = memory;
        plan.k_stage.band = band;
        plan.k_stage.in_ram = in_ram;
        if plan.resampler == Resampler::Fourier {
            plan.samples = plan.k_stage.clone();
        }
        Ok(plan)
    }

    pub fn geom(&self) -> &StoredGeom {
        &self.geom
    }
    pub fn cam(&self) -> &Camera {
        &self.cam
    }
    pub fn fac(&self) -> &Factorization {
        &self.fac
    }
    pub fn resampler(&self) -> Resampler {
        self.resampler
    }
    pub fn warp(&self) -> Warp {
        self.warp
    }
    /// The composited slice positions along K.
    pub fn samples(&self) -> &KStage {
        &self.samples
    }
    /// What the K stage computes.
    pub fn k_stage(&self) -> &KStage {
        &self.k_stage
    }
    pub fn slices(&self) -> &SliceStage {
        &self.slices
    }
    pub fn image(&self) -> &ImageStage {
        &self.image
    }
    pub fn comp(&self) -> &Compositing {
        &self.comp
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn mem(&self) -> u64 {
        self.mem
    }
    pub fn memory(&self) -> &MemoryPlan {
        &self.memory
    }
    /// The level of detail (None: full resolution).
    pub fn lod(&self) -> Option<&Lod> {
        self.samples.lod()
    }
    /// Final image size.
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn k_axis(&self) -> usize {
        self.fac.perm[2]
    }
    /// World axes of I, J, K.
    pub fn perm(&self) -> [usize; 3] {
        self.fac.perm
    }
    /// Number of slices the slice stage composites.
    pub fn slice_count(&self) -> usize {
        self.samples.slice_count()
    }
    /// Stored K position of resampled slice m.
    pub fn slice_k(&self, m: usize) -> f64 {
        self.samples.slice_k(m)
    }
    /// The zoomed grid of the 4EF path (None for the exact image).
    pub fn zoomed(&self) -> Option<&ZoomedGrid> {
        match &self.slices {
            SliceStage::Zoomed(z) => Some(z),
            _ => None,
        }
    }
    /// The intermediate image of the 4EF path (None for the exact image).
    pub fn warp_layout(&self) -> Option<&WarpLayout> {
        match &self.image {
            ImageStage::Warp(w) => Some(w),
            _ => None,
        }
    }
    /// The per-pixel rays of the exact image (None for the 4EF path).
    pub fn rays(&self) -> Option<&Rays> {
        match &self.image {
            ImageStage::Exact(r) => Some(r),
            _ => None,
        }
    }
    /// The size of the image the slice stage composites into: the intermediate window (4EF) or
    /// the picture itself (exact).
    pub fn target_size(&self) -> [usize; 2] {
        match &self.image {
            ImageStage::Warp(w) => w.size,
            ImageStage::Exact(_) => [self.width, self.height],
        }
    }

    /// Bytes one slice in flight holds in the slice stage (its spectra when read from a scratch
    /// file, its evaluated fields and the transform's scratch).
    fn per_slice_bytes(&self, in_ram: bool) -> u64 {
        let c = 8u64;
        let k = &self.samples;
        let nfields = if self.comp.need_gradient { 4u64 } else { 1 };
        // a scratch-file store's volumes of a slice may lie on block boundaries (render::slicestore)
        let region = crate::render::slicestore::file_vol_stride(k.h_i() * k.n_j()) as u64 * c;
        let read = if in_ram { 0 } else { region * self.k_stage.volumes() as u64 };
        let (ni, nj, hi) = (k.n_i() as u64, k.n_j() as u64, k.h_i() as u64);
        match &self.slices {
            SliceStage::Zoomed(z) => {
                let [win_c, win_r] = z.window.map(|v| v as u64);
                read + match (self.resampler, z.eval) {
                    (Resampler::Fourier, SliceEval::ChirpZ) => {
                        let line = next_smooth((ni + win_c).max(nj + win_r) as usize) as u64;
                        let slow_fields = if self.comp.need_gradient { 3 } else { 1 };
                        bytes(&[nfields, win_r, win_c, 4])
                            + bytes(&[slow_fields, hi, win_r, c])
                            + bytes(&[18 * line + 3 * (nj + 1) + 2 * (ni + 1) + win_r + 2 * win_c, c])
                    }
                    (Resampler::Fourier, _) => {
                        bytes(&[nfields, win_r, z.m[0] as u64, 4])
                            + bytes(&[(z.m[0] / 2 + 1) as u64, z.m[1].max(k.n_j()) as u64, c, 2])
                    }
                    // the slab at k (and ∂K), the per-column taps, the window's fields
                    (Resampler::Spatial(_), _) => {
                        bytes(&[2, ni, nj, 4]) + bytes(&[nfields, win_r, win_c, 4]) + bytes(&[win_c, 40])
                    }
                }
            }
            SliceStage::Points(p) => {
                let m = [p.n_fast, p.n_slow].map(|n| next_smooth(((p.sigma * n as f64) - 1e-9).ceil() as usize) as u64);
                // the grid fields, and SlicePlan's scratch (two column-major padded spectra, rows),
                // and the density's window bounds of empty-space skipping
                let tiles = m.map(|v| v.div_ceil(crate::spectral::points::TILE as u64));
                // (largest and smallest value, f32 each, and the class byte per tile window)
                let bounds = if self.comp.space_skip { bytes(&[tiles[0], tiles[1], 2 * 4 + 1]) } else { 0 };
                read + bytes(&[nfields, m[0], m[1], 4])
                    + bytes(&[(m[0] / 2 + 1), m[1], c, 2])
                    + bytes(&[8, m[0], c])
                    + bounds
            }
            SliceStage::KernelPoints => read + bytes(&[2, ni, nj, 4]),
        }
    }

    /// The memory of every phase, the K-stage band and whether the K-stage output stays in RAM.
    fn plan_memory(&self) -> Result<(MemoryPlan, usize, bool)> {
        let threads = self.threads.max(1);
        let in_flight = threads.min(self.comp.group).max(1);
        let half = [self.geom.dims[0] / 2 + 1, self.geom.dims[1], self.geom.dims[2]];
        let [tw, th] = self.target_size().map(|v| v as u64);
        let nch = self.comp.channels() as u64;
        let target = bytes(&[tw, th, nch, 4]);
        let out = bytes(&[self.width as u64, self.height as u64, self.comp.output_channels() as u64, 4]);
        let encode = bytes(&[self.width as u64, self.height as u64, 8]);
        let store = self.k_stage.store_bytes();
        // The exact image keeps the previous slices' fields for the gradient at iso hits.
        let kept = match (&self.slices, self.comp.iso) {
            (SliceStage::Points(_) | SliceStage::KernelPoints, Some(_)) if self.comp.need_gradient => ISO_HISTORY,
            _ => 0,
        };
        // The spatial kernels read stored slices from a small cache (the kernel's taps along K for
        // every slice in flight).
        let cache = match self.resampler {
            Resampler::Spatial(k) => {
                let n = (4 * k.support() + 2 * in_flight + 4) as u64;
                bytes(&[n, self.k_stage.n_i() as u64, self.k_stage.n_j() as u64, 4])
            }
            Resampler::Fourier => 0,
        };
        let slice_phase = |in_ram: bool| {
            let mut p = Phase::new("slice stage (slice evaluation, compositing)");
            if in_ram {
                p.add("slice store (K-stage output in RAM)", store);
            }
            p.add(
                format!("{} slices in flight", in_flight + kept),
                self.per_slice_bytes(in_ram).saturating_mul((in_flight + kept) as u64),
            );
            if cache > 0 {
                p.add("stored-slice cache of the spatial kernel", cache);
            }
            p.add("image accumulators", target);
            p.add("coverage mask (finished pixels)", bytes(&[tw, th]));
            p
        };
        let mut output = Phase::new("image and output");
        match &self.image {
            ImageStage::Warp(_) => {
                let planar = bytes(&[tw, th, self.comp.output_channels() as u64, 4]);
                output.add("intermediate image", target).add("intermediate image, planar", planar);
            }
            ImageStage::Exact(_) => {
                output.add("image accumulators", target);
            }
        }
        output.add("final image", out).add("encoder buffer", encode);

        let fits = |in_ram: bool| {
            self.k_stage.phase(half, 1, in_ram, threads).total() <= self.mem && slice_phase(in_ram).total() <= self.mem
        };
        let in_ram = fits(true);
        // The stage that needs the most names itself and its minimum in the error, so that the
        // budget the message names is one that works for every stage.
        let need = [self.k_stage.phase(half, 1, in_ram, threads), slice_phase(in_ram)];
        need.iter().chain([&output]).max_by_key(|p| p.total()).expect("three stages").check(self.mem)?;
        // The largest band that fits; more rows per band means fewer, longer reads.
        let n_j = self.k_stage.n_j();
        let mut band = 1usize;
        while band < n_j && self.k_stage.phase(half, (band * 2).min(n_j), in_ram, threads).total() <= self.mem {
            band = (band * 2).min(n_j);
        }
        let phases = vec![self.k_stage.phase(half, band, in_ram, threads), slice_phase(in_ram), output];
        let peak = phases.iter().map(|p| p.total()).max().unwrap_or(0);
        Ok((MemoryPlan { in_flight, phases, peak }, band, in_ram))
    }

    /// Human-readable plan for `--print-plan`.
    pub fn describe(&self) -> String {
        use crate::util::format_bytes;
        use std::fmt::Write;
        let mut s = String::new();
        let ax = ["x", "y", "z"];
        let perm = self.perm();
        let k = &self.samples;
        let _ = writeln!(
            s,
            "resampler: {}; image: {}",
            self.resampler.name(),
            match self.warp {
                Warp::Exact => "exact (every slice evaluated where each pixel's ray crosses it)",
                Warp::Cubic4ef => "4ef (intermediate image warped with the D0 C3 4EF filter)",
            }
        );
        match self.cam.eye {
            None => {
                let _ = writeln!(s, "camera: orthographic, image {}×{}", self.width, self.height);
            }
            Some(e) => {
                let _ = writeln!(
                    s,
                    "camera: perspective, eye ({:.4}, {:.4}, {:.4}), vertical field of view {:.4}°, image {}×{}",
                    e.x,
                    e.y,
                    e.z,
                    self.cam.fov_deg().unwrap_or(0.0),
                    self.width,
                    self.height
                );
            }
        }
        let _ = writeln!(
            s,
            "principal axis K = {} (I = {}, J = {}), shear ({:.6}, {:.6}), front to back: {} k",
            ax[perm[2]],
            ax[perm[0]],
            ax[perm[1]],
            self.fac.shear[0],
            self.fac.shear[1],
            if self.comp.k_increasing { "increasing" } else { "decreasing" }
        );
        let _ = writeln!(
            s,
            "K: {} stored → {} resampled slices, {} inside the volume (m = {}..{}), true step {:.6} (ratio {:.6}), groups of {}",
            k.n_k(),
            k.k_pad(),
            k.slice_count(),
            k.first(),
            k.end(),
            self.comp.step_world,
            self.comp.step_ratio,
            self.comp.group
        );
        match (&self.slices, &self.image) {
            (SliceStage::Zoomed(z), ImageStage::Warp(w)) => {
                let _ = writeln!(
                    s,
                    "slices: {}×{} stored → {}×{} padded (zoom {:.6}, {:.6}); intermediate {}×{} at ({}, {}) of {}×{}",
                    k.n_i(),
                    k.n_j(),
                    z.m[0],
                    z.m[1],
                    z.zeta[0],
                    z.zeta[1],
                    w.size[0],
                    w.size[1],
                    w.origin[0],
                    w.origin[1],
                    w.full[0],
                    w.full[1]
                );
                let _ = writeln!(
                    s,
                    "slice evaluation: {} (window ≤ {}×{}; est. {:.2} MFLOP/slice zero-pad, {:.2} chirp-z)",
                    match z.eval {
                        SliceEval::ChirpZ => "chirp-z on the window",
                        _ => "zero padding",
                    },
                    z.window[0],
                    z.window[1],
                    z.flops[0] / 1e6,
                    z.flops[1] / 1e6
                );
            }
            (SliceStage::Points(p), _) => {
                let m = [p.n_fast, p.n_slow].map(|n| next_smooth(((p.sigma * n as f64) - 1e-9).ceil() as usize));
                let _ = writeln!(
                    s,
                    "slice evaluation: at each pixel's ray crossing: {}×{} stored → deapodized grid {}×{} (σ ≥ {}), {}×{} ES taps{}",
                    k.n_i(),
                    k.n_j(),
                    m[0],
                    m[1],
                    p.sigma,
                    p.width,
                    p.width,
                    if self.comp.space_skip {
                        if self.comp.iso.is_some() {
                            "; empty-space skipping (crossings bounded away from the iso value)"
                        } else {
                            "; empty-space skipping (crossings bounded inside transparent values)"
                        }
                    } else {
                        ""
                    }
                );
            }
            _ => {
                let _ = writeln!(
                    s,
                    "slice evaluation: at each pixel's ray crossing with the {} kernel on the stored slices",
                    self.resampler.name()
                );
            }
        }
        if let Some(l) = self.lod() {
            let _ = writeln!(s, "{}", l.describe());
        }
        let _ = writeln!(
            s,
            "gradients: {}; K stage: {} (band {} rows); slice store {} in {}; {} slices in flight",
            if self.comp.need_gradient { "yes" } else { "no" },
            if self.k_stage.k_pad() == k.k_pad() { "resampled pencils" } else { "stored slices (identity)" },
            self.k_stage.band(),
            format_bytes(self.k_stage.store_bytes()),
            if self.k_stage.in_ram() { "RAM" } else { "a scratch file" },
            self.memory.in_flight
        );
        for p in &self.memory.phases {
            let _ = writeln!(s, "memory, {}: {}", p.name, format_bytes(p.total()));
            for i in &p.items {
                let _ = writeln!(s, "    {:>10}  {}", format_bytes(i.bytes), i.what);
            }
        }
        let _ = writeln!(s, "peak (planned): {} of --mem {}", format_bytes(self.memory.peak), format_bytes(self.mem));
        s
    }
}

/// The 4EF path's zoomed slice grid and intermediate image: slice sizes by zero padding (or the
/// requested zoom itself for the chirp-z), the window of the sheared, zoomed volume the picture
/// needs, and the slice evaluation chosen by its FLOP estimate.
fn zoomed_layout(
    geom: &StoredGeom,
    cam: &Camera,
    fac: &Factorization,
    opts: &RenderOptions,
    need_gradient: bool,
) -> Result<(ZoomedGrid, WarpLayout)> {
    let perm = fac.perm;
    let (n_i, n_j) = (geom.dims[perm[0]], geom.dims[perm[1]]);
    let (m_i, m_j) = match opts.zoom_in {
        ZoomIn::Warp => (n_i, n_j),
        ZoomIn::Slices => {
            let target = |n: usize, axis: usize| -> Result<usize> {
                let t = (n as f64 * opts.view.zoom * geom.spacing[axis] / cam.s).round().max(1.0);
                if !(t <= MAX_SLICE_SIDE as f64) {
                    return Err(Error::usage(format!(
                        "--zoom {} makes slices of {t} pixels (at most {MAX_SLICE_SIDE}); use --zoom-in warp or a smaller zoom",
                        opts.view.zoom
                    )));
                }
                Ok(fast_slice_len(t as usize, n))
            };
            (target(n_i, perm[0])?, target(n_j, perm[1])?)
        }
    };
    let ext = fac.extent(geom);
    let a = fac.intermediate_from_image(cam, geom);
    // The intermediate image for slice zooms ζ: the full extent, the window the picture needs
    // (origin, size) and the map from image to window pixels.
    let layout = |zeta: [f64; 2]| -> Result<WarpLayout> {
        let full_f = [zeta[0] * ext[0] + 1e-9, zeta[1] * ext[1] + 1e-9];
        if !full_f.iter().all(|v| v.is_finite() && *v < (MAX_SLICE_SIDE as f64) * 4.0) {
            return Err(Error::usage(format!(
                "--zoom {} makes an intermediate image of {:.3e} × {:.3e} pixels; use a smaller zoom",
                opts.view.zoom, full_f[0], full_f[1]
            )));
        }
        let full = [full_f[0].floor() as usize + 1, full_f[1].floor() as usize + 1];
        let full_from_image = [
            [a[0][0] * zeta[0], a[0][1] * zeta[0], a[0][2] * zeta[0]],
            [a[1][0] * zeta[1], a[1][1] * zeta[1], a[1][2] * zeta[1]],
        ];
        let (origin, size) =
            image::intermediate_window(full_from_image, cam.width, cam.height, full, WARP_KERNEL.support());
        let mut m = full_from_image;
        m[0][2] -= origin[0] as f64;
        m[1][2] -= origin[1] as f64;
        Ok(WarpLayout { size, origin, full, intermediate_from_image: m })
    };
    let mut zeta = [m_i as f64 / n_i as f64, m_j as f64 / n_j as f64];
    let (mut m_i, mut m_j) = (m_i, m_j);
    let mut lay = layout(zeta)?;
    // The window of any slice: inside the slice grid and inside the intermediate window.
    let mut window = [m_i.min(lay.size[0]), m_j.min(lay.size[1])];
    let nfields = if need_gradient { 4 } else { 1 };
    let flops = slice_eval_costs([n_i, n_j], [m_i, m_j], window, nfields);
    let magnified = zeta[0] >= 1.0 && zeta[1] >= 1.0;
    let eval = match (opts.resampler, opts.slice_eval) {
        (Resampler::Spatial(k), SliceEval::ChirpZ) => {
            return Err(Error::usage(format!(
                "--slice-eval chirp-z is a Fourier evaluation; --resample {} uses its own kernel (drop --slice-eval)",
                k.name()
            )))
        }
        (Resampler::Spatial(_), _) | (_, SliceEval::ZeroPad) => SliceEval::ZeroPad,
        (_, SliceEval::ChirpZ) if !magnified => {
            return Err(Error::usage(format!(
                "--slice-eval chirp-z magnifies only; this view has slice zooms {:.4} × {:.4} (use auto or zero-pad)",
                zeta[0], zeta[1]
            )))
        }
        (_, SliceEval::ChirpZ) => SliceEval::ChirpZ,
        // the chirp-z must win clearly: zero padding is exact on its grid and has no kernel set-up
        (_, SliceEval::Auto) if magnified && flops[1] < 0.8 * flops[0] => SliceEval::ChirpZ,
        (_, SliceEval::Auto) => SliceEval::ZeroPad,
    };
    // The chirp-z evaluates any grid: use the requested zoom itself instead of the FFT-friendly
    // padded length (m = ⌈ζN⌉ is then only the extent of the slice grid).
    let exact = [0, 1].map(|t| opts.view.zoom * geom.spacing[perm[t]] / cam.s);
    if eval == SliceEval::ChirpZ && opts.zoom_in == ZoomIn::Slices && exact.iter().all(|&z| z >= 1.0) {
        zeta = exact;
        m_i = ((zeta[0] * n_i as f64) - 1e-9).ceil().max(1.0) as usize;
        m_j = ((zeta[1] * n_j as f64) - 1e-9).ceil().max(1.0) as usize;
        lay = layout(zeta)?;
        window = [m_i.min(lay.size[0]), m_j.min(lay.size[1])];
    }
    Ok((ZoomedGrid { m: [m_i, m_j], zeta, eval, window, flops }, lay))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::is_smooth;

    #[test]
    fn fast_slice_len_stays_in_its_window() {
        for n in [1usize, 2, 3, 5, 41, 45, 84, 512] {
            for t in [1usize, 2, 7, n / 2 + 1, n, n + 1, 3 * n, 10 * n, 450] {
                let m = fast_slice_len(t, n);
                assert!(is_smooth(m), "{m}");
                assert!(
                    m as f64 >= 0.98 * t as f64 - 1e-9
                        && m as f64 <= (1.25 * t as f64).ceil().max(next_smooth(t) as f64)
                );
                if t >= n {
                    assert!(m >= n, "t {t} n {n}: {m} drops stored frequencies");
                }
            }
        }
        // the standard scene's 450 (= 2·3²·5², a slow FFT) becomes 448 (= 2⁶·7)
        assert_eq!(fast_slice_len(450, 45), 448);
        assert_eq!(fast_slice_len(512, 512), 512);
    }
}
