//! Windowed slice evaluation by chirp-z (NUMERICS.md §5): the outputs of
//! [`SlicePlan`](super::slice2d::SlicePlan) — the band-limited interpolant of a real slice, its
//! derivatives per stored sample along fast and slow, and a second field — but only on a window of
//! rows × columns of the zoomed grid, at a cost that follows the window, not the zoom.
//!
//! Consumes the same half-spectrum `[n_slow][n_fast/2+1]` (unnormalised) and produces, for output
//! rows r ∈ `rows` and columns m ∈ `cols`, `out[r − rows.start][m − cols.start] =
//! scale · N · x((m − a_f)/ζ_f, (r − a_s)/ζ_s)`, N = n_fast·n_slow, for any real zoom ζ ≥ 1 per axis
//! (equal to SlicePlan's output when ζ = m/n). Method, per slice: a CZT along slow on every stored
//! fast column (signed terms with the even Nyquist split, ∂/∂slow as 2πik/N per term; outputs: the
//! window's rows), then per wanted row a CZT along fast — two fields packed in one complex CZT of
//! the two-sided (Hermitian) coefficients, a leftover field by the one-sided sum with weights
//! 1, 2, …, 2, 1 and Re. ∂/∂fast is the density's column values times 2πik/N (no second slow CZT).
//! The kernel FFTs are built once per view for the largest window; the t0-dependent factors once
//! per slice. Cost per slice ≈ (slow fields)·(n_fast/2+1)·2·FFT(P_s) + rows·(fast CZTs)·2·FFT(P_f),
//! P_s ≥ n_slow + 1 + rows − 1, P_f ≥ n_fast + 1 + cols − 1 (packed) — independent of ζ.

use super::czt::{ChirpAxis, MAX_CZT_LEN};
use super::slice2d::{check_inputs, field_order, Field, SliceFields, SliceOut};
use super::{deriv_factor, full_terms};
use crate::{Error, Result, C32, C64};
use std::ops::Range;

/// Lines transformed together: one 64-byte line of 8 C32 values per gather.
const BLOCK: usize = 8;

/// Stored lengths, zooms and the largest window of a view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowSpec {
    pub n_fast: usize,
    pub n_slow: usize,
    /// Output pixels per stored sample (≥ 1).
    pub zeta_fast: f64,
    pub zeta_slow: f64,
    /// Largest `cols.len()` / `rows.len()` any call will ask for.
    pub max_cols: usize,
    pub max_rows: usize,
}

/// One signed slow term: source bin, coefficient index, weight and derivative factor.
struct SlowTerm {
    bin: usize,
    j: usize,
    w: f32,
    dk: C64,
}

/// The per-view plan of the windowed evaluation.
pub struct WindowPlan {
    spec: WindowSpec,
    fields: SliceFields,
    order: [Field; 4],
    n_fields: usize,
    hf: usize,
    slow: ChirpAxis,
    slow_terms: Vec<SlowTerm>,
    /// Slow transforms needed: [density (d, ∂fast), ∂slow, e].
    slow_need: [bool; 3],
    /// 2πic/n_fast for the stored fast columns c < hf, and ones (the multiplier of other fields).
    dfast: Vec<C32>,
    ones: Vec<C32>,
    /// Two-sided fast CZT (field pairs) and one-sided (a leftover single field).
    fast2: Option<ChirpAxis>,
    fast1: Option<ChirpAxis>,
    line: usize,
    fft_scratch: usize,
    scratch_len: usize,
}

fn bad(what: impl Into<String>) -> Error {
    Error::invalid("<windowed slice transform>", what)
}

/// Column values U(c, i) of one field: `(slow transform index, multiply by 2πic/N)`.
fn field_source(f: Field) -> (usize, bool) {
    match f {
        Field::D => (0, false),
        Field::DFast => (0, true),
        Field::DSlow => (1, false),
        Field::E => (2, false),
    }
}

impl WindowPlan {
    /// Errors on zero or too large lengths, zooms below 1 or not finite, and no requested field.
    pub fn new(spec: WindowSpec, fields: SliceFields) -> Result<Self> {
        for (name, v) in
            [("n_fast", spec.n_fast), ("n_slow", spec.n_slow), ("max_cols", spec.max_cols), ("max_rows", spec.max_rows)]
        {
            if v == 0 || v > MAX_CZT_LEN {
                return Err(bad(format!("{name} = {v} must be in 1..={MAX_CZT_LEN}")));
            }
        }
        for z in [spec.zeta_fast, spec.zeta_slow] {
            if !(z.is_finite() && z >= 1.0) {
                return Err(bad(format!("zoom {z} must be a finite number ≥ 1 (minified slices use zero padding)")));
            }
        }
        let (order, n_fields) = field_order(fields)?;
        let (nf, ns) = (spec.n_fast, spec.n_slow);
        let hf = nf / 2 + 1;
        let kmin_s = -((ns / 2) as i64);
        let slow_terms: Vec<SlowTerm> = full_terms(ns)
            .map(|(bin, k, w)| SlowTerm { bin, j: (k - kmin_s) as usize, w, dk: deriv_factor(k, ns) })
            .collect();
        let len_s = slow_terms.len();
        let slow = ChirpAxis::new(ns, kmin_s, len_s, spec.max_rows, 1.0 / spec.zeta_slow)?;
        let mut slow_need = [false; 3];
        for &f in &order[..n_fields] {
            slow_need[field_source(f).0] = true;
        }
        let dfast = (0..hf)
            .map(|c| {
                let z = deriv_factor(c as i64, nf);
                C32::new(z.re as f32, z.im as f32)
            })
            .collect();
        let kmin_f = -((nf / 2) as i64);
        let len_f2 = nf + usize::from(nf % 2 == 0);
        let fast2 = (n_fields >= 2)
            .then(|| ChirpAxis::new(nf, kmin_f, len_f2, spec.max_cols, 1.0 / spec.zeta_fast))
            .transpose()?;
        let fast1 =
            (n_fields % 2 == 1).then(|| ChirpAxis::new(nf, 0, hf, spec.max_cols, 1.0 / spec.zeta_fast)).transpose()?;
        let axes = [Some(&slow), fast2.as_ref(), fast1.as_ref()];
        let line = axes.iter().flatten().map(|a| a.fft_len()).max().unwrap_or(1);
        let fft_scratch = axes.iter().flatten().map(|a| a.fft_scratch_len()).max().unwrap_or(0);
        let n_slow_fields = slow_need.iter().filter(|&&x| x).count();
        let col_buf = n_slow_fields
            .checked_mul(hf)
            .and_then(|v| v.checked_mul(spec.max_rows))
            .ok_or_else(|| bad("window size overflows"))?;
        let factors = 3 * len_s + spec.max_rows + len_f2.max(hf) + hf + 2 * spec.max_cols;
        let scratch_len = [factors, col_buf, BLOCK * line, fft_scratch]
            .iter()
            .try_fold(0usize, |a, &b| a.checked_add(b))
            .ok_or_else(|| bad("window scratch size overflows"))?;
        Ok(WindowPlan {
            spec,
            fields,
            order,
            n_fields,
            hf,
            slow,
            slow_terms,
            slow_need,
            dfast,
            ones: vec![C32::new(1.0, 0.0); hf],
            fast2,
            fast1,
            line,
            fft_scratch,
            scratch_len,
        })
    }

    /// Per-thread scratch (elements of C32) the caller allocates once.
    pub fn scratch_len(&self) -> usize {
        self.scratch_len
    }

    /// Length of one input spectrum: n_slow · (n_fast/2+1).
    pub fn spec_len(&self) -> usize {
        self.spec.n_slow * self.hf
    }

    /// Evaluates the window `rows × cols` (output pixel indices of the zoomed grid, any
    /// non-negative values) of the requested fields; shifts in OUTPUT pixels, as SlicePlan's. Rows
    /// with `mask[r − rows.start]` false are left unspecified. `out` gets stride `cols.len()` and
    /// col0 `cols.start`. Errors (never panics) on wrong buffer lengths, windows larger than the
    /// plan's, or non-finite shifts.
    #[allow(clippy::too_many_arguments)]
    pub fn execute(
        &self,
        d_spec: &[C32],
        e_spec: Option<&[C32]>,
        shift_fast: f64,
        shift_slow: f64,
        rows: Range<usize>,
        cols: Range<usize>,
        mask: Option<&[bool]>,
        scale: f32,
        out: &mut SliceOut,
        scratch: &mut [C32],
    ) -> Result<()> {
        let sp = self.spec;
        let e_spec = check_inputs(
            self.fields.e,
            self.spec_len(),
            d_spec,
            e_spec,
            mask.map(|m| (m, rows.len())),
            (scratch.len(), self.scratch_len),
            [shift_fast, shift_slow],
        )?
        .unwrap_or(d_spec);
        if rows.start > rows.end || cols.start > cols.end || rows.len() > sp.max_rows || cols.len() > sp.max_cols {
            return Err(bad(format!(
                "window rows {rows:?} × cols {cols:?} exceeds the planned {} × {}",
                sp.max_rows, sp.max_cols
            )));
        }
        let (n_rows, n_cols) = (rows.len(), cols.len());
        out.stride = n_cols;
        out.col0 = cols.start;
        let wanted = [self.fields.d, self.fields.d_fast, self.fields.d_slow, self.fields.e];
        {
            let SliceOut { d, d_fast, d_slow, e, .. } = out;
            for (o, &w) in [d, d_fast, d_slow, e].into_iter().zip(&wanted) {
                if w {
                    o.resize(n_rows * n_cols, 0.0);
                } else {
                    o.clear();
                }
            }
        }
        if n_rows == 0 || n_cols == 0 {
            return Ok(());
        }

        // scratch layout
        let len_s = self.slow_terms.len();
        let len_f2 = self.fast2.as_ref().map_or(0, |a| a.terms());
        let (fac_s, rest) = scratch.split_at_mut(3 * len_s);
        let (post_s, rest) = rest.split_at_mut(sp.max_rows);
        let (pre_f, rest) = rest.split_at_mut(len_f2.max(self.hf));
        let (post_f, rest) = rest.split_at_mut(sp.max_cols);
        let (pre_f1, rest) = rest.split_at_mut(self.hf);
        let (post_f1, rest) = rest.split_at_mut(sp.max_cols);
        let n_slow_fields = self.slow_need.iter().filter(|&&x| x).count();
        let (cols_buf, rest) = rest.split_at_mut(n_slow_fields * self.hf * sp.max_rows);
        let (lines, rest) = rest.split_at_mut(BLOCK * self.line);
        let fs = &mut rest[..self.fft_scratch];

        // 1. Along slow: every stored fast column → the window's rows, per needed slow transform.
        let hf = self.hf;
        let t0_s = (rows.start as f64 - shift_slow) / sp.zeta_slow;
        let (pre_s, fac_s) = fac_s.split_at_mut(len_s);
        self.slow.factors(t0_s, n_rows, 1.0, pre_s, post_s)?;
        // per-term factors (weight and pre folded in): plain, and with ∂/∂slow
        let (fp, fd) = fac_s.split_at_mut(len_s);
        for (t, st) in self.slow_terms.iter().enumerate() {
            let pre = pre_s[st.j];
            let p = C64::new(pre.re as f64, pre.im as f64) * st.w as f64;
            fp[t] = to32(p);
            fd[t] = to32(p * st.dk);
        }
        let p_s = self.slow.fft_len();
        // slot of each needed slow transform in cols_buf
        let mut slot_of = [0usize; 3];
        let mut next = 0;
        for (si, &need) in self.slow_need.iter().enumerate() {
            if need {
                slot_of[si] = next;
                next += 1;
            }
        }
        for (si, &need) in self.slow_need.iter().enumerate() {
            if !need {
                continue;
            }
            let src = if si == 2 { e_spec } else { d_spec };
            let fac = if si == 1 { &*fd } else { &*fp };
            let slot = slot_of[si];
            let dst_all = &mut cols_buf[slot * hf * sp.max_rows..(slot + 1) * hf * sp.max_rows];
            for c0 in (0..hf).step_by(BLOCK) {
                let nb = (hf - c0).min(BLOCK);
                let u = &mut lines[..nb * p_s];
                for l in u.chunks_exact_mut(p_s) {
                    l[len_s..].fill(C32::new(0.0, 0.0));
                }
                for (st, &f) in self.slow_terms.iter().zip(fac) {
                    let srow = &src[st.bin * hf + c0..st.bin * hf + c0 + nb];
                    for (ci, &v) in srow.iter().enumerate() {
                        u[ci * p_s + st.j] = v * f;
                    }
                }
                self.slow.convolve(u, fs);
                for ci in 0..nb {
                    let dst = &mut dst_all[(c0 + ci) * n_rows..(c0 + ci + 1) * n_rows];
                    for ((o, &x), &q) in dst.iter_mut().zip(&u[ci * p_s..]).zip(post_s.iter()) {
                        *o = x * q;
                    }
                }
            }
        }
        // field → (its column values [c][row], the per-column multiplier: 2πic/N for ∂fast, else 1)
        let ones = &self.ones;
        let source = |f: Field| -> (&[C32], &[C32]) {
            let (si, dfa) = field_source(f);
            let base = slot_of[si] * hf * sp.max_rows;
            (&cols_buf[base..base + hf * n_rows], if dfa { &self.dfast } else { ones })
        };

        // 2. Along fast, per wanted row: the window's columns.
        let nf = sp.n_fast;
        let even = nf % 2 == 0;
        let t0_f = (cols.start as f64 - shift_fast) / sp.zeta_fast;
        if let Some(a) = &self.fast2 {
            a.factors(t0_f, n_cols, scale as f64, pre_f, post_f)?;
            if even {
                // the split Nyquist: half of it at ±N/2
                pre_f[0] *= 0.5;
                pre_f[nf] *= 0.5;
            }
        }
        if let Some(a) = &self.fast1 {
            a.factors(t0_f, n_cols, scale as f64, pre_f1, post_f1)?;
            for (c, p) in pre_f1[..hf].iter_mut().enumerate() {
                if !(c == 0 || (even && 2 * c == nf)) {
                    *p *= 2.0;
                }
            }
        }
        let SliceOut { d, d_fast, d_slow, e, .. } = out;
        let mut outs: [&mut Vec<f32>; 4] = [d, d_fast, d_slow, e];
        let order = &self.order[..self.n_fields];
        let mut sel = [0usize; BLOCK];
        for group in order.chunks(2) {
            let (axis, pre, post) = if group.len() == 2 {
                (self.fast2.as_ref(), &*pre_f, &*post_f)
            } else {
                (self.fast1.as_ref(), &*pre_f1, &*post_f1)
            };
            let axis = axis.ok_or_else(|| bad("fast chirp-z axis not planned"))?;
            let p_f = axis.fft_len();
            let len_l = axis.terms();
            let mut i = 0;
            while i < n_rows {
                let mut nb = 0;
                while i < n_rows && nb < BLOCK {
                    if mask.map_or(true, |m| m[i]) {
                        sel[nb] = i;
                        nb += 1;
                    }
                    i += 1;
                }
                if nb == 0 {
                    continue;
                }
                let u = &mut lines[..nb * p_f];
                for l in u.chunks_exact_mut(p_f) {
                    l[len_l..].fill(C32::new(0.0, 0.0));
                }
                let sel = &sel[..nb];
                if let [fa, fb] = *group {
                    // two-sided coefficients of A + iB, index j = k + nf/2 (the ½ of a split
                    // Nyquist is in pre)
                    let ((ca, ma), (cb, mb)) = (source(fa), source(fb));
                    let h = nf / 2;
                    for (li, &ri) in sel.iter().enumerate() {
                        let (ua, ub) = (ca[ri] * ma[0], cb[ri] * mb[0]);
                        u[li * p_f + h] = C32::new(ua.re, ub.re) * pre[h];
                    }
                    for c in 1..hf {
                        let (pp, pn) = (pre[h + c], pre[h - c]);
                        let (xa, xb) = (&ca[c * n_rows..(c + 1) * n_rows], &cb[c * n_rows..(c + 1) * n_rows]);
                        for (li, &ri) in sel.iter().enumerate() {
                            let (ua, ub) = (xa[ri] * ma[c], xb[ri] * mb[c]);
                            let l = &mut u[li * p_f..(li + 1) * p_f];
                            l[h + c] = (ua + C32::new(-ub.im, ub.re)) * pp;
                            l[h - c] = (ua.conj() + C32::new(ub.im, ub.re)) * pn;
                        }
                    }
                } else {
                    // one-sided, weights 1, 2, …, 2, 1 in pre
                    let (ca, ma) = source(group[0]);
                    for c in 0..hf {
                        let xa = &ca[c * n_rows..(c + 1) * n_rows];
                        for (li, &ri) in sel.iter().enumerate() {
                            u[li * p_f + c] = xa[ri] * ma[c] * pre[c];
                        }
                    }
                }
                axis.convolve(u, fs);
                for (l, &ri) in u.chunks_exact(p_f).zip(&sel[..nb]) {
                    let o0 = ri * n_cols;
                    if let [fa, fb] = *group {
                        let (lo, hi) = outs.split_at_mut(fb as usize);
                        let (oa, ob) = (&mut lo[fa as usize][o0..o0 + n_cols], &mut hi[0][o0..o0 + n_cols]);
                        for (((x, y), &v), &q) in oa.iter_mut().zip(ob.iter_mut()).zip(l).zip(post) {
                            let z = v * q;
                            *x = z.re;
                            *y = z.im;
                        }
                    } else {
                        let oa = &mut outs[group[0] as usize][o0..o0 + n_cols];
                        for ((x, &v), &q) in oa.iter_mut().zip(l).zip(post) {
                            *x = (v * q).re;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn to32(z: C64) -> C32 {
    C32::new(z.re as f32, z.im as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::naive;
    use crate::spectral::slice2d::{SlicePlan, SliceSpec};
    use rand::{Rng, SeedableRng};

    const SIZES: [usize; 10] = [1, 2, 3, 4, 5, 7, 8, 13, 16, 41];
    const ALL: SliceFields = SliceFields { d: true, d_fast: true, d_slow: true, e: true };

    fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
        rand_chacha::ChaCha8Rng::seed_from_u64(seed)
    }

    /// Random real slice [s][f] → (full f64 spectrum, f fastest; half C32 spectrum [s][f/2+1]).
    fn random_slice(nf: usize, ns: usize, seed: u64) -> (Vec<C64>, Vec<C32>) {
        let mut r = rng(seed);
        let x: Vec<f64> = (0..nf * ns).map(|_| r.gen_range(-1.0..1.0)).collect();
        let full = naive::rdft2(&x, [nf, ns]);
        let hf = nf / 2 + 1;
        let half = (0..ns)
            .flat_map(|s| (0..hf).map(move |f| (s, f)))
            .map(|(s, f)| {
                let v = full[f + nf * s];
                C32::new(v.re as f32, v.im as f32)
            })
            .collect();
        (full, half)
    }

    /// Exact value at (t_f, t_s) of the symmetric interpolant (derivatives per flag), times N.
    fn exact(full: &[C64], nf: usize, ns: usize, t: [f64; 2], deriv: [bool; 2]) -> f64 {
        let v = naive::interpolant_nd(full, &[nf, ns], &t, &deriv) * (nf * ns) as f64;
        assert!(v.im.abs() < 1e-9 * (1.0 + v.re.abs()), "reference not real: {v}");
        v.re
    }

    #[allow(clippy::too_many_arguments)]
    fn run(
        plan: &WindowPlan,
        d: &[C32],
        e: &[C32],
        a: [f64; 2],
        rows: Range<usize>,
        cols: Range<usize>,
        mask: Option<&[bool]>,
        out: &mut SliceOut,
    ) {
        // dirty scratch: nothing may rely on zeroed buffers
        let mut s = vec![C32::new(f32::NAN, 1e30); plan.scratch_len()];
        plan.execute(d, Some(e), a[0], a[1], rows, cols, mask, 1.0, out, &mut s).unwrap();
    }

    #[test]
    fn matches_the_exact_interpolant() {
        let field_sets = [
            ALL,
            SliceFields { d: true, ..Default::default() },
            SliceFields { d_fast: true, d_slow: true, e: true, ..Default::default() },
            SliceFields { d: true, e: true, ..Default::default() },
            SliceFields { d_slow: true, ..Default::default() },
        ];
        let zooms = [1.0, 1.5, 2.37, 4.0, 7.9, 10.0];
        let shifts = [0.0, 0.37, -0.81, 0.999, 2.6];
        let mut r = rng(7);
        let mut case = 0u64;
        let mut worst = 0.0f64;
        for &nf in &SIZES {
            for &ns in &SIZES {
                for _ in 0..3 {
                    let zf = zooms[r.gen_range(0..zooms.len())];
                    let zs = zooms[r.gen_range(0..zooms.len())];
                    let a = [shifts[r.gen_range(0..shifts.len())], shifts[r.gen_range(0..shifts.len())]];
                    let (wf, ws) = ((nf as f64 * zf) as usize + 2, (ns as f64 * zs) as usize + 2);
                    let c0 = r.gen_range(0..wf);
                    let cols = c0..r.gen_range(c0..=wf + 3);
                    let r0 = r.gen_range(0..ws);
                    let rows = r0..r.gen_range(r0..=ws + 3);
                    let fields = field_sets[(case % field_sets.len() as u64) as usize];
                    let spec = WindowSpec {
                        n_fast: nf,
                        n_slow: ns,
                        zeta_fast: zf,
                        zeta_slow: zs,
                        max_cols: cols.len().max(1) + r.gen_range(0..4),
                        max_rows: rows.len().max(1) + r.gen_range(0..4),
                    };
                    let plan = WindowPlan::new(spec, fields).unwrap();
                    let (fd, hd) = random_slice(nf, ns, case);
                    let (fe, he) = random_slice(nf, ns, case ^ 0xe);
                    let mut out = SliceOut { d: vec![3.0; 7], e: vec![f32::NAN; 2], ..Default::default() };
                    run(&plan, &hd, &he, a, rows.clone(), cols.clone(), None, &mut out);
                    assert_eq!((out.stride, out.col0), (cols.len(), cols.start));
                    #[allow(clippy::type_complexity)]
                    let cases: [(bool, &Vec<f32>, &[C64], [bool; 2]); 4] = [
                        (fields.d, &out.d, &fd, [false, false]),
                        (fields.d_fast, &out.d_fast, &fd, [true, false]),
                        (fields.d_slow, &out.d_slow, &fd, [false, true]),
                        (fields.e, &out.e, &fe, [false, false]),
                    ];
                    for (fi, (on, got, full, deriv)) in cases.into_iter().enumerate() {
                        if !on {
                            assert!(got.is_empty());
                            continue;
                        }
                        assert_eq!(got.len(), rows.len() * cols.len());
                        // values are O(N) (unnormalised): compare relative to N·(1 + π for derivatives)
                        let denom = (nf * ns) as f64 * 4.0;
                        for (ri, ms) in rows.clone().enumerate() {
                            for (ci, mf) in cols.clone().enumerate() {
                                let t = [(mf as f64 - a[0]) / zf, (ms as f64 - a[1]) / zs];
                                let want = exact(full, nf, ns, t, deriv);
                                let g = got[ri * cols.len() + ci] as f64;
                                let err = (g - want).abs() / denom;
                                worst = worst.max(err);
                                assert!(
                                    err < 2e-6,
                                    "field {fi} nf={nf} ns={ns} ζ=({zf},{zs}) a={a:?} at ({mf},{ms}): {g} vs {want}"
                                );
                            }
                        }
                    }
                    case += 1;
                }
            }
        }
        println!(
            "chirp-z window vs the exact interpolant, {case} cases (sizes 1–41): worst relative error {worst:.2e}"
        );
        assert!(worst > 0.0, "the comparison compared nothing");
    }

    /// With ζ = m/n the window equals the same window of the zero-padding path.
    #[test]
    fn equals_zero_padding_on_its_grid() {
        for (nf, ns, mf, ms) in [(16usize, 13usize, 128usize, 91usize), (41, 41, 410, 410), (8, 5, 8, 5), (2, 1, 6, 3)]
        {
            let (_, hd) = random_slice(nf, ns, 99 + nf as u64);
            let (_, he) = random_slice(nf, ns, 199 + ns as u64);
            let a = [0.43, -0.27];
            let sp = SlicePlan::new(SliceSpec { n_fast: nf, n_slow: ns, m_fast: mf, m_slow: ms }, ALL).unwrap();
            let mut full = SliceOut::default();
            let mut s = vec![C32::new(0.0, 0.0); sp.scratch_len()];
            sp.execute(&hd, Some(&he), a[0], a[1], 0..ms, 1.0, &mut full, &mut s).unwrap();
            let (rows, cols) = (ms / 3..ms - ms / 4, mf / 5..mf - mf / 3);
            let spec = WindowSpec {
                n_fast: nf,
                n_slow: ns,
                zeta_fast: mf as f64 / nf as f64,
                zeta_slow: ms as f64 / ns as f64,
                max_cols: cols.len(),
                max_rows: rows.len(),
            };
            let wp = WindowPlan::new(spec, ALL).unwrap();
            let mut win = SliceOut::default();
            run(&wp, &hd, &he, a, rows.clone(), cols.clone(), None, &mut win);
            let scale = (nf * ns) as f32 * 4.0;
            for (g, w) in
                [(&win.d, &full.d), (&win.d_fast, &full.d_fast), (&win.d_slow, &full.d_slow), (&win.e, &full.e)]
            {
                for (ri, r) in rows.clone().enumerate() {
                    for (ci, c) in cols.clone().enumerate() {
                        let (x, y) = (g[ri * cols.len() + ci], w[r * mf + c]);
                        assert!((x - y).abs() < 2e-6 * scale, "{nf}x{ns}→{mf}x{ms} at ({c},{r}): {x} vs {y}");
                    }
                }
            }
        }
    }

    /// Long lines (the renderer's sizes: hundreds of stored samples, windows of hundreds of pixels
    /// at zoom 8) stay at float32 rounding: the chirp phases are exact in f64, so the error does not
    /// grow with (L + M)² as it would with f32 phases (NUMERICS §5).
    #[test]
    fn large_windows_stay_at_float32_rounding() {
        use rustfft::FftPlanner;
        let (nf, ns) = (300usize, 257usize);
        let mut r = rng(3);
        let x: Vec<f64> = (0..nf * ns).map(|_| r.gen_range(-1.0..1.0)).collect();
        // full 2D spectrum in f64 (f fastest)
        let mut full: Vec<C64> = x.iter().map(|&v| C64::new(v, 0.0)).collect();
        let mut p = FftPlanner::<f64>::new();
        let (ff, fs) = (p.plan_fft_forward(nf), p.plan_fft_forward(ns));
        for row in full.chunks_exact_mut(nf) {
            ff.process(row);
        }
        let mut col = vec![C64::new(0.0, 0.0); ns];
        for f in 0..nf {
            for s in 0..ns {
                col[s] = full[f + nf * s];
            }
            fs.process(&mut col);
            for s in 0..ns {
                full[f + nf * s] = col[s];
            }
        }
        let hf = nf / 2 + 1;
        let half: Vec<C32> =
            (0..ns).flat_map(|s| (0..hf).map(move |f| (s, f))).map(|(s, f)| to32(full[f + nf * s])).collect();
        let (zeta, a) = (8.0, [0.37, -0.61]);
        let (rows, cols) = (900..1300, 1000..1450);
        let spec =
            WindowSpec { n_fast: nf, n_slow: ns, zeta_fast: zeta, zeta_slow: zeta, max_cols: 450, max_rows: 400 };
        let wp = WindowPlan::new(spec, ALL).unwrap();
        let mut out = SliceOut::default();
        run(&wp, &half, &half, a, rows.clone(), cols.clone(), None, &mut out);
        let denom = (nf * ns) as f64;
        let mut worst = 0.0f64;
        for _ in 0..60 {
            let (ms, mf) = (r.gen_range(rows.clone()), r.gen_range(cols.clone()));
            let t = [(mf as f64 - a[0]) / zeta, (ms as f64 - a[1]) / zeta];
            for (got, deriv) in [(&out.d, [false, false]), (&out.d_fast, [true, false]), (&out.d_slow, [false, true])] {
                let wf = naive::interp_weights(nf, t[0], deriv[0]);
                let ws = naive::interp_weights(ns, t[1], deriv[1]);
                let mut v = C64::new(0.0, 0.0);
                for s in 0..ns {
                    let mut acc = C64::new(0.0, 0.0);
                    for f in 0..nf {
                        acc += wf[f] * full[f + nf * s];
                    }
                    v += ws[s] * acc;
                }
                let want = v.re * denom;
                let g = got[(ms - rows.start) * cols.len() + (mf - cols.start)] as f64;
                // outputs are N·x with x of unit size (derivatives ≤ π·that)
                worst = worst.max((g - want).abs() / denom);
            }
        }
        eprintln!("worst error {worst:.2e} of the data scale");
        assert!(worst < 3e-6, "worst error {worst:.2e} of the data scale");
    }

    #[test]
    fn masked_rows_equal_unmasked_rows() {
        let (nf, ns) = (12, 9);
        let (_, hd) = random_slice(nf, ns, 5);
        let spec = WindowSpec { n_fast: nf, n_slow: ns, zeta_fast: 3.3, zeta_slow: 2.0, max_cols: 20, max_rows: 17 };
        let wp = WindowPlan::new(spec, ALL).unwrap();
        let (rows, cols) = (3..20, 5..25);
        let mut full = SliceOut::default();
        run(&wp, &hd, &hd, [0.1, 0.2], rows.clone(), cols.clone(), None, &mut full);
        let mask: Vec<bool> = (0..rows.len()).map(|i| i % 3 != 1 && i != 10).collect();
        let sentinel = 4321.0f32;
        let n = rows.len() * cols.len();
        let mut part = SliceOut {
            d: vec![sentinel; n],
            d_fast: vec![sentinel; n],
            d_slow: vec![sentinel; n],
            e: vec![sentinel; n],
            ..Default::default()
        };
        run(&wp, &hd, &hd, [0.1, 0.2], rows.clone(), cols.clone(), Some(&mask), &mut part);
        let w = cols.len();
        for (g, f) in
            [(&part.d, &full.d), (&part.d_fast, &full.d_fast), (&part.d_slow, &full.d_slow), (&part.e, &full.e)]
        {
            for (i, &on) in mask.iter().enumerate() {
                let (a, b) = (&g[i * w..(i + 1) * w], &f[i * w..(i + 1) * w]);
                if on {
                    assert_eq!(a, b, "row {i}");
                } else {
                    assert!(a.iter().all(|&x| x == sentinel), "row {i} was written");
                }
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let ok = WindowSpec { n_fast: 4, n_slow: 3, zeta_fast: 2.0, zeta_slow: 2.0, max_cols: 5, max_rows: 5 };
        assert!(WindowPlan::new(ok, SliceFields::default()).is_err());
        for bad_spec in [
            WindowSpec { n_fast: 0, ..ok },
            WindowSpec { max_rows: 0, ..ok },
            WindowSpec { zeta_fast: 0.5, ..ok },
            WindowSpec { zeta_slow: f64::NAN, ..ok },
            WindowSpec { n_slow: MAX_CZT_LEN + 1, ..ok },
        ] {
            assert!(WindowPlan::new(bad_spec, ALL).is_err(), "{bad_spec:?}");
        }
        let wp = WindowPlan::new(ok, ALL).unwrap();
        let spec = vec![C32::new(1.0, 0.0); wp.spec_len()];
        let mut s = vec![C32::new(0.0, 0.0); wp.scratch_len()];
        let mut out = SliceOut::default();
        let mut call = |d: &[C32], e: Option<&[C32]>, a: f64, rows: Range<usize>, cols: Range<usize>, s: &mut [C32]| {
            wp.execute(d, e, a, 0.0, rows, cols, None, 1.0, &mut out, s)
        };
        assert!(call(&spec[1..], Some(&spec), 0.0, 0..2, 0..2, &mut s).is_err());
        assert!(call(&spec, None, 0.0, 0..2, 0..2, &mut s).is_err());
        assert!(call(&spec, Some(&spec), f64::INFINITY, 0..2, 0..2, &mut s).is_err());
        assert!(call(&spec, Some(&spec), 0.0, 0..6, 0..2, &mut s).is_err());
        assert!(call(&spec, Some(&spec), 0.0, 0..2, 3..9, &mut s).is_err());
        let l = s.len();
        assert!(call(&spec, Some(&spec), 0.0, 0..2, 0..2, &mut s[..l - 1]).is_err());
        assert!(call(&spec, Some(&spec), 0.0, 4..9, 100..105, &mut s).is_ok());
        assert!(call(&spec, Some(&spec), 0.0, 4..4, 0..0, &mut s).is_ok());
    }
}
