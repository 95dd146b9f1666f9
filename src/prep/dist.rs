//! Distributed fv-prep: the three passes of [`super::run`] split across the ranks of a
//! [`Comm`], writing the byte-identical `.fvs` file.
//!
//! Consumes a `PlaneReader` per rank (every rank opens the input; a shared file system is
//! assumed) and the one-process [`PrepPlan`]; produces the `.fvs` file at `out`, committed by rank
//! 0 after every rank wrote its tiles. Per pass:
//! - pass 0 (scan): rank r scans the input planes `split(zo, P, r)`; the row sums reach rank 0
//!   in rank order and are added there in the one-process (z, y) order, so the mean has the same
//!   bits; min/max, counts and the brick summary are exact reductions;
//! - pass 1 (x·y by slabs): rank r transforms the stored planes `split(nz, P, r)` in slabs of
//!   B_z planes; after each slab an all-to-all (the transpose of a distributed FFT) sends every
//!   tile column's share of the slab to the column's pass-2 owner, which writes it into its own
//!   scratch file (per rank, unlinked from the start);
//! - pass 2 (z by pencils): columns are dealt in blocks of `block` per rank in file order, so
//!   each round's tiles are contiguous in the file: the ranks transform and encode their block,
//!   rank 0 enters the round's tiles into the index (offsets follow from the stored lengths) and
//!   broadcasts the offsets, and every rank writes its own tiles into the output's temporary file.
//!   Rank 0 then writes index, summary and header, verifies and renames the file.
//!
//! Every step is a status-carrying collective: a failing rank (bad voxel, I/O, budget, signal)
//! ends all ranks at the same step, and rank 0's temporary output is removed as it unwinds.
//! Because each plane and each column is transformed by the same functions as in one process
//! (`fft::plane_spectrum`, `fft::column_tiles`), the bytes do not depend on P.

use super::fft::{self, Ctx, Pass1Bufs, Pass2Bufs};
use super::{
    close_summary, dir_of, free_space, read_missing_taps, scan_plane, PrepOptions, PrepPlan, PrepReport, Scan,
};
use crate::dist::{split, Comm};
use crate::store::{EncodedTile, FvsWriter, Summary};
use crate::volume::{PlaneReader, VolumeMeta};
use crate::{interrupt, util, Error, Result, C32};
use rayon::prelude::*;
use std::fmt;
use std::fs::File;
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The one-process plan plus what each rank does and holds.
#[derive(Clone, Debug, PartialEq)]
pub struct DistPrepPlan {
    /// The one-process plan (tile shape, sizes); its `slab_planes` is the distributed B_z.
    pub base: PrepPlan,
    pub ranks: usize,
    pub rank: usize,
    /// Input planes this rank scans in pass 0.
    pub scan_planes: Range<usize>,
    /// Stored planes this rank transforms in pass 1.
    pub planes: Range<usize>,
    /// Pass-1 exchange rounds (the same on every rank: the largest share in slabs).
    pub rounds1: usize,
    /// Pass-2 tile columns per rank per round, and the rounds.
    pub block: usize,
    pub rounds2: usize,
    /// Planned peak bytes of each pass on the busiest rank (the exchange buffers included).
    pub mem_pass: [u64; 3],
    /// Bytes one rank sends to the others in pass 1 at most (all rounds), for the docs' model.
    pub exchange_bytes: u64,
    /// This rank's scratch file size.
    pub scratch_bytes: u64,
}

impl DistPrepPlan {
    /// Plans rank `rank` of `ranks`: the tile shape of the one-process plan for the same options
    /// (so the file is the same), a slab size B_z that fits the exchange buffers in `opts.mem`.
    pub fn new(meta: &VolumeMeta, opts: &PrepOptions, ranks: usize, rank: usize) -> Result<DistPrepPlan> {
        if ranks == 0 || rank >= ranks {
            return Err(Error::usage(format!("rank {rank} of {ranks} ranks")));
        }
        let one = PrepPlan::new(meta, opts)?;
        let [_, _, zo] = one.dims_orig;
        let [_, ny, nz] = one.dims;
        let plane_spec = (one.half[0] * ny * 8) as u64;
        let n_cols = one.tile_counts[0] * one.tile_counts[1];
        let block = one.threads.max(1);
        let rounds2 = n_cols.div_ceil(ranks * block).max(1);
        let owner = |c: usize| (c / block) % ranks;
        let area = |c: usize| {
            let (ex, ey) = Ctx::extent_of(&one, c % one.tile_counts[0], c / one.tile_counts[0]);
            (ex * ey) as u64
        };
        let mut own_area = vec![0u64; ranks];
        for c in 0..n_cols {
            own_area[owner(c)] += area(c);
        }
        let max_area = *own_area.iter().max().expect("ranks ≥ 1");
        let most_planes = split(nz, ranks, 0).len() as u64;
        let most_scan = split(zo, ranks, 0).len() as u64;
        let s_bytes = Summary::bytes_for(one.dims, one.summary_brick);
        // Pass 0: own row sums, the one message being folded at rank 0, and a received summary.
        // (With a fill made in space, `predict`, a plane's row sums are its ny stored rows.)
        let rows = most_scan * ny as u64 * 8;
        let pass0 = one.mem_pass[0] + 2 * (rows + 24) + 2 * s_bytes;
        // Pass 1 with B_z planes: the one-process slab and per-thread buffers, the packed send
        // buffer (the slab's spectrum) and the received pieces (every rank's slab × own columns).
        let exchange = |bz: u64| bz * plane_spec + ranks as u64 * bz * max_area * 8;
        let pass1_at = |p: &PrepPlan| p.mem_pass[1] + exchange(p.slab_planes as u64);
        let cap = opts.max_slab_planes.unwrap_or(nz).clamp(1, nz).min(most_planes.max(1) as usize);
        let fits = |bz: usize| -> Result<Option<PrepPlan>> {
            let p = PrepPlan::new(meta, &PrepOptions { max_slab_planes: Some(bz), ..opts.clone() })?;
            Ok((p.tile == one.tile && pass1_at(&p) <= opts.mem).then_some(p))
        };
        let mut base = match fits(1)? {
            Some(p) => p,
            None => {
                let p = PrepPlan::new(meta, &PrepOptions { max_slab_planes: Some(1), ..opts.clone() })?;
                return Err(Error::budget(
                    "distributed fv-prep pass 1 (one z-plane per slab and its all-to-all exchange)",
                    pass1_at(&p),
                    opts.mem,
                ));
            }
        };
        let (mut lo, mut hi) = (base.slab_planes.max(1), cap);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            match fits(mid)? {
                Some(p) if p.slab_planes == mid => {
                    lo = mid;
                    base = p;
                }
                _ => hi = mid - 1,
            }
        }
        let bz = base.slab_planes;
        base.n_slabs = nz.div_ceil(bz);
        let index_bytes = (one.tile_counts.iter().product::<usize>() * 24) as u64;
        let pass2 = one.mem_pass[2] + index_bytes + (ranks * block * one.tile_counts[2] * 16) as u64;
        let planes = split(nz, ranks, rank);
        let scratch_bytes = own_area[rank] * nz as u64 * 8;
        Ok(DistPrepPlan {
            mem_pass: [pass0, pass1_at(&base), pass2],
            exchange_bytes: most_planes * plane_spec,
            scan_planes: split(zo, ranks, rank),
            rounds1: (most_planes as usize).div_ceil(bz).max(1),
            planes,
            block,
            rounds2,
            scratch_bytes,
            ranks,
            rank,
            base,
        })
    }

    /// The rank that transforms tile column `c` in pass 2 (and receives its slab pieces).
    pub fn owner(&self, c: usize) -> usize {
        (c / self.block) % self.ranks
    }

    fn n_cols(&self) -> usize {
        self.base.tile_counts[0] * self.base.tile_counts[1]
    }

    /// Columns of rank `q` in pass-2 round `k`.
    fn round_columns(&self, k: usize, q: usize) -> Range<usize> {
        let s = ((k * self.ranks + q) * self.block).min(self.n_cols());
        s..(s + self.block).min(self.n_cols())
    }

    /// Stored planes rank `q` transforms in pass-1 round `k`.
    fn round_planes(&self, k: usize, q: usize) -> Range<usize> {
        let r = split(self.base.dims[2], self.ranks, q);
        let bz = self.base.slab_planes;
        let s = (r.start + k * bz).min(r.end);
        s..(s + bz).min(r.end)
    }
}

impl fmt::Display for DistPrepPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.base)?;
        writeln!(
            f,
            "  ranks        {} (this is rank {}): scans input planes {:?}, transforms stored planes {:?}",
            self.ranks, self.rank, self.scan_planes, self.planes
        )?;
        writeln!(
            f,
            "  exchange     {} rounds of ≤ {} planes, ≤ {} sent per rank; pass 2 {} rounds of {} columns per rank",
            self.rounds1,
            self.base.slab_planes,
            util::format_bytes(self.exchange_bytes),
            self.rounds2,
            self.block
        )?;
        write!(
            f,
            "  memory/rank  pass 0 {}, pass 1 {}, pass 2 {} (budget {}); scratch {}",
            util::format_bytes(self.mem_pass[0]),
            util::format_bytes(self.mem_pass[1]),
            util::format_bytes(self.mem_pass[2]),
            util::format_bytes(self.base.mem),
            util::format_bytes(self.scratch_bytes)
        )
    }
}

fn f64s(bytes: &[u8]) -> impl Iterator<Item = f64> + '_ {
    bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
}

fn put(v: &mut Vec<u8>, x: f64) {
    v.extend_from_slice(&x.to_le_bytes());
}

/// The statistics of pass 0, as every rank learns them.
struct Stats {
    min: f64,
    max: f64,
    mean: f64,
    replaced: u64,
    summary: Option<Summary>,
}

fn pass0(comm: &Comm, reader: &mut dyn PlaneReader, dp: &DistPrepPlan) -> Result<Stats> {
    let plan = &dp.base;
    let [xo, yo, _] = plan.dims_orig;
    let mut acc = Scan::new(plan);
    let scanned = (|| -> Result<Vec<u8>> {
        let mut plane = vec![0f32; xo * yo];
        let mut rows = Vec::with_capacity(yo);
        let mut msg = Vec::with_capacity(24 + dp.scan_planes.len() * yo * 8 + 1);
        msg.resize(24, 0);
        for z in dp.scan_planes.clone() {
            interrupt::check()?;
            reader.read_plane(z, &mut plane)?;
            scan_plane(plan, z, &mut plane, &mut acc, &mut rows)?;
            for &r in &rows {
                put(&mut msg, r);
            }
        }
        msg[0..8].copy_from_slice(&acc.min.to_le_bytes());
        msg[8..16].copy_from_slice(&acc.max.to_le_bytes());
        msg[16..24].copy_from_slice(&acc.replaced.to_le_bytes());
        Ok(msg)
    })();
    // Row sums folded at rank 0 in rank order = the one-process (z, y) order.
    let (mut sum, mut min, mut max, mut replaced) = (0f64, f64::INFINITY, f64::NEG_INFINITY, 0u64);
    comm.reduce_ordered(0, scanned, &mut |_, m| {
        min = min.min(f64::from_le_bytes(m[0..8].try_into().expect("8")));
        max = max.max(f64::from_le_bytes(m[8..16].try_into().expect("8")));
        replaced += u64::from_le_bytes(m[16..24].try_into().expect("8"));
        for r in f64s(&m[24..]) {
            sum += r;
        }
        Ok(())
    })?;
    let mut summary = Summary::new(plan.dims, plan.summary_brick);
    comm.reduce_ordered(0, Ok(acc.summary.encode()), &mut |_, m| {
        if m.len() != summary.minmax.len() * 8 {
            return Err(Error::usage("dist: summary of another rank has the wrong size"));
        }
        for (s, c) in summary.minmax.iter_mut().zip(m.chunks_exact(8)) {
            s[0] = s[0].min(f32::from_le_bytes(c[0..4].try_into().expect("4")));
            s[1] = s[1].max(f32::from_le_bytes(c[4..8].try_into().expect("4")));
        }
        Ok(())
    })?;
    // Rank 0 adds the border: with a fill it reads the z fill's tap planes other ranks scanned.
    let closed = if comm.is_root() {
        read_missing_taps(plan, reader, &mut acc).and_then(|()| close_summary(plan, &acc.taps, &mut summary))
    } else {
        Ok(())
    };
    let n: f64 = plan.dims.iter().map(|&d| d as f64).product();
    let msg = closed.map(|()| {
        let mut msg = Vec::with_capacity(33);
        for x in [min, max, sum / n, replaced as f64] {
            put(&mut msg, x);
        }
        msg
    });
    let msg = comm.broadcast(0, msg)?;
    let v: Vec<f64> = f64s(&msg).collect();
    let summary = comm.is_root().then_some(summary);
    Ok(Stats { min: v[0], max: v[1], mean: v[2], replaced: v[3] as u64, summary })
}

/// Pass 1: slabs of this rank's planes, transformed and exchanged round by round.
/// Returns this rank's pending local failure (a scratch write after the last exchange), which the
/// caller carries to the next collective.
fn pass1(
    comm: &Comm,
    pool: &rayon::ThreadPool,
    reader: &mut dyn PlaneReader,
    ctx: &Ctx,
    dp: &DistPrepPlan,
) -> Result<Result<()>> {
    let plan = &dp.base;
    let [xo, yo, zo] = plan.dims_orig;
    let [_, ny, _] = plan.dims;
    let hx = plan.half[0];
    let (b, bz, p) = (plan.border, plan.slab_planes, dp.ranks);
    let [cx, _, _] = plan.tile_counts;
    let (plane_in, plane_spec) = (xo * yo, hx * ny);
    let columns_of = |q: usize| (0..dp.n_cols()).filter(move |&c| dp.owner(c) == q);
    let mut slab_in = vec![0f32; bz * plane_in];
    let mut slab = vec![C32::new(0.0, 0.0); bz * plane_spec];
    let mut carried = Ok(());
    for k in 0..dp.rounds1 {
        let zr = dp.round_planes(k, dp.rank);
        let packed = carried.and_then(|()| -> Result<(Vec<u8>, Vec<usize>)> {
            interrupt::check()?;
            let nzs = zr.len();
            for (zl, zs) in zr.clone().enumerate() {
                if zs >= b[2] && zs < b[2] + zo {
                    reader.read_plane(zs - b[2], &mut slab_in[zl * plane_in..(zl + 1) * plane_in])?;
                }
            }
            // MPI is called from this (the main) thread only; the pool computes.
            pool.install(|| {
                slab[..nzs * plane_spec]
                    .par_chunks_mut(plane_spec)
                    .zip(slab_in[..nzs * plane_in].par_chunks(plane_in.max(1)))
                    .enumerate()
                    .try_for_each_init(
                        || Pass1Bufs::new(ctx),
                        |bufs, (zl, (spec, inp))| -> Result<()> {
                            interrupt::check()?;
                            fft::plane_spectrum(ctx, zr.start + zl, inp, spec, bufs)
                        },
                    )
            })?;
            // Pack for each destination its columns, each as [z][ty][tx] (the scratch layout).
            let mut send = Vec::with_capacity(nzs * plane_spec * 8);
            let mut counts = vec![0usize; p];
            for (q, count) in counts.iter_mut().enumerate() {
                let before = send.len();
                for c in columns_of(q) {
                    let (ex, ey) = Ctx::extent_of(plan, c % cx, c / cx);
                    let (x0, y0) = ((c % cx) * plan.tile[0], (c / cx) * plan.tile[1]);
                    for zl in 0..nzs {
                        for y in y0..y0 + ey {
                            let r = zl * plane_spec + y * hx + x0;
                            send.extend_from_slice(bytemuck::cast_slice(&slab[r..r + ex]));
                        }
                    }
                }
                *count = send.len() - before;
            }
            Ok((send, counts))
        });
        let (recv, counts) = comm.all_to_all(packed)?;
        // Unpack: from rank r, for each own column, its planes of round k → own scratch.
        let mut off = 0usize;
        let mut pieces = Vec::new();
        for (r, &n) in counts.iter().enumerate() {
            let zr = dp.round_planes(k, r);
            let start = off;
            for c in columns_of(dp.rank) {
                let (ex, ey) = Ctx::extent_of(plan, c % cx, c / cx);
                let len = zr.len() * ex * ey * 8;
                if len > 0 {
                    pieces.push((off, len, ctx.scratch_offset(c, zr.start)));
                }
                off += len;
            }
            if off - start != n {
                return Err(Error::usage(format!(
                    "dist: rank {r} sent {n} bytes for round {k}, expected {}",
                    off - start
                )));
            }
        }
        // A write error travels with the next collective (the next round, or pass 2's first).
        carried = pool
            .install(|| {
                pieces.par_iter().try_for_each(|&(o, len, at)| ctx.scratch().write_all_at(&recv[o..o + len], at))
            })
            .map_err(|e| ctx.scratch_error(e));
    }
    Ok(carried)
}

/// (len, crc) of each tile, for the all-gather of a round.
fn sizes_msg(cols: &[Vec<EncodedTile>]) -> Vec<u8> {
    let mut v = Vec::new();
    for t in cols.iter().flatten() {
        v.extend_from_slice(&(t.bytes.len() as u64).to_le_bytes());
        v.extend_from_slice(&u64::from(t.crc).to_le_bytes());
    }
    v
}

/// Pass 2: rounds of `block` columns per rank; returns (raw, stored) bytes of this rank's tiles.
#[allow(clippy::too_many_arguments)]
fn pass2(
    comm: &Comm,
    pool: &rayon::ThreadPool,
    ctx: &Ctx,
    dp: &DistPrepPlan,
    mut writer: Option<&mut FvsWriter>,
    out_file: &File,
    out_path: &Path,
    mut carried: Result<()>,
) -> Result<(u64, u64)> {
    let plan = &dp.base;
    let nz = plan.dims[2];
    let [cx, _, _] = plan.tile_counts;
    let (mut raw, mut stored) = (0u64, 0u64);
    for k in 0..dp.rounds2 {
        let mine = dp.round_columns(k, dp.rank);
        let tiles: Result<Vec<Vec<EncodedTile>>> = carried.and_then(|()| {
            interrupt::check()?;
            pool.install(|| {
                mine.clone()
                    .into_par_iter()
                    .map_init(
                        || Pass2Bufs::new(ctx),
                        |bufs, c| {
                            interrupt::check()?;
                            fft::column_tiles(ctx, c, bufs)
                        },
                    )
                    .collect()
            })
        });
        let tiles = comm.check(tiles)?;
        let sizes = comm.all_gather(Ok(sizes_msg(&tiles)))?;
        // Rank 0 enters the round's tiles (rank order = file order) and hands out the offsets.
        let offsets = writer.as_deref_mut().map(|w| -> Result<Vec<u8>> {
            let mut o = Vec::new();
            for m in &sizes {
                for e in m.chunks_exact(16) {
                    let len = u64::from_le_bytes(e[0..8].try_into().expect("8"));
                    let crc = u64::from_le_bytes(e[8..16].try_into().expect("8")) as u32;
                    o.extend_from_slice(&w.record_tile(len, crc)?.to_le_bytes());
                }
            }
            Ok(o)
        });
        let offsets = comm.broadcast(0, offsets.unwrap_or_else(|| Ok(Vec::new())))?;
        let first: usize = sizes[..dp.rank].iter().map(|m| m.len() / 16).sum();
        let mut at = offsets.chunks_exact(8).skip(first).map(|c| u64::from_le_bytes(c.try_into().expect("8")));
        carried = (|| -> Result<()> {
            for (c, col) in mine.clone().zip(&tiles) {
                let (ex, ey) = Ctx::extent_of(plan, c % cx, c / cx);
                raw += (ex * ey * nz * 8) as u64;
                for t in col {
                    let off = at.next().ok_or_else(|| Error::usage("dist: missing tile offset"))?;
                    out_file.write_all_at(&t.bytes, off).map_err(|e| Error::io(out_path, e))?;
                    stored += t.bytes.len() as u64;
                }
            }
            Ok(())
        })();
    }
    comm.agree(carried)?;
    Ok((raw, stored))
}

/// Runs a distributed prep on every rank of `comm` (each with its own `reader` of the same input
/// and the same `opts`). Only rank 0 creates, verifies and renames the output; on any rank's
/// failure every rank returns an error and nothing appears at `out`. Returns rank 0's report
/// (other ranks: their own tile and scratch counts).
pub fn run(
    comm: &Comm,
    reader: &mut dyn PlaneReader,
    opts: &PrepOptions,
    out: &Path,
    quiet: bool,
) -> Result<PrepReport> {
    let t0 = Instant::now();
    // Plans are pure and equal on every rank; agreeing still gives one message if they are not.
    let dp = comm.check(DistPrepPlan::new(reader.meta(), opts, comm.size(), comm.rank()))?;
    let plan = &dp.base;
    let out_dir = dir_of(out);
    let scratch_dir = plan.scratch_dir.clone().unwrap_or_else(|| out_dir.clone());
    let setup = (|| -> Result<File> {
        let need = dp.scratch_bytes + if comm.is_root() { plan.output_bytes_max } else { 0 };
        let have = free_space(&scratch_dir)?;
        if have < need {
            return Err(Error::io(
                &scratch_dir,
                std::io::Error::other(format!(
                    "not enough free disk space for this rank's scratch{}: need {}, have {}",
                    if comm.is_root() { " and the output" } else { "" },
                    util::format_bytes(need),
                    util::format_bytes(have)
                )),
            ));
        }
        tempfile::tempfile_in(&scratch_dir).map_err(|e| Error::io(&scratch_dir, e))
    })();
    let scratch = comm.check(setup)?;
    let pool = util::thread_pool(plan.threads)?;

    let stats = pass0(comm, reader, &dp)?;
    let t1 = Instant::now();
    let ctx = Ctx::for_columns(plan, stats.mean, &scratch, scratch_dir.clone(), &|c| dp.owner(c) == comm.rank());
    let carried = pass1(comm, &pool, reader, &ctx, &dp)?;
    let t2 = Instant::now();

    // Rank 0 creates the temporary output; the others open it by name (shared file system).
    let created = match stats.summary {
        Some(summary) => {
            let mut header = plan.header_template();
            header.value_min = stats.min;
            header.value_max = stats.max;
            header.mean = stats.mean;
            header.nonfinite_replaced = stats.replaced;
            FvsWriter::create(out, header, summary).map(Some)
        }
        None => Ok(None),
    };
    let mut writer = comm.check(created)?;
    let name = writer.as_ref().map(|w| w.temp_path().as_os_str().as_encoded_bytes().to_vec()).unwrap_or_default();
    let name = comm.broadcast(0, Ok(name))?;
    let tmp = PathBuf::from(String::from_utf8_lossy(&name).into_owned());
    let opened = carried.and_then(|()| File::options().write(true).open(&tmp).map_err(|e| Error::io(&tmp, e)));
    let out_file = comm.check(opened)?;
    let file = &out_file;
    let (raw, stored) = pass2(comm, &pool, &ctx, &dp, writer.as_mut(), file, out, Ok(()))?;
    drop(scratch);
    drop(out_file);
    let t3 = Instant::now();
    let finished = match writer {
        Some(w) => w.finish(),
        None => Ok(0),
    };
    let bytes_written = comm.check(finished)?;
    let t4 = Instant::now();
    let secs = |a: Instant, b: Instant| (b - a).as_secs_f64();
    if !quiet && comm.is_root() {
        eprintln!(
            "fv-prep: {} ranks ({}), {} sent by this rank",
            comm.size(),
            comm.transport_name(),
            util::format_bytes(comm.bytes_sent())
        );
    }
    Ok(PrepReport {
        bytes_read: plan.bytes_read,
        scratch_written: dp.scratch_bytes,
        scratch_read: dp.scratch_bytes,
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
