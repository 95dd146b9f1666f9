//! The exact image (`--warp exact`, #10): every slice is evaluated where each pixel's own ray
//! crosses it and the samples are composited straight into the picture — no intermediate image,
//! no image warp. Consumes the plan's per-pixel [`Rays`] and a [`PointSource`] (Fourier: the
//! deapodized grid and ES taps of `spectral::points`; the spatial kernels, `render::spatial`; the
//! exact function, [`AnalyticPoints`]); produces, through [`ExactWork`], the slice stage's work.
//!
//! For the slice at stored K position k the ray of pixel (X, Y) = (p_x + ½, p_y + ½) crosses it at
//! o + λ·δ with λ = (k − o_K)/δ_K. The crossing counts when it lies inside the box of the original
//! voxel centres (and, in perspective, in front of the eye). The pixels of one image row whose
//! crossing counts form one interval (each bound is a half-plane in (X, Y)), found per row in
//! O(1). In iso mode the density is evaluated at every crossing, the gradient only at a hit: at the
//! two bracketing crossings (this slice and the previous one), interpolated to the root.

use crate::plan::ISO_HISTORY;
use crate::plan::{Rays, RenderPlan};
use crate::render::composite::{Compositor, OPAQUE};
use crate::render::coverage::Coverage;
use crate::render::slicestage::{SliceWork, WaveSlice};
use crate::render::slicestore::SliceStore;
use crate::spectral::points::{PointPlan, WindowBounds};
use crate::spectral::slice2d::{SliceFields, SliceOut};
use crate::synth::Field;
use crate::{Result, C32};
use glam::Vec3;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Tolerance of the inside test, in stored samples (the same the tests' reference uses).
const INSIDE_TOL: f64 = 1e-9;

/// Crossings of one image row evaluated together ([`PointSource::sample_many`]).
const BATCH: usize = 32;

/// Values of one crossing: density (mean removed) and, when asked, the derivatives per stored
/// sample along I, J, K.
#[derive(Clone, Copy, Debug, Default)]
pub struct Sample {
    pub d: f32,
    pub g: [f32; 3],
}

/// Evaluates slices at arbitrary points (I, J in stored index units).
pub trait PointSource: Sync {
    /// What an evaluated slice holds.
    type Grid: Send + Sync + Default;
    fn scratch(&self) -> Vec<C32>;
    /// Prepares slice m (stored K position k) for points whose J coordinate lies in `j_range`
    /// (stored units; only the needed part need be computed). Returns false if nothing is needed.
    fn prepare(
        &self,
        m: usize,
        k: f64,
        j_ranges: &[[f64; 2]],
        grid: &mut Self::Grid,
        scratch: &mut Vec<C32>,
    ) -> Result<()>;
    /// The density at (i, j) of a prepared slice; with `grad`, also the three derivatives.
    fn sample(&self, grid: &Self::Grid, i: f64, j: f64, grad: bool) -> Sample;
    /// [`sample`](Self::sample) at every point `[i, j]` of `pts` into `out`: the same values.
    fn sample_many(&self, grid: &Self::Grid, pts: &[[f64; 2]], grad: bool, out: &mut [Sample]) {
        for (o, p) in out.iter_mut().zip(pts) {
            *o = self.sample(grid, p[0], p[1], grad);
        }
    }
    /// After `prepare`: bounds the density `sample(grid, i, j, _).d` returns (rounding included)
    /// per region of the slice, and keeps `class` of each region's bounds [lo, hi] for
    /// [`skip_class`](Self::skip_class) (until the grid is prepared again).
    fn prepare_bounds(&self, _grid: &mut Self::Grid, _class: &dyn Fn([f64; 2]) -> u8) {}
    /// The class of the bounds of the density at (i, j), or [`NO_BOUNDS`] (then the crossing is
    /// evaluated).
    fn skip_class(&self, _grid: &Self::Grid, _i: f64, _j: f64) -> u8 {
        NO_BOUNDS
    }
}

/// Classes of a crossing's density bounds ([`PointSource::skip_class`]): none known; known but
/// deciding nothing; below (above) the iso value; transparent in the transfer function.
pub const NO_BOUNDS: u8 = 0;
const UNDECIDED: u8 = 1;
const BELOW: u8 = 2;
const ABOVE: u8 = 3;
const TRANSPARENT: u8 = 4;

/// What the iso state channel holds for a crossing that was not evaluated because its density
/// bounds lie below (above) the iso value: the next evaluated crossing re-evaluates it only if
/// the ray crossed the surface in between (see [`ExactWork`]'s compositing).
const SKIPPED_BELOW: f32 = f32::NEG_INFINITY;
const SKIPPED_ABOVE: f32 = f32::INFINITY;

/// The per-slice geometry of the crossings: the original extent in stored I, J and the K position.
struct Crossing {
    k: f64,
    lo: [f64; 2],
    hi: [f64; 2],
}

/// One slice of a wave being composited: its crossing geometry, the image rows it may touch, its
/// grid and the kept previous slices' (most recent first).
struct SliceRows<'b, G> {
    c: Crossing,
    rows: Range<usize>,
    grid: &'b G,
    prev_c: Vec<(Crossing, &'b G)>,
}

/// Points of an iso hit's gradient stencil: the crossings at slices m−P … m+P−1 around a root
/// between slices m−1 and m (P = [`ISO_HISTORY`]).
const STENCIL: usize = 2 * ISO_HISTORY;

/// An iso hit waiting for the gradients at the crossings after it.
#[derive(Clone, Debug)]
struct Pending {
    x: usize,
    /// The root, in slice steps after the crossing at m−1.
    s: f32,
    depth: f32,
    view: Vec3,
    /// Gradients (I, J, K per stored sample) at consecutive stencil positions `lo`, lo + 1, …
    /// (position 0 is the crossing at m−1).
    g: [[f32; 3]; STENCIL],
    lo: i32,
    n: usize,
}

impl Pending {
    /// The gradient at the root: the Lagrange interpolant through the collected points.
    fn gradient(&self) -> [f32; 3] {
        let x = self.s as f64;
        let mut out = [0.0f64; 3];
        for a in 0..self.n {
            let xa = (self.lo + a as i32) as f64;
            let mut l = 1.0;
            for b in 0..self.n {
                if b != a {
                    let xb = (self.lo + b as i32) as f64;
                    l *= (x - xb) / (xa - xb);
                }
            }
            for c in 0..3 {
                out[c] += l * self.g[a][c] as f64;
            }
        }
        out.map(|v| v as f32)
    }
}

/// The root s ∈ [0, 1] of the cubic Hermite interpolant of the density between two crossings
/// (values v0, v1 and derivatives per slice step d0, d1), by safeguarded bisection on the bracket
/// the sign change guarantees; O(h⁴) where the linear root is O(h²).
fn hermite_root(v0: f64, v1: f64, d0: f64, d1: f64) -> f64 {
    let f = |s: f64| {
        let (s2, s3) = (s * s, s * s * s);
        (2.0 * s3 - 3.0 * s2 + 1.0) * v0 + (s3 - 2.0 * s2 + s) * d0 + (-2.0 * s3 + 3.0 * s2) * v1 + (s3 - s2) * d1
    };
    if v0 == 0.0 {
        return 0.0;
    }
    let (mut a, mut b) = (0.0f64, 1.0f64);
    let neg0 = v0 < 0.0;
    for _ in 0..40 {
        let m = 0.5 * (a + b);
        if (f(m) < 0.0) == neg0 {
            a = m
        } else {
            b = m
        }
    }
    0.5 * (a + b)
}

/// The ray parameter λ and the crossing (i, j) of pixel position (x, y) of `rays` with the plane at
/// k, for the stored axes `perm` (None behind a perspective eye or on a ray parallel to the slices).
#[inline]
fn cross(rays: &Rays, perm: [usize; 3], x: f64, y: f64, k: f64) -> Option<(f64, f64, f64)> {
    let o = rays.origin_at(x, y);
    let d = rays.dir_at(x, y);
    let dk = d[perm[2]];
    if dk == 0.0 {
        return None;
    }
    let lam = (k - o[perm[2]]) / dk;
    if rays.perspective && !(lam > 0.0) {
        return None;
    }
    Some((lam, o[perm[0]] + lam * d[perm[0]], o[perm[1]] + lam * d[perm[1]]))
}

/// [`cross`] for the pixels `xs` of row position y, one per entry of `lam`, `i`, `j` (as long as
/// `xs`): the same operations in the same order (so the same bits), in a loop without branches
/// that the compiler vectorises; λ is NaN where `cross` answers None.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn cross_row(rays: &Rays, perm: [usize; 3], xs: &[u32], y: f64, k: f64, lam: &mut [f64], i: &mut [f64], j: &mut [f64]) {
    let (o, d) = (&rays.origin, &rays.dir);
    // the affine coefficients of each stored axis (see `plan::image::at`)
    let co = |a: &[[f64; 3]; 3], t: usize| [a[0][perm[t]], a[1][perm[t]], a[2][perm[t]]];
    let (oi, oj, ok) = (co(o, 0), co(o, 1), co(o, 2));
    let (di, dj, dk) = (co(d, 0), co(d, 1), co(d, 2));
    let persp = rays.perspective;
    let n = xs.len();
    let (lam, i, j) = (&mut lam[..n], &mut i[..n], &mut j[..n]);
    for q in 0..n {
        let x = xs[q] as f64 + 0.5;
        let at = |a: [f64; 3]| a[0] + x * a[1] + y * a[2];
        let dkx = at(dk);
        let l = (k - at(ok)) / dkx;
        let none = (dkx == 0.0) | (persp & !(l > 0.0));
        lam[q] = if none { f64::NAN } else { l };
        i[q] = at(oi) + l * at(di);
        j[q] = at(oj) + l * at(dj);
    }
}

/// [`cross_row`] compiled for AVX: the same operations (AVX without FMA rounds every one as SSE2
/// does), four lanes wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[allow(clippy::too_many_arguments)]
unsafe fn cross_row_avx(
    rays: &Rays,
    perm: [usize; 3],
    xs: &[u32],
    y: f64,
    k: f64,
    lam: &mut [f64],
    i: &mut [f64],
    j: &mut [f64],
) {
    cross_row(rays, perm, xs, y, k, lam, i, j)
}

/// The exact image's slice work over any point source.
pub struct ExactWork<'a, S: PointSource> {
    pub plan: &'a RenderPlan,
    pub rays: &'a Rays,
    pub src: &'a S,
    pub comp: &'a Compositor,
    /// Iso hits waiting for later crossings, per image row (each row's list is touched only by the
    /// task compositing that row, in slice order).
    pending: Vec<Mutex<Vec<Pending>>>,
    /// Empty-space skipping so far: crossings whose bounds were tested, and those skipped (they
    /// decide only whether a slice's bounds are worth computing; never what a pixel gets).
    tested: AtomicU64,
    skipped: AtomicU64,
    /// The CPU has AVX: [`cross_row`] runs four pixels per instruction.
    avx: bool,
}

/// Skipping is tried on a slice while at least this fraction of the tested crossings was skipped
/// (a test costs about a fifth of an evaluation), and on every [`SKIP_PROBE`]-th slice anyway.
const SKIP_WORTH: f64 = 0.25;
const SKIP_PROBE: usize = 16;

/// An evaluated slice of the exact image.
#[derive(Default)]
pub struct ExactBuf<G> {
    m: usize,
    grid: G,
}

impl<'a, S: PointSource> ExactWork<'a, S> {
    /// None when the plan has no exact image stage.
    pub fn new(plan: &'a RenderPlan, src: &'a S, comp: &'a Compositor) -> Option<ExactWork<'a, S>> {
        let rays = plan.rays()?;
        let pending = (0..rays.height).map(|_| Mutex::new(Vec::new())).collect();
        #[cfg(target_arch = "x86_64")]
        let avx = std::arch::is_x86_feature_detected!("avx");
        #[cfg(not(target_arch = "x86_64"))]
        let avx = false;
        let (tested, skipped) = (AtomicU64::new(0), AtomicU64::new(0));
        Some(ExactWork { plan, rays, src, comp, pending, tested, skipped, avx })
    }

    /// Crossings tested by their density bounds so far, and those skipped.
    pub fn skip_counts(&self) -> [u64; 2] {
        [self.tested.load(Ordering::Relaxed), self.skipped.load(Ordering::Relaxed)]
    }

    /// Shades a completed hit into its pixel.
    fn settle(&self, px: &mut [f32], p: &Pending) {
        let g = self.comp.world_gradient(p.gradient());
        self.comp.iso_shade(px, Some(g), p.depth, p.view);
        px[self.comp.ch_iso + 1] = 0.0;
    }

    fn crossing(&self, m: usize) -> Crossing {
        let g = self.plan.geom();
        let perm = self.plan.perm();
        let ext = |t: usize| {
            let a = perm[t];
            let b = g.border[a] as f64;
            (b, b + g.dims_orig[a] as f64 - 1.0)
        };
        let (li, hi_i) = ext(0);
        let (lj, hj) = ext(1);
        Crossing { k: self.plan.slice_k(m), lo: [li, lj], hi: [hi_i, hj] }
    }

    /// The ray parameter λ and the crossing (i, j) of pixel position (x, y) with the plane at k
    /// (None behind a perspective eye or on a ray parallel to the slices).
    #[inline]
    fn cross(&self, x: f64, y: f64, k: f64) -> Option<(f64, f64, f64)> {
        cross(self.rays, self.plan.perm(), x, y, k)
    }

    /// One image row y (`row`: its accumulators; `drow`: its pixels finished before the group) of
    /// one slice's compositing (see [`SliceWork::composite`]).
    fn composite_row(&self, sl: &SliceRows<'_, S::Grid>, y: usize, row: &mut [f32], drow: &[u8]) {
        let (c, grid, prev_c) = (&sl.c, sl.grid, &sl.prev_c);
        let comp = self.comp;
        let nch = comp.nch;
        let grad = comp.need_gradient;
        let persp = self.rays.perspective;
        // skipping needs (in iso mode) the previous slice kept: the gradient stencil's history
        let skip_bounds = self.plan.comp().space_skip && (comp.iso.is_none() || self.history() >= 1);
        // perspective: each ray's step relative to the plan's (the flattest ray's)
        let perm = self.plan.perm();
        let k_step = self.plan.samples().n_k() as f64 / self.plan.samples().k_pad() as f64;
        let step_plan = self.plan.comp().step_world;
        let Some(span) = self.row_span(c, y) else { return };
        let yc = y as f64 + 0.5;
        let (mut tested, mut skipped) = (0u64, 0u64);
        // The crossings to evaluate, gathered in groups of BATCH and evaluated together
        // (`PointSource::sample_many`: the same values, with the sums of neighbouring
        // points overlapped), then composited pixel by pixel in the same order.
        let mut xs = [0usize; BATCH];
        let mut lams = [0.0f64; BATCH];
        let mut pts = [[0.0f64; 2]; BATCH];
        let mut samples = [Sample::default(); BATCH];
        // the chunk's unfinished pixels, and their λ, i and j (`cross_row`)
        let mut open = [0u32; BATCH];
        let (mut ray_lam, mut ray_i, mut ray_j) = ([0.0f64; BATCH], [0.0f64; BATCH], [0.0f64; BATCH]);
        for x0 in span.clone().step_by(BATCH) {
            let x1 = (x0 + BATCH).min(span.end);
            // (without branches: finished pixels lie in holes of every size)
            let mut n_open = 0;
            for x in x0..x1 {
                open[n_open] = x as u32;
                n_open += usize::from(drow[x] == 0 && !(row[x * nch + 3] >= OPAQUE));
            }
            let open = &open[..n_open];
            self.cross_row(open, yc, c.k, &mut ray_lam[..n_open], &mut ray_i, &mut ray_j);
            let mut n = 0;
            for (q, &x) in open.iter().enumerate() {
                let x = x as usize;
                let px = &mut row[x * nch..(x + 1) * nch];
                let (lam, i, j) = (ray_lam[q], ray_i[q], ray_j[q]);
                // (a NaN λ: no crossing; a NaN coordinate fails the test too)
                if lam.is_nan() || !Self::inside(c, i, j) {
                    continue;
                }
                match comp.iso {
                    Some(iso) => {
                        let ci = comp.ch_iso;
                        if px[ci + 1] != 0.0 {
                            // a pending hit: one more stencil point
                            let mut list = self.pending[y].lock().expect("pending lock");
                            if let Some(q) = list.iter().position(|p| p.x == x) {
                                let p = &mut list[q];
                                p.g[p.n] = self.src.sample(grid, i, j, true).g;
                                p.n += 1;
                                if p.lo + p.n as i32 == ISO_HISTORY as i32 + 1 {
                                    let p = list.swap_remove(q);
                                    self.settle(px, &p);
                                }
                            }
                            continue;
                        }
                        // Empty-space skipping: a crossing whose density bounds lie on the
                        // previous crossing's side of the iso value cannot be a hit; it is
                        // marked, not evaluated. (Bounds are decided per crossing, whatever
                        // the coverage or the thread, so the output stays deterministic.)
                        if skip_bounds {
                            let prev = px[ci];
                            let class = self.src.skip_class(grid, i, j);
                            if class != NO_BOUNDS {
                                tested += 1;
                                if class == BELOW && !(prev >= iso) {
                                    px[ci] = SKIPPED_BELOW;
                                    skipped += 1;
                                    continue;
                                }
                                if class == ABOVE && !(prev <= iso) {
                                    px[ci] = SKIPPED_ABOVE;
                                    skipped += 1;
                                    continue;
                                }
                            }
                        }
                    }
                    None => {
                        // Empty-space skipping: a crossing whose density bounds lie where the
                        // transfer function is transparent adds nothing (`dvr` returns at
                        // a zero opacity), so it is not evaluated.
                        if skip_bounds {
                            let class = self.src.skip_class(grid, i, j);
                            if class != NO_BOUNDS {
                                tested += 1;
                                if class == TRANSPARENT {
                                    skipped += 1;
                                    continue;
                                }
                            }
                        }
                    }
                }
                xs[n] = x;
                lams[n] = lam;
                pts[n] = [i, j];
                n += 1;
            }
            // the density only in iso mode: the gradient is needed at a hit alone
            self.src.sample_many(grid, &pts[..n], grad && comp.iso.is_none(), &mut samples[..n]);
            for b in 0..n {
                let (x, lam, [i, j], s) = (xs[b], lams[b], pts[b], samples[b]);
                let px = &mut row[x * nch..(x + 1) * nch];
                let xc = x as f64 + 0.5;
                // ray length per unit λ (perspective) and the view direction (asked for only
                // where a sample is composited: most iso crossings are not hits)
                let len_view = || {
                    if persp {
                        let wd = self.rays.world_dir_at(xc, yc);
                        let v = Vec3::new(wd[0] as f32, wd[1] as f32, wd[2] as f32);
                        let l = (wd[0] * wd[0] + wd[1] * wd[1] + wd[2] * wd[2]).sqrt();
                        (l, v / l as f32)
                    } else {
                        (1.0, comp.view_dir)
                    }
                };
                match comp.iso {
                    Some(iso) => {
                        let ci = comp.ch_iso;
                        let val = s.d + comp.mean;
                        if px[ci].is_infinite() && comp.iso_crossing(px[ci], val, iso).is_some() {
                            // the surface lies between a skipped crossing and this one: the
                            // skipped crossing (the previous slice's, kept for the gradient
                            // stencil) is evaluated as it would have been
                            px[ci] = match prev_c.first() {
                                Some((pc, pg)) => match self.cross(xc, yc, pc.k) {
                                    Some((_, pi, pj)) if Self::inside(pc, pi, pj) => {
                                        self.src.sample(pg, pi, pj, false).d + comp.mean
                                    }
                                    _ => f32::NAN,
                                },
                                None => f32::NAN,
                            };
                            debug_assert!(!px[ci].is_nan(), "a skipped crossing without its slice");
                        }
                        let Some(t) = comp.iso_crossing(px[ci], val, iso) else {
                            px[ci] = val;
                            continue;
                        };
                        let (len, view) = len_view();
                        let dir = self.rays.dir_at(xc, yc);
                        let dk = dir[perm[2]];
                        // λ per slice step along this ray
                        let dlam = k_step / dk.abs();
                        if !grad {
                            let depth = ((lam - (1.0 - t as f64) * dlam) * len) as f32;
                            comp.iso_shade(px, None, depth, view);
                            continue;
                        }
                        // the previous crossings on this ray, most recent first, while inside
                        let mut back: Vec<[f32; 3]> = Vec::with_capacity(ISO_HISTORY);
                        for (pc, pg) in prev_c.iter() {
                            let Some((_, pi, pj)) = self.cross(xc, yc, pc.k) else { break };
                            if !Self::inside(pc, pi, pj) {
                                break;
                            }
                            back.push(self.src.sample(pg, pi, pj, true).g);
                        }
                        // (the same taps and sums as the density's: the same bits as evaluating
                        // all four fields at every crossing)
                        let gc = self.src.sample(grid, i, j, true).g;
                        // the root by the cubic Hermite interpolant (density and its derivative
                        // along the ray, per slice step)
                        let along = |g: &[f32; 3]| -> f64 {
                            (g[0] as f64 * dir[perm[0]] + g[1] as f64 * dir[perm[1]] + g[2] as f64 * dir[perm[2]])
                                * dlam
                        };
                        let root = match back.first() {
                            Some(gp) => {
                                hermite_root((px[ci] - iso) as f64, (val - iso) as f64, along(gp), along(&gc)) as f32
                            }
                            None => t,
                        };
                        let depth = ((lam - (1.0 - root as f64) * dlam) * len) as f32;
                        let mut p = Pending {
                            x,
                            s: root,
                            depth,
                            view,
                            g: [[0.0; 3]; STENCIL],
                            lo: 1 - back.len() as i32,
                            n: 0,
                        };
                        for g in back.iter().rev() {
                            p.g[p.n] = *g;
                            p.n += 1;
                        }
                        p.g[p.n] = gc;
                        p.n += 1;
                        if back.is_empty() {
                            // no earlier crossing kept: the gradient here is all there is
                            self.settle(px, &p);
                        } else {
                            px[ci + 1] = 1.0;
                            self.pending[y].lock().expect("pending lock").push(p);
                        }
                    }
                    None => {
                        let (len, view) = len_view();
                        let val = s.d + comp.mean;
                        let g = grad.then(|| comp.world_gradient(s.g));
                        let ratio = persp.then(|| {
                            let dk = self.rays.dir_at(xc, yc)[perm[2]];
                            ((k_step / dk.abs()) * len / step_plan) as f32
                        });
                        comp.dvr(px, val, g, (lam * len) as f32, view, ratio);
                    }
                }
            }
        }
        if tested > 0 {
            self.tested.fetch_add(tested, Ordering::Relaxed);
            self.skipped.fetch_add(skipped, Ordering::Relaxed);
        }
    }

    /// [`cross_row`] for this work's rays.
    fn cross_row(&self, xs: &[u32], y: f64, k: f64, lam: &mut [f64], i: &mut [f64], j: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if self.avx {
            // SAFETY: the CPU has AVX
            return unsafe { cross_row_avx(self.rays, self.plan.perm(), xs, y, k, lam, i, j) };
        }
        cross_row(self.rays, self.plan.perm(), xs, y, k, lam, i, j)
    }

    fn inside(c: &Crossing, i: f64, j: f64) -> bool {
        i >= c.lo[0] - INSIDE_TOL && i <= c.hi[0] + INSIDE_TOL && j >= c.lo[1] - INSIDE_TOL && j <= c.hi[1] + INSIDE_TOL
    }

    /// The pixels of row y whose crossing with the slice may count (a superset by one pixel each
    /// side of the exact interval; each pixel is tested exactly when sampled).
    fn row_span(&self, c: &Crossing, y: usize) -> Option<Range<usize>> {
        let perm = self.plan.perm();
        let w = self.rays.width;
        let yc = y as f64 + 0.5;
        // coordinate t of the crossing at (X, yc): t(X) = o_t + (k − o_K)·δ_t/δ_K. Orthographic: affine
        // in X; perspective: (a + bX)/(e + fX) with e + fX of one sign over the image. Each bound
        // lo ≤ t ≤ hi is then linear in X after multiplying by the denominator.
        let o0 = self.rays.origin_at(0.0, yc);
        let o1 = self.rays.origin_at(1.0, yc);
        let d0 = self.rays.dir_at(0.0, yc);
        let d1 = self.rays.dir_at(1.0, yc);
        let (kk, ka, kb) = (perm[2], perm[0], perm[1]);
        let (mut xlo, mut xhi) = (0.0f64, w as f64);
        // numerator N_t(X) = (o_t δ_K + (k − o_K) δ_t) and denominator δ_K(X), both affine in X
        let lin = |f: &dyn Fn(&[f64; 3], &[f64; 3]) -> f64| -> (f64, f64) {
            let a = f(&o0, &d0);
            (a, f(&o1, &d1) - a)
        };
        let (den_a, den_b) = lin(&|_, d| d[kk]);
        let sign = if den_a + den_b * (0.5 * w as f64) >= 0.0 { 1.0 } else { -1.0 };
        for (t, bounds) in [(ka, (c.lo[0], c.hi[0])), (kb, (c.lo[1], c.hi[1]))] {
            let (num_a, num_b) = lin(&|o, d| o[t] * d[kk] + (c.k - o[kk]) * d[t]);
            // lo·den ≤ num ≤ hi·den (times sign): two linear constraints p + qX ≥ 0
            for (p, q) in [
                (sign * (num_a - bounds.0 * den_a), sign * (num_b - bounds.0 * den_b)),
                (sign * (bounds.1 * den_a - num_a), sign * (bounds.1 * den_b - num_b)),
            ] {
                let tol = 1e-7 * (p.abs() + q.abs() * w as f64 + 1.0);
                if q.abs() < 1e-300 {
                    if p < -tol {
                        return None;
                    }
                } else if q > 0.0 {
                    xlo = xlo.max((-p - tol) / q);
                } else {
                    xhi = xhi.min((-p + tol) / q);
                }
            }
        }
        if !(xhi >= xlo) {
            return None;
        }
        // pixel x has X = x + ½
        let a = (xlo - 0.5).ceil().max(0.0) as usize;
        let b = ((xhi - 0.5).floor() + 1.0).min(w as f64).max(0.0) as usize;
        // one more pixel each side against rounding (each is tested exactly)
        let a = a.saturating_sub(1);
        let b = (b + 1).min(w);
        (a < b).then_some(a..b)
    }

    /// The rows of the image the slice may touch (a conservative superset).
    fn row_bounds(&self, c: &Crossing) -> Range<usize> {
        let h = self.rays.height;
        let first = (0..h).find(|&y| self.row_span(c, y).is_some());
        match first {
            None => 0..0,
            Some(a) => {
                let b = (a..h).rev().find(|&y| self.row_span(c, y).is_some()).unwrap_or(a);
                a..b + 1
            }
        }
    }
}

impl<S: PointSource> SliceWork for ExactWork<'_, S> {
    type Buf = ExactBuf<S::Grid>;

    fn scratch(&self) -> Vec<C32> {
        self.src.scratch()
    }

    fn history(&self) -> usize {
        if self.comp.iso.is_some() && self.comp.need_gradient {
            ISO_HISTORY
        } else {
            0
        }
    }

    /// Hits whose rays left the volume before the whole stencil was collected: settled with the
    /// points they have.
    fn finish(&self, acc: &mut [f32]) {
        let nch = self.comp.nch;
        let w = self.rays.width;
        for (y, list) in self.pending.iter().enumerate() {
            for p in list.lock().expect("pending lock").drain(..) {
                let px = &mut acc[(y * w + p.x) * nch..(y * w + p.x + 1) * nch];
                self.settle(px, &p);
            }
        }
    }

    fn evaluate(&self, m: usize, cov: &Coverage, buf: &mut Self::Buf, scratch: &mut Vec<C32>) -> Result<bool> {
        let c = self.crossing(m);
        // the J range of the crossings of unfinished pixels, per row (the coverage's row bounds)
        let mut j_ranges: Vec<[f64; 2]> = Vec::new();
        for y in self.row_bounds(&c) {
            let Some(span) = self.row_span(&c, y) else { continue };
            let Some(open) = cov.window(y, span.start, span.end) else { continue };
            let yc = y as f64 + 0.5;
            let mut jr = [f64::INFINITY, f64::NEG_INFINITY];
            for x in [open.start as f64 + 0.5, open.end as f64 - 0.5] {
                if let Some((_, _, j)) = self.cross(x, yc, c.k) {
                    jr = [jr[0].min(j), jr[1].max(j)];
                }
            }
            if jr[0] <= jr[1] {
                let jr = [jr[0].max(c.lo[1] - 1e-6), jr[1].min(c.hi[1] + 1e-6)];
                match j_ranges.last_mut() {
                    Some(last) if jr[0] <= last[1] + 1.0 && jr[1] >= last[0] - 1.0 => {
                        *last = [last[0].min(jr[0]), last[1].max(jr[1])];
                    }
                    _ => j_ranges.push(jr),
                }
            }
        }
        if j_ranges.is_empty() {
            return Ok(false);
        }
        buf.m = m;
        self.src.prepare(m, c.k, &j_ranges, &mut buf.grid, scratch)?;
        if self.plan.comp().space_skip {
            let (t, k) = (self.tested.load(Ordering::Relaxed), self.skipped.load(Ordering::Relaxed));
            if m % SKIP_PROBE == 0 || t < 4096 || k as f64 >= SKIP_WORTH * t as f64 {
                let comp = self.comp;
                let mean = comp.mean as f64;
                // the density is the bounded value plus the mean; a relative 1e-6 covers that
                // addition's rounding (and the f32 conversion of the DVR range)
                match comp.iso {
                    Some(iso) => {
                        let iso = iso as f64;
                        self.src.prepare_bounds(&mut buf.grid, &|[lo, hi]| {
                            let (lo, hi) = (lo + mean, hi + mean);
                            let tol = 1e-6 * (lo.abs().max(hi.abs()) + iso.abs()) + 1e-30;
                            if hi + tol < iso {
                                BELOW
                            } else if lo - tol > iso {
                                ABOVE
                            } else {
                                UNDECIDED
                            }
                        })
                    }
                    None => self.src.prepare_bounds(&mut buf.grid, &|[lo, hi]| {
                        let (lo, hi) = (lo + mean, hi + mean);
                        let tol = 1e-6 * lo.abs().max(hi.abs()) + 1e-30;
                        if comp.lut.cells_transparent((lo - tol) as f32, (hi + tol) as f32) {
                            TRANSPARENT
                        } else {
                            UNDECIDED
                        }
                    }),
                }
            }
        }
        Ok(true)
    }

    fn composite(
        &self,
        m: usize,
        buf: &Self::Buf,
        prev: &[(usize, &Self::Buf)],
        img: &mut [f32],
        done: &[u8],
    ) -> Range<usize> {
        self.composite_wave(&[(m, buf, prev.to_vec())], img, done)
    }

    /// The wave's slices row by row: each image row takes every slice of the wave in order before
    /// the next row, so each pixel sees the same operations in the same order as slice by slice
    /// (rows are independent), while the accumulators are swept once per wave, not once per slice.
    fn composite_wave(&self, wave: &[WaveSlice<'_, Self::Buf>], img: &mut [f32], done: &[u8]) -> Range<usize> {
        let slices: Vec<SliceRows<'_, S::Grid>> = wave
            .iter()
            .filter_map(|(m, buf, prev)| {
                let c = self.crossing(*m);
                let rows = self.row_bounds(&c);
                let prev_c = prev.iter().map(|(pm, pb)| (self.crossing(*pm), &pb.grid)).collect();
                (!rows.is_empty()).then_some(SliceRows { c, rows, grid: &buf.grid, prev_c })
            })
            .collect();
        let (Some(r0), Some(r1)) = (slices.iter().map(|s| s.rows.start).min(), slices.iter().map(|s| s.rows.end).max())
        else {
            return 0..0;
        };
        let nch = self.comp.nch;
        let w = self.rays.width;
        img[r0 * w * nch..r1 * w * nch]
            .par_chunks_mut(w * nch)
            .zip(done[r0 * w..r1 * w].par_chunks(w))
            .enumerate()
            .for_each(|(dy, (row, drow))| {
                let y = r0 + dy;
                for sl in slices.iter().filter(|s| s.rows.contains(&y)) {
                    self.composite_row(sl, y, row, drow);
                }
            });
        r0..r1
    }
}

/// The Fourier point source: slices from the K-stage store, each evaluated on the deapodized
/// oversampled grid (rows as needed), sampled with the ES taps.
pub struct FourierPoints<'a> {
    store: &'a SliceStore,
    plan: PointPlan,
    scale: f32,
    gradient: bool,
    /// Keep the density's window bounds (empty-space skipping, `Compositing::space_skip`).
    bounds: bool,
}

/// A Fourier slice's grid fields and the grid rows they hold.
#[derive(Default)]
pub struct PointGrid {
    out: SliceOut,
    rows: Range<usize>,
    bounds: WindowBounds,
}

impl<'a> FourierPoints<'a> {
    pub fn new(rp: &RenderPlan, store: &'a SliceStore) -> Result<Self> {
        let crate::plan::SliceStage::Points(spec) = rp.slices() else {
            return Err(crate::Error::usage("the Fourier point source needs the exact image's slice stage"));
        };
        let g = rp.comp().need_gradient;
        let plan = PointPlan::new(*spec, SliceFields { d: true, d_fast: g, d_slow: g, e: g })?;
        let n = rp.geom().dims;
        let scale = (1.0 / (n[0] as f64 * n[1] as f64 * n[2] as f64)) as f32;
        Ok(FourierPoints { store, plan, scale, gradient: g, bounds: rp.comp().space_skip })
    }
}

impl PointSource for FourierPoints<'_> {
    type Grid = PointGrid;

    fn scratch(&self) -> Vec<C32> {
        vec![C32::new(0.0, 0.0); self.plan.scratch_len() + self.store.buffer_len()]
    }

    fn prepare(
        &self,
        m: usize,
        _k: f64,
        j_ranges: &[[f64; 2]],
        grid: &mut PointGrid,
        scratch: &mut Vec<C32>,
    ) -> Result<()> {
        let ms = self.plan.grid_size()[1] as i64;
        // the grid rows the taps of these J ranges read; a range that wraps takes every row
        let mut lo = i64::MAX;
        let mut hi = i64::MIN;
        for r in j_ranges {
            lo = lo.min(self.plan.rows_of(r[0]).start);
            hi = hi.max(self.plan.rows_of(r[1]).end);
        }
        let rows = if lo < 0 || hi > ms { 0..ms as usize } else { lo as usize..hi as usize };
        let mut mask = vec![false; rows.len()];
        for r in j_ranges {
            let (a, b) = (self.plan.rows_of(r[0]).start, self.plan.rows_of(r[1]).end);
            for q in a..b {
                let q = q.rem_euclid(ms) as usize;
                if rows.contains(&q) {
                    mask[q - rows.start] = true;
                }
            }
        }
        let at = self.plan.scratch_len().min(scratch.len());
        let (scratch, buf) = scratch.split_at_mut(at);
        let spec = self.store.slice_in(m, buf)?;
        let (n, v) = (self.store.slice_elems(), self.store.vol_stride());
        let (d, e) = if self.gradient { (&spec[..n], Some(&spec[v..v + n])) } else { (&spec[..n], None) };
        self.plan.grid_rows(d, e, rows.clone(), &mask, self.scale, &mut grid.out, scratch)?;
        grid.rows = rows;
        // the bounds of the slice this buffer held before are no longer valid
        grid.bounds.invalidate();
        Ok(())
    }

    fn prepare_bounds(&self, grid: &mut PointGrid, class: &dyn Fn([f64; 2]) -> u8) {
        if self.bounds {
            self.plan.window_bounds(&grid.out.d, grid.rows.clone(), &mut grid.bounds);
            self.plan.classify(&mut grid.bounds, class);
        }
    }

    #[inline]
    fn skip_class(&self, grid: &PointGrid, i: f64, j: f64) -> u8 {
        self.plan.class_at(&grid.bounds, i, j)
    }

    fn sample_many(&self, grid: &PointGrid, pts: &[[f64; 2]], grad: bool, out: &mut [Sample]) {
        let (o, r0) = (&grid.out, grid.rows.start);
        for (pts, out) in pts.chunks(BATCH).zip(out.chunks_mut(BATCH)) {
            let n = pts.len();
            if !grad {
                let mut d = [[0.0f32; 1]; BATCH];
                self.plan.eval_many([&o.d], r0, pts, &mut d[..n]);
                for (s, d) in out.iter_mut().zip(&d[..n]) {
                    *s = Sample { d: d[0], g: [0.0; 3] };
                }
            } else {
                let mut v = [[0.0f32; 4]; BATCH];
                self.plan.eval_many([&o.d, &o.d_fast, &o.d_slow, &o.e], r0, pts, &mut v[..n]);
                for (s, [d, gi, gj, gk]) in out.iter_mut().zip(&v[..n]) {
                    *s = Sample { d: *d, g: [*gi, *gj, *gk] };
                }
            }
        }
    }

    #[inline]
    fn sample(&self, grid: &PointGrid, i: f64, j: f64, grad: bool) -> Sample {
        let (o, r0) = (&grid.out, grid.rows.start);
        if !grad {
            let [d] = self.plan.eval([&o.d], r0, i, j);
            return Sample { d, g: [0.0; 3] };
        }
        let [d, gi, gj, gk] = self.plan.eval([&o.d, &o.d_fast, &o.d_slow, &o.e], r0, i, j);
        Sample { d, g: [gi, gj, gk] }
    }
}

/// The exact function and its exact gradient at every crossing (`--analytic`).
pub struct AnalyticPoints<'a> {
    pub field: &'a dyn Field,
    pub plan: &'a RenderPlan,
}

impl PointSource for AnalyticPoints<'_> {
    /// The slice's stored K position.
    type Grid = f64;

    fn scratch(&self) -> Vec<C32> {
        Vec::new()
    }

    fn prepare(&self, _m: usize, k: f64, _j: &[[f64; 2]], grid: &mut f64, _s: &mut Vec<C32>) -> Result<()> {
        *grid = k;
        Ok(())
    }

    fn sample(&self, k: &f64, i: f64, j: f64, grad: bool) -> Sample {
        let g = self.plan.geom();
        let perm = self.plan.perm();
        let mut idx = [0.0; 3];
        idx[perm[0]] = i - g.border[perm[0]] as f64;
        idx[perm[1]] = j - g.border[perm[1]] as f64;
        idx[perm[2]] = k - g.border[perm[2]] as f64;
        let d = self.field.value(idx) as f32;
        if !grad {
            return Sample { d, g: [0.0; 3] };
        }
        let gr = self.field.gradient(idx);
        Sample { d, g: [gr[perm[0]] as f32, gr[perm[1]] as f32, gr[perm[2]] as f32] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factor::StoredGeom;
    use crate::view::{Camera, Projection, ViewSpec};

    /// `cross_row` (and its AVX copy) gives `cross`'s bits at every pixel: views with roll, both
    /// projections and an eye, every slice axis order, planes in front of and behind a perspective
    /// eye, and pixels in any order.
    #[test]
    fn a_row_of_crossings_gives_the_bits_of_one() {
        let g = StoredGeom { dims_orig: [20, 17, 11], border: [1, 2, 1], dims: [24, 21, 14], spacing: [0.8, 1.0, 1.7] };
        #[cfg(target_arch = "x86_64")]
        let avx = std::arch::is_x86_feature_detected!("avx");
        #[cfg(not(target_arch = "x86_64"))]
        let avx = false;
        if !avx {
            eprintln!("SKIPPED: this CPU has no AVX, so cross_row_avx is never called (the scalar row is tested)");
        }
        // the scalar row, and the AVX row where the CPU has it
        let variants = if avx { 2 } else { 1 };
        let bits = |v: Option<(f64, f64, f64)>| v.map(|(l, i, j)| [l.to_bits(), i.to_bits(), j.to_bits()]);
        let mut cases = 0;
        for projection in [
            Projection::Orthographic,
            Projection::Perspective { fov_deg: 40.0 },
            Projection::Eye { eye: [-30.0, 5.0, 9.0] },
            Projection::Eye { eye: [10.0, 8.0, 5.0] },
        ] {
            for (dir, up) in
                [([0.3, -0.8, 0.4], Some([0.1, 0.0, 1.0])), ([0.0, 0.0, 1.0], None), ([1.0, 1.0, 1.0], None)]
            {
                let spec = ViewSpec { dir, up, center: None, zoom: 1.3, size: Some([37, 23]), projection };
                let cam = Camera::new(&spec, &g.volume_box()).unwrap();
                let rays = Rays::new(&cam, &g);
                for perm in [[0, 1, 2], [1, 2, 0], [2, 0, 1], [1, 0, 2], [0, 2, 1], [2, 1, 0]] {
                    // pixels in a gathered order, with gaps; counts from 0 to 32
                    let xs: Vec<u32> = (0..37u32).filter(|x| x % 3 != 1).chain([36, 0, 5]).collect();
                    for py in [0usize, 11, 22] {
                        let y = py as f64 + 0.5;
                        for k in [-40.0, -0.5, 0.0, 3.25, 12.0, 55.0] {
                            for n in [0, 1, 2, 3, 5, 17, 32] {
                                let xs = &xs[..n.min(xs.len())];
                                let mut lam = [[7.0f64; 32]; 2];
                                let mut i = [[7.0f64; 32]; 2];
                                let mut j = [[7.0f64; 32]; 2];
                                cross_row(&rays, perm, xs, y, k, &mut lam[0], &mut i[0], &mut j[0]);
                                #[cfg(target_arch = "x86_64")]
                                if avx {
                                    // SAFETY: the CPU has AVX
                                    unsafe { cross_row_avx(&rays, perm, xs, y, k, &mut lam[1], &mut i[1], &mut j[1]) };
                                }
                                for (q, &x) in xs.iter().enumerate() {
                                    let want = bits(cross(&rays, perm, x as f64 + 0.5, y, k));
                                    for v in 0..variants {
                                        let got = (!lam[v][q].is_nan()).then_some((lam[v][q], i[v][q], j[v][q]));
                                        assert_eq!(
                                            bits(got),
                                            want,
                                            "{projection:?} {dir:?} {perm:?} x {x} y {y} k {k}"
                                        );
                                        cases += 1;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        assert!(cases > 10_000, "{cases} crossings compared");
    }
}
