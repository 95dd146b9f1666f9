//! fv-prep: [`PrepPlan`] + the out-of-core forward real 3D FFT into a `.fvs` file.
//!
//! Consumes a `volume::PlaneReader` (z-planes of f32 in original units); produces the `.fvs`
//! half-spectrum `H[kx = 0..=Nx/2][ky][kz]` of the bordered, padded, mean-free, optionally windowed
//! volume, written by `store::FvsWriter`. Three passes, every buffer sized by the plan:
//! - pass 0 scans the input planes: value range, mean (f64), non-finite check, per-brick min/max;
//! - pass 1 reads z-slabs of B_z planes; per plane r2c along x then c2c along y (window x·y), and
//!   pwrites tile-major scratch `[tile(kx,ky)][z][ty][tx]` (pwrite, not mmap: written mapped pages
//!   would count in RSS);
//! - pass 2 reads each tile column with its full z extent, c2c along z (window z), and writes the
//!   column's bricks in file order.

pub mod dist;
mod fft;
pub mod plan;

pub use plan::{NonFinite, PrepOptions, PrepPlan};

use crate::store::{FvsWriter, Summary};
use crate::volume::PlaneReader;
use crate::{interrupt, util, Error, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct PrepReport {
    /// Input bytes read (both passes, at the input's voxel size).
    pub bytes_read: u64,
    pub scratch_written: u64,
    pub scratch_read: u64,
    /// Length of the output file.
    pub bytes_written: u64,
    /// Tile payload bytes before and after compression.
    pub tile_bytes_raw: u64,
    pub tile_bytes_stored: u64,
    /// Wall-clock seconds of pass 0, pass 1, pass 2 and of the final verify + commit.
    pub seconds: [f64; 4],
    pub nonfinite_replaced: u64,
    pub value_min: f64,
    pub value_max: f64,
    pub mean: f64,
}

impl PrepReport {
    /// Raw tile bytes / stored tile bytes (1 without compression).
    pub fn compression_ratio(&self) -> f64 {
        self.tile_bytes_raw as f64 / self.tile_bytes_stored.max(1) as f64
    }
}

pub(crate) struct Stats {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    pub replaced: u64,
    pub summary: Summary,
}

pub(crate) fn dir_of(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Free bytes available to unprivileged users on the filesystem holding `dir`.
pub(crate) fn free_space(dir: &Path) -> Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| Error::usage(format!("{}: path contains a NUL byte", dir.display())))?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a properly sized out-parameter.
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    if r != 0 {
        return Err(Error::io(dir, std::io::Error::last_os_error()));
    }
    Ok((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

/// Fails early when the scratch and output filesystems cannot hold what the plan will write.
fn check_disk(plan: &PrepPlan, out_dir: &Path, scratch_dir: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let dev = |d: &Path| std::fs::metadata(d).map(|m| m.dev()).map_err(|e| Error::io(d, e));
    let (od, sd) = (dev(out_dir)?, dev(scratch_dir)?);
    let need_out = plan.output_bytes_max;
    let need_scratch = plan.scratch_bytes;
    let short = |dir: &Path, need: u64, have: u64, what: &str| {
        Error::io(
            dir,
            std::io::Error::other(format!(
                "not enough free disk space for {what}: need {} ({need} bytes), have {}",
                util::format_bytes(need),
                util::format_bytes(have)
            )),
        )
    };
    if od == sd {
        let have = free_space(out_dir)?;
        let need = need_out.saturating_add(need_scratch);
        if have < need {
            return Err(short(out_dir, need, have, "scratch + output"));
        }
    } else {
        let have = free_space(out_dir)?;
        if have < need_out {
            return Err(short(out_dir, need_out, have, "the output"));
        }
        let have = free_space(scratch_dir)?;
        if have < need_scratch {
            return Err(short(scratch_dir, need_scratch, have, "the scratch file"));
        }
    }
    Ok(())
}

/// Running pass-0 statistics of the planes scanned so far.
pub(crate) struct Scan {
    pub min: f64,
    pub max: f64,
    pub replaced: u64,
    pub summary: Summary,
}

impl Scan {
    pub fn new(plan: &PrepPlan) -> Scan {
        Scan {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            replaced: 0,
            summary: Summary::new(plan.dims, plan.summary_brick),
        }
    }
}

/// Scans input plane `z` (replacing non-finite voxels when asked) into `acc`; `row_sums` receives
/// the f64 sum of each row, in row order (the mean is their sum in (z, y) order, so that any split
/// of the planes sums them in the same order).
pub(crate) fn scan_plane(
    plan: &PrepPlan,
    z: usize,
    plane: &mut [f32],
    acc: &mut Scan,
    row_sums: &mut Vec<f64>,
) -> Result<()> {
    let [xo, yo, _] = plan.dims_orig;
    let b = plan.border;
    let sb = plan.summary_brick;
    let bz = (z + b[2]) / sb[2];
    row_sums.clear();
    for y in 0..yo {
        let by = (y + b[1]) / sb[1];
        let row = &mut plane[y * xo..(y + 1) * xo];
        let mut row_sum = 0f64;
        let mut x = 0;
        while x < xo {
            let bx = (x + b[0]) / sb[0];
            let xe = ((bx + 1) * sb[0] - b[0]).min(xo);
            let (mut mn, mut mx) = (f32::INFINITY, f32::NEG_INFINITY);
            for (xi, v) in row[x..xe].iter_mut().enumerate() {
                if !v.is_finite() {
                    match plan.nonfinite {
                        NonFinite::Error => {
                            return Err(Error::invalid(
                                &plan.source,
                                format!(
                                    "non-finite voxel {v} at (x, y, z) = ({}, {y}, {z}); \
                                     use --nonfinite zero to replace such voxels by 0",
                                    x + xi
                                ),
                            ))
                        }
                        NonFinite::Zero => {
                            *v = 0.0;
                            acc.replaced += 1;
                        }
                    }
                }
                mn = mn.min(*v);
                mx = mx.max(*v);
                row_sum += *v as f64;
            }
            acc.summary.add([bx, by, bz], mn);
            acc.summary.add([bx, by, bz], mx);
            acc.min = acc.min.min(mn as f64);
            acc.max = acc.max.max(mx as f64);
            x = xe;
        }
        row_sums.push(row_sum);
    }
    Ok(())
}

/// Bricks that reach into the zero border/padding also hold the value 0.
pub(crate) fn add_border_to_summary(plan: &PrepPlan, summary: &mut Summary) {
    let (b, sb) = (plan.border, plan.summary_brick);
    let c = summary.counts;
    for bz in 0..c[2] {
        for by in 0..c[1] {
            for bx in 0..c[0] {
                let bi = [bx, by, bz];
                let inside = (0..3).all(|a| {
                    let lo = bi[a] * sb[a];
                    let hi = ((bi[a] + 1) * sb[a]).min(plan.dims[a]);
                    lo >= b[a] && hi <= b[a] + plan.dims_orig[a]
                });
                if !inside {
                    summary.add(bi, 0.0);
                }
            }
        }
    }
}

/// Pass 0: reads every input plane once; returns range, mean of the padded volume, non-finite
/// count and the per-brick min/max summary (padding voxels count as 0).
fn pass0(reader: &mut dyn PlaneReader, plan: &PrepPlan, quiet: bool) -> Result<Stats> {
    let [xo, yo, zo] = plan.dims_orig;
    let mut plane = vec![0f32; xo * yo];
    let mut acc = Scan::new(plan);
    let mut rows = Vec::with_capacity(yo);
    let mut sum = 0f64;
    let pb = util::progress(zo as u64, "pass 0 scan", quiet);
    for z in 0..zo {
        interrupt::check()?;
        reader.read_plane(z, &mut plane)?;
        scan_plane(plan, z, &mut plane, &mut acc, &mut rows)?;
        for &r in &rows {
            sum += r;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    add_border_to_summary(plan, &mut acc.summary);
    let n: f64 = plan.dims.iter().map(|&d| d as f64).product();
    Ok(Stats { min: acc.min, max: acc.max, mean: sum / n, replaced: acc.replaced, summary: acc.summary })
}

/// Runs the plan: reads `reader`, writes `out` atomically (nothing appears at `out` on error or
/// interrupt; the scratch file is unlinked from the start and vanishes with the process).
pub fn run(reader: &mut dyn PlaneReader, plan: &PrepPlan, out: &Path, quiet: bool) -> Result<PrepReport> {
    let meta = reader.meta();
    if meta.dims != plan.dims_orig || meta.dtype != plan.dtype {
        return Err(Error::usage(format!(
            "{}: the reader ({:?} {}) does not match the plan ({:?} {})",
            meta.source.display(),
            meta.dims,
            meta.dtype.name(),
            plan.dims_orig,
            plan.dtype.name()
        )));
    }
    let out_dir = dir_of(out);
    let scratch_dir = plan.scratch_dir.clone().unwrap_or_else(|| out_dir.clone());
    check_disk(plan, &out_dir, &scratch_dir)?;
    let pool = util::thread_pool(plan.threads)?;

    let t0 = Instant::now();
    let stats = pass0(reader, plan, quiet)?;
    let t1 = Instant::now();

    let mut header = plan.header_template();
    header.value_min = stats.min;
    header.value_max = stats.max;
    header.mean = stats.mean;
    header.nonfinite_replaced = stats.replaced;
    let scratch = tempfile::tempfile_in(&scratch_dir).map_err(|e| Error::io(&scratch_dir, e))?;
    let mut writer = FvsWriter::create(out, header, stats.summary.clone())?;
    let ctx = fft::Ctx::new(plan, stats.mean, &scratch, scratch_dir.clone());
    pool.install(|| fft::pass1(reader, &ctx, quiet))?;
    let t2 = Instant::now();
    let (raw, stored) = pool.install(|| fft::pass2(&ctx, &mut writer, quiet))?;
    let t3 = Instant::now();
    drop(scratch);
    let bytes_written = writer.finish()?;
    let t4 = Instant::now();
    let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
    Ok(PrepReport {
        bytes_read: plan.bytes_read,
        scratch_written: plan.scratch_bytes,
        scratch_read: plan.scratch_bytes,
        bytes_written,
        tile_bytes_raw: raw,
        tile_bytes_stored: stored,
        seconds: [secs(t0, t1), secs(t1, t2), secs(t2, t3), secs(t3, t4)],
        nonfinite_replaced: stats.replaced,
        value_min: stats.min,
        value_max: stats.max,
        mean: stats.mean,
    })
}
