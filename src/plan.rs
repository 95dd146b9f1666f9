//! RenderPlan: everything a view needs, computed once and printable (`--print-plan`), before any I/O or
//! FFT. Consumes the stored geometry and the render options; produces the factorization, every FFT
//! length, the slice range, the true step, the intermediate image, and the memory of each phase
//! checked against `--mem`. Execution (`render`) takes the plan by reference.

use crate::budget::{bytes, Phase};
use crate::factor::{Factorization, StoredGeom};
use crate::resample::Kernel;
use crate::spectral::next_smooth;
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

/// Where the zoom happens (thesis §6.2.5): on the slices (zero padding, the default) or in the warp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ZoomIn {
    Slices,
    Warp,
}

/// How the Fourier slice stage evaluates each slice on the zoomed grid.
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
    /// Distance between samples along a ray, in units of the smallest spacing.
    pub step: f64,
    /// Iso-surface value (original units): the shaded first crossing; None = direct volume rendering.
    pub iso: Option<f64>,
    pub shading: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    pub resampler: Resampler,
    pub zoom_in: ZoomIn,
    /// How the Fourier slice stage evaluates slices (Auto for the spatial resamplers; ChirpZ is an error there).
    pub slice_eval: SliceEval,
    /// Peak resident memory budget of the whole process, bytes.
    pub mem: u64,
    /// Worker threads (0 = all cores). Never changes the output.
    pub threads: usize,
}

/// Largest number of resampled slices we accept (K′); beyond it the step is absurdly small.
pub const MAX_SLICES: usize = 1 << 20;
/// Largest padded slice side (I′, J′).
pub const MAX_SLICE_SIDE: usize = 1 << 16;

/// The warp's reconstruction kernel (its support decides which intermediate pixels matter).
pub const WARP_KERNEL: Kernel = Kernel::Cubic4ef;

/// The centres of an `out_w × out_h` image's corner pixels (0.5 … size − 0.5) mapped by `a` into
/// intermediate pixels, in order around the image: the parallelogram the warp reads.
pub fn image_corners(a: [[f64; 3]; 2], out_w: usize, out_h: usize) -> [[f64; 2]; 4] {
    let map = |x: f64, y: f64| [a[0][0] * x + a[0][1] * y + a[0][2], a[1][0] * x + a[1][1] * y + a[1][2]];
    let (x0, x1, y0, y1) = (0.5, out_w as f64 - 0.5, 0.5, out_h as f64 - 0.5);
    [map(x0, y0), map(x1, y0), map(x1, y1), map(x0, y1)]
}

/// The part of the full intermediate image (the sheared, zoomed volume, `full` = [w, h]) that the
/// warp reads for an `out_w × out_h` image under `a` (full intermediate pixels = a·(x, y, 1)): the
/// bounding box of the output parallelogram widened by the kernel support `s` and one pixel,
/// clipped to the full image. Returns (origin, size); an empty box becomes 1×1 at the origin.
fn intermediate_window(
    a: [[f64; 3]; 2],
    out_w: usize,
    out_h: usize,
    full: [usize; 2],
    s: usize,
) -> ([i64; 2], [usize; 2]) {
    let corners = image_corners(a, out_w, out_h);
    let mut origin = [0i64; 2];
    let mut size = [1usize; 2];
    for t in 0..2 {
        let lo = corners.iter().map(|c| c[t]).fold(f64::INFINITY, f64::min);
        let hi = corners.iter().map(|c| c[t]).fold(f64::NEG_INFINITY, f64::max);
        if !(lo.is_finite() && hi.is_finite()) {
            size[t] = full[t];
            continue;
        }
        let m = s as f64 + 1.0;
        let a0 = (lo - m).floor().max(0.0).min(full[t] as f64);
        let a1 = ((hi + m).ceil() + 1.0).min(full[t] as f64).max(0.0);
        if a1 > a0 {
            origin[t] = a0 as i64;
            size[t] = (a1 - a0) as usize;
        }
    }
    (origin, size)
}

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

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MemoryPlan {
    /// J-rows of the K stage processed per band.
    pub k_band: usize,
    /// The K-stage output (density and ∂K spectra of the used slices) is kept in RAM (else in a scratch file).
    pub slices_in_ram: bool,
    pub slice_store_bytes: u64,
    /// Slices computed in parallel per batch in the slice stage.
    pub batch: usize,
    pub phases: Vec<Phase>,
    pub peak: u64,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct RenderPlan {
    #[serde(skip)]
    pub geom: StoredGeom,
    #[serde(skip)]
    pub cam: Camera,
    #[serde(skip)]
    pub fac: Factorization,
    pub resampler: Resampler,
    pub k_axis: usize,
    /// World axes of I, J, K.
    pub perm: [usize; 3],
    pub shear: [f64; 2],
    pub front_to_back_increasing_k: bool,
    /// Stored length along K, and the resampled count K′ (2,3,5,7-smooth).
    pub n_k: usize,
    pub k_pad: usize,
    /// The resampled slices m in [first, end) whose position lies inside the original extent.
    pub slice_first: usize,
    pub slice_end: usize,
    /// Stored sizes along I and J (the I axis is halved in the K-stage slices).
    pub n_i: usize,
    pub n_j: usize,
    /// Half bins along I: n_i/2 + 1.
    pub h_i: usize,
    /// Padded slice sizes I′, J′ and the exact zooms ζ = I′/N_I, J′/N_J (zero padding; the warp
    /// compensates ζ against the requested zoom). With the chirp-z, ζ is the requested zoom itself
    /// and I′ = ⌈ζ·N_I⌉ only the extent of the slice grid.
    pub m_i: usize,
    pub m_j: usize,
    pub zeta: [f64; 2],
    /// Intermediate image size (pixels): the window of the sheared, zoomed volume the picture needs.
    pub inter_w: usize,
    pub inter_h: usize,
    /// Position of the window's pixel (0, 0) in the full intermediate image (the zoomed volume's
    /// extent, `inter_full`): a zoomed-in view keeps only what it shows.
    pub inter_origin: [i64; 2],
    pub inter_full: [usize; 2],
    /// The Fourier slice evaluation chosen for this view (ZeroPad or ChirpZ, never Auto), and the
    /// largest window (columns, rows) of a slice it is asked for.
    pub slice_eval: SliceEval,
    pub slice_window: [usize; 2],
    /// Estimated FLOPs per slice of [zero padding, chirp-z] (see [`slice_eval_costs`]).
    pub slice_eval_flops: [f64; 2],
    /// Final image size.
    pub width: usize,
    pub height: usize,
    /// intermediate pixel = A · (x, y, 1) for image position (x, y).
    pub intermediate_from_image: [[f64; 3]; 2],
    /// True world distance between samples along a ray, and its ratio to the unit step s.
    pub step_world: f64,
    pub step_ratio: f64,
    pub iso: Option<f64>,
    pub shading: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    /// Gradients are computed (shading, iso normals or the normal AOV need them).
    pub need_gradient: bool,
    pub threads: usize,
    pub mem: u64,
    pub memory: MemoryPlan,
}

impl RenderPlan {
    pub fn new(geom: &StoredGeom, opts: &RenderOptions) -> Result<RenderPlan> {
        if !(opts.step.is_finite() && opts.step > 0.0) {
            return Err(Error::usage(format!("--step {} must be a positive number", opts.step)));
        }
        let cam = Camera::new(&opts.view, &geom.volume_box())?;
        let fac = Factorization::new(&cam, geom);
        let perm = fac.perm;
        let k_axis = perm[2];
        let n_k = geom.dims[k_axis];
        // K′ = N_K · s_K / (step · s · |d_K|)  (NUMERICS §7), then smooth; the true step follows from it.
        let world_per_k = fac.world_step_per_k(geom, &cam);
        let k_target = (n_k as f64 * world_per_k / (opts.step * cam.s)).round().max(1.0);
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
        // Slices inside the original extent [b, b + K_orig − 1] (positions m·N_K/K′).
        let b_k = geom.border[k_axis] as f64;
        let last = b_k + geom.dims_orig[k_axis] as f64 - 1.0;
        let r = k_pad as f64 / n_k as f64;
        let slice_first = ((b_k * r) - 1e-9).ceil().max(0.0) as usize;
        let slice_end = (((last * r) + 1e-9).floor() as usize + 1).min(k_pad);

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
        let a = fac.intermediate_from_image(&cam, geom);
        // The intermediate image for slice zooms ζ: the full extent, the window the picture needs
        // (origin, size) and the map from image to window pixels.
        let layout = |zeta: [f64; 2]| {
            let full = [(zeta[0] * ext[0] + 1e-9).floor() as usize + 1, (zeta[1] * ext[1] + 1e-9).floor() as usize + 1];
            let full_from_image = [
                [a[0][0] * zeta[0], a[0][1] * zeta[0], a[0][2] * zeta[0]],
                [a[1][0] * zeta[1], a[1][1] * zeta[1], a[1][2] * zeta[1]],
            ];
            let (origin, size) =
                intermediate_window(full_from_image, cam.width, cam.height, full, WARP_KERNEL.support());
            let mut m = full_from_image;
            m[0][2] -= origin[0] as f64;
            m[1][2] -= origin[1] as f64;
            (full, origin, size, m)
        };
        let mut zeta = [m_i as f64 / n_i as f64, m_j as f64 / n_j as f64];
        let (mut m_i, mut m_j) = (m_i, m_j);
        let (mut inter_full, mut inter_origin, [mut inter_w, mut inter_h], mut intermediate_from_image) = layout(zeta);
        let need_gradient = opts.shading || opts.aov_normal;
        let h_i = n_i / 2 + 1;
        // The window of any slice: inside the slice grid and inside the intermediate window.
        let mut slice_window = [m_i.min(inter_w), m_j.min(inter_h)];
        let nfields = if need_gradient { 4 } else { 1 };
        let slice_eval_flops = slice_eval_costs([n_i, n_j], [m_i, m_j], slice_window, nfields);
        let magnified = zeta[0] >= 1.0 && zeta[1] >= 1.0;
        let slice_eval = match (opts.resampler, opts.slice_eval) {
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
            (_, SliceEval::Auto) if magnified && slice_eval_flops[1] < 0.8 * slice_eval_flops[0] => SliceEval::ChirpZ,
            (_, SliceEval::Auto) => SliceEval::ZeroPad,
        };
        // The chirp-z evaluates any grid: use the requested zoom itself instead of the FFT-friendly
        // padded length (m = ⌈ζN⌉ is then only the extent of the slice grid).
        let exact = [0, 1].map(|t| opts.view.zoom * geom.spacing[perm[t]] / cam.s);
        if slice_eval == SliceEval::ChirpZ && opts.zoom_in == ZoomIn::Slices && exact.iter().all(|&z| z >= 1.0) {
            zeta = exact;
            m_i = ((zeta[0] * n_i as f64) - 1e-9).ceil().max(1.0) as usize;
            m_j = ((zeta[1] * n_j as f64) - 1e-9).ceil().max(1.0) as usize;
            (inter_full, inter_origin, [inter_w, inter_h], intermediate_from_image) = layout(zeta);
            slice_window = [m_i.min(inter_w), m_j.min(inter_h)];
        }
        let mut plan = RenderPlan {
            geom: *geom,
            cam,
            fac,
            resampler: opts.resampler,
            k_axis,
            perm,
            shear: fac.shear,
            front_to_back_increasing_k: fac.k_increasing,
            n_k,
            k_pad,
            slice_first,
            slice_end,
            n_i,
            n_j,
            h_i,
            m_i,
            m_j,
            zeta,
            inter_w,
            inter_h,
            inter_origin,
            inter_full,
            slice_eval,
            slice_window,
            slice_eval_flops,
            width: cam.width,
            height: cam.height,
            intermediate_from_image,
            step_world,
            step_ratio: step_world / cam.s,
            iso: opts.iso,
            shading: opts.shading,
            aov_normal: opts.aov_normal,
            aov_depth: opts.aov_depth,
            need_gradient,
            threads: opts.threads,
            mem: opts.mem,
            memory: MemoryPlan {
                k_band: 0,
                slices_in_ram: false,
                slice_store_bytes: 0,
                batch: 1,
                phases: vec![],
                peak: 0,
            },
        };
        plan.memory = plan.plan_memory()?;
        Ok(plan)
    }

    /// Number of slices the slice stage composites.
    pub fn slice_count(&self) -> usize {
        self.slice_end.saturating_sub(self.slice_first)
    }

    /// Stored K position of resampled slice m.
    pub fn slice_k(&self, m: usize) -> f64 {
        m as f64 * self.n_k as f64 / self.k_pad as f64
    }

    /// Number of spectral volumes the K stage produces: density, and ∂K when gradients are needed.
    pub fn k_volumes(&self) -> usize {
        if self.need_gradient {
            2
        } else {
            1
        }
    }

    /// Channels of the intermediate image: RGBA, plus iso state and AOV accumulators.
    pub fn intermediate_channels(&self) -> usize {
        let mut c = 4;
        if self.iso.is_some() {
            c += 1 + if self.need_gradient { 3 } else { 0 };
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

    /// Bytes of the K-stage boxes read for one band of `band` J-rows (K = x reads a mirror box too).
    fn k_box_bytes(&self, band: usize) -> u64 {
        let g = &self.geom;
        let hx = (g.dims[0] / 2 + 1) as u64;
        let c = 8u64;
        match self.k_axis {
            2 => bytes(&[hx, band as u64, g.dims[2] as u64, c]),
            1 => bytes(&[hx, g.dims[1] as u64, band as u64, c]),
            // direct rows y < h_i, mirrored rows y = 0 and the h_i − 1 upper partners
            _ => bytes(&[hx, 2 * self.h_i as u64, band as u64, c]),
        }
    }

    fn plan_memory(&self) -> Result<MemoryPlan> {
        let nvol = self.k_volumes() as u64;
        let used = self.slice_count() as u64;
        let c = 8u64;
        let slice_spec = bytes(&[self.h_i as u64, self.n_j as u64, c]);
        let store = bytes(&[slice_spec, used, nvol]);
        let threads = if self.threads == 0 { rayon::current_num_threads() } else { self.threads }.max(1);
        let batch = threads as u64;
        let nfields = if self.need_gradient { 4u64 } else { 1 };
        // Per slice in flight: its spectra, the real fields, and the transform's scratch (a padded
        // half-spectrum of I′/2+1 × J′ complex values is the largest piece).
        let [win_c, win_r] = self.slice_window.map(|v| v as u64);
        let per_slice = slice_spec * nvol
            + match self.slice_eval {
                SliceEval::ChirpZ => {
                    // windowed fields, the slow stage's column values, lines and factors
                    let (ni, nj) = (self.n_i as u64, self.n_j as u64);
                    let line = next_smooth((ni + win_c).max(nj + win_r) as usize) as u64;
                    let slow_fields = if self.need_gradient { 3 } else { 1 };
                    bytes(&[nfields, win_r, win_c, 4])
                        + bytes(&[slow_fields, self.h_i as u64, win_r, c])
                        + bytes(&[18 * line + 3 * (nj + 1) + 2 * (ni + 1) + win_r + 2 * win_c, c])
                }
                _ => {
                    bytes(&[nfields, win_r, self.m_i as u64, 4])
                        + bytes(&[(self.m_i / 2 + 1) as u64, self.m_j.max(self.n_j) as u64, c, 2])
                }
            };
        let slice_stage = per_slice.saturating_mul(batch);
        let inter = bytes(&[self.inter_w as u64, self.inter_h as u64, self.intermediate_channels() as u64, 4]);
        let out = bytes(&[self.width as u64, self.height as u64, self.output_channels() as u64, 4]);
        let encode = bytes(&[self.width as u64, self.height as u64, 8]);
        // K stage per J-row of a band: the box read, and the resampled pencils of the used slices.
        let k_pencil_scratch = bytes(&[self.k_pad.max(self.n_k) as u64, c, 4, threads as u64]);
        let k_row_out = bytes(&[self.h_i as u64, used, c, nvol]);
        let k_phase = |band: usize, in_ram: bool| {
            let mut p = Phase::new("K stage (pencils along the principal axis)");
            if in_ram {
                p.add("slice store (K-stage output in RAM)", store);
            }
            p.add(format!("box of {band} rows read from the file"), self.k_box_bytes(band));
            p.add("resampled pencils of the band", k_row_out.saturating_mul(band as u64));
            p.add("pencil FFT scratch", k_pencil_scratch);
            p
        };
        let slice_phase = |in_ram: bool| {
            let mut p = Phase::new("slice stage (zoom, shear, gradients, compositing)");
            if in_ram {
                p.add("slice store (K-stage output in RAM)", store);
            }
            p.add(format!("{batch} slices in flight"), slice_stage);
            p.add("intermediate image", inter);
            p.add("coverage mask (finished pixels)", bytes(&[self.inter_w as u64, self.inter_h as u64]));
            p
        };
        let mut warp = Phase::new("warp and output");
        warp.add("intermediate image", inter).add("final image", out).add("encoder buffer", encode);

        let in_ram = k_phase(1, true).total() <= self.mem && slice_phase(true).total() <= self.mem;
        let k1 = k_phase(1, in_ram);
        k1.check(self.mem)?;
        slice_phase(in_ram).check(self.mem)?;
        warp.check(self.mem)?;
        // The largest band that fits; more rows per band means fewer, longer reads.
        let mut band = 1usize;
        while band < self.n_j && k_phase((band * 2).min(self.n_j), in_ram).total() <= self.mem {
            band = (band * 2).min(self.n_j);
        }
        let phases = vec![k_phase(band, in_ram), slice_phase(in_ram), warp];
        let peak = phases.iter().map(|p| p.total()).max().unwrap_or(0);
        Ok(MemoryPlan {
            k_band: band,
            slices_in_ram: in_ram,
            slice_store_bytes: store,
            batch: batch as usize,
            phases,
            peak,
        })
    }

    /// Human-readable plan for `--print-plan`.
    pub fn describe(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let ax = ["x", "y", "z"];
        let _ = writeln!(s, "resampler: {}", self.resampler.name());
        let _ = writeln!(
            s,
            "principal axis K = {} (I = {}, J = {}), shear ({:.6}, {:.6}), front to back: {} k",
            ax[self.k_axis],
            ax[self.perm[0]],
            ax[self.perm[1]],
            self.shear[0],
            self.shear[1],
            if self.front_to_back_increasing_k { "increasing" } else { "decreasing" }
        );
        let _ = writeln!(
            s,
            "K: {} stored → {} resampled slices, {} inside the volume (m = {}..{}), true step {:.6} (ratio {:.6})",
            self.n_k,
            self.k_pad,
            self.slice_count(),
            self.slice_first,
            self.slice_end,
            self.step_world,
            self.step_ratio
        );
        let _ = writeln!(
            s,
            "slices: {}×{} stored → {}×{} padded (zoom {:.6}, {:.6}); intermediate {}×{} at ({}, {}) of {}×{}; image {}×{}",
            self.n_i,
            self.n_j,
            self.m_i,
            self.m_j,
            self.zeta[0],
            self.zeta[1],
            self.inter_w,
            self.inter_h,
            self.inter_origin[0],
            self.inter_origin[1],
            self.inter_full[0],
            self.inter_full[1],
            self.width,
            self.height
        );
        let _ = writeln!(
            s,
            "slice evaluation: {} (window ≤ {}×{}; est. {:.2} MFLOP/slice zero-pad, {:.2} chirp-z)",
            match self.slice_eval {
                SliceEval::ChirpZ => "chirp-z on the window",
                _ => "zero padding",
            },
            self.slice_window[0],
            self.slice_window[1],
            self.slice_eval_flops[0] / 1e6,
            self.slice_eval_flops[1] / 1e6
        );
        let _ = writeln!(
            s,
            "gradients: {}; K-stage band {} rows; slice store {} in {}",
            if self.need_gradient { "yes" } else { "no" },
            self.memory.k_band,
            crate::util::format_bytes(self.memory.slice_store_bytes),
            if self.memory.slices_in_ram { "RAM" } else { "a scratch file" }
        );
        for p in &self.memory.phases {
            let _ = writeln!(s, "memory, {}: {}", p.name, crate::util::format_bytes(p.total()));
            for i in &p.items {
                let _ = writeln!(s, "    {:>10}  {}", crate::util::format_bytes(i.bytes), i.what);
            }
        }
        let _ = writeln!(
            s,
            "peak (planned): {} of --mem {}",
            crate::util::format_bytes(self.memory.peak),
            crate::util::format_bytes(self.mem)
        );
        s
    }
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
