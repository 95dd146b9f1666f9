//! The "exponential of semicircle" (ES) kernel of the non-uniform FFT (Barnett, Magland & af
//! Klinteberg, FINUFFT 2019) and its use to evaluate a band-limited slice at arbitrary points.
//!
//! Evaluation at a point t (stored-sample units) of the symmetric interpolant
//! `x(t) = (1/N) Σ_k c_k e^{2πikt/N}` from a grid of M ≥ σN points (σ the oversampling): with
//! `g[q] = (1/N) Σ_k (c_k / φ̂(k/M)) e^{2πikq/M}` (zero padding N → M with the Nyquist split and
//! the real even factor 1/φ̂, then an inverse FFT of length M),
//! `Σ_q g[q mod M] φ(tM/N − q) = x(t) + Σ_{l≠0} …` by Poisson summation: the aliasing terms are
//! bounded by φ̂(k/M ± l)/φ̂(k/M) ≤ φ̂(1 − 1/(2σ))/φ̂(1/(2σ)), which the kernel makes ~10^{1−w} for
//! σ = 2 (w taps). φ(z) = exp(β(√(1 − (2z/w)²) − 1)) for |z| < w/2, 0 outside; φ̂ has no closed
//! form and is computed by Gauss–Legendre quadrature (once per view per frequency). In 2D the
//! kernel is the product of the 1D ones, and so is the deapodization.
//!
//! The weights of the w taps around a point come from a table of φ at 2048 fractional offsets per
//! tap (linear interpolation, error ≤ 2e-7 of φ(0) = 1, and ≤ e^{−β} at the kernel's edge), laid out [offset][tap] with [`LANES`]
//! values per offset so that one point's weights are one vector load per table row.

use crate::{Error, Result};

/// Taps per axis of the tabulated weights (the kernel width w ≤ LANES; unused taps weigh 0).
pub const LANES: usize = 8;
/// Table entries per unit of fractional offset.
const TABLE_STEPS: usize = 2048;

/// The ES kernel of width `w` grid points and shape `beta`, with its weight table.
#[derive(Clone, Debug)]
pub struct EsKernel {
    w: usize,
    beta: f64,
    /// (TABLE_STEPS + 1) rows of LANES weights: row n holds φ(w/2 − n/TABLE_STEPS − l), l < w.
    /// (A fixed length, so that an index clamped below TABLE_STEPS needs no bounds check.)
    table: Box<[[f32; LANES]; TABLE_STEPS + 1]>,
}

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton on the Legendre recurrence).
fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
            let dx = p1 / dp;
            x -= dx;
            if dx.abs() < 1e-16 {
                break;
            }
        }
        out.push((x, 2.0 / ((1.0 - x * x) * dp * dp)));
    }
    out
}

impl EsKernel {
    /// A kernel of `w` taps (2 ≤ w ≤ [`LANES`]) for oversampling `sigma` (≥ 1.25): β = 0.97·π·w·(1 −
    /// 1/(2σ)), the FINUFFT choice.
    pub fn new(w: usize, sigma: f64) -> Result<EsKernel> {
        if !(2..=LANES).contains(&w) {
            return Err(Error::invalid("<ES kernel>", format!("width {w} must be in 2..={LANES}")));
        }
        if !(sigma.is_finite() && sigma >= 1.25) {
            return Err(Error::invalid("<ES kernel>", format!("oversampling {sigma} must be ≥ 1.25")));
        }
        let beta = 0.97 * std::f64::consts::PI * w as f64 * (1.0 - 0.5 / sigma);
        let mut k = EsKernel { w, beta, table: Box::new([[0.0; LANES]; TABLE_STEPS + 1]) };
        let rows: Vec<[f32; LANES]> = (0..=TABLE_STEPS)
            .map(|n| {
                let f = n as f64 / TABLE_STEPS as f64;
                let mut row = [0.0f32; LANES];
                for (l, v) in row.iter_mut().enumerate().take(w) {
                    *v = k.phi(w as f64 / 2.0 - f - l as f64) as f32;
                }
                row
            })
            .collect();
        k.table.copy_from_slice(&rows);
        Ok(k)
    }

    /// The width that reaches a relative accuracy of about `tol` at oversampling `sigma` (the
    /// aliasing bound e^{−πw√(1−1/σ)} of the ES kernel, plus one tap of margin for f32 weights),
    /// or None when more than [`LANES`] taps would be needed.
    pub fn width_for(tol: f64, sigma: f64) -> Option<usize> {
        if !(tol > 0.0 && sigma > 1.0) {
            return None;
        }
        let w = ((1.0 / tol).ln() / (std::f64::consts::PI * (1.0 - 1.0 / sigma).sqrt())).ceil() as usize;
        let w = w.max(2);
        (w <= LANES).then_some(w)
    }

    pub fn width(&self) -> usize {
        self.w
    }

    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// φ(z) for z in grid units.
    pub fn phi(&self, z: f64) -> f64 {
        let t = 2.0 * z / self.w as f64;
        if t.abs() >= 1.0 {
            0.0
        } else {
            (self.beta * ((1.0 - t * t).sqrt() - 1.0)).exp()
        }
    }

    /// φ̂(ξ) = ∫ φ(z) e^{−2πiξz} dz (real, even), ξ in cycles per grid unit.
    pub fn phi_hat(&self, xi: f64) -> f64 {
        self.phi_hat_all(&[xi])[0]
    }

    /// φ̂ at many frequencies with one set of quadrature nodes.
    pub fn phi_hat_all(&self, xi: &[f64]) -> Vec<f64> {
        let half = self.w as f64 / 2.0;
        let nodes = gauss_legendre(2 * self.w + 48);
        // z = half·(x + 1)/2 on [0, half]; φ̂(ξ) = 2∫₀^half φ(z) cos(2πξz) dz
        let pts: Vec<(f64, f64)> = nodes.iter().map(|&(x, wt)| (half * (x + 1.0) / 2.0, wt * half / 2.0)).collect();
        let vals: Vec<f64> = pts.iter().map(|&(z, _)| self.phi(z)).collect();
        xi.iter()
            .map(|&f| {
                2.0 * pts
                    .iter()
                    .zip(&vals)
                    .map(|(&(z, wt), &v)| wt * v * (2.0 * std::f64::consts::PI * f * z).cos())
                    .sum::<f64>()
            })
            .collect()
    }

    /// The deapodization factors 1/φ̂(k/m) for the signed frequencies k = −n/2 … n/2 of a stored
    /// axis of length n evaluated from a grid of m points, indexed by k + n/2.
    pub fn deapodization(&self, n: usize, m: usize) -> Vec<f64> {
        let h = (n / 2) as i64;
        let xi: Vec<f64> = (-h..=h).map(|k| k as f64 / m as f64).collect();
        self.phi_hat_all(&xi).into_iter().map(|v| 1.0 / v).collect()
    }

    /// u = tau − w/2 and the first grid index q0 = ⌊u⌋ + 1 of the taps of a point at grid
    /// coordinate `tau` (the q0 of [`weights`](Self::weights)).
    #[inline(always)]
    pub fn first(&self, tau: f64) -> (f64, i64) {
        let u = tau - self.w as f64 / 2.0;
        // floor without a libm call (u is finite and far inside i64)
        let t = u as i64;
        (u, if (t as f64) > u { t } else { t + 1 })
    }

    /// Bounds [s_min, s_max] on the exact sum of the f32 weights that [`weights`](Self::weights)
    /// returns for any point (all weights are ≥ 0; each is a convex combination of two adjacent
    /// table rows, rounded once per operation, hence the relative 1e-6 of margin).
    pub fn weight_sum_bounds(&self) -> [f64; 2] {
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for pair in self.table.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            let s_lo: f64 = (0..LANES).map(|l| a[l].min(b[l]) as f64).sum();
            let s_hi: f64 = (0..LANES).map(|l| a[l].max(b[l]) as f64).sum();
            lo = lo.min(s_lo);
            hi = hi.max(s_hi);
        }
        [lo * (1.0 - 1e-6), hi * (1.0 + 1e-6)]
    }

    /// The taps of a point at grid coordinate `tau`: the first grid index q0 and the weights
    /// φ(tau − q0 − l), l < LANES (zero beyond the width).
    #[inline(always)]
    pub fn weights(&self, tau: f64) -> (i64, [f32; LANES]) {
        let (u, q0) = self.first(tau);
        // f = q0 − u ∈ (0, 1]: tap l sits at z = w/2 − f − l
        let pos = (q0 as f64 - u) * TABLE_STEPS as f64;
        let n = (pos as usize).min(TABLE_STEPS - 1);
        let fr = (pos - n as f64) as f32;
        let (a, b) = (&self.table[n], &self.table[n + 1]);
        let mut out = [0.0f32; LANES];
        for l in 0..LANES {
            out[l] = a[l] + (b[l] - a[l]) * fr;
        }
        (q0, out)
    }
}

impl EsKernel {
    /// [`weights`](Self::weights) of four points at once, the same operations lane by lane (so the
    /// same bits): the first grid indices and the weights per point. None unless every `tau` is
    /// well inside ±2³⁰ (then the scalar function is the one to call).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    pub unsafe fn weights4_avx(&self, tau: [f64; 4]) -> Option<([i64; 4], [[f32; LANES]; 4])> {
        use std::arch::x86_64::*;
        let u = _mm256_sub_pd(_mm256_loadu_pd(tau.as_ptr()), _mm256_set1_pd(self.w as f64 / 2.0));
        // (false for NaN: the ordered comparisons)
        let lim = (1u64 << 30) as f64;
        let inside = _mm256_and_pd(
            _mm256_cmp_pd(u, _mm256_set1_pd(-lim), _CMP_GT_OQ),
            _mm256_cmp_pd(u, _mm256_set1_pd(lim), _CMP_LT_OQ),
        );
        if _mm256_movemask_pd(inside) != 0b1111 {
            return None;
        }
        // q0 = ⌊u⌋ + 1, exactly what `first` computes for these u
        let q0 = _mm256_add_pd(_mm256_floor_pd(u), _mm256_set1_pd(1.0));
        let pos = _mm256_mul_pd(_mm256_sub_pd(q0, u), _mm256_set1_pd(TABLE_STEPS as f64));
        // pos > 0: truncation is `as usize`
        let n = _mm256_min_pd(
            _mm256_round_pd(pos, _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC),
            _mm256_set1_pd((TABLE_STEPS - 1) as f64),
        );
        let fr = _mm256_cvtpd_ps(_mm256_sub_pd(pos, n));
        let (mut qi, mut ni, mut frs) = ([0i32; 4], [0i32; 4], [0.0f32; 4]);
        _mm_storeu_si128(qi.as_mut_ptr() as *mut __m128i, _mm256_cvttpd_epi32(q0));
        _mm_storeu_si128(ni.as_mut_ptr() as *mut __m128i, _mm256_cvttpd_epi32(n));
        _mm_storeu_ps(frs.as_mut_ptr(), fr);
        let mut w = [[0.0f32; LANES]; 4];
        for p in 0..4 {
            // (n ≤ TABLE_STEPS − 1 already: the clamp only tells the compiler)
            let n = (ni[p] as usize).min(TABLE_STEPS - 1);
            let (a, b) = (&self.table[n], &self.table[n + 1]);
            let (a, b) = (_mm256_loadu_ps(a.as_ptr()), _mm256_loadu_ps(b.as_ptr()));
            let v = _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), _mm256_set1_ps(frs[p])));
            _mm256_storeu_ps(w[p].as_mut_ptr(), v);
        }
        Some((qi.map(i64::from), w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::{full_terms, naive};
    use crate::C64;
    use rand::{Rng, SeedableRng};

    /// `weights4_avx` gives `weights`' bits: points at and near integers, both signs, ±0, tiny and
    /// large offsets; None for points it does not answer (NaN, infinities, beyond ±2³⁰).
    #[test]
    fn four_points_at_once_give_the_bits_of_one() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx") {
                eprintln!("SKIPPED: this CPU has no AVX, so weights4_avx is never called");
                return;
            }
            let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            for w in 2..=LANES {
                let k = EsKernel::new(w, 2.0).unwrap();
                let mut taus: Vec<f64> = vec![0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 3.0, 1e-300, -1e-300, 1e6 + 0.25, -7.75];
                taus.extend(
                    [1.0f64, 2.0, 5.0, 100.0]
                        .iter()
                        .flat_map(|&v| [v.next_up(), v.next_down(), -v.next_up(), -v.next_down()]),
                );
                for _ in 0..400 {
                    taus.push(r.gen_range(-300.0..300.0));
                    taus.push(r.gen_range(-3.0..3.0f64).round() + r.gen_range(-1e-12..1e-12));
                }
                for c in taus.chunks_exact(4) {
                    let tau = [c[0], c[1], c[2], c[3]];
                    // SAFETY: AVX is present (checked above)
                    let (q, wt) = unsafe { k.weights4_avx(tau) }.expect("finite points inside ±2³⁰");
                    for p in 0..4 {
                        let (q1, w1) = k.weights(tau[p]);
                        assert_eq!(q[p], q1, "w {w} tau {}", tau[p]);
                        assert_eq!(wt[p].map(f32::to_bits), w1.map(f32::to_bits), "w {w} tau {}", tau[p]);
                    }
                }
                for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 2e9, -2e9] {
                    // SAFETY: as above
                    assert!(unsafe { k.weights4_avx([0.5, bad, 1.0, 2.0]) }.is_none());
                }
            }
        }
    }

    #[test]
    fn gauss_legendre_integrates_polynomials_and_the_kernel_transform_is_consistent() {
        let gl = gauss_legendre(20);
        for p in 0..30 {
            let got: f64 = gl.iter().map(|&(x, w)| w * x.powi(p)).sum();
            let want = if p % 2 == 1 { 0.0 } else { 2.0 / (p as f64 + 1.0) };
            assert!((got - want).abs() < 1e-13, "x^{p}: {got} vs {want}");
        }
        // φ̂(0) = ∫φ by a fine midpoint rule, independently of the quadrature
        let k = EsKernel::new(7, 2.0).unwrap();
        let n = 200_000;
        let h = 7.0 / n as f64;
        let mid: f64 = (0..n).map(|i| k.phi(-3.5 + (i as f64 + 0.5) * h) * h).sum();
        assert!((k.phi_hat(0.0) - mid).abs() < 1e-7 * mid);
        let xi = 0.37;
        let mid: f64 = (0..n)
            .map(|i| {
                let z = -3.5 + (i as f64 + 0.5) * h;
                k.phi(z) * (2.0 * std::f64::consts::PI * xi * z).cos() * h
            })
            .sum();
        assert!((k.phi_hat(xi) - mid).abs() < 1e-7 * k.phi_hat(0.0));
    }

    #[test]
    fn table_weights_match_the_kernel() {
        let k = EsKernel::new(6, 2.0).unwrap();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let tau: f64 = r.gen_range(-50.0..50.0);
            let (q0, w) = k.weights(tau);
            for l in 0..LANES {
                let want = if l < 6 { k.phi(tau - (q0 + l as i64) as f64) } else { 0.0 };
                // 2e-7 inside; near the edge (where φ ~ e^{−β} has a square-root slope) up to e^{−β}
                let tol = 2e-7 + (-k.beta()).exp();
                assert!((w[l] as f64 - want).abs() < tol, "tau {tau} tap {l}: {} vs {want}", w[l]);
            }
            // every grid point within w/2 of tau is a tap
            assert!(tau - (q0 as f64) < 3.0 && tau - (q0 as f64) > 2.0 - 1e-12);
        }
    }

    /// 1D: grid values from the deapodized, zero-padded spectrum (naive f64 inverse DFT), then the
    /// tabulated taps, against the exact interpolant at random points, on sizes 1, 2, odd, even
    /// and prime.
    #[test]
    fn evaluates_the_interpolant_at_arbitrary_points() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for n in [1usize, 2, 3, 4, 5, 7, 8, 13, 16, 41, 64] {
            for (w, sigma) in [(7usize, 2.0f64), (6, 2.5), (5, 4.0), (8, 2.0), (8, 1.5), (8, 1.25)] {
                let m = crate::spectral::next_smooth((sigma * n as f64).ceil() as usize);
                let k = EsKernel::new(w, m as f64 / n as f64).unwrap();
                let c: Vec<C64> = (0..n).map(|_| C64::new(r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0))).collect();
                let deap = k.deapodization(n, m);
                let mut padded = vec![C64::new(0.0, 0.0); m];
                for (b, kk, wt) in full_terms(n) {
                    padded[kk.rem_euclid(m as i64) as usize] += c[b] * wt as f64 * deap[(kk + (n / 2) as i64) as usize];
                }
                let g: Vec<C64> = naive::idft(&padded).into_iter().map(|v| v / n as f64).collect();
                let scale: f64 = c.iter().map(|v| v.norm()).sum::<f64>() / n as f64;
                let mut worst = 0.0f64;
                for _ in 0..200 {
                    let t: f64 = r.gen_range(-2.0 * n as f64..3.0 * n as f64);
                    let (q0, wt) = k.weights(t * m as f64 / n as f64);
                    let mut s = C64::new(0.0, 0.0);
                    for l in 0..w {
                        s += g[(q0 + l as i64).rem_euclid(m as i64) as usize] * wt[l] as f64;
                    }
                    worst = worst.max((s - naive::interpolant(&c, t)).norm() / scale);
                }
                // measured worst cases ×3 (relative to Σ|c|/N): 7 taps at σ = 2 reach 7e-7; 8 taps 2.1e-7 at σ = 2,
                // 1.6e-6 at σ = 1.5, 2.3e-5 at σ = 1.25
                let bound = match w {
                    8 if sigma < 1.4 => 1e-4,
                    8 if sigma < 1.9 => 5e-6,
                    8 => 1e-6,
                    7 => 2e-6,
                    6 => 1e-5,
                    _ => 5e-5,
                };
                assert!(worst < bound, "n {n} w {w} σ {sigma}: error {worst:.2e} > {bound:.1e}");
            }
        }
    }

    #[test]
    fn width_for_tolerance() {
        assert_eq!(EsKernel::width_for(1e-6, 2.0), Some(7));
        assert!(EsKernel::width_for(1e-6, 4.0).unwrap() <= 6);
        assert_eq!(EsKernel::width_for(1e-12, 2.0), None);
        assert!(EsKernel::new(9, 2.0).is_err() && EsKernel::new(4, 1.0).is_err());
    }
}
