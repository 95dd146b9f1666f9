//! Evaluation of a band-limited real slice at arbitrary points (the image-space slice evaluation of
//! the exact image, #10): an oversampled grid from the deapodized half-spectrum (zero padding with
//! the 1/φ̂ factors of [`EsKernel`], `spectral::slice2d`), then the kernel's w × w taps around each
//! point (`spectral::es`, NUMERICS §4/§5 conventions).
//!
//! Consumes the slice's half-spectrum `[n_slow][n_fast/2+1]` (and the ∂K spectrum when asked for)
//! and produces grid fields on `m_fast × m_slow` points (m = ⌈σn⌉ made smooth); a point at stored
//! coordinates (t_f, t_s) then reads grid coordinates (t_f·m_f/n_f, t_s·m_s/n_s), periodically. The
//! density, its derivatives per stored sample along fast and slow (separate grids by the derivative
//! theorem, so they are as exact as the density) and e are all interpolated with the same taps.
//! Accuracy (relative to the slice's scale): ≤ 6e-6 with 8 taps at σ = 1.5, ≤ 6e-7 at σ = 2
//! (tests below, and `es` tests in 1D).

use super::es::{EsKernel, LANES};
use super::next_smooth;
use super::slice2d::{SliceFields, SliceOut, SlicePlan, SliceSpec};
use crate::{Error, Result, C32};

/// Stored sizes, oversampling and kernel width of a view's slices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointSpec {
    pub n_fast: usize,
    pub n_slow: usize,
    /// Minimum oversampling (grid points per stored sample), ≥ 1.25.
    pub sigma: f64,
    /// Kernel taps per axis, 2..=8.
    pub width: usize,
}

/// The per-view plan: grid sizes, kernels per axis and the grid transform.
pub struct PointPlan {
    spec: PointSpec,
    m: [usize; 2],
    /// grid points per stored sample, exactly m/n per axis
    rate: [f64; 2],
    kernel: [EsKernel; 2],
    grid: SlicePlan,
    /// The CPU has AVX (see [`eval`](Self::eval)).
    avx: bool,
    /// Bounds on the sum of a point's 2D weights: the products of the per-axis bounds
    /// ([`EsKernel::weight_sum_bounds`]), smallest and largest.
    sums: [f64; 2],
}

/// Bounds on a grid field's values over the tap windows of points (see
/// [`PointPlan::window_bounds`]): the largest and smallest value per tile of [`TILE`] × [`TILE`]
/// grid values, combined over the 3 × 3 tiles that hold any w × w window starting in a tile. With
/// [`PointPlan::value_bounds`] they bound what [`PointPlan::eval`] returns at a point without
/// evaluating it (empty-space skipping).
#[derive(Clone, Debug, Default)]
pub struct WindowBounds {
    /// [tile row][tile column], `cols` per row: extremes over tiles (r..r+3) × (c..c+3), clipped.
    hi: Vec<f32>,
    lo: Vec<f32>,
    cols: usize,
    /// Grid row of tile row 0, and the grid rows covered from it (0: no bounds).
    row0: usize,
    rows: usize,
    /// Per tile window, a caller's class of its value bounds ([`PointPlan::classify`]; empty
    /// until then).
    class: Vec<u8>,
}

impl WindowBounds {
    /// No bounds (until [`PointPlan::window_bounds`] computes them again; the buffers stay).
    pub fn invalidate(&mut self) {
        self.rows = 0;
        self.class.clear();
    }
}

/// Grid points per side of a tile of [`WindowBounds`]; a window of w ≤ 2·TILE taps starting in a
/// tile lies in that tile and the two after it on each axis.
pub const TILE: usize = 4;

/// The taps of one point: first grid index and weights per axis.
#[derive(Clone, Copy, Debug)]
pub struct Taps {
    pub q: [i64; 2],
    pub w: [[f32; LANES]; 2],
}

impl PointPlan {
    pub fn new(spec: PointSpec, fields: SliceFields) -> Result<PointPlan> {
        if spec.n_fast == 0 || spec.n_slow == 0 {
            return Err(Error::invalid("<point evaluation>", "empty slice"));
        }
        let m =
            [spec.n_fast, spec.n_slow].map(|n| next_smooth(((spec.sigma * n as f64) - 1e-9).ceil().max(1.0) as usize));
        let rate = [m[0] as f64 / spec.n_fast as f64, m[1] as f64 / spec.n_slow as f64];
        let kernel = [EsKernel::new(spec.width, rate[0])?, EsKernel::new(spec.width, rate[1])?];
        let grid =
            SlicePlan::new(SliceSpec { n_fast: spec.n_fast, n_slow: spec.n_slow, m_fast: m[0], m_slow: m[1] }, fields)?
                .with_axis_factors(
                    kernel[0].deapodization(spec.n_fast, m[0]),
                    kernel[1].deapodization(spec.n_slow, m[1]),
                )?;
        #[cfg(target_arch = "x86_64")]
        let avx = std::arch::is_x86_feature_detected!("avx");
        #[cfg(not(target_arch = "x86_64"))]
        let avx = false;
        let (sf, ss) = (kernel[0].weight_sum_bounds(), kernel[1].weight_sum_bounds());
        let sums = [sf[0] * ss[0], sf[1] * ss[1]];
        Ok(PointPlan { spec, m, rate, kernel, grid, avx, sums })
    }

    pub fn spec(&self) -> PointSpec {
        self.spec
    }

    /// Grid size (fast, slow).
    pub fn grid_size(&self) -> [usize; 2] {
        self.m
    }

    pub fn scratch_len(&self) -> usize {
        self.grid.scratch_len()
    }

    /// Grid rows whose values a point at stored slow coordinate `t` reads (periodic: mod m_slow).
    pub fn rows_of(&self, t: f64) -> std::ops::Range<i64> {
        let tau = t * self.rate[1];
        let q0 = (tau - self.spec.width as f64 / 2.0).floor() as i64 + 1;
        q0..q0 + self.spec.width as i64
    }

    /// The grid fields for the rows marked in `mask` (length m_slow; unmarked rows are left
    /// unspecified), `scale` as SlicePlan's (1/(N_x N_y N_z) gives the volume's values).
    pub fn grid(
        &self,
        d: &[C32],
        e: Option<&[C32]>,
        mask: &[bool],
        scale: f32,
        out: &mut SliceOut,
        scratch: &mut [C32],
    ) -> Result<()> {
        self.grid_rows(d, e, 0..self.m[1], mask, scale, out, scratch)
    }

    /// As [`grid`](Self::grid) for the grid rows `rows` only (`mask` per row of `rows`); the
    /// output holds rows `rows` (read them with [`interpolate_rows`](Self::interpolate_rows) and
    /// `rows.start`). Every computed row is bit-identical whatever `rows` and `mask` are.
    #[allow(clippy::too_many_arguments)]
    pub fn grid_rows(
        &self,
        d: &[C32],
        e: Option<&[C32]>,
        rows: std::ops::Range<usize>,
        mask: &[bool],
        scale: f32,
        out: &mut SliceOut,
        scratch: &mut [C32],
    ) -> Result<()> {
        self.grid.execute_masked(d, e, 0.0, 0.0, rows, Some(mask), scale, out, scratch)
    }

    /// The bounds of `field` (grid rows `rows`, as [`grid_rows`](Self::grid_rows) left them). Rows
    /// of `rows` that were not computed hold finite values of an earlier slice (or zeros) and only
    /// widen the bounds; a NaN or infinity anywhere leaves no bounds (such a slice is evaluated,
    /// never skipped). Cost: one comparison per grid value and two per tile.
    pub fn window_bounds(&self, field: &[f32], rows: std::ops::Range<usize>, out: &mut WindowBounds) {
        const _: () = assert!(LANES <= 2 * TILE + 1, "a window spans at most three tiles");
        let mf = self.m[0];
        let n = rows.len();
        out.rows = 0;
        out.class.clear();
        out.row0 = rows.start;
        if n == 0 || field.len() < n * mf {
            return;
        }
        let (tr, tc) = (n.div_ceil(TILE), mf.div_ceil(TILE));
        out.cols = tc;
        out.hi.clear();
        out.lo.clear();
        out.hi.resize(tr * tc, f32::NEG_INFINITY);
        out.lo.resize(tr * tc, f32::INFINITY);
        let mut finite = true;
        for (r, row) in field[..n * mf].chunks_exact(mf).enumerate() {
            let (h, l) =
                (&mut out.hi[(r / TILE) * tc..(r / TILE + 1) * tc], &mut out.lo[(r / TILE) * tc..(r / TILE + 1) * tc]);
            for ((t, hv), lv) in row.chunks(TILE).zip(h.iter_mut()).zip(l.iter_mut()) {
                for &v in t {
                    finite &= v.is_finite();
                    *hv = hv.max(v);
                    *lv = lv.min(v);
                }
            }
        }
        if !finite {
            return;
        }
        // combine each tile with the two after it, along columns, then along rows (in place:
        // entry c reads c..c+3 before any of them is overwritten)
        let comb = |v: &mut [f32], stride: usize, len: usize, f: fn(f32, f32) -> f32| {
            for i in 0..len {
                let mut a = v[i * stride];
                for t in 1..3 {
                    if i + t < len {
                        a = f(a, v[(i + t) * stride]);
                    }
                }
                v[i * stride] = a;
            }
        };
        for r in 0..tr {
            comb(&mut out.hi[r * tc..(r + 1) * tc], 1, tc, f32::max);
            comb(&mut out.lo[r * tc..(r + 1) * tc], 1, tc, f32::min);
        }
        for c in 0..tc {
            comb(&mut out.hi[c..], tc, tr, f32::max);
            comb(&mut out.lo[c..], tc, tr, f32::min);
        }
        out.rows = n;
    }

    /// Bounds [lo, hi] on the value [`eval`](Self::eval) returns for the field of `wb` at stored
    /// coordinates (t_fast, t_slow), f32 rounding included, or None when the point's taps wrap or
    /// leave the bounded rows. The weights are ≥ 0 and their sums per axis lie in `sums`, so the
    /// exact weighted sum lies between the window's extreme values times those sums; the
    /// rounding of the 8 × 8 sum (≤ 16 operations deep) is far below the relative 1e-5 added.
    #[inline]
    pub fn value_bounds(&self, wb: &WindowBounds, t_fast: f64, t_slow: f64) -> Option<[f64; 2]> {
        self.window_of(wb, t_fast, t_slow).map(|at| self.bounds_of(wb, at))
    }

    /// Sets the class of every tile window of `wb` to `f` of its value bounds (those
    /// [`value_bounds`](Self::value_bounds) returns for a point whose taps start in the tile), so
    /// that [`class_at`](Self::class_at) answers a point with one lookup.
    pub fn classify(&self, wb: &mut WindowBounds, f: &dyn Fn([f64; 2]) -> u8) {
        wb.class.clear();
        if wb.rows == 0 {
            return;
        }
        let class: Vec<u8> = (0..wb.hi.len()).map(|at| f(self.bounds_of(wb, at))).collect();
        wb.class = class;
    }

    /// The class [`classify`](Self::classify) gave the tile window of the point at stored
    /// coordinates (t_fast, t_slow), or 0 where the point has no bounds (as
    /// [`value_bounds`](Self::value_bounds)) or nothing was classified.
    #[inline]
    pub fn class_at(&self, wb: &WindowBounds, t_fast: f64, t_slow: f64) -> u8 {
        if wb.class.is_empty() {
            return 0;
        }
        self.window_of(wb, t_fast, t_slow).map_or(0, |at| wb.class[at])
    }

    /// The tile window of the point's taps, when they need no wrap and lie in the bounded rows.
    #[inline]
    fn window_of(&self, wb: &WindowBounds, t_fast: f64, t_slow: f64) -> Option<usize> {
        if wb.rows == 0 {
            return None;
        }
        let (_, qf) = self.kernel[0].first(t_fast * self.rate[0]);
        let (_, qs) = self.kernel[1].first(t_slow * self.rate[1]);
        let (mf, w) = (self.m[0], self.spec.width);
        let r = qs - wb.row0 as i64;
        if qf < 0 || qf as usize + w > mf || r < 0 || r as usize + w > wb.rows {
            return None;
        }
        Some((r as usize / TILE) * wb.cols + qf as usize / TILE)
    }

    #[inline]
    fn bounds_of(&self, wb: &WindowBounds, at: usize) -> [f64; 2] {
        let (gh, gl) = (wb.hi[at] as f64, wb.lo[at] as f64);
        let [s_lo, s_hi] = self.sums;
        let hi = if gh >= 0.0 { s_hi * gh } else { s_lo * gh };
        let lo = if gl <= 0.0 { s_hi * gl } else { s_lo * gl };
        let margin = 1e-5 * s_hi * gh.abs().max(gl.abs()) + 1e-30;
        [lo - margin, hi + margin]
    }

    /// The taps of the point at stored coordinates (t_fast, t_slow).
    #[inline(always)]
    pub fn taps(&self, t_fast: f64, t_slow: f64) -> Taps {
        let (qf, wf) = self.kernel[0].weights(t_fast * self.rate[0]);
        let (qs, ws) = self.kernel[1].weights(t_slow * self.rate[1]);
        Taps { q: [qf, qs], w: [wf, ws] }
    }

    /// Σ w_s[b]·w_f[a]·grid[(q_s + b) mod m_s][(q_f + a) mod m_f] for one grid field `[m_s][m_f]`.
    #[inline]
    pub fn interpolate(&self, field: &[f32], t: &Taps) -> f32 {
        self.interpolate_rows(field, 0, t)
    }

    /// As [`interpolate`](Self::interpolate) for a field holding grid rows `row0..` (the rows of
    /// [`grid_rows`](Self::grid_rows)); the taps' rows must lie in them.
    #[inline(always)]
    pub fn interpolate_rows(&self, field: &[f32], row0: usize, t: &Taps) -> f32 {
        let (mf, ms) = (self.m[0], self.m[1] as i64);
        let w = self.spec.width;
        // every tap inside the computed rows and columns, no wrap: read the rows in place
        let r = t.q[1] - row0 as i64;
        if t.q[0] >= 0 && t.q[0] as usize + LANES <= mf && r >= 0 && t.q[1] + w as i64 <= ms {
            let base = r as usize * mf + t.q[0] as usize;
            if base + (w - 1) * mf + LANES <= field.len() {
                return combine(
                    |b| field[base + b * mf..base + b * mf + LANES].try_into().expect("LANES columns"),
                    w,
                    &t.w,
                );
            }
        }
        // otherwise gather the w rows with the periodic wrap, then the same sums
        // (points near a face of the volume land here: one division per axis, not per tap)
        let mut g = [[0.0f32; LANES]; LANES];
        let wrap = |q: i64, m: usize| -> [usize; LANES] {
            let q0 = q.rem_euclid(m as i64) as usize;
            std::array::from_fn(|a| {
                if w <= m {
                    // q0 + a < 2m
                    if q0 + a >= m {
                        q0 + a - m
                    } else {
                        q0 + a
                    }
                } else {
                    (q + a as i64).rem_euclid(m as i64) as usize
                }
            })
        };
        let (cols, rows) = (wrap(t.q[0], mf), wrap(t.q[1], self.m[1]));
        for (b, gb) in g.iter_mut().enumerate().take(w) {
            let Some(r) = rows[b].checked_sub(row0) else { continue };
            let row = r * mf;
            if row + mf > field.len() {
                debug_assert!(false, "grid row {} not computed (rows from {row0})", rows[b]);
                continue;
            }
            for (a, v) in gb.iter_mut().enumerate().take(w) {
                *v = field[row + cols[a]];
            }
        }
        combine(|b| g[b], w, &t.w)
    }

    /// The fields at stored coordinates (t_fast, t_slow) with one set of taps (fields holding grid
    /// rows `row0..`). Uses AVX where the CPU has it: the same operations in the same order (no
    /// fused multiply-add), so the results are bit-identical either way.
    #[inline]
    pub fn eval<const N: usize>(&self, fields: [&[f32]; N], row0: usize, t_fast: f64, t_slow: f64) -> [f32; N] {
        #[cfg(target_arch = "x86_64")]
        if self.avx {
            // SAFETY: `avx` is set only when the CPU reports AVX
            return unsafe { self.eval_avx(fields, row0, t_fast, t_slow) };
        }
        self.eval_inline(fields, row0, t_fast, t_slow)
    }

    /// [`eval`](Self::eval) at every point of `pts` (stored coordinates `[t_fast, t_slow]`) into
    /// `out`, the same bits point by point. With AVX, four points at a time share one horizontal
    /// reduction (its additions in the same order as one point's), so that the sums of consecutive
    /// points overlap instead of each waiting for its own reduction.
    pub fn eval_many<const N: usize>(&self, fields: [&[f32]; N], row0: usize, pts: &[[f64; 2]], out: &mut [[f32; N]]) {
        assert_eq!(pts.len(), out.len(), "one output per point");
        #[cfg(target_arch = "x86_64")]
        if self.avx {
            // SAFETY: `avx` is set only when the CPU reports AVX
            return unsafe { self.eval_many_avx(fields, row0, pts, out) };
        }
        for (o, p) in out.iter_mut().zip(pts) {
            *o = self.eval_inline(fields, row0, p[0], p[1]);
        }
    }

    /// The first value of the taps' window in each field, when the taps need no wrap and every
    /// field holds the whole window (the common case of [`eval_avx`](Self::eval_avx)).
    #[inline(always)]
    fn window_base<const N: usize>(&self, fields: &[&[f32]; N], row0: usize, t: &Taps) -> Option<usize> {
        let (mf, ms) = (self.m[0], self.m[1]);
        let w = self.spec.width;
        if t.q[0] >= 0 && t.q[0] as usize + LANES <= mf && t.q[1] >= row0 as i64 && t.q[1] as usize + w <= ms {
            let base = (t.q[1] as usize - row0) * mf + t.q[0] as usize;
            let last = base + (w - 1) * mf + LANES;
            if fields.iter().all(|f| last <= f.len()) {
                return Some(base);
            }
        }
        None
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn eval_many_avx<const N: usize>(
        &self,
        fields: [&[f32]; N],
        row0: usize,
        pts: &[[f64; 2]],
        out: &mut [[f32; N]],
    ) {
        use std::arch::x86_64::*;
        let (mf, w) = (self.m[0], self.spec.width);
        let mut chunks = pts.chunks_exact(4).zip(out.chunks_exact_mut(4));
        for (pc, oc) in &mut chunks {
            // (plain loops, no closures: a closure would not inherit this function's AVX)
            let mut t = [Taps { q: [0; 2], w: [[0.0; LANES]; 2] }; 4];
            // the four points' taps at once (the same bits as `taps`), or one by one
            let tf = [0, 1, 2, 3].map(|a| pc[a][0] * self.rate[0]);
            let ts = [0, 1, 2, 3].map(|a| pc[a][1] * self.rate[1]);
            match (self.kernel[0].weights4_avx(tf), self.kernel[1].weights4_avx(ts)) {
                (Some((qf, wf)), Some((qs, ws))) => {
                    for a in 0..4 {
                        t[a] = Taps { q: [qf[a], qs[a]], w: [wf[a], ws[a]] };
                    }
                }
                _ => {
                    for a in 0..4 {
                        t[a] = self.taps(pc[a][0], pc[a][1]);
                    }
                }
            }
            let mut b = [0usize; 4];
            let mut common = true;
            for a in 0..4 {
                match self.window_base(&fields, row0, &t[a]) {
                    Some(base) => b[a] = base,
                    None => common = false,
                }
            }
            if !common {
                // (the taps are computed: one point at a time from them)
                for a in 0..4 {
                    oc[a] = self.eval_avx_taps(fields, row0, &t[a]);
                }
                continue;
            }
            for (n, f) in fields.iter().enumerate() {
                let p = f.as_ptr();
                // SAFETY: every row's LANES values end at or before the window's last ≤ f.len()
                let s = if w == LANES {
                    // (the width as a constant in the common case: the row loop unrolled)
                    [
                        weighted_rows_avx(|r| p.add(b[0] + r * mf), LANES, &t[0].w),
                        weighted_rows_avx(|r| p.add(b[1] + r * mf), LANES, &t[1].w),
                        weighted_rows_avx(|r| p.add(b[2] + r * mf), LANES, &t[2].w),
                        weighted_rows_avx(|r| p.add(b[3] + r * mf), LANES, &t[3].w),
                    ]
                } else {
                    [
                        weighted_rows_avx(|r| p.add(b[0] + r * mf), w, &t[0].w),
                        weighted_rows_avx(|r| p.add(b[1] + r * mf), w, &t[1].w),
                        weighted_rows_avx(|r| p.add(b[2] + r * mf), w, &t[2].w),
                        weighted_rows_avx(|r| p.add(b[3] + r * mf), w, &t[3].w),
                    ]
                };
                let mut r = [0.0f32; 4];
                _mm_storeu_ps(r.as_mut_ptr(), reduce4_avx(s));
                for a in 0..4 {
                    oc[a][n] = r[a];
                }
            }
        }
        let rest = pts.len() / 4 * 4;
        for (o, p) in out[rest..].iter_mut().zip(&pts[rest..]) {
            *o = self.eval_avx(fields, row0, p[0], p[1]);
        }
    }

    /// The same plan evaluating without SIMD dispatch (to test that both agree).
    pub fn without_simd(mut self) -> PointPlan {
        self.avx = false;
        self
    }

    /// [`eval_inline`](Self::eval_inline) with the row sums in AVX registers: the same additions
    /// and multiplications in the same order as [`combine`] (no FMA), so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn eval_avx<const N: usize>(&self, fields: [&[f32]; N], row0: usize, tf: f64, ts: f64) -> [f32; N] {
        self.eval_avx_taps(fields, row0, &self.taps(tf, ts))
    }

    /// [`eval_avx`](Self::eval_avx) with the point's taps given.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    unsafe fn eval_avx_taps<const N: usize>(&self, fields: [&[f32]; N], row0: usize, t: &Taps) -> [f32; N] {
        let mf = self.m[0];
        let w = self.spec.width;
        // the common case: no wrap on either axis, the rows in place one after the other
        if let Some(base) = self.window_base(&fields, row0, t) {
            let mut out = [0.0f32; N];
            for (o, f) in out.iter_mut().zip(fields) {
                *o = if w == LANES {
                    // SAFETY: every row's LANES values end at or before the window's last ≤ f.len()
                    combine_avx::<LANES>(|b| f.as_ptr().add(base + b * mf), &t.w)
                } else {
                    // SAFETY: as above
                    combine_avx_w(|b| f.as_ptr().add(base + b * mf), w, &t.w)
                };
            }
            return out;
        }
        self.eval_avx_wrapped(fields, row0, t)
    }

    /// [`eval_avx`](Self::eval_avx) for the taps that wrap (points near a face of the volume) or
    /// reach past a field: kept out of line so that the common case stays small.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline(never)]
    #[cold]
    unsafe fn eval_avx_wrapped<const N: usize>(&self, fields: [&[f32]; N], row0: usize, t: &Taps) -> [f32; N] {
        let (mf, ms) = (self.m[0], self.m[1]);
        let w = self.spec.width;
        // each tap row's offset in the fields (rows wrap periodically; a point near a face of
        // the volume reads rows from both ends), when the columns need no wrap
        let mut off = [0usize; LANES];
        let mut rows_ok = t.q[0] >= 0 && t.q[0] as usize + LANES <= mf;
        if rows_ok {
            // (no division unless the taps wrap)
            let q0 = if t.q[1] >= 0 && t.q[1] as usize + w <= ms {
                t.q[1] as usize
            } else {
                t.q[1].rem_euclid(ms as i64) as usize
            };
            for (b, o) in off.iter_mut().enumerate().take(w) {
                let q = if q0 + b < ms {
                    q0 + b
                } else if q0 + b < 2 * ms {
                    q0 + b - ms
                } else {
                    (q0 + b) % ms
                };
                match q.checked_sub(row0) {
                    Some(r) => *o = r * mf + t.q[0] as usize,
                    None => rows_ok = false,
                }
            }
        }
        let last = off[..w].iter().copied().max().unwrap_or(0) + LANES;
        let mut out = [0.0f32; N];
        for (o, f) in out.iter_mut().zip(fields) {
            if rows_ok && last <= f.len() {
                // SAFETY: every row offset + LANES ≤ f.len() (checked above)
                *o = combine_avx_w(|b| f.as_ptr().add(off[b]), w, &t.w);
            } else {
                *o = self.interpolate_rows(f, row0, t);
            }
        }
        out
    }

    #[inline(always)]
    fn eval_inline<const N: usize>(&self, fields: [&[f32]; N], row0: usize, tf: f64, ts: f64) -> [f32; N] {
        let t = self.taps(tf, ts);
        let mut out = [0.0f32; N];
        for (o, f) in out.iter_mut().zip(fields) {
            *o = self.interpolate_rows(f, row0, &t);
        }
        out
    }
}

const _: () = assert!(LANES == 8, "combine sums eight lanes");

/// Σ_b Σ_a w_s[b]·w_f[a]·row(b)[a]: the rows in two interleaved partial sums and a pairwise dot, so
/// that the dependency chains stay short.
#[inline(always)]
fn combine(row: impl Fn(usize) -> [f32; LANES], w: usize, tw: &[[f32; LANES]; 2]) -> f32 {
    // even rows into `e`, odd rows into `o`, each in row order (named, so they stay in registers)
    let (mut e, mut o) = ([0.0f32; LANES], [0.0f32; LANES]);
    let mut b = 0;
    while b + 1 < w {
        let (r0, r1) = (row(b), row(b + 1));
        let (w0, w1) = (tw[1][b], tw[1][b + 1]);
        for a in 0..LANES {
            e[a] += w0 * r0[a];
            o[a] += w1 * r1[a];
        }
        b += 2;
    }
    if b < w {
        let r0 = row(b);
        let w0 = tw[1][b];
        for a in 0..LANES {
            e[a] += w0 * r0[a];
        }
    }
    let mut s = [0.0f32; LANES];
    for a in 0..LANES {
        s[a] = (e[a] + o[a]) * tw[0][a];
    }
    ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]))
}

/// [`combine_avx_w`] for a width known at compile time (unrolled; the same operations).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn combine_avx<const W: usize>(row: impl Fn(usize) -> *const f32, tw: &[[f32; LANES]; 2]) -> f32 {
    combine_avx_w(row, W, tw)
}

/// [`combine`] in AVX registers: `row(b)` points at LANES readable values of row b (b < w).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn combine_avx_w(row: impl Fn(usize) -> *const f32, w: usize, tw: &[[f32; LANES]; 2]) -> f32 {
    use std::arch::x86_64::*;
    let s = weighted_rows_avx(row, w, tw);
    // lanes (s0+s1, s2+s3, ·, ·, s4+s5, s6+s7, ·, ·), then ((s0+s1)+(s2+s3)) and ((s4+s5)+(s6+s7))
    let h = _mm256_hadd_ps(s, s);
    let h = _mm256_hadd_ps(h, h);
    _mm_cvtss_f32(_mm_add_ss(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1)))
}

/// The lanes of [`combine`] before its final dot: (Σ_b w_s[b]·row(b)[a])·w_f[a], a < LANES.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn weighted_rows_avx(
    row: impl Fn(usize) -> *const f32,
    w: usize,
    tw: &[[f32; LANES]; 2],
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let (mut e, mut o) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    let mut b = 0;
    while b + 1 < w {
        let (r0, r1) = (_mm256_loadu_ps(row(b)), _mm256_loadu_ps(row(b + 1)));
        e = _mm256_add_ps(e, _mm256_mul_ps(_mm256_set1_ps(tw[1][b]), r0));
        o = _mm256_add_ps(o, _mm256_mul_ps(_mm256_set1_ps(tw[1][b + 1]), r1));
        b += 2;
    }
    if b < w {
        e = _mm256_add_ps(e, _mm256_mul_ps(_mm256_set1_ps(tw[1][b]), _mm256_loadu_ps(row(b))));
    }
    _mm256_mul_ps(_mm256_add_ps(e, o), _mm256_loadu_ps(tw[0].as_ptr()))
}

/// Four points' [`weighted_rows_avx`] lanes reduced at once, each as [`combine_avx_w`] reduces
/// one: ((s0+s1)+(s2+s3)) + ((s4+s5)+(s6+s7)), so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn reduce4_avx(s: [std::arch::x86_64::__m256; 4]) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    // (p0: s0+s1, s2+s3, p1: s0+s1, s2+s3 | p0: s4+s5, s6+s7, p1: s4+s5, s6+s7), the same for p2, p3
    let h01 = _mm256_hadd_ps(s[0], s[1]);
    let h23 = _mm256_hadd_ps(s[2], s[3]);
    // (p0..p3: (s0+s1)+(s2+s3) | p0..p3: (s4+s5)+(s6+s7))
    let h = _mm256_hadd_ps(h01, h23);
    _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::naive;
    use crate::C64;
    use rand::{Rng, SeedableRng};

    /// Random real slice [s][f] → (full f64 spectrum, f fastest; half C32 spectrum [s][f/2+1]).
    fn random_slice(nf: usize, ns: usize, r: &mut impl Rng) -> (Vec<C64>, Vec<C32>) {
        let x: Vec<f64> = (0..nf * ns).map(|_| r.gen_range(-1.0..1.0)).collect();
        let full = naive::rdft2(&x, [nf, ns]);
        let hf = nf / 2 + 1;
        let half = (0..ns)
            .flat_map(|s| (0..hf).map(move |f| (s, f)))
            .map(|(s, f)| C32::new(full[f + nf * s].re as f32, full[f + nf * s].im as f32))
            .collect();
        (full, half)
    }

    /// The window bounds hold what `eval` returns at every point they answer for (row subsets of
    /// the grid, sizes 1, 2, odd, even and prime, widths 2 to 8; random data and data with a
    /// constant offset, where the bounds are narrow); a non-finite grid value leaves no bounds.
    #[test]
    fn window_bounds_hold_the_evaluated_value() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let one = SliceFields { d: true, d_fast: false, d_slow: false, e: false };
        let (mut answered, mut points, mut narrowest) = (0usize, 0usize, f64::INFINITY);
        for (nf, ns) in [(1usize, 1usize), (2, 2), (3, 5), (8, 4), (13, 16), (41, 41), (64, 37)] {
            for (sigma, width) in [(1.5, 8), (2.0, 6), (1.25, 2), (1.5, 5)] {
                let plan = PointPlan::new(PointSpec { n_fast: nf, n_slow: ns, sigma, width }, one).unwrap();
                let [mf, ms] = plan.grid_size();
                let mut scratch = vec![C32::new(0.0, 0.0); plan.scratch_len()];
                for offset in [0.0f32, 40.0] {
                    let (_, mut half) = random_slice(nf, ns, &mut r);
                    half[0] += C32::new(offset * (nf * ns) as f32, 0.0);
                    let mut g = SliceOut::default();
                    let scale = 1.0 / (nf * ns) as f32;
                    plan.grid(&half, None, &vec![true; ms], scale, &mut g, &mut scratch).unwrap();
                    let rows = if r.gen_bool(0.5) {
                        0..ms
                    } else {
                        let a = r.gen_range(0..ms);
                        a..r.gen_range(a..=ms)
                    };
                    let field = &g.d[rows.start * mf..];
                    let mut wb = WindowBounds::default();
                    plan.window_bounds(field, rows.clone(), &mut wb);
                    plan.classify(&mut wb, &|b| 1 + (b[1] < 0.0) as u8 + 2 * (b[0] > 0.0) as u8);
                    for _ in 0..400 {
                        let t = [
                            r.gen_range(-0.2 * nf as f64..1.2 * nf as f64),
                            r.gen_range(-0.2 * ns as f64..1.2 * ns as f64),
                        ];
                        points += 1;
                        let got = plan.value_bounds(&wb, t[0], t[1]);
                        // the classified lookup answers exactly where and as the bounds do
                        let cls = |b: [f64; 2]| 1 + (b[1] < 0.0) as u8 + 2 * (b[0] > 0.0) as u8;
                        assert_eq!(plan.class_at(&wb, t[0], t[1]), got.map_or(0, cls));
                        let Some([lo, hi]) = got else { continue };
                        let [v] = plan.eval([field], rows.start, t[0], t[1]);
                        assert!(
                            lo <= v as f64 && v as f64 <= hi,
                            "{nf}×{ns} σ {sigma} w {width}: {v} outside [{lo}, {hi}]"
                        );
                        answered += 1;
                        narrowest = narrowest.min((hi - lo) / (v as f64).abs().max(1e-30));
                    }
                    let mut bad = field[..rows.len() * mf].to_vec();
                    if let Some(x) = bad.get_mut(rows.len() * mf / 2) {
                        *x = f32::NAN;
                        plan.window_bounds(&bad, rows.clone(), &mut wb);
                        assert!(plan.value_bounds(&wb, nf as f64 / 2.0, ns as f64 / 2.0).is_none());
                    }
                }
            }
        }
        println!("window bounds: {answered} of {points} random points answered, every value inside; narrowest relative width {narrowest:.1e}");
        // (grids narrower than the taps, and wrapping taps, get no bounds)
        assert!(answered > 2000 && narrowest < 0.2, "{answered} of {points}, narrowest {narrowest}");
    }

    /// Every field at random points (inside and outside one period) against the exact interpolant
    /// and its derivatives, on sizes 1, 2, odd, even and prime, for both kernels the renderer uses.
    #[test]
    fn matches_the_exact_interpolant_at_random_points() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
        for (nf, ns) in [(1usize, 1usize), (2, 2), (1, 7), (3, 5), (8, 4), (13, 16), (41, 41), (64, 37)] {
            for (sigma, width, tol) in [(1.5, 8, 6e-6), (2.0, 8, 6e-7)] {
                let (full_d, half_d) = random_slice(nf, ns, &mut r);
                let (full_e, half_e) = random_slice(nf, ns, &mut r);
                let plan = PointPlan::new(PointSpec { n_fast: nf, n_slow: ns, sigma, width }, all).unwrap();
                let plain =
                    PointPlan::new(PointSpec { n_fast: nf, n_slow: ns, sigma, width }, all).unwrap().without_simd();
                let [mf, ms] = plan.grid_size();
                let mut scratch = vec![C32::new(f32::NAN, 7.0); plan.scratch_len()];
                let mut g = SliceOut::default();
                plan.grid(&half_d, Some(&half_e), &vec![true; ms], 1.0 / (nf * ns) as f32, &mut g, &mut scratch)
                    .unwrap();
                assert_eq!(g.d.len(), mf * ms);
                let scale: f64 = 1.0; // random data in [−1, 1]
                let mut worst = [0.0f64; 4];
                for _ in 0..300 {
                    let t = [
                        r.gen_range(-1.5 * nf as f64..2.5 * nf as f64),
                        r.gen_range(-1.5 * ns as f64..2.5 * ns as f64),
                    ];
                    let tp = plan.taps(t[0], t[1]);
                    let one = [&g.d, &g.d_fast, &g.d_slow, &g.e].map(|f| plan.interpolate(f, &tp));
                    let got = plan.eval([&g.d, &g.d_fast, &g.d_slow, &g.e], 0, t[0], t[1]);
                    let plain = plain.eval([&g.d, &g.d_fast, &g.d_slow, &g.e], 0, t[0], t[1]);
                    // one set of taps for all fields, and SIMD dispatch, change no bit
                    assert_eq!(got.map(f32::to_bits), one.map(f32::to_bits));
                    assert_eq!(got.map(f32::to_bits), plain.map(f32::to_bits));
                    let got = got.map(|v| v as f64);
                    let want = [
                        naive::interpolant_nd(&full_d, &[nf, ns], &t, &[false, false]).re,
                        naive::interpolant_nd(&full_d, &[nf, ns], &t, &[true, false]).re,
                        naive::interpolant_nd(&full_d, &[nf, ns], &t, &[false, true]).re,
                        naive::interpolant_nd(&full_e, &[nf, ns], &t, &[false, false]).re,
                    ];
                    for c in 0..4 {
                        // derivatives scale with the frequency: relative to 2π·max(n)/2 per sample
                        let s = if c == 1 || c == 2 { std::f64::consts::PI * nf.max(ns) as f64 } else { scale };
                        worst[c] = worst[c].max((got[c] - want[c]).abs() / s.max(1.0));
                    }
                }
                eprintln!(
                    "{nf}×{ns} σ {sigma} width {width}: worst relative error per field {:.2e} (bound {tol:.0e})",
                    worst.iter().cloned().fold(0.0, f64::max)
                );
                for c in 0..4 {
                    assert!(worst[c] < tol, "{nf}×{ns} σ {sigma}: field {c} error {:.2e}", worst[c]);
                }
            }
        }
    }

    /// `eval_many` gives `eval`'s bits at every point, in both dispatches: points inside, near and
    /// across the faces (where the taps wrap), on a field holding a subset of the grid rows, for
    /// every width, on sizes 1, 2, odd, even and prime, and any number of points (the groups of
    /// four and the rest).
    #[test]
    fn eval_many_gives_the_bits_of_eval() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
        for (nf, ns) in [(1usize, 1usize), (2, 2), (7, 3), (16, 12), (41, 41), (37, 64)] {
            for width in [2, 3, 5, 7, 8] {
                let spec = PointSpec { n_fast: nf, n_slow: ns, sigma: 2.0, width };
                let (_, half_d) = random_slice(nf, ns, &mut r);
                let (_, half_e) = random_slice(nf, ns, &mut r);
                let plan = PointPlan::new(spec, all).unwrap();
                let [_, ms] = plan.grid_size();
                let mut scratch = vec![C32::new(0.0, 0.0); plan.scratch_len()];
                let mut g = SliceOut::default();
                plan.grid(&half_d, Some(&half_e), &vec![true; ms], 1.0, &mut g, &mut scratch).unwrap();
                let fields = [&g.d[..], &g.d_fast[..], &g.d_slow[..], &g.e[..]];
                for plain in [false, true] {
                    let plan = if plain {
                        PointPlan::new(spec, all).unwrap().without_simd()
                    } else {
                        PointPlan::new(spec, all).unwrap()
                    };
                    for count in [0usize, 1, 3, 4, 5, 8, 63] {
                        // half of the points inside (well away from the faces), half anywhere
                        let pts: Vec<[f64; 2]> = (0..count)
                            .map(|p| {
                                let (f, s) = if p % 2 == 0 { (0.3..0.7, 0.3..0.7) } else { (-1.5..2.5, -1.5..2.5) };
                                [r.gen_range(f) * nf as f64, r.gen_range(s) * ns as f64]
                            })
                            .collect();
                        let mut one = vec![[0.0f32; 1]; count];
                        plan.eval_many([fields[0]], 0, &pts, &mut one);
                        let mut four = vec![[0.0f32; 4]; count];
                        plan.eval_many(fields, 0, &pts, &mut four);
                        for (p, t) in pts.iter().enumerate() {
                            let want = plan.eval(fields, 0, t[0], t[1]).map(f32::to_bits);
                            assert_eq!(four[p].map(f32::to_bits), want, "{nf}×{ns} w {width} point {t:?}");
                            assert_eq!(one[p][0].to_bits(), want[0], "{nf}×{ns} w {width} point {t:?}");
                        }
                        // a field holding grid rows row0.. only: points whose taps lie in them
                        let row0 = ms / 3;
                        let sub: Vec<&[f32]> = fields.iter().map(|f| &f[row0 * plan.grid_size()[0]..]).collect();
                        let sub = [sub[0], sub[1], sub[2], sub[3]];
                        let inside: Vec<[f64; 2]> = pts
                            .iter()
                            .copied()
                            .filter(|t| {
                                let rows = plan.rows_of(t[1]);
                                rows.start >= row0 as i64 && rows.end <= ms as i64
                            })
                            .collect();
                        let mut got = vec![[0.0f32; 4]; inside.len()];
                        plan.eval_many(sub, row0, &inside, &mut got);
                        for (p, t) in inside.iter().enumerate() {
                            let want = plan.eval(sub, row0, t[0], t[1]).map(f32::to_bits);
                            assert_eq!(got[p].map(f32::to_bits), want, "rows {row0}.., point {t:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn rows_of_covers_the_taps() {
        let plan = PointPlan::new(
            PointSpec { n_fast: 9, n_slow: 10, sigma: 2.0, width: 8 },
            SliceFields { d: true, ..Default::default() },
        )
        .unwrap();
        for t in [-3.2, 0.0, 0.49, 5.5, 9.99] {
            let tp = plan.taps(1.0, t);
            assert_eq!(plan.rows_of(t), tp.q[1]..tp.q[1] + 8);
        }
    }
}
