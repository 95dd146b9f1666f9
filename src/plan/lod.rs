//! Spectral level of detail (`--lod`, #12): when the picture's pixels are coarser than the voxels,
//! the renderer keeps only the low-frequency box of the stored half-spectrum that the picture can
//! show. Cropping the spectrum is the ideal low-pass filter, so the render at a level is exactly
//! the render of the low-passed volume. This module is the recipe (pure, no I/O): which terms a
//! level keeps, the coarse grid they live on, the stored boxes the K stage reads. Execution:
//! `render::lodk` (K stage) and `render::lod` (slice sources).
//!
//! **Definition.** Level L (factor F = 2^L) has the isotropic cutoff ν_c = 1/(2·F·s_min) cycles per
//! world unit (the Nyquist of a grid F times coarser than the finest spacing s_min). On stored axis a
//! (length N_a, spacing s_a) the signed frequency k has ν = k/(N_a·s_a); the level keeps the terms
//! with |k| < N_a·s_a·ν_c strictly, i.e. |k| ≤ k_a = ⌈N_a·s_a/(2F·s_min)⌉ − 1, on all three axes
//! (the low-passed volume is the symmetric trigonometric interpolant, NUMERICS §0, with the other
//! terms removed). The kept terms live on a coarse periodic grid of M_a = next_smooth(2k_a + 1)
//! samples over the same period (N_a stored samples): coarse sample c sits at stored position
//! c·N_a/M_a, and its spectrum is Y[k mod M_a] = X[k] for the kept k. Since M_a ≥ 2k_a + 1 no two
//! kept terms share a coarse bin and an even M_a's Nyquist bin M_a/2 > k_a stays zero, so there is
//! no Nyquist case at all (neither split nor fold) on a cropped axis. An axis whose M_a would not be
//! smaller than N_a keeps every term (its own Nyquist handled as at full resolution) and its grid.
//! Values stay on the stored scale (1/(N_x N_y N_z), no rescaling), positions stay in stored units
//! everywhere (slice positions, rays, the original extent); only the slice sources map a stored
//! coordinate t to the coarse t·M/N and a derivative per coarse sample back to per stored sample.
//!
//! **Step.** `--step` is measured in coarse voxels: a level's samples along a ray lie F·step·s_min
//! apart. Opacity is per unit length in the volume at every level (the true step enters the
//! opacity correction), so an overview looks like the full-resolution picture, blurred.
//!
//! **Auto.** `auto` picks the largest L with F ≤ 1/zoom (zoom = pixels per finest voxel), so the
//! cutoff is never below the picture's own Nyquist; level 0 (everything) at zoom ≥ 1, for a
//! perspective camera (its pixel footprint changes with depth), for spatial resamplers and for
//! exact functions (`--analytic`).

use crate::factor::StoredGeom;
use crate::spectral::next_smooth;
use crate::{Error, Result};

/// Largest level accepted (F = 4096).
pub const MAX_LEVEL: u32 = 12;

/// `--lod auto|full|L`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LodChoice {
    Auto,
    Level(u32),
}

impl LodChoice {
    /// `auto`, `full` (= 0) or a level 0..=[`MAX_LEVEL`].
    pub fn parse(s: &str) -> std::result::Result<LodChoice, String> {
        match s.trim() {
            "auto" => Ok(LodChoice::Auto),
            "full" => Ok(LodChoice::Level(0)),
            t => match t.parse::<u32>() {
                Ok(l) if l <= MAX_LEVEL => Ok(LodChoice::Level(l)),
                _ => Err(format!("expected auto, full or a level 0..={MAX_LEVEL} (factor 2^level), got {t:?}")),
            },
        }
    }

    /// The level `auto` gives at `zoom` pixels per finest voxel (orthographic).
    pub fn auto_level(zoom: f64) -> u32 {
        if !(zoom > 0.0 && zoom < 1.0) {
            return 0;
        }
        // the largest L with 2^L ≤ 1/zoom (a hair of tolerance: zoom 0.25 is level 2)
        let l = (1.0 / zoom).log2() + 1e-9;
        (l.floor() as u32).min(MAX_LEVEL)
    }
}

/// A level's recipe: the kept terms per stored (world) axis and their coarse grids.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Lod {
    pub level: u32,
    /// F = 2^level.
    pub factor: f64,
    /// ν_c, cycles per world unit.
    pub cutoff: f64,
    /// Per world axis: the highest kept |k| (stored signed frequency), or None: the axis keeps
    /// every term.
    pub kmax: [Option<usize>; 3],
    /// Per world axis: the coarse grid length M_a (N_a where nothing is cropped).
    pub coarse: [usize; 3],
    /// The stored lengths N_a.
    pub dims: [usize; 3],
}

impl Lod {
    /// Level `level` of `geom`; None when it crops nothing (level 0, or every axis keeps its
    /// whole spectrum).
    pub fn new(level: u32, geom: &StoredGeom) -> Option<Lod> {
        if level == 0 {
            return None;
        }
        let factor = (1u64 << level.min(MAX_LEVEL)) as f64;
        let s_min = geom.spacing.iter().cloned().fold(f64::INFINITY, f64::min);
        let cutoff = 1.0 / (2.0 * factor * s_min);
        let mut kmax = [None; 3];
        let mut coarse = geom.dims;
        for a in 0..3 {
            let n = geom.dims[a];
            // |k| < N·s·ν_c strictly
            let bound = n as f64 * geom.spacing[a] * cutoff;
            let k = ((bound - 1e-9).ceil().max(1.0) as usize) - 1;
            let m = next_smooth(2 * k + 1);
            if m < n {
                kmax[a] = Some(k);
                coarse[a] = m;
            }
        }
        if kmax.iter().all(|k| k.is_none()) {
            return None;
        }
        Some(Lod { level, factor, cutoff, kmax, coarse, dims: geom.dims })
    }

    /// The level of `choice` for these options (None: full resolution).
    pub(super) fn resolve(
        choice: LodChoice,
        geom: &StoredGeom,
        cam: &crate::view::Camera,
        opts: &super::RenderOptions,
    ) -> Result<Option<Lod>> {
        let fourier = opts.resampler == super::Resampler::Fourier;
        let level = match choice {
            LodChoice::Auto if fourier && cam.eye.is_none() => LodChoice::auto_level(cam.zoom),
            LodChoice::Auto => 0,
            LodChoice::Level(l) => l,
        };
        if level == 0 {
            return Ok(None);
        }
        if !fourier {
            return Err(Error::usage(format!(
                "--lod {level} crops the spectrum: it needs --resample fourier (not {})",
                opts.resampler.name()
            )));
        }
        if opts.slice_eval == super::SliceEval::ChirpZ {
            return Err(Error::usage(format!(
                "--lod {level} evaluates slices by zero padding: drop --slice-eval chirp-z"
            )));
        }
        Ok(Lod::new(level, geom))
    }

    /// Whether signed stored frequency `k` of world axis `a` is kept.
    #[inline]
    pub fn kept(&self, a: usize, k: i64) -> bool {
        self.kmax[a].map_or(true, |m| k.unsigned_abs() as usize <= m)
    }

    /// M_a / N_a: a stored coordinate t of world axis a is the coarse coordinate t·M/N.
    pub fn ratio(&self, a: usize) -> f64 {
        self.coarse[a] as f64 / self.dims[a] as f64
    }

    /// The stored bin of coarse bin `c` of the full (complex) world axis `a`, None for a coarse bin
    /// that holds no kept term (zero).
    #[inline]
    pub fn stored_bin(&self, a: usize, c: usize) -> Option<usize> {
        let (n, m) = (self.dims[a], self.coarse[a]);
        match self.kmax[a] {
            None => Some(c),
            Some(k) if c <= k => Some(c),
            Some(k) if c + k >= m => Some(n - (m - c)),
            Some(_) => None,
        }
    }

    /// The stored bin of coarse bin `c` (0..=M/2) of world axis `a` used as a halved axis.
    #[inline]
    pub fn stored_bin_half(&self, a: usize, c: usize) -> Option<usize> {
        match self.kmax[a] {
            Some(k) if c > k => None,
            _ => Some(c),
        }
    }

    /// The kept stored bins of the full world axis `a`, ascending: the K stage's compact pencil.
    pub fn full_bins(&self, a: usize) -> Vec<usize> {
        let n = self.dims[a];
        match self.kmax[a] {
            None => (0..n).collect(),
            Some(k) => (0..=k).chain(n - k..n).collect(),
        }
    }

    /// Bins 0..len of the file's halved axis x that are kept (`hx` = N_x/2 + 1).
    pub fn half_len(&self, hx: usize) -> usize {
        self.kmax[0].map_or(hx, |k| (k + 1).min(hx))
    }

    /// The stored index sets per world axis (ascending, unique) the K stage reads for the coarse
    /// J rows `j0..j1` of a K stage along world axis `k_axis` with `h_i` half-spectrum I bins: the
    /// kept x bins, the stored rows of the band (K = x: with the Hermitian partners of the I bins
    /// and of the band's rows) and the kept bins along K. (It takes numbers, not the K-stage
    /// recipe, so that the recipe can hold a level without a cycle.)
    pub fn band_sets(&self, k_axis: usize, h_i: usize, j0: usize, j1: usize) -> [Vec<usize>; 3] {
        let [nx, ny, nz] = self.dims;
        let hx = nx / 2 + 1;
        let x: Vec<usize> = (0..self.half_len(hx)).collect();
        let rows = |a: usize| -> Vec<usize> { (j0..j1).filter_map(|j| self.stored_bin(a, j)).collect() };
        let mut s = match k_axis {
            2 => [x, rows(1), self.full_bins(2)],
            1 => [x, self.full_bins(1), rows(2)],
            _ => {
                let mut y: Vec<usize> = (0..h_i).filter_map(|p| self.stored_bin_half(1, p)).collect();
                let my: Vec<usize> = y.iter().map(|&p| (ny - p) % ny).collect();
                y.extend(my);
                let mut z = rows(2);
                let mz: Vec<usize> = z.iter().map(|&q| (nz - q) % nz).collect();
                z.extend(mz);
                [x, y, z]
            }
        };
        for v in &mut s {
            v.sort_unstable();
            v.dedup();
        }
        s
    }

    /// The boxes `[lo, hi)` of the half-spectrum the K stage reads for coarse J rows `j0..j1`: the
    /// product of the runs of [`band_sets`](Self::band_sets), in the order it reads them (z runs
    /// outer, y runs inner).
    pub fn band_boxes(&self, k_axis: usize, h_i: usize, j0: usize, j1: usize) -> Vec<([usize; 3], [usize; 3])> {
        let s = self.band_sets(k_axis, h_i, j0, j1);
        let mut v = Vec::new();
        if s.iter().any(|a| a.is_empty()) {
            return v;
        }
        let xr = s[0].len();
        for &(z0, z1) in &runs(&s[2]) {
            for &(y0, y1) in &runs(&s[1]) {
                v.push(([0, y0, z0], [xr, y1, z1]));
            }
        }
        v
    }

    /// Samples of the gathered box of a band of at most `band` coarse J rows (an upper bound
    /// over all bands: the dense array the K stage gathers the band into); `perm` = the K stage's
    /// (I, J, K) world axes, `n_j` its J rows.
    pub fn box_samples(&self, perm: [usize; 3], h_i: usize, n_j: usize, band: usize) -> u64 {
        let (k_axis, j_axis) = (perm[2], perm[1]);
        let b = band.min(n_j);
        let s = self.band_sets(k_axis, h_i, 0, n_j);
        // J is the one axis a band restricts (K = x: the band's rows and their partners)
        let mut n = [s[0].len() as u64, s[1].len() as u64, s[2].len() as u64];
        let per = if k_axis == 0 { 2 * b } else { b } as u64;
        n[j_axis] = n[j_axis].min(per);
        n.iter().product()
    }

    /// Stored slices along K an overview sample's value reaches (the low-pass blurs over about
    /// N_K/M_K stored slices; three lobes each side), for the empty-space skip.
    pub fn k_reach(&self, k_axis: usize) -> usize {
        match self.kmax[k_axis] {
            None => 0,
            Some(_) => (3.0 * self.dims[k_axis] as f64 / self.coarse[k_axis] as f64).ceil() as usize,
        }
    }

    /// One line for `--print-plan`.
    pub fn describe(&self) -> String {
        let ax = ["x", "y", "z"];
        let parts: Vec<String> = (0..3)
            .map(|a| match self.kmax[a] {
                Some(k) => format!("{} |k| ≤ {k}: {} → {}", ax[a], self.dims[a], self.coarse[a]),
                None => format!("{} all {}", ax[a], self.dims[a]),
            })
            .collect();
        format!(
            "level of detail: {} (factor {}, cutoff {:.6} cycles per unit); kept terms and grids: {}",
            self.level,
            self.factor,
            self.cutoff,
            parts.join(", ")
        )
    }
}

/// Maximal runs [a, b) of consecutive values in a sorted list.
pub fn runs(v: &[usize]) -> Vec<(usize, usize)> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::naive;
    use crate::C64;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::PI;

    fn geom(dims: [usize; 3], spacing: [f64; 3]) -> StoredGeom {
        StoredGeom { dims_orig: dims, border: [0; 3], dims, spacing }
    }

    /// The low-passed interpolant of a full spectrum `x` (length n) at stored position t: the
    /// symmetric interpolant's terms |k| ≤ kmax (all terms, Nyquist split, when kmax is None).
    fn lowpass(x: &[C64], kmax: Option<usize>, t: f64) -> C64 {
        let n = x.len();
        let mut s = C64::new(0.0, 0.0);
        for (b, &v) in x.iter().enumerate() {
            let k = crate::spectral::signed_freq(b, n);
            let terms: Vec<(i64, f64)> = if 2 * b == n { vec![(k, 0.5), (-k, 0.5)] } else { vec![(k, 1.0)] };
            for (k, w) in terms {
                if kmax.map_or(true, |m| k.unsigned_abs() as usize <= m) {
                    s += v * w * C64::from_polar(1.0, 2.0 * PI * k as f64 * t / n as f64);
                }
            }
        }
        s / n as f64
    }

    /// The crop of one axis against a naive DFT: a random real signal's spectrum, moved to the coarse
    /// grid by `stored_bin` (full axis) and by `stored_bin_half` (halved axis, inverted with c2r
    /// semantics), inverted on the coarse grid, equals the low-passed interpolant at the coarse
    /// positions c·N/M (and its derivative per stored sample = M/N × per coarse sample) — on
    /// sizes 1, 2, odd, even and prime at every level that crops them.
    #[test]
    fn crop_equals_the_lowpassed_interpolant() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let mut cropped = 0;
        let (mut worst_v, mut worst_d) = (0f64, 0f64);
        for n in [1usize, 2, 3, 4, 5, 6, 7, 8, 9, 13, 16, 17, 41, 42, 64, 97, 100] {
            let xr: Vec<f64> = (0..n).map(|_| r.gen_range(-1.0..1.0)).collect();
            let x = naive::dft(&xr.iter().map(|&v| C64::new(v, 0.0)).collect::<Vec<_>>());
            for level in 1..=6 {
                for s in [1.0, 2.0, 3.5] {
                    // axis 0 (spacing s) against axis 1 at the finest spacing 1
                    let g = geom([n, 5, 5], [s, 1.0, 1.0]);
                    let Some(l) = Lod::new(level, &g) else { continue };
                    let m = l.coarse[0];
                    assert!(m <= n);
                    if l.kmax[0].is_none() {
                        assert_eq!(m, n);
                        continue;
                    }
                    cropped += 1;
                    let k = l.kmax[0].unwrap();
                    assert!(2 * k < n && 2 * k < m, "n {n} level {level}: k {k}, m {m}");
                    // strict cutoff: k/(N s) < ν_c ≤ (k+1)/(N s)
                    assert!(
                        (k as f64) / (n as f64 * s) < l.cutoff && l.cutoff <= (k + 1) as f64 / (n as f64 * s) + 1e-12
                    );
                    // full axis
                    let y: Vec<C64> = (0..m).map(|c| l.stored_bin(0, c).map_or(C64::new(0.0, 0.0), |b| x[b])).collect();
                    let yi = naive::idft(&y);
                    // half axis (c2r semantics: Re, doubled off DC; no coarse Nyquist term can be kept)
                    let h: Vec<C64> =
                        (0..=m / 2).map(|c| l.stored_bin_half(0, c).map_or(C64::new(0.0, 0.0), |b| x[b])).collect();
                    if m % 2 == 0 {
                        assert_eq!(h[m / 2], C64::new(0.0, 0.0), "coarse Nyquist stays empty");
                    }
                    for c in 0..m {
                        let t = c as f64 * n as f64 / m as f64;
                        let want = lowpass(&x, Some(k), t);
                        assert!(want.im.abs() < 1e-12, "the low-pass of a real signal is real");
                        // the coarse inverse is unnormalised on M; values stay on the stored scale 1/N
                        let got = yi[c] / n as f64;
                        let e = (got - want).norm();
                        worst_v = worst_v.max(e);
                        assert!(e < 1e-12, "n {n} level {level} s {s} c {c}: {got} vs {want}");
                        let mut half = h[0].re;
                        for (b, v) in h.iter().enumerate().skip(1) {
                            half += 2.0 * (v * C64::from_polar(1.0, 2.0 * PI * (b * c) as f64 / m as f64)).re;
                        }
                        let e = (half / n as f64 - want.re).abs();
                        worst_v = worst_v.max(e);
                        assert!(e < 1e-12, "half axis n {n} level {level} c {c}");
                    }
                    // derivative: the coarse derivative factor 2πik/M per coarse sample × M/N is the
                    // stored derivative 2πik/N of the low-passed interpolant
                    let t = 0.37 * n as f64;
                    let mut dg = C64::new(0.0, 0.0);
                    for (c, &v) in y.iter().enumerate() {
                        let kk = crate::spectral::signed_freq(c, m) as f64;
                        dg += v
                            * C64::new(0.0, 2.0 * PI * kk / m as f64)
                            * C64::from_polar(1.0, 2.0 * PI * kk * (t * m as f64 / n as f64) / m as f64);
                    }
                    let dg = dg / n as f64 * l.ratio(0);
                    let mut dw = C64::new(0.0, 0.0);
                    for (b, &v) in x.iter().enumerate() {
                        let kk = crate::spectral::signed_freq(b, n);
                        if kk.unsigned_abs() as usize <= k {
                            dw += v
                                * C64::new(0.0, 2.0 * PI * kk as f64 / n as f64)
                                * C64::from_polar(1.0, 2.0 * PI * kk as f64 * t / n as f64);
                        }
                    }
                    let e = (dg - dw / n as f64).norm();
                    worst_d = worst_d.max(e);
                    assert!(e < 1e-11, "derivative n {n} level {level}");
                }
            }
        }
        println!(
            "crop vs low-passed interpolant (naive DFT), {cropped} cropped cases: worst value error {worst_v:.2e}, \
             worst derivative error {worst_d:.2e}"
        );
        assert!(cropped > 40, "{cropped} cropped cases");
    }

    #[test]
    fn levels_and_auto() {
        assert_eq!(LodChoice::parse("auto"), Ok(LodChoice::Auto));
        assert_eq!(LodChoice::parse("full"), Ok(LodChoice::Level(0)));
        assert_eq!(LodChoice::parse("3"), Ok(LodChoice::Level(3)));
        assert!(LodChoice::parse("13").is_err() && LodChoice::parse("-1").is_err() && LodChoice::parse("x").is_err());
        for (z, l) in
            [(1.0, 0), (2.0, 0), (0.99, 0), (0.5, 1), (0.3, 1), (0.25, 2), (0.2, 2), (0.125, 3), (1e-9, MAX_LEVEL)]
        {
            assert_eq!(LodChoice::auto_level(z), l, "zoom {z}");
        }
        // 525 = next_smooth(512 + 2): level 2 keeps |k| ≤ 65 on a 135 grid (525/4 = 131.25 → k < 65.6)
        let l = Lod::new(2, &geom([525, 525, 525], [1.0; 3])).unwrap();
        assert_eq!((l.kmax[0], l.coarse[0]), (Some(65), 135));
        // 512 at level 2: |k| < 64 → 127 → 128 = 512/4
        let l = Lod::new(2, &geom([512, 512, 512], [1.0; 3])).unwrap();
        assert_eq!((l.kmax[2], l.coarse[2]), (Some(63), 128));
        // anisotropic: an axis of spacing 4 at level 2 keeps everything; spacing 2 keeps half
        let l = Lod::new(2, &geom([100, 100, 100], [1.0, 2.0, 4.0])).unwrap();
        assert_eq!(l.kmax, [Some(12), Some(24), None]);
        assert_eq!(l.coarse, [25, 49, 100]);
        assert!(Lod::new(0, &geom([100; 3], [1.0; 3])).is_none());
        // a 3-sample axis at level 1 keeps only its mean (1/3 cycle per voxel > ¼); one sample
        // has nothing to crop
        assert_eq!(Lod::new(1, &geom([3, 3, 3], [1.0; 3])).unwrap().coarse, [1, 1, 1]);
        assert!(Lod::new(3, &geom([1, 1, 1], [1.0; 3])).is_none());
    }

    #[test]
    fn runs_of_sorted_values() {
        assert_eq!(runs(&[]), vec![]);
        assert_eq!(runs(&[0, 1, 2, 7, 8, 10]), vec![(0, 3), (7, 9), (10, 11)]);
    }
}
