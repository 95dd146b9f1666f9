//! What every reader produces: the voxel type, the volume's metadata, the plane-reading trait and
//! the patient frame. Imports no reader (readers and the dispatcher both import this).

use crate::guard::InputFiles;
use crate::Result;
use std::path::PathBuf;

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
    fn input_files(&self) -> InputFiles {
        InputFiles::file(&self.meta().source, "the input")
    }
    /// The most bytes the reader itself keeps allocated while planes are read (its buffers,
    /// decoders and caches; not the caller's `out`), known when it is opened: the prep plan counts
    /// it inside `--mem`. 0 for a volume whose data the caller already holds (an in-memory volume);
    /// every file reader declares its own.
    fn resident_bytes(&self) -> u64 {
        0
    }
    /// The patient frame the file declares (identity, assumed, when it has none).
    fn orientation(&self) -> Orientation {
        Orientation::assumed()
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
    /// NRRD `space` (an anatomical space), `space directions` and `space origin`.
    Nrrd,
    /// The file carries no orientation (TIFF, OME-Zarr 0.4, raw, NIfTI with both codes 0, ...):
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

/// Signs that take a RAS vector (NIfTI's world frame) to LPS.
pub const RAS_TO_LPS: [f64; 3] = [-1.0, -1.0, 1.0];
/// Signs of a vector already in LPS.
pub const LPS: [f64; 3] = [1.0, 1.0, 1.0];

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
    /// normalising the columns. `to_lps` multiplies each world coordinate into LPS
    /// ([`RAS_TO_LPS`] for NIfTI, [`LPS`] when the affine is already LPS).
    pub(crate) fn from_affine(m: [[f64; 4]; 3], to_lps: [f64; 3], source: OrientationSource) -> Option<Orientation> {
        let sign = to_lps;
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
