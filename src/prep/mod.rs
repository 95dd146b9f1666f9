//! fv-prep: [`PrepPlan`] + the out-of-core forward real 3D FFT into a `.fvs` file.
//!
//! Consumes a `volume::PlaneReader` (z-planes of f32 in original units); produces the `.fvs`
//! half-spectrum `H[kx = 0..=Nx/2][ky][kz]` of the bordered, padded, mean-free, optionally windowed
//! volume, written by `store::FvsWriter`. The border holds zeros or a fill ([`fill`]), applied per
//! axis inside the passes. Three passes, every buffer sized by the plan:
//! - pass 0 scans the input planes: value range, mean (f64) of the filled volume, non-finite check,
//!   per-brick min/max of the stored volume;
//! - pass 1 reads z-slabs of B_z planes; per plane r2c along x then c2c along y (window x·y), and
//!   pwrites tile-major scratch `[tile(kx,ky)][z][ty][tx]` (pwrite, not mmap: written mapped pages
//!   would count in RSS);
//! - pass 2 reads each tile column with its full z extent, c2c along z (window z), and writes the
//!   column's bricks in file order.

pub mod dist;
mod fft;
pub mod fill;
pub mod plan;

pub use fill::{AxisFill, BorderFill};
pub use plan::{default_border, NonFinite, PrepOptions, PrepPlan, DEFAULT_FILL};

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
    /// With a fill: the x·y-filled stored plane being folded, and the z fill's tap planes (the
    /// x·y-filled stored planes it is made of, in tap order) scanned so far.
    filled: Vec<f32>,
    pub taps: Vec<Option<Vec<f32>>>,
}

impl Scan {
    pub fn new(plan: &PrepPlan) -> Scan {
        let fill = plan.fill != BorderFill::Zero;
        Scan {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            replaced: 0,
            summary: Summary::new(plan.dims, plan.summary_brick),
            filled: if fill { vec![0f32; plan.dims[0] * plan.dims[1]] } else { Vec::new() },
            taps: vec![None; plan.axis_fill[2].taps.len()],
        }
    }
}

/// Min/max of `plane` (x fastest, `w` wide) over [x0, x1) × [y0, y1).
fn range_of(plane: &[f32], w: usize, x: std::ops::Range<usize>, y: std::ops::Range<usize>) -> [f32; 2] {
    let mut r = [f32::INFINITY, f32::NEG_INFINITY];
    for yy in y {
        for &v in &plane[yy * w + x.start..yy * w + x.end] {
            r[0] = r[0].min(v);
            r[1] = r[1].max(v);
        }
    }
    r
}

/// Folds a whole stored plane (x fastest, `nx` × `ny`) into the summary bricks of brick layer `bz`.
fn fold_plane(summary: &mut Summary, plane: &[f32], nx: usize, ny: usize, bz: usize) {
    let sb = summary.brick;
    for by in 0..summary.counts[1] {
        for bx in 0..summary.counts[0] {
            let xr = bx * sb[0]..((bx + 1) * sb[0]).min(nx);
            let yr = by * sb[1]..((by + 1) * sb[1]).min(ny);
            let r = range_of(plane, nx, xr, yr);
            summary.add([bx, by, bz], r[0]);
            summary.add([bx, by, bz], r[1]);
        }
    }
}

/// The stored plane of input plane `plane` with its x and y borders filled (`out`: nx × ny).
fn fill_plane(plan: &PrepPlan, plane: &[f32], out: &mut [f32]) {
    let [xo, yo, _] = plan.dims_orig;
    let (nx, b) = (plan.dims[0], plan.border);
    for y in 0..yo {
        let row = &mut out[(y + b[1]) * nx..(y + b[1] + 1) * nx];
        row[b[0]..b[0] + xo].copy_from_slice(&plane[y * xo..(y + 1) * xo]);
        plan.axis_fill[0].apply_lines(row, 1);
    }
    plan.axis_fill[1].apply_lines(out, nx);
}

/// True when the plan's x or y fill depends on the line (`predict`): then the filled stored planes
/// are made in space (pass 0 and pass 1), and the mean is summed from them.
pub(crate) fn fills_in_space(plan: &PrepPlan) -> bool {
    !(plan.axis_fill[0].is_linear() && plan.axis_fill[1].is_linear())
}

/// Keeps the filled plane of input plane `z` where the z fill takes it as a tap.
fn keep_taps(plan: &PrepPlan, z: usize, filled: &[f32], taps: &mut [Option<Vec<f32>>]) {
    for (t, &tap) in plan.axis_fill[2].taps.iter().enumerate() {
        if tap == z + plan.border[2] {
            taps[t] = Some(filled.to_vec());
        }
    }
}

/// Replaces non-finite voxels of input plane `z` by 0 (or names the first one, by the plan's
/// policy); returns how many were replaced.
fn check_finite(plan: &PrepPlan, z: usize, plane: &mut [f32]) -> Result<u64> {
    let xo = plan.dims_orig[0];
    let mut replaced = 0;
    for (i, v) in plane.iter_mut().enumerate() {
        if !v.is_finite() {
            match plan.nonfinite {
                NonFinite::Error => {
                    return Err(Error::invalid(
                        &plan.source,
                        format!(
                            "non-finite voxel {v} at (x, y, z) = ({}, {}, {z}); \
                             use --nonfinite zero to replace such voxels by 0",
                            i % xo,
                            i / xo
                        ),
                    ))
                }
                NonFinite::Zero => {
                    *v = 0.0;
                    replaced += 1;
                }
            }
        }
    }
    Ok(replaced)
}

/// Scans input plane `z` (replacing non-finite voxels when asked) into `acc`; `row_sums` receives
/// each row's share of the sum of the filled stored volume (its voxels weighted by the
/// `AxisFill::data_weight`s of the three axes, all 1 for the zero fill; with a fill made in space,
/// [`fills_in_space`], each stored row of the filled plane weighted by the z fill's weight of the
/// plane), in row order: the mean is their sum in (z, y) order, so that any split of the planes
/// sums them in the same order.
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
    let [fx, fy, fz] = &plan.axis_fill;
    let bz = (z + b[2]) / sb[2];
    acc.replaced += check_finite(plan, z, plane)?;
    row_sums.clear();
    let (mut mn, mut mx) = (f32::INFINITY, f32::NEG_INFINITY);
    let in_space = fills_in_space(plan);
    for y in 0..yo {
        let row = &plane[y * xo..(y + 1) * xo];
        let mut row_sum = 0f64;
        for &v in row {
            mn = mn.min(v);
            mx = mx.max(v);
        }
        if !in_space {
            for (&v, &w) in row.iter().zip(&fx.data_weight) {
                row_sum += w * v as f64;
            }
            row_sums.push(fz.data_weight[z] * (fy.data_weight[y] * row_sum));
        }
    }
    acc.min = acc.min.min(mn as f64);
    acc.max = acc.max.max(mx as f64);
    if plan.fill != BorderFill::Zero {
        let mut filled = std::mem::take(&mut acc.filled);
        fill_plane(plan, plane, &mut filled);
        if in_space {
            let nx = plan.dims[0];
            for r in filled.chunks_exact(nx) {
                row_sums.push(fz.data_weight[z] * r.iter().map(|&v| v as f64).sum::<f64>());
            }
        }
        fold_plane(&mut acc.summary, &filled, plan.dims[0], plan.dims[1], bz);
        keep_taps(plan, z, &filled, &mut acc.taps);
        acc.filled = filled;
    } else {
        // Only the input's bricks here; the zero border is added by `close_summary`.
        for y in 0..yo {
            let by = (y + b[1]) / sb[1];
            let mut x = 0;
            while x < xo {
                let bx = (x + b[0]) / sb[0];
                let xe = ((bx + 1) * sb[0] - b[0]).min(xo);
                let r = range_of(plane, xo, x..xe, y..y + 1);
                acc.summary.add([bx, by, bz], r[0]);
                acc.summary.add([bx, by, bz], r[1]);
                x = xe;
            }
        }
    }
    Ok(())
}

/// Reads the z fill's tap planes `acc` has not scanned (a rank of a distributed prep scans only
/// its own planes), so that [`close_summary`] can make the z border.
pub(crate) fn read_missing_taps(plan: &PrepPlan, reader: &mut dyn PlaneReader, acc: &mut Scan) -> Result<()> {
    let [xo, yo, _] = plan.dims_orig;
    let taps = plan.axis_fill[2].taps.clone();
    let mut plane = Vec::new();
    for (t, &tap) in taps.iter().enumerate() {
        if acc.taps[t].is_some() {
            continue;
        }
        let z = tap - plan.border[2];
        plane.resize(xo * yo, 0f32);
        reader.read_plane(z, &mut plane)?;
        check_finite(plan, z, &mut plane)?;
        let mut filled = std::mem::take(&mut acc.filled);
        fill_plane(plan, &plane, &mut filled);
        keep_taps(plan, z, &filled, &mut acc.taps);
        acc.filled = filled;
    }
    Ok(())
}

/// Adds the border to the summary of the scanned input: the zero border's 0 to every brick that
/// reaches into it, or each z border plane of a fill (the weighted sum of the tap planes, whose x
/// and y borders are filled already) folded exactly.
pub(crate) fn close_summary(plan: &PrepPlan, taps: &[Option<Vec<f32>>], summary: &mut Summary) -> Result<()> {
    let (b, sb) = (plan.border, plan.summary_brick);
    if plan.fill != BorderFill::Zero {
        let taps: Vec<&Vec<f32>> = taps
            .iter()
            .map(|t| t.as_ref().ok_or_else(|| Error::usage("prep: a tap plane of the z fill was not scanned")))
            .collect::<Result<_>>()?;
        let [nx, ny, _] = plan.dims;
        let mut acc = vec![0f64; nx * ny];
        let mut sp = vec![0f32; nx * ny];
        for g in &plan.axis_fill[2].gap {
            acc.fill(0.0);
            for (tp, &w) in taps.iter().zip(&g.w) {
                for (o, &v) in acc.iter_mut().zip(tp.iter()) {
                    *o += w * v as f64;
                }
            }
            for (o, &v) in sp.iter_mut().zip(&acc) {
                *o = v as f32;
            }
            fold_plane(summary, &sp, nx, ny, g.pos / sb[2]);
        }
        return Ok(());
    }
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
    Ok(())
}

/// Pass 0: reads every input plane once; returns range, mean of the filled stored volume,
/// non-finite count and the per-brick min/max summary of the stored volume (border included:
/// zeros, or the fill).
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
    close_summary(plan, &acc.taps, &mut acc.summary)?;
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
