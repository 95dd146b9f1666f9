//! The test oracle: direct (O(N²) or O(N) per point) f64 sums for the DFT and for the symmetric
//! trigonometric interpolant of NUMERICS.md §0. Consumes plain slices, produces `Vec<C64>` / `C64`.
//! Deliberately slow and simple — no FFT anywhere — so that every fast transform can be checked
//! against it. Not for production paths.
//!
//! Layout of n-D arrays: axis 0 fastest (x fastest, then y, then z), like the rest of fv.

use crate::C64;
use std::f64::consts::PI;

/// e^{2πi·num/den} with the argument reduced mod den in f64 first (keeps precision for large num).
fn cis_frac(num: f64, den: f64) -> C64 {
    let r = num.rem_euclid(den);
    C64::from_polar(1.0, 2.0 * PI * r / den)
}

/// Forward DFT `X[b] = Σ x[n] e^{−2πi b n/N}` (unnormalised, rustfft `Forward`). Slow: O(N²).
pub fn dft(x: &[C64]) -> Vec<C64> {
    let n = x.len();
    (0..n)
        .map(|b| {
            x.iter()
                .enumerate()
                // b·j mod n exactly in integers, so the twiddle has no argument error
                .map(|(j, &v)| v * cis_frac(-(((b * j) % n) as f64), n as f64))
                .sum()
        })
        .collect()
}

/// Inverse DFT `x[n] = Σ X[b] e^{+2πi b n/N}`, UNnormalised like rustfft `Inverse`
/// (so `idft(dft(x)) = N·x`). Slow: O(N²).
pub fn idft(x: &[C64]) -> Vec<C64> {
    let n = x.len();
    (0..n).map(|j| x.iter().enumerate().map(|(b, &v)| v * cis_frac(((b * j) % n) as f64, n as f64)).sum()).collect()
}

/// Separable forward DFT of an n-D array (axis 0 fastest), by direct 1D sums along each axis.
/// Panics if `x.len()` is not the product of `n`.
pub fn dft_nd(x: &[C64], n: &[usize]) -> Vec<C64> {
    let total: usize = n.iter().product();
    assert_eq!(x.len(), total, "dft_nd: data length does not match the shape");
    let mut a = x.to_vec();
    let mut stride = 1;
    for &len in n {
        let outer = total / (stride * len).max(1);
        let mut line = vec![C64::new(0.0, 0.0); len];
        for o in 0..outer {
            for s in 0..stride {
                let base = o * stride * len + s;
                for (i, v) in line.iter_mut().enumerate() {
                    *v = a[base + i * stride];
                }
                for (i, v) in dft(&line).into_iter().enumerate() {
                    a[base + i * stride] = v;
                }
            }
        }
        stride *= len;
    }
    a
}

/// Full 3D DFT of real data of shape `n` (x fastest). Slow.
pub fn rdft3(x: &[f64], n: [usize; 3]) -> Vec<C64> {
    let c: Vec<C64> = x.iter().map(|&v| C64::new(v, 0.0)).collect();
    dft_nd(&c, &n)
}

/// Full 2D DFT of real data of shape `n` (`n[0]` fastest). Slow.
pub fn rdft2(x: &[f64], n: [usize; 2]) -> Vec<C64> {
    let c: Vec<C64> = x.iter().map(|&v| C64::new(v, 0.0)).collect();
    dft_nd(&c, &n)
}

/// The weights `c[b]` with `x(t) = Σ_b c[b]·X[b]` for the symmetric interpolant of an N-point full
/// spectrum (or its derivative d/dt when `deriv`):
/// `x(t) = (1/N)[Σ_{|k|<N/2} X[k] e^{2πikt/N} + [N even]·X[N/2]·cos(πt)]`, t in stored samples.
pub fn interp_weights(n: usize, t: f64, deriv: bool) -> Vec<C64> {
    let nf = n as f64;
    (0..n)
        .map(|b| {
            let w = if 2 * b == n {
                // the two half terms at ±N/2 combine to cos(πt) (derivative −π sin(πt))
                let c = if deriv { -PI * (PI * t).sin() } else { (PI * t).cos() };
                C64::new(c, 0.0)
            } else {
                let k = super::signed_freq(b, n);
                let e = cis_frac(k as f64 * t, nf);
                if deriv {
                    e * C64::new(0.0, 2.0 * PI * k as f64 / nf)
                } else {
                    e
                }
            };
            w / nf
        })
        .collect()
}

/// The symmetric trigonometric interpolant x(t) of the full spectrum `spec_full` (length N), in
/// stored-sample units (sample n at t = n, period N). Direct O(N) sum.
pub fn interpolant(spec_full: &[C64], t: f64) -> C64 {
    dot(&interp_weights(spec_full.len(), t, false), spec_full)
}

/// d/dt of [`interpolant`] (per stored sample).
pub fn interpolant_deriv(spec_full: &[C64], t: f64) -> C64 {
    dot(&interp_weights(spec_full.len(), t, true), spec_full)
}

fn dot(w: &[C64], x: &[C64]) -> C64 {
    w.iter().zip(x).map(|(a, b)| a * b).sum()
}

/// Product interpolant of an n-D full spectrum (axis 0 fastest) at `t`, with d/dt along the axes
/// flagged in `deriv`. Direct sum over all bins.
pub fn interpolant_nd(spec: &[C64], n: &[usize], t: &[f64], deriv: &[bool]) -> C64 {
    assert_eq!(n.len(), t.len());
    assert_eq!(n.len(), deriv.len());
    assert_eq!(spec.len(), n.iter().product::<usize>(), "interpolant_nd: shape mismatch");
    let w: Vec<Vec<C64>> = (0..n.len()).map(|a| interp_weights(n[a], t[a], deriv[a])).collect();
    let mut sum = C64::new(0.0, 0.0);
    for (idx, &v) in spec.iter().enumerate() {
        let mut rem = idx;
        let mut f = v;
        for (a, wa) in w.iter().enumerate() {
            f *= wa[rem % n[a]];
            rem /= n[a];
        }
        sum += f;
    }
    sum
}

/// 2D product interpolant (`n[0]` fastest).
pub fn interpolant2(spec: &[C64], n: [usize; 2], t: [f64; 2]) -> C64 {
    interpolant_nd(spec, &n, &t, &[false, false])
}

/// 3D product interpolant (x fastest) at `t` = (tx, ty, tz) in stored samples.
pub fn interpolant3(spec: &[C64], n: [usize; 3], t: [f64; 3]) -> C64 {
    interpolant_nd(spec, &n, &t, &[false; 3])
}

/// Gradient (∂x, ∂y, ∂z per stored sample) of [`interpolant3`].
pub fn interpolant3_grad(spec: &[C64], n: [usize; 3], t: [f64; 3]) -> [C64; 3] {
    [
        interpolant_nd(spec, &n, &t, &[true, false, false]),
        interpolant_nd(spec, &n, &t, &[false, true, false]),
        interpolant_nd(spec, &n, &t, &[false, false, true]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const SIZES: [usize; 10] = [1, 2, 3, 4, 5, 7, 8, 9, 16, 41];

    fn rand_real(n: usize, seed: u64) -> Vec<f64> {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| r.gen_range(-1.0..1.0)).collect()
    }

    #[test]
    fn dft_of_delta_and_exponential() {
        for &n in &SIZES {
            // delta at j0 → e^{−2πi b j0/N}
            let j0 = n / 2;
            let mut x = vec![C64::new(0.0, 0.0); n];
            x[j0] = C64::new(1.0, 0.0);
            for (b, v) in dft(&x).iter().enumerate() {
                let e = C64::from_polar(1.0, -2.0 * PI * (b * j0) as f64 / n as f64);
                assert!((v - e).norm() < 1e-12);
            }
            // e^{2πi k0 j/N} → N·δ[b−k0]
            let k0 = (n - 1) / 2;
            let x: Vec<C64> = (0..n).map(|j| C64::from_polar(1.0, 2.0 * PI * (k0 * j) as f64 / n as f64)).collect();
            for (b, v) in dft(&x).iter().enumerate() {
                let e = if b == k0 { n as f64 } else { 0.0 };
                assert!((v - e).norm() < 1e-10, "n={n} b={b}");
            }
        }
    }

    #[test]
    fn idft_inverts_unnormalised() {
        for &n in &SIZES {
            let x: Vec<C64> = rand_real(2 * n, n as u64).chunks(2).map(|c| C64::new(c[0], c[1])).collect();
            let y = idft(&dft(&x));
            for (a, b) in x.iter().zip(&y) {
                assert!((a * n as f64 - b).norm() < 1e-11);
            }
        }
    }

    #[test]
    fn interpolant_hits_samples_and_is_real() {
        for &n in &SIZES {
            let x = rand_real(n, 7 + n as u64);
            let spec = dft(&x.iter().map(|&v| C64::new(v, 0.0)).collect::<Vec<_>>());
            for (j, &v) in x.iter().enumerate() {
                // periodic: sample j also at j ± N
                for t in [j as f64, j as f64 + n as f64, j as f64 - 2.0 * n as f64] {
                    let y = interpolant(&spec, t);
                    assert!((y.re - v).abs() < 1e-12 && y.im.abs() < 1e-12, "n={n} t={t}");
                }
            }
            for t in [0.3, -1.7, 2.5, 11.1] {
                assert!(interpolant(&spec, t).im.abs() < 1e-12);
                assert!(interpolant_deriv(&spec, t).im.abs() < 1e-12);
            }
        }
    }

    #[test]
    fn interpolant_of_cosine_and_nyquist() {
        // x[j] = cos(2π k j/N + φ) with |k| < N/2 is reproduced exactly at any t, and its derivative.
        for &n in &[3usize, 5, 8, 9, 16] {
            let k = ((n - 1) / 2) as f64;
            let phi = 0.4;
            let f = |t: f64| (2.0 * PI * k * t / n as f64 + phi).cos();
            let df = |t: f64| -(2.0 * PI * k / n as f64) * (2.0 * PI * k * t / n as f64 + phi).sin();
            let x: Vec<C64> = (0..n).map(|j| C64::new(f(j as f64), 0.0)).collect();
            let spec = dft(&x);
            for t in [0.25, 1.5, -3.3, 7.9] {
                assert!((interpolant(&spec, t).re - f(t)).abs() < 1e-12);
                assert!((interpolant_deriv(&spec, t).re - df(t)).abs() < 1e-12);
            }
        }
        // even-N Nyquist (−1)^j interpolates as cos(πt)
        for &n in &[2usize, 4, 8] {
            let x: Vec<C64> = (0..n).map(|j| C64::new(if j % 2 == 0 { 1.0 } else { -1.0 }, 0.0)).collect();
            let spec = dft(&x);
            for t in [0.25, 0.5, 1.3] {
                assert!((interpolant(&spec, t) - (PI * t).cos()).norm() < 1e-12);
                assert!((interpolant_deriv(&spec, t) + PI * (PI * t).sin()).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn nd_interpolant_is_product_and_gradient_matches_difference() {
        let n = [3usize, 4, 2];
        let x = rand_real(24, 99);
        let spec = rdft3(&x, n);
        // at integer points: the samples
        for z in 0..2 {
            for y in 0..4 {
                for xx in 0..3 {
                    let v = interpolant3(&spec, n, [xx as f64, y as f64, z as f64]);
                    assert!((v.re - x[xx + 3 * (y + 4 * z)]).abs() < 1e-12 && v.im.abs() < 1e-12);
                }
            }
        }
        // gradient vs central difference of the (smooth) interpolant
        let t = [0.37, 1.9, 0.6];
        let g = interpolant3_grad(&spec, n, t);
        let h = 1e-5;
        for a in 0..3 {
            let mut tp = t;
            let mut tm = t;
            tp[a] += h;
            tm[a] -= h;
            let fd = (interpolant3(&spec, n, tp) - interpolant3(&spec, n, tm)) / (2.0 * h);
            assert!((g[a] - fd).norm() < 1e-6, "axis {a}: {} vs {}", g[a], fd);
        }
        // separable product: a rank-1 volume's interpolant is the product of 1D interpolants
        let (a, b, c) = (rand_real(3, 1), rand_real(4, 2), rand_real(2, 3));
        let mut v = vec![0.0; 24];
        for z in 0..2 {
            for y in 0..4 {
                for xx in 0..3 {
                    v[xx + 3 * (y + 4 * z)] = a[xx] * b[y] * c[z];
                }
            }
        }
        let s = rdft3(&v, n);
        let c1 = |d: &[f64], t: f64| interpolant(&dft(&d.iter().map(|&q| C64::new(q, 0.0)).collect::<Vec<_>>()), t);
        let want = c1(&a, t[0]) * c1(&b, t[1]) * c1(&c, t[2]);
        assert!((interpolant3(&s, n, t) - want).norm() < 1e-12);
    }
}
