//! K stage. Consumes the memory-mapped half-spectrum (`store::Fvs`) and the plan; produces the
//! [`SliceStore`]: for every used resampled slice m the (I/2+1)×J half-spectrum of the density and of
//! ∂/∂K. Each pencil along K is read once (twice for the self-paired planes when K = x), resampled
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

/// Reads the spectrum box for z-rows `rows` (sorted, unique) as runs, into one buffer of
/// [row][y][x] with full x (0..Hx) and full y; returns the buffer and the row list.
fn read_z_rows(fvs: &Fvs, rows: &[usize], buf: &mut Vec<C32>) -> Result<()> {
    let h = fvs.header();
    let hx = h.dims[0] / 2 + 1;
    let ny = h.dims[1];
    let plane = hx * ny;
    buf.resize(plane * rows.len(), ZERO);
    let mut i = 0;
    while i < rows.len() {
        let mut j = i + 1;
        while j < rows.len() && rows[j] == rows[j - 1] + 1 {
            j += 1;
        }
        fvs.read_box([0, 0, rows[i]], [hx, ny, rows[j - 1] + 1], &mut buf[i * plane..j * plane])?;
        i = j;
    }
    Ok(())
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
    let mut boxbuf: Vec<C32> = Vec::new();
    let mut mirror: Vec<C32> = Vec::new();
    let mut mirror_rows: Vec<usize> = Vec::new();
    // Band output, [row][vol][m][i].
    let mut out: Vec<C32> = Vec::new();
    let mut gather: Vec<C32> = Vec::new();
    progress.set_length(n_j as u64);
    progress.set_message("K stage");

    for j0 in (0..n_j).step_by(band) {
        interrupt::check()?;
        let j1 = (j0 + band).min(n_j);
        let nb = j1 - j0;
        match plan.k_axis {
            2 => {
                boxbuf.resize(hx * nb * nz, ZERO);
                fvs.read_box([0, j0, 0], [hx, j1, nz], &mut boxbuf)?;
            }
            1 => {
                boxbuf.resize(hx * ny * nb, ZERO);
                fvs.read_box([0, 0, j0], [hx, ny, j1], &mut boxbuf)?;
            }
            _ => {
                let rows: Vec<usize> = (j0..j1).collect();
                read_z_rows(fvs, &rows, &mut boxbuf)?;
                mirror_rows = (j0..j1).map(|q| (nz - q) % nz).collect();
                mirror_rows.sort_unstable();
                mirror_rows.dedup();
                read_z_rows(fvs, &mirror_rows, &mut mirror)?;
            }
        }
        let row_len = nvol * used * h_i;
        out.resize(row_len * nb, ZERO);
        let boxbuf = &boxbuf;
        let mirror = &mirror;
        let mirror_rows = &mirror_rows;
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
                            let direct = &boxbuf[(r * ny + i) * hx..(r * ny + i) * hx + hx];
                            let qm = (nz - j) % nz;
                            let mr = mirror_rows.binary_search(&qm).expect("mirror row was read");
                            let pm = (ny - i) % ny;
                            let mrow = &mirror[(mr * ny + pm) * hx..(mr * ny + pm) * hx + hx];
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
