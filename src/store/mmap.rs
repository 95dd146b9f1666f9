//! The only unsafe code of the store: a read-only memory map of an `.fvs` file, used by
//! `Fvs::open` to validate the header, index and summary, and the release of its pages
//! (`madvise(MADV_DONTNEED)`) once they have been decoded, so that mapped pages never pile up in the
//! resident set.
//!
//! Safety argument: the map is read-only (`PROT_READ`, private), we never hand out references that
//! outlive a call, its length is the file's fstat length just before mapping, and it is dropped when
//! `open` returns. Tile data is read with pread, so a file truncated after open yields a short read
//! (an error) instead of SIGBUS; only a truncation racing the few microseconds of `open` itself
//! could still fault.

use memmap2::{Mmap, MmapOptions, UncheckedAdvice};
use std::fs::File;

pub struct MappedFile {
    map: Option<Mmap>,
    len: usize,
}

impl MappedFile {
    /// Maps the first `len` bytes of `file` read-only (`len` = 0 maps nothing).
    pub fn map(file: &File, len: usize) -> std::io::Result<MappedFile> {
        if len == 0 {
            return Ok(MappedFile { map: None, len: 0 });
        }
        // SAFETY: read-only private mapping; see the module header for truncation handling.
        let map = unsafe { MmapOptions::new().len(len).map(file)? };
        Ok(MappedFile { map: Some(map), len })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The bytes [offset, offset+len); None when out of range.
    pub fn get(&self, offset: usize, len: usize) -> Option<&[u8]> {
        let end = offset.checked_add(len)?;
        if end > self.len {
            return None;
        }
        self.map.as_ref().map(|m| &m[offset..end])
    }

    /// Drops the pages of [offset, offset+len) from the resident set. The next access re-reads
    /// them from the file, so this never changes what is read. Errors are ignored: releasing is an
    /// optimisation of memory, never of correctness.
    pub fn release(&self, offset: usize, len: usize) {
        let Some(m) = self.map.as_ref() else { return };
        let Some(end) = offset.checked_add(len) else {
            return;
        };
        if len == 0 || end > self.len {
            return;
        }
        // SAFETY: DONTNEED on a read-only, never-written private file mapping only discards clean
        // pages, which are transparently re-read from the file; no live reference observes a change.
        let _ = unsafe { m.unchecked_advise_range(UncheckedAdvice::DontNeed, offset, len) };
    }
}
