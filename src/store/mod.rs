//! The `.fvs` half-spectrum file (docs/FORMAT.md): header, brick index, checksums, optional zstd,
//! spatial min/max summaries. Consumes files written by [`FvsWriter`] (from `prep`); produces
//! half-spectrum boxes for the renderer's K stage. [`Fvs::open`] validates everything before
//! trusting a single offset (header, index and summary through a read-only map that lives only
//! during `open`; tiles with pread); `mmap.rs` holds the only unsafe code.

pub mod header;
pub mod mmap;
pub mod writer;

pub use header::{FvsHeader, TileEntry};
pub use writer::{encode_tile, write_spectrum, EncodedTile, FvsWriter};

use crate::{Error, Result, C32};
use header::{Layout, ALIGN, HEADER_LEN, INDEX_ENTRY_LEN};
use mmap::MappedFile;
use std::fs::File;
use std::path::{Path, PathBuf};

/// Per-brick min/max of the padded spatial volume (original units, padding voxels count as 0, before
/// mean removal and window), bricks of `brick` stored voxels, `counts` bricks per axis, x fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub brick: [usize; 3],
    pub counts: [usize; 3],
    pub minmax: Vec<[f32; 2]>,
}

impl Summary {
    /// An empty summary (min = +inf, max = −inf everywhere) of `dims` stored voxels.
    pub fn new(dims: [usize; 3], brick: [usize; 3]) -> Summary {
        let counts = [0, 1, 2].map(|a| dims[a].div_ceil(brick[a]));
        Summary { brick, counts, minmax: vec![[f32::INFINITY, f32::NEG_INFINITY]; counts.iter().product()] }
    }

    pub fn brick_index(&self, b: [usize; 3]) -> usize {
        b[0] + self.counts[0] * (b[1] + self.counts[1] * b[2])
    }

    /// Folds a value into brick b.
    pub fn add(&mut self, b: [usize; 3], v: f32) {
        let i = self.brick_index(b);
        let m = &mut self.minmax[i];
        m[0] = m[0].min(v);
        m[1] = m[1].max(v);
    }

    /// min/max over bricks overlapping the stored-voxel box [lo, hi); None if the box is empty (or
    /// lies wholly outside the volume).
    pub fn range_in_box(&self, lo: [usize; 3], hi: [usize; 3]) -> Option<[f32; 2]> {
        let mut b0 = [0; 3];
        let mut b1 = [0; 3];
        for a in 0..3 {
            let h = hi[a].min(self.counts[a].saturating_mul(self.brick[a]));
            if lo[a] >= h {
                return None;
            }
            b0[a] = lo[a] / self.brick[a];
            b1[a] = (h - 1) / self.brick[a];
        }
        let mut r = [f32::INFINITY, f32::NEG_INFINITY];
        for z in b0[2]..=b1[2] {
            for y in b0[1]..=b1[1] {
                for x in b0[0]..=b1[0] {
                    let m = self.minmax[self.brick_index([x, y, z])];
                    r[0] = r[0].min(m[0]);
                    r[1] = r[1].max(m[1]);
                }
            }
        }
        Some(r)
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.minmax.len() * 8);
        for m in &self.minmax {
            out.extend_from_slice(&m[0].to_le_bytes());
            out.extend_from_slice(&m[1].to_le_bytes());
        }
        out
    }

    fn decode(brick: [usize; 3], counts: [usize; 3], bytes: &[u8]) -> Summary {
        let minmax = bytes
            .chunks_exact(8)
            .map(|c| {
                [f32::from_le_bytes(c[0..4].try_into().expect("4")), f32::from_le_bytes(c[4..8].try_into().expect("4"))]
            })
            .collect();
        Summary { brick, counts, minmax }
    }

    /// Bytes of the summary in memory and on disk.
    pub fn bytes_for(dims: [usize; 3], brick: [usize; 3]) -> u64 {
        (0..3).map(|a| dims[a].div_ceil(brick[a]) as u64).product::<u64>() * 8
    }
}

/// An open, validated `.fvs` file.
pub struct Fvs {
    path: PathBuf,
    file: File,
    header: FvsHeader,
    layout: Layout,
    index: Vec<TileEntry>,
    summary: Summary,
    /// Stored tile bytes read so far (every pread of a tile), for the bytes-read figures.
    read: std::sync::atomic::AtomicU64,
}

impl Fvs {
    /// Opens and validates `path`: magic, version, endianness, header CRC, every size (checked
    /// arithmetic), the index and summary (offsets within the real file, CRCs), and every tile entry
    /// (alignment, order, length bounds) before any offset is used.
    pub fn open(path: &Path) -> Result<Fvs> {
        // O_NONBLOCK: opening a FIFO returns at once (a blocked open would ignore Ctrl-C) and is
        // then refused below with the other non-regular files; it has no effect on regular files.
        let file = {
            use std::os::unix::fs::OpenOptionsExt;
            std::fs::OpenOptions::new()
                .read(true)
                .custom_flags(libc::O_NONBLOCK)
                .open(path)
                .map_err(|e| Error::io(path, e))?
        };
        let md = file.metadata().map_err(|e| Error::io(path, e))?;
        let bad = |what: String| Error::invalid(path, what);
        if !md.is_file() {
            let kind = if md.is_dir() { "a directory" } else { "not a regular file (FIFO, socket or device)" };
            return Err(bad(format!("is {kind}; expected an .fvs file written by fv-prep")));
        }
        let real_len = md.len();
        if real_len < HEADER_LEN as u64 {
            return Err(bad(format!("file is {real_len} bytes, shorter than the {HEADER_LEN}-byte .fvs header")));
        }
        let map_len = usize::try_from(real_len).map_err(|_| bad("file too large to map".into()))?;
        let map = MappedFile::map(&file, map_len).map_err(|e| Error::io(path, e))?;
        let head = map.get(0, HEADER_LEN).ok_or_else(|| bad("cannot read header".into()))?;
        let (header, layout) = header::decode_header(path, head)?;
        map.release(0, HEADER_LEN);
        if layout.file_len != real_len {
            return Err(bad(format!(
                "file is {real_len} bytes but its header says {} (truncated or appended to)",
                layout.file_len
            )));
        }
        let n_tiles = header.num_tiles() as u64;
        let n_summary = header.summary_counts().iter().map(|&c| c as u64).product::<u64>();
        let want_index = n_tiles.checked_mul(INDEX_ENTRY_LEN as u64);
        let want_summary = n_summary.checked_mul(8);
        if want_index != Some(layout.index_len) {
            return Err(bad(format!("index length {} does not match {n_tiles} tiles", layout.index_len)));
        }
        if want_summary != Some(layout.summary_len) {
            return Err(bad(format!("summary length {} does not match {n_summary} bricks", layout.summary_len)));
        }
        let within = |off: u64, len: u64, what: &str| -> Result<(usize, usize)> {
            match off.checked_add(len) {
                Some(end) if off >= HEADER_LEN as u64 && end <= real_len => Ok((off as usize, len as usize)),
                _ => Err(bad(format!("{what} [{off}, +{len}) lies outside the {real_len}-byte file"))),
            }
        };
        let (io, il) = within(layout.index_offset, layout.index_len, "index")?;
        let (so, sl) = within(layout.summary_offset, layout.summary_len, "summary")?;
        if layout.data_offset % ALIGN != 0 || layout.data_offset < (io + il).max(so + sl) as u64 {
            return Err(bad(format!("data offset {} is misaligned or overlaps the index", layout.data_offset)));
        }
        let index_bytes = map.get(io, il).ok_or_else(|| bad("index out of range".into()))?;
        if crc32fast::hash(index_bytes) != layout.index_crc {
            return Err(bad("index checksum mismatch".into()));
        }
        let index = header::decode_index(index_bytes);
        map.release(io, il);
        let summary_bytes = map.get(so, sl).ok_or_else(|| bad("summary out of range".into()))?;
        if crc32fast::hash(summary_bytes) != layout.summary_crc {
            return Err(bad("summary checksum mismatch".into()));
        }
        let summary = Summary::decode(header.summary_brick, header.summary_counts(), summary_bytes);
        map.release(so, sl);
        if summary.minmax.iter().any(|m| !(m[0] <= m[1])) {
            return Err(bad("summary holds a reversed or NaN range".into()));
        }
        // Tiles: aligned, in file order, inside the file, with plausible lengths.
        let mut prev_end = layout.data_offset;
        for (i, e) in index.iter().enumerate() {
            let t = header.tile_coords(i);
            let raw = header.tile_raw_len(t) as u64;
            let ok_len = if header.compression == 0 {
                e.len == raw
            } else {
                e.len > 0 && e.len <= zstd::zstd_safe::compress_bound(raw as usize) as u64
            };
            if !ok_len {
                return Err(bad(format!("tile {t:?} (#{i}): stored length {} is impossible (raw {raw})", e.len)));
            }
            if e.offset % ALIGN != 0 || e.offset < prev_end {
                return Err(bad(format!("tile {t:?} (#{i}): offset {} misaligned or overlapping", e.offset)));
            }
            match e.offset.checked_add(e.len) {
                Some(end) if end <= real_len => prev_end = end,
                _ => return Err(bad(format!("tile {t:?} (#{i}): [{}, +{}) lies outside the file", e.offset, e.len))),
            }
        }
        Ok(Fvs { path: path.to_path_buf(), file, header, layout, index, summary, read: Default::default() })
    }

    pub fn header(&self) -> &FvsHeader {
        &self.header
    }

    /// Stored tile bytes this handle has read (pread) since it was opened.
    pub fn bytes_read(&self) -> u64 {
        self.read.load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn summary(&self) -> &Summary {
        &self.summary
    }

    /// The index entry of tile t (file-order coordinates as in [`FvsHeader::tile_index`]).
    pub fn tile_entry(&self, t: [usize; 3]) -> Option<&TileEntry> {
        let c = self.header.tile_counts();
        if (0..3).any(|a| t[a] >= c[a]) {
            return None;
        }
        self.index.get(self.header.tile_index(t))
    }

    /// File length (as validated at open).
    pub fn file_len(&self) -> u64 {
        self.layout.file_len
    }

    fn check_len(&self) -> Result<()> {
        let now = self.file.metadata().map_err(|e| Error::io(&self.path, e))?.len();
        if now != self.layout.file_len {
            return Err(Error::invalid(
                &self.path,
                format!("file changed size since it was opened ({} → {now} bytes)", self.layout.file_len),
            ));
        }
        Ok(())
    }

    /// Reads tile i with pread into `sbuf`, checks its CRC, decompresses it if needed (into `dbuf`),
    /// and returns its raw little-endian bytes. pread, not the map: a file truncated after open (even
    /// while this copy runs) then gives a short read, i.e. an error, never a SIGBUS; and page-cache
    /// pages never count in the resident set.
    fn tile_bytes<'a>(
        &'a self,
        i: usize,
        dctx: &mut Option<zstd::bulk::Decompressor<'static>>,
        sbuf: &'a mut Vec<u8>,
        dbuf: &'a mut Vec<u8>,
    ) -> Result<&'a [u8]> {
        use std::os::unix::fs::FileExt;
        let e = self.index[i];
        let t = self.header.tile_coords(i);
        let bad = |what: String| Error::invalid(&self.path, format!("tile {t:?} (#{i}): {what}"));
        // Lengths were bounded by the real file length at open.
        sbuf.resize(e.len as usize, 0);
        match self.file.read_exact_at(sbuf, e.offset) {
            Ok(()) => {
                self.read.fetch_add(e.len, std::sync::atomic::Ordering::Relaxed);
            }
            Err(err) if err.kind() == std::io::ErrorKind::UnexpectedEof => {
                return Err(bad(format!(
                    "the file ends inside this tile [{}, +{}): it was truncated after it was opened",
                    e.offset, e.len
                )))
            }
            Err(err) => return Err(Error::io(&self.path, err)),
        }
        let stored: &'a [u8] = sbuf;
        let crc = crc32fast::hash(stored);
        if crc != e.crc {
            return Err(bad(format!("checksum mismatch (stored {:#010x}, computed {crc:#010x})", e.crc)));
        }
        if self.header.compression == 0 {
            return Ok(stored);
        }
        let raw_len = self.header.tile_raw_len(t);
        if dctx.is_none() {
            *dctx = Some(zstd::bulk::Decompressor::new().map_err(|e| Error::io(&self.path, e))?);
        }
        dbuf.clear();
        dbuf.reserve(raw_len);
        let n = dctx
            .as_mut()
            .expect("created above")
            .decompress_to_buffer(stored, dbuf)
            .map_err(|e| bad(format!("zstd: {e}")))?;
        if n != raw_len || dbuf.len() != raw_len {
            return Err(bad(format!("decompressed to {n} bytes, expected {raw_len}")));
        }
        Ok(&dbuf[..])
    }

    /// Copies the half-spectrum box [lo, hi) (stored coordinates, kx in 0..Nx/2+1) into out (x
    /// fastest, len = product of (hi−lo)), verifying the CRC of every touched tile, decompressing if
    /// needed. Thread-safe. Tiles are visited in file
    /// order, so brick-aligned boxes read sequential runs.
    pub fn read_box(&self, lo: [usize; 3], hi: [usize; 3], out: &mut [C32]) -> Result<()> {
        let h = self.header.half_dims();
        for a in 0..3 {
            if lo[a] > hi[a] || hi[a] > h[a] {
                return Err(Error::usage(format!(
                    "{}: read_box [{lo:?}, {hi:?}) is outside the half-spectrum {h:?}",
                    self.path.display()
                )));
            }
        }
        let ext = [0, 1, 2].map(|a| hi[a] - lo[a]);
        let n = ext[0] * ext[1] * ext[2];
        if out.len() != n {
            return Err(Error::usage(format!(
                "read_box: output holds {} samples, the box {ext:?} needs {n}",
                out.len()
            )));
        }
        if n == 0 {
            return Ok(());
        }
        self.check_len()?;
        let tile = self.header.tile;
        let t0 = [0, 1, 2].map(|a| lo[a] / tile[a]);
        let t1 = [0, 1, 2].map(|a| (hi[a] - 1) / tile[a]);
        let mut dctx = None;
        let (mut sbuf, mut dbuf) = (Vec::new(), Vec::new());
        for ty in t0[1]..=t1[1] {
            for tx in t0[0]..=t1[0] {
                for tz in t0[2]..=t1[2] {
                    let t = [tx, ty, tz];
                    let i = self.header.tile_index(t);
                    let (tlo, thi) = self.header.tile_box(t);
                    let bytes = self.tile_bytes(i, &mut dctx, &mut sbuf, &mut dbuf)?;
                    let te = [0, 1, 2].map(|a| thi[a] - tlo[a]);
                    let x0 = lo[0].max(tlo[0]);
                    let x1 = hi[0].min(thi[0]);
                    let run = x1 - x0;
                    for z in lo[2].max(tlo[2])..hi[2].min(thi[2]) {
                        for y in lo[1].max(tlo[1])..hi[1].min(thi[1]) {
                            let src = ((z - tlo[2]) * te[1] + (y - tlo[1])) * te[0] + (x0 - tlo[0]);
                            let dst = ((z - lo[2]) * ext[1] + (y - lo[1])) * ext[0] + (x0 - lo[0]);
                            let sb = &bytes[src * 8..(src + run) * 8];
                            for (o, c) in out[dst..dst + run].iter_mut().zip(sb.chunks_exact(8)) {
                                *o = C32::new(
                                    f32::from_le_bytes(c[0..4].try_into().expect("4")),
                                    f32::from_le_bytes(c[4..8].try_into().expect("4")),
                                );
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Verifies every tile's checksum (and decompressed size).
    pub fn verify_all(&self) -> Result<()> {
        self.check_len()?;
        let mut dctx = None;
        let (mut sbuf, mut dbuf) = (Vec::new(), Vec::new());
        for i in 0..self.index.len() {
            crate::interrupt::check()?;
            self.tile_bytes(i, &mut dctx, &mut sbuf, &mut dbuf)?;
        }
        Ok(())
    }
}
