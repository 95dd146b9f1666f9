//! K stage. Consumes the memory-mapped half-spectrum (`store::Fvs`) and the plan; produces the
//! [`SliceStore`]: for every used resampled slice m the (I/2+1)×J half-spectrum of the density and of
//! ∂/∂K. Each pencil along K is read once (K = x: the half of y it needs, direct and mirrored), resampled
//! N_K → K′ by the unified rule (Nyquist split) with the derivative factor 2πik/N_K for ∂K, and
//! inverse-transformed along K. Next stage: `render::slice` via the slice sources.
//!
//! When K is the file's halved axis x, the full K-pencil is rebuilt from Hermitian symmetry
//! (NUMERICS §3 case B): P[k] = H[k, p, q] for k ≤ N_x/2, conj H[N_x − k, −p, −q] above, for
//! p = 0..N_y/2 (y becomes the halved axis I of the slices).

use crate::plan::kstage::{mirror_rows, mirror_y0, BoxPart, KStage};
use crate::render::slicestore::SliceStore;
use crate::spectral::{axis_map_full, deriv_factor, pencil_transform, MapEntry};
use crate::store::Fvs;
use crate::{interrupt, Result, C32};
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

const ZERO: C32 = C32 { re: 0.0, im: 0.0 };

/// Pencils transformed one after another before their values are stored (neighbouring I bins);
/// the K-stage plan counts their buffers (`plan::kstage`).
pub const PENCIL_BLOCK: usize = 8;

/// Makes `v` hold `n` values whose contents do not matter (every one is overwritten): a larger
/// buffer comes zeroed from the allocator (fresh pages, no pass over them here: the threads that
/// fill it touch its pages first), a smaller one is cut.
fn sized(v: &mut Vec<C32>, n: usize) {
    if n > v.capacity() {
        *v = Vec::new();
        *v = bytemuck::allocation::zeroed_vec(n);
    } else {
        v.resize(n, ZERO);
    }
}

/// Runs the K stage recipe `plan` into a new slice store.
pub fn run(
    fvs: &Fvs,
    plan: &KStage,
    scratch: &std::path::Path,
    progress: &indicatif::ProgressBar,
) -> Result<SliceStore> {
    let (first, end) = (plan.first(), plan.end());
    let used = end.saturating_sub(first);
    if used == 0 {
        // No resampled slice lies inside the volume: nothing to stream, an empty picture.
        return SliceStore::new(plan.volumes(), plan.slice_elems(), first, 0, true, scratch);
    }
    let (h_i, nvol) = (plan.h_i(), plan.volumes());
    let mut store = SliceStore::new(nvol, h_i * plan.n_j(), first, used, plan.in_ram(), scratch)?;
    if plan.in_ram() && plan.lod().is_none() {
        // in RAM, the pencils go straight into the store (no band buffer: plan::kstage)
        transform_rows(fvs, plan, 0..plan.n_j(), plan.band(), progress, Dest::Store(&mut store))?;
        return Ok(store);
    }
    let mut gather: Vec<C32> = Vec::new();
    let row_len = nvol * used * h_i;
    run_rows(fvs, plan, 0..plan.n_j(), plan.band(), progress, &mut |j0, nb, out| {
        // Scatter the band's rows into the slice store: rows j0..j0+nb of each slice are contiguous there.
        if let Some(regions) = store.ram_regions_mut() {
            // in RAM (a level of detail): every slice's rows at once, in parallel (each region
            // is written by one task)
            regions.for_each(|(vol, m, dst)| {
                for r in 0..nb {
                    let src = r * row_len + (vol * used + m - first) * h_i;
                    dst[(j0 + r) * h_i..(j0 + r + 1) * h_i].copy_from_slice(&out[src..src + h_i]);
                }
            });
            return Ok(());
        }
        gather.resize(nb * h_i, ZERO);
        for vol in 0..nvol {
            for m in first..end {
                for r in 0..nb {
                    let src = r * row_len + (vol * used + m - first) * h_i;
                    gather[r * h_i..(r + 1) * h_i].copy_from_slice(&out[src..src + h_i]);
                }
                store.write(vol, m, j0 * h_i, &gather)?;
            }
        }
        Ok(())
    })?;
    store.seal()?;
    Ok(store)
}

/// The K stage for the J rows `rows` only, in bands of `band` rows: hands each band to
/// `emit(j0, nb, out)` with `out` = `[row][vol][m − first][i]` (rows j0..j0+nb, every kept slice,
/// (I/2+1) values each). Reads only the pencils of those rows. Each pencil is transformed alone, so
/// a row's values do not depend on the band it was computed in (used by `render::dist`, where each
/// rank computes its share of the rows).
pub fn run_rows(
    fvs: &Fvs,
    plan: &KStage,
    rows: std::ops::Range<usize>,
    band: usize,
    progress: &indicatif::ProgressBar,
    emit: &mut dyn FnMut(usize, usize, &[C32]) -> Result<()>,
) -> Result<()> {
    if let Some(lod) = plan.lod() {
        // a level of detail reads and transforms only the kept terms (render::lodk)
        return crate::render::lodk::run_rows(fvs, plan, lod, rows, band, progress, emit);
    }
    transform_rows(fvs, plan, rows, band, progress, Dest::Emit(emit))
}

/// Where the K stage's resampled pencils go.
enum Dest<'d> {
    /// Each band's rows to a callback ([`run_rows`]).
    Emit(&'d mut dyn FnMut(usize, usize, &[C32]) -> Result<()>),
    /// In place into an in-RAM store.
    Store(&'d mut SliceStore),
}

/// Where one J row's values of a slice and volume go: a band buffer's row or the store itself.
trait RowOut {
    /// Values of I bins `i0..i0 + n` of this row in slice m, volume vol.
    fn at(&mut self, vol: usize, m: usize, i0: usize, n: usize) -> &mut [C32];
}

impl RowOut for crate::render::slicestore::RowWriter<'_> {
    #[inline]
    fn at(&mut self, vol: usize, m: usize, i0: usize, n: usize) -> &mut [C32] {
        crate::render::slicestore::RowWriter::at(self, vol, m, i0, n)
    }
}

/// One row of a band buffer `[vol][m − first][i]`.
struct BandRow<'a> {
    row: &'a mut [C32],
    first: usize,
    used: usize,
    h_i: usize,
}

impl RowOut for BandRow<'_> {
    #[inline]
    fn at(&mut self, vol: usize, m: usize, i0: usize, n: usize) -> &mut [C32] {
        let at = (vol * self.used + m - self.first) * self.h_i + i0;
        &mut self.row[at..at + n]
    }
}

/// What every row of a band shares: the plan's sizes, the band's boxes read from the file, the
/// resampling map and the inverse FFT.
struct Band<'a> {
    plan: &'a KStage,
    dims: [usize; 3],
    j0: usize,
    nb: usize,
    bufs: &'a [Vec<C32>; 3],
    mrows: &'a [usize],
    my0: usize,
    map: &'a [MapEntry],
    dfac: &'a [C32],
    ifft: &'a dyn Fft<f32>,
}

/// A thread's buffers: the pencil, a block of resampled pencils (density, ∂K) and the FFT scratch.
type PencilBufs = (Vec<C32>, Vec<C32>, Vec<C32>, Vec<C32>);

impl Band<'_> {
    fn buffers(&self) -> PencilBufs {
        let k_pad = self.plan.k_pad();
        (
            vec![ZERO; self.plan.n_k()],
            vec![ZERO; PENCIL_BLOCK * k_pad],
            vec![ZERO; PENCIL_BLOCK * k_pad],
            vec![ZERO; self.ifft.get_inplace_scratch_len()],
        )
    }

    /// Resamples the pencils of band row r into `out`.
    fn row(&self, (pencil, dens, der, scratch): &mut PencilBufs, r: usize, out: &mut impl RowOut) {
        let [nx, ny, nz] = self.dims;
        let hx = nx / 2 + 1;
        let (plan, nb) = (self.plan, self.nb);
        let (h_i, k_pad, nvol) = (plan.h_i(), plan.k_pad(), plan.volumes());
        let [boxbuf, mhigh, mzero] = self.bufs;
        let j = self.j0 + r;
        // PENCIL_BLOCK neighbouring I bins at a time: each pencil is transformed alone, and
        // the block's values of one slice are stored side by side (one cache line instead
        // of one per pencil: the row's slices lie h_i values apart)
        for i0 in (0..h_i).step_by(PENCIL_BLOCK) {
            let nblk = PENCIL_BLOCK.min(h_i - i0);
            for b in 0..nblk {
                let i = i0 + b;
                // Gather the stored pencil along K for (I bin i, J row j).
                match plan.axis() {
                    2 => {
                        for (k, p) in pencil.iter_mut().enumerate() {
                            *p = boxbuf[(k * nb + r) * hx + i];
                        }
                    }
                    1 => {
                        for (k, p) in pencil.iter_mut().enumerate() {
                            *p = boxbuf[(r * ny + k) * hx + i];
                        }
                    }
                    _ => {
                        let direct = &boxbuf[(r * h_i + i) * hx..(r * h_i + i) * hx + hx];
                        let qm = (nz - j) % nz;
                        let mr = self.mrows.binary_search(&qm).expect("mirror row was read");
                        let pm = (ny - i) % ny;
                        let mrow = if pm >= self.my0 {
                            let s = mr * (ny - self.my0) + (pm - self.my0);
                            &mhigh[s * hx..(s + 1) * hx]
                        } else {
                            &mzero[mr * hx..(mr + 1) * hx]
                        };
                        for (k, p) in pencil.iter_mut().enumerate() {
                            *p = if k < hx { direct[k] } else { mrow[nx - k].conj() };
                        }
                    }
                }
                let dens = &mut dens[b * k_pad..(b + 1) * k_pad];
                let der = (nvol == 2).then(|| &mut der[b * k_pad..(b + 1) * k_pad]);
                pencil_transform(self.map, self.dfac, pencil, dens, der, self.ifft, scratch);
            }
            for m in plan.first()..plan.end() {
                for (b, o) in out.at(0, m, i0, nblk).iter_mut().enumerate() {
                    *o = dens[b * k_pad + m];
                }
                if nvol == 2 {
                    for (b, o) in out.at(1, m, i0, nblk).iter_mut().enumerate() {
                        *o = der[b * k_pad + m];
                    }
                }
            }
        }
    }
}

/// The K stage for the J rows `rows`, in bands of `band` rows, into `dest`.
fn transform_rows(
    fvs: &Fvs,
    plan: &KStage,
    rows: std::ops::Range<usize>,
    band: usize,
    progress: &indicatif::ProgressBar,
    mut dest: Dest<'_>,
) -> Result<()> {
    let h = fvs.header();
    let (ny, nz) = (h.dims[1], h.dims[2]);
    let n_k = plan.n_k();
    let k_pad = plan.k_pad();
    let (first, end) = (plan.first(), plan.end());
    let used = end.saturating_sub(first);
    if used == 0 || rows.is_empty() {
        return Ok(());
    }
    let h_i = plan.h_i();
    let nvol = plan.volumes();

    let map: Vec<MapEntry> = axis_map_full(n_k, k_pad);
    let dfac: Vec<C32> = map
        .iter()
        .map(|e| {
            let f = deriv_factor(e.k, n_k);
            C32::new(f.re as f32, f.im as f32)
        })
        .collect();
    let ifft: Arc<dyn Fft<f32>> = FftPlanner::new().plan_fft_inverse(k_pad);
    let band = band.max(1);
    let half = h.half_dims();
    // [Direct, MirrorHigh, MirrorZero] buffers
    let mut bufs: [Vec<C32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut mrows: Vec<usize> = Vec::new();
    // Band output, [row][vol][m][i] (when the rows go to a callback).
    let mut out: Vec<C32> = Vec::new();
    progress.set_length(rows.len() as u64);
    progress.set_message("K stage");

    for j0 in rows.clone().step_by(band) {
        interrupt::check()?;
        let j1 = (j0 + band).min(rows.end);
        let nb = j1 - j0;
        let boxes = plan.band_boxes(half, h.tile, j0, j1);
        let part_len = |p: BoxPart| -> usize {
            boxes.iter().filter(|b| b.0 == p).map(|(_, lo, hi)| (0..3).map(|a| hi[a] - lo[a]).product::<usize>()).sum()
        };
        for (pi, p) in [BoxPart::Direct, BoxPart::MirrorHigh, BoxPart::MirrorZero].into_iter().enumerate() {
            let buf = &mut bufs[pi];
            sized(buf, part_len(p));
            let mut at = 0;
            for (_, lo, hi) in boxes.iter().filter(|b| b.0 == p) {
                let n: usize = (0..3).map(|a| hi[a] - lo[a]).product();
                fvs.read_box(*lo, *hi, &mut buf[at..at + n])?;
                at += n;
            }
        }
        if plan.axis() == 0 {
            mrows = mirror_rows(nz, j0, j1);
        }
        let b = Band {
            plan,
            dims: h.dims,
            j0,
            nb,
            bufs: &bufs,
            mrows: &mrows,
            my0: mirror_y0(ny, h_i, h.tile[1]),
            map: &map,
            dfac: &dfac,
            ifft: &*ifft,
        };
        match &mut dest {
            Dest::Store(store) => {
                let writers = store
                    .ram_rows(j0, j1, h_i)
                    .ok_or_else(|| crate::Error::usage("K stage: the slice store is not in RAM"))?;
                writers
                    .into_par_iter()
                    .enumerate()
                    .for_each_init(|| b.buffers(), |bufs, (r, mut w)| b.row(bufs, r, &mut w));
            }
            Dest::Emit(emit) => {
                let row_len = nvol * used * h_i;
                sized(&mut out, row_len * nb);
                out.par_chunks_mut(row_len).enumerate().for_each_init(
                    || b.buffers(),
                    |bufs, (r, row)| b.row(bufs, r, &mut BandRow { row, first, used, h_i }),
                );
                emit(j0, nb, &out)?;
            }
        }
        progress.inc(nb as u64);
    }
    Ok(())
}
