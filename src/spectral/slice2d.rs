//! The per-slice transform of the renderer: from the half-spectrum of one real 2D slice (after the
//! K stage) to real output rows of the zoomed, shifted slice and its derivatives.
//!
//! Consumes a slice spectrum stored `[s][f]` (slow axis s full, `n_slow` bins; fast axis f halved,
//! `n_fast/2+1` bins; unnormalised rustfft convention; Hermitian as a real slice's half-spectrum) and
//! optionally a second field of the same shape (the ∂K field). Produces, for a range of output rows,
//! real f32 rows of length `m_fast` of the band-limited interpolant
//! `out[r][m] = scale · N · x((m − a_f)/ζ_f, (r − a_s)/ζ_s)`, ζ = m/n per axis, a = shift in OUTPUT
//! pixels, N = n_fast·n_slow (so `scale = 1/(Nx·Ny·Nz)` gives the interpolant), and its derivatives
//! per STORED sample along fast and slow.
//!
//! Method (NUMERICS.md §3, §4): the resampling rule on both axes (half rule on fast, full rule on slow)
//! with the shift ramp and derivative factor of the signed frequency applied to the padded spectrum
//! (pad first — Nyquist split — then shift); a complex inverse along slow on only the ≤ n_fast/2+1
//! nonzero fast columns; then, for the requested rows only, the inverse along fast. Two requested
//! fields share one complex inverse along fast (`a + i·b`, NUMERICS.md §3 "two real outputs"); a
//! leftover single field uses realfft's c2r. DC and target-Nyquist bins keep only Re (the fold rule
//! relies on it, and c2r requires it). Plans are built once per view; `execute` never allocates when
//! the scratch and the output capacity suffice.

use super::{axis_map_full, axis_map_half, deriv_factor, shift_phase, MapEntry};
use crate::{Error, Result, C32, C64};
use realfft::{ComplexToReal, RealFftPlanner};
use rustfft::{Fft, FftPlanner};
use std::ops::Range;
use std::sync::Arc;

/// Largest accepted axis length (stored or output); guards allocations derived from sizes.
pub const MAX_AXIS_LEN: usize = 1 << 24;

/// Rows (and fast columns) handled together: 8 C32 = one 64-byte cache line of a column, so the
/// column-major → row gather and the fill read whole lines instead of one value per line.
const ROW_BLOCK: usize = 8;

/// Stored (`n_*`) and output (`m_*`) lengths of the two slice axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SliceSpec {
    pub n_fast: usize,
    pub n_slow: usize,
    pub m_fast: usize,
    pub m_slow: usize,
}

/// Which output fields `execute` computes: the density d, ∂d/∂fast, ∂d/∂slow (per stored sample),
/// and e (the second input field, resampled and shifted only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct SliceFields {
    pub d: bool,
    pub d_fast: bool,
    pub d_slow: bool,
    pub e: bool,
}

/// Output rows of a slice evaluation, each field `[rows.len()][stride]`, element `r·stride + (m − col0)`
/// holding output column m (for [`SlicePlan::execute`]: stride = m_fast, col0 = 0; windowed
/// evaluations keep only their columns); fields not requested are empty.
#[derive(Clone, Debug, Default)]
pub struct SliceOut {
    pub d: Vec<f32>,
    pub d_fast: Vec<f32>,
    pub d_slow: Vec<f32>,
    pub e: Vec<f32>,
    pub stride: usize,
    pub col0: usize,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Field {
    D = 0,
    DFast = 1,
    DSlow = 2,
    E = 3,
}

/// The per-view plan of the slice transform: maps, FFT plans and the scratch layout.
pub struct SlicePlan {
    spec: SliceSpec,
    fields: SliceFields,
    /// requested fields in output order; the first `n_fields` entries are valid
    order: [Field; 4],
    n_fields: usize,
    /// stored fast bins n_fast/2+1
    hf: usize,
    /// nonzero fast columns after resampling: min(n_fast/2, m_fast/2) + 1
    cf: usize,
    map_fast: Vec<MapEntry>,
    map_slow: Vec<MapEntry>,
    /// per slow entry: the first to hit its dst (assigns instead of accumulating)
    slow_first: Vec<bool>,
    /// slow output bins no entry reaches (zeroed per column; all others are assigned)
    slow_gaps: Vec<Range<usize>>,
    ifft_slow: Arc<dyn Fft<f32>>,
    ifft_fast: Option<Arc<dyn Fft<f32>>>,
    c2r_fast: Option<Arc<dyn ComplexToReal<f32>>>,
    fft_scratch: usize,
    /// cf·m_slow, one column-major padded spectrum
    col_len: usize,
    row_len: usize,
    scratch_len: usize,
    /// Optional real even factors per signed frequency (index k + n/2) along fast and slow,
    /// multiplied into every field (the deapodization of a kernel evaluation, `spectral::es`).
    axis_factors: Option<[Vec<f64>; 2]>,
}

fn bad(what: impl Into<String>) -> Error {
    Error::invalid("<slice transform>", what)
}

/// The input checks shared by the slice evaluations (zero padding and windowed): spectrum lengths,
/// the e spectrum iff requested, the mask's length against `rows`, the scratch size against `need`,
/// finite shifts. Returns the e spectrum to use (None when not requested).
pub(crate) fn check_inputs<'a>(
    want_e: bool,
    spec_len: usize,
    d: &[C32],
    e: Option<&'a [C32]>,
    mask_rows: Option<(&[bool], usize)>,
    (scratch, need): (usize, usize),
    shifts: [f64; 2],
) -> Result<Option<&'a [C32]>> {
    if d.len() != spec_len {
        return Err(bad(format!("d spectrum has {} values, expected {spec_len}", d.len())));
    }
    let e = match (want_e, e) {
        (true, Some(e)) if e.len() == spec_len => Some(e),
        (true, Some(e)) => return Err(bad(format!("e spectrum has {} values, expected {spec_len}", e.len()))),
        (true, None) => return Err(bad("field e requested but no e spectrum given")),
        (false, _) => None,
    };
    if let Some((m, r)) = mask_rows {
        if m.len() != r {
            return Err(bad(format!("row mask has {} entries for {r} rows", m.len())));
        }
    }
    if scratch < need {
        return Err(bad(format!("scratch has {scratch} values, needs {need}")));
    }
    if !shifts.iter().all(|v| v.is_finite()) {
        return Err(bad("non-finite shift"));
    }
    Ok(e)
}

/// The requested fields in output order (pairs share one complex transform), and their count.
/// Errors when none is requested.
pub(crate) fn field_order(fields: SliceFields) -> Result<([Field; 4], usize)> {
    let mut order = [Field::D; 4];
    let mut n_fields = 0;
    for (on, f) in
        [(fields.d, Field::D), (fields.d_fast, Field::DFast), (fields.d_slow, Field::DSlow), (fields.e, Field::E)]
    {
        if on {
            order[n_fields] = f;
            n_fields += 1;
        }
    }
    if n_fields == 0 {
        return Err(bad("no output field requested"));
    }
    Ok((order, n_fields))
}

impl SlicePlan {
    /// Builds the maps and FFT plans. Errors on zero or too large (> [`MAX_AXIS_LEN`]) lengths and
    /// when no field is requested.
    pub fn new(spec: SliceSpec, fields: SliceFields) -> Result<Self> {
        for (name, v) in
            [("n_fast", spec.n_fast), ("n_slow", spec.n_slow), ("m_fast", spec.m_fast), ("m_slow", spec.m_slow)]
        {
            if v == 0 || v > MAX_AXIS_LEN {
                return Err(bad(format!("{name} = {v} must be in 1..={MAX_AXIS_LEN}")));
            }
        }
        let (order, n_fields) = field_order(fields)?;
        let hf = spec.n_fast / 2 + 1;
        let cf = spec.n_fast.min(spec.m_fast) / 2 + 1;
        let map_fast = axis_map_half(spec.n_fast, spec.m_fast);
        let map_slow = axis_map_full(spec.n_slow, spec.m_slow);
        debug_assert_eq!(map_fast.len(), cf);
        let mut hit = vec![false; spec.m_slow];
        let slow_first: Vec<bool> = map_slow.iter().map(|e| !std::mem::replace(&mut hit[e.dst], true)).collect();
        let mut slow_gaps = Vec::new();
        let mut i = 0;
        while i < hit.len() {
            if hit[i] {
                i += 1;
                continue;
            }
            let j = hit[i..].iter().position(|&h| h).map_or(hit.len(), |p| i + p);
            slow_gaps.push(i..j);
            i = j;
        }
        let mut planner = FftPlanner::<f32>::new();
        let ifft_slow = planner.plan_fft_inverse(spec.m_slow);
        let mut fft_scratch = ifft_slow.get_inplace_scratch_len();
        let ifft_fast = (n_fields >= 2).then(|| planner.plan_fft_inverse(spec.m_fast));
        if let Some(p) = &ifft_fast {
            fft_scratch = fft_scratch.max(p.get_inplace_scratch_len());
        }
        let c2r_fast = (n_fields % 2 == 1).then(|| RealFftPlanner::<f32>::new().plan_fft_inverse(spec.m_fast));
        if let Some(p) = &c2r_fast {
            fft_scratch = fft_scratch.max(p.get_scratch_len());
        }
        let col_len = cf.checked_mul(spec.m_slow).ok_or_else(|| bad("slice size overflows"))?;
        let row_len = ROW_BLOCK * spec.m_fast.max(spec.m_fast / 2 + 1);
        let scratch_len = [2 * map_fast.len(), 2 * map_slow.len(), col_len, col_len, row_len, fft_scratch]
            .iter()
            .try_fold(0usize, |a, &b| a.checked_add(b))
            .ok_or_else(|| bad("slice scratch size overflows"))?;
        Ok(SlicePlan {
            spec,
            fields,
            order,
            n_fields,
            hf,
            cf,
            map_fast,
            map_slow,
            slow_first,
            slow_gaps,
            ifft_slow,
            ifft_fast,
            c2r_fast,
            fft_scratch,
            col_len,
            row_len,
            scratch_len,
            axis_factors: None,
        })
    }

    /// The same plan with a real even factor f(k) per signed frequency on each axis (`fast[k +
    /// n_fast/2]`, `slow[k + n_slow/2]`, so lengths n_fast/2·2 + 1 and n_slow/2·2 + 1) applied to
    /// every field: the output becomes the inverse transform of f_fast(k_f)·f_slow(k_s)·X. Errors on
    /// wrong lengths or non-finite values.
    pub fn with_axis_factors(mut self, fast: Vec<f64>, slow: Vec<f64>) -> Result<Self> {
        for (name, v, n) in [("fast", &fast, self.spec.n_fast), ("slow", &slow, self.spec.n_slow)] {
            if v.len() != 2 * (n / 2) + 1 {
                return Err(bad(format!("{name} factors: {} values for an axis of {n}", v.len())));
            }
            if !v.iter().all(|x| x.is_finite()) {
                return Err(bad(format!("{name} factors are not finite")));
            }
        }
        self.axis_factors = Some([fast, slow]);
        Ok(self)
    }

    pub fn spec(&self) -> SliceSpec {
        self.spec
    }

    pub fn fields(&self) -> SliceFields {
        self.fields
    }

    /// Per-thread scratch the caller allocates once (elements of C32).
    pub fn scratch_len(&self) -> usize {
        self.scratch_len
    }

    /// Length of one input spectrum: n_slow · (n_fast/2+1).
    pub fn spec_len(&self) -> usize {
        self.spec.n_slow * self.hf
    }

    /// Evaluates the band-limited interpolant of the slice at output pixel m (per axis):
    /// `out[m] = x((m − a)/ζ)`, ζ = m_len/n_len (m = 0, a = 0 is stored sample 0), a = shift in OUTPUT
    /// pixels, for the output rows (slow-axis output indices) in `rows` only. `d_spec`:
    /// `[n_slow][n_fast/2+1]`; `e_spec`: the second field of the same shape (required iff `e` is
    /// requested; resampled and shifted, no derivative). Each requested output is
    /// `[rows.len()][m_fast]` real f32 times `scale` (transforms unnormalised: `scale =
    /// 1/(n_fast·n_slow)` gives the interpolant of this slice itself); d_fast / d_slow are
    /// derivatives per STORED sample (factor 2πik/n with the stored n). Errors (never panics) on wrong buffer lengths or rows outside 0..m_slow.
    #[allow(clippy::too_many_arguments)]
    pub fn execute(
        &self,
        d_spec: &[C32],
        e_spec: Option<&[C32]>,
        shift_fast: f64,
        shift_slow: f64,
        rows: Range<usize>,
        scale: f32,
        out: &mut SliceOut,
        scratch: &mut [C32],
    ) -> Result<()> {
        self.execute_masked(d_spec, e_spec, shift_fast, shift_slow, rows, None, scale, out, scratch)
    }

    /// As [`execute`](Self::execute), but computes only the rows r of `rows` with
    /// `mask[r − rows.start]` true (`mask.len() == rows.len()`); the other output rows keep whatever
    /// the output vectors held (zeros where they grew). Every computed row is bit-identical to the
    /// same row of an unmasked call.
    #[allow(clippy::too_many_arguments)]
    pub fn execute_masked(
        &self,
        d_spec: &[C32],
        e_spec: Option<&[C32]>,
        shift_fast: f64,
        shift_slow: f64,
        rows: Range<usize>,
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
        )?;
        if rows.start > rows.end || rows.end > sp.m_slow {
            return Err(bad(format!("rows {rows:?} outside 0..{}", sp.m_slow)));
        }
        let n_rows = rows.len();
        // n_rows ≤ m_slow ≤ MAX_AXIS_LEN, so this cannot overflow on 64-bit, but stay checked
        let out_len = n_rows.checked_mul(sp.m_fast).ok_or_else(|| bad("output size overflows"))?;
        out.stride = sp.m_fast;
        out.col0 = 0;
        let SliceOut { d, d_fast, d_slow, e, .. } = out;
        let mut outs: [&mut Vec<f32>; 4] = [d, d_fast, d_slow, e];
        let wanted = [self.fields.d, self.fields.d_fast, self.fields.d_slow, self.fields.e];
        for (o, &w) in outs.iter_mut().zip(&wanted) {
            // every unmasked element is written below: keep old contents instead of zeroing
            if w {
                o.resize(out_len, 0.0);
            } else {
                o.clear();
            }
        }

        // scratch layout
        let nfm = self.map_fast.len();
        let nsm = self.map_slow.len();
        let (ff, rest) = scratch.split_at_mut(2 * nfm);
        let (fs, rest) = rest.split_at_mut(2 * nsm);
        let (ta, rest) = rest.split_at_mut(self.col_len);
        let (tb, rest) = rest.split_at_mut(self.col_len);
        let (row, rest) = rest.split_at_mut(self.row_len);
        let fft_scratch = &mut rest[..self.fft_scratch];

        // per-entry factors: [plain | with derivative], weight included (f64 → f32 once)
        let c32 = |z: C64| C32::new(z.re as f32, z.im as f32);
        let axis = |a: usize, k: i64, n: usize| -> f64 {
            self.axis_factors.as_ref().map_or(1.0, |f| f[a][(k + (n / 2) as i64) as usize])
        };
        for (j, en) in self.map_fast.iter().enumerate() {
            let p = shift_phase(shift_fast, en.k, sp.m_fast) * (en.w as f64 * axis(0, en.k, sp.n_fast));
            ff[j] = c32(p);
            ff[nfm + j] = c32(p * deriv_factor(en.k, sp.n_fast));
        }
        for (j, en) in self.map_slow.iter().enumerate() {
            let p = shift_phase(shift_slow, en.k, sp.m_slow) * (en.w as f64 * axis(1, en.k, sp.n_slow));
            fs[j] = c32(p);
            fs[nsm + j] = c32(p * deriv_factor(en.k, sp.n_slow));
        }
        let (ff0, ff1) = ff.split_at(nfm);
        let (fs0, fs1) = fs.split_at(nsm);
        let factors = |f: Field| -> (&[C32], &[C32]) {
            match f {
                Field::D | Field::E => (ff0, fs0),
                Field::DFast => (ff1, fs0),
                Field::DSlow => (ff0, fs1),
            }
        };
        let source = |f: Field| {
            if f == Field::E {
                e_spec.unwrap_or(d_spec)
            } else {
                d_spec
            }
        };

        let order = &self.order[..self.n_fields];
        for group in order.chunks(2) {
            let fa = group[0];
            let (ffa, fsa) = factors(fa);
            self.fill_columns(source(fa), ffa, fsa, ta);
            self.ifft_slow.process_with_scratch(ta, fft_scratch);
            if let Some(&fb) = group.get(1) {
                let (ffb, fsb) = factors(fb);
                self.fill_columns(source(fb), ffb, fsb, tb);
                self.ifft_slow.process_with_scratch(tb, fft_scratch);
                let (lo, hi) = outs.split_at_mut(fb as usize);
                let oa = &mut lo[fa as usize][..];
                let ob = &mut hi[0][..];
                self.rows_packed(ta, tb, rows.clone(), mask, scale, oa, ob, row, fft_scratch);
            } else {
                let oa = &mut outs[fa as usize][..];
                self.rows_single(ta, rows.clone(), mask, scale, oa, row, fft_scratch)?;
            }
        }
        Ok(())
    }

    /// The resampled, shifted (and differentiated) spectrum in column-major layout
    /// `t[c·m_slow + s]`, c < cf the nonzero fast columns. Blocks of ROW_BLOCK fast columns: one
    /// source cache line per slow entry, few write streams.
    fn fill_columns(&self, src: &[C32], ff: &[C32], fs: &[C32], t: &mut [C32]) {
        let ms = self.spec.m_slow;
        let hf = self.hf;
        // map_fast is the identity on 0..cf (src = dst = k), see axis_map_half
        for c0 in (0..self.cf).step_by(ROW_BLOCK) {
            let c1 = (c0 + ROW_BLOCK).min(self.cf);
            let block = &mut t[c0 * ms..c1 * ms];
            for col in block.chunks_exact_mut(ms) {
                for g in &self.slow_gaps {
                    col[g.clone()].fill(C32::new(0.0, 0.0));
                }
            }
            let fa = &ff[c0..c1];
            for ((es, &b), &first) in self.map_slow.iter().zip(fs).zip(&self.slow_first) {
                let srow = &src[es.src * hf + c0..es.src * hf + c1];
                for (i, (&a, &v)) in fa.iter().zip(srow).enumerate() {
                    let x = (a * b) * v;
                    let dst = &mut block[i * ms + es.dst];
                    *dst = if first { x } else { *dst + x };
                }
            }
        }
    }

    /// Two fields per complex inverse along fast: z = A + iB over the full fast axis, Re → a, Im → b.
    #[allow(clippy::too_many_arguments)]
    fn rows_packed(
        &self,
        ta: &[C32],
        tb: &[C32],
        rows: Range<usize>,
        mask: Option<&[bool]>,
        scale: f32,
        oa: &mut [f32],
        ob: &mut [f32],
        zbuf: &mut [C32],
        fft_scratch: &mut [C32],
    ) {
        let (mf, ms, cf) = (self.spec.m_fast, self.spec.m_slow, self.cf);
        let plan = self.ifft_fast.as_ref().expect("packed path planned when ≥ 2 fields");
        let r_base = rows.start;
        let mut sel = [0usize; ROW_BLOCK];
        let mut r = rows.start;
        while r < rows.end {
            // the next ≤ ROW_BLOCK wanted rows
            let mut nb = 0;
            while r < rows.end && nb < ROW_BLOCK {
                if mask.map_or(true, |m| m[r - r_base]) {
                    sel[nb] = r;
                    nb += 1;
                }
                r += 1;
            }
            if nb == 0 {
                continue;
            }
            let sel = &sel[..nb];
            let z = &mut zbuf[..nb * mf];
            // only the gap between the positive and the mirrored negative columns needs zeros
            for zr in z.chunks_exact_mut(mf) {
                let hi = (mf + 1).saturating_sub(cf).max(cf);
                zr[cf.min(mf)..hi.min(mf)].fill(C32::new(0.0, 0.0));
            }
            for c in 0..cf {
                let ca = &ta[c * ms..(c + 1) * ms];
                let cb = &tb[c * ms..(c + 1) * ms];
                if c == 0 || 2 * c == mf {
                    // DC and target Nyquist: only Re is meaningful (fold rule; c2r semantics)
                    for (i, &rr) in sel.iter().enumerate() {
                        z[i * mf + c] = C32::new(ca[rr].re, cb[rr].re);
                    }
                } else {
                    for (i, &rr) in sel.iter().enumerate() {
                        let (a, b) = (ca[rr], cb[rr]);
                        z[i * mf + c] = C32::new(a.re - b.im, a.im + b.re);
                        z[i * mf + mf - c] = C32::new(a.re + b.im, b.re - a.im);
                    }
                }
            }
            plan.process_with_scratch(z, fft_scratch);
            for (i, &rr) in sel.iter().enumerate() {
                let o0 = (rr - r_base) * mf;
                let (ra, rb) = (&mut oa[o0..o0 + mf], &mut ob[o0..o0 + mf]);
                for ((x, y), v) in ra.iter_mut().zip(rb.iter_mut()).zip(&z[i * mf..(i + 1) * mf]) {
                    *x = v.re * scale;
                    *y = v.im * scale;
                }
            }
        }
    }

    /// One field per c2r along fast.
    #[allow(clippy::too_many_arguments)]
    fn rows_single(
        &self,
        t: &[C32],
        rows: Range<usize>,
        mask: Option<&[bool]>,
        scale: f32,
        o: &mut [f32],
        hbuf: &mut [C32],
        fft_scratch: &mut [C32],
    ) -> Result<()> {
        let (mf, ms, cf) = (self.spec.m_fast, self.spec.m_slow, self.cf);
        let mh = mf / 2 + 1;
        let plan = self.c2r_fast.as_ref().expect("c2r planned for an odd number of fields");
        let r_base = rows.start;
        let mut sel = [0usize; ROW_BLOCK];
        let mut r = rows.start;
        while r < rows.end {
            let mut nb = 0;
            while r < rows.end && nb < ROW_BLOCK {
                if mask.map_or(true, |m| m[r - r_base]) {
                    sel[nb] = r;
                    nb += 1;
                }
                r += 1;
            }
            if nb == 0 {
                continue;
            }
            let sel = &sel[..nb];
            let h = &mut hbuf[..nb * mh];
            for hr in h.chunks_exact_mut(mh) {
                hr[cf..].fill(C32::new(0.0, 0.0));
            }
            for c in 0..cf {
                let col = &t[c * ms..(c + 1) * ms];
                for (i, &rr) in sel.iter().enumerate() {
                    h[i * mh + c] = col[rr];
                }
            }
            for (hr, &rr) in h.chunks_exact_mut(mh).zip(sel) {
                // c2r requires these exactly real (it is also the "keep Re" of the fold rule)
                hr[0].im = 0.0;
                if mf % 2 == 0 {
                    hr[mh - 1].im = 0.0;
                }
                let o0 = (rr - r_base) * mf;
                let orow = &mut o[o0..o0 + mf];
                plan.process_with_scratch(hr, orow, fft_scratch).map_err(|e| bad(format!("c2r failed: {e}")))?;
                for v in orow.iter_mut() {
                    *v *= scale;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::naive;
    use rand::{Rng, SeedableRng};

    const SIZES: [usize; 9] = [1, 2, 3, 4, 5, 7, 8, 16, 41];

    fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
        rand_chacha::ChaCha8Rng::seed_from_u64(seed)
    }

    /// Random real slice [s][f] → (full f64 spectrum (f fastest), half C32 spectrum [s][f/2+1]).
    fn random_slice(nf: usize, ns: usize, seed: u64) -> (Vec<C64>, Vec<C32>) {
        let mut r = rng(seed);
        let x: Vec<f64> = (0..nf * ns).map(|_| r.gen_range(-1.0..1.0)).collect();
        let full = naive::rdft2(&x, [nf, ns]);
        let hf = nf / 2 + 1;
        let mut half = Vec::with_capacity(ns * hf);
        for s in 0..ns {
            for f in 0..hf {
                let v = full[f + nf * s];
                half.push(C32::new(v.re as f32, v.im as f32));
            }
        }
        (full, half)
    }

    /// out[r][m] = Σ_{s,f} ws[r][s]·wf[m][f]·X[s][f], X full (f fastest).
    fn separable(full: &[C64], nf: usize, ns: usize, wf: &[Vec<C64>], ws: &[Vec<C64>]) -> Vec<C64> {
        let mut out = Vec::with_capacity(ws.len() * wf.len());
        for wr in ws {
            let tmp: Vec<C64> = (0..nf).map(|f| (0..ns).map(|s| wr[s] * full[f + nf * s]).sum()).collect();
            for wm in wf {
                out.push(wm.iter().zip(&tmp).map(|(a, b)| a * b).sum());
            }
        }
        out
    }

    /// Exact truth for m ≥ n: weights of the symmetric interpolant at t = (m − a)·n/M.
    fn interp_w(n: usize, m_len: usize, a: f64, deriv: bool, idx: impl Iterator<Item = usize>) -> Vec<Vec<C64>> {
        idx.map(|m| naive::interp_weights(n, (m as f64 - a) * n as f64 / m_len as f64, deriv)).collect()
    }

    /// The full-spectrum rule (any m): weights of idft_M(R_{N→M}[shift·deriv]) per output index, ×1/N.
    fn rule_w(n: usize, m_len: usize, a: f64, deriv: bool, idx: impl Iterator<Item = usize>) -> Vec<Vec<C64>> {
        let map = crate::spectral::axis_map_full(n, m_len);
        idx.map(|m| {
            let mut w = vec![C64::new(0.0, 0.0); n];
            for e in &map {
                let mut f = shift_phase(a, e.k, m_len) * e.w as f64;
                if deriv {
                    f *= deriv_factor(e.k, n);
                }
                let ph = ((e.dst * m) % m_len) as f64 / m_len as f64;
                w[e.src] += f * C64::from_polar(1.0, 2.0 * std::f64::consts::PI * ph) / n as f64;
            }
            w
        })
        .collect()
    }

    fn max_abs(v: &[f64]) -> f64 {
        v.iter().fold(0.0, |a, &b| a.max(b.abs()))
    }

    /// Compares every requested field with both references (rule always; interpolant when m ≥ n).
    #[allow(clippy::too_many_arguments)]
    fn check_case(
        nf: usize,
        ns: usize,
        mf: usize,
        ms: usize,
        af: f64,
        a_s: f64,
        rows: Range<usize>,
        fields: SliceFields,
        seed: u64,
    ) -> f64 {
        let mut worst = 0f64;
        let (full_d, half_d) = random_slice(nf, ns, seed);
        let (full_e, half_e) = random_slice(nf, ns, seed ^ 0x5eed);
        let plan = SlicePlan::new(SliceSpec { n_fast: nf, n_slow: ns, m_fast: mf, m_slow: ms }, fields).unwrap();
        // dirty scratch and dirty outputs: nothing may rely on zeroed buffers
        let mut scratch = vec![C32::new(f32::NAN, 1e30); plan.scratch_len()];
        let mut out = SliceOut {
            d: vec![7.0; 3],
            d_fast: vec![f32::NAN; 100],
            d_slow: vec![],
            e: vec![1.0],
            ..Default::default()
        };
        let scale = 1.0 / (nf * ns) as f32;
        plan.execute(&half_d, Some(&half_e), af, a_s, rows.clone(), scale, &mut out, &mut scratch).unwrap();
        let data_max = 1.0f64;
        #[allow(clippy::type_complexity)]
        let cases: [(bool, &Vec<f32>, &[C64], bool, bool); 4] = [
            (fields.d, &out.d, &full_d, false, false),
            (fields.d_fast, &out.d_fast, &full_d, true, false),
            (fields.d_slow, &out.d_slow, &full_d, false, true),
            (fields.e, &out.e, &full_e, false, false),
        ];
        for (fi, (on, got, full, dfa, dsl)) in cases.into_iter().enumerate() {
            if !on {
                assert!(got.is_empty());
                continue;
            }
            assert_eq!(got.len(), rows.len() * mf);
            let mut refs =
                vec![separable(full, nf, ns, &rule_w(nf, mf, af, dfa, 0..mf), &rule_w(ns, ms, a_s, dsl, rows.clone()))];
            if mf >= nf && ms >= ns {
                refs.push(separable(
                    full,
                    nf,
                    ns,
                    &interp_w(nf, mf, af, dfa, 0..mf),
                    &interp_w(ns, ms, a_s, dsl, rows.clone()),
                ));
            }
            for rf in refs {
                let re: Vec<f64> = rf.iter().map(|z| z.re).collect();
                let im_max = rf.iter().fold(0.0f64, |a, z| a.max(z.im.abs()));
                let denom = max_abs(&re).max(data_max);
                assert!(im_max < 1e-9 * denom, "reference not real");
                let err = got.iter().zip(&re).fold(0.0f64, |a, (&g, &r)| a.max((g as f64 - r).abs())) / denom;
                worst = worst.max(err);
                assert!(
                    err < 1e-5,
                    "field {fi} nf={nf} ns={ns} mf={mf} ms={ms} a=({af},{a_s}) rows={rows:?}: err {err:.2e}"
                );
            }
        }
        worst
    }

    fn m_choices(n: usize) -> Vec<usize> {
        let mut v = vec![n, n + 1, 2 * n + 1, 3 * n];
        if n > 1 {
            v.push(n - 1);
            v.push((n / 2).max(1));
        }
        v
    }

    #[test]
    fn matches_interpolant_and_rule_on_many_sizes() {
        let field_sets = [
            SliceFields { d: true, d_fast: true, d_slow: true, e: true },
            SliceFields { d: true, d_fast: false, d_slow: false, e: false },
            SliceFields { d: false, d_fast: true, d_slow: true, e: true },
            SliceFields { d: true, d_fast: false, d_slow: false, e: true },
            SliceFields { d: false, d_fast: false, d_slow: true, e: false },
        ];
        let shifts = [0.0, 0.37, -0.81, 1.0, 2.6, -3.45];
        let mut r = rng(42);
        let mut case = 0u64;
        let mut worst = 0f64;
        for &nf in &SIZES {
            for &ns in &SIZES {
                let (cf, cs) = (m_choices(nf), m_choices(ns));
                for j in 0..4 {
                    let mf = cf[r.gen_range(0..cf.len())];
                    let ms = cs[(j + r.gen_range(0..cs.len())) % cs.len()];
                    let af = shifts[r.gen_range(0..shifts.len())];
                    let a_s = shifts[r.gen_range(0..shifts.len())];
                    let lo = r.gen_range(0..ms);
                    let hi = r.gen_range(lo..=ms);
                    let rows = if j == 0 { 0..ms } else { lo..hi };
                    let fields = field_sets[(case % field_sets.len() as u64) as usize];
                    worst = worst.max(check_case(nf, ns, mf, ms, af, a_s, rows, fields, case));
                    case += 1;
                }
            }
        }
        println!("slice zoom+shift vs naive DFT sums, {case} cases (sizes 1–41): worst relative error {worst:.2e}");
    }

    #[test]
    fn exhaustive_small_sizes_all_fields() {
        let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
        let mut seed = 1000;
        for nf in 1..=6 {
            for ns in 1..=6 {
                for mf in [1, 2, 3, 4, 5, 7, 8, 12] {
                    for ms in [1, 2, 3, 6, 9] {
                        check_case(nf, ns, mf, ms, 0.3, -1.7, 0..ms, all, seed);
                        seed += 1;
                    }
                }
            }
        }
    }

    #[test]
    fn known_values() {
        // N = 2, x = [1, 0] along fast, shifted by half a stored sample at M = N: [½, ½] (NUMERICS §4)
        let plan = SlicePlan::new(
            SliceSpec { n_fast: 2, n_slow: 1, m_fast: 2, m_slow: 1 },
            SliceFields { d: true, ..Default::default() },
        )
        .unwrap();
        let spec = [C32::new(1.0, 0.0), C32::new(1.0, 0.0)]; // DFT of [1, 0]
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        let mut out = SliceOut::default();
        plan.execute(&spec, None, 0.5, 0.0, 0..1, 0.5, &mut out, &mut s).unwrap();
        assert!((out.d[0] - 0.5).abs() < 1e-7 && (out.d[1] - 0.5).abs() < 1e-7, "{:?}", out.d);
        // (−1)^n along slow (N = 6) shifted by ¼ sample: amplitude cos(π/4)
        let ns = 6;
        let plan = SlicePlan::new(
            SliceSpec { n_fast: 1, n_slow: ns, m_fast: 1, m_slow: ns },
            SliceFields { d: true, d_slow: true, ..Default::default() },
        )
        .unwrap();
        let mut spec = vec![C32::new(0.0, 0.0); ns];
        spec[ns / 2] = C32::new(ns as f32, 0.0);
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        plan.execute(&spec, None, 0.0, 0.25, 0..ns, 1.0 / ns as f32, &mut out, &mut s).unwrap();
        for (i, &v) in out.d.iter().enumerate() {
            let want = if i % 2 == 0 { 1.0 } else { -1.0 } * std::f32::consts::FRAC_1_SQRT_2;
            assert!((v - want).abs() < 1e-6, "{i}: {v}");
        }
        // on the stored grid the Nyquist derivative at integer positions is 0·cos + (−π sin(π(n − ¼)))
        for (i, &v) in out.d_slow.iter().enumerate() {
            let t = i as f64 - 0.25;
            let want = -std::f64::consts::PI * (std::f64::consts::PI * t).sin();
            assert!((v as f64 - want).abs() < 1e-5, "{i}: {v} vs {want}");
        }
    }

    #[test]
    fn e_passes_like_d() {
        // e = 2·d in the spectrum ⇒ e output = 2·d output, whatever zoom/shift/pairing
        for (nf, ns, mf, ms) in [(5, 4, 11, 9), (8, 7, 8, 14), (6, 6, 4, 3), (1, 3, 2, 7)] {
            let (_, half) = random_slice(nf, ns, 5);
            let e: Vec<C32> = half.iter().map(|v| v * 2.0).collect();
            for fields in [
                SliceFields { d: true, e: true, ..Default::default() },
                SliceFields { d: true, d_fast: true, d_slow: false, e: true },
            ] {
                let plan =
                    SlicePlan::new(SliceSpec { n_fast: nf, n_slow: ns, m_fast: mf, m_slow: ms }, fields).unwrap();
                let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
                let mut out = SliceOut::default();
                plan.execute(&half, Some(&e), 0.7, -1.3, 0..ms, 0.1, &mut out, &mut s).unwrap();
                let m = out.d.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
                for (a, b) in out.d.iter().zip(&out.e) {
                    assert!((2.0 * a - b).abs() <= 1e-5 * m.max(1e-3), "{a} {b}");
                }
            }
        }
    }

    #[test]
    fn reuse_and_row_subsets_agree_with_full() {
        let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
        let (nf, ns, mf, ms) = (7, 8, 20, 17);
        let (_, half) = random_slice(nf, ns, 9);
        let plan = SlicePlan::new(SliceSpec { n_fast: nf, n_slow: ns, m_fast: mf, m_slow: ms }, all).unwrap();
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        let mut full = SliceOut::default();
        plan.execute(&half, Some(&half), 0.2, 0.9, 0..ms, 1.0, &mut full, &mut s).unwrap();
        let mut part = SliceOut::default();
        for rows in [3..9, 0..1, 16..17, 5..5] {
            plan.execute(&half, Some(&half), 0.2, 0.9, rows.clone(), 1.0, &mut part, &mut s).unwrap();
            assert_eq!(part.d.len(), rows.len() * mf);
            let range = rows.start * mf..rows.end * mf;
            // identical arithmetic per row: bitwise equal
            assert_eq!(part.d[..], full.d[range.clone()]);
            assert_eq!(part.d_fast[..], full.d_fast[range.clone()]);
            assert_eq!(part.d_slow[..], full.d_slow[range.clone()]);
            assert_eq!(part.e[..], full.e[range]);
        }
    }

    /// Masked rows are skipped, the others bitwise equal to the unmasked call, for packed and c2r paths.
    #[test]
    fn masked_rows_equal_unmasked() {
        let (nf, ns, mf, ms) = (9, 8, 21, 19);
        let (_, half) = random_slice(nf, ns, 11);
        for fields in [
            SliceFields { d: true, d_fast: true, d_slow: true, e: true },
            SliceFields { d: true, d_fast: true, d_slow: true, e: false },
            SliceFields { d: true, ..Default::default() },
        ] {
            let plan = SlicePlan::new(SliceSpec { n_fast: nf, n_slow: ns, m_fast: mf, m_slow: ms }, fields).unwrap();
            let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
            let mut full = SliceOut::default();
            plan.execute(&half, Some(&half), 0.4, -0.6, 2..ms, 1.0, &mut full, &mut s).unwrap();
            let n = ms - 2;
            let mask: Vec<bool> = (0..n).map(|r| r % 3 != 1 && r != 12).collect();
            let sentinel = 12345.0f32;
            let mut part = SliceOut {
                d: vec![sentinel; n * mf],
                d_fast: vec![sentinel; n * mf],
                d_slow: vec![sentinel; n * mf],
                e: vec![sentinel; n * mf],
                ..Default::default()
            };
            plan.execute_masked(&half, Some(&half), 0.4, -0.6, 2..ms, Some(&mask), 1.0, &mut part, &mut s).unwrap();
            for (got, want) in
                [(&part.d, &full.d), (&part.d_fast, &full.d_fast), (&part.d_slow, &full.d_slow), (&part.e, &full.e)]
            {
                assert_eq!(got.len(), want.len());
                if want.is_empty() {
                    continue;
                }
                for (r, &on) in mask.iter().enumerate() {
                    let (g, w) = (&got[r * mf..(r + 1) * mf], &want[r * mf..(r + 1) * mf]);
                    if on {
                        assert_eq!(g, w, "row {r}");
                    } else {
                        assert!(g.iter().all(|&v| v == sentinel), "row {r} was computed");
                    }
                }
            }
            assert!(plan
                .execute_masked(&half, Some(&half), 0.0, 0.0, 2..ms, Some(&mask[1..]), 1.0, &mut part, &mut s)
                .is_err());
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let f = SliceFields { d: true, e: true, ..Default::default() };
        let sp = SliceSpec { n_fast: 4, n_slow: 3, m_fast: 8, m_slow: 6 };
        assert!(SlicePlan::new(SliceSpec { n_fast: 0, ..sp }, f).is_err());
        assert!(SlicePlan::new(SliceSpec { m_slow: 0, ..sp }, f).is_err());
        assert!(SlicePlan::new(SliceSpec { m_fast: MAX_AXIS_LEN + 1, ..sp }, f).is_err());
        assert!(SlicePlan::new(sp, SliceFields::default()).is_err());
        let plan = SlicePlan::new(sp, f).unwrap();
        let spec = vec![C32::new(0.0, 0.0); plan.spec_len()];
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        let mut out = SliceOut::default();
        assert!(plan.execute(&spec[1..], Some(&spec), 0.0, 0.0, 0..6, 1.0, &mut out, &mut s).is_err());
        assert!(plan.execute(&spec, None, 0.0, 0.0, 0..6, 1.0, &mut out, &mut s).is_err());
        assert!(plan.execute(&spec, Some(&spec[1..]), 0.0, 0.0, 0..6, 1.0, &mut out, &mut s).is_err());
        assert!(plan.execute(&spec, Some(&spec), 0.0, 0.0, 0..7, 1.0, &mut out, &mut s).is_err());
        #[allow(clippy::reversed_empty_ranges)]
        let backwards = 4..2;
        assert!(plan.execute(&spec, Some(&spec), 0.0, 0.0, backwards, 1.0, &mut out, &mut s).is_err());
        assert!(plan.execute(&spec, Some(&spec), f64::NAN, 0.0, 0..6, 1.0, &mut out, &mut s).is_err());
        let l = s.len();
        assert!(plan.execute(&spec, Some(&spec), 0.0, 0.0, 0..6, 1.0, &mut out, &mut s[..l - 1]).is_err());
        assert!(plan.execute(&spec, Some(&spec), 0.0, 0.0, 0..6, 1.0, &mut out, &mut s).is_ok());
    }
}
