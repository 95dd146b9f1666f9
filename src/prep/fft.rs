//! Passes 1 and 2 of fv-prep: the forward 3D real FFT, out of core. Pass 1 consumes input planes
//! and produces the tile-major scratch file; pass 2 consumes the scratch and produces `.fvs` tiles.
//! FFTs are rustfft/realfft forward (unnormalised); per-thread buffers come from rayon's `*_init`.

use super::{NonFinite, PrepPlan};
use crate::spectral::{signed_freq, window_factor};
use crate::store::{encode_tile, EncodedTile, FvsWriter};
use crate::volume::PlaneReader;
use crate::{interrupt, util, Error, Result, C32};
use rayon::prelude::*;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::PathBuf;
use std::sync::Arc;

use super::plan::PENCIL_BLOCK;
use realfft::RealToComplex;
use rustfft::Fft;

pub(crate) struct Ctx<'a> {
    plan: &'a PrepPlan,
    mean: f64,
    scratch: &'a File,
    scratch_dir: PathBuf,
    /// Window factors per bin: x on 0..Nx/2 (the halved axis), y and z on the signed frequency.
    wx: Vec<f32>,
    wy: Vec<f32>,
    wz: Vec<f32>,
    /// Byte offset of each scratch tile column (index tx + cx·ty); `u64::MAX` for a column this
    /// process does not hold (distributed prep: each rank's scratch has its own columns only).
    col_offset: Vec<u64>,
    r2c: Arc<dyn RealToComplex<f32>>,
    fy: Arc<dyn Fft<f32>>,
    fz: Arc<dyn Fft<f32>>,
}

impl<'a> Ctx<'a> {
    pub fn new(plan: &'a PrepPlan, mean: f64, scratch: &'a File, scratch_dir: PathBuf) -> Ctx<'a> {
        Self::for_columns(plan, mean, scratch, scratch_dir, &|_| true)
    }

    /// A context whose scratch file holds only the tile columns `c` with `holds(c)`, in column order.
    pub fn for_columns(
        plan: &'a PrepPlan,
        mean: f64,
        scratch: &'a File,
        scratch_dir: PathBuf,
        holds: &dyn Fn(usize) -> bool,
    ) -> Ctx<'a> {
        let w = plan.window;
        let [nx, ny, nz] = plan.dims;
        let wx = (0..plan.half[0]).map(|k| window_factor(w, k as i64, nx) as f32).collect();
        let wy = (0..ny).map(|b| window_factor(w, signed_freq(b, ny), ny) as f32).collect();
        let wz = (0..nz).map(|b| window_factor(w, signed_freq(b, nz), nz) as f32).collect();
        let [cx, cy, _] = plan.tile_counts;
        let mut col_offset = Vec::with_capacity(cx * cy);
        let mut off = 0u64;
        for ty in 0..cy {
            for tx in 0..cx {
                if !holds(tx + cx * ty) {
                    col_offset.push(u64::MAX);
                    continue;
                }
                col_offset.push(off);
                let (ex, ey) = Self::extent_of(plan, tx, ty);
                off += (ex * ey * nz * 8) as u64;
            }
        }
        let r2c = realfft::RealFftPlanner::<f32>::new().plan_fft_forward(nx);
        let fy = rustfft::FftPlanner::<f32>::new().plan_fft_forward(ny);
        let fz = rustfft::FftPlanner::<f32>::new().plan_fft_forward(nz);
        Ctx { plan, mean, scratch, scratch_dir, wx, wy, wz, col_offset, r2c, fy, fz }
    }

    /// Scratch byte offset of the samples of column `c` from stored plane `z` on.
    pub fn scratch_offset(&self, c: usize, z: usize) -> u64 {
        let (ex, ey) = Self::extent_of(self.plan, c % self.plan.tile_counts[0], c / self.plan.tile_counts[0]);
        self.col_offset[c] + (z * ex * ey * 8) as u64
    }

    /// The scratch file (shared by the worker threads through positioned writes and reads).
    pub fn scratch(&self) -> &File {
        self.scratch
    }

    pub fn scratch_error(&self, e: std::io::Error) -> Error {
        self.scratch_err(e)
    }

    /// (x, y) extents of scratch tile column (tx, ty).
    pub fn extent_of(plan: &PrepPlan, tx: usize, ty: usize) -> (usize, usize) {
        let ex = (plan.half[0] - tx * plan.tile[0]).min(plan.tile[0]);
        let ey = (plan.half[1] - ty * plan.tile[1]).min(plan.tile[1]);
        (ex, ey)
    }

    fn scratch_err(&self, e: std::io::Error) -> Error {
        Error::io(&self.scratch_dir, e)
    }
}

fn fft_err(plan: &PrepPlan, e: impl std::fmt::Display) -> Error {
    Error::invalid(&plan.source, format!("internal FFT error: {e}"))
}

pub(crate) struct Pass1Bufs {
    row: Vec<f32>,
    rscratch: Vec<C32>,
    block: Vec<C32>,
    yscratch: Vec<C32>,
    /// A fill made in space (`predict`): the input plane (non-finite voxels replaced) and the
    /// filled stored plane; empty otherwise.
    clean: Vec<f32>,
    filled: Vec<f32>,
}

impl Pass1Bufs {
    pub fn new(ctx: &Ctx) -> Pass1Bufs {
        let in_space = super::fills_in_space(ctx.plan);
        let [xo, yo, _] = ctx.plan.dims_orig;
        let [nx, ny, _] = ctx.plan.dims;
        Pass1Bufs {
            clean: if in_space { vec![0f32; xo * yo] } else { Vec::new() },
            filled: if in_space { vec![0f32; nx * ny] } else { Vec::new() },
            row: vec![0f32; ctx.plan.dims[0]],
            rscratch: ctx.r2c.make_scratch_vec(),
            block: vec![C32::new(0.0, 0.0); PENCIL_BLOCK * ctx.plan.dims[1]],
            yscratch: vec![C32::new(0.0, 0.0); ctx.fy.get_inplace_scratch_len()],
        }
    }
}

/// The windowed x·y spectrum `spec` (`[ky][kx]`, kx fastest) of stored plane `zs`, whose input
/// plane is `inp` when `zs` lies inside the data (padding planes are the constant −mean).
pub(crate) fn plane_spectrum(ctx: &Ctx, zs: usize, inp: &[f32], spec: &mut [C32], bufs: &mut Pass1Bufs) -> Result<()> {
    let plan = ctx.plan;
    let [xo, yo, zo] = plan.dims_orig;
    let [nx, ny, _] = plan.dims;
    let hx = plan.half[0];
    let b = plan.border;
    let mean = ctx.mean;
    let mean32 = (-mean) as f32;
    if zs < b[2] || zs >= b[2] + zo {
        // A padding plane is the constant −mean: only its DC bin is non-zero. With a fill,
        // pass 2 replaces it by the weighted sum of the tap planes (`column_tiles`).
        spec.fill(C32::new(0.0, 0.0));
        spec[0] = C32::new((-mean * (nx * ny) as f64) as f32, 0.0);
        return Ok(());
    }
    let finite = |v: f32, i: usize| -> Result<f32> {
        if v.is_finite() {
            Ok(v)
        } else if plan.nonfinite == NonFinite::Zero {
            Ok(0.0)
        } else {
            Err(Error::invalid(
                &plan.source,
                format!("non-finite voxel at ({}, {}, {}) appeared after pass 0", i % xo, i / xo, zs - b[2]),
            ))
        }
    };
    if super::fills_in_space(plan) {
        // `predict`: the stored plane filled in space (the same function as pass 0, on the
        // input's values), then each of its rows, mean-free, r2c.
        for (i, (c, &v)) in bufs.clean.iter_mut().zip(inp.iter()).enumerate() {
            *c = finite(v, i)?;
        }
        super::fill_plane(plan, &bufs.clean, &mut bufs.filled);
        for y in 0..ny {
            let row = &mut bufs.row;
            for (r, &v) in row.iter_mut().zip(&bufs.filled[y * nx..(y + 1) * nx]) {
                *r = (v as f64 - mean) as f32;
            }
            let out = &mut spec[y * hx..(y + 1) * hx];
            ctx.r2c.process_with_scratch(row, out, &mut bufs.rscratch).map_err(|e| fft_err(plan, e))?;
        }
    } else {
        for y in 0..ny {
            let out = &mut spec[y * hx..(y + 1) * hx];
            if y < b[1] || y >= b[1] + yo {
                // Zero border: the constant −mean, only its DC bin is non-zero. A fill is made
                // below from the input rows' spectra.
                out.fill(C32::new(0.0, 0.0));
                out[0] = C32::new((-mean * nx as f64) as f32, 0.0);
                continue;
            }
            let row = &mut bufs.row;
            row.fill(mean32);
            let src = &inp[(y - b[1]) * xo..(y - b[1] + 1) * xo];
            for (x, &v) in src.iter().enumerate() {
                row[b[0] + x] = (finite(v, (y - b[1]) * xo + x)? as f64 - mean) as f32;
            }
            // The fill is linear and keeps constants, so it commutes with the mean removal.
            plan.axis_fill[0].apply(row, 1);
            ctx.r2c.process_with_scratch(row, out, &mut bufs.rscratch).map_err(|e| fft_err(plan, e))?;
        }
        // y border rows: weighted sums of the input rows' x-spectra (the fill is linear).
        plan.axis_fill[1].apply(spec, hx);
    }
    // c2c along y on blocks of kx columns, then the x·y window.
    let mut k0 = 0;
    while k0 < hx {
        let nb = PENCIL_BLOCK.min(hx - k0);
        let blk = &mut bufs.block[..nb * ny];
        for y in 0..ny {
            for j in 0..nb {
                blk[j * ny + y] = spec[y * hx + k0 + j];
            }
        }
        ctx.fy.process_with_scratch(blk, &mut bufs.yscratch);
        for y in 0..ny {
            let wy = ctx.wy[y];
            for j in 0..nb {
                spec[y * hx + k0 + j] = blk[j * ny + y] * (ctx.wx[k0 + j] * wy);
            }
        }
        k0 += nb;
    }
    Ok(())
}

/// Pass 1: per z-slab of B_z stored planes, the 2D (x, y) spectrum of each plane, windowed in x and
/// y, scattered to the tile-major scratch.
pub(crate) fn pass1(reader: &mut dyn PlaneReader, ctx: &Ctx, quiet: bool) -> Result<()> {
    let plan = ctx.plan;
    let [xo, yo, zo] = plan.dims_orig;
    let [_, ny, nz] = plan.dims;
    let hx = plan.half[0];
    let b = plan.border;
    let bz = plan.slab_planes;
    let plane_in = xo * yo;
    let plane_spec = hx * ny;
    let mut slab_in = vec![0f32; bz * plane_in];
    let mut slab = vec![C32::new(0.0, 0.0); bz * plane_spec];
    let [cx, cy, _] = plan.tile_counts;
    let pb = util::progress(plan.n_slabs as u64, "pass 1 x·y", quiet);
    for s in 0..plan.n_slabs {
        interrupt::check()?;
        let z0 = s * bz;
        let z1 = (z0 + bz).min(nz);
        let nzs = z1 - z0;
        for zl in 0..nzs {
            let zs = z0 + zl;
            if zs >= b[2] && zs < b[2] + zo {
                reader.read_plane(zs - b[2], &mut slab_in[zl * plane_in..(zl + 1) * plane_in])?;
            }
        }
        slab[..nzs * plane_spec]
            .par_chunks_mut(plane_spec)
            .zip(slab_in[..nzs * plane_in].par_chunks_mut(plane_in.max(1)))
            .enumerate()
            .try_for_each_init(
                || Pass1Bufs::new(ctx),
                |bufs, (zl, (spec, inp))| -> Result<()> {
                    interrupt::check()?;
                    plane_spectrum(ctx, z0 + zl, inp, spec, bufs)
                },
            )?;
        // Scatter to scratch: one contiguous pwrite of nzs·ey·ex samples per tile column.
        let slab_ref = &slab;
        (0..cx * cy).into_par_iter().try_for_each_init(Vec::<C32>::new, |buf, c| -> Result<()> {
            let (tx, ty) = (c % cx, c / cx);
            let (ex, ey) = Ctx::extent_of(plan, tx, ty);
            let (x0, y0) = (tx * plan.tile[0], ty * plan.tile[1]);
            buf.clear();
            for zl in 0..nzs {
                for y in y0..y0 + ey {
                    let r = zl * plane_spec + y * hx;
                    buf.extend_from_slice(&slab_ref[r + x0..r + x0 + ex]);
                }
            }
            let off = ctx.col_offset[c] + (z0 * ex * ey * 8) as u64;
            ctx.scratch.write_all_at(bytemuck::cast_slice(buf), off).map_err(|e| ctx.scratch_err(e))
        })?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(())
}

pub(crate) struct Pass2Bufs {
    col: Vec<C32>,
    block: Vec<C32>,
    zscratch: Vec<C32>,
    raw: Vec<u8>,
}

impl Pass2Bufs {
    pub fn new(ctx: &Ctx) -> Pass2Bufs {
        let nz = ctx.plan.dims[2];
        Pass2Bufs {
            col: Vec::new(),
            block: vec![C32::new(0.0, 0.0); PENCIL_BLOCK * nz],
            zscratch: vec![C32::new(0.0, 0.0); ctx.fz.get_inplace_scratch_len()],
            raw: Vec::new(),
        }
    }
}

/// Tile column `c` read from the scratch, transformed along z (windowed) and encoded into its
/// bricks, in file order.
pub(crate) fn column_tiles(ctx: &Ctx, c: usize, bufs: &mut Pass2Bufs) -> Result<Vec<EncodedTile>> {
    let plan = ctx.plan;
    let nz = plan.dims[2];
    let [cx, _, cz] = plan.tile_counts;
    let (tx, ty) = (c % cx, c / cx);
    let (ex, ey) = Ctx::extent_of(plan, tx, ty);
    let area = ex * ey;
    bufs.col.clear();
    bufs.col.resize(area * nz, C32::new(0.0, 0.0));
    ctx.scratch
        .read_exact_at(bytemuck::cast_slice_mut(&mut bufs.col), ctx.col_offset[c])
        .map_err(|e| ctx.scratch_err(e))?;
    let col = &mut bufs.col;
    // z border planes of the column: weighted sums of its tap planes (x·y spectra, windowed in
    // x·y, which commutes with the z fill).
    plan.axis_fill[2].apply(col, area);
    let mut p0 = 0;
    while p0 < area {
        let nb = PENCIL_BLOCK.min(area - p0);
        let blk = &mut bufs.block[..nb * nz];
        for z in 0..nz {
            for j in 0..nb {
                blk[j * nz + z] = col[z * area + p0 + j];
            }
        }
        ctx.fz.process_with_scratch(blk, &mut bufs.zscratch);
        for z in 0..nz {
            let w = ctx.wz[z];
            for j in 0..nb {
                col[z * area + p0 + j] = blk[j * nz + z] * w;
            }
        }
        p0 += nb;
    }
    // [z][ty][tx] with the tile's own x, y extents is exactly the brick layout.
    let mut tiles = Vec::with_capacity(cz);
    for tz in 0..cz {
        let zlo = tz * plan.tile[2];
        let zhi = (zlo + plan.tile[2]).min(nz);
        tiles.push(encode_tile(&col[zlo * area..zhi * area], plan.compression, &mut bufs.raw, &ctx.scratch_dir)?);
    }
    Ok(tiles)
}

/// Pass 2: per tile column, the c2c along z (windowed), encoded into its bricks; columns are
/// processed in parallel batches and written in file order. Returns (raw, stored) tile bytes.
pub(crate) fn pass2(ctx: &Ctx, writer: &mut FvsWriter, quiet: bool) -> Result<(u64, u64)> {
    let plan = ctx.plan;
    let nz = plan.dims[2];
    let [cx, cy, _] = plan.tile_counts;
    let n_cols = cx * cy;
    let batch = plan.threads.max(1);
    let pb = util::progress(n_cols as u64, "pass 2 z", quiet);
    let (mut raw_total, mut stored_total) = (0u64, 0u64);
    let mut start = 0;
    while start < n_cols {
        interrupt::check()?;
        let end = (start + batch).min(n_cols);
        let cols: Vec<Result<Vec<EncodedTile>>> = (start..end)
            .into_par_iter()
            .map_init(
                || Pass2Bufs::new(ctx),
                |bufs, c| -> Result<Vec<EncodedTile>> {
                    interrupt::check()?;
                    column_tiles(ctx, c, bufs)
                },
            )
            .collect();
        for (i, r) in cols.into_iter().enumerate() {
            let tiles = r?;
            let c = start + i;
            let (ex, ey) = Ctx::extent_of(plan, c % cx, c / cx);
            raw_total += (ex * ey * nz * 8) as u64;
            for t in &tiles {
                stored_total += t.bytes.len() as u64;
                writer.write_tile(t)?;
            }
        }
        pb.inc((end - start) as u64);
        start = end;
    }
    pb.finish_and_clear();
    Ok((raw_total, stored_total))
}
