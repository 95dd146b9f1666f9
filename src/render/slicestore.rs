//! The K-stage output: for each used slice m, the half-spectrum `[J][I/2+1]` of the density and (when
//! gradients are needed) of ∂K, held in RAM when the plan says it fits, otherwise in a scratch file
//! that is written once with pwrite and read once with pread (page-cache pages are not part of the
//! process's resident set, so the budget holds). The file is unlinked as soon as it is made: nothing is
//! left behind however the process ends, even killed; its name stays for messages and for /proc.

use crate::{Error, Result, C32};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

enum Storage {
    Ram(Vec<C32>),
    File { file: std::fs::File, path: PathBuf },
}

pub struct SliceStore {
    nvol: usize,
    slice_elems: usize,
    first: usize,
    count: usize,
    storage: Storage,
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
        let total = nvol
            .checked_mul(slice_elems)
            .and_then(|v| v.checked_mul(count))
            .ok_or_else(|| Error::usage("slice store size overflows"))?;
        let storage = if in_ram {
            Storage::Ram(vec![C32::new(0.0, 0.0); total])
        } else {
            let file = tempfile::Builder::new()
                .prefix(".fv-render-slices.")
                .tempfile_in(scratch)
                .map_err(|e| Error::io(scratch, e))?;
            let (file, path) = file.keep().map_err(|e| Error::io(scratch, e.error))?;
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
            file.set_len(total as u64 * 8).map_err(|e| Error::io(&path, e))?;
            Storage::File { file, path }
        };
        Ok(SliceStore { nvol, slice_elems, first, count, storage })
    }

    fn offset(&self, vol: usize, m: usize) -> usize {
        debug_assert!(m >= self.first && m < self.first + self.count && vol < self.nvol);
        ((m - self.first) * self.nvol + vol) * self.slice_elems
    }

    /// Writes rows starting at element `start` (= j0·(I/2+1)) of slice m, volume vol.
    pub fn write(&mut self, vol: usize, m: usize, start: usize, data: &[C32]) -> Result<()> {
        let off = self.offset(vol, m) + start;
        match &mut self.storage {
            Storage::Ram(v) => {
                v[off..off + data.len()].copy_from_slice(data);
                Ok(())
            }
            Storage::File { file, path } => {
                file.write_all_at(bytemuck::cast_slice(data), off as u64 * 8).map_err(|e| Error::io(&*path, e))
            }
        }
    }

    /// The spectra of slice m (all volumes, contiguous: vol 0 then vol 1), borrowed when in RAM.
    pub fn slice<'a>(&'a self, m: usize, buf: &'a mut Vec<C32>) -> Result<&'a [C32]> {
        if matches!(self.storage, Storage::File { .. }) {
            buf.resize(self.buffer_len(), C32::new(0.0, 0.0));
        }
        self.slice_in(m, buf)
    }

    /// As [`slice`](Self::slice), reading into a caller's buffer of at least
    /// [`buffer_len`](Self::buffer_len) values (kept per thread, so a scratch-file store does not
    /// fault in fresh pages for every slice).
    pub fn slice_in<'a>(&'a self, m: usize, buf: &'a mut [C32]) -> Result<&'a [C32]> {
        let off = self.offset(0, m);
        let len = self.nvol * self.slice_elems;
        match &self.storage {
            Storage::Ram(v) => Ok(&v[off..off + len]),
            Storage::File { file, path } => {
                let have = buf.len();
                let buf = buf
                    .get_mut(..len)
                    .ok_or_else(|| Error::usage(format!("slice buffer of {have} values, needs {len}")))?;
                file.read_exact_at(bytemuck::cast_slice_mut(buf), off as u64 * 8).map_err(|e| Error::io(path, e))?;
                Ok(buf)
            }
        }
    }

    /// Values of the read buffer a slice needs: 0 in RAM, all volumes of one slice in a file.
    pub fn buffer_len(&self) -> usize {
        match self.storage {
            Storage::Ram(_) => 0,
            Storage::File { .. } => self.nvol * self.slice_elems,
        }
    }

    pub fn slice_elems(&self) -> usize {
        self.slice_elems
    }
}
