//! Format dispatch for the inputs that are neither raw nor NRRD: DICOM (series directory or one
//! multi-frame file), NIfTI-1/2, MetaImage, TIFF (multi-page or a directory of slices) and
//! OME-Zarr. Consumes a path (and [`FormatOptions`]); produces a [`PlaneReader`] plus what the
//! file says about the patient frame ([`Orientation`]). Also holds the helpers the readers share:
//! sample conversion and a sequential byte stream over raw, gzip or zlib data that reopens on a
//! backwards request (so compressed inputs stream in constant memory).

use crate::volume::{Dtype, PlaneReader};
use crate::{Error, Result};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Which format [`detect`] recognised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Dicom,
    Nifti,
    MetaImage,
    Tiff,
    OmeZarr,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Dicom => "DICOM",
            Format::Nifti => "NIfTI",
            Format::MetaImage => "MetaImage",
            Format::Tiff => "TIFF",
            Format::OmeZarr => "OME-Zarr",
        }
    }
}

/// Where an [`Orientation`] came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrientationSource {
    /// DICOM ImageOrientationPatient / ImagePositionPatient.
    Dicom,
    /// NIfTI sform (sform_code > 0).
    NiftiSform,
    /// NIfTI qform quaternion (qform_code > 0).
    NiftiQform,
    /// MetaImage TransformMatrix and Offset.
    MetaImage,
    /// The file carries no orientation (TIFF, OME-Zarr 0.4, NIfTI with both codes 0, ...):
    /// identity directions and origin 0 are assumed.
    Assumed,
}

/// The patient frame of the voxel grid, always expressed in **LPS** (DICOM patient coordinates:
/// +x toward the patient's left, +y posterior, +z superior), millimetres. Voxel order is never
/// changed by the readers; this only records where the stored axes point.
#[derive(Clone, Debug, PartialEq)]
pub struct Orientation {
    /// `axes[a]` is the unit direction (LPS) in which voxel index `a` (0 = i/x, 1 = j/y, 2 = k/z)
    /// increases.
    pub axes: [[f64; 3]; 3],
    /// LPS position (mm) of the centre of voxel (0, 0, 0).
    pub origin: [f64; 3],
    pub source: OrientationSource,
}

impl Orientation {
    /// Identity directions, origin 0, marked as assumed (the file carries nothing).
    pub fn assumed() -> Orientation {
        Orientation {
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            origin: [0.0; 3],
            source: OrientationSource::Assumed,
        }
    }
    /// True when the file declared the frame (not [`OrientationSource::Assumed`]).
    pub fn is_known(&self) -> bool {
        self.source != OrientationSource::Assumed
    }
    /// Builds an orientation from a 3×4 voxel→world affine whose columns are spacing·direction,
    /// normalising the columns. `ras` converts from RAS (NIfTI) to LPS by negating x and y.
    pub(crate) fn from_affine(m: [[f64; 4]; 3], ras: bool, source: OrientationSource) -> Option<Orientation> {
        let sign = if ras { [-1.0, -1.0, 1.0] } else { [1.0, 1.0, 1.0] };
        let mut axes = [[0.0; 3]; 3];
        for (a, axis) in axes.iter_mut().enumerate() {
            let v = [m[0][a] * sign[0], m[1][a] * sign[1], m[2][a] * sign[2]];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if !(n.is_finite() && n > 0.0) {
                return None;
            }
            *axis = [v[0] / n, v[1] / n, v[2] / n];
        }
        let origin = [m[0][3] * sign[0], m[1][3] * sign[1], m[2][3] * sign[2]];
        if origin.iter().any(|o| !o.is_finite()) {
            return None;
        }
        Some(Orientation { axes, origin, source })
    }
}

/// Options for [`open_other_with`].
#[derive(Clone, Debug, Default)]
pub struct FormatOptions {
    /// DICOM: the SeriesInstanceUID to read when a directory holds several series.
    pub dicom_series: Option<String>,
    /// OME-Zarr: the multiscale level (index into `datasets`, 0 = full resolution).
    pub zarr_level: usize,
}

/// A reader opened by [`open_other_with`], with what the file says about its frame.
pub struct Opened {
    pub format: Format,
    pub reader: Box<dyn PlaneReader>,
    pub orientation: Orientation,
}

impl std::fmt::Debug for Opened {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Opened")
            .field("format", &self.format)
            .field("meta", self.reader.meta())
            .field("orientation", &self.orientation)
            .finish()
    }
}

/// Opens `path` if it is DICOM, NIfTI, MetaImage, TIFF or OME-Zarr (default options);
/// `None` when it is none of these (the caller then tries raw/NRRD or reports an unknown format).
pub fn open_other(path: &Path) -> Option<Result<Box<dyn PlaneReader>>> {
    open_other_with(path, &FormatOptions::default()).map(|r| r.map(|o| o.reader))
}

/// As [`open_other`], with options, also returning the format and orientation.
pub fn open_other_with(path: &Path, opts: &FormatOptions) -> Option<Result<Opened>> {
    let format = detect(path)?;
    Some(open_as(path, format, opts))
}

/// Opens `path` as `format` (no detection).
pub fn open_as(path: &Path, format: Format, opts: &FormatOptions) -> Result<Opened> {
    match format {
        Format::Dicom => {
            let r = if path.is_dir() {
                super::dicom::DicomReader::open_dir(path, opts.dicom_series.as_deref())?
            } else {
                super::dicom::DicomReader::open_file(path)?
            };
            let orientation = r.orientation().clone();
            Ok(Opened { format, reader: Box::new(r), orientation })
        }
        Format::Nifti => {
            let r = super::nifti::NiftiReader::open(path)?;
            let orientation = r.orientation().clone();
            Ok(Opened { format, reader: Box::new(r), orientation })
        }
        Format::MetaImage => {
            let r = super::mhd::MetaImageReader::open(path)?;
            let orientation = r.orientation().clone();
            Ok(Opened { format, reader: Box::new(r), orientation })
        }
        Format::Tiff => {
            let r = super::tiff::TiffReader::open(path)?;
            let orientation = r.orientation().clone();
            Ok(Opened { format, reader: Box::new(r), orientation })
        }
        Format::OmeZarr => {
            let r = super::zarr::ZarrReader::open(path, opts.zarr_level)?;
            let orientation = r.orientation().clone();
            Ok(Opened { format, reader: Box::new(r), orientation })
        }
    }
}

fn lower_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default()
}

/// Recognises a format by content first, extension second. `None` for anything else (including
/// NRRD and raw, which `volume::open` handles).
pub fn detect(path: &Path) -> Option<Format> {
    if path.is_dir() {
        if path.join(".zattrs").is_file() || path.join(".zgroup").is_file() || path.join("zarr.json").is_file() {
            return Some(Format::OmeZarr);
        }
        let entries = super::tiff::list_dir_files(path).ok()?;
        if entries.iter().any(|p| is_tiff_name(p)) {
            // Only when the TIFF slices outnumber anything DICOM-like (mixed folders are DICOM).
            let dicom = entries.iter().take(64).any(|p| sniff_dicom(p));
            if !dicom {
                return Some(Format::Tiff);
            }
        }
        if entries.iter().any(|p| sniff_dicom(p)) {
            return Some(Format::Dicom);
        }
        return None;
    }
    let name = lower_name(path);
    let mut head = [0u8; 132];
    let n = open_regular_nonblocking(path).and_then(|mut f| read_up_to(&mut f, &mut head)).unwrap_or(0);
    let head = &head[..n];
    if n >= 132 && &head[128..132] == b"DICM" {
        return Some(Format::Dicom);
    }
    if n >= 4 && (&head[..4] == b"II*\0" || &head[..4] == b"MM\0*" || &head[..4] == b"II+\0" || &head[..4] == b"MM\0+")
    {
        return Some(Format::Tiff);
    }
    if super::nifti::sniff(head) {
        return Some(Format::Nifti);
    }
    if n >= 2 && head[0] == 0x1f && head[1] == 0x8b {
        // gzip: look at the decompressed start for a NIfTI header.
        let mut buf = [0u8; 348];
        let m = open_regular_nonblocking(path)
            .map(|f| flate2::read::MultiGzDecoder::new(BufReader::new(f)))
            .and_then(|mut d| read_up_to(&mut d, &mut buf))
            .unwrap_or(0);
        if super::nifti::sniff(&buf[..m]) || name.ends_with(".nii.gz") {
            return Some(Format::Nifti);
        }
        return None;
    }
    if name.ends_with(".mhd") || name.ends_with(".mha") || super::mhd::sniff(head) {
        return Some(Format::MetaImage);
    }
    if name.ends_with(".nii") || name.ends_with(".hdr") {
        return Some(Format::Nifti);
    }
    if name.ends_with(".dcm") {
        return Some(Format::Dicom);
    }
    None
}

pub(crate) fn is_tiff_name(p: &Path) -> bool {
    let n = lower_name(p);
    n.ends_with(".tif") || n.ends_with(".tiff")
}

/// True when `p` is a file with the DICOM preamble ("DICM" at byte 128).
pub(crate) fn sniff_dicom(p: &Path) -> bool {
    let mut head = [0u8; 132];
    match open_regular_nonblocking(p).and_then(|mut f| read_up_to(&mut f, &mut head)) {
        Ok(132) => &head[128..132] == b"DICM",
        _ => false,
    }
}

/// Opens `p` for reading and refuses anything but a regular file. `O_NONBLOCK` makes opening a FIFO
/// return at once instead of waiting for a writer (a blocked open would also ignore SIGINT/SIGTERM,
/// whose handler only sets a flag); on a regular file the flag has no effect.
pub(crate) fn open_regular_nonblocking(p: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    let f = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK).open(p)?;
    if !f.metadata()?.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (directory, FIFO or device)",
        ));
    }
    Ok(f)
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

/// Converts `out.len()` samples of `dtype` from `bytes` (which must hold exactly that many) to
/// f32, as `value · slope + inter` (pass 1, 0 for no rescale).
pub(crate) fn convert_samples(bytes: &[u8], dtype: Dtype, big_endian: bool, slope: f64, inter: f64, out: &mut [f32]) {
    let sz = dtype.size();
    debug_assert_eq!(bytes.len(), out.len() * sz);
    macro_rules! conv {
        ($t:ty) => {{
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact(sz)) {
                let a: [u8; std::mem::size_of::<$t>()] = c.try_into().unwrap();
                let v = if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) };
                *o = v as f32;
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
        Dtype::F64 => {
            for (o, c) in out.iter_mut().zip(bytes.chunks_exact(8)) {
                let a: [u8; 8] = c.try_into().unwrap();
                let v = if big_endian { f64::from_be_bytes(a) } else { f64::from_le_bytes(a) };
                // Rescale in f64 before narrowing.
                *o = (v * slope + inter) as f32;
            }
            return;
        }
    }
    if slope != 1.0 || inter != 0.0 {
        if matches!(dtype, Dtype::U32 | Dtype::I32) {
            // Recompute in f64: large 32-bit integers lose bits in f32 before the rescale.
            macro_rules! conv64 {
                ($t:ty) => {{
                    for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                        let a: [u8; 4] = c.try_into().unwrap();
                        let v = if big_endian { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) };
                        *o = (v as f64 * slope + inter) as f32;
                    }
                }};
            }
            if dtype == Dtype::U32 {
                conv64!(u32)
            } else {
                conv64!(i32)
            }
        } else {
            for o in out.iter_mut() {
                *o = (*o as f64 * slope + inter) as f32;
            }
        }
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
/// stream starts in the file. Reads must mostly go forward: compressed data decodes sequentially,
/// and a request before the current position reopens the file and decodes from the start.
pub(crate) struct SeqStream {
    path: PathBuf,
    file_offset: u64,
    compression: Compression,
    inner: Option<Box<dyn Read + Send>>,
    /// Decompressed offset of the next byte `inner` yields.
    pos: u64,
    raw: Option<File>,
    scratch: Vec<u8>,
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
            scratch: Vec::new(),
        }
    }

    /// The file the stream reads.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    fn reopen(&mut self) -> Result<()> {
        let mut f = open_regular_nonblocking(&self.path).map_err(|e| Error::io(&self.path, e))?;
        f.seek(SeekFrom::Start(self.file_offset)).map_err(|e| Error::io(&self.path, e))?;
        let b = BufReader::with_capacity(1 << 16, f);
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
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            Error::invalid(
                &self.path,
                format!(
                    "truncated {what}: data ends before byte {} (needed {len} bytes at decoded offset {offset})",
                    offset + len as u64
                ),
            )
        } else if self.compression != Compression::None {
            Error::invalid(&self.path, format!("corrupt {what} at decoded offset {offset}: {e}"))
        } else {
            Error::io(&self.path, e)
        }
    }

    /// Fills `buf` with the bytes at decompressed offset `offset`.
    pub(crate) fn read_at(&mut self, offset: u64, buf: &mut [u8]) -> Result<()> {
        if self.compression == Compression::None {
            if self.raw.is_none() {
                self.raw = Some(open_regular_nonblocking(&self.path).map_err(|e| Error::io(&self.path, e))?);
            }
            let f = self.raw.as_mut().unwrap();
            let at = self
                .file_offset
                .checked_add(offset)
                .ok_or_else(|| Error::invalid(&self.path, "data offset overflows 64 bits".to_string()))?;
            let r = f.seek(SeekFrom::Start(at)).and_then(|_| f.read_exact(buf));
            return r.map_err(|e| self.stream_err(offset, buf.len(), e));
        }
        if self.inner.is_none() || offset < self.pos {
            self.reopen()?;
        }
        // Skip forward by decoding into a small scratch buffer.
        if self.scratch.is_empty() {
            self.scratch = vec![0u8; 1 << 16];
        }
        while self.pos < offset {
            let k = ((offset - self.pos) as usize).min(self.scratch.len());
            let inner = self.inner.as_mut().unwrap();
            let r = inner.read_exact(&mut self.scratch[..k]);
            if let Err(e) = r {
                self.inner = None;
                return Err(self.stream_err(offset, buf.len(), e));
            }
            self.pos += k as u64;
        }
        let inner = self.inner.as_mut().unwrap();
        if let Err(e) = inner.read_exact(buf) {
            self.inner = None;
            return Err(self.stream_err(offset, buf.len(), e));
        }
        self.pos += buf.len() as u64;
        Ok(())
    }
}

/// Splits a plane request into a checked byte range: plane `z` of `plane_bytes` after `base`.
pub(crate) fn plane_offset(path: &Path, base: u64, z: usize, plane_bytes: usize) -> Result<u64> {
    (z as u64)
        .checked_mul(plane_bytes as u64)
        .and_then(|o| o.checked_add(base))
        .ok_or_else(|| Error::invalid(path, format!("offset of plane {z} overflows 64 bits")))
}

/// Common argument checks for `read_plane`.
pub(crate) fn check_plane_args(meta: &super::VolumeMeta, z: usize, out: &[f32]) -> Result<()> {
    let n = meta.dims[0] * meta.dims[1];
    if z >= meta.dims[2] {
        return Err(Error::usage(format!(
            "{}: plane {z} requested, the volume has {} planes",
            meta.source.display(),
            meta.dims[2]
        )));
    }
    if out.len() != n {
        return Err(Error::usage(format!(
            "{}: plane buffer has {} values, a plane has {n}",
            meta.source.display(),
            out.len()
        )));
    }
    Ok(())
}

/// Validates dims (all ≥ 1, plane and volume byte sizes fit in memory types).
pub(crate) fn check_dims(path: &Path, dims: [u64; 3], elem: usize) -> Result<[usize; 3]> {
    if dims.iter().any(|&d| d == 0) {
        return Err(Error::invalid(path, format!("zero size in dims {dims:?}")));
    }
    let total = crate::util::checked_product(path, "volume size", &[dims[0], dims[1], dims[2], elem as u64])?;
    let _ = total;
    let plane = crate::util::checked_product(path, "plane size", &[dims[0], dims[1], elem as u64])?;
    // A plane buffer is allocated per read: refuse planes over 4 GiB (no real scan has them; a
    // corrupt header easily does).
    if plane > 1 << 32 {
        return Err(Error::invalid(path, format!("plane of {}×{} voxels is implausibly large", dims[0], dims[1])));
    }
    let to = |v: u64| usize::try_from(v).map_err(|_| Error::invalid(path, format!("size {v} does not fit in memory")));
    Ok([to(dims[0])?, to(dims[1])?, to(dims[2])?])
}
