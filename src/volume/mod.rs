//! Volumes on disk, read plane by plane. Consumes an input path and [`OpenOptions`]; produces an
//! [`Opened`] reader of z-planes of f32 voxels in the input's original units for `prep`, with
//! what the file says about the patient frame. Every reader validates sizes against the real file
//! before trusting them, declares the memory it keeps ([`PlaneReader::resident_bytes`]) and never
//! needs the whole volume in memory.
//!
//! Imports run one way: this dispatcher → the readers (one module per format) → the shared
//! [`meta`] types and [`io`] helpers, which import no reader.

pub mod dicom;
pub mod io;
pub mod mem;
pub mod meta;
pub mod mhd;
pub mod nifti;
pub mod nrrd;
pub mod raw;
pub mod tiff;
pub mod zarr;

pub use meta::{Dtype, Orientation, OrientationSource, PlaneReader, VolumeMeta};
pub use nrrd::NrrdReader;
pub use raw::{RawOptions, RawReader};

use crate::{Error, Result};
use std::path::Path;

/// The formats `open` reads, for the "unsupported" message.
pub const SUPPORTED_FORMATS: &str = "NRRD (.nrrd, or .nhdr with a detached data file; raw or gzip encoding), \
DICOM series (a directory) or multi-frame file, NIfTI-1/2 (.nii, .nii.gz, .hdr/.img), MetaImage (.mhd, .mha), \
TIFF (multi-page file or a directory of slices), OME-Zarr (NGFF 0.4/0.5 directory), \
and headerless raw with --raw-dims/--raw-dtype";

/// An input format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Headerless raw: never detected, chosen by [`RawOptions::dims`].
    Raw,
    Nrrd,
    Dicom,
    Nifti,
    MetaImage,
    Tiff,
    OmeZarr,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Raw => "raw",
            Format::Nrrd => "NRRD",
            Format::Dicom => "DICOM",
            Format::Nifti => "NIfTI",
            Format::MetaImage => "MetaImage",
            Format::Tiff => "TIFF",
            Format::OmeZarr => "OME-Zarr",
        }
    }
}

/// How to open an input.
#[derive(Clone, Debug, Default)]
pub struct OpenOptions {
    /// Headerless raw input: used when `raw.dims` is given (the other raw fields then apply).
    pub raw: RawOptions,
    /// DICOM: the SeriesInstanceUID to read when a directory holds several series.
    pub dicom_series: Option<String>,
    /// OME-Zarr: the multiscale level (index into `datasets`, 0 = full resolution).
    pub zarr_level: usize,
}

/// A reader opened by [`open`], with its format and what the file says about its frame.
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

/// Recognises the format of `path` by content first, extension second; `None` when it is none
/// fv reads (raw is never recognised: it has no content to recognise).
pub fn detect(path: &Path) -> Option<Format> {
    if path.is_dir() {
        if ["zarr.json", ".zattrs", ".zgroup"].iter().any(|n| path.join(n).is_file()) {
            return Some(Format::OmeZarr);
        }
        let entries = io::list_dir_files(path).ok()?;
        // TIFF slices only when no DICOM is among the first files (mixed folders are DICOM).
        if entries.iter().any(|p| tiff::is_tiff_name(p)) && !entries.iter().take(64).any(|p| dicom::sniff(p)) {
            return Some(Format::Tiff);
        }
        return entries.iter().any(|p| dicom::sniff(p)).then_some(Format::Dicom);
    }
    let name = io::lower_name(path);
    // Enough for every magic fv knows ("DICM" at byte 128, the NIfTI-1 magic at 344).
    let head = io::head_bytes(path, 512);
    if head.starts_with(b"NRRD000") {
        return Some(Format::Nrrd);
    }
    if dicom::sniff_head(&head) {
        return Some(Format::Dicom);
    }
    if tiff::sniff(&head) {
        return Some(Format::Tiff);
    }
    if nifti::sniff(&head) || nifti::sniff_gzip(path, &head) {
        return Some(Format::Nifti);
    }
    if head.starts_with(&[0x1f, 0x8b]) {
        // gzip that is not a NIfTI inside: only a .nii.gz name still says NIfTI (its reader then
        // names what is wrong).
        return name.ends_with(".nii.gz").then_some(Format::Nifti);
    }
    if name.ends_with(".mhd") || name.ends_with(".mha") || mhd::sniff(&head) {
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

/// Opens `path`: raw when `opts.raw.dims` is given, otherwise the format [`detect`] recognises.
/// `dicom_series` and a non-zero `zarr_level` are usage errors for other formats.
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Opened> {
    let format = if opts.raw.dims.is_some() {
        Format::Raw
    } else {
        // Name what is wrong with the path itself (missing, FIFO, ...) before "unrecognised".
        let md = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        match detect(path) {
            Some(f) => f,
            None if md.is_dir() => {
                return Err(Error::unsupported(
                    path,
                    format!("a directory that is no DICOM series, TIFF slice directory or OME-Zarr image; supported formats: {SUPPORTED_FORMATS}"),
                ))
            }
            None => {
                io::open_regular(path)?;
                return Err(Error::unsupported(
                    path,
                    format!("unrecognised file format; supported formats: {SUPPORTED_FORMATS}"),
                ));
            }
        }
    };
    if opts.dicom_series.is_some() && format != Format::Dicom {
        return Err(Error::usage(format!("--series: {} is {}, not a DICOM directory", path.display(), format.name())));
    }
    if opts.zarr_level != 0 && format != Format::OmeZarr {
        return Err(Error::usage(format!("--zarr-level: {} is {}, not OME-Zarr", path.display(), format.name())));
    }
    let reader: Box<dyn PlaneReader> = match format {
        Format::Raw => Box::new(RawReader::open(path, &opts.raw)?),
        Format::Nrrd => Box::new(NrrdReader::open(path)?),
        Format::Dicom if path.is_dir() => Box::new(dicom::DicomReader::open_dir(path, opts.dicom_series.as_deref())?),
        Format::Dicom => Box::new(dicom::DicomReader::open_file(path)?),
        Format::Nifti => Box::new(nifti::NiftiReader::open(path)?),
        Format::MetaImage => Box::new(mhd::MetaImageReader::open(path)?),
        Format::Tiff => Box::new(tiff::TiffReader::open(path)?),
        Format::OmeZarr => Box::new(zarr::ZarrReader::open(path, opts.zarr_level)?),
    };
    let orientation = reader.orientation();
    Ok(Opened { format, reader, orientation })
}
