//! The Fourier theorems as pure functions (NUMERICS.md §0, §4–§6): signed frequencies, the unified
//! resampling rule as per-axis index maps, phase-ramp, derivative and window factors, FFT-friendly
//! sizes, chirp-z, and naive f64 DFTs as the test oracle. No I/O, no allocation in hot loops beyond
//! what a caller asks for.

pub mod czt;
pub mod es;
pub mod naive;
pub mod points;
pub mod slice2d;
pub mod window2d;

use crate::{C32, C64};

/// Frequency window applied in fv-prep (NUMERICS.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Window {
    None,
    Hamming,
    Hann,
}

/// One term of the resampling rule along one axis: `dst[dst] += w · f(k) · src[src]`, where `k` is the
/// signed frequency in stored units and `f` the product of the per-axis factors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapEntry {
    pub src: usize,
    pub dst: usize,
    pub k: i64,
    pub w: f32,
}

/// Signed frequency of bin `b` of an axis of length `n`: `b` if 2b < n, `b − n` if 2b > n, and `n/2`
/// for the even-length Nyquist bin (callers that need the ±n/2 split use [`axis_map_full`]).
pub fn signed_freq(b: usize, n: usize) -> i64 {
    if 2 * b <= n {
        b as i64
    } else {
        b as i64 - n as i64
    }
}

/// The window factor W(k) = a + (1−a)·cos(2πk/N) (a = 0.5 Hann, 0.54 Hamming; 1 for none), a real even
/// function of the signed frequency k (NUMERICS.md §6). W(0) = 1, W(±N/2) = 2a − 1.
pub fn window_factor(w: Window, k: i64, n: usize) -> f64 {
    let a = match w {
        Window::None => return 1.0,
        Window::Hann => 0.5,
        Window::Hamming => 0.54,
    };
    a + (1.0 - a) * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()
}

/// True when `n` has no prime factor above 7.
pub fn is_smooth(mut n: usize) -> bool {
    if n == 0 {
        return false;
    }
    for p in [2, 3, 5, 7] {
        while n % p == 0 {
            n /= p;
        }
    }
    n == 1
}

/// The smallest 2,3,5,7-smooth length ≥ n (n ≥ 1).
pub fn next_smooth(n: usize) -> usize {
    let mut m = n.max(1);
    while !is_smooth(m) {
        m += 1;
    }
    m
}

/// The 2,3,5,7-smooth length nearest to `n` (ties go to the larger one); 1 for n ≤ 1.
pub fn nearest_smooth(n: usize) -> usize {
    if n <= 1 {
        return 1;
    }
    let hi = next_smooth(n);
    let mut lo = n;
    while !is_smooth(lo) {
        lo -= 1; // terminates: 1 is smooth
    }
    if hi - n <= n - lo {
        hi
    } else {
        lo
    }
}

/// The source terms of a full axis of length `n`: (bin, signed k, weight), the even-`n` Nyquist bin
/// split into two half-weight terms at ±n/2 (the symmetric interpolant, NUMERICS.md §0).
pub(crate) fn full_terms(n: usize) -> impl Iterator<Item = (usize, i64, f32)> {
    (0..n).flat_map(move |b| {
        let nyq = 2 * b == n;
        let k = signed_freq(b, n);
        let first = if nyq { (b, k, 0.5) } else { (b, k, 1.0) };
        let second = if nyq { Some((b, -k, 0.5)) } else { None };
        std::iter::once(first).chain(second)
    })
}

/// The unified resampling rule R_{N→M} on a full axis (NUMERICS.md §0): every source term (bin b,
/// signed k, weight w; the even-`n` Nyquist bin is two half-weight terms at ±n/2) is kept iff
/// 2|k| ≤ m and goes to bin `k mod m`. Gives zero padding with the Nyquist split (m > n), the identity
/// with the halves re-merged (m = n) and the fold of ±m/2 into bin m/2 (m < n). Empty if n or m is 0.
pub fn axis_map_full(n: usize, m: usize) -> Vec<MapEntry> {
    if n == 0 || m == 0 {
        return Vec::new();
    }
    full_terms(n)
        .filter(|&(_, k, _)| 2 * k.unsigned_abs() as u128 <= m as u128)
        .map(|(b, k, w)| MapEntry { src: b, dst: k.rem_euclid(m as i64) as usize, k, w })
        .collect()
}

/// The resampling rule on the halved axis of a real-FFT half-spectrum: source bins 0..=n/2, target bins
/// 0..=m/2, k = bin ≥ 0 (the −k partner is implicit). The source Nyquist (even n) has weight ½ (split);
/// a term landing on the target Nyquist bin (2k = m, k > 0) gets ×2 because c2r keeps only Re there,
/// where both the +k and the implicit −k term land. Agrees with [`axis_map_full`] on Hermitian input
/// when the factor satisfies f(−k) = conj f(k).
pub fn axis_map_half(n: usize, m: usize) -> Vec<MapEntry> {
    if n == 0 || m == 0 {
        return Vec::new();
    }
    (0..=n / 2)
        .filter(|&b| 2 * b as u128 <= m as u128)
        .map(|b| {
            let mut w = if n % 2 == 0 && 2 * b == n { 0.5 } else { 1.0 };
            if 2 * b == m && b > 0 {
                w *= 2.0;
            }
            MapEntry { src: b, dst: b, k: b as i64, w }
        })
        .collect()
}

/// The shift factor e^{−2πi a k/n}: applied to signed frequency k of an n-periodic spectrum it gives
/// y[t] = x(t − a) (a in units of the samples of that length). The argument a·k is reduced mod n in
/// f64 before exp so that large k·a keep full precision.
pub fn shift_phase(a: f64, k: i64, n: usize) -> C64 {
    let nf = n as f64;
    let r = (a * k as f64).rem_euclid(nf);
    C64::from_polar(1.0, -2.0 * std::f64::consts::PI * r / nf)
}

/// The derivative factor 2πik/n: d/dt per sample of an axis of length n (n is the STORED size, so the
/// derivative is per stored voxel whatever the zoom).
pub fn deriv_factor(k: i64, n: usize) -> C64 {
    C64::new(0.0, 2.0 * std::f64::consts::PI * k as f64 / n as f64)
}

/// Applies a resampling map: zeroes `dst`, then `dst[e.dst] += e.w · f(e.k) · src[e.src]` for every
/// entry. Panics if an entry indexes outside `src` or `dst` (maps come from [`axis_map_full`] /
/// [`axis_map_half`] with the lengths of the buffers).
pub fn apply_map(map: &[MapEntry], src: &[C32], f: impl Fn(i64) -> C64, dst: &mut [C32]) {
    dst.fill(C32::new(0.0, 0.0));
    for e in map {
        let g = f(e.k) * e.w as f64;
        let s = src[e.src];
        let v = C64::new(s.re as f64, s.im as f64) * g;
        dst[e.dst] += C32::new(v.re as f32, v.im as f32);
    }
}

/// One pencil along the viewing axis K (the K stage's unit of work, `render::kpencil` and
/// `render::lodk`): the resampling rule `map` (N_K → K′) into `dens` and, when `der` is given, with the
/// derivative factors `dfac` into `der`, each followed by the inverse FFT of length K′ (`ifft`).
pub fn pencil_transform(
    map: &[MapEntry],
    dfac: &[C32],
    pencil: &[C32],
    dens: &mut [C32],
    der: Option<&mut [C32]>,
    ifft: &dyn rustfft::Fft<f32>,
    scratch: &mut [C32],
) {
    dens.fill(C32::new(0.0, 0.0));
    for e in map {
        dens[e.dst] += pencil[e.src] * e.w;
    }
    if let Some(der) = der {
        der.fill(C32::new(0.0, 0.0));
        for (e, f) in map.iter().zip(dfac) {
            der[e.dst] += pencil[e.src] * *f * e.w;
        }
        ifft.process_with_scratch(der, scratch);
    }
    ifft.process_with_scratch(dens, scratch);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::PI;

    fn rand_real(n: usize, seed: u64) -> Vec<f64> {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.gen_range(-1.0..1.0)).collect()
    }

    fn spectrum(x: &[f64]) -> Vec<C64> {
        naive::dft(&x.iter().map(|&v| C64::new(v, 0.0)).collect::<Vec<_>>())
    }

    /// f64 application of a map (the rule itself), for the oracle comparisons below.
    fn apply64(map: &[MapEntry], src: &[C64], f: impl Fn(i64) -> C64, m: usize) -> Vec<C64> {
        let mut y = vec![C64::new(0.0, 0.0); m];
        for e in map {
            y[e.dst] += src[e.src] * f(e.k) * e.w as f64;
        }
        y
    }

    /// Direct c2r semantics of a half spectrum of length m/2+1: Re of bins 0 and m/2 (even m) only.
    fn c2r_naive(h: &[C64], m: usize) -> Vec<f64> {
        (0..m)
            .map(|j| {
                let mut s = h[0].re;
                for (c, &v) in h.iter().enumerate().skip(1) {
                    let e = C64::from_polar(1.0, 2.0 * PI * ((c * j) % m) as f64 / m as f64);
                    if 2 * c == m {
                        s += (v * e).re;
                    } else {
                        s += 2.0 * (v * e).re;
                    }
                }
                s
            })
            .collect()
    }

    fn err(a: &[C64], b: &[C64]) -> f64 {
        // relative to the data scale (1 here), since a derivative can be exactly 0 everywhere
        let m = b.iter().fold(1.0f64, |m, z| m.max(z.norm()));
        a.iter().zip(b).fold(0.0f64, |e, (x, y)| e.max((x - y).norm())) / m
    }

    #[test]
    fn nearest_smooth_by_brute_force() {
        assert_eq!(nearest_smooth(0), 1);
        assert_eq!(nearest_smooth(1), 1);
        assert_eq!(nearest_smooth(11), 12); // 10 and 12 tie → larger
        assert_eq!(nearest_smooth(23), 24);
        assert_eq!(nearest_smooth(41), 42);
        assert_eq!(nearest_smooth(107), 108);
        for n in 1..3000usize {
            let best = (1..=2 * n + 2)
                .filter(|&c| is_smooth(c))
                .min_by_key(|&c| ((c as i64 - n as i64).abs(), std::cmp::Reverse(c)))
                .unwrap();
            assert_eq!(nearest_smooth(n), best, "n={n}");
        }
    }

    #[test]
    fn pencil_transform_is_the_interpolant_and_its_derivative() {
        // against the naive DFT and the direct interpolant sum: dens[t] = N·x(t·N/M), der[t] = N·x'(t·N/M)
        let (mut wv, mut wd) = (0f64, 0f64);
        for n in [1usize, 2, 3, 4, 5, 7, 8, 13] {
            for m in [n, n + 1, 2 * n, 2 * n + 1, 17] {
                if m < n {
                    continue;
                }
                let x = rand_real(n, (7 * n + m) as u64);
                let spec = naive::dft(&x.iter().map(|&v| C64::new(v, 0.0)).collect::<Vec<_>>());
                let pencil: Vec<C32> = spec.iter().map(|c| C32::new(c.re as f32, c.im as f32)).collect();
                let map = axis_map_full(n, m);
                let dfac: Vec<C32> = map
                    .iter()
                    .map(|e| {
                        let f = deriv_factor(e.k, n);
                        C32::new(f.re as f32, f.im as f32)
                    })
                    .collect();
                let ifft = rustfft::FftPlanner::new().plan_fft_inverse(m);
                let mut scratch = vec![C32::new(0.0, 0.0); ifft.get_inplace_scratch_len()];
                let (mut dens, mut der) = (vec![C32::new(0.0, 0.0); m], vec![C32::new(0.0, 0.0); m]);
                pencil_transform(&map, &dfac, &pencil, &mut dens, Some(&mut der), &*ifft, &mut scratch);
                for t in 0..m {
                    let s = t as f64 * n as f64 / m as f64;
                    let v = naive::interpolant(&spec, s) * n as f64;
                    let d = naive::interpolant_deriv(&spec, s) * n as f64;
                    let tol = 1e-5 * n as f64;
                    wv = wv.max((dens[t].re as f64 - v.re).abs().max((dens[t].im as f64 - v.im).abs()) / n as f64);
                    wd = wd.max((der[t].re as f64 - d.re).abs().max((der[t].im as f64 - d.im).abs()) / n as f64);
                    assert!(
                        (dens[t].re as f64 - v.re).abs() < tol && (dens[t].im as f64 - v.im).abs() < tol,
                        "n={n} m={m} t={t}"
                    );
                    assert!(
                        (der[t].re as f64 - d.re).abs() < tol * 7.0 && (der[t].im as f64 - d.im).abs() < tol * 7.0,
                        "d n={n} m={m} t={t}"
                    );
                }
            }
        }
        println!(
            "pencil transform vs naive DFT interpolant, n 1–13: worst error/N {wv:.2e} (value), {wd:.2e} (derivative)"
        );
    }

    #[test]
    fn full_map_structure() {
        for n in 1..=12 {
            for m in 1..=25 {
                let map = axis_map_full(n, m);
                // total weight per source bin: 1 if all its terms are kept
                for e in &map {
                    assert!(e.src < n && e.dst < m && 2 * e.k.unsigned_abs() as usize <= m);
                    assert_eq!(e.dst as i64, e.k.rem_euclid(m as i64));
                }
                let wsum: f64 = map.iter().map(|e| e.w as f64).sum();
                let kept = (0..n)
                    .map(|b| {
                        if 2 * b == n {
                            if n <= m {
                                1.0
                            } else {
                                0.0
                            }
                        } else {
                            let k = signed_freq(b, n);
                            if 2 * k.unsigned_abs() as usize <= m {
                                1.0
                            } else {
                                0.0
                            }
                        }
                    })
                    .sum::<f64>();
                assert_eq!(wsum, kept, "n={n} m={m}");
            }
        }
        // 8 → 8: Nyquist as two halves at ±4 on the same bin
        let nyq: Vec<_> = axis_map_full(8, 8).into_iter().filter(|e| e.src == 4).collect();
        assert_eq!(nyq.len(), 2);
        assert!(nyq.iter().all(|e| e.dst == 4 && e.w == 0.5));
        assert_eq!(nyq[0].k + nyq[1].k, 0);
    }

    #[test]
    fn pad_is_interpolant_and_pad_truncate_is_identity() {
        for n in [1usize, 2, 3, 4, 5, 7, 8, 16, 41] {
            let x = rand_real(n, n as u64);
            let xs = spectrum(&x);
            for m in [n, n + 1, 2 * n, 3 * n + 1, 17] {
                if m < n {
                    continue;
                }
                // plain, shifted and differentiated: all equal the interpolant at t = m·N/M − a
                for (a, d) in [(0.0, false), (0.37, false), (-2.3, false), (0.0, true), (0.61, true)] {
                    let y = apply64(
                        &axis_map_full(n, m),
                        &xs,
                        |k| {
                            let f = shift_phase(a, k, m);
                            if d {
                                f * deriv_factor(k, n)
                            } else {
                                f
                            }
                        },
                        m,
                    );
                    let got: Vec<C64> = naive::idft(&y).into_iter().map(|v| v / n as f64).collect();
                    let want: Vec<C64> = (0..m)
                        .map(|j| {
                            let t = (j as f64 - a) * n as f64 / m as f64;
                            if d {
                                naive::interpolant_deriv(&xs, t)
                            } else {
                                naive::interpolant(&xs, t)
                            }
                        })
                        .collect();
                    assert!(err(&got, &want) < 1e-12, "n={n} m={m} a={a} d={d}");
                }
                // split then fold is the identity
                let up = apply64(&axis_map_full(n, m), &xs, |_| C64::new(1.0, 0.0), m);
                let back = apply64(&axis_map_full(m, n), &up, |_| C64::new(1.0, 0.0), n);
                assert!(err(&back, &xs) < 1e-12, "round trip n={n} m={m}");
            }
        }
    }

    #[test]
    fn stored_grid_nyquist_rules() {
        // M = N even: the Nyquist becomes cos(πa)·X under a shift and 0 under a derivative (Table 5.1)
        for n in [2usize, 4, 8] {
            let x = rand_real(n, 3);
            let xs = spectrum(&x);
            let a = 0.3;
            let y = apply64(&axis_map_full(n, n), &xs, |k| shift_phase(a, k, n), n);
            assert!((y[n / 2] - xs[n / 2] * (PI * a).cos()).norm() < 1e-12);
            let y = apply64(&axis_map_full(n, n), &xs, |k| deriv_factor(k, n), n);
            assert!(y[n / 2].norm() < 1e-12);
        }
        // truncation of a band-limited signal is exact
        let n = 16;
        let m = 7;
        let kmax = 3;
        let f = |t: f64| {
            (0..=kmax)
                .map(|k| ((k + 1) as f64).recip() * (2.0 * PI * k as f64 * t / n as f64 + 0.3 * k as f64).cos())
                .sum::<f64>()
        };
        let x: Vec<f64> = (0..n).map(|j| f(j as f64)).collect();
        let y = apply64(&axis_map_full(n, m), &spectrum(&x), |_| C64::new(1.0, 0.0), m);
        for (j, v) in naive::idft(&y).iter().enumerate() {
            assert!((v.re / n as f64 - f(j as f64 * n as f64 / m as f64)).abs() < 1e-12);
        }
    }

    #[test]
    fn half_map_agrees_with_full_map() {
        // for real x and factors with f(−k) = conj f(k): c2r(half rule) == Re idft(full rule)
        for n in 1..=17usize {
            let x = rand_real(n, 100 + n as u64);
            let xs = spectrum(&x);
            let half: Vec<C64> = xs[..n / 2 + 1].to_vec();
            for m in 1..=20usize {
                for (a, d) in [(0.0, false), (0.43, false), (-1.6, false), (0.27, true)] {
                    let fac = |k: i64| {
                        let f = shift_phase(a, k, m);
                        if d {
                            f * deriv_factor(k, n)
                        } else {
                            f
                        }
                    };
                    let yf = apply64(&axis_map_full(n, m), &xs, fac, m);
                    let full: Vec<f64> = naive::idft(&yf).iter().map(|v| v.re).collect();
                    let im = naive::idft(&yf).iter().fold(0.0f64, |e, v| e.max(v.im.abs()));
                    assert!(im < 1e-12, "full rule output not real n={n} m={m}");
                    let yh = apply64(&axis_map_half(n, m), &half, fac, m / 2 + 1);
                    let h = c2r_naive(&yh, m);
                    let scale = full.iter().fold(1.0f64, |s, v| s.max(v.abs()));
                    for (p, q) in h.iter().zip(&full) {
                        assert!((p - q).abs() < 1e-12 * scale, "n={n} m={m} a={a} d={d}: {p} vs {q}");
                    }
                }
            }
        }
    }

    #[test]
    fn factors() {
        assert!((shift_phase(1.0, 1, 4) - C64::new(0.0, -1.0)).norm() < 1e-15);
        assert!((shift_phase(0.5, -3, 4) - C64::from_polar(1.0, 0.75 * PI)).norm() < 1e-15);
        // large a·k: reduced mod n exactly (3·10⁹ mod 7 in integers)
        let r = (3_000_000_000u64 % 7) as f64 + 1.5;
        assert!((shift_phase(1e9 + 0.5, 3, 7) - C64::from_polar(1.0, -2.0 * PI * r / 7.0)).norm() < 1e-9);
        // conj symmetry (real outputs)
        for k in -5..=5 {
            assert!((shift_phase(0.37, -k, 9) - shift_phase(0.37, k, 9).conj()).norm() < 1e-15);
        }
        assert!((deriv_factor(3, 12) - C64::new(0.0, PI / 2.0)).norm() < 1e-15);
        // apply_map zeroes dst and accumulates
        let map = axis_map_full(4, 4);
        let src = [C32::new(1.0, 0.0), C32::new(2.0, 0.0), C32::new(3.0, 0.0), C32::new(4.0, 0.0)];
        let mut dst = [C32::new(9.0, 9.0); 4];
        apply_map(&map, &src, |k| C64::new(k as f64, 0.0), &mut dst);
        // bins: 0 → 0, 1 → 1·2, 2 → 0.5·(2)·3 + 0.5·(−2)·3 = 0, 3 (k = −1) → −4
        assert_eq!(dst, [C32::new(0.0, 0.0), C32::new(2.0, 0.0), C32::new(0.0, 0.0), C32::new(-4.0, 0.0)]);
    }
}
