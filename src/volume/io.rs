//! Helpers every reader shares, importing no reader: opening regular files, checked sizes, sample
//! conversion, plane-request checks, directory listings, and [`SeqStream`] — a byte stream over
//! raw, gzip or zlib data addressed by decompressed offset, which converts samples through one
//! bounded chunk (never a plane-sized byte buffer) and reopens on a backwards request, so
//! compressed inputs stream in constant memory.

use super::meta::{Dtype, VolumeMeta};
use crate::{Error, Result};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Bytes decoded per read of a [`SeqStream`]: bounds its buffer independently of the plane size
/// (a whole number of samples of every type).
pub(crate) const STREAM_CHUNK: usize = 1 << 20;
/// Buffer of the buffered file reader under a decoder.
const FILE_BUFFER: usize = 1 << 16;
/// Deflate's sliding window and state (zlib allocates about this much per stream).
const INFLATE_STATE: usize = 48 << 10;

/// Opens `path` for reading after checking it is a regular file. `O_NONBLOCK` makes opening a FIFO
/// return at once instead of waiting for a writer (a blocked open would also ignore SIGINT/SIGTERM,
/// whose handler only sets a flag); on a regular file the flag has no effect. A directory "opens"
/// fine on Linux but reads fail with a confusing EISDIR later, so it is refused here by name.
/// Returns the file and its length in bytes.
pub fn open_regular(path: &Path) -> Result<(File, u64)> {
    use std::os::unix::fs::OpenOptionsExt;
    let md = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    check_regular(path, &md)?;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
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

/// Reads until `buf` is full or EOF; returns the count.
pub(crate) fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The first bytes of a regular file (fewer when it is shorter); empty when it cannot be read.
/// For content sniffing, which must never fail loudly.
pub(crate) fn head_bytes(path: &Path, n: usize) -> Vec<u8> {
    let mut buf = vec![0u8; n];
    let got = open_regular(path).ok().and_then(|(mut f, _)| read_up_to(&mut f, &mut buf).ok()).unwrap_or(0);
    buf.truncate(got);
    buf
}

/// The lower-case file name of `path` ("" when it has none).
pub(crate) fn lower_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default()
}

/// The regular, non-hidden files of `dir`, sorted by name.
pub(crate) fn list_dir_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let name = e.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let p = e.path();
        if p.is_file() {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

/// Voxel counts and byte sizes of a volume, each a checked product.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizes {
    pub dims: [usize; 3],
    /// Voxels per z-plane.
    pub plane: usize,
    pub plane_bytes: usize,
    /// Bytes of the whole volume.
    pub total_bytes: u64,
}

/// Checks `dims` (all > 0, every byte count fits in 64 bits and a plane in memory addressing) and
/// returns the sizes. Pure arithmetic, for any volume (fv-synth checks its `--dims` with it).
pub fn volume_sizes(path: &Path, dims: [u64; 3], dtype: Dtype) -> Result<Sizes> {
    if dims.contains(&0) {
        return Err(Error::invalid(
            path,
            format!("every size must be positive, got {}x{}x{}", dims[0], dims[1], dims[2]),
        ));
    }
    let plane = crate::util::checked_product(path, "plane size", &[dims[0], dims[1]])?;
    let plane_bytes = crate::util::checked_product(path, "plane size in bytes", &[plane, dtype.size() as u64])?;
    let total_bytes = crate::util::checked_product(path, "volume size in bytes", &[plane_bytes, dims[2]])?;
    let to = |v: u64| {
        usize::try_from(v).map_err(|_| Error::invalid(path, format!("size {v} does not fit in memory addressing")))
    };
    Ok(Sizes {
        dims: [to(dims[0])?, to(dims[1])?, to(dims[2])?],
        plane: to(plane)?,
        plane_bytes: to(plane_bytes)?,
        total_bytes,
    })
}

/// [`volume_sizes`] for sizes read from a file header, which also refuses planes over 4 GiB: no
/// real scan has them, a corrupt header easily does, and readers size buffers by the plane.
pub(crate) fn check_dims(path: &Path, dims: [u64; 3], dtype: Dtype) -> Result<Sizes> {
    let s = volume_sizes(path, dims, dtype)?;
    if s.plane_bytes as u64 > 1 << 32 {
        return Err(Error::invalid(path, format!("plane of {}×{} voxels is implausibly large", dims[0], dims[1])));
    }
    Ok(s)
}

/// Checks that spacings are finite and positive.
pub(crate) fn check_spacing(path: &Path, spacing: [f64; 3]) -> Result<()> {
    for (a, &s) in spacing.iter().enumerate() {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(path, format!("spacing of axis {a} must be finite and positive, got {s}")));
        }
    }
    Ok(())
}

/// Checks a plane request against the volume; shared by all readers.
pub(crate) fn check_plane_request(meta: &VolumeMeta, z: usize, out: &[f32]) -> Result<()> {
    let [nx, ny, nz] = meta.dims;
    if z >= nz {
        return Err(Error::usage(format!(
            "plane {z} requested from a volume of {nz} planes ({})",
            meta.source.display()
        )));
    }
    if out.len() != nx * ny {
        return Err(Error::usage(format!(
            "plane buffer holds {} values, a {nx}x{ny} plane needs {} ({})",
            out.len(),
            nx * ny,
            meta.source.display()
        )));
    }
    Ok(())
}

/// Byte offset of plane `z` of `plane_bytes` after `base`, checked.
pub(crate) fn plane_offset(path: &Path, base: u64, z: usize, plane_bytes: usize) -> Result<u64> {
    (z as u64)
        .checked_mul(plane_bytes as u64)
        .and_then(|o| o.checked_add(base))
        .ok_or_else(|| Error::invalid(path, format!("offset of plane {z} overflows 64 bits")))
}

/// A linear rescale `value · slope + inter` (DICOM, NIfTI); [`Rescale::NONE`] leaves values as
/// stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Rescale {
    pub slope: f64,
    pub inter: f64,
}

impl Rescale {
    pub const NONE: Rescale = Rescale { slope: 1.0, inter: 0.0 };
    fn is_none(self) -> bool {
        self.slope == 1.0 && self.inter == 0.0
    }
}

/// Converts `out.len()` samples of `dtype` from `bytes` (exactly that many, in the given byte
/// order) to f32, applying `rescale` in f64 (so 32-bit integers and doubles keep their bits until
/// the end). Callers size both slices from validated dims.
pub(crate) fn convert_samples(bytes: &[u8], dtype: Dtype, big_endian: bool, rescale: Rescale, out: &mut [f32]) {
    assert_eq!(bytes.len(), out.len() * dtype.size(), "convert_samples: length mismatch");
    macro_rules! conv {
        ($t:ty) => {{
            const N: usize = std::mem::size_of::<$t>();
            if rescale.is_none() {
                for (o, c) in out.iter_mut().zip(bytes.chunks_exact(N)) {
                    let a: [u8; N] = c.try_into().expect("chunk size");
                    *o = (if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f32;
                }
            } else {
                let Rescale { slope, inter } = rescale;
                for (o, c) in out.iter_mut().zip(bytes.chunks_exact(N)) {
                    let a: [u8; N] = c.try_into().expect("chunk size");
                    let v = if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) };
                    *o = (v as f64 * slope + inter) as f32;
                }
            }
        }};
    }
    match dtype {
        Dtype::U8 => conv!(u8),
        Dtype::I8 => conv!(i8),
        Dtype::U16 => conv!(u16),
        Dtype::I16 => conv!(i16),
        Dtype::U32 => conv!(u32),
        Dtype::I32 => conv!(i32),
        Dtype::F32 => conv!(f32),
        Dtype::F64 => conv!(f64),
    }
}

/// How the voxel bytes of a stream are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Compression {
    None,
    Gzip,
    Zlib,
}

/// A byte stream addressed in decompressed offsets. `file_offset` is where the (compressed or raw)
/// stream starts in the file. Raw data is read by offset; compressed data decodes sequentially,
/// and a request before the current position reopens the file and decodes from the start.
pub(crate) struct SeqStream {
    path: PathBuf,
    file_offset: u64,
    compression: Compression,
    inner: Option<Box<dyn Read + Send>>,
    /// Decompressed offset of the next byte `inner` yields.
    pos: u64,
    raw: Option<File>,
    chunk: Vec<u8>,
}

impl SeqStream {
    pub(crate) fn new(path: &Path, file_offset: u64, compression: Compression) -> SeqStream {
        SeqStream {
            path: path.to_path_buf(),
            file_offset,
            compression,
            inner: None,
            pos: 0,
            raw: None,
            chunk: Vec::new(),
        }
    }

    /// The file the stream reads.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// The most bytes the stream holds at once: its chunk, and for compressed data the file
    /// buffer and the decoder's state.
    pub(crate) fn resident_bytes(compression: Compression) -> u64 {
        let decoder = match compression {
            Compression::None => 0,
            Compression::Gzip | Compression::Zlib => FILE_BUFFER + INFLATE_STATE,
        };
        (STREAM_CHUNK + decoder) as u64
    }

    fn reopen(&mut self) -> Result<()> {
        self.inner = None;
        let (mut f, _) = open_regular(&self.path)?;
        f.seek(SeekFrom::Start(self.file_offset)).map_err(|e| Error::io(&self.path, e))?;
        let b = BufReader::with_capacity(FILE_BUFFER, f);
        self.inner = Some(match self.compression {
            Compression::Gzip => Box::new(flate2::read::MultiGzDecoder::new(b)),
            Compression::Zlib => Box::new(flate2::read::ZlibDecoder::new(b)),
            Compression::None => Box::new(b),
        });
        self.pos = 0;
        Ok(())
    }

    fn stream_err(&self, offset: u64, len: usize, e: std::io::Error) -> Error {
        let what = match self.compression {
            Compression::Gzip => "gzip stream",
            Compression::Zlib => "zlib stream",
            Compression::None => "file",
        };
        match e.kind() {
            std::io::ErrorKind::UnexpectedEof => Error::invalid(
                &self.path,
                format!(
                    "truncated {what}: data ends before byte {} (needed {len} bytes at decoded offset {offset})",
                    offset + len as u64
                ),
            ),
            _ if self.compression != Compression::None => {
                Error::invalid(&self.path, format!("corrupt {what} at decoded offset {offset}: {e}"))
            }
            _ => Error::io(&self.path, e),
        }
    }

    /// Fills `buf` with the bytes at decompressed offset `offset`.
    fn read_at(&mut self, offset: u64, buf: &mut [u8]) -> Result<()> {
        if self.compression == Compression::None {
            use std::os::unix::fs::FileExt;
            if self.raw.is_none() {
                self.raw = Some(open_regular(&self.path)?.0);
            }
            let at = self
                .file_offset
                .checked_add(offset)
                .ok_or_else(|| Error::invalid(&self.path, "data offset overflows 64 bits"))?;
            let r = self.raw.as_ref().expect("opened").read_exact_at(buf, at);
            return r.map_err(|e| self.stream_err(offset, buf.len(), e));
        }
        if self.inner.is_none() || offset < self.pos {
            self.reopen()?;
        }
        // Skip forward by decoding into `buf` itself (at most one chunk).
        while self.pos < offset && !buf.is_empty() {
            let k = (offset - self.pos).min(buf.len() as u64) as usize;
            if let Err(e) = self.inner.as_mut().expect("opened").read_exact(&mut buf[..k]) {
                self.inner = None;
                return Err(self.stream_err(offset, buf.len(), e));
            }
            self.pos += k as u64;
        }
        if let Err(e) = self.inner.as_mut().expect("opened").read_exact(buf) {
            self.inner = None;
            return Err(self.stream_err(offset, buf.len(), e));
        }
        self.pos += buf.len() as u64;
        Ok(())
    }

    /// Converts the `out.len()` samples at decompressed offset `offset` into `out`, one chunk at a
    /// time.
    pub(crate) fn read_samples(
        &mut self,
        offset: u64,
        dtype: Dtype,
        big_endian: bool,
        rescale: Rescale,
        out: &mut [f32],
    ) -> Result<()> {
        let size = dtype.size();
        let per_chunk = STREAM_CHUNK / size;
        let mut chunk = std::mem::take(&mut self.chunk);
        chunk.resize(STREAM_CHUNK.min(out.len() * size), 0);
        let mut res = Ok(());
        for (i, o) in out.chunks_mut(per_chunk).enumerate() {
            let n = o.len() * size;
            let at = offset + (i * per_chunk * size) as u64;
            res = self.read_at(at, &mut chunk[..n]);
            if res.is_err() {
                break;
            }
            convert_samples(&chunk[..n], dtype, big_endian, rescale, o);
        }
        self.chunk = chunk;
        res
    }

    /// Checks that nothing follows decompressed offset `end` (where the last plane ended).
    pub(crate) fn expect_end(&mut self, end: u64) -> Result<()> {
        if self.compression == Compression::None || self.pos != end {
            return Ok(());
        }
        let mut one = [0u8; 1];
        let extra = match self.inner.as_mut() {
            Some(r) => r.read(&mut one).map_err(|e| self.stream_err(end, 1, e))?,
            None => return Ok(()),
        };
        if extra != 0 {
            return Err(Error::invalid(
                &self.path,
                format!("compressed data holds more than the expected {end} bytes"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convert_all_types_both_endians_and_rescale() {
        let mut out = [0f32; 2];
        let none = Rescale::NONE;
        convert_samples(&[0, 255], Dtype::U8, false, none, &mut out);
        assert_eq!(out, [0.0, 255.0]);
        convert_samples(&[0x80, 0x7f], Dtype::I8, true, none, &mut out);
        assert_eq!(out, [-128.0, 127.0]);
        convert_samples(&[0x01, 0x02, 0xff, 0xff], Dtype::U16, false, none, &mut out);
        assert_eq!(out, [513.0, 65535.0]);
        convert_samples(&[0x01, 0x02, 0xff, 0xff], Dtype::U16, true, none, &mut out);
        assert_eq!(out, [258.0, 65535.0]);
        convert_samples(&[0x00, 0x80, 0xff, 0xff], Dtype::I16, false, none, &mut out);
        assert_eq!(out, [-32768.0, -1.0]);
        let b: Vec<u8> = [(-7i32).to_be_bytes(), (1i32 << 20).to_be_bytes()].concat();
        convert_samples(&b, Dtype::I32, true, none, &mut out);
        assert_eq!(out, [-7.0, 1048576.0]);
        let b: Vec<u8> = [4000000000u32.to_le_bytes(), 3u32.to_le_bytes()].concat();
        convert_samples(&b, Dtype::U32, false, none, &mut out);
        assert_eq!(out, [4.0e9, 3.0]);
        let b: Vec<u8> = [1.5f32.to_be_bytes(), (-0.25f32).to_be_bytes()].concat();
        convert_samples(&b, Dtype::F32, true, none, &mut out);
        assert_eq!(out, [1.5, -0.25]);
        let b: Vec<u8> = [1e-3f64.to_le_bytes(), (-2.0f64).to_le_bytes()].concat();
        convert_samples(&b, Dtype::F64, false, none, &mut out);
        assert_eq!(out, [1e-3f64 as f32, -2.0]);
        // Rescale in f64: 2^31 - 1 is not an f32, but (v - 1) · 0.5 + 2 is computed exactly first.
        let b: Vec<u8> = [i32::MAX.to_le_bytes(), (-3i32).to_le_bytes()].concat();
        convert_samples(&b, Dtype::I32, false, Rescale { slope: 0.5, inter: 2.0 }, &mut out);
        assert_eq!(out, [(i32::MAX as f64 * 0.5 + 2.0) as f32, 0.5]);
    }

    #[test]
    fn stream_reads_by_chunk_forward_and_backward() {
        use std::io::Write;
        let d = tempfile::tempdir().unwrap();
        let n = STREAM_CHUNK / 2 * 3 + 7; // u16 samples spanning several chunks
        let raw: Vec<u8> = (0..n as u32).flat_map(|v| (v as u16).to_le_bytes()).collect();
        let p = d.path().join("x.gz");
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(b"HEADER").unwrap();
        e.write_all(&raw).unwrap();
        std::fs::write(&p, e.finish().unwrap()).unwrap();
        let q = d.path().join("x.raw");
        std::fs::write(&q, [&b"HEADER"[..], &raw].concat()).unwrap();
        for (path, c) in [(&p, Compression::Gzip), (&q, Compression::None)] {
            let mut s = SeqStream::new(path, 0, c);
            let mut out = vec![0f32; n - 10];
            for start in [5usize, 0, 9] {
                s.read_samples(6 + 2 * start as u64, Dtype::U16, false, Rescale::NONE, &mut out[..n - 10]).unwrap();
                assert!(out.iter().enumerate().all(|(i, &v)| v == ((i + start) as u16) as f32), "{c:?} {start}");
            }
            let mut all = vec![0f32; n];
            s.read_samples(6, Dtype::U16, false, Rescale::NONE, &mut all).unwrap();
            s.expect_end(6 + 2 * n as u64).unwrap();
            let e = s.read_samples(8, Dtype::U16, false, Rescale::NONE, &mut all).unwrap_err();
            assert!(e.to_string().contains("truncated"), "{e}");
        }
    }
}
