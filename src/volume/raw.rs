//! Headerless raw volumes. Consumes a file of `dims` voxels of one [`Dtype`] (x fastest) after an
//! optional fixed-length header; produces z-planes of f32 via positioned reads (`pread`), so planes
//! can be read in any order without a seek cursor. Also holds the sample decoding and the
//! regular-file checks shared with the other readers.

use super::{Dtype, PlaneReader, RawOptions, VolumeMeta};
use crate::{Error, Result};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Opens `path` for reading after checking it is a regular file. Stat comes first because opening a
/// FIFO would block until a writer appears, and a directory "opens" fine on Linux but reads fail
/// with a confusing EISDIR later. Returns the file and its length in bytes.
pub fn open_regular(path: &Path) -> Result<(File, u64)> {
    let md = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    check_regular(path, &md)?;
    // O_NONBLOCK: if the path was replaced by a FIFO in between, open returns instead of hanging.
    let file = {
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(path)
            .map_err(|e| Error::io(path, e))?
    };
    // Re-check on the opened handle: the path may have been replaced in between.
    let md = file.metadata().map_err(|e| Error::io(path, e))?;
    check_regular(path, &md)?;
    Ok((file, md.len()))
}

fn check_regular(path: &Path, md: &std::fs::Metadata) -> Result<()> {
    use std::os::unix::fs::FileTypeExt;
    let ft = md.file_type();
    if ft.is_file() {
        return Ok(());
    }
    let what = if ft.is_dir() {
        "is a directory, expected a volume file"
    } else if ft.is_fifo() {
        "is a FIFO (named pipe); volumes must be regular files because planes are read by offset"
    } else if ft.is_socket() {
        "is a socket, expected a regular volume file"
    } else if ft.is_block_device() || ft.is_char_device() {
        "is a device, expected a regular volume file"
    } else {
        "is not a regular file"
    };
    Err(Error::invalid(path, what))
}

/// Converts `bytes` (whole samples of `dtype`, in the given byte order) to f32 into `out`.
/// `bytes.len()` must be `out.len() * dtype.size()`; callers size both from validated dims.
pub fn decode_samples(dtype: Dtype, big_endian: bool, bytes: &[u8], out: &mut [f32]) {
    assert_eq!(bytes.len(), out.len() * dtype.size(), "decode_samples: length mismatch");
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact($n)) {
                let a: [u8; $n] = c.try_into().expect("chunk size");
                let v = if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) };
                *o = v as f32;
            }
        };
    }
    match dtype {
        Dtype::U8 => {
            for (o, &b) in out.iter_mut().zip(bytes) {
                *o = b as f32;
            }
        }
        Dtype::I8 => {
            for (o, &b) in out.iter_mut().zip(bytes) {
                *o = b as i8 as f32;
            }
        }
        Dtype::U16 => conv!(u16, 2),
        Dtype::I16 => conv!(i16, 2),
        Dtype::U32 => conv!(u32, 4),
        Dtype::I32 => conv!(i32, 4),
        Dtype::F32 => conv!(f32, 4),
        Dtype::F64 => conv!(f64, 8),
    }
}

/// Checks dims (all > 0) and returns (voxels per plane, bytes per plane, bytes of the whole volume),
/// each a checked product.
pub fn volume_sizes(path: &Path, dims: [usize; 3], dtype: Dtype) -> Result<(usize, usize, u64)> {
    if dims.contains(&0) {
        return Err(Error::invalid(
            path,
            format!("every size must be positive, got {}x{}x{}", dims[0], dims[1], dims[2]),
        ));
    }
    let d: Vec<u64> = dims.iter().map(|&d| d as u64).collect();
    let plane = crate::util::checked_product(path, "plane size", &[d[0], d[1]])?;
    let plane_bytes = crate::util::checked_product(path, "plane size in bytes", &[plane, dtype.size() as u64])?;
    let total = crate::util::checked_product(path, "volume size in bytes", &[plane_bytes, d[2]])?;
    let to_usize = |v: u64| {
        usize::try_from(v)
            .map_err(|_| Error::invalid(path, format!("plane of {v} voxels does not fit in memory addressing")))
    };
    Ok((to_usize(plane)?, to_usize(plane_bytes)?, total))
}

/// Checks that spacings are finite and positive.
pub fn check_spacing(path: &Path, spacing: [f64; 3]) -> Result<()> {
    for (a, &s) in spacing.iter().enumerate() {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(path, format!("spacing of axis {a} must be finite and positive, got {s}")));
        }
    }
    Ok(())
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
        let (_, plane_bytes, total) = volume_sizes(data_path, dims, dtype)?;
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

/// Checks a plane request against the volume; shared by all readers.
pub fn check_plane_request(meta: &VolumeMeta, z: usize, out: &[f32]) -> Result<()> {
    let [nx, ny, nz] = meta.dims;
    if z >= nz {
        return Err(Error::usage(format!(
            "plane {z} requested from a volume of {nz} planes ({})",
            meta.source.display()
        )));
    }
    if out.len() != nx * ny {
        return Err(Error::usage(format!(
            "plane buffer holds {} values, a {nx}x{ny} plane needs {}",
            out.len(),
            nx * ny
        )));
    }
    Ok(())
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
        decode_samples(self.meta.dtype, self.big_endian, &self.buf, out);
        Ok(())
    }

    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::file(&self.meta.source, "the input");
        f.add_file(&self.data_path, "the data file of the input");
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_all_types_both_endians() {
        let mut out = [0f32; 2];
        decode_samples(Dtype::U8, false, &[0, 255], &mut out);
        assert_eq!(out, [0.0, 255.0]);
        decode_samples(Dtype::I8, true, &[0x80, 0x7f], &mut out);
        assert_eq!(out, [-128.0, 127.0]);
        decode_samples(Dtype::U16, false, &[0x01, 0x02, 0xff, 0xff], &mut out);
        assert_eq!(out, [513.0, 65535.0]);
        decode_samples(Dtype::U16, true, &[0x01, 0x02, 0xff, 0xff], &mut out);
        assert_eq!(out, [258.0, 65535.0]);
        decode_samples(Dtype::I16, false, &[0x00, 0x80, 0xff, 0xff], &mut out);
        assert_eq!(out, [-32768.0, -1.0]);
        let mut b = Vec::new();
        b.extend_from_slice(&(-7i32).to_be_bytes());
        b.extend_from_slice(&(1i32 << 20).to_be_bytes());
        decode_samples(Dtype::I32, true, &b, &mut out);
        assert_eq!(out, [-7.0, 1048576.0]);
        let mut b = Vec::new();
        b.extend_from_slice(&4000000000u32.to_le_bytes());
        b.extend_from_slice(&3u32.to_le_bytes());
        decode_samples(Dtype::U32, false, &b, &mut out);
        assert_eq!(out, [4.0e9, 3.0]);
        let mut b = Vec::new();
        b.extend_from_slice(&1.5f32.to_be_bytes());
        b.extend_from_slice(&(-0.25f32).to_be_bytes());
        decode_samples(Dtype::F32, true, &b, &mut out);
        assert_eq!(out, [1.5, -0.25]);
        let mut b = Vec::new();
        b.extend_from_slice(&1e-3f64.to_le_bytes());
        b.extend_from_slice(&(-2.0f64).to_le_bytes());
        decode_samples(Dtype::F64, false, &b, &mut out);
        assert_eq!(out, [1e-3f64 as f32, -2.0]);
    }
}
