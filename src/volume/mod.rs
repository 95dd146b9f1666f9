//! Volumes on disk, read plane by plane. Consumes an input path; produces z-planes of f32 voxels in
//! the input's original units for `prep`. Every reader validates sizes against the real file
//! before trusting them, and never needs the whole volume in memory.

use crate::Result;
use std::path::{Path, PathBuf};

/// Voxel type of an input file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Dtype {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl Dtype {
    pub fn size(self) -> usize {
        match self {
            Dtype::U8 | Dtype::I8 => 1,
            Dtype::U16 | Dtype::I16 => 2,
            Dtype::U32 | Dtype::I32 | Dtype::F32 => 4,
            Dtype::F64 => 8,
        }
    }
    /// Stable numeric code used in the .fvs header.
    pub fn code(self) -> u8 {
        self as u8
    }
    pub fn from_code(c: u8) -> Option<Dtype> {
        use Dtype::*;
        [U8, I8, U16, I16, U32, I32, F32, F64].get(c as usize).copied()
    }
    pub fn name(self) -> &'static str {
        match self {
            Dtype::U8 => "u8",
            Dtype::I8 => "i8",
            Dtype::U16 => "u16",
            Dtype::I16 => "i16",
            Dtype::U32 => "u32",
            Dtype::I32 => "i32",
            Dtype::F32 => "f32",
            Dtype::F64 => "f64",
        }
    }
}

/// What a reader knows about its volume.
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeMeta {
    /// Voxels along x, y, z (x fastest in memory).
    pub dims: [usize; 3],
    /// Distance between voxel centres along x, y, z (world units, e.g. mm).
    pub spacing: [f64; 3],
    /// Voxel type in the file (values are converted to f32 in original units, after any rescale).
    pub dtype: Dtype,
    /// The file (or directory) the volume comes from, for error messages.
    pub source: PathBuf,
}

/// A volume that yields z-planes. Planes may be requested in any order; increasing order is the
/// fast path (sequential formats reopen on a backwards request).
pub trait PlaneReader: Send {
    fn meta(&self) -> &VolumeMeta;
    /// Fills `out` (length dims[0]·dims[1], x fastest) with plane `z` converted to f32.
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()>;
    /// Every file (and directory) the volume is read from, so that no output replaces one of
    /// them ([`crate::guard`]). The default is the source alone; readers with detached data,
    /// slice files or chunk directories report those too.
    fn input_files(&self) -> crate::guard::InputFiles {
        crate::guard::InputFiles::file(&self.meta().source, "the input")
    }
}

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

pub mod dicom;
pub mod formats;
pub mod mem;
pub mod mhd;
pub mod nifti;
pub mod nrrd;
pub mod raw;
pub mod tiff;
pub mod zarr;

pub use nrrd::NrrdReader;
pub use raw::RawReader;

/// The formats `open` recognises by content, for the "unsupported" message.
pub const SUPPORTED_FORMATS: &str = "NRRD (.nrrd, or .nhdr with a detached data file; raw or gzip encoding), \
DICOM series (a directory) or multi-frame file, NIfTI-1/2 (.nii, .nii.gz, .hdr/.img), MetaImage (.mhd, .mha), \
TIFF (multi-page file or a directory of slices), OME-Zarr (NGFF 0.4 directory), \
and headerless raw with --raw-dims/--raw-dtype";

/// Opens `path`: raw when `raw.dims` is given, otherwise by content (NRRD magic `NRRD000`); the
/// other raw fields only apply to raw input and are ignored otherwise (a CLI may carry defaults).
pub fn open(path: &Path, raw: &RawOptions) -> Result<Box<dyn PlaneReader>> {
    open_with(path, raw, &formats::FormatOptions::default())
}

/// As [`open`], with the options of the DICOM and OME-Zarr readers (series, level).
pub fn open_with(path: &Path, raw: &RawOptions, opts: &formats::FormatOptions) -> Result<Box<dyn PlaneReader>> {
    if raw.dims.is_some() {
        return Ok(Box::new(RawReader::open(path, raw)?));
    }
    if let Some(r) = formats::open_other_with(path, opts) {
        return r.map(|o| o.reader);
    }
    match detect(path)? {
        // The one dispatch point: readers for other formats (DICOM, NIfTI, TIFF, Zarr, MHD) add a
        // `Format` variant, its detection in `detect`, and an arm here.
        Format::Nrrd => Ok(Box::new(NrrdReader::open(path)?)),
    }
}

/// A format recognised by [`detect`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Nrrd,
}

/// Recognises the format of `path` from its content (never from the extension alone, which lies).
pub fn detect(path: &Path) -> Result<Format> {
    use std::io::Read;
    let md = std::fs::metadata(path).map_err(|e| crate::Error::io(path, e))?;
    if md.is_dir() {
        // Directory formats (a DICOM series, an OME-Zarr store) are recognised here.
        return Err(crate::Error::unsupported(
            path,
            format!("a directory is not a volume fv can read yet; supported formats: {SUPPORTED_FORMATS}"),
        ));
    }
    let (file, _) = raw::open_regular(path)?;
    // Enough for every magic we know of (DICOM puts "DICM" at byte 128, NIfTI-1 its magic at 344).
    let mut magic = Vec::with_capacity(512);
    file.take(512).read_to_end(&mut magic).map_err(|e| crate::Error::io(path, e))?;
    if magic.starts_with(b"NRRD000") {
        return Ok(Format::Nrrd);
    }
    Err(crate::Error::unsupported(path, format!("unrecognised file format; supported formats: {SUPPORTED_FORMATS}")))
}
