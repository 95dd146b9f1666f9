//! The K-stage recipe: which stored pencils along the principal axis K are read, how they are
//! resampled (N_K → K′, NUMERICS §7), which resampled slices are kept, and what that costs in
//! memory, FLOPs and bytes read. Built once by [`RenderPlan`](super::RenderPlan); read by
//! `render::kpencil` (execution) and by the bytes-read prediction, so the two cannot drift.

use super::lod::runs;
use crate::budget::{bytes, Phase};
use crate::factor::StoredGeom;
use crate::store::Fvs;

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

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct KStage {
    /// World axes of I, J, K (I is the halved axis of every resampled slice).
    pub(super) perm: [usize; 3],
    /// Stored length along K and the resampled count K′ (2,3,5,7-smooth).
    pub(super) n_k: usize,
    pub(super) k_pad: usize,
    /// The resampled slices m in [first, end) kept (inside the original extent).
    pub(super) first: usize,
    pub(super) end: usize,
    /// Spectral volumes produced: density, and ∂K when gradients are needed.
    pub(super) volumes: usize,
    /// Stored sizes along I and J; I/2+1 half bins.
    pub(super) n_i: usize,
    pub(super) n_j: usize,
    pub(super) h_i: usize,
    /// J-rows per band and where the output is kept (set by the memory plan).
    pub(super) band: usize,
    pub(super) in_ram: bool,
    /// The level of detail (#12, `plan::lod`): the kept terms and their coarse grid; n_i, n_j, h_i
    /// are then the coarse sizes. None = every stored term.
    pub(super) lod: Option<super::lod::Lod>,
}

impl KStage {
    /// The resampling N_K → `k_pad` of `geom` along `perm[2]`, keeping the slices whose stored
    /// position m·N_K/K′ lies inside the original extent [b, b + K_orig − 1].
    pub(super) fn new(geom: &StoredGeom, perm: [usize; 3], k_pad: usize, gradient: bool) -> KStage {
        let k_axis = perm[2];
        let n_k = geom.dims[k_axis];
        let b_k = geom.border[k_axis] as f64;
        let last = b_k + geom.dims_orig[k_axis] as f64 - 1.0;
        let r = k_pad as f64 / n_k as f64;
        let first = ((b_k * r) - 1e-9).ceil().max(0.0) as usize;
        let end = (((last * r) + 1e-9).floor() as usize + 1).min(k_pad);
        let (n_i, n_j) = (geom.dims[perm[0]], geom.dims[perm[1]]);
        KStage {
            perm,
            n_k,
            k_pad,
            first,
            end,
            volumes: if gradient { 2 } else { 1 },
            n_i,
            n_j,
            h_i: n_i / 2 + 1,
            band: 1,
            in_ram: true,
            lod: None,
        }
    }

    /// This recipe at level of detail `lod`: the slices on the coarse I × J grid.
    pub(super) fn cropped(mut self, lod: super::lod::Lod) -> KStage {
        self.n_i = lod.coarse[self.perm[0]];
        self.n_j = lod.coarse[self.perm[1]];
        self.h_i = self.n_i / 2 + 1;
        self.lod = Some(lod);
        self
    }

    /// The identity resampling (every stored slice, density only): the spatial-kernel baselines
    /// recover the stored volume's slices from the spectrum with it.
    pub(super) fn native(geom: &StoredGeom, perm: [usize; 3]) -> KStage {
        let n_k = geom.dims[perm[2]];
        let mut k = KStage::new(geom, perm, n_k, false);
        k.first = 0;
        k.end = n_k;
        k
    }

    pub fn axis(&self) -> usize {
        self.perm[2]
    }
    pub fn perm(&self) -> [usize; 3] {
        self.perm
    }
    pub fn n_k(&self) -> usize {
        self.n_k
    }
    pub fn k_pad(&self) -> usize {
        self.k_pad
    }
    pub fn first(&self) -> usize {
        self.first
    }
    pub fn end(&self) -> usize {
        self.end
    }
    pub fn slice_count(&self) -> usize {
        self.end.saturating_sub(self.first)
    }
    /// Stored K position of resampled slice m.
    pub fn slice_k(&self, m: usize) -> f64 {
        m as f64 * self.n_k as f64 / self.k_pad as f64
    }
    pub fn volumes(&self) -> usize {
        self.volumes
    }
    pub fn n_i(&self) -> usize {
        self.n_i
    }
    pub fn n_j(&self) -> usize {
        self.n_j
    }
    pub fn h_i(&self) -> usize {
        self.h_i
    }
    pub fn band(&self) -> usize {
        self.band
    }
    pub fn in_ram(&self) -> bool {
        self.in_ram
    }
    pub fn lod(&self) -> Option<&super::lod::Lod> {
        self.lod.as_ref()
    }
    /// Complex values per slice and volume: (I/2+1)·J.
    pub fn slice_elems(&self) -> usize {
        self.h_i * self.n_j
    }
    /// Bytes of the K-stage output (all kept slices and volumes).
    pub fn store_bytes(&self) -> u64 {
        bytes(&[self.h_i as u64, self.n_j as u64, 8, self.slice_count() as u64, self.volumes as u64])
    }

    /// FLOPs: the inverse FFTs of length K′ of every pencil (5 n log₂ n each), per volume.
    pub fn flops(&self) -> f64 {
        let n = self.k_pad.max(2) as f64;
        (self.h_i * self.n_j * self.volumes) as f64 * 5.0 * n * n.log2()
    }

    /// Bytes of the half-spectrum boxes read for one band of `band` J-rows (K = x reads a mirror
    /// box too); `half` = the file's half dims.
    fn box_bytes(&self, half: [usize; 3], band: usize) -> u64 {
        let c = 8u64;
        if let Some(l) = &self.lod {
            // the gathered band, and the box read into before gathering (at most as large)
            return 2 * c * l.box_samples(self.perm(), self.h_i, self.n_j, band);
        }
        match self.axis() {
            2 => bytes(&[half[0] as u64, band as u64, half[2] as u64, c]),
            1 => bytes(&[half[0] as u64, half[1] as u64, band as u64, c]),
            // direct rows y < h_i, mirrored rows y = 0 and the h_i − 1 upper partners
            _ => bytes(&[half[0] as u64, 2 * self.h_i as u64, band as u64, c]),
        }
    }

    /// The memory of the K stage with bands of `band` rows, the slice store in RAM or not.
    pub(super) fn phase(&self, half: [usize; 3], band: usize, in_ram: bool, threads: usize) -> Phase {
        let c = 8u64;
        let mut p = Phase::new("K stage (pencils along the principal axis)");
        if in_ram {
            p.add("slice store (K-stage output in RAM)", self.store_bytes());
        }
        p.add(format!("box of {band} rows read from the file"), self.box_bytes(half, band));
        let row_out = bytes(&[self.h_i as u64, self.slice_count() as u64, c, self.volumes as u64]);
        // in RAM the pencils go straight into the store, except at a level of detail
        // (render::kpencil); a scratch file is written from a band buffer, row by row gathered
        if !in_ram || self.lod.is_some() {
            p.add("resampled pencils of the band", row_out.saturating_mul(band as u64));
        }
        if !in_ram {
            p.add("band rows gathered for the store", bytes(&[self.h_i as u64, band as u64, c]));
            p.add(
                "scratch-file blocks (each slice's partial block, aligned staging)",
                crate::render::slicestore::SliceStore::file_overhead_bytes(
                    self.volumes,
                    self.slice_count(),
                    self.slice_elems(),
                    self.h_i * band,
                ),
            );
        }
        // per thread: the pencil, the FFT scratch and a block of resampled pencils (density, ∂K)
        let block = 2 + 2 * crate::render::kpencil::PENCIL_BLOCK as u64;
        p.add("pencil FFT scratch", bytes(&[self.k_pad.max(self.n_k) as u64, c, block, threads as u64]));
        p
    }

    /// The half-spectrum boxes `[lo, hi)` the K stage reads for the band of J-rows `j0..j1`, in
    /// order; boxes of the same part are laid out one after another in that part's buffer. K = z
    /// or y: one box. K = x (the Hermitian rebuild): of the band's z-rows only y < h_i = N_y/2 + 1,
    /// and of the mirrored rows (N_z − q) mod N_z only the partners y = 0 and y ≥ [`mirror_y0`] —
    /// half the tile rows of reading every z-row whole twice (the mirrored rows are not aligned
    /// with the tiles' z extent, so a band's mirror box still shares tile rows with its
    /// neighbours': measured 1.2–1.6× the file, docs/BENCHMARKS.md).
    pub fn band_boxes(
        &self,
        half: [usize; 3],
        tile: [usize; 3],
        j0: usize,
        j1: usize,
    ) -> Vec<(BoxPart, [usize; 3], [usize; 3])> {
        let [hx, ny, nz] = half;
        if let Some(l) = &self.lod {
            return l
                .band_boxes(self.axis(), self.h_i, j0, j1)
                .into_iter()
                .map(|(lo, hi)| (BoxPart::Direct, lo, hi))
                .collect();
        }
        match self.axis() {
            2 => vec![(BoxPart::Direct, [0, j0, 0], [hx, j1, nz])],
            1 => vec![(BoxPart::Direct, [0, 0, j0], [hx, ny, j1])],
            _ => {
                let y0 = mirror_y0(ny, self.h_i, tile[1]);
                let runs = runs(&mirror_rows(nz, j0, j1));
                let mut v = vec![(BoxPart::Direct, [0, 0, j0], [hx, self.h_i, j1])];
                v.extend(runs.iter().map(|&(a, b)| (BoxPart::MirrorHigh, [0, y0, a], [hx, ny, b])));
                if y0 > 0 {
                    v.extend(runs.iter().map(|&(a, b)| (BoxPart::MirrorZero, [0, 0, a], [hx, 1, b])));
                }
                v
            }
        }
    }

    /// Bytes of stored spectrum this K stage reads from `fvs`: bands of [`band`](Self::band) rows
    /// along J, each as the boxes of [`band_boxes`](Self::band_boxes), and every box reads each
    /// tile it touches whole (the CRC covers the tile).
    pub fn predicted_bytes_read(&self, fvs: &Fvs) -> u64 {
        let h = fvs.header();
        let half = h.half_dims();
        let tile = h.tile;
        let box_bytes = |lo: [usize; 3], hi: [usize; 3]| -> u64 {
            if (0..3).any(|a| hi[a] <= lo[a]) {
                return 0;
            }
            let t0: [usize; 3] = std::array::from_fn(|a| lo[a] / tile[a]);
            let t1: [usize; 3] = std::array::from_fn(|a| (hi[a] - 1) / tile[a]);
            let mut sum = 0;
            for ty in t0[1]..=t1[1] {
                for tx in t0[0]..=t1[0] {
                    for tz in t0[2]..=t1[2] {
                        sum += fvs.tile_entry([tx, ty, tz]).map_or(0, |e| e.len);
                    }
                }
            }
            sum
        };
        if self.slice_count() == 0 {
            return 0;
        }
        let band = self.band.max(1);
        (0..self.n_j)
            .step_by(band)
            .map(|j0| {
                self.band_boxes(half, tile, j0, (j0 + band).min(self.n_j))
                    .iter()
                    .map(|(_, lo, hi)| box_bytes(*lo, *hi))
                    .sum::<u64>()
            })
            .sum()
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

/// The mirrored z-rows of a band (sorted, unique) — the row order of the mirror buffers.
pub fn mirror_rows(nz: usize, j0: usize, j1: usize) -> Vec<usize> {
    let mut m: Vec<usize> = (j0..j1).map(|q| (nz - q) % nz).collect();
    m.sort_unstable();
    m.dedup();
    m
}
