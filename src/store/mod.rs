//! The `.fvs` half-spectrum file (docs/FORMAT.md): header, brick index, checksums, optional zstd,
//! spatial min/max summaries. `Fvs::open` validates everything before trusting a single offset;
//! `mmap.rs` holds the only unsafe code.
