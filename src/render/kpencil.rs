//! K stage. Consumes the memory-mapped half-spectrum (`store::Fvs`) and the plan; produces the
//! [`SliceStore`]: for every used resampled slice m the (I/2+1)×J half-spectrum of the density and of
//! ∂/∂K. Each pencil along K is read once (K = x: the half of y it needs, direct and mirrored), resampled
//! N_K → K′ by the unified rule (Nyquist split) with the derivative factor 2πik/N_K for ∂K, and
//! inverse-transformed along K. Next stage: `render::slice` via the slice sources.
//!
//! When K is the file's halved axis x, the full K-pencil is rebuilt from Hermitian symmetry
//! (NUMERICS §3 case B): P[k] = H[k, p, q] for k ≤ N_x/2, conj H[N_x − k, −p, −q] above, for
//! p = 0..N_y/2 (y becomes the halved axis I of the slices).

use crate::plan::RenderPlan;
use crate::render::slicestore::SliceStore;
use crate::spectral::{axis_map_full, deriv_factor, MapEntry};
use crate::store::Fvs;
use crate::{interrupt, Result, C32};
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

const ZERO: C32 = C32 { re: 0.0, im: 0.0 };

/// Which buffer of the K stage a box read goes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoxPart {
    /// The band's own rows (all three K cases).
    Direct,
    /// K = x only: the mirrored z-rows at y = N_y − (h_i − 1) .. N_y (the partners of y = 1..h_i).
    MirrorHigh,
    /// K = x only: the mirrored z-rows at y = 0.
    MirrorZero,
}

/// The half-spectrum boxes `[lo, hi)` the K stage reads for the band of J-rows `j0..j1`, in order;
/// boxes of the same part are laid out one after another in that part's buffer. K = z or y: one
/// box. K = x (the Hermitian rebuild): of the band's z-rows only y < h_i = N_y/2 + 1, and of the
/// mirrored rows (N_z − q) mod N_z only the partners y = 0 and y ≥ [`mirror_y0`] — half the tile
/// rows of reading every z-row whole twice (the mirrored rows are not aligned with the tiles' z
/// extent, so a band's mirror box still shares tile rows with its neighbours': measured 1.2–1.6× the
/// file, docs/BENCHMARKS.md).
pub fn band_boxes(
    plan: &RenderPlan,
    half: [usize; 3],
    tile: [usize; 3],
    j0: usize,
    j1: usize,
) -> Vec<(BoxPart, [usize; 3], [usize; 3])> {
    let [hx, ny, nz] = half;
    match plan.k_axis {
        2 => vec![(BoxPart::Direct, [0, j0, 0], [hx, j1, nz])],
        1 => vec![(BoxPart::Direct, [0, 0, j0], [hx, ny, j1])],
        _ => {
            let y0 = mirror_y0(ny, plan.h_i, tile[1]);
            let runs = runs(&mirror_rows(nz, j0, j1));
            let mut v = vec![(BoxPart::Direct, [0, 0, j0], [hx, plan.h_i, j1])];
            v.extend(runs.iter().map(|&(a, b)| (BoxPart::MirrorHigh, [0, y0, a], [hx, ny, b])));
            if y0 > 0 {
                v.extend(runs.iter().map(|&(a, b)| (BoxPart::MirrorZero, [0, 0, a], [hx, 1, b])));
            }
            v
        }
    }
}

/// First y of the K = x mirror box: the partners N_y − i of i = 1..h_i start at N_y − h_i + 1; when
/// that lies in the first tile row anyway, the box starts at 0 and also holds y = 0 (a separate
/// y = 0 box would read that tile row twice).
pub fn mirror_y0(ny: usize, h_i: usize, tile_y: usize) -> usize {
    let y0 = ny + 1 - h_i;
    if y0 / tile_y.max(1) == 0 {
        0
    } else {
        y0
    }
}

/// Maximal runs [a, b) of consecutive values in a sorted list.
fn runs(v: &[usize]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i + 1;
        while j < v.len() && v[j] == v[j - 1] + 1 {
            j += 1;
        }
        out.push((v[i], v[j - 1] + 1));
        i = j;
    }
    out
}

/// The mirrored z-rows of a band (sorted, unique) — the row order of the mirror buffers.
fn mirror_rows(nz: usize, j0: usize, j1: usize) -> Vec<usize> {
    let mut m: Vec<usize> = (j0..j1).map(|q| (nz - q) % nz).collect();
    m.sort_unstable();
    m.dedup();
    m
}

/// One K pencil: the resampling rule `map` (N_K → K′) into `dens` and, when `der` is given, with the
/// derivative factors `dfac` into `der`, each followed by the inverse FFT of length K′ (`ifft`).
pub fn pencil_transform(
    map: &[MapEntry],
    dfac: &[C32],
    pencil: &[C32],
    dens: &mut [C32],
    der: Option<&mut [C32]>,
    ifft: &dyn Fft<f32>,
    scratch: &mut [C32],
) {
    dens.fill(ZERO);
    for e in map {
        dens[e.dst] += pencil[e.src] * e.w;
    }
    if let Some(der) = der {
        der.fill(ZERO);
        for (e, f) in map.iter().zip(dfac) {
            der[e.dst] += pencil[e.src] * *f * e.w;
        }
        ifft.process_with_scratch(der, scratch);
    }
    ifft.process_with_scratch(dens, scratch);
}

/// Runs the K stage into a new slice store.
pub fn run(
    fvs: &Fvs,
    plan: &RenderPlan,
    scratch: &std::path::Path,
    progress: &indicatif::ProgressBar,
) -> Result<SliceStore> {
    let h = fvs.header();
    let (nx, ny, nz) = (h.dims[0], h.dims[1], h.dims[2]);
    let hx = nx / 2 + 1;
    let n_k = plan.n_k;
    let k_pad = plan.k_pad;
    let (first, end) = (plan.slice_first, plan.slice_end);
    let used = end - first;
    if used == 0 {
        // No resampled slice lies inside the volume: nothing to stream, an empty picture.
        return SliceStore::new(plan.k_volumes(), plan.h_i * plan.n_j, first, 0, true, scratch);
    }
    let h_i = plan.h_i;
    let n_j = plan.n_j;
    let nvol = plan.k_volumes();
    let mut store = SliceStore::new(nvol, h_i * n_j, first, used, plan.memory.slices_in_ram, scratch)?;

    let map: Vec<MapEntry> = axis_map_full(n_k, k_pad);
    let dfac: Vec<C32> = map
        .iter()
        .map(|e| {
            let f = deriv_factor(e.k, n_k);
            C32::new(f.re as f32, f.im as f32)
        })
        .collect();
    let ifft: Arc<dyn Fft<f32>> = FftPlanner::new().plan_fft_inverse(k_pad);
    let band = plan.memory.k_band.max(1);
    let half = h.half_dims();
    // [Direct, MirrorHigh, MirrorZero] buffers
    let mut bufs: [Vec<C32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut mrows: Vec<usize> = Vec::new();
    // Band output, [row][vol][m][i].
    let mut out: Vec<C32> = Vec::new();
    let mut gather: Vec<C32> = Vec::new();
    progress.set_length(n_j as u64);
    progress.set_message("K stage");

    for j0 in (0..n_j).step_by(band) {
        interrupt::check()?;
        let j1 = (j0 + band).min(n_j);
        let nb = j1 - j0;
        let boxes = band_boxes(plan, half, h.tile, j0, j1);
        let part_len = |p: BoxPart| -> usize {
            boxes.iter().filter(|b| b.0 == p).map(|(_, lo, hi)| (0..3).map(|a| hi[a] - lo[a]).product::<usize>()).sum()
        };
        for (pi, p) in [BoxPart::Direct, BoxPart::MirrorHigh, BoxPart::MirrorZero].into_iter().enumerate() {
            let buf = &mut bufs[pi];
            buf.resize(part_len(p), ZERO);
            let mut at = 0;
            for (_, lo, hi) in boxes.iter().filter(|b| b.0 == p) {
                let n: usize = (0..3).map(|a| hi[a] - lo[a]).product();
                fvs.read_box(*lo, *hi, &mut buf[at..at + n])?;
                at += n;
            }
        }
        if plan.k_axis == 0 {
            mrows = mirror_rows(nz, j0, j1);
        }
        let [boxbuf, mhigh, mzero] = &bufs;
        let my0 = mirror_y0(ny, h_i, h.tile[1]);
        let mrows = &mrows;
        let row_len = nvol * used * h_i;
        out.resize(row_len * nb, ZERO);
        out.par_chunks_mut(row_len).enumerate().for_each_init(
            || (vec![ZERO; n_k], vec![ZERO; k_pad], vec![ZERO; k_pad], vec![ZERO; ifft.get_inplace_scratch_len()]),
            |(pencil, dens, der, scratch), (r, orow)| {
                let j = j0 + r;
                for i in 0..h_i {
                    // Gather the stored pencil along K for (I bin i, J row j).
                    match plan.k_axis {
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
                            let mr = mrows.binary_search(&qm).expect("mirror row was read");
                            let pm = (ny - i) % ny;
                            let mrow = if pm >= my0 {
                                let s = mr * (ny - my0) + (pm - my0);
                                &mhigh[s * hx..(s + 1) * hx]
                            } else {
                                &mzero[mr * hx..(mr + 1) * hx]
                            };
                            for (k, p) in pencil.iter_mut().enumerate() {
                                *p = if k < hx { direct[k] } else { mrow[nx - k].conj() };
                            }
                        }
                    }
                    pencil_transform(&map, &dfac, pencil, dens, (nvol == 2).then_some(&mut der[..]), &*ifft, scratch);
                    for m in first..end {
                        orow[(m - first) * h_i + i] = dens[m];
                        if nvol == 2 {
                            orow[(used + m - first) * h_i + i] = der[m];
                        }
                    }
                }
            },
        );
        // Scatter the band's rows into the slice store: rows j0..j1 of each slice are contiguous there.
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
        progress.inc(nb as u64);
    }
    Ok(store)
}
