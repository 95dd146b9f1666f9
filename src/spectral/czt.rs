//! Chirp-z (Bluestein) evaluation of the symmetric interpolant on an arbitrary grid (NUMERICS.md §5).
//!
//! Consumes the full (unnormalised, rustfft convention) N-point spectrum of one line and produces
//! `y[m] = x(t0 + m·Δ)`, m < M, for any real t0 and Δ, where x is the symmetric trigonometric
//! interpolant (1/N included; sample n at t = n). For |Δ| > 1 (minification) only the terms with
//! |k| < N/(2|Δ|) are kept, so the coarse grid does not alias. Cost: two FFTs of a smooth length
//! P ≥ L + M − 1 (L = number of signed terms); the kernel FFT is computed once per plan and shared by
//! every line evaluated with it.
//!
//! With k = k_min + j: `y[m] = (1/N)·e^{2πi k_min t_m/N}·W^{m²/2}·Σ_j (a_j W^{j²/2}) W^{−(m−j)²/2}`,
//! `a_j = c_j e^{2πi j t0/N}`, `W = e^{2πiΔ/N}`. All phases are formed in f64 from exact integers
//! (j², j·…) and reduced before exp; f32 chirp phases would cost ~1000× the data rounding.

use super::next_smooth;
use crate::{Error, Result, C32, C64};
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;

/// Largest accepted input or output length.
pub const MAX_CZT_LEN: usize = 1 << 24;

fn bad(what: impl Into<String>) -> Error {
    Error::invalid("<chirp-z>", what)
}

/// e^{iπ·ph} for a phase given in units of π, reduced mod 2 first.
fn cis_pi(ph: f64) -> C64 {
    C64::from_polar(1.0, PI * ph.rem_euclid(2.0))
}

fn to32(z: C64) -> C32 {
    C32::new(z.re as f32, z.im as f32)
}

/// The Bluestein core shared by every line of a view: `y[m] = Σ_{j<L} c_j e^{2πi (k_min+j) t_m/N}`,
/// t_m = t0 + m·Δ, m < M ≤ `m_max`, for fixed (N, k_min, L, m_max, Δ) and any t0 (per call).
/// The kernel FFT is computed once; the t0-dependent factors ([`ChirpAxis::factors`]) once per t0
/// and shared by all lines with that t0. No normalisation: the caller's `scale` goes into `post`.
pub struct ChirpAxis {
    n: usize,
    kmin: i64,
    len_l: usize,
    m_max: usize,
    delta: f64,
    p: usize,
    /// FFT of the kernel W^{−n²/2}, n = −(L−1)..m_max−1 (circular), divided by P
    kernel: Vec<C32>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
    fft_scratch: usize,
}

impl ChirpAxis {
    /// Errors on zero or too large lengths and a non-finite Δ.
    pub fn new(n: usize, kmin: i64, len_l: usize, m_max: usize, delta: f64) -> Result<Self> {
        for (name, v) in [("n", n), ("terms", len_l), ("outputs", m_max)] {
            if v == 0 || v > MAX_CZT_LEN {
                return Err(bad(format!("{name} = {v} must be in 1..={MAX_CZT_LEN}")));
            }
        }
        if !delta.is_finite() {
            return Err(bad(format!("delta = {delta} must be finite")));
        }
        let p = next_smooth(len_l + m_max - 1);
        let mut planner = FftPlanner::<f32>::new();
        let fwd = planner.plan_fft_forward(p);
        let inv = planner.plan_fft_inverse(p);
        let fft_scratch = fwd.get_inplace_scratch_len().max(inv.get_inplace_scratch_len());
        let chirp = |j: usize| chirp(delta, n, j);
        let mut kernel = vec![C64::new(0.0, 0.0); p];
        for (i, v) in kernel.iter_mut().enumerate().take(m_max) {
            *v = chirp(i).conj();
        }
        for i in 1..len_l {
            kernel[p - i] = chirp(i).conj();
        }
        // the kernel's FFT in f64 (once per view), 1/P folded in
        let mut k64 = kernel;
        FftPlanner::<f64>::new().plan_fft_forward(p).process(&mut k64);
        let kernel = k64.iter().map(|&z| to32(z / p as f64)).collect();
        Ok(ChirpAxis { n, kmin, len_l, m_max, delta, p, kernel, fwd, inv, fft_scratch })
    }

    /// The convolution length P (smooth, ≥ L + m_max − 1): each line occupies P values.
    pub fn fft_len(&self) -> usize {
        self.p
    }

    pub fn terms(&self) -> usize {
        self.len_l
    }

    pub fn max_outputs(&self) -> usize {
        self.m_max
    }

    /// Scratch of the FFTs (elements of C32) that [`ChirpAxis::convolve`] needs.
    pub fn fft_scratch_len(&self) -> usize {
        self.fft_scratch
    }

    /// The factors for grids starting at t0 with `m` ≤ m_max outputs: `pre[j] = e^{2πi j t0/N}·W^{j²/2}`
    /// (j < L), `post[i] = scale·W^{i²/2}·e^{2πi k_min t_i/N}` (i < m). Phases in f64, reduced before exp.
    pub fn factors(&self, t0: f64, m: usize, scale: f64, pre: &mut [C32], post: &mut [C32]) -> Result<()> {
        if !t0.is_finite() || m > self.m_max || pre.len() < self.len_l || post.len() < m {
            return Err(bad(format!(
                "factors for t0 = {t0}, {m} outputs (max {}), buffers {} / {}",
                self.m_max,
                pre.len(),
                post.len()
            )));
        }
        let nf = self.n as f64;
        let t0r = t0.rem_euclid(nf);
        for (j, v) in pre[..self.len_l].iter_mut().enumerate() {
            // e^{2πi j t0/N}: j·t0 reduced mod N
            let off = cis_pi(2.0 * (j as f64 * t0r).rem_euclid(nf) / nf);
            *v = to32(off * chirp(self.delta, self.n, j));
        }
        for (i, v) in post[..m].iter_mut().enumerate() {
            // t_i reduced mod N before multiplying by the integer k_min
            let ti = (t0 + i as f64 * self.delta).rem_euclid(nf);
            let ph = 2.0 * (self.kmin as f64 * ti).rem_euclid(nf) / nf;
            *v = to32(chirp(self.delta, self.n, i) * cis_pi(ph) * scale);
        }
        Ok(())
    }

    /// In place on every line of `u` (`u.len()` a multiple of P): line values 0..L must hold
    /// `c_j·pre[j]` and L..P zeros; afterwards value i < m of each line times `post[i]` is y[i].
    pub fn convolve(&self, u: &mut [C32], fft_scratch: &mut [C32]) {
        debug_assert_eq!(u.len() % self.p, 0);
        let fs = &mut fft_scratch[..self.fft_scratch];
        self.fwd.process_with_scratch(u, fs);
        for line in u.chunks_exact_mut(self.p) {
            for (x, &k) in line.iter_mut().zip(&self.kernel) {
                *x *= k;
            }
        }
        self.inv.process_with_scratch(u, fs);
    }
}

/// W^{j²/2} = e^{iπΔ j²/N}: j² exact in u64 → f64, phase reduced mod 2 (units of π).
fn chirp(delta: f64, n: usize, j: usize) -> C64 {
    cis_pi(delta * ((j as u64 * j as u64) as f64) / n as f64)
}

/// A chirp-z evaluation plan for fixed (n, m, t0, Δ).
pub struct CztPlan {
    n: usize,
    m: usize,
    /// (source bin, coefficient index j, weight) of the kept signed terms
    terms: Vec<(usize, usize, f32)>,
    axis: ChirpAxis,
    /// e^{2πi j t0/N}·W^{j²/2}, j < L
    pre: Vec<C32>,
    /// W^{m²/2}·e^{2πi k_min t_m/N}/N, m < M
    post: Vec<C32>,
}

impl CztPlan {
    /// Plans `y[m] = x(t0 + m·delta)` for m < `m` from an `n`-point spectrum. Errors on zero or too
    /// large lengths and non-finite t0 / delta.
    pub fn new(n: usize, m: usize, t0: f64, delta: f64) -> Result<Self> {
        if n == 0 || n > MAX_CZT_LEN || m == 0 || m > MAX_CZT_LEN {
            return Err(bad(format!("lengths n = {n}, m = {m} must be in 1..={MAX_CZT_LEN}")));
        }
        if !(t0.is_finite() && delta.is_finite()) {
            return Err(bad(format!("t0 = {t0} and delta = {delta} must be finite")));
        }
        let nf = n as f64;
        // signed terms (Nyquist split), band-limited for minification
        let keep = |k: i64| delta.abs() <= 1.0 || (2 * k.unsigned_abs()) as f64 * delta.abs() < nf;
        let raw: Vec<(usize, i64, f32)> = super::full_terms(n).filter(|&(_, k, _)| keep(k)).collect();
        // k = 0 is always kept, so raw is non-empty
        let kmin = raw.iter().map(|t| t.1).min().unwrap_or(0);
        let kmax = raw.iter().map(|t| t.1).max().unwrap_or(0);
        let len_l = (kmax - kmin) as usize + 1;
        let terms: Vec<(usize, usize, f32)> = raw.iter().map(|&(b, k, w)| (b, (k - kmin) as usize, w)).collect();
        let axis = ChirpAxis::new(n, kmin, len_l, m, delta)?;
        let mut pre = vec![C32::new(0.0, 0.0); len_l];
        let mut post = vec![C32::new(0.0, 0.0); m];
        axis.factors(t0, m, 1.0 / nf, &mut pre, &mut post)?;
        Ok(CztPlan { n, m, terms, axis, pre, post })
    }

    /// Input length N.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Output length M.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The convolution length P (smooth, ≥ L + M − 1).
    pub fn fft_len(&self) -> usize {
        self.axis.fft_len()
    }

    /// Scratch (elements of C32) that [`CztPlan::eval`] needs.
    pub fn scratch_len(&self) -> usize {
        self.axis.fft_len() + self.axis.fft_scratch_len()
    }

    /// `out[m] = x(t0 + m·Δ)` from the full N-point spectrum `spec_full` (band-limited for |Δ| > 1).
    /// Errors on wrong lengths; never allocates.
    pub fn eval(&self, spec_full: &[C32], out: &mut [C32], scratch: &mut [C32]) -> Result<()> {
        if spec_full.len() != self.n {
            return Err(bad(format!("spectrum has {} values, expected {}", spec_full.len(), self.n)));
        }
        if out.len() != self.m {
            return Err(bad(format!("output has {} values, expected {}", out.len(), self.m)));
        }
        if scratch.len() < self.scratch_len() {
            return Err(bad(format!("scratch has {} values, needs {}", scratch.len(), self.scratch_len())));
        }
        let (u, fs) = scratch.split_at_mut(self.axis.fft_len());
        u.fill(C32::new(0.0, 0.0));
        // each coefficient index is hit by exactly one term
        for &(b, j, w) in &self.terms {
            u[j] = spec_full[b] * w * self.pre[j];
        }
        self.axis.convolve(u, fs);
        for ((o, &x), &q) in out.iter_mut().zip(u.iter()).zip(&self.post) {
            *o = x * q;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::{apply_map, axis_map_full, naive, signed_freq};
    use rand::{Rng, SeedableRng};

    fn random_spec(n: usize, seed: u64) -> (Vec<C64>, Vec<C32>) {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<C64> = (0..n).map(|_| C64::new(r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0))).collect();
        let s = naive::dft(&x);
        let s32 = s.iter().map(|&z| to32(z)).collect();
        (s, s32)
    }

    /// Direct sum of the kept terms of the symmetric interpolant at t (band |k| < N/(2|Δ|) if |Δ| > 1).
    fn direct(spec: &[C64], t: f64, delta: f64) -> C64 {
        let n = spec.len();
        if delta.abs() <= 1.0 {
            return naive::interpolant(spec, t);
        }
        let mut s = C64::new(0.0, 0.0);
        for (b, &v) in spec.iter().enumerate() {
            let k = signed_freq(b, n);
            let ks: Vec<(i64, f64)> = if 2 * b == n { vec![(k, 0.5), (-k, 0.5)] } else { vec![(k, 1.0)] };
            for (k, w) in ks {
                if (2 * k.unsigned_abs()) as f64 * delta.abs() < n as f64 {
                    let ph = (k as f64 * t).rem_euclid(n as f64) / n as f64;
                    s += v * w * C64::from_polar(1.0, 2.0 * PI * ph);
                }
            }
        }
        s / n as f64
    }

    fn run(plan: &CztPlan, spec: &[C32]) -> Vec<C32> {
        let mut out = vec![C32::new(0.0, 0.0); plan.m()];
        // dirty scratch: the plan must not rely on zeroed buffers
        let mut s = vec![C32::new(f32::NAN, 3.0); plan.scratch_len()];
        plan.eval(spec, &mut out, &mut s).unwrap();
        out
    }

    #[test]
    fn matches_direct_sums() {
        let grids = [
            (0.0, 1.0, 0usize),
            (3.3, 0.137, 57),
            (-2.1, 0.731, 19),
            (10.5, 0.0173, 200),
            (0.2, 1.0 / 9.0, 0),
            (-7.4, 1.9, 23),
            (1.25, 3.5, 11),
            (0.6, -0.41, 30),
            (1e4 + 0.3, 0.25, 40),
        ];
        let mut worst = 0.0f64;
        for n in 1..=40usize {
            let (s64, s32) = random_spec(n, n as u64);
            for &(t0, dt, m) in &grids {
                let m = if m == 0 { (9 * n).max(1) } else { m };
                let plan = CztPlan::new(n, m, t0, dt).unwrap();
                let got = run(&plan, &s32);
                let want: Vec<C64> = (0..m).map(|i| direct(&s64, t0 + i as f64 * dt, dt)).collect();
                let scale = want.iter().fold(1.0f64, |a, z| a.max(z.norm()));
                let e = got
                    .iter()
                    .zip(&want)
                    .fold(0.0f64, |a, (g, w)| a.max((C64::new(g.re as f64, g.im as f64) - w).norm()))
                    / scale;
                worst = worst.max(e);
                assert!(e < 2e-5, "n={n} t0={t0} dt={dt} m={m}: err {e:.2e}");
            }
        }
        println!("chirp-z vs direct sums, n 1–40, {} grids: worst relative error {worst:.2e}", grids.len());
        assert!(worst > 0.0);
    }

    #[test]
    fn equals_zero_padding() {
        for (n, m) in [(41usize, 410usize), (8, 24), (7, 7), (2, 5), (1, 3), (16, 16), (6, 13)] {
            let (_, s32) = random_spec(n, 77 + n as u64);
            let plan = CztPlan::new(n, m, 0.0, n as f64 / m as f64).unwrap();
            let got = run(&plan, &s32);
            let mut y = vec![C32::new(0.0, 0.0); m];
            apply_map(&axis_map_full(n, m), &s32, |_| C64::new(1.0, 0.0), &mut y);
            FftPlanner::<f32>::new().plan_fft_inverse(m).process(&mut y);
            let scale = y.iter().fold(1e-3f32, |a, z| a.max(z.norm()));
            for (g, p) in got.iter().zip(&y) {
                let p = p / n as f32;
                assert!((g - p).norm() < 1e-5 * scale, "n={n} m={m}: {g} vs {p}");
            }
        }
    }

    #[test]
    fn minification_does_not_alias() {
        // cos at k = 30/64 sampled with Δ = 2: the full band would alias to amplitude 1 at k = 2 of 32
        let n = 64;
        let x: Vec<C64> = (0..n).map(|j| C64::new((2.0 * PI * 30.0 * j as f64 / n as f64).cos(), 0.0)).collect();
        let s32: Vec<C32> = naive::dft(&x).into_iter().map(to32).collect();
        let out = run(&CztPlan::new(n, 32, 0.0, 2.0).unwrap(), &s32);
        assert!(out.iter().all(|z| z.norm() < 1e-5), "{out:?}");
        // a low frequency passes unchanged
        let x: Vec<C64> = (0..n).map(|j| C64::new((2.0 * PI * 5.0 * j as f64 / n as f64).cos(), 0.0)).collect();
        let s32: Vec<C32> = naive::dft(&x).into_iter().map(to32).collect();
        let out = run(&CztPlan::new(n, 32, 0.5, 2.0).unwrap(), &s32);
        for (i, z) in out.iter().enumerate() {
            let t = 0.5 + 2.0 * i as f64;
            let want = (2.0 * PI * 5.0 * t / n as f64).cos();
            assert!((z.re as f64 - want).abs() < 1e-5 && z.im.abs() < 1e-5);
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(CztPlan::new(0, 4, 0.0, 1.0).is_err());
        assert!(CztPlan::new(4, 0, 0.0, 1.0).is_err());
        assert!(CztPlan::new(4, 4, f64::NAN, 1.0).is_err());
        assert!(CztPlan::new(4, 4, 0.0, f64::INFINITY).is_err());
        assert!(CztPlan::new(MAX_CZT_LEN + 1, 4, 0.0, 1.0).is_err());
        let plan = CztPlan::new(5, 6, 0.1, 0.5).unwrap();
        let spec = vec![C32::new(1.0, 0.0); 5];
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        let mut out = vec![C32::new(0.0, 0.0); 6];
        assert!(plan.eval(&spec[..4], &mut out, &mut s).is_err());
        assert!(plan.eval(&spec, &mut out[..5], &mut s).is_err());
        let l = s.len();
        assert!(plan.eval(&spec, &mut out, &mut s[..l - 1]).is_err());
        assert!(plan.eval(&spec, &mut out, &mut s).is_ok());
        // constant spectrum → x(t) = δ-comb interpolant; at t = 0 that is 1·N/N·... = Σ X/N = x[0]
        assert!((out[0].re - naive::interpolant(&[C64::new(1.0, 0.0); 5], 0.1).re as f32).abs() < 1e-5);
    }
}
