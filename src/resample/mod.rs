//! Spatial-domain reconstruction kernels (Möller et al. 1998) and their analytic derivatives.
//!
//! Consumes a fractional sample position; produces the kernel weights (and derivative weights) of the
//! `2S` integer taps that reconstruct `f(t) = Σ f[n]·k(t−n)` and `f′(t) = Σ f[n]·h(t−n)`, h = k′.
//! Used by the warp (high-order 2D filter) and by the spatial-domain baselines.
//!
//! The coefficients are the exact rationals of NUMERICS.md §2 (Teem `tmFilters_raw.c` with its
//! truncated decimals replaced). Each piece is stored as integer numerators over one common
//! denominator, so that the knots evaluate exactly (k(0) = 1 and k(±1) = 0 bit for bit, which makes an
//! identity warp exact). The derivative kernel is the exact term-by-term derivative of those
//! polynomials (cross-checked against the NUMERICS derivative table in the tests).

/// A separable reconstruction kernel; all are even, with support [−S, S].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// D0 C0 (Möller 2EF), tent. S = 1.
    Linear,
    /// D0 C1 3EF, Catmull-Rom spline. S = 2, exact for quadratics.
    CatmullRom,
    /// DN C2 2EF, cubic B-spline without prefilter (approximating, blurs). S = 2.
    BSpline,
    /// D0 C3 4EF: interpolating, degree 6, C3, exact for cubics. S = 3 (6 taps).
    Cubic4ef,
}

/// One kernel piece on [i, i+1) for |x|: `Σ num[p]·|x|^p / den`, coefficients ascending.
struct Piece {
    num: &'static [f64],
    den: f64,
}

const LINEAR: [Piece; 1] = [Piece { num: &[1.0, -1.0], den: 1.0 }];
const CATMULL_ROM: [Piece; 2] = [
    // 3x³/2 − 5x²/2 + 1
    Piece { num: &[2.0, 0.0, -5.0, 3.0], den: 2.0 },
    // −x³/2 + 5x²/2 − 4x + 2
    Piece { num: &[4.0, -8.0, 5.0, -1.0], den: 2.0 },
];
const BSPLINE: [Piece; 2] = [
    // x³/2 − x² + 2/3
    Piece { num: &[4.0, 0.0, -6.0, 3.0], den: 6.0 },
    // −x³/6 + x² − 2x + 4/3
    Piece { num: &[8.0, -12.0, 6.0, -1.0], den: 6.0 },
];
const CUBIC_4EF: [Piece; 3] = [
    // 7x⁶/24 − 3x⁵/2 + 7x⁴/3 − 17x²/8 + 1
    Piece { num: &[48.0, 0.0, -102.0, 0.0, 112.0, -72.0, 14.0], den: 48.0 },
    Piece { num: &[-108.0, 760.0, -1617.0, 1580.0, -798.0, 204.0, -21.0], den: 48.0 },
    Piece { num: &[1620.0, -4104.0, 4239.0, -2292.0, 686.0, -108.0, 7.0], den: 48.0 },
];

/// Horner evaluation of `Σ c[p]·x^p`.
#[inline]
fn horner(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &a| acc * x + a)
}

/// Horner evaluation of the derivative `Σ p·c[p]·x^{p−1}` (p·c[p] is exact for these integers).
#[inline]
fn horner_deriv(c: &[f64], x: f64) -> f64 {
    let mut acc = 0.0;
    for p in (1..c.len()).rev() {
        acc = acc * x + p as f64 * c[p];
    }
    acc
}

impl Kernel {
    /// Every kernel, in order of increasing support.
    pub const ALL: [Kernel; 4] = [Kernel::Linear, Kernel::CatmullRom, Kernel::BSpline, Kernel::Cubic4ef];

    /// Parses "linear", "catmull-rom", "bspline" or "cubic-4ef".
    pub fn from_name(s: &str) -> Option<Kernel> {
        Kernel::ALL.into_iter().find(|k| k.name() == s)
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Linear => "linear",
            Kernel::CatmullRom => "catmull-rom",
            Kernel::BSpline => "bspline",
            Kernel::Cubic4ef => "cubic-4ef",
        }
    }

    /// Half-width S of the support [−S, S]; a reconstruction uses 2S taps.
    pub fn support(self) -> usize {
        self.pieces().len()
    }

    fn pieces(self) -> &'static [Piece] {
        match self {
            Kernel::Linear => &LINEAR,
            Kernel::CatmullRom => &CATMULL_ROM,
            Kernel::BSpline => &BSPLINE,
            Kernel::Cubic4ef => &CUBIC_4EF,
        }
    }

    /// The piece containing |x|, or None outside the open support (and for NaN).
    #[inline]
    fn piece_at(self, ax: f64) -> Option<&'static Piece> {
        let pieces = self.pieces();
        if ax < pieces.len() as f64 {
            Some(&pieces[ax as usize])
        } else {
            None
        }
    }

    /// k(x); 0 outside (−S, S).
    #[inline]
    pub fn eval(self, x: f64) -> f64 {
        let ax = x.abs();
        match self.piece_at(ax) {
            Some(p) => horner(p.num, ax) / p.den,
            None => 0.0,
        }
    }

    /// h(x) = k′(x), the analytic derivative kernel (odd: h(−x) = −h(x), h(0) = 0). At the knots of the
    /// linear kernel, where k′ jumps, the value of the piece to the right of |x| is used.
    #[inline]
    pub fn deriv(self, x: f64) -> f64 {
        let ax = x.abs();
        match self.piece_at(ax) {
            Some(p) if x != 0.0 => {
                let d = horner_deriv(p.num, ax) / p.den;
                if x < 0.0 {
                    -d
                } else {
                    d
                }
            }
            _ => 0.0,
        }
    }

    /// Weights for reconstructing at fractional position `t` from integer samples: taps
    /// `n = first ..= first+2S−1` with `first = floor(t) − S + 1`; `w[j] = k(t − n)` and, if given,
    /// `dw[j] = h(t − n)`. Returns `first`. Entries of `w`/`dw` beyond 2S are left untouched.
    ///
    /// Panics if `w.len() < 2S` (or `dw`'s), a caller bug. A non-finite `t` gives zero weights.
    pub fn weights(self, t: f64, w: &mut [f32], dw: Option<&mut [f32]>) -> i64 {
        let s = self.support();
        let taps = 2 * s;
        assert!(w.len() >= taps, "Kernel::weights: w has {} entries, needs {taps}", w.len());
        if !t.is_finite() {
            w[..taps].fill(0.0);
            if let Some(dw) = dw {
                assert!(dw.len() >= taps, "Kernel::weights: dw has {} entries, needs {taps}", dw.len());
                dw[..taps].fill(0.0);
            }
            return 0;
        }
        let fl = t.floor();
        // Saturating so that a huge |t| cannot overflow (its taps are meaningless but harmless).
        let first = (fl as i64).saturating_sub(s as i64 - 1);
        // x_j = t − n_j = (t − floor t) + (S − 1 − j): the fractional part is exact, so the knot
        // values stay exact for integer t.
        let frac = t - fl;
        for (j, wj) in w[..taps].iter_mut().enumerate() {
            *wj = self.eval(frac + (s as f64 - 1.0 - j as f64)) as f32;
        }
        if let Some(dw) = dw {
            assert!(dw.len() >= taps, "Kernel::weights: dw has {} entries, needs {taps}", dw.len());
            for (j, dj) in dw[..taps].iter_mut().enumerate() {
                *dj = self.deriv(frac + (s as f64 - 1.0 - j as f64)) as f32;
            }
        }
        first
    }
}

/// The warp's default: D0 C3 4EF (thesis §4.4.6).
impl Default for Kernel {
    fn default() -> Self {
        Kernel::Cubic4ef
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table of NUMERICS §2: (kernel, exact degree of k, exact degree of h, continuity C of k).
    const PROPS: [(Kernel, u32, u32, u32); 4] = [
        (Kernel::Linear, 1, 1, 0),
        (Kernel::CatmullRom, 2, 2, 1),
        (Kernel::BSpline, 1, 2, 2),
        (Kernel::Cubic4ef, 3, 3, 3),
    ];

    fn positions() -> Vec<f64> {
        // Irregular fractional positions, including integers and negative values.
        let mut v: Vec<f64> = (0..97).map(|i| -3.0 + i as f64 * 0.0625 + 0.003 * ((i * 7) % 5) as f64).collect();
        v.extend([-2.0, -1.0, 0.0, 1.0, 2.0, 0.5, -0.5, 2.999]);
        v
    }

    fn taps(k: Kernel, x: f64) -> impl Iterator<Item = i64> {
        let s = k.support() as i64;
        let first = x.floor() as i64 - s + 1;
        first..first + 2 * s
    }

    #[test]
    fn names_round_trip() {
        for k in Kernel::ALL {
            assert_eq!(Kernel::from_name(k.name()), Some(k));
        }
        assert_eq!(Kernel::from_name("cubic"), None);
        assert_eq!(Kernel::default(), Kernel::Cubic4ef);
        assert_eq!(
            Kernel::ALL.map(|k| k.support()),
            [1, 2, 2, 3],
            "half-widths from NUMERICS (full supports 2, 4, 4, 6)"
        );
    }

    #[test]
    fn partition_of_unity_and_exact_degree() {
        for (k, deg, _, _) in PROPS {
            for x in positions() {
                for p in 0..=deg + 1 {
                    let sum: f64 = taps(k, x).map(|n| (n as f64).powi(p as i32) * k.eval(x - n as f64)).sum();
                    let want = x.powi(p as i32);
                    if p <= deg {
                        assert!((sum - want).abs() < 1e-12 * 4f64.powi(p as i32), "{k} p={p} x={x}: {sum} vs {want}");
                    }
                }
            }
            // Degree deg+1 is not reproduced (the table's degree is the exact one).
            let p = deg as i32 + 1;
            let worst = positions()
                .into_iter()
                .map(|x| {
                    let s: f64 = taps(k, x).map(|n| (n as f64).powi(p) * k.eval(x - n as f64)).sum();
                    (s - x.powi(p)).abs()
                })
                .fold(0.0, f64::max);
            assert!(worst > 1e-3, "{k} unexpectedly exact for degree {p}");
        }
    }

    #[test]
    fn derivative_exact_degree() {
        for (k, _, hdeg, _) in PROPS {
            for x in positions() {
                for p in 0..=hdeg {
                    let sum: f64 = taps(k, x).map(|n| (n as f64).powi(p as i32) * k.deriv(x - n as f64)).sum();
                    let want = if p == 0 { 0.0 } else { p as f64 * x.powi(p as i32 - 1) };
                    // The linear kernel's derivative jumps at the knots; skip integer x for it.
                    if k == Kernel::Linear && x.fract() == 0.0 {
                        continue;
                    }
                    assert!((sum - want).abs() < 1e-11 * 4f64.powi(p as i32), "{k}' p={p} x={x}: {sum} vs {want}");
                }
            }
            let p = hdeg as i32 + 1;
            let worst = positions()
                .into_iter()
                .filter(|x| x.fract() != 0.0)
                .map(|x| {
                    let s: f64 = taps(k, x).map(|n| (n as f64).powi(p) * k.deriv(x - n as f64)).sum();
                    (s - p as f64 * x.powi(p - 1)).abs()
                })
                .fold(0.0, f64::max);
            assert!(worst > 1e-3, "{k}' unexpectedly exact for degree {p}");
        }
    }

    #[test]
    fn knot_values() {
        for k in [Kernel::Linear, Kernel::CatmullRom, Kernel::Cubic4ef] {
            assert_eq!(k.eval(0.0), 1.0, "{k}");
            for n in 1..=4 {
                assert_eq!(k.eval(n as f64), 0.0, "{k} at {n}");
                assert_eq!(k.eval(-(n as f64)), 0.0, "{k} at -{n}");
            }
        }
        let b = Kernel::BSpline;
        assert!((b.eval(0.0) - 2.0 / 3.0).abs() < 1e-16);
        assert!((b.eval(1.0) - 1.0 / 6.0).abs() < 1e-16);
        assert!((b.eval(-1.0) - 1.0 / 6.0).abs() < 1e-16);
        assert_eq!(b.eval(2.0), 0.0);
        for k in Kernel::ALL {
            let s = k.support() as f64;
            assert_eq!(k.eval(s + 0.1), 0.0);
            assert_eq!(k.eval(-s - 1e-9), 0.0);
            assert_eq!(k.eval(f64::NAN), 0.0);
            assert_eq!(k.deriv(f64::INFINITY), 0.0);
            for x in positions() {
                assert_eq!(k.eval(x), k.eval(-x), "{k} even");
                assert_eq!(k.deriv(x), -k.deriv(-x), "{k}' odd");
            }
        }
    }

    /// m-th derivative of a piece polynomial (in |x|) at a point.
    fn piece_deriv(p: &Piece, m: usize, x: f64) -> f64 {
        let mut c: Vec<f64> = p.num.to_vec();
        for _ in 0..m {
            c = (1..c.len()).map(|i| i as f64 * c[i]).collect();
        }
        horner(&c, x) / p.den
    }

    #[test]
    fn continuity_at_knots() {
        for (k, _, _, cont) in PROPS {
            let pieces = k.pieces();
            let s = pieces.len();
            for m in 0..=cont as usize + 1 {
                // x = 0: an even function is C^m there iff every odd derivative ≤ m vanishes.
                let jump0 = if m % 2 == 1 { 2.0 * piece_deriv(&pieces[0], m, 0.0).abs() } else { 0.0 };
                let mut jumps = vec![jump0];
                for i in 1..s {
                    jumps.push((piece_deriv(&pieces[i - 1], m, i as f64) - piece_deriv(&pieces[i], m, i as f64)).abs());
                }
                jumps.push(piece_deriv(&pieces[s - 1], m, s as f64).abs());
                let worst = jumps.iter().cloned().fold(0.0, f64::max);
                if m <= cont as usize {
                    assert!(worst < 1e-9, "{k}: derivative {m} jumps by {worst}");
                } else {
                    assert!(worst > 1e-6, "{k}: unexpectedly C{m}");
                }
            }
        }
    }

    #[test]
    fn derivative_matches_numeric_derivative() {
        let h = 1e-6;
        for k in Kernel::ALL {
            for x in positions() {
                let near_knot = (x - x.round()).abs() < 1e-4;
                if near_knot {
                    continue;
                }
                let num = (k.eval(x + h) - k.eval(x - h)) / (2.0 * h);
                assert!((num - k.deriv(x)).abs() < 1e-7, "{k}' at {x}: {} vs numeric {num}", k.deriv(x));
            }
        }
    }

    /// The NUMERICS §2 derivative table, transcribed independently (x ≥ 0, pieces [0,1), [1,2), [2,3)).
    fn table_h(k: Kernel, x: f64) -> f64 {
        let x2 = x * x;
        let x3 = x2 * x;
        let x4 = x3 * x;
        let x5 = x4 * x;
        match (k, x as usize) {
            (Kernel::Linear, 0) => -1.0,
            (Kernel::CatmullRom, 0) => 9.0 * x2 / 2.0 - 5.0 * x,
            (Kernel::CatmullRom, 1) => -3.0 * x2 / 2.0 + 5.0 * x - 4.0,
            (Kernel::BSpline, 0) => 3.0 * x2 / 2.0 - 2.0 * x,
            (Kernel::BSpline, 1) => -x2 / 2.0 + 2.0 * x - 2.0,
            (Kernel::Cubic4ef, 0) => 7.0 * x5 / 4.0 - 15.0 * x4 / 2.0 + 28.0 * x3 / 3.0 - 17.0 * x / 4.0,
            (Kernel::Cubic4ef, 1) => {
                -21.0 * x5 / 8.0 + 85.0 * x4 / 4.0 - 133.0 * x3 / 2.0 + 395.0 * x2 / 4.0 - 539.0 * x / 8.0 + 95.0 / 6.0
            }
            (Kernel::Cubic4ef, 2) => {
                7.0 * x5 / 8.0 - 45.0 * x4 / 4.0 + 343.0 * x3 / 6.0 - 573.0 * x2 / 4.0 + 1413.0 * x / 8.0 - 171.0 / 2.0
            }
            _ => 0.0,
        }
    }

    #[test]
    fn derivative_matches_numerics_table() {
        for k in Kernel::ALL {
            for i in 1..3000 {
                let x = i as f64 * 0.001 + 1e-4;
                let want = table_h(k, x);
                assert!((k.deriv(x) - want).abs() < 1e-11, "{k}' at {x}: {} vs table {want}", k.deriv(x));
                assert!((k.deriv(-x) + want).abs() < 1e-11);
            }
        }
    }

    /// H(f) = ∫ k(x) e^{−2πifx} dx = 2 ∫₀^S k(x) cos(2πfx) dx, composite Simpson per piece.
    fn freq_response(k: Kernel, f: f64) -> f64 {
        let n = 2000;
        let mut total = 0.0;
        for piece in 0..k.support() {
            let a = piece as f64;
            let h = 1.0 / n as f64;
            let g = |x: f64| {
                let p = &k.pieces()[piece];
                horner(p.num, x) / p.den * (2.0 * std::f64::consts::PI * f * x).cos()
            };
            let mut s = g(a) + g(a + 1.0);
            for i in 1..n {
                s += if i % 2 == 1 { 4.0 } else { 2.0 } * g(a + i as f64 * h);
            }
            total += s * h / 3.0;
        }
        2.0 * total
    }

    #[test]
    fn frequency_response_matches_table() {
        let table: [(Kernel, [f64; 3]); 4] = [
            (Kernel::Linear, [0.811, 0.405, 4.5e-2]),
            (Kernel::CatmullRom, [0.939, 0.493, 6.1e-3]),
            (Kernel::BSpline, [0.657, 0.164, 2.0e-3]),
            (Kernel::Cubic4ef, [0.956, 0.499, 6.9e-4]),
        ];
        for (k, vals) in table {
            assert!((freq_response(k, 0.0) - 1.0).abs() < 1e-12, "{k}: H(0)");
            for (f, want) in [0.25, 0.5, 1.5].into_iter().zip(vals) {
                let got = freq_response(k, f);
                // The table has 3 digits (2 for the small values, rounded from the script's 3-digit
                // `%.2e` output, e.g. 6.85e-4 → 6.9e-4): allow half a unit of the last digit, plus
                // 0.05 unit for that double rounding.
                let (digits, slack) = if want < 0.1 { (2, 0.55) } else { (3, 0.5) };
                let ulp = 10f64.powi(want.abs().log10().floor() as i32 - digits + 1);
                assert!((got - want).abs() <= slack * ulp + 1e-12, "{k}: H({f}) = {got}, table {want}");
            }
        }
        // Linear has the closed form sinc²(f).
        let s = (std::f64::consts::PI * 0.3).sin() / (std::f64::consts::PI * 0.3);
        assert!((freq_response(Kernel::Linear, 0.3) - s * s).abs() < 1e-10);
    }

    #[test]
    fn weights_layout() {
        let mut w = [0f32; 8];
        let mut dw = [0f32; 8];
        for k in Kernel::ALL {
            let s = k.support();
            for t in [-2.75, -1.0, 0.0, 0.3, 4.5, 7.999, 100.25] {
                w.fill(9.0);
                dw.fill(9.0);
                let first = k.weights(t, &mut w, Some(&mut dw));
                assert_eq!(first, t.floor() as i64 - s as i64 + 1);
                let mut sum = 0.0f64;
                for j in 0..2 * s {
                    let n = first + j as i64;
                    assert_eq!(w[j], k.eval(t - n as f64) as f32, "{k} t={t} j={j}");
                    assert!((dw[j] as f64 - k.deriv(t - n as f64)).abs() < 1e-6);
                    sum += w[j] as f64;
                }
                assert!((sum - 1.0).abs() < 1e-6);
                assert!(w[2 * s..].iter().all(|&v| v == 9.0), "entries beyond 2S untouched");
            }
            // Interpolating kernels at an integer: a single 1.
            if k != Kernel::BSpline {
                let first = k.weights(5.0, &mut w, None);
                for j in 0..2 * s {
                    let want = if first + j as i64 == 5 { 1.0 } else { 0.0 };
                    assert_eq!(w[j], want);
                }
            }
            // Pathological positions must not panic.
            k.weights(f64::NAN, &mut w, Some(&mut dw));
            assert!(w[..2 * s].iter().all(|&v| v == 0.0));
            k.weights(-1e300, &mut w, None);
            k.weights(1e300, &mut w, None);
        }
    }
}
