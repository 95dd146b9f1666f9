//! Headerless raw volumes. Consumes a file of `dims` voxels of one [`Dtype`] (x fastest) after an
//! optional fixed-length header; produces z-planes of f32 via positioned reads (`pread`), so planes
//! can be read in any order without a seek cursor. NRRD's raw encoding reads through it too.

use super::io::{check_dims, check_plane_request, check_spacing, convert_samples, open_regular, Rescale};
use super::meta::{Dtype, PlaneReader, VolumeMeta};
use crate::{Error, Result};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Options for headerless raw input (`--raw-dims` etc.).
#[derive(Clone, Debug, Default)]
pub struct RawOptions {
    pub dims: Option<[usize; 3]>,
    pub dtype: Option<Dtype>,
    pub spacing: Option<[f64; 3]>,
    pub big_endian: bool,
    /// Bytes to skip at the start of the file (a header of known length).
    pub header_bytes: u64,
}

/// A headerless raw volume read plane by plane with positioned reads.
pub struct RawReader {
    meta: VolumeMeta,
    file: File,
    data_path: PathBuf,
    big_endian: bool,
    offset: u64,
    plane_bytes: usize,
    buf: Vec<u8>,
}

impl RawReader {
    /// Opens a raw volume. `opts.dims` and `opts.dtype` are required; spacing defaults to 1,1,1.
    /// The file length must be exactly `header_bytes + voxels · dtype size`.
    pub fn open(path: &Path, opts: &RawOptions) -> Result<RawReader> {
        let dims =
            opts.dims.ok_or_else(|| Error::usage("raw input needs its dimensions (e.g. --raw-dims 256,256,108)"))?;
        let dtype = opts.dtype.ok_or_else(|| {
            Error::usage("raw input needs its voxel type (--raw-dtype u8|i8|u16|i16|u32|i32|f32|f64)")
        })?;
        let spacing = opts.spacing.unwrap_or([1.0; 3]);
        check_spacing(path, spacing)?;
        let (file, len) = open_regular(path)?;
        Self::from_file(path, file, len, path, dims, dtype, spacing, opts.big_endian, opts.header_bytes)
    }

    /// Builds a reader over an already opened data file whose voxels start at `offset`. `source` is
    /// the path reported in [`VolumeMeta::source`] (e.g. a detached NRRD header), `data_path` the file
    /// actually read (named in data errors).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_file(
        source: &Path,
        file: File,
        len: u64,
        data_path: &Path,
        dims: [usize; 3],
        dtype: Dtype,
        spacing: [f64; 3],
        big_endian: bool,
        offset: u64,
    ) -> Result<RawReader> {
        let sizes = check_dims(data_path, dims.map(|d| d as u64), dtype)?;
        let (plane_bytes, total) = (sizes.plane_bytes, sizes.total_bytes);
        if len < offset {
            return Err(Error::invalid(
                data_path,
                format!("file is {len} bytes, shorter than the {offset}-byte header before the data"),
            ));
        }
        let found = len - offset;
        if found != total {
            return Err(Error::invalid(
                data_path,
                format!(
                    "expected {total} bytes of {} data after the header, found {found} ({}x{}x{} voxels)",
                    dtype.name(),
                    dims[0],
                    dims[1],
                    dims[2]
                ),
            ));
        }
        Ok(RawReader {
            meta: VolumeMeta { dims, spacing, dtype, source: source.to_path_buf() },
            file,
            data_path: data_path.to_path_buf(),
            big_endian,
            offset,
            plane_bytes,
            // Bounded by the file length checked above.
            buf: vec![0u8; plane_bytes],
        })
    }

    /// Byte offset of the first voxel in the data file.
    pub fn data_offset(&self) -> u64 {
        self.offset
    }

    pub fn big_endian(&self) -> bool {
        self.big_endian
    }
}

impl PlaneReader for RawReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }

    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        // Cannot overflow: offset + whole volume length equals the file length.
        let pos = self.offset + z as u64 * self.plane_bytes as u64;
        self.file.read_exact_at(&mut self.buf, pos).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                Error::invalid(&self.data_path, format!("file shrank while reading: plane {z} ends past its end"))
            } else {
                Error::io(&self.data_path, e)
            }
        })?;
        convert_samples(&self.buf, self.meta.dtype, self.big_endian, Rescale::NONE, out);
        Ok(())
    }

    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::file(&self.meta.source, "the input");
        f.add_file(&self.data_path, "the data file of the input");
        f
    }

    fn resident_bytes(&self) -> u64 {
        self.buf.len() as u64
    }
}
