//! `PrepPlan`: every size, buffer and byte count of an fv-prep run, derived from the volume's
//! metadata and the options alone (pure: no I/O, no FFTs). Consumes `VolumeMeta` + `PrepOptions`;
//! produces the plan that `prep::run` executes and `fv-prep --print-plan` prints.

use super::fill::{AxisFill, BorderFill};
use crate::budget::{bytes, Phase};
use crate::spectral::{next_smooth, Window};
use crate::store::header::{FvsHeader, MAX_EXTENT, MAX_TILE};
use crate::store::{writer, Summary};
use crate::util::format_bytes;
use crate::volume::{Dtype, VolumeMeta};
use crate::{Error, Result};
use std::fmt;
use std::path::PathBuf;

/// What to do with NaN/±Inf input voxels (NUMERICS §9: one NaN poisons the whole spectrum).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NonFinite {
    /// Fail, naming the first bad voxel.
    Error,
    /// Replace by 0 and count them.
    Zero,
}

#[derive(Clone, Debug)]
pub struct PrepOptions {
    /// Border added on both sides of every axis (thesis §4.4.4), at least; the stored length may
    /// be longer when that is cheaper ([`stored_len`]).
    pub border: usize,
    /// What the border holds.
    pub fill: BorderFill,
    pub window: Window,
    /// zstd level per tile, 0 = off.
    pub compression: u8,
    /// Peak resident memory budget in bytes.
    pub mem: u64,
    /// Worker threads, 0 = all cores.
    pub threads: usize,
    pub nonfinite: NonFinite,
    /// Forces the tile (brick) shape in half-spectrum coordinates; None = 32³ (shrunk to fit).
    pub tile: Option<[usize; 3]>,
    /// Caps the planes per pass-1 slab (B_z); None = as many as the budget allows.
    pub max_slab_planes: Option<usize>,
    /// Forces the summary brick edge; None = 16 (grown for huge volumes, see `PrepPlan::new`).
    pub summary_brick: Option<usize>,
    /// Directory of the scratch file; None = the output's directory.
    pub scratch_dir: Option<PathBuf>,
    /// Bytes the input reader keeps while planes are read (`PlaneReader::resident_bytes`),
    /// counted in every pass.
    pub reader_bytes: u64,
}

/// The border fill fv-prep uses unless told otherwise (docs/BENCHMARKS.md, "Border fills").
pub const DEFAULT_FILL: BorderFill = BorderFill::Predict;

/// The default border per side for a fill: 1 voxel for zeros (the thesis), 4 for the smooth fills
/// (a gap of at least 8 samples, so that the blend between two faces is gentle), 8 for `predict`
/// (4 continued samples beyond each face, then the same gap of 8 to close).
pub fn default_border(fill: BorderFill) -> usize {
    match fill {
        BorderFill::Zero => 1,
        BorderFill::Predict => super::fill::PREDICT_EXTEND + super::fill::PREDICT_CLOSURE / 2,
        _ => 4,
    }
}

impl Default for PrepOptions {
    fn default() -> Self {
        PrepOptions {
            border: default_border(DEFAULT_FILL),
            fill: DEFAULT_FILL,
            window: Window::None,
            compression: 0,
            mem: 1 << 30,
            threads: 0,
            nonfinite: NonFinite::Error,
            tile: None,
            max_slab_planes: None,
            summary_brick: None,
            scratch_dir: None,
            reader_bytes: 0,
        }
    }
}

/// FFTs along y (pass 1) and z (pass 2) are run on blocks of this many gathered pencils.
pub const PENCIL_BLOCK: usize = 16;
const DEFAULT_TILE: usize = 32;

#[derive(Clone, Debug, PartialEq)]
pub struct PrepPlan {
    pub source: PathBuf,
    pub dims_orig: [usize; 3],
    /// Offset of the input inside the stored volume (the low-side border) per axis.
    pub border: [usize; 3],
    /// Stored, padded, 2·3·5·7-smooth extents N.
    pub dims: [usize; 3],
    /// Half-spectrum extents [Nx/2+1, Ny, Nz].
    pub half: [usize; 3],
    pub spacing: [f64; 3],
    pub dtype: Dtype,
    pub window: Window,
    /// What the border holds, and per axis the gap samples and their weights.
    pub fill: BorderFill,
    pub axis_fill: [AxisFill; 3],
    pub compression: u8,
    pub nonfinite: NonFinite,
    /// Tile (brick) shape in half-spectrum coordinates; scratch tiles share its x and y extents.
    pub tile: [usize; 3],
    pub tile_counts: [usize; 3],
    pub summary_brick: [usize; 3],
    /// Stored z-planes per pass-1 slab (B_z) and the number of slabs.
    pub slab_planes: usize,
    pub n_slabs: usize,
    pub threads: usize,
    pub mem: u64,
    /// What each pass holds at once (`budget::Phase`, base included), and their totals.
    pub phases: [Phase; 3],
    pub mem_pass: [u64; 3],
    /// Input bytes read (passes 0 and 1 each read the input once).
    pub bytes_read: u64,
    /// Scratch file size (written once in pass 1, read once in pass 2).
    pub scratch_bytes: u64,
    /// Upper bound of the output file size.
    pub output_bytes_max: u64,
    pub scratch_dir: Option<PathBuf>,
}

fn usz(x: usize) -> u64 {
    x as u64
}

/// Checks the metadata and the options a plan is built from.
fn validate(meta: &VolumeMeta, opts: &PrepOptions) -> Result<()> {
    let src = &meta.source;
    for a in 0..3 {
        if meta.dims[a] == 0 || meta.dims[a] > MAX_EXTENT / 2 {
            return Err(Error::invalid(src, format!("extent {} on axis {a} out of range", meta.dims[a])));
        }
        if !(meta.spacing[a].is_finite() && meta.spacing[a] > 0.0) {
            return Err(Error::invalid(src, format!("spacing {} on axis {a} must be positive", meta.spacing[a])));
        }
    }
    if opts.border > MAX_EXTENT / 4 {
        return Err(Error::usage(format!("--border {} is absurd", opts.border)));
    }
    if opts.compression > 22 {
        return Err(Error::usage(format!("--compress {} out of range 1..=22 (0 = off)", opts.compression)));
    }
    if opts.threads > 1024 {
        return Err(Error::usage(format!("--threads {} is absurd", opts.threads)));
    }
    Ok(())
}

/// The stored extent of an axis of `n` input samples with `border` on each side: axes of 1 or 2
/// samples are padded spatially to ≥ 3 (NUMERICS §9); with no border the input is taken as one
/// period (the next smooth length, which is `n` itself when `n` is smooth); with a border, the
/// cheapest FFT length of [`stored_len`].
pub fn stored_extent(n: usize, border: usize) -> usize {
    let min = (n + 2 * border).max(3);
    if border == 0 {
        next_smooth(min)
    } else {
        stored_len(min)
    }
}

/// The length ≥ `min` that fv-prep stores when a border is asked for: the smooth length with the
/// least measured cost per input sample (`fft_cost`), among those up to 25 % longer. A longer
/// period costs only border samples (which the fill covers).
pub fn stored_len(min: usize) -> usize {
    let hi = min + min / 4;
    let mut best = next_smooth(min);
    let mut m = best;
    while m <= hi {
        if fft_cost(m) < fft_cost(best) {
            best = m;
        }
        m = next_smooth(m + 1);
    }
    best
}

/// Relative cost of one axis of length `n` in a prep pass, per stored sample and in units of a
/// power-of-two FFT point: the FFT along the axis (log2 n times [`fft_factor`]) plus about three
/// FFT points of other work per sample that a longer axis adds (gathers, scratch and output I/O).
pub fn fft_cost(n: usize) -> f64 {
    let lg = (n.max(2) as f64).log2();
    n as f64 * (lg * fft_factor(n) + 30.0)
}

/// rustfft's time per n·log2 n for a smooth length, relative to a power of two, by the length's
/// factors; measured on the development machine (c2c f32, 64 pencils, `cargo test --release --test
/// prep_budget -- --ignored measure_fft_lengths --nocapture`, docs/BENCHMARKS.md): 1024 1.0, 1280
/// 1.06, 1152 1.20, 1200 1.27, 1120 1.35, 1080 1.53, 1050 (2·3·5²·7) 5.3, 525 (odd) 3.0, 1029 (3·7³)
/// 12.9. Odd lengths and those with a single factor 2 leave rustfft's fast radix-4 paths.
pub fn fft_factor(n: usize) -> f64 {
    let (mut m, mut twos, mut sevens) = (n, 0u32, 0u32);
    while m > 1 && m % 2 == 0 {
        m /= 2;
        twos += 1;
    }
    let odd_part = m;
    while m > 1 && m % 7 == 0 {
        m /= 7;
        sevens += 1;
    }
    let only_3s = {
        let mut k = odd_part;
        while k > 1 && k % 3 == 0 {
            k /= 3;
        }
        k == 1
    };
    match twos {
        _ if odd_part == 1 => 1.0,
        0 if sevens >= 2 => 13.0,
        0 => 3.0,
        1 => 5.0,
        _ if only_3s => 1.2,
        _ => 1.4,
    }
}

/// The summary brick edge: 16 (or forced), grown until the summary holds at most 2^18 bricks
/// (2 MiB); it depends on the dims only, so a larger budget never needs more memory.
fn summary_brick(dims: [usize; 3], forced: Option<usize>) -> Result<[usize; 3]> {
    let mut sb = forced.unwrap_or(16);
    if sb == 0 || sb > MAX_TILE {
        return Err(Error::usage(format!("summary brick {sb} out of range 1..={MAX_TILE}")));
    }
    while forced.is_none() && Summary::bytes_for(dims, [sb; 3]) > 2 << 20 && sb < MAX_TILE {
        sb *= 2;
    }
    Ok([sb; 3])
}

/// Sizes the memory phases of the three passes depend on.
struct Sizes {
    dims_orig: [u64; 3],
    dims: [u64; 3],
    hx: u64,
    threads: u64,
    summary: u64,
    /// The input reader's resident bytes (`PrepOptions::reader_bytes`).
    reader: u64,
    compression: u8,
    /// Stored (bordered) planes of f32 that pass 0 holds for a fill (the working plane and the z
    /// fill's taps), 0 for the zero fill.
    fill_planes: u64,
    plane_stored: u64,
    /// The x and y fill is made in space (`predict`): pass 1 fills each plane before its FFT.
    in_space: bool,
}

impl Sizes {
    fn phase(&self, name: &str) -> Phase {
        let mut p = Phase::new(name);
        p.add("spatial summary", self.summary);
        if self.reader > 0 {
            p.add("input reader's buffers", self.reader);
        }
        p
    }

    /// Pass 0: one input plane (and, with a fill, the filled stored plane).
    fn pass0(&self) -> Phase {
        let [xo, yo, _] = self.dims_orig;
        let mut p = self.phase("fv-prep pass 0 (one input plane)");
        p.add("input plane", bytes(&[xo, yo, 4]));
        if self.fill_planes > 0 {
            p.add(
                format!("{} filled stored planes (border fill: work + z taps)", self.fill_planes),
                bytes(&[self.fill_planes, self.plane_stored]),
            );
        }
        p
    }

    /// Pass 1: B_z input planes and their spectra, plus per-thread row/pencil/tile buffers.
    fn pass1(&self, tile: [usize; 3], bz: u64) -> Phase {
        let [xo, yo, _] = self.dims_orig;
        let [nx, ny, _] = self.dims;
        let (t, hx, pb) = (self.threads, self.hx, usz(PENCIL_BLOCK));
        let tile_area = usz(tile[0] * tile[1]);
        let mut p = self.phase("fv-prep pass 1 (one z-plane per slab)");
        p.add(format!("{bz} input planes"), bytes(&[bz, xo, yo, 4]));
        p.add(format!("{bz} plane spectra"), bytes(&[bz, hx, ny, 8]));
        let per_thread = nx * 4 + 2 * hx * 8 + 2 * pb * ny * 8 + ny * 8 + bz * tile_area * 8;
        p.add(format!("{t} × (row, r2c, y-pencils, scatter buffer)"), bytes(&[t, per_thread]));
        if self.in_space {
            p.add(format!("{t} × (input plane, filled stored plane: predict)"), bytes(&[t, xo * yo * 4 + nx * ny * 4]));
        }
        p
    }

    /// Pass 2: per thread one tile column, gathered pencils, FFT scratch, one raw brick and a zstd
    /// context; plus the encoded columns waiting in order to be written.
    fn pass2(&self, tile: [usize; 3]) -> Phase {
        let nz = self.dims[2];
        let t = self.threads;
        let area = usz(tile[0] * tile[1]);
        let col = area * nz * 8;
        let brick = area * usz(tile[2]) * 8;
        let encoded = if self.compression == 0 { col } else { col + col / 64 + 4096 };
        let cctx = match self.compression {
            0 => 0u64,
            1..=3 => 2 << 20,
            4..=9 => 8 << 20,
            _ => 32 << 20,
        };
        let mut p = self.phase("fv-prep pass 2 (z-FFT of one tile column per thread)");
        let per_thread = col + 2 * usz(PENCIL_BLOCK) * nz * 8 + nz * 8 + brick + cctx;
        p.add(format!("{t} × (tile column, z-pencils, brick, zstd)"), bytes(&[t, per_thread]));
        p.add(format!("{t} encoded columns"), bytes(&[t, encoded]));
        p
    }
}

/// The tile shape: forced, or 32³ clamped to the half dims and shrunk in x and y until both
/// passes fit (or the columns are single pencils).
fn choose_tile(forced: Option<[usize; 3]>, half: [usize; 3], sz: &Sizes, mem: u64) -> Result<[usize; 3]> {
    let mut tile = match forced {
        Some(tl) => {
            if tl.iter().any(|&e| e == 0 || e > MAX_TILE) {
                return Err(Error::usage(format!("tile {tl:?}: extents must be in 1..={MAX_TILE}")));
            }
            tl
        }
        None => [DEFAULT_TILE; 3],
    };
    for a in 0..3 {
        tile[a] = tile[a].min(half[a]);
    }
    let need = |tile| sz.pass2(tile).total().max(sz.pass1(tile, 1).total());
    while need(tile) > mem && forced.is_none() && (tile[0] > 1 || tile[1] > 1) {
        tile[0] = (tile[0] / 2).max(1);
        tile[1] = (tile[1] / 2).max(1);
    }
    Ok(tile)
}

/// The largest B_z ≤ `cap` whose pass 1 fits in `mem` (pass 1 grows with B_z; B_z = 1 fits).
fn largest_slab(sz: &Sizes, tile: [usize; 3], cap: u64, mem: u64) -> u64 {
    let (mut lo, mut hi) = (1u64, cap.max(1));
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if sz.pass1(tile, mid).total() <= mem {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    lo
}

impl PrepPlan {
    pub fn new(meta: &VolumeMeta, opts: &PrepOptions) -> Result<PrepPlan> {
        validate(meta, opts)?;
        let src = &meta.source;
        let dims_orig = meta.dims;
        let border = [opts.border; 3];
        let dims = [0, 1, 2].map(|a| stored_extent(dims_orig[a], opts.border));
        let half = [dims[0] / 2 + 1, dims[1], dims[2]];
        match dims.iter().try_fold(1u64, |acc, &d| acc.checked_mul(d as u64)) {
            Some(n) if n <= 1u64 << 48 => {}
            _ => return Err(Error::invalid(src, format!("padded volume {dims:?} is absurdly large"))),
        }
        let threads = crate::budget::resolve_threads(opts.threads);
        let mem = opts.mem;
        let summary_brick = summary_brick(dims, opts.summary_brick)?;
        // `predict` continues the x and y lines by their predictors; along z it is the slope blend.
        let axis_fill = [0, 1, 2].map(|a| match opts.fill {
            BorderFill::Predict if a < 2 => AxisFill::predicted(dims_orig[a], border[a], dims[a]),
            f => AxisFill::new(f, dims_orig[a], border[a], dims[a]),
        });
        let in_space = !(axis_fill[0].is_linear() && axis_fill[1].is_linear());
        let sz = Sizes {
            dims_orig: dims_orig.map(usz),
            dims: dims.map(usz),
            hx: usz(half[0]),
            threads: usz(threads),
            summary: Summary::bytes_for(dims, summary_brick),
            reader: opts.reader_bytes,
            compression: opts.compression,
            fill_planes: if opts.fill == BorderFill::Zero { 0 } else { 1 + usz(axis_fill[2].taps.len()) },
            plane_stored: bytes(&[usz(dims[0]), usz(dims[1]), 4]),
            in_space,
        };
        let tile = choose_tile(opts.tile, half, &sz, mem)?;
        let (p0, p1_min, p2) = (sz.pass0(), sz.pass1(tile, 1), sz.pass2(tile));
        // The first phase that does not fit names the stage in the error (with its minimum).
        for p in [&p2, &p1_min, &p0] {
            if p.total() >= p0.total().max(p1_min.total()).max(p2.total()) {
                p.check(mem)?;
            }
        }
        let cap = usz(opts.max_slab_planes.unwrap_or(dims[2]).clamp(1, dims[2]));
        let slab_planes = largest_slab(&sz, tile, cap, mem) as usize;
        let n_slabs = dims[2].div_ceil(slab_planes);
        let tile_counts = [0, 1, 2].map(|a| half[a].div_ceil(tile[a]));
        let phases = [p0, sz.pass1(tile, usz(slab_planes)), p2];
        let mut plan = PrepPlan {
            source: src.clone(),
            dims_orig,
            border,
            dims,
            half,
            spacing: meta.spacing,
            dtype: meta.dtype,
            window: opts.window,
            fill: opts.fill,
            axis_fill,
            compression: opts.compression,
            nonfinite: opts.nonfinite,
            tile,
            tile_counts,
            summary_brick,
            slab_planes,
            n_slabs,
            threads,
            mem,
            mem_pass: phases.clone().map(|p| p.total()),
            phases,
            bytes_read: 2 * bytes(&[usz(dims_orig[0]), usz(dims_orig[1]), usz(dims_orig[2]), usz(meta.dtype.size())]),
            scratch_bytes: bytes(&[usz(half[0]), usz(dims[1]), usz(dims[2]), 8]),
            output_bytes_max: 0,
            scratch_dir: opts.scratch_dir.clone(),
        };
        let header = plan.header_template();
        header.validate(src)?;
        plan.output_bytes_max = writer::max_file_len(&header);
        Ok(plan)
    }

    /// The header the output will carry, before pass 0 fills in the value range and mean.
    pub fn header_template(&self) -> FvsHeader {
        FvsHeader {
            dims_orig: self.dims_orig,
            border: self.border,
            dims: self.dims,
            spacing: self.spacing,
            dtype: self.dtype,
            value_min: 0.0,
            value_max: 0.0,
            mean: 0.0,
            window: self.window,
            tile: self.tile,
            compression: self.compression,
            nonfinite_replaced: 0,
            summary_brick: self.summary_brick,
            fill: self.fill,
        }
    }
}

impl fmt::Display for PrepPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "fv-prep plan for {}", self.source.display())?;
        writeln!(f, "  input        {:?} {} spacing {:?}", self.dims_orig, self.dtype.name(), self.spacing)?;
        writeln!(
            f,
            "  stored       {:?} (border {:?}, FFT-friendly), half-spectrum {:?}",
            self.dims, self.border, self.half
        )?;
        writeln!(
            f,
            "  border fill  {} (gap per axis {:?})",
            self.fill.name(),
            [0, 1, 2].map(|a| self.dims[a] - self.dims_orig[a])
        )?;
        writeln!(f, "  window       {:?}, zstd level {} (0 = off)", self.window, self.compression)?;
        writeln!(
            f,
            "  tiles        {:?} × {:?}, summary bricks {:?}",
            self.tile, self.tile_counts, self.summary_brick
        )?;
        writeln!(f, "  pass 1 slabs {} planes × {} slabs, {} threads", self.slab_planes, self.n_slabs, self.threads)?;
        writeln!(
            f,
            "  memory       pass 0 {}, pass 1 {}, pass 2 {} (budget {})",
            format_bytes(self.mem_pass[0]),
            format_bytes(self.mem_pass[1]),
            format_bytes(self.mem_pass[2]),
            format_bytes(self.mem)
        )?;
        write!(
            f,
            "  I/O          read {}, scratch {} (written + read), output ≤ {}",
            format_bytes(self.bytes_read),
            format_bytes(self.scratch_bytes),
            format_bytes(self.output_bytes_max)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::is_smooth;

    #[test]
    fn stored_lengths_are_the_cheapest_smooth_lengths_in_range() {
        for min in (3..600).chain([1026, 1032, 2050, 4100]) {
            let n = stored_len(min);
            assert!(n >= min && n <= min + min / 4 && is_smooth(n), "{min} → {n}");
            // No smooth length in range is cheaper, and the next smooth length is never cheaper.
            let mut m = next_smooth(min);
            while m <= min + min / 4 {
                assert!(fft_cost(n) <= fft_cost(m), "{min}: {n} costs more than {m}");
                m = next_smooth(m + 1);
            }
        }
        // 1024 + 2·1 = 1026: the next smooth length 1029 = 3·7³ is odd and measured 12.9× slower per
        // point than 1024; 1080 = 2³·3³·5 is the cheapest per input sample.
        assert_eq!(stored_len(1026), 1080);
        assert_eq!(fft_factor(1029), 13.0);
        assert_eq!(fft_factor(1050), 5.0);
        assert_eq!(fft_factor(1152), 1.2);
        assert_eq!(fft_factor(1080), 1.4);
        // A power of two in range wins.
        assert_eq!(stored_len(1000), 1024);
        assert_eq!(stored_extent(1024, 0), 1024);
        assert_eq!(stored_extent(41, 0), 42);
        assert_eq!(stored_extent(2, 0), 3);
    }

    #[test]
    fn plan_fields() {
        let meta = VolumeMeta { dims: [40, 36, 32], spacing: [1.0; 3], dtype: Dtype::F32, source: "m".into() };
        let p = PrepPlan::new(&meta, &PrepOptions::default()).unwrap();
        assert_eq!(p.fill, DEFAULT_FILL);
        assert_eq!(p.border, [default_border(DEFAULT_FILL); 3]);
        for a in 0..3 {
            assert_eq!(p.dims[a], stored_len(meta.dims[a] + 2 * p.border[a]));
            // `predict`: x and y continue 4 samples beyond each face, then the slope closure; z is
            // the slope closure of the whole gap.
            let e = if a < 2 { crate::prep::fill::PREDICT_EXTEND } else { 0 };
            assert_eq!(p.axis_fill[a].extend, e);
            assert_eq!(p.axis_fill[a].gap.len(), p.dims[a] - meta.dims[a] - 2 * e);
            assert_eq!(p.axis_fill[a].taps.len(), 2 * DEFAULT_FILL.taps());
        }
        assert!(p.phases.iter().all(|ph| ph.items[0].bytes == crate::budget::BASE_BYTES));
        assert_eq!(p.mem_pass, p.phases.clone().map(|ph| ph.total()));
        assert!(p.phases[0].items.iter().any(|i| i.what.contains("border fill")));
        let z = PrepPlan::new(&meta, &PrepOptions { fill: BorderFill::Zero, border: 1, ..Default::default() }).unwrap();
        assert!(z.axis_fill.iter().all(|f| f.is_empty()));
        assert!(!z.phases[0].items.iter().any(|i| i.what.contains("border fill")));
    }
}
