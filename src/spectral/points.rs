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
}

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
        Ok(PointPlan { spec, m, rate, kernel, grid, avx })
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
        let t = self.taps(tf, ts);
        let (mf, ms) = (self.m[0], self.m[1]);
        let w = self.spec.width;
        // the common case: no wrap on either axis, the rows in place one after the other
        if t.q[0] >= 0 && t.q[0] as usize + LANES <= mf && t.q[1] >= row0 as i64 && t.q[1] as usize + w <= ms {
            let base = (t.q[1] as usize - row0) * mf + t.q[0] as usize;
            let last = base + (w - 1) * mf + LANES;
            if fields.iter().all(|f| last <= f.len()) {
                let mut out = [0.0f32; N];
                for (o, f) in out.iter_mut().zip(fields) {
                    *o = if w == LANES {
                        // SAFETY: every row's LANES values end at or before `last` ≤ f.len()
                        combine_avx::<LANES>(|b| f.as_ptr().add(base + b * mf), &t.w)
                    } else {
                        // SAFETY: as above
                        combine_avx_w(|b| f.as_ptr().add(base + b * mf), w, &t.w)
                    };
                }
                return out;
            }
        }
        self.eval_avx_wrapped(fields, row0, &t)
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
    let s = _mm256_mul_ps(_mm256_add_ps(e, o), _mm256_loadu_ps(tw[0].as_ptr()));
    // lanes (s0+s1, s2+s3, ·, ·, s4+s5, s6+s7, ·, ·), then ((s0+s1)+(s2+s3)) and ((s4+s5)+(s6+s7))
    let h = _mm256_hadd_ps(s, s);
    let h = _mm256_hadd_ps(h, h);
    _mm_cvtss_f32(_mm_add_ss(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1)))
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
