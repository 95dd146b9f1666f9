//! Border fills: what fv-prep stores in the border between an axis's two opposite faces, so that
//! the periodic extension the Fourier method assumes has no seam (issue #11, docs/FORMAT.md).
//!
//! Along one axis the input occupies stored samples `[b, b+n)` of a period of `N`; the `G = N − n`
//! samples in between (the high-side border, the padding and, wrapping round, the low-side border)
//! form one gap from the last input sample to the next period's first. Every fill is linear and the
//! same for every line of the axis, so it commutes with the transforms along the other axes: fv-prep
//! fills x on each input row, y on the rows' x-spectra and z on the x·y-spectra of a tile column,
//! one axis at a time (the 3D fill is the tensor product of the three 1D fills, in any order).
//!
//! The smooth fills blend two one-sided continuations across the gap: the polynomial through the
//! last `q` input samples (continuing the high face) and the one through the first `q` (continuing
//! the next period's low face), weighted by the C^∞ step `S(τ)`, τ = t/(G+1). All derivatives of S
//! vanish at both ends, so the filled line matches each face's continuation to every order: for
//! q = 1 the values (continuous, C^∞ inside the border), q = 2 the values and slopes (C¹), q = 3
//! values, slopes and curvatures (C²). The interpolating polynomials reproduce constants and the
//! blend is a partition of unity, so a constant input stays constant (and the mean removal commutes
//! with the fill).
//!
//! `predict` first continues each x and y line by [`PREDICT_EXTEND`] samples beyond each face with a
//! linear predictor fitted to that line ([`continue_face`]: an autoregressive model of order
//! [`PREDICT_ORDER`] fitted by forward–backward least squares to the [`PREDICT_FIT`] samples nearest
//! the face, minus the face value), then closes the rest of the gap with the `slope` blend of the
//! continued line. The predictor depends on the line, so this is not linear: fv-prep applies it to
//! the spatial rows and columns of each plane (pass 0 and pass 1), where whole x and y lines are at
//! hand. Along z, whose lines pass 2 only sees as x·y spectra, `predict` is the `slope` blend.

pub use crate::store::header::BorderFill;

/// The C^∞ smooth step: 0 at τ ≤ 0, 1 at τ ≥ 1, every derivative 0 at both ends, S(1−τ) = 1 − S(τ).
pub fn smooth_step(tau: f64) -> f64 {
    if tau <= 0.0 {
        return 0.0;
    }
    if tau >= 1.0 {
        return 1.0;
    }
    let a = (-1.0 / tau).exp();
    let b = (-1.0 / (1.0 - tau)).exp();
    a / (a + b)
}

/// Lagrange basis through the nodes `0, −1, …, −(q−1)` (node j at −j), evaluated at `t`: the
/// weights of a polynomial continuation of samples x[0], x[−1], … to position t.
fn lagrange_back(q: usize, t: f64) -> [f64; 3] {
    let mut w = [0.0; 3];
    for (j, wj) in w.iter_mut().enumerate().take(q) {
        let mut p = 1.0;
        for m in 0..q {
            if m != j {
                // nodes r_j = −j, r_m = −m
                p *= (t + m as f64) / (m as f64 - j as f64);
            }
        }
        *wj = p;
    }
    w
}

/// Order of the autoregressive predictor of `predict` (docs/BENCHMARKS.md, "Border fills").
pub const PREDICT_ORDER: usize = 3;
/// Samples nearest a face that the predictor is fitted to.
pub const PREDICT_FIT: usize = 7;
/// Samples beyond each face that `predict` continues by the predictor.
pub const PREDICT_EXTEND: usize = 4;
/// The least gap left to the `slope` closure after the continuation (shorter gaps continue less).
pub const PREDICT_CLOSURE: usize = 8;
/// A continuation whose deviation from the face value exceeds this many times the largest deviation
/// among the fitted samples is refused (then Burg's predictor, then the face value).
pub const PREDICT_BOUND: f64 = 2.5;

/// Solves `m · a = r` (`m` p×p, row-major) by Gaussian elimination with partial pivoting; None when
/// singular.
fn solve(mut m: Vec<f64>, mut r: Vec<f64>, p: usize) -> Option<Vec<f64>> {
    let scale = m.iter().fold(0f64, |a, v| a.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return None;
    }
    for c in 0..p {
        let piv = (c..p).max_by(|&a, &b| m[a * p + c].abs().total_cmp(&m[b * p + c].abs()))?;
        if m[piv * p + c].abs() <= 1e-12 * scale {
            return None;
        }
        if piv != c {
            for k in 0..p {
                m.swap(c * p + k, piv * p + k);
            }
            r.swap(c, piv);
        }
        for row in c + 1..p {
            let f = m[row * p + c] / m[c * p + c];
            for k in c..p {
                m[row * p + k] -= f * m[c * p + k];
            }
            r[row] -= f * r[c];
        }
    }
    let mut a = vec![0.0; p];
    for c in (0..p).rev() {
        let s: f64 = (c + 1..p).map(|k| m[c * p + k] * a[k]).sum();
        a[c] = (r[c] - s) / m[c * p + c];
    }
    a.iter().all(|v| v.is_finite()).then_some(a)
}

/// The AR(p) predictor `x[t] ≈ Σ_j a[j] x[t−1−j]` of `x` minimising the sum of its squared forward
/// and backward prediction errors (the modified covariance method): exact for noise-free sums of
/// ⌊p/2⌋ sinusoids (and, for odd p, a constant). None when the normal equations are singular.
pub fn fit_forward_backward(x: &[f64], p: usize) -> Option<Vec<f64>> {
    let n = x.len();
    if p == 0 || n <= p {
        return None;
    }
    // Normal equations: Σ_t over forward (x[t] from x[t−1..t−p]) and backward (x[t−p] from
    // x[t−p+1..t]) errors.
    let c = |i: usize, j: usize| -> f64 { (p..n).map(|t| x[t - i] * x[t - j] + x[t - p + i] * x[t - p + j]).sum() };
    let mut m = vec![0.0; p * p];
    let mut r = vec![0.0; p];
    for i in 1..=p {
        for j in 1..=p {
            m[(i - 1) * p + (j - 1)] = c(i, j);
        }
        r[i - 1] = c(i, 0);
    }
    solve(m, r, p)
}

/// Burg's AR(p) predictor (same convention as [`fit_forward_backward`]): reflection coefficients of
/// magnitude < 1, so the predictor is minimum-phase and its continuation of any data decays.
pub fn fit_burg(x: &[f64], p: usize) -> Vec<f64> {
    let n = x.len();
    let (mut f, mut b) = (x.to_vec(), x.to_vec());
    let mut a: Vec<f64> = Vec::with_capacity(p); // prediction-error filter 1 + Σ a'_j z^−j, a = −a'
    for m in 0..p.min(n.saturating_sub(1)) {
        let (mut num, mut den) = (0.0, 0.0);
        for i in m + 1..n {
            num += f[i] * b[i - 1];
            den += f[i] * f[i] + b[i - 1] * b[i - 1];
        }
        if den <= f64::MIN_POSITIVE {
            break;
        }
        let k = -2.0 * num / den;
        for i in (m + 1..n).rev() {
            let fi = f[i] + k * b[i - 1];
            b[i] = b[i - 1] + k * f[i];
            f[i] = fi;
        }
        let prev = a.clone();
        a.push(k);
        for j in 0..m {
            a[j] = prev[j] + k * prev[m - 1 - j];
        }
    }
    a.into_iter().map(|v| -v).collect()
}

/// Runs the predictor `a` on from `s`, writing `out.len()` further samples; false when the
/// continuation leaves `bound` (or is not finite).
fn run_predictor(a: &[f64], s: &[f64], out: &mut [f64], bound: f64) -> bool {
    let p = a.len();
    let mut hist: Vec<f64> = s[s.len() - p..].to_vec();
    for o in out.iter_mut() {
        let m = hist.len();
        let v: f64 = (0..p).map(|j| a[j] * hist[m - 1 - j]).sum();
        if !(v.abs() <= bound) {
            return false;
        }
        *o = v;
        hist.push(v);
    }
    true
}

/// Continues a line beyond its face by `out.len()` samples: `seg` holds the samples nearest the
/// face, in order towards it (the face sample last). The continuation is the face value plus the
/// AR(`order`) continuation of the deviations from it, fitted to `seg` by
/// [`fit_forward_backward`] (at the highest order ≤ `order` whose fit is regular and whose
/// continuation stays within [`PREDICT_BOUND`] × the largest deviation in `seg`); else Burg's
/// ([`fit_burg`]) if it stays within that bound; else the face value. So a constant or zero line
/// continues exactly, a line that is zero near its face continues as exact zeros, any continuation
/// stays within a bound of the data, and lines too short to fit (fewer than 2·order + 1 samples:
/// the order is lowered to ⌊(len − 1)/2⌋) still continue.
pub fn continue_face(seg: &[f64], order: usize, out: &mut [f64]) {
    let Some(&face) = seg.last() else {
        out.fill(0.0);
        return;
    };
    let s: Vec<f64> = seg.iter().map(|v| v - face).collect();
    let big = s.iter().fold(0f64, |m, v| m.max(v.abs()));
    let p = order.min((seg.len().saturating_sub(1)) / 2);
    let bound = PREDICT_BOUND * big;
    // The highest order whose normal equations are regular (a line's are singular at order 3: it
    // is continued exactly by order 2) and whose continuation stays bounded.
    let ok = p > 0
        && big > 0.0
        && big.is_finite()
        && ((1..=p).rev().any(|q| fit_forward_backward(&s, q).is_some_and(|a| run_predictor(&a, &s, out, bound)))
            || run_predictor(&fit_burg(&s, p), &s, out, bound));
    if !ok {
        out.fill(0.0);
    }
    for o in out.iter_mut() {
        *o += face;
    }
}

/// One gap sample: its stored index and its weights on the face taps ([`AxisFill::taps`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GapSample {
    pub pos: usize,
    pub w: Vec<f64>,
}

/// A stored sample type the fill combines, accumulated in f64: the weights of the smooth fills
/// reach ±90 (`curvature`, long gaps), whose cancellations f32 accumulation would not keep.
pub trait FillSample: Copy {
    type Acc: Copy + Default + std::ops::Add<Output = Self::Acc> + std::ops::Mul<f64, Output = Self::Acc>;
    fn widen(self) -> Self::Acc;
    fn narrow(a: Self::Acc) -> Self;
}

impl FillSample for f32 {
    type Acc = f64;
    fn widen(self) -> f64 {
        self as f64
    }
    fn narrow(a: f64) -> f32 {
        a as f32
    }
}

impl FillSample for crate::C32 {
    type Acc = crate::C64;
    fn widen(self) -> crate::C64 {
        crate::C64::new(self.re as f64, self.im as f64)
    }
    fn narrow(a: crate::C64) -> crate::C32 {
        crate::C32::new(a.re as f32, a.im as f32)
    }
}

/// The fill of one axis: which stored samples feed it (the taps, stored indices) and, for each gap
/// sample, the weights. Empty (no taps, no samples) for [`BorderFill::Zero`] and for a full axis.
#[derive(Clone, Debug, PartialEq)]
pub struct AxisFill {
    pub taps: Vec<usize>,
    pub gap: Vec<GapSample>,
    /// Total weight each input sample gets in the filled line (1 + its share of the gap), for the
    /// mean of the filled volume (of a linear fill only: empty when `extend` > 0).
    pub data_weight: Vec<f64>,
    /// `predict`: samples continued beyond each face by the line's predictor before the linear
    /// closure (`taps`, `gap`) of the continued line; 0 for a linear fill.
    pub extend: usize,
    /// The input's samples and their offset (for the continuation).
    pub n: usize,
    pub offset: usize,
}

impl AxisFill {
    /// The fill of an axis whose `n` input samples start at stored index `offset` of a period `len`.
    pub fn new(fill: BorderFill, n: usize, offset: usize, len: usize) -> AxisFill {
        assert!(n >= 1 && offset + n <= len, "AxisFill: {n} samples at {offset} do not fit in {len}");
        let g = len - n;
        let q = fill.taps().min(n);
        let mut out = AxisFill { taps: Vec::new(), gap: Vec::new(), data_weight: vec![1.0; n], extend: 0, n, offset };
        if q == 0 || g == 0 {
            return out;
        }
        // Taps: the last q input samples (high face), then the first q (low face of the next period).
        let hi: Vec<usize> = (0..q).map(|j| n - 1 - j).collect(); // input index of node −j
        let lo: Vec<usize> = (0..q).collect(); // input index of node +j (seen from the gap: −(L − t) side)
        out.taps = hi.iter().chain(&lo).map(|&i| offset + i).collect();
        let l = (g + 1) as f64;
        for t in 1..=g {
            let s = smooth_step(t as f64 / l);
            let we = lagrange_back(q, t as f64);
            // The low face's continuation backwards: nodes 0, 1, …, q−1 at +j, evaluated at t − L,
            // i.e. lagrange_back at L − t (mirror image).
            let ws = lagrange_back(q, l - t as f64);
            let mut w = Vec::with_capacity(2 * q);
            for j in 0..q {
                w.push((1.0 - s) * we[j]);
                out.data_weight[hi[j]] += (1.0 - s) * we[j];
            }
            for j in 0..q {
                w.push(s * ws[j]);
                out.data_weight[lo[j]] += s * ws[j];
            }
            out.gap.push(GapSample { pos: (offset + n - 1 + t) % len, w });
        }
        out
    }

    /// The `predict` fill of an x or y axis ([`BorderFill::Predict`]): [`PREDICT_EXTEND`] samples
    /// continued beyond each face (fewer when the gap leaves less than [`PREDICT_CLOSURE`] to
    /// close, or the border is shorter), then the `slope` blend of the continued line.
    pub fn predicted(n: usize, offset: usize, len: usize) -> AxisFill {
        assert!(n >= 1 && offset + n <= len, "AxisFill: {n} samples at {offset} do not fit in {len}");
        let g = len - n;
        let e = PREDICT_EXTEND.min(g.saturating_sub(PREDICT_CLOSURE) / 2).min(offset).min(len - offset - n);
        let mut out = AxisFill::new(BorderFill::Slope, n + 2 * e, offset - e, len);
        out.n = n;
        out.offset = offset;
        if e > 0 {
            out.extend = e;
            out.data_weight = Vec::new();
        }
        out
    }

    /// True when the fill is one linear map for every line (all but `predict`'s x and y).
    pub fn is_linear(&self) -> bool {
        self.extend == 0
    }

    /// Fills the gap of every line of `buf` (`len` rows of `row` elements, as [`AxisFill::apply`]):
    /// first the continuation of each line by its own predictor (`predict`), then the linear part.
    pub fn apply_lines(&self, buf: &mut [f32], row: usize) {
        let e = self.extend;
        if e > 0 {
            let (n, off) = (self.n, self.offset);
            let l = PREDICT_FIT.min(n);
            let mut seg = vec![0f64; l];
            let mut out = vec![0f64; e];
            for c in 0..row {
                // High face: the last l samples, towards the face.
                for (j, v) in seg.iter_mut().enumerate() {
                    *v = buf[(off + n - l + j) * row + c] as f64;
                }
                continue_face(&seg, PREDICT_ORDER, &mut out);
                for (t, &v) in out.iter().enumerate() {
                    buf[(off + n + t) * row + c] = v as f32;
                }
                // Low face: the first l samples, towards it (backwards).
                for (j, v) in seg.iter_mut().enumerate() {
                    *v = buf[(off + l - 1 - j) * row + c] as f64;
                }
                continue_face(&seg, PREDICT_ORDER, &mut out);
                for (t, &v) in out.iter().enumerate() {
                    buf[(off - 1 - t) * row + c] = v as f32;
                }
            }
        }
        self.apply(buf, row);
    }

    /// True when this axis has nothing to fill (zero fill, or no gap).
    pub fn is_empty(&self) -> bool {
        self.gap.is_empty()
    }

    /// Fills the gap of `buf`, which holds the axis as `len` consecutive rows of `row` elements
    /// (`row` = 1 for a contiguous line): gap row = Σ weight · tap row. The input rows must be set.
    pub fn apply<T: FillSample>(&self, buf: &mut [T], row: usize) {
        for s in &self.gap {
            let dst = s.pos * row;
            for e in 0..row {
                let mut acc = T::Acc::default();
                for (&tap, &w) in self.taps.iter().zip(&s.w) {
                    acc = acc + buf[tap * row + e].widen() * w;
                }
                buf[dst + e] = T::narrow(acc);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(fill: BorderFill, x: &[f64], offset: usize, len: usize) -> Vec<f64> {
        let f = AxisFill::new(fill, x.len(), offset, len);
        let mut buf = vec![0f32; len];
        for (i, &v) in x.iter().enumerate() {
            buf[offset + i] = v as f32;
        }
        f.apply(&mut buf, 1);
        buf.iter().map(|&v| v as f64).collect()
    }

    #[test]
    fn smooth_step_is_a_symmetric_step() {
        assert_eq!(smooth_step(0.0), 0.0);
        assert_eq!(smooth_step(1.0), 1.0);
        assert!((smooth_step(0.5) - 0.5).abs() < 1e-15);
        for i in 1..100 {
            let t = i as f64 / 100.0;
            assert!((smooth_step(t) + smooth_step(1.0 - t) - 1.0).abs() < 1e-14);
            assert!(smooth_step(t) >= smooth_step(t - 0.01));
            assert!((0.1..0.9).contains(&t) <= (smooth_step(t) > smooth_step(t - 0.01)));
        }
    }

    #[test]
    fn constants_stay_constant_and_polynomials_continue() {
        for fill in [BorderFill::Blend, BorderFill::Slope, BorderFill::Curvature] {
            for (n, off, len) in [(1, 0, 3), (2, 1, 5), (7, 2, 12), (10, 0, 16)] {
                let x = vec![3.25; n];
                for v in filled(fill, &x, off, len) {
                    assert!((v - 3.25).abs() < 1e-5, "{fill:?} n {n}: {v}");
                }
            }
        }
        // A polynomial of degree q−1 is continued exactly on both sides, so the gap is the blend of
        // the same polynomial's two periodic continuations: p(t) (1−S) + p(t − L·…) S. For a line
        // (q ≥ 2) the high face continues x = a + b·i, the low face x = a + b·(i − N).
        let (n, len) = (9usize, 17usize);
        let x: Vec<f64> = (0..n).map(|i| 1.0 + 0.5 * i as f64).collect();
        let got = filled(BorderFill::Slope, &x, 0, len);
        for t in 1..=len - n {
            let p = n - 1 + t;
            let s = smooth_step(t as f64 / (len - n + 1) as f64);
            let want = (1.0 - s) * (1.0 + 0.5 * p as f64) + s * (1.0 + 0.5 * (p as f64 - len as f64));
            assert!((got[p] - want).abs() < 1e-5, "t {t}: {} vs {want}", got[p]);
        }
    }

    #[test]
    fn the_filled_line_is_smooth_across_both_faces() {
        // Quadratic data: the C² fill continues it with matching value, slope and curvature, so
        // the second difference of the periodic line has no spike at the faces.
        let (n, off, len) = (20usize, 3usize, 36usize);
        let x: Vec<f64> = (0..n).map(|i| 0.02 * (i as f64 - 7.0).powi(2)).collect();
        let y = filled(BorderFill::Curvature, &x, off, len);
        let d2 = |i: usize| y[(i + len - 1) % len] - 2.0 * y[i] + y[(i + 1) % len];
        let inner = d2(off + 5);
        for i in [off, off + n - 1] {
            assert!((d2(i) - inner).abs() < 1e-3, "face {i}: {} vs {inner}", d2(i));
        }
        // The zero fill has a jump there.
        let z = filled(BorderFill::Zero, &x, off, len);
        assert_eq!(z[off + n], 0.0);
    }

    #[test]
    fn data_weights_sum_to_the_period() {
        for fill in [BorderFill::Zero, BorderFill::Blend, BorderFill::Slope, BorderFill::Curvature] {
            for (n, off, len) in [(1, 0, 3), (2, 0, 3), (5, 1, 8), (40, 4, 48)] {
                let f = AxisFill::new(fill, n, off, len);
                let s: f64 = f.data_weight.iter().sum();
                let want = if fill == BorderFill::Zero { n as f64 } else { len as f64 };
                assert!((s - want).abs() < 1e-9, "{fill:?} {n} {len}: {s}");
            }
        }
    }

    /// `continue_face` of the samples `x(t)`, t = −(l−1)…0, for t = 1…e, against `x(t)` itself.
    fn continuation_error(x: impl Fn(f64) -> f64, l: usize, order: usize, e: usize) -> f64 {
        let seg: Vec<f64> = (0..l).map(|j| x(j as f64 - (l - 1) as f64)).collect();
        let mut out = vec![0.0; e];
        continue_face(&seg, order, &mut out);
        out.iter().enumerate().map(|(t, v)| (v - x((t + 1) as f64)).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn the_predictor_continues_sinusoids_and_polynomials_of_its_order() {
        use std::f64::consts::TAU;
        // A sinusoid on a constant (the AR(3) roots 1, e^{±iω}) at frequencies up to just under
        // Nyquist, fitted to the default 7 samples: continued to rounding.
        let mut worst = 0f64;
        for f in [0.005, 0.02, 0.1, 0.23, 0.41, 0.47] {
            for phase in [0.0, 0.7, 2.0] {
                let x = |t: f64| 0.5 + 0.1 * (TAU * f * t + phase).cos();
                let err = continuation_error(x, PREDICT_FIT, PREDICT_ORDER, PREDICT_EXTEND);
                worst = worst.max(err);
                assert!(err < 1e-9, "f {f} phase {phase}: {err:e}");
            }
        }
        println!("predict: one sinusoid on a constant, 18 cases, worst continuation error {worst:.2e}");
        // Two sinusoids (orders 5: roots 1, e^{±iω1}, e^{±iω2}) from 15 samples, 8 beyond.
        let x = |t: f64| 1.0 + 0.3 * (TAU * 0.13 * t + 0.4).sin() - 0.2 * (TAU * 0.37 * t).cos();
        let err = continuation_error(x, 15, 5, 8);
        println!("predict: two sinusoids, continuation error {err:.2e}");
        assert!(err < 1e-6, "two sinusoids: {err:e}");
        // Constants, lines (AR(2) double root 1 is within order 3) and zeros.
        let (ec, el) = (
            continuation_error(|_| 3.25, PREDICT_FIT, PREDICT_ORDER, 4),
            continuation_error(|t| 2.0 - 0.3 * t, PREDICT_FIT, PREDICT_ORDER, 4),
        );
        println!("predict: a constant, continuation error {ec:e}; a line, {el:.2e}");
        assert_eq!(ec, 0.0);
        assert!(el < 1e-12);
        let mut out = [1.0; 4];
        continue_face(&[0.0; 7], PREDICT_ORDER, &mut out);
        assert_eq!(out, [0.0; 4]);
        // Zero near the face, not further in (a bump ending 3 samples before the face): exact zeros.
        continue_face(&[0.3, 0.9, 0.2, 0.0, 0.0, 0.0, 0.0], PREDICT_ORDER, &mut out);
        assert_eq!(out, [0.0; 4]);
    }

    #[test]
    fn the_predictor_stays_bounded_on_noise_and_short_lines() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut worst = 0f64;
        for _ in 0..2000 {
            let seg: Vec<f64> = (0..PREDICT_FIT).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut out = [0.0; PREDICT_EXTEND];
            continue_face(&seg, PREDICT_ORDER, &mut out);
            let face = seg[PREDICT_FIT - 1];
            let big = seg.iter().map(|v| (v - face).abs()).fold(0.0, f64::max);
            for v in out {
                assert!(v.is_finite() && (v - face).abs() <= PREDICT_BOUND * big + 1e-12, "{seg:?} → {out:?}");
                worst = worst.max((v - face).abs() / big);
            }
        }
        assert!(worst <= PREDICT_BOUND);
        // Lines too short to fit: 1 and 2 samples continue their face value; 3 fit an AR(1).
        for seg in [vec![0.7], vec![0.2, 0.7], vec![0.1, 0.2, 0.7], vec![], vec![f64::NAN, 1.0, 2.0]] {
            let mut out = [9.0; 3];
            continue_face(&seg, PREDICT_ORDER, &mut out);
            if seg.len() <= 2 {
                assert_eq!(out, [seg.last().copied().unwrap_or(0.0); 3], "{seg:?}");
            } else {
                assert!(out.iter().all(|v| v.is_finite()), "{seg:?} → {out:?}");
            }
        }
    }

    #[test]
    fn predicted_lines_of_every_length_are_filled_without_panic() {
        // Every input length, odd, even and prime, in every period it fits; the continued samples
        // lie beyond the faces and the rest of the gap is the slope closure of the continued line.
        for n in 1..=23usize {
            for len in [n, n + 1, n + 2, n + 9, n + 16, n + 17, n + 30] {
                for off in [0, (len - n) / 2, len - n] {
                    let f = AxisFill::predicted(n, off, len);
                    let x: Vec<f64> = (0..n).map(|i| (0.9 * i as f64).sin() + 0.1 * i as f64).collect();
                    let mut buf = vec![f32::NAN; len];
                    for (i, &v) in x.iter().enumerate() {
                        buf[off + i] = v as f32;
                    }
                    f.apply_lines(&mut buf, 1);
                    assert!(buf.iter().all(|v| v.is_finite()), "n {n} off {off} len {len}: {buf:?}");
                    assert_eq!(f.gap.len() + 2 * f.extend, len - n);
                    assert!(f.extend == 0 || len - n >= 2 * f.extend + PREDICT_CLOSURE);
                }
            }
        }
        // With a gap of 16 the default continues 4 samples: a sinusoid on a constant is continued
        // beyond both faces to rounding (f32 storage).
        let (n, off, len) = (30usize, 8usize, 46usize);
        let x = |i: f64| 0.3 + 0.2 * (2.0 * std::f64::consts::PI * 0.31 * i + 0.5).cos();
        let f = AxisFill::predicted(n, off, len);
        assert_eq!(f.extend, PREDICT_EXTEND);
        let mut buf = vec![0f32; len];
        for i in 0..n {
            buf[off + i] = x(i as f64) as f32;
        }
        f.apply_lines(&mut buf, 1);
        for t in 1..=PREDICT_EXTEND {
            for (pos, i) in [(off + n - 1 + t, (n - 1 + t) as f64), (off - t, -(t as f64))] {
                assert!((buf[pos] as f64 - x(i)).abs() < 1e-5, "t {t}: {} vs {}", buf[pos], x(i));
            }
        }
    }
}
