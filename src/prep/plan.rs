//! `PrepPlan`: every size, buffer and byte count of an fv-prep run, derived from the volume's
//! metadata and the options alone (pure: no I/O, no FFTs). Consumes `VolumeMeta` + `PrepOptions`;
//! produces the plan that `prep::run` executes and `fv-prep --print-plan` prints.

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
    /// Zero border added on both sides of every axis (thesis §4.4.4).
    pub border: usize,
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

impl Default for PrepOptions {
    fn default() -> Self {
        PrepOptions {
            border: 1,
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

/// Memory the process needs besides the planned buffers (code, stacks, allocator slack).
pub const BASE_OVERHEAD: u64 = 8 << 20;
/// FFTs along y (pass 1) and z (pass 2) are run on blocks of this many gathered pencils.
pub const PENCIL_BLOCK: usize = 16;
const DEFAULT_TILE: usize = 32;

#[derive(Clone, Debug, PartialEq)]
pub struct PrepPlan {
    pub source: PathBuf,
    pub dims_orig: [usize; 3],
    /// Offset of the input inside the stored volume (the low-side zero border) per axis.
    pub border: [usize; 3],
    /// Stored, padded, 2·3·5·7-smooth extents N.
    pub dims: [usize; 3],
    /// Half-spectrum extents [Nx/2+1, Ny, Nz].
    pub half: [usize; 3],
    pub spacing: [f64; 3],
    pub dtype: Dtype,
    pub window: Window,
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
    /// Planned peak bytes of each pass (including [`BASE_OVERHEAD`] and the summary).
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

impl PrepPlan {
    pub fn new(meta: &VolumeMeta, opts: &PrepOptions) -> Result<PrepPlan> {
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
        let dims_orig = meta.dims;
        let border = [opts.border; 3];
        // Axes of 1 or 2 samples carry only DC (+ Nyquist): pad them spatially to ≥ 3 (NUMERICS §9).
        let dims = [0, 1, 2].map(|a| next_smooth((dims_orig[a] + 2 * opts.border).max(3)));
        let half = [dims[0] / 2 + 1, dims[1], dims[2]];
        match dims.iter().try_fold(1u64, |acc, &d| acc.checked_mul(d as u64)) {
            Some(n) if n <= 1u64 << 48 => {}
            _ => return Err(Error::invalid(src, format!("padded volume {dims:?} is absurdly large"))),
        }
        let threads = match opts.threads {
            0 => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            t => t,
        };
        if threads > 1024 {
            return Err(Error::usage(format!("--threads {threads} is absurd")));
        }
        let t = usz(threads);
        let mem = opts.mem;

        // Summary: 16³ bricks, grown until the summary holds at most 2^18 bricks (2 MiB); it depends on
        // the dims only, so a larger budget never needs more memory than a smaller one.
        let mut sb = opts.summary_brick.unwrap_or(16);
        if sb == 0 || sb > MAX_TILE {
            return Err(Error::usage(format!("summary brick {sb} out of range 1..={MAX_TILE}")));
        }
        while opts.summary_brick.is_none() && Summary::bytes_for(dims, [sb; 3]) > 2 << 20 && sb < MAX_TILE {
            sb *= 2;
        }
        let summary_brick = [sb; 3];
        let s_bytes = Summary::bytes_for(dims, summary_brick);

        let [xo, yo, zo] = dims_orig.map(usz);
        let [nx, ny, nz] = dims.map(usz);
        let hx = usz(half[0]);
        let plane_in = xo * yo * 4;
        let fixed = BASE_OVERHEAD + s_bytes + opts.reader_bytes;

        // Pass 0: one input plane.
        let pass0 = fixed + plane_in;

        // Tile shape (x, y shared by scratch tiles and output bricks; z only splits output bricks).
        let mut tile = match opts.tile {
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
        let cctx = match opts.compression {
            0 => 0u64,
            1..=3 => 2 << 20,
            4..=9 => 8 << 20,
            _ => 32 << 20,
        };
        let pass2_for = |tile: [usize; 3]| -> u64 {
            let area = usz(tile[0] * tile[1]);
            let col = area * nz * 8;
            let brick = area * usz(tile[2]) * 8;
            let encoded = if opts.compression == 0 { col } else { col + col / 64 + 4096 };
            // per thread: column + gathered pencils + FFT scratch + one raw brick + zstd context;
            // plus the encoded columns waiting in order to be written.
            fixed + t * (col + 2 * usz(PENCIL_BLOCK) * nz * 8 + nz * 8 + brick + cctx) + t * encoded
        };
        // Pass 1: B_z input planes and their spectra, plus per-thread row/pencil/tile buffers.
        let pass1_for = |tile: [usize; 3], bz: u64| -> u64 {
            let tile_area = usz(tile[0] * tile[1]);
            let per_thread = nx * 4 + 2 * hx * 8 + 2 * usz(PENCIL_BLOCK) * ny * 8 + ny * 8 + bz * tile_area * 8;
            fixed + bz * (plane_in + hx * ny * 8) + t * per_thread
        };
        // Shrink the tile columns until both passes fit (or they are single pencils).
        while pass2_for(tile).max(pass1_for(tile, 1)) > mem && opts.tile.is_none() && (tile[0] > 1 || tile[1] > 1) {
            tile[0] = (tile[0] / 2).max(1);
            tile[1] = (tile[1] / 2).max(1);
        }
        let pass2 = pass2_for(tile);
        let pass1_min = pass1_for(tile, 1);
        let need = pass0.max(pass1_min).max(pass2);
        if need > mem {
            let stage = if pass2 >= pass1_min && pass2 >= pass0 {
                "fv-prep pass 2 (z-FFT of one tile column per thread)"
            } else if pass1_min >= pass0 {
                "fv-prep pass 1 (one z-plane per slab)"
            } else {
                "fv-prep pass 0 (one input plane)"
            };
            return Err(Error::budget(stage, need, mem));
        }
        // Largest B_z that fits (pass1_for is increasing in bz).
        let cap = usz(opts.max_slab_planes.unwrap_or(dims[2]).clamp(1, dims[2]));
        let (mut lo, mut hi) = (1u64, cap);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if pass1_for(tile, mid) <= mem {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        let slab_planes = lo as usize;
        let n_slabs = dims[2].div_ceil(slab_planes);
        let tile_counts = [0, 1, 2].map(|a| half[a].div_ceil(tile[a]));

        let header = FvsHeader {
            dims_orig,
            border,
            dims,
            spacing: meta.spacing,
            dtype: meta.dtype,
            value_min: 0.0,
            value_max: 0.0,
            mean: 0.0,
            window: opts.window,
            tile,
            compression: opts.compression,
            nonfinite_replaced: 0,
            summary_brick,
        };
        header.validate(src)?;
        let output_bytes_max = writer::max_file_len(&header);
        Ok(PrepPlan {
            source: src.clone(),
            dims_orig,
            border,
            dims,
            half,
            spacing: meta.spacing,
            dtype: meta.dtype,
            window: opts.window,
            compression: opts.compression,
            nonfinite: opts.nonfinite,
            tile,
            tile_counts,
            summary_brick,
            slab_planes,
            n_slabs,
            threads,
            mem,
            mem_pass: [pass0, pass1_for(tile, lo), pass2],
            bytes_read: 2 * xo * yo * zo * usz(meta.dtype.size()),
            scratch_bytes: hx * ny * nz * 8,
            output_bytes_max,
            scratch_dir: opts.scratch_dir.clone(),
        })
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
        }
    }
}

impl fmt::Display for PrepPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "fv-prep plan for {}", self.source.display())?;
        writeln!(f, "  input        {:?} {} spacing {:?}", self.dims_orig, self.dtype.name(), self.spacing)?;
        writeln!(
            f,
            "  stored       {:?} (border {:?}, smooth), half-spectrum {:?}",
            self.dims, self.border, self.half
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
