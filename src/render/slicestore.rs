//! The K-stage output: for each used slice m, the half-spectrum `[J][I/2+1]` of the density and (when
//! gradients are needed) of ∂K, held in RAM when the plan says it fits, otherwise in a scratch file
//! that is written once and read once. The file is unlinked as soon as it is made: nothing is left
//! behind however the process ends, even killed; its name stays for messages and for /proc.
//!
//! Scratch-file writes bypass the page cache where the file system allows it (`O_DIRECT` on a
//! second description of the same file): the K-stage output is several times the budget at the
//! sizes that need a scratch file, and through the page cache every byte was copied and its pages
//! allocated and zeroed by the kernel, charged to the process's memory cgroup (on a machine with
//! only the budget's memory the kernel then reclaims continuously). Direct I/O needs offsets,
//! lengths and buffer addresses aligned to [`DIRECT_ALIGN`]: each (slice, volume) region starts on
//! an aligned offset; the K stage writes each region's rows in order, so the store keeps the
//! region's last partial block in memory and writes whole blocks directly, and the partial blocks
//! (their exact bytes, through the page cache) when the writing is sealed. Any other order or a file
//! system without direct I/O falls back to ordinary `pwrite` of the same bytes. Reads go through
//! the page cache (it reads ahead; direct reads measured slower), and each slice's pages are
//! dropped once read. The layout and the values read are the same either way.

use crate::{Error, Result, C32};
use rayon::prelude::*;
use std::os::unix::fs::{FileExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Alignment of direct scratch-file I/O: file offsets, lengths and buffer addresses (bytes).
pub const DIRECT_ALIGN: usize = 4096;
/// [`DIRECT_ALIGN`] in complex values.
const ALIGN_ELEMS: usize = DIRECT_ALIGN / 8;
/// Regions (one volume of one slice) smaller than this are written through the page cache
/// without block alignment: their partial blocks would take as much memory as the data.
pub const DIRECT_MIN_BYTES: usize = 16 * DIRECT_ALIGN;

/// Whether a scratch-file store of regions of `slice_elems` values aligns them for direct writes.
pub fn blocks_used(slice_elems: usize) -> bool {
    slice_elems.saturating_mul(8) >= DIRECT_MIN_BYTES
}

/// Values from one volume's spectra to the next's within a slice of a scratch-file store.
pub fn file_vol_stride(slice_elems: usize) -> usize {
    if blocks_used(slice_elems) {
        slice_elems.div_ceil(ALIGN_ELEMS) * ALIGN_ELEMS
    } else {
        slice_elems
    }
}

enum Storage {
    Ram(Vec<C32>),
    File(Box<FileStore>),
}

struct FileStore {
    /// Ordinary (page-cache) access.
    file: std::fs::File,
    /// The same file opened with `O_DIRECT`, when the file system takes it.
    direct: Option<std::fs::File>,
    /// Cleared when a direct transfer was refused (EINVAL): ordinary I/O from then on.
    direct_ok: AtomicBool,
    path: PathBuf,
    /// Per (slice, volume) region: bytes written in order from its start (the watermark).
    written: Vec<u64>,
    /// Per region: the bytes past its last whole block below the watermark (`written % ALIGN` of
    /// them are meaningful), not yet in the file.
    tails: Vec<u8>,
    /// An aligned staging buffer for a region's partial block followed by the rows written.
    bounce: AlignedBuf,
    sealed: bool,
}

/// A byte buffer whose usable part starts on a [`DIRECT_ALIGN`] boundary.
#[derive(Default)]
struct AlignedBuf {
    raw: Vec<u8>,
}

impl AlignedBuf {
    /// At least `len` aligned bytes (the allocation grows only when a longer write comes).
    fn get(&mut self, len: usize) -> &mut [u8] {
        if self.raw.len() < len + DIRECT_ALIGN {
            self.raw = vec![0u8; len + DIRECT_ALIGN];
        }
        let skip = self.raw.as_ptr().align_offset(DIRECT_ALIGN);
        &mut self.raw[skip..skip + len]
    }
}

pub struct SliceStore {
    nvol: usize,
    slice_elems: usize,
    /// Values from one volume's spectra to the next's within a slice (slice_elems in RAM; rounded
    /// up to whole blocks in a file).
    vol_stride: usize,
    first: usize,
    count: usize,
    storage: Storage,
}

fn is_einval(e: &std::io::Error) -> bool {
    e.raw_os_error() == Some(libc::EINVAL)
}

/// The values of one J row of an in-RAM store, in every slice and volume ([`SliceStore::ram_rows`]).
pub struct RowWriter<'a> {
    base: *mut C32,
    len: usize,
    j: usize,
    row_len: usize,
    nvol: usize,
    first: usize,
    count: usize,
    vol_stride: usize,
    _store: std::marker::PhantomData<&'a mut [C32]>,
}

// SAFETY: a writer only hands out values of its own row (checked in `at`), and `ram_rows` makes one
// writer per row while it borrows the store mutably, so writers used from different threads never
// alias.
unsafe impl Send for RowWriter<'_> {}

impl RowWriter<'_> {
    /// Values `i0..i0 + n` of this row in slice m, volume vol.
    #[inline]
    pub fn at(&mut self, vol: usize, m: usize, i0: usize, n: usize) -> &mut [C32] {
        assert!(
            vol < self.nvol
                && m >= self.first
                && m - self.first < self.count
                && i0 <= self.row_len
                && n <= self.row_len - i0,
            "row writer: vol {vol}, slice {m}, bins {i0}+{n} outside the store"
        );
        let off = ((m - self.first) * self.nvol + vol) * self.vol_stride + self.j * self.row_len + i0;
        assert!(off + n <= self.len, "row writer: past the store");
        // SAFETY: in bounds (above) and within this writer's row, which no other writer hands out
        unsafe { std::slice::from_raw_parts_mut(self.base.add(off), n) }
    }
}

impl SliceStore {
    /// `slice_elems` = (I/2+1)·J complex values per volume and slice; slices m in [first, first+count).
    pub fn new(
        nvol: usize,
        slice_elems: usize,
        first: usize,
        count: usize,
        in_ram: bool,
        scratch: &Path,
    ) -> Result<Self> {
        let vol_stride = if in_ram { slice_elems } else { file_vol_stride(slice_elems) };
        let total = nvol
            .checked_mul(vol_stride)
            .and_then(|v| v.checked_mul(count))
            .ok_or_else(|| Error::usage("slice store size overflows"))?;
        let storage = if in_ram {
            // zeroed by the allocator (fresh pages, no pass over them here): the K stage writes
            // every value, in parallel, and its threads touch the pages first
            Storage::Ram(bytemuck::allocation::zeroed_vec(total))
        } else {
            let file = tempfile::Builder::new()
                .prefix(".fv-render-slices.")
                .tempfile_in(scratch)
                .map_err(|e| Error::io(scratch, e))?;
            let (file, path) = file.keep().map_err(|e| Error::io(scratch, e.error))?;
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
            file.set_len(total as u64 * 8).map_err(|e| Error::io(&path, e))?;
            // a second open file description of the same (unlinked) file, without the page cache;
            // refused on file systems without direct I/O (tmpfs), which then use the first alone
            let direct = if !blocks_used(slice_elems) {
                None
            } else {
                use std::os::fd::AsRawFd;
                std::fs::OpenOptions::new()
                    .read(true)
                    .write(true)
                    .custom_flags(libc::O_DIRECT)
                    .open(format!("/proc/self/fd/{}", file.as_raw_fd()))
                    .ok()
            };
            let regions = if direct.is_some() { nvol * count } else { 0 };
            Storage::File(Box::new(FileStore {
                file,
                direct,
                direct_ok: AtomicBool::new(true),
                path,
                written: vec![0; regions],
                tails: vec![0; regions * DIRECT_ALIGN],
                bounce: AlignedBuf::default(),
                sealed: false,
            }))
        };
        Ok(SliceStore { nvol, slice_elems, vol_stride, first, count, storage })
    }

    /// Bytes a scratch-file store of `nvol` volumes, `count` slices of `slice_elems` values and
    /// K-stage bands of `band_elems` values keeps besides the file: each region's partial block and
    /// the aligned staging buffer (none for regions below [`DIRECT_MIN_BYTES`]).
    pub fn file_overhead_bytes(nvol: usize, count: usize, slice_elems: usize, band_elems: usize) -> u64 {
        if !blocks_used(slice_elems) {
            return 0;
        }
        (nvol * count * (DIRECT_ALIGN + 8)) as u64 + (band_elems * 8 + 2 * DIRECT_ALIGN) as u64
    }

    fn region(&self, vol: usize, m: usize) -> usize {
        debug_assert!(m >= self.first && m < self.first + self.count && vol < self.nvol);
        (m - self.first) * self.nvol + vol
    }

    /// Whether writes to the scratch file bypass the page cache (false in RAM, on a file system
    /// without direct I/O, or after one was refused).
    pub fn direct(&self) -> bool {
        match &self.storage {
            Storage::Ram(_) => false,
            Storage::File(f) => f.direct.is_some() && f.direct_ok.load(Ordering::Relaxed),
        }
    }

    /// Writes rows starting at element `start` (= j0·(I/2+1)) of slice m, volume vol. Every element
    /// is written once, in any order (in order per region is the fast path in a file).
    pub fn write(&mut self, vol: usize, m: usize, start: usize, data: &[C32]) -> Result<()> {
        if start + data.len() > self.slice_elems {
            return Err(Error::usage(format!(
                "slice store: rows {}..{} past the slice's {} values",
                start,
                start + data.len(),
                self.slice_elems
            )));
        }
        let region = self.region(vol, m);
        let base = region * self.vol_stride;
        match &mut self.storage {
            Storage::Ram(v) => {
                v[base + start..base + start + data.len()].copy_from_slice(data);
                Ok(())
            }
            Storage::File(f) => {
                if f.sealed {
                    return Err(Error::usage("slice store: written after it was sealed"));
                }
                let bytes: &[u8] = bytemuck::cast_slice(data);
                let (region_at, s) = (base as u64 * 8, start as u64 * 8);
                if f.direct.is_none() || s != f.written[region] {
                    // out of order (rows of another rank): the exact bytes through the page cache
                    return f.file.write_all_at(bytes, region_at + s).map_err(|e| Error::io(&f.path, e));
                }
                // in order: this region's partial block, then the rows; whole blocks go out now
                let p = (s % DIRECT_ALIGN as u64) as usize;
                let total = p + bytes.len();
                let whole = total / DIRECT_ALIGN * DIRECT_ALIGN;
                let tail = &mut f.tails[region * DIRECT_ALIGN..(region + 1) * DIRECT_ALIGN];
                let stage = f.bounce.get(total);
                stage[..p].copy_from_slice(&tail[..p]);
                stage[p..].copy_from_slice(bytes);
                if whole > 0 {
                    let at = region_at + s - p as u64;
                    let mut done = false;
                    if let (Some(d), true) = (&f.direct, f.direct_ok.load(Ordering::Relaxed)) {
                        match d.write_all_at(&stage[..whole], at) {
                            Ok(()) => done = true,
                            Err(e) if is_einval(&e) => f.direct_ok.store(false, Ordering::Relaxed),
                            Err(e) => return Err(Error::io(&f.path, e)),
                        }
                    }
                    if !done {
                        f.file.write_all_at(&stage[..whole], at).map_err(|e| Error::io(&f.path, e))?;
                    }
                }
                tail[..total - whole].copy_from_slice(&stage[whole..total]);
                f.written[region] = s + bytes.len() as u64;
                Ok(())
            }
        }
    }

    /// In RAM: every (vol, m) region's values as `(vol, m, values)`, to be written in parallel
    /// (each value once, as [`write`](Self::write) would). None for a scratch file.
    pub fn ram_regions_mut(&mut self) -> Option<impl IndexedParallelIterator<Item = (usize, usize, &mut [C32])> + '_> {
        let (nvol, first, stride) = (self.nvol, self.first, self.vol_stride);
        match &mut self.storage {
            Storage::Ram(v) if stride > 0 => Some(
                v.par_chunks_mut(stride).enumerate().map(move |(region, r)| (region % nvol, first + region / nvol, r)),
            ),
            _ => None,
        }
    }

    /// In RAM: one writer for each J row `j0..j1` of every slice and volume, rows of `row_len`
    /// values (= I/2+1), for the K stage to write its pencils in place from parallel tasks (each
    /// row's writer hands out only that row's values, so tasks holding different writers never
    /// touch the same values). None for a scratch file.
    pub fn ram_rows(&mut self, j0: usize, j1: usize, row_len: usize) -> Option<Vec<RowWriter<'_>>> {
        if j1.checked_mul(row_len).map_or(true, |e| e > self.slice_elems) {
            return None;
        }
        let (nvol, first, count, vol_stride) = (self.nvol, self.first, self.count, self.vol_stride);
        match &mut self.storage {
            Storage::Ram(v) => {
                let (base, len) = (v.as_mut_ptr(), v.len());
                Some(
                    (j0..j1)
                        .map(|j| RowWriter {
                            base,
                            len,
                            j,
                            row_len,
                            nvol,
                            first,
                            count,
                            vol_stride,
                            _store: std::marker::PhantomData,
                        })
                        .collect(),
                )
            }
            Storage::File(_) => None,
        }
    }

    /// Ends the writing: the regions' partial blocks go to the file (their exact bytes). Reading
    /// a scratch-file store before this is an error.
    pub fn seal(&mut self) -> Result<()> {
        if let Storage::File(f) = &mut self.storage {
            if f.sealed {
                return Ok(());
            }
            let stride = self.vol_stride as u64 * 8;
            for (region, &w) in f.written.iter().enumerate() {
                let p = (w % DIRECT_ALIGN as u64) as usize;
                if p > 0 {
                    let tail = &f.tails[region * DIRECT_ALIGN..region * DIRECT_ALIGN + p];
                    f.file
                        .write_all_at(tail, region as u64 * stride + w - p as u64)
                        .map_err(|e| Error::io(&f.path, e))?;
                }
            }
            f.tails = Vec::new();
            f.sealed = true;
        }
        Ok(())
    }

    /// The spectra of slice m (volume v from `v·vol_stride()`), borrowed when in RAM.
    pub fn slice<'a>(&'a self, m: usize, buf: &'a mut Vec<C32>) -> Result<&'a [C32]> {
        if matches!(self.storage, Storage::File(_)) {
            buf.resize(self.buffer_len(), C32::new(0.0, 0.0));
        }
        self.slice_in(m, buf)
    }

    /// As [`slice`](Self::slice), reading into a caller's buffer of at least
    /// [`buffer_len`](Self::buffer_len) values (kept per thread, so a scratch-file store does not
    /// fault in fresh pages for every slice).
    pub fn slice_in<'a>(&'a self, m: usize, buf: &'a mut [C32]) -> Result<&'a [C32]> {
        let off = self.region(0, m) * self.vol_stride;
        let len = (self.nvol - 1) * self.vol_stride + self.slice_elems;
        match &self.storage {
            Storage::Ram(v) => Ok(&v[off..off + len]),
            Storage::File(f) => {
                if !f.sealed {
                    return Err(Error::usage("slice store: read before the K stage sealed it"));
                }
                let have = buf.len();
                if have < self.buffer_len() {
                    return Err(Error::usage(format!("slice buffer of {have} values, needs {}", self.buffer_len())));
                }
                // Through the page cache, which reads ahead; the slice's pages are dropped once
                // read (each slice is read once), and the next slice's are asked for now, so the
                // disk works while this slice is evaluated. (Direct reads measured slower here:
                // synchronous, nothing read ahead; docs/BENCHMARKS.md.)
                let at = off as u64 * 8;
                f.file
                    .read_exact_at(bytemuck::cast_slice_mut(&mut buf[..len]), at)
                    .map_err(|e| Error::io(&f.path, e))?;
                let span = (self.nvol * self.vol_stride * 8) as i64;
                let last = self.first + self.count;
                use std::os::fd::AsRawFd;
                let fd = f.file.as_raw_fd();
                // SAFETY: advice on an open descriptor's byte ranges; no memory is passed
                unsafe {
                    libc::posix_fadvise(fd, at as i64, span, libc::POSIX_FADV_DONTNEED);
                    if m + 1 < last {
                        libc::posix_fadvise(fd, at as i64 + span, span, libc::POSIX_FADV_WILLNEED);
                    }
                }
                Ok(&buf[..len])
            }
        }
    }

    /// Values of the read buffer a slice needs: 0 in RAM; in a file, all volumes of one slice
    /// (volume v from `v·vol_stride()`).
    pub fn buffer_len(&self) -> usize {
        match self.storage {
            Storage::Ram(_) => 0,
            Storage::File(_) => (self.nvol - 1) * self.vol_stride + self.slice_elems,
        }
    }

    pub fn slice_elems(&self) -> usize {
        self.slice_elems
    }

    /// Where volume 1's spectrum starts in what [`slice_in`](Self::slice_in) returns.
    pub fn vol_stride(&self) -> usize {
        self.vol_stride
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn value(vol: usize, m: usize, e: usize) -> C32 {
        C32::new((vol * 1_000_003 + m * 7919 + e) as f32, -(e as f32) * 0.5 - m as f32)
    }

    /// Writes every (vol, m) region in bands (in order, or in a shuffled order of bands), seals,
    /// and reads every slice back into buffers at several offsets: the exact values, in RAM and in
    /// a file (whether or not this file system takes direct I/O).
    #[test]
    fn every_value_reads_back_whatever_the_order_and_the_buffer() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        // regions below DIRECT_MIN_BYTES (plain pwrite), and above it (blocks of 512 values):
        // bands smaller than a block, not a multiple of it, several blocks, the whole region
        for (nvol, elems, band) in
            [(1, 1, 1), (2, 7, 3), (2, 1500, 97), (2, 8192, 8192), (2, 8229, 100), (1, 9001, 1024), (2, 20000, 4099)]
        {
            for in_ram in [true, false] {
                for shuffled in [false, true] {
                    let (first, count) = (3, 4);
                    let mut st = SliceStore::new(nvol, elems, first, count, in_ram, dir.path()).unwrap();
                    let mut bands: Vec<usize> = (0..elems).step_by(band).collect();
                    if shuffled {
                        for i in (1..bands.len()).rev() {
                            bands.swap(i, rng.gen_range(0..=i));
                        }
                    }
                    for &s in &bands {
                        let e = (s + band).min(elems);
                        for vol in 0..nvol {
                            for m in first..first + count {
                                let d: Vec<C32> = (s..e).map(|x| value(vol, m, x)).collect();
                                st.write(vol, m, s, &d).unwrap();
                            }
                        }
                    }
                    if !in_ram {
                        assert!(st.slice_in(first, &mut vec![C32::new(0.0, 0.0); st.buffer_len()]).is_err());
                    }
                    st.seal().unwrap();
                    if !in_ram && (nvol, elems) == (2, 20000) && !shuffled {
                        // (the fallback is tested either way; say which path this file system took)
                        eprintln!(
                            "slicestore test: direct writes {} on {}",
                            if st.direct() { "used" } else { "NOT available (ordinary pwrite only)" },
                            dir.path().display()
                        );
                    }
                    assert!(in_ram || st.write(0, first, 0, &[value(0, first, 0)]).is_err());
                    for m in first..first + count {
                        for shift in [0usize, 1, 3] {
                            let mut buf = vec![C32::new(0.0, 0.0); st.buffer_len() + shift];
                            let got = st.slice_in(m, &mut buf[shift..]).unwrap().to_vec();
                            for vol in 0..nvol {
                                let want: Vec<C32> = (0..elems).map(|x| value(vol, m, x)).collect();
                                let at = vol * st.vol_stride();
                                assert_eq!(
                                    &got[at..at + elems],
                                    &want[..],
                                    "vol {vol} m {m} ({nvol}, {elems}, {band})"
                                );
                            }
                        }
                    }
                    assert!(st.write(0, first, elems, &[value(0, first, 0)]).is_err(), "past the slice");
                }
            }
        }
    }

    /// In RAM, the parallel writers put every value where `write` would: rows by [`RowWriter`]s
    /// from parallel tasks (any order of rows and bins), and regions by `ram_regions_mut`; a
    /// scratch-file store has neither, and a writer refuses values outside its row.
    #[test]
    fn parallel_writers_put_every_value_where_write_would() {
        let dir = tempfile::tempdir().unwrap();
        for (nvol, row_len, rows) in [(1, 1, 1), (2, 5, 3), (1, 145, 288), (2, 8, 17)] {
            let (first, count, elems) = (2, 5, row_len * rows);
            let want = |vol, m, e| value(vol, m, e);
            let check = |st: &SliceStore| {
                for m in first..first + count {
                    let got = st.slice_in(m, &mut []).unwrap();
                    for vol in 0..nvol {
                        let at = vol * st.vol_stride();
                        for e in 0..elems {
                            assert_eq!(
                                got[at + e],
                                want(vol, m, e),
                                "vol {vol} m {m} e {e} ({nvol}, {row_len}, {rows})"
                            );
                        }
                    }
                }
            };
            // rows in two bands; within a row, bins in blocks of 3 from the end
            let mut st = SliceStore::new(nvol, elems, first, count, true, dir.path()).unwrap();
            for (j0, j1) in [(rows / 2, rows), (0, rows / 2)] {
                let ws = st.ram_rows(j0, j1, row_len).unwrap();
                ws.into_par_iter().enumerate().for_each(|(r, mut w)| {
                    let j = j0 + r;
                    for m in (first..first + count).rev() {
                        for vol in 0..nvol {
                            for i0 in (0..row_len).step_by(3).rev() {
                                let n = 3.min(row_len - i0);
                                for (b, o) in w.at(vol, m, i0, n).iter_mut().enumerate() {
                                    *o = want(vol, m, j * row_len + i0 + b);
                                }
                            }
                        }
                    }
                });
            }
            check(&st);
            let mut w = st.ram_rows(0, 1, row_len).unwrap().pop().unwrap();
            let past = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                w.at(0, first, row_len, 1);
            }));
            assert!(past.is_err(), "a bin past the row");
            assert!(st.ram_rows(0, rows + 1, row_len).is_none(), "rows past the slice");
            // whole regions
            let mut st = SliceStore::new(nvol, elems, first, count, true, dir.path()).unwrap();
            st.ram_regions_mut().unwrap().for_each(|(vol, m, dst)| {
                assert_eq!(dst.len(), elems);
                for (e, o) in dst.iter_mut().enumerate() {
                    *o = want(vol, m, e);
                }
            });
            check(&st);
            let mut f = SliceStore::new(nvol, elems, first, count, false, dir.path()).unwrap();
            assert!(f.ram_rows(0, rows, row_len).is_none() && f.ram_regions_mut().is_none());
        }
    }
}
