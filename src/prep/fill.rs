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
    /// mean of the filled volume.
    pub data_weight: Vec<f64>,
}

impl AxisFill {
    /// The fill of an axis whose `n` input samples start at stored index `offset` of a period `len`.
    pub fn new(fill: BorderFill, n: usize, offset: usize, len: usize) -> AxisFill {
        assert!(n >= 1 && offset + n <= len, "AxisFill: {n} samples at {offset} do not fit in {len}");
        let g = len - n;
        let q = fill.taps().min(n);
        let mut out = AxisFill { taps: Vec::new(), gap: Vec::new(), data_weight: vec![1.0; n] };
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
}
