//! Transfer functions: density (in the input's original units, e.g. HU) → straight RGBA.
//!
//! Consumes a preset name with the data range, or a JSON file (format in docs/TF.md); produces a
//! piecewise-linear [`TransferFunction`], a fast [`Lut`] for the compositor, exact interval maxima of
//! the opacity (to skip transparent bricks/slices) and the opacity correction of NUMERICS §8.
//!
//! Colours are straight (not premultiplied) linear RGB in [0, 1]. A is the opacity per unit step
//! `s₀ = unit_step` voxels of the smallest spacing (1 by default); the compositor converts it to its
//! actual step with [`correct_alpha`]. Outside the point range the end values are held (NUMERICS §9:
//! zoomed data rings beyond [min, max], which must neither index out of bounds nor extrapolate).
// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::{Error, Result};
use std::path::Path;

/// One control point: at density `value`, colour `rgba` (straight RGB, A = opacity per unit step).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TfPoint {
    pub value: f64,
    pub rgba: [f32; 4],
}

/// A piecewise-linear transfer function; points sorted by value (ties allowed: a step, right-continuous).
#[derive(Clone, Debug, PartialEq)]
pub struct TransferFunction {
    points: Vec<TfPoint>,
    unit_step: f64,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TfJson {
    points: Vec<TfPoint>,
    #[serde(default = "one")]
    step: f64,
}

fn one() -> f64 {
    1.0
}

/// Preset names accepted by [`TransferFunction::preset`].
pub const PRESETS: [&str; 4] = ["ct-bone", "ct-skin", "mri", "grey"];

/// Opacity correction `α′ = 1 − (1 − clamp(α, 0, 1))^{step_ratio}` (NUMERICS §8), with
/// `step_ratio = actual step / unit step`. NaN α or a non-positive/NaN ratio gives 0.
/// Computed as `−expm1(r·ln(1−α))` in f64, which keeps small opacities accurate.
pub fn correct_alpha(alpha_tf: f32, step_ratio: f32) -> f32 {
    if !(alpha_tf > 0.0) || !(step_ratio > 0.0) {
        return 0.0;
    }
    if alpha_tf >= 1.0 {
        return 1.0;
    }
    let a = alpha_tf as f64;
    (-((step_ratio as f64) * (-a).ln_1p()).exp_m1()).clamp(0.0, 1.0) as f32
}

fn lerp4(a: &[f32; 4], b: &[f32; 4], f: f64) -> [f32; 4] {
    let mut o = [0f32; 4];
    for c in 0..4 {
        o[c] = (a[c] as f64 + (b[c] as f64 - a[c] as f64) * f) as f32;
    }
    o
}

impl TransferFunction {
    /// Builds a transfer function from points (sorted here, stably) after validating them; `what`
    /// names the source in errors. `unit_step` is the step (in voxels of the smallest spacing) to
    /// which the opacities refer.
    pub fn new(mut points: Vec<TfPoint>, unit_step: f64, what: &Path) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::invalid(what, "transfer function has no points"));
        }
        if points.len() > 1 << 20 {
            return Err(Error::invalid(what, format!("transfer function has {} points (limit 2^20)", points.len())));
        }
        if !(unit_step.is_finite() && unit_step > 0.0) {
            return Err(Error::invalid(what, format!("\"step\" must be a positive finite number, got {unit_step}")));
        }
        for (i, p) in points.iter().enumerate() {
            if !p.value.is_finite() {
                return Err(Error::invalid(what, format!("point {i}: value {} is not finite", p.value)));
            }
            for c in 0..3 {
                let v = p.rgba[c];
                if !(0.0..=1.0).contains(&v) {
                    return Err(Error::invalid(
                        what,
                        format!("point {i} (value {}): colour component {c} = {v} is outside [0, 1]", p.value),
                    ));
                }
            }
            let a = p.rgba[3];
            if !(a.is_finite() && a >= 0.0) {
                return Err(Error::invalid(
                    what,
                    format!("point {i} (value {}): opacity {a} must be finite and >= 0", p.value),
                ));
            }
        }
        points.sort_by(|a, b| a.value.total_cmp(&b.value));
        Ok(TransferFunction { points, unit_step })
    }

    /// A built-in transfer function. CT presets are in Hounsfield units and ignore the data range;
    /// `mri` and `grey` are placed relative to [data_min, data_max].
    pub fn preset(name: &str, data_min: f64, data_max: f64) -> Result<Self> {
        let p = |value: f64, r: f32, g: f32, b: f32, a: f32| TfPoint { value, rgba: [r, g, b, a] };
        let relative = || -> Result<(f64, f64)> {
            if !(data_min.is_finite() && data_max.is_finite()) || data_min > data_max {
                return Err(Error::usage(format!(
                    "transfer function preset '{name}': invalid data range [{data_min}, {data_max}]"
                )));
            }
            // A constant volume still gets a usable (unit-wide) ramp.
            let span = if data_max > data_min { data_max - data_min } else { 1.0 };
            Ok((data_min, span))
        };
        let points = match name {
            // Bone ≳ 300–400 HU opaque off-white; soft tissue and air transparent.
            "ct-bone" => vec![
                p(-1024.0, 0.0, 0.0, 0.0, 0.0),
                p(150.0, 0.85, 0.75, 0.6, 0.0),
                p(300.0, 0.92, 0.86, 0.76, 0.25),
                p(450.0, 0.97, 0.94, 0.88, 0.9),
                p(1500.0, 1.0, 0.98, 0.94, 1.0),
                p(3071.0, 1.0, 1.0, 1.0, 1.0),
            ],
            // The air/skin transition (−500…0 HU) semi-transparent in a skin colour, soft tissue
            // inside transparent (it would otherwise fill the head), bone opaque.
            "ct-skin" => vec![
                p(-1024.0, 0.0, 0.0, 0.0, 0.0),
                p(-800.0, 0.85, 0.62, 0.52, 0.0),
                p(-450.0, 0.93, 0.72, 0.6, 0.12),
                p(-150.0, 0.93, 0.74, 0.62, 0.06),
                p(-20.0, 0.9, 0.7, 0.6, 0.0),
                p(150.0, 0.9, 0.8, 0.7, 0.0),
                p(300.0, 0.95, 0.9, 0.8, 0.3),
                p(450.0, 1.0, 0.97, 0.9, 0.9),
                p(3071.0, 1.0, 1.0, 1.0, 1.0),
            ],
            // T1-like brain: background/noise transparent, tissue in increasing greys.
            "mri" => {
                let (lo, span) = relative()?;
                let at = |f: f64| lo + f * span;
                vec![
                    p(at(0.0), 0.0, 0.0, 0.0, 0.0),
                    p(at(0.12), 0.25, 0.25, 0.25, 0.0),
                    p(at(0.25), 0.4, 0.4, 0.4, 0.02),
                    p(at(0.45), 0.6, 0.6, 0.6, 0.06),
                    p(at(0.7), 0.85, 0.85, 0.85, 0.15),
                    p(at(1.0), 1.0, 1.0, 1.0, 0.3),
                ]
            }
            // Linear ramp of grey and opacity over the data range.
            "grey" => {
                let (lo, span) = relative()?;
                vec![p(lo, 0.0, 0.0, 0.0, 0.0), p(lo + span, 1.0, 1.0, 1.0, 1.0)]
            }
            _ => {
                return Err(Error::usage(format!(
                    "unknown transfer function preset '{name}'; presets: {}",
                    PRESETS.join(", ")
                )))
            }
        };
        TransferFunction::new(points, 1.0, Path::new(name))
    }

    /// Parses the JSON format of docs/TF.md. Errors name `<json>` as the file.
    pub fn from_json_str(text: &str) -> Result<Self> {
        Self::parse_json(text, Path::new("<json>"))
    }

    /// Reads and parses a JSON transfer function file (docs/TF.md).
    pub fn from_json_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse_json(&text, path)
    }

    fn parse_json(text: &str, path: &Path) -> Result<Self> {
        let j: TfJson = serde_json::from_str(text).map_err(|e| {
            Error::invalid(path, format!("transfer function JSON, line {}, column {}: {e}", e.line(), e.column()))
        })?;
        TransferFunction::new(j.points, j.step, path)
    }

    /// The JSON form (docs/TF.md), which [`TransferFunction::from_json_str`] reads back.
    pub fn to_json(&self) -> String {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            points: &'a [TfPoint],
            step: f64,
        }
        serde_json::to_string_pretty(&Out { points: &self.points, step: self.unit_step })
            .expect("serialising plain numbers cannot fail")
    }

    /// The control points, sorted by value.
    pub fn points(&self) -> &[TfPoint] {
        &self.points
    }

    /// The step s₀ (voxels of the smallest spacing) the opacities refer to.
    pub fn unit_step(&self) -> f64 {
        self.unit_step
    }

    /// [first value, last value] of the control points.
    pub fn value_range(&self) -> (f64, f64) {
        (self.points[0].value, self.points[self.points.len() - 1].value)
    }

    /// Index of the segment start for `v`: the last point with value ≤ v (right-continuous at ties).
    fn segment(&self, v: f64) -> usize {
        self.points.partition_point(|p| p.value <= v).saturating_sub(1)
    }

    /// RGBA at density `v`, in f64 (exact evaluation; `eval` rounds this to f32).
    pub fn eval_f64(&self, v: f64) -> [f32; 4] {
        let pts = &self.points;
        let last = pts.len() - 1;
        if v.is_nan() {
            return [0.0; 4];
        }
        if v < pts[0].value {
            return pts[0].rgba;
        }
        if v >= pts[last].value {
            return pts[last].rgba;
        }
        let i = self.segment(v);
        let (a, b) = (&pts[i], &pts[i + 1]);
        let f = (v - a.value) / (b.value - a.value);
        lerp4(&a.rgba, &b.rgba, f)
    }

    /// RGBA (straight colour, opacity per unit step) at density `v`; end values held outside the point
    /// range; NaN → fully transparent.
    pub fn eval(&self, v: f32) -> [f32; 4] {
        self.eval_f64(v as f64)
    }

    /// Maximum opacity over [lo, hi] (either order), exact for the piecewise-linear function: the
    /// maximum is at an end or at a point inside. NaN bounds → the maximum over everything.
    pub fn max_alpha_in(&self, lo: f32, hi: f32) -> f32 {
        if lo.is_nan() || hi.is_nan() {
            return self.points.iter().map(|p| p.rgba[3]).fold(0.0, f32::max);
        }
        let (lo, hi) = if lo <= hi { (lo as f64, hi as f64) } else { (hi as f64, lo as f64) };
        let mut m = self.eval_f64(lo)[3].max(self.eval_f64(hi)[3]);
        // Points with value in [lo, hi] (inclusive: a tie at the border may be a jump).
        let start = self.points.partition_point(|p| p.value < lo);
        for p in &self.points[start..] {
            if p.value > hi {
                break;
            }
            m = m.max(p.rgba[3]);
        }
        m
    }

    /// True if the opacity is 0 everywhere on [lo, hi]: such a value range contributes nothing.
    pub fn alpha_is_zero_in(&self, lo: f32, hi: f32) -> bool {
        self.max_alpha_in(lo, hi) <= 0.0
    }

    /// The smallest closed interval outside of which the opacity is 0, with ±∞ where an end point is
    /// not transparent (held beyond the range); None if the opacity is 0 everywhere.
    pub fn nonzero_alpha_range(&self) -> Option<(f64, f64)> {
        let pts = &self.points;
        let first = pts.iter().position(|p| p.rgba[3] > 0.0)?;
        let last = pts.iter().rposition(|p| p.rgba[3] > 0.0)?;
        let lo = if first == 0 { f64::NEG_INFINITY } else { pts[first - 1].value };
        let hi = if last == pts.len() - 1 { f64::INFINITY } else { pts[last + 1].value };
        Some((lo, hi))
    }

    /// A lookup table with `n` entries sampling the function at `lo + i·(hi−lo)/(n−1)`. `lo == hi`
    /// (a constant volume) gives a constant table. Errors on non-finite bounds, lo > hi, or n outside
    /// 2..=2^24.
    pub fn lut(&self, lo: f32, hi: f32, n: usize) -> Result<Lut> {
        if !(lo.is_finite() && hi.is_finite()) || lo > hi {
            return Err(Error::usage(format!("transfer-function table: invalid range [{lo}, {hi}]")));
        }
        if !(2..=1 << 24).contains(&n) {
            return Err(Error::usage(format!("transfer-function table: {n} entries (need 2 to 2^24)")));
        }
        let span = hi as f64 - lo as f64;
        let table: Vec<[f32; 4]> =
            (0..n).map(|i| self.eval_f64(lo as f64 + span * i as f64 / (n - 1) as f64)).collect();
        let scale = if span > 0.0 { ((n - 1) as f64 / span) as f32 } else { 0.0 };
        let next_opaque = next_opaque(&table);
        Ok(Lut { lo, hi, scale, table, next_opaque })
    }
}

/// A uniformly sampled transfer function over [lo, hi], linearly interpolated between entries and
/// clamped to the end entries outside (and for NaN, which reads entry 0's neighbourhood as lo).
#[derive(Clone, Debug)]
pub struct Lut {
    lo: f32,
    hi: f32,
    scale: f32,
    table: Vec<[f32; 4]>,
    /// Per entry i, the first entry j ≥ i with a positive opacity (table length if none): answers
    /// [`Lut::cells_transparent`] in O(1).
    next_opaque: Vec<u32>,
}

fn next_opaque(table: &[[f32; 4]]) -> Vec<u32> {
    let mut out = vec![table.len() as u32; table.len() + 1];
    for i in (0..table.len()).rev() {
        out[i] = if table[i][3] > 0.0 { i as u32 } else { out[i + 1] };
    }
    out
}

impl Lut {
    pub fn range(&self) -> (f32, f32) {
        (self.lo, self.hi)
    }

    pub fn entries(&self) -> &[[f32; 4]] {
        &self.table
    }

    /// Fractional table position of `v`, clamped to [0, n−1]; NaN → 0. Never out of bounds.
    #[inline]
    fn position(&self, v: f32) -> (usize, f32) {
        let last = self.table.len() - 1;
        let x = (v - self.lo) * self.scale;
        // `!(x > 0)` also catches NaN.
        if !(x > 0.0) {
            return (0, 0.0);
        }
        if x >= last as f32 {
            return (last - 1, 1.0);
        }
        let i = (x as usize).min(last - 1);
        (i, x - i as f32)
    }

    /// RGBA at `v` (straight colour, opacity per unit step).
    #[inline]
    pub fn lookup(&self, v: f32) -> [f32; 4] {
        let (i, f) = self.position(v);
        let (a, b) = (&self.table[i], &self.table[i + 1]);
        [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f, a[3] + (b[3] - a[3]) * f]
    }

    /// Maximum opacity of this table's interpolant over [lo, hi] (either order); exact for the table,
    /// so skipping by it agrees with what [`Lut::lookup`] would composite.
    pub fn max_alpha_in(&self, lo: f32, hi: f32) -> f32 {
        if lo.is_nan() || hi.is_nan() {
            return self.table.iter().map(|e| e[3]).fold(0.0, f32::max);
        }
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        let (i0, _) = self.position(lo);
        let (i1, _) = self.position(hi);
        let mut m = self.lookup(lo)[3].max(self.lookup(hi)[3]);
        // Entries strictly between the two positions.
        for e in &self.table[(i0 + 1).min(self.table.len())..=i1.min(self.table.len() - 1)] {
            m = m.max(e[3]);
        }
        m
    }

    /// The opacity for a ray whose step is `ratio` times the table's: 1 − (1 − α)^ratio (computed
    /// as −expm1(ratio·ln1p(−α)), accurate for small opacities). Used by perspective rays, whose
    /// steps differ.
    #[inline]
    pub fn rescaled_alpha(&self, alpha: f32, ratio: f32) -> f32 {
        if !(alpha > 0.0) {
            return 0.0;
        }
        if alpha >= 1.0 {
            return 1.0;
        }
        (-(ratio * (-alpha).ln_1p()).exp_m1()).clamp(0.0, 1.0)
    }

    /// The same table with every opacity replaced by `correct_alpha(α, step_ratio)`: the per-step
    /// opacity for a compositor whose step is `step_ratio` unit steps (exact at the entries).
    pub fn corrected(&self, step_ratio: f32) -> Lut {
        let mut t = self.clone();
        for e in &mut t.table {
            e[3] = correct_alpha(e[3], step_ratio);
        }
        t.next_opaque = next_opaque(&t.table);
        t
    }

    /// A sufficient test for a zero opacity on [lo, hi] (lo ≤ hi), cheaper than
    /// [`max_alpha_in`](Self::max_alpha_in)` ≤ 0`, in O(1): every entry of the cells holding lo and hi
    /// and of those between is transparent (each lookup in them interpolates two such entries).
    #[inline]
    pub fn cells_transparent(&self, lo: f32, hi: f32) -> bool {
        if !(lo <= hi) {
            return false;
        }
        let (i0, _) = self.position(lo);
        let (i1, _) = self.position(hi);
        self.next_opaque[i0] as usize > i1 + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(points: &[(f64, [f32; 4])]) -> TransferFunction {
        TransferFunction::new(
            points.iter().map(|&(value, rgba)| TfPoint { value, rgba }).collect(),
            1.0,
            Path::new("test"),
        )
        .unwrap()
    }

    #[test]
    fn eval_piecewise_linear_and_clamped() {
        let t = tf(&[(10.0, [0.0, 0.0, 0.0, 0.0]), (0.0, [1.0, 0.5, 0.0, 0.2]), (20.0, [0.0, 1.0, 1.0, 0.6])]);
        assert_eq!(t.points()[0].value, 0.0, "sorted");
        assert_eq!(t.eval(-1e30), [1.0, 0.5, 0.0, 0.2]);
        assert_eq!(t.eval(f32::NEG_INFINITY), [1.0, 0.5, 0.0, 0.2]);
        assert_eq!(t.eval(0.0), [1.0, 0.5, 0.0, 0.2]);
        let m = t.eval(5.0);
        assert!((m[0] - 0.5).abs() < 1e-7 && (m[1] - 0.25).abs() < 1e-7 && (m[3] - 0.1).abs() < 1e-7);
        assert_eq!(t.eval(10.0), [0.0; 4]);
        let q = t.eval(15.0);
        assert!((q[1] - 0.5).abs() < 1e-7 && (q[3] - 0.3).abs() < 1e-7);
        assert_eq!(t.eval(20.0), [0.0, 1.0, 1.0, 0.6]);
        assert_eq!(t.eval(1e30), [0.0, 1.0, 1.0, 0.6]);
        assert_eq!(t.eval(f32::INFINITY), [0.0, 1.0, 1.0, 0.6]);
        assert_eq!(t.eval(f32::NAN), [0.0; 4]);
    }

    #[test]
    fn step_ties_are_right_continuous() {
        let t = tf(&[(0.0, [0.0; 4]), (5.0, [0.0, 0.0, 0.0, 0.0]), (5.0, [1.0, 1.0, 1.0, 1.0]), (10.0, [1.0; 4])]);
        assert_eq!(t.eval(4.999), [0.0; 4]);
        assert_eq!(t.eval(5.0), [1.0; 4]);
        assert_eq!(t.max_alpha_in(0.0, 4.9), 0.0);
        assert_eq!(t.max_alpha_in(0.0, 5.0), 1.0);
        let one = tf(&[(3.0, [0.5, 0.5, 0.5, 0.5])]);
        assert_eq!(one.eval(-7.0), [0.5; 4]);
        assert_eq!(one.eval(3.0), [0.5; 4]);
    }

    #[test]
    fn lut_cells_transparent_only_where_max_alpha_and_a_scan_are_zero() {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut zero, mut cases, mut cells) = (0, 0, 0);
        for n in [2usize, 3, 7, 64, 257] {
            // opaque islands between transparent runs, the table's ends either way
            let t = tf(&[
                (0.0, [0.0; 4]),
                (10.0, [0.0; 4]),
                (12.0, [1.0, 1.0, 1.0, 0.5]),
                (13.0, [0.0; 4]),
                (30.0, [0.0; 4]),
                (31.0, [1.0, 1.0, 1.0, 0.01]),
                (32.0, [0.0; 4]),
            ]);
            for (lo, hi) in [(0.0f32, 32.0f32), (5.0, 40.0), (-3.0, 35.0)] {
                let lut = t.lut(lo, hi, n).unwrap().corrected(0.5);
                for _ in 0..2000 {
                    let a: f32 = r.gen_range(-10.0..45.0);
                    let b: f32 = if r.gen_bool(0.2) { a } else { r.gen_range(-10.0..45.0) };
                    let z = lut.max_alpha_in(a, b) <= 0.0;
                    let c = lut.cells_transparent(a.min(b), a.max(b));
                    // sufficient: never transparent where max_alpha_in is not
                    assert!(!c || z, "n {n} [{a}, {b}]");
                    cells += c as usize;
                    if c {
                        let (a, b) = if a <= b { (a, b) } else { (b, a) };
                        for i in 0..=1000 {
                            let v = a + (b - a) * i as f32 / 1000.0;
                            assert_eq!(lut.lookup(v)[3], 0.0, "n {n} [{a}, {b}] at {v}");
                        }
                    }
                    zero += z as usize;
                    cases += 1;
                }
                assert!(!lut.cells_transparent(f32::NAN, 1.0) && !lut.cells_transparent(2.0, 1.0));
            }
        }
        println!(
            "Lut::cells_transparent: {cases} intervals, {zero} transparent by max_alpha_in, {cells} by the cell test, \
             each with a 1001-point scan of zeros"
        );
        assert!(cells > zero / 2 && zero < cases - 1000, "both answers occur: {cells} and {zero} of {cases}");
    }

    #[test]
    fn max_alpha_is_exact() {
        let t = tf(&[
            (0.0, [0.0; 4]),
            (10.0, [0.0, 0.0, 0.0, 0.0]),
            (20.0, [1.0, 1.0, 1.0, 0.8]),
            (30.0, [1.0, 1.0, 1.0, 0.1]),
            (40.0, [1.0, 1.0, 1.0, 0.0]),
        ]);
        // Against a dense scan.
        let intervals =
            [(0.0f32, 10.0f32), (-5.0, 9.0), (12.0, 18.0), (15.0, 35.0), (25.0, 29.0), (38.0, 100.0), (41.0, 50.0)];
        let mut worst = 0f32;
        for (lo, hi) in intervals {
            let scan = (0..=10000).map(|i| t.eval(lo + (hi - lo) * i as f32 / 10000.0)[3]).fold(0.0f32, f32::max);
            let m = t.max_alpha_in(lo, hi);
            worst = worst.max(m - scan);
            println!("max_alpha_in [{lo}, {hi}] = {m}, 10,001-point scan {scan}: above it by {:.1e}", m - scan);
            assert!(m >= scan && m - scan < 1e-6, "[{lo},{hi}]: {m} vs scan {scan}");
            assert_eq!(m, t.max_alpha_in(hi, lo));
        }
        println!("max_alpha_in: worst excess over the scan {worst:.1e} in {} intervals", intervals.len());
        assert!(t.alpha_is_zero_in(-100.0, 10.0));
        assert!(t.alpha_is_zero_in(40.0, 1e9));
        assert!(!t.alpha_is_zero_in(9.0, 10.5));
        assert_eq!(t.max_alpha_in(f32::NAN, 1.0), 0.8);
        assert_eq!(t.nonzero_alpha_range(), Some((10.0, 40.0)));
        let held = tf(&[(0.0, [0.0; 4]), (1.0, [1.0; 4])]);
        assert_eq!(held.nonzero_alpha_range(), Some((0.0, f64::INFINITY)));
        assert_eq!(tf(&[(0.0, [1.0, 1.0, 1.0, 0.0])]).nonzero_alpha_range(), None);
    }

    #[test]
    fn lut_matches_function_and_never_indexes_out_of_bounds() {
        let t = TransferFunction::preset("ct-bone", -1024.0, 3071.0).unwrap();
        let lut = t.lut(-1024.0, 3071.0, 4096).unwrap();
        // Entries are exact samples; between entries the error is bounded by the kinks.
        for i in 0..4096 {
            let v = -1024.0 + 4095.0 * i as f32 / 4095.0;
            let a = lut.lookup(v);
            let b = t.eval(v);
            for c in 0..4 {
                assert!((a[c] - b[c]).abs() < 1e-5, "entry {i} channel {c}");
            }
        }
        for v in [-1e30f32, -5000.0, 1e30, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 3071.0, -1024.0] {
            let _ = lut.lookup(v);
        }
        assert_eq!(lut.lookup(1e30), t.eval(3071.0));
        assert_eq!(lut.lookup(-1e30), t.eval(-1024.0));
        // Ringing beyond the data range (NUMERICS §9: ±1000 edge reaching ±1282).
        assert_eq!(lut.lookup(-1282.0), lut.lookup(-1024.0));
        // A grid aligned with the points reproduces the function exactly everywhere.
        let g = tf(&[(0.0, [0.0; 4]), (1.0, [1.0, 0.0, 0.0, 0.5]), (3.0, [0.0, 1.0, 0.0, 0.0])]);
        let gl = g.lut(0.0, 3.0, 7).unwrap();
        for i in 0..=300 {
            let v = i as f32 * 0.01;
            let (a, b) = (gl.lookup(v), g.eval(v));
            for c in 0..4 {
                assert!((a[c] - b[c]).abs() < 1e-6, "v={v}");
            }
        }
        // Constant-volume table.
        let c = g.lut(2.0, 2.0, 16).unwrap();
        assert_eq!(c.lookup(2.0), g.eval(2.0));
        assert_eq!(c.lookup(-7.0), g.eval(2.0));
        assert!(g.lut(1.0, 0.0, 16).is_err());
        assert!(g.lut(0.0, f32::NAN, 16).is_err());
        assert!(g.lut(0.0, 1.0, 1).is_err());
        assert!(g.lut(0.0, 1.0, usize::MAX).is_err());
    }

    #[test]
    fn lut_max_alpha_matches_lookup() {
        let g = tf(&[(0.0, [0.0; 4]), (10.0, [0.0; 4]), (10.5, [1.0, 1.0, 1.0, 1.0]), (20.0, [0.0; 4])]);
        let lut = g.lut(0.0, 20.0, 9).unwrap();
        for (lo, hi) in [(0.0f32, 7.4f32), (0.0, 7.6), (8.0, 9.0), (12.0, 18.0), (-10.0, 30.0), (19.0, 25.0)] {
            let scan = (0..=4000).map(|i| lut.lookup(lo + (hi - lo) * i as f32 / 4000.0)[3]).fold(0.0f32, f32::max);
            let m = lut.max_alpha_in(lo, hi);
            println!(
                "LUT max_alpha_in [{lo}, {hi}] = {m}, 4,001-point scan of lookups {scan}: above it by {:.1e}",
                m - scan
            );
            assert!(m >= scan && m - scan < 2e-4, "[{lo},{hi}]: {m} vs {scan}");
        }
    }

    #[test]
    fn opacity_correction() {
        // n sub-steps of 1/n composite to the unit-step opacity: 1 − (1 − α′)^n = α.
        for alpha in [0.0f32, 1e-6, 0.01, 0.3, 0.5, 0.99, 0.999_999] {
            for n in [1u32, 2, 3, 10, 100] {
                let a1 = correct_alpha(alpha, 1.0 / n as f32) as f64;
                let mut acc = 0.0f64;
                for _ in 0..n {
                    acc += (1.0 - acc) * a1;
                }
                assert!((acc - alpha as f64).abs() < 2e-6 * (1.0 + n as f64 * 1e-2), "α={alpha} n={n}: {acc}");
            }
        }
        assert_eq!(correct_alpha(0.3, 1.0), 0.3);
        assert!((correct_alpha(0.3, 2.0) - 0.51).abs() < 1e-7);
        assert_eq!(correct_alpha(1.5, 0.25), 1.0);
        assert_eq!(correct_alpha(-0.5, 2.0), 0.0);
        assert_eq!(correct_alpha(f32::NAN, 2.0), 0.0);
        assert_eq!(correct_alpha(0.5, 0.0), 0.0);
        assert_eq!(correct_alpha(0.5, f32::NAN), 0.0);
        // Small opacity at a small ratio keeps its relative precision (naive 1 − (1−α)^r would not).
        let tiny = correct_alpha(1e-7, 0.1);
        assert!((tiny as f64 / 1e-8 - 1.0).abs() < 1e-3, "{tiny}");
        let lut = tf(&[(0.0, [0.0; 4]), (1.0, [1.0, 1.0, 1.0, 0.3])]).lut(0.0, 1.0, 2).unwrap().corrected(2.0);
        assert!((lut.lookup(1.0)[3] - 0.51).abs() < 1e-6);
    }

    #[test]
    fn presets() {
        for name in PRESETS {
            let t = TransferFunction::preset(name, -1024.0, 3071.0).unwrap();
            assert!(t.points().len() >= 2, "{name}");
        }
        let bone = TransferFunction::preset("ct-bone", -1024.0, 2986.0).unwrap();
        assert!(bone.eval(500.0)[3] > 0.8, "bone opaque");
        assert_eq!(bone.eval(40.0)[3], 0.0, "soft tissue transparent");
        assert_eq!(bone.eval(-1000.0)[3], 0.0, "air transparent");
        assert!(bone.eval(1000.0)[..3].iter().all(|&c| c > 0.9), "off-white");
        let skin = TransferFunction::preset("ct-skin", -1024.0, 2986.0).unwrap();
        let s = skin.eval(-300.0);
        assert!(s[3] > 0.0 && s[3] < 0.3 && s[0] > s[2], "semi-transparent skin colour");
        assert!(skin.eval(600.0)[3] > 0.8, "bone");
        assert_eq!(skin.eval(-1000.0)[3], 0.0);
        let mri = TransferFunction::preset("mri", 0.0, 200.0).unwrap();
        assert_eq!(mri.value_range(), (0.0, 200.0));
        let g = mri.eval(120.0);
        assert!(g[0] == g[1] && g[1] == g[2] && g[3] > 0.0, "grey tissue");
        let grey = TransferFunction::preset("grey", 10.0, 20.0).unwrap();
        assert_eq!(grey.eval(15.0), [0.5; 4]);
        // Constant volume: still valid.
        assert!(TransferFunction::preset("grey", 5.0, 5.0).is_ok());
        assert!(TransferFunction::preset("grey", f64::NAN, 5.0).is_err());
        assert!(TransferFunction::preset("mri", 6.0, 5.0).is_err());
        let e = TransferFunction::preset("bone", 0.0, 1.0).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Usage(_)));
        for name in PRESETS {
            assert!(msg.contains(name), "{msg}");
        }
    }

    #[test]
    fn json_round_trip_and_errors() {
        let text = r#"{"points":[{"value":-1000,"rgba":[0,0,0,0]},{"value":400,"rgba":[1,0.9,0.8,0.7]}],"step":2.0}"#;
        let t = TransferFunction::from_json_str(text).unwrap();
        assert_eq!(t.unit_step(), 2.0);
        assert_eq!(t.points().len(), 2);
        assert_eq!(TransferFunction::from_json_str(&t.to_json()).unwrap(), t);
        let t2 = TransferFunction::from_json_str(r#"{"points":[{"value":1,"rgba":[0,0,0,0]}]}"#).unwrap();
        assert_eq!(t2.unit_step(), 1.0, "step defaults to 1");

        let bad = [
            ("{\"points\": [\n  {\"value\": 1, \"rgba\": [0,0,0]}\n]}", "line 2"),
            ("{\"points\": [", "line 1"),
            ("{\"points\": []}", "no points"),
            ("{\"points\": [{\"value\": 1, \"rgba\": [0,0,1.5,0]}]}", "outside [0, 1]"),
            ("{\"points\": [{\"value\": 1, \"rgba\": [0,0,0,-0.1]}]}", "opacity"),
            ("{\"points\": [{\"value\": 1, \"rgba\": [0,0,0,0]}], \"step\": 0}", "step"),
            ("{\"points\": [{\"value\": 1, \"rgba\": [0,0,0,0]}], \"colour\": 1}", "unknown field"),
            ("{\"points\": [{\"value\": 1e999, \"rgba\": [0,0,0,0]}]}", "line 1"),
        ];
        for (text, want) in bad {
            let e = TransferFunction::from_json_str(text).unwrap_err();
            assert!(matches!(e, Error::Invalid { .. }), "{text}");
            assert!(e.to_string().contains(want), "{text}: {e}");
        }

        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("tf.json");
        std::fs::write(&p, "{\n\"points\": [\n{\"value\": 1, \"rgba\": [0,0,0,0],}\n]}").unwrap();
        let e = TransferFunction::from_json_file(&p).unwrap_err().to_string();
        assert!(e.contains("tf.json") && e.contains("line 3"), "{e}");
        let e = TransferFunction::from_json_file(&d.path().join("missing.json")).unwrap_err();
        assert!(matches!(e, Error::Io { .. }));
        std::fs::write(&p, text).unwrap();
        assert_eq!(TransferFunction::from_json_file(&p).unwrap(), t);
    }
}
