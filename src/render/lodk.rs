//! K stage at a level of detail (#12, recipe `plan::lod`). Consumes the memory-mapped half-spectrum
//! and the cropped K-stage recipe; produces, band by band, the coarse slices of the slice store: for every used
//! resampled slice m the (M_I/2+1)×M_J half-spectrum Y[c_i][c_j] = X̂[stored(c_i), stored(c_j)] of the
//! density (and of ∂K), where X̂ is the K-resampled spectrum of the kept terms only. Reads only the
//! kept boxes of the file (the low end of the halved axis x, both ends of the complex axes, and for
//! K = x the Hermitian partners), gathers each pencil over the kept K bins only, resamples it
//! N_K → K′ by the unified rule restricted to the kept terms (a cropped K axis has no Nyquist term)
//! with the derivative factor 2πik/N_K, and inverse-transforms along K — the same transform as
//! `render::kpencil` on the low-passed spectrum. Next stage: the slice sources of `render::lod`.

use crate::plan::kstage::KStage;
use crate::plan::lod::{runs, Lod};
use crate::spectral::{axis_map_full, deriv_factor, pencil_transform, MapEntry};
use crate::store::Fvs;
use crate::{interrupt, Result, C32};
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

const ZERO: C32 = C32 { re: 0.0, im: 0.0 };
const ABSENT: u32 = u32::MAX;

/// A band's boxes gathered into one dense array over the band's index sets: element (x, y, z) at
/// ((zc·L_y + yc)·L_x + x), with yc, zc the positions of y, z in their sets.
struct Gathered {
    lx: usize,
    ly: usize,
    yc: Vec<u32>,
    zc: Vec<u32>,
    data: Vec<C32>,
}

impl Gathered {
    #[inline]
    fn at(&self, x: usize, y: usize, z: usize) -> C32 {
        let (yc, zc) = (self.yc[y], self.zc[z]);
        debug_assert!(yc != ABSENT && zc != ABSENT && x < self.lx, "({x}, {y}, {z}) was not read");
        self.data[((zc as usize) * self.ly + yc as usize) * self.lx + x]
    }
}

/// The cropped K stage `plan` (its level `lod`) for the coarse J rows `rows` only, in bands of
/// `band` rows: hands each band to `emit(j0, nb, out)` with `out` = `[row][vol][m − first][i]`, as
/// `render::kpencil::run_rows` (which calls this for a plan with a level), so the slice store and
/// `render::dist` take either alike.
pub fn run_rows(
    fvs: &Fvs,
    plan: &KStage,
    lod: &Lod,
    rows: std::ops::Range<usize>,
    band: usize,
    progress: &indicatif::ProgressBar,
    emit: &mut dyn FnMut(usize, usize, &[C32]) -> Result<()>,
) -> Result<()> {
    let h = fvs.header();
    let [nx, ny, nz] = h.dims;
    let hx = nx / 2 + 1;
    let n_k = plan.n_k();
    let k_pad = plan.k_pad();
    let (first, end) = (plan.first(), plan.end());
    let used = end.saturating_sub(first);
    if used == 0 || rows.is_empty() {
        return Ok(());
    }
    let (h_i, n_j, nvol) = (plan.h_i(), plan.n_j(), plan.volumes());
    let perm = plan.perm();
    let ka = perm[2];

    // The compact K pencil: the kept stored bins along K, and the rule over them.
    let kbins = lod.full_bins(ka);
    let mut kpos = vec![usize::MAX; n_k];
    for (c, &b) in kbins.iter().enumerate() {
        kpos[b] = c;
    }
    let map: Vec<MapEntry> = axis_map_full(n_k, k_pad)
        .into_iter()
        .filter(|e| lod.kept(ka, e.k))
        .map(|e| MapEntry { src: kpos[e.src], ..e })
        .collect();
    debug_assert!(map.iter().all(|e| e.src < kbins.len()));
    let dfac: Vec<C32> = map
        .iter()
        .map(|e| {
            let f = deriv_factor(e.k, n_k);
            C32::new(f.re as f32, f.im as f32)
        })
        .collect();
    let ifft: Arc<dyn Fft<f32>> = FftPlanner::new().plan_fft_inverse(k_pad);
    // Stored bins of the coarse I (halved) bins and J rows.
    let si: Vec<Option<usize>> = (0..h_i).map(|c| lod.stored_bin_half(perm[0], c)).collect();
    let sj: Vec<Option<usize>> = (0..n_j).map(|c| lod.stored_bin(perm[1], c)).collect();

    let band = band.max(1);
    let mut g = Gathered { lx: 0, ly: 0, yc: vec![ABSENT; ny], zc: vec![ABSENT; nz], data: Vec::new() };
    let mut tmp: Vec<C32> = Vec::new();
    let mut out: Vec<C32> = Vec::new();
    progress.set_length(rows.len() as u64);
    progress.set_message("K stage (level of detail)");

    for j0 in rows.clone().step_by(band) {
        interrupt::check()?;
        let j1 = (j0 + band).min(rows.end);
        let nb = j1 - j0;
        // Read the band's boxes and gather them into one dense array.
        let sets = lod.band_sets(plan.axis(), plan.h_i(), j0, j1);
        g.yc.fill(ABSENT);
        g.zc.fill(ABSENT);
        g.lx = sets[0].len();
        g.ly = sets[1].len();
        for (c, &y) in sets[1].iter().enumerate() {
            g.yc[y] = c as u32;
        }
        for (c, &z) in sets[2].iter().enumerate() {
            g.zc[z] = c as u32;
        }
        g.data.clear();
        g.data.resize(g.lx * g.ly * sets[2].len(), ZERO);
        if g.lx > 0 {
            for &(z0, z1) in &runs(&sets[2]) {
                for &(y0, y1) in &runs(&sets[1]) {
                    let (lx, ly) = (g.lx, y1 - y0);
                    tmp.resize(lx * ly * (z1 - z0), ZERO);
                    fvs.read_box([0, y0, z0], [lx, y1, z1], &mut tmp)?;
                    for z in z0..z1 {
                        let dst0 = ((g.zc[z] as usize) * g.ly + g.yc[y0] as usize) * lx;
                        let src0 = (z - z0) * ly * lx;
                        g.data[dst0..dst0 + ly * lx].copy_from_slice(&tmp[src0..src0 + ly * lx]);
                    }
                }
            }
        }
        let g = &g;
        let (kbins, si, sj) = (&kbins, &si, &sj);
        let row_len = nvol * used * h_i;
        out.resize(row_len * nb, ZERO);
        out.par_chunks_mut(row_len).enumerate().for_each_init(
            || {
                (
                    vec![ZERO; kbins.len()],
                    vec![ZERO; k_pad],
                    vec![ZERO; k_pad],
                    vec![ZERO; ifft.get_inplace_scratch_len()],
                )
            },
            |(pencil, dens, der, scratch), (r, orow)| {
                let j = j0 + r;
                for i in 0..h_i {
                    let (Some(p), Some(q)) = (si[i], sj[j]) else {
                        // a coarse bin that holds no kept term
                        for m in 0..used {
                            orow[m * h_i + i] = ZERO;
                            if nvol == 2 {
                                orow[(used + m) * h_i + i] = ZERO;
                            }
                        }
                        continue;
                    };
                    // The kept stored pencil along K for (I bin p, J row q).
                    match ka {
                        2 => {
                            for (v, &k) in pencil.iter_mut().zip(kbins) {
                                *v = g.at(p, q, k);
                            }
                        }
                        1 => {
                            for (v, &k) in pencil.iter_mut().zip(kbins) {
                                *v = g.at(p, k, q);
                            }
                        }
                        _ => {
                            // K = x, I = y: P[k] = H[k, p, q] (k ≤ N_x/2), conj H[N_x − k, −p, −q] above
                            let (pm, qm) = ((ny - p) % ny, (nz - q) % nz);
                            for (v, &k) in pencil.iter_mut().zip(kbins) {
                                *v = if k < hx { g.at(k, p, q) } else { g.at(nx - k, pm, qm).conj() };
                            }
                        }
                    }
                    pencil_transform(
                        map.as_slice(),
                        &dfac,
                        pencil,
                        dens,
                        (nvol == 2).then_some(&mut der[..]),
                        &*ifft,
                        scratch,
                    );
                    for m in first..end {
                        orow[(m - first) * h_i + i] = dens[m];
                        if nvol == 2 {
                            orow[(used + m - first) * h_i + i] = der[m];
                        }
                    }
                }
            },
        );
        emit(j0, nb, &out)?;
        progress.inc(nb as u64);
    }
    Ok(())
}
