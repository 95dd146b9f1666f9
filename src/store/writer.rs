//! Writes an `.fvs` file: tiles appended in file order (z-columns contiguous) at 4096-byte aligned
//! offsets with pwrite, then the index, the spatial summary and the header. The output goes through
//! [`AtomicFile`]: it is re-opened and fully verified (index + every tile checksum) under its
//! temporary name, then fsynced and renamed. Consumes encoded tiles from `prep`; produces the file
//! that [`super::Fvs`] reads.

use super::header::{self, FvsHeader, Layout, TileEntry, HEADER_LEN, INDEX_ENTRY_LEN};
use super::{Fvs, Summary};
use crate::util::AtomicFile;
use crate::{Error, Result, C32};
use std::os::unix::fs::FileExt;
use std::path::Path;

/// One tile ready for the file: its stored bytes (raw little-endian complex64, or one zstd frame)
/// and the CRC32 of those bytes.
#[derive(Clone, Debug)]
pub struct EncodedTile {
    pub bytes: Vec<u8>,
    pub crc: u32,
}

/// Appends the little-endian bytes of `samples` (re, im per sample) to `out`.
pub fn samples_to_le_bytes(samples: &[C32], out: &mut Vec<u8>) {
    out.reserve(samples.len() * 8);
    for s in samples {
        out.extend_from_slice(&s.re.to_le_bytes());
        out.extend_from_slice(&s.im.to_le_bytes());
    }
}

/// Encodes one tile's samples (tile layout: x fastest, then y, then z) at zstd `level` (0 = raw).
/// `raw` is a reusable scratch buffer.
pub fn encode_tile(samples: &[C32], level: u8, raw: &mut Vec<u8>, path: &Path) -> Result<EncodedTile> {
    raw.clear();
    samples_to_le_bytes(samples, raw);
    let bytes = if level == 0 {
        raw.clone()
    } else {
        zstd::bulk::compress(raw, level as i32)
            .map_err(|e| Error::io(path, std::io::Error::other(format!("zstd compression failed: {e}"))))?
    };
    let crc = crc32fast::hash(&bytes);
    Ok(EncodedTile { bytes, crc })
}

/// Streaming `.fvs` writer. Tiles must be written in file order
/// (`header.tile_coords(0)`, `tile_coords(1)`, …).
pub struct FvsWriter {
    file: AtomicFile,
    header: FvsHeader,
    summary: Summary,
    entries: Vec<TileEntry>,
    pos: u64,
    layout: Layout,
    written: u64,
}

impl FvsWriter {
    /// Creates the temporary output next to `target`; nothing appears at `target` before
    /// [`finish`](Self::finish).
    pub fn create(target: &Path, header: FvsHeader, summary: Summary) -> Result<FvsWriter> {
        header.validate(target)?;
        if summary.brick != header.summary_brick || summary.counts != header.summary_counts() {
            return Err(Error::invalid(target, "summary shape does not match the header"));
        }
        let n_summary = summary.counts.iter().product::<usize>();
        if summary.minmax.len() != n_summary {
            return Err(Error::invalid(target, "summary length does not match its counts"));
        }
        let n_tiles = header.num_tiles() as u64;
        let index_offset = HEADER_LEN as u64;
        let index_len = n_tiles * INDEX_ENTRY_LEN as u64;
        let summary_offset = index_offset + index_len;
        let summary_len = n_summary as u64 * 8;
        let data_offset = header::align_up(summary_offset + summary_len)
            .ok_or_else(|| Error::invalid(target, "file layout overflows"))?;
        let layout = Layout { index_offset, index_len, summary_offset, summary_len, data_offset, ..Default::default() };
        let file = AtomicFile::create(target)?;
        Ok(FvsWriter {
            file,
            header,
            summary,
            entries: Vec::with_capacity(n_tiles as usize),
            pos: data_offset,
            layout,
            written: 0,
        })
    }

    pub fn header(&self) -> &FvsHeader {
        &self.header
    }

    /// File-order index of the next tile to write.
    pub fn next_tile(&self) -> usize {
        self.entries.len()
    }

    /// Writes the next tile in file order.
    pub fn write_tile(&mut self, tile: &EncodedTile) -> Result<()> {
        let target = self.file.target().to_path_buf();
        let off = self.record_tile(tile.bytes.len() as u64, tile.crc)?;
        self.file.file().write_all_at(&tile.bytes, off).map_err(|e| Error::io(&target, e))
    }

    /// Enters the next tile in file order into the index and returns the offset its bytes go to:
    /// [`write_tile`](Self::write_tile) writes them there; in a distributed prep the rank that
    /// computed the tile writes them into [`temp_path`](Self::temp_path) itself.
    pub fn record_tile(&mut self, len: u64, crc: u32) -> Result<u64> {
        let i = self.entries.len();
        let target = self.file.target();
        if i >= self.header.num_tiles() {
            return Err(Error::invalid(target, "more tiles written than the header declares"));
        }
        let raw_len = self.header.tile_raw_len(self.header.tile_coords(i)) as u64;
        if self.header.compression == 0 && len != raw_len {
            return Err(Error::invalid(target, format!("tile {i}: {len} bytes, expected {raw_len}")));
        }
        let off = self.pos;
        self.entries.push(TileEntry { offset: off, len, crc });
        self.written += len;
        self.pos = header::align_up(self.pos + len.max(1)).expect("file offsets fit in u64");
        Ok(off)
    }

    /// The temporary file the output is written to until [`finish`](Self::finish) renames it.
    pub fn temp_path(&self) -> &Path {
        self.file.path()
    }

    /// Writes index, summary and header, verifies the whole file, fsyncs and renames it into place.
    /// Returns the file length.
    pub fn finish(mut self) -> Result<u64> {
        let target = self.file.target().to_path_buf();
        if self.entries.len() != self.header.num_tiles() {
            return Err(Error::invalid(
                &target,
                format!("only {} of {} tiles were written", self.entries.len(), self.header.num_tiles()),
            ));
        }
        let last = self.entries.last().expect("at least one tile");
        let file_len = last.offset + last.len;
        let index = header::encode_index(&self.entries);
        let summary = self.summary.encode();
        self.layout.index_crc = crc32fast::hash(&index);
        self.layout.summary_crc = crc32fast::hash(&summary);
        self.layout.file_len = file_len;
        let head = header::encode_header(&self.header, &self.layout);
        let f = self.file.file();
        let io = |e| Error::io(&target, e);
        f.set_len(file_len).map_err(io)?;
        f.write_all_at(&index, self.layout.index_offset).map_err(io)?;
        f.write_all_at(&summary, self.layout.summary_offset).map_err(io)?;
        f.write_all_at(&head, 0).map_err(io)?;
        {
            // Verify through the real reader, under the temporary name.
            let check = Fvs::open(self.file.path())?;
            check.verify_all()?;
            if check.header() != &self.header {
                return Err(Error::invalid(&target, "header read back differs from the header written"));
            }
        }
        self.file.commit()?;
        Ok(file_len)
    }

    /// Payload bytes written so far (tiles only).
    pub fn tile_bytes_written(&self) -> u64 {
        self.written
    }
}

/// Bytes the file will need at most: header, index, summary, and every tile at its raw size
/// (a zstd frame may exceed it slightly; `compress_bound` covers that) padded to the alignment.
pub fn max_file_len(h: &FvsHeader) -> u64 {
    let n_tiles = h.num_tiles() as u64;
    let n_summary = h.summary_counts().iter().product::<usize>() as u64;
    let mut total =
        header::align_up(HEADER_LEN as u64 + n_tiles * INDEX_ENTRY_LEN as u64 + n_summary * 8).unwrap_or(u64::MAX);
    let full = h.tile.iter().product::<usize>() * 8;
    let per = if h.compression == 0 { full } else { zstd::zstd_safe::compress_bound(full) };
    total = total.saturating_add(n_tiles.saturating_mul(header::align_up(per as u64).unwrap_or(u64::MAX)));
    total
}

/// Writes a whole in-memory half-spectrum (`half`, x fastest over `header.half_dims()`) to `target`.
/// The simple path used by tests and small volumes; `prep` streams tiles instead.
pub fn write_spectrum(target: &Path, header: FvsHeader, summary: Summary, half: &[C32]) -> Result<u64> {
    let h = header.half_dims();
    if half.len() != h[0] * h[1] * h[2] {
        return Err(Error::usage(format!("spectrum has {} samples, expected {:?}", half.len(), h)));
    }
    let mut w = FvsWriter::create(target, header, summary)?;
    let mut tile = Vec::new();
    let mut raw = Vec::new();
    for i in 0..w.header.num_tiles() {
        crate::interrupt::check()?;
        let (lo, hi) = w.header.tile_box(w.header.tile_coords(i));
        tile.clear();
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                let row = (z * h[1] + y) * h[0];
                tile.extend_from_slice(&half[row + lo[0]..row + hi[0]]);
            }
        }
        let enc = encode_tile(&tile, w.header.compression, &mut raw, target)?;
        w.write_tile(&enc)?;
    }
    w.finish()
}
