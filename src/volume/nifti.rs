//! NIfTI-1 and NIfTI-2 reader. Consumes a `.nii` / `.nii.gz` single file (or a `.hdr` + `.img`
//! pair); produces z-planes of f32 after `scl_slope`/`scl_inter` (applied when slope ≠ 0).
//! The header is parsed by hand (348 bytes for NIfTI-1, 540 for NIfTI-2, byte order from
//! `sizeof_hdr`); voxels stream sequentially, gzip included, without holding the volume.

use super::io::{check_dims, check_plane_request, plane_offset, read_up_to, Compression, Rescale, SeqStream};
use super::meta::{Dtype, Orientation, OrientationSource, PlaneReader, VolumeMeta, RAS_TO_LPS};
use crate::{Error, Result};
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// The header fields fv uses, decoded from either NIfTI version.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    /// 1 or 2.
    pub version: u8,
    pub big_endian: bool,
    /// `dim[0..8]`.
    pub dim: [i64; 8],
    pub datatype: i16,
    pub bitpix: i16,
    /// `pixdim[0..8]` (`pixdim[0]` is qfac).
    pub pixdim: [f64; 8],
    pub vox_offset: f64,
    pub scl_slope: f64,
    pub scl_inter: f64,
    pub xyzt_units: i32,
    pub qform_code: i32,
    pub sform_code: i32,
    /// quatern_b, c, d, qoffset_x, y, z.
    pub quatern: [f64; 6],
    /// srow_x, srow_y, srow_z.
    pub srow: [[f64; 4]; 3],
    /// "n+1", "ni1", "n+2" or "ni2".
    pub magic: String,
}

/// True when `head` starts with a NIfTI-1/2 header (sizeof_hdr and magic).
pub fn sniff(head: &[u8]) -> bool {
    if head.len() >= 348 {
        let le = i32::from_le_bytes(head[0..4].try_into().unwrap());
        let be = i32::from_be_bytes(head[0..4].try_into().unwrap());
        if (le == 348 || be == 348) && (&head[344..347] == b"n+1" || &head[344..347] == b"ni1") {
            return true;
        }
    }
    if head.len() >= 12 {
        let le = i32::from_le_bytes(head[0..4].try_into().unwrap());
        let be = i32::from_be_bytes(head[0..4].try_into().unwrap());
        if (le == 540 || be == 540) && (&head[4..7] == b"n+2" || &head[4..7] == b"ni2") {
            return true;
        }
    }
    false
}

/// True when `head` starts a gzip stream whose decompressed start is a NIfTI header (`.nii.gz`).
pub fn sniff_gzip(path: &Path, head: &[u8]) -> bool {
    if !head.starts_with(&[0x1f, 0x8b]) {
        return false;
    }
    let mut buf = [0u8; 348];
    let n = super::io::open_regular(path)
        .ok()
        .and_then(|(f, _)| read_up_to(&mut flate2::read::MultiGzDecoder::new(BufReader::new(f)), &mut buf).ok())
        .unwrap_or(0);
    sniff(&buf[..n])
}

struct Rd<'a> {
    b: &'a [u8],
    be: bool,
}
impl Rd<'_> {
    fn i16(&self, o: usize) -> i16 {
        let a = self.b[o..o + 2].try_into().unwrap();
        if self.be {
            i16::from_be_bytes(a)
        } else {
            i16::from_le_bytes(a)
        }
    }
    fn i32(&self, o: usize) -> i32 {
        let a = self.b[o..o + 4].try_into().unwrap();
        if self.be {
            i32::from_be_bytes(a)
        } else {
            i32::from_le_bytes(a)
        }
    }
    fn i64(&self, o: usize) -> i64 {
        let a = self.b[o..o + 8].try_into().unwrap();
        if self.be {
            i64::from_be_bytes(a)
        } else {
            i64::from_le_bytes(a)
        }
    }
    fn f32(&self, o: usize) -> f64 {
        let a = self.b[o..o + 4].try_into().unwrap();
        (if self.be { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) }) as f64
    }
    fn f64(&self, o: usize) -> f64 {
        let a = self.b[o..o + 8].try_into().unwrap();
        if self.be {
            f64::from_be_bytes(a)
        } else {
            f64::from_le_bytes(a)
        }
    }
}

impl NiftiHeader {
    /// Parses a header from its first bytes (at least 348 for NIfTI-1, 540 for NIfTI-2).
    pub fn parse(path: &Path, b: &[u8]) -> Result<NiftiHeader> {
        if b.len() < 4 {
            return Err(Error::invalid(path, "file too short for a NIfTI header"));
        }
        let le = i32::from_le_bytes(b[0..4].try_into().unwrap());
        let be = i32::from_be_bytes(b[0..4].try_into().unwrap());
        let (size, big_endian) = match (le, be) {
            (348, _) => (348, false),
            (_, 348) => (348, true),
            (540, _) => (540, false),
            (_, 540) => (540, true),
            _ => {
                return Err(Error::invalid(
                    path,
                    format!("NIfTI sizeof_hdr is {le} (must be 348 for NIfTI-1 or 540 for NIfTI-2)"),
                ))
            }
        };
        if b.len() < size {
            return Err(Error::invalid(path, format!("truncated NIfTI header: {} of {size} bytes", b.len())));
        }
        let r = Rd { b, be: big_endian };
        let h = if size == 348 {
            let magic = String::from_utf8_lossy(&b[344..347]).into_owned();
            if magic != "n+1" && magic != "ni1" {
                return Err(Error::invalid(
                    path,
                    format!("NIfTI-1 magic is {:?} (expected \"n+1\" or \"ni1\")", &b[344..348]),
                ));
            }
            let mut dim = [0i64; 8];
            let mut pixdim = [0f64; 8];
            for i in 0..8 {
                dim[i] = r.i16(40 + 2 * i) as i64;
                pixdim[i] = r.f32(76 + 4 * i);
            }
            let mut srow = [[0f64; 4]; 3];
            for (row, s) in srow.iter_mut().enumerate() {
                for (c, v) in s.iter_mut().enumerate() {
                    *v = r.f32(280 + 16 * row + 4 * c);
                }
            }
            let mut quatern = [0f64; 6];
            for (i, q) in quatern.iter_mut().enumerate() {
                *q = r.f32(256 + 4 * i);
            }
            NiftiHeader {
                version: 1,
                big_endian,
                dim,
                datatype: r.i16(70),
                bitpix: r.i16(72),
                pixdim,
                vox_offset: r.f32(108),
                scl_slope: r.f32(112),
                scl_inter: r.f32(116),
                xyzt_units: b[123] as i32,
                qform_code: r.i16(252) as i32,
                sform_code: r.i16(254) as i32,
                quatern,
                srow,
                magic,
            }
        } else {
            let magic = String::from_utf8_lossy(&b[4..7]).into_owned();
            if magic != "n+2" && magic != "ni2" {
                return Err(Error::invalid(
                    path,
                    format!("NIfTI-2 magic is {:?} (expected \"n+2\" or \"ni2\")", &b[4..12]),
                ));
            }
            let mut dim = [0i64; 8];
            let mut pixdim = [0f64; 8];
            for i in 0..8 {
                dim[i] = r.i64(16 + 8 * i);
                pixdim[i] = r.f64(104 + 8 * i);
            }
            let mut srow = [[0f64; 4]; 3];
            for (row, s) in srow.iter_mut().enumerate() {
                for (c, v) in s.iter_mut().enumerate() {
                    *v = r.f64(400 + 32 * row + 8 * c);
                }
            }
            let mut quatern = [0f64; 6];
            for (i, q) in quatern.iter_mut().enumerate() {
                *q = r.f64(352 + 8 * i);
            }
            NiftiHeader {
                version: 2,
                big_endian,
                dim,
                datatype: r.i16(12),
                bitpix: r.i16(14),
                pixdim,
                vox_offset: r.i64(168) as f64,
                scl_slope: r.f64(176),
                scl_inter: r.f64(184),
                xyzt_units: r.i32(500),
                qform_code: r.i32(344),
                sform_code: r.i32(348),
                quatern,
                srow,
                magic,
            }
        };
        Ok(h)
    }

    /// Voxel type for a NIfTI datatype code.
    pub fn dtype(&self, path: &Path) -> Result<Dtype> {
        let (dt, bits) = match self.datatype {
            2 => (Dtype::U8, 8),
            4 => (Dtype::I16, 16),
            8 => (Dtype::I32, 32),
            16 => (Dtype::F32, 32),
            64 => (Dtype::F64, 64),
            256 => (Dtype::I8, 8),
            512 => (Dtype::U16, 16),
            768 => (Dtype::U32, 32),
            1 | 32 | 128 | 1024 | 1280 | 1536 | 1792 | 2048 | 2304 => {
                return Err(Error::unsupported(
                    path,
                    format!(
                    "NIfTI datatype {} ({}); supported: uint8, int8, int16, uint16, int32, uint32, float32, float64",
                    self.datatype,
                    match self.datatype {
                        1 => "binary",
                        32 => "complex64",
                        128 => "rgb24",
                        1024 => "int64",
                        1280 => "uint64",
                        1536 => "float128",
                        1792 => "complex128",
                        2048 => "complex256",
                        _ => "rgba32",
                    }
                ),
                ))
            }
            d => return Err(Error::invalid(path, format!("unknown NIfTI datatype code {d}"))),
        };
        if self.bitpix as i32 != bits {
            return Err(Error::invalid(
                path,
                format!("NIfTI bitpix {} does not match datatype {} ({} bits)", self.bitpix, self.datatype, bits),
            ));
        }
        Ok(dt)
    }

    /// The patient frame: sform if set, else qform, else assumed.
    pub fn orientation(&self) -> Orientation {
        if self.sform_code > 0 {
            let s = self.srow;
            if let Some(o) = Orientation::from_affine(s, RAS_TO_LPS, OrientationSource::NiftiSform) {
                return o;
            }
        }
        if self.qform_code > 0 {
            let [b, c, d, qx, qy, qz] = self.quatern;
            let a2 = 1.0 - (b * b + c * c + d * d);
            let a = if a2 > 1e-7 { a2.sqrt() } else { 0.0 };
            let qfac = if self.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
            // Rotation matrix of the unit quaternion (NIfTI-1 header documentation, method 2).
            let r = [
                [a * a + b * b - c * c - d * d, 2.0 * (b * c - a * d), 2.0 * (b * d + a * c)],
                [2.0 * (b * c + a * d), a * a + c * c - b * b - d * d, 2.0 * (c * d - a * b)],
                [2.0 * (b * d - a * c), 2.0 * (c * d + a * b), a * a + d * d - c * c - b * b],
            ];
            let mut m = [[0.0; 4]; 3];
            for i in 0..3 {
                m[i][0] = r[i][0];
                m[i][1] = r[i][1];
                m[i][2] = r[i][2] * qfac;
            }
            m[0][3] = qx;
            m[1][3] = qy;
            m[2][3] = qz;
            if let Some(o) = Orientation::from_affine(m, RAS_TO_LPS, OrientationSource::NiftiQform) {
                return o;
            }
        }
        Orientation::assumed()
    }
}

/// Streaming NIfTI reader.
pub struct NiftiReader {
    meta: VolumeMeta,
    header: NiftiHeader,
    orientation: Orientation,
    stream: SeqStream,
    compression: Compression,
    data_offset: u64,
    plane_bytes: usize,
    rescale: Rescale,
}

fn read_header_bytes(path: &Path, gz: bool) -> Result<Vec<u8>> {
    let f = super::io::open_regular(path)?.0;
    let mut buf = vec![0u8; 540];
    let n = if gz {
        let mut d = flate2::read::MultiGzDecoder::new(BufReader::new(f));
        read_up_to(&mut d, &mut buf)
            .map_err(|e| Error::invalid(path, format!("corrupt gzip stream in the NIfTI header: {e}")))?
    } else {
        read_up_to(&mut BufReader::new(f), &mut buf).map_err(|e| Error::io(path, e))?
    };
    buf.truncate(n);
    Ok(buf)
}

fn is_gzip(path: &Path) -> Result<bool> {
    let mut m = [0u8; 2];
    let mut f = super::io::open_regular(path)?.0;
    let n = read_up_to(&mut f, &mut m).map_err(|e| Error::io(path, e))?;
    Ok(n == 2 && m == [0x1f, 0x8b])
}

impl NiftiReader {
    /// Opens a `.nii`, `.nii.gz`, or the `.hdr` of a `.hdr`/`.img` pair (gzip detected by content).
    pub fn open(path: &Path) -> Result<NiftiReader> {
        let gz = is_gzip(path)?;
        let hb = read_header_bytes(path, gz)?;
        let h = NiftiHeader::parse(path, &hb)?;
        let dtype = h.dtype(path)?;
        let nd = h.dim[0];
        if !(1..=7).contains(&nd) {
            return Err(Error::invalid(path, format!("NIfTI dim[0] = {nd} (must be 1..7)")));
        }
        let nd = nd as usize;
        let mut dims = [1u64; 3];
        for a in 0..nd.min(3) {
            let d = h.dim[a + 1];
            if d < 1 {
                return Err(Error::invalid(path, format!("NIfTI dim[{}] = {d} (must be ≥ 1)", a + 1)));
            }
            dims[a] = d as u64;
        }
        for a in 4..=nd {
            if h.dim[a] > 1 {
                return Err(Error::unsupported(
                    path,
                    format!(
                        "NIfTI with {} volumes (dim[{a}] = {}): only a single 3-D volume is read",
                        h.dim[4..=nd].iter().product::<i64>(),
                        h.dim[a]
                    ),
                ));
            }
        }
        let sizes = check_dims(path, dims, dtype)?;
        let dims = sizes.dims;
        let mut spacing = [1.0f64; 3];
        for a in 0..3 {
            let p = h.pixdim[a + 1].abs();
            if a < nd {
                if !(p.is_finite() && p > 0.0) {
                    return Err(Error::invalid(
                        path,
                        format!("NIfTI pixdim[{}] = {} (must be a positive spacing)", a + 1, h.pixdim[a + 1]),
                    ));
                }
                spacing[a] = p;
            } else if p.is_finite() && p > 0.0 {
                spacing[a] = p;
            }
        }
        // Units: xyzt_units & 7 is 1 = m, 2 = mm, 3 = µm, 0 = unknown (taken as mm).
        let unit = match h.xyzt_units & 7 {
            1 => 1000.0,
            3 => 0.001,
            _ => 1.0,
        };
        for s in spacing.iter_mut() {
            *s *= unit;
        }
        let (data_path, data_offset, data_gz) = if h.magic.starts_with("ni") {
            // Header/image pair: voxels in the .img beside the .hdr, starting at vox_offset.
            let img = pair_image(path)?;
            let g = is_gzip(&img)?;
            (img, h.vox_offset, g)
        } else {
            let min = if h.version == 1 { 352.0 } else { 544.0 };
            if !(h.vox_offset >= min - 4.0 && h.vox_offset.fract() == 0.0) {
                return Err(Error::invalid(
                    path,
                    format!("NIfTI vox_offset {} is invalid (must be an integer ≥ {})", h.vox_offset, min as i64 - 4),
                ));
            }
            (path.to_path_buf(), h.vox_offset, gz)
        };
        if !(data_offset >= 0.0 && data_offset.fract() == 0.0 && data_offset < 1e18) {
            return Err(Error::invalid(path, format!("NIfTI vox_offset {data_offset} is invalid")));
        }
        let data_offset = data_offset as u64;
        let (plane_bytes, total) = (sizes.plane_bytes, sizes.total_bytes);
        if !data_gz {
            let len = std::fs::metadata(&data_path).map_err(|e| Error::io(&data_path, e))?.len();
            let need = data_offset.checked_add(total).unwrap_or(u64::MAX);
            if len < need {
                return Err(Error::invalid(
                    &data_path,
                    format!(
                        "truncated NIfTI data: file has {len} bytes, header needs {need} (vox_offset {data_offset} + {}×{}×{}×{} bytes)",
                        dims[0], dims[1], dims[2], dtype.size()
                    ),
                ));
            }
        }
        let rescale = if h.scl_slope != 0.0 && h.scl_slope.is_finite() {
            Rescale { slope: h.scl_slope, inter: if h.scl_inter.is_finite() { h.scl_inter } else { 0.0 } }
        } else {
            Rescale::NONE
        };
        let compression = if data_gz { Compression::Gzip } else { Compression::None };
        let orientation = h.orientation();
        Ok(NiftiReader {
            meta: VolumeMeta { dims, spacing, dtype, source: path.to_path_buf() },
            stream: SeqStream::new(&data_path, 0, compression),
            compression,
            header: h,
            orientation,
            data_offset,
            plane_bytes,
            rescale,
        })
    }

    pub fn header(&self) -> &NiftiHeader {
        &self.header
    }
}

fn pair_image(hdr: &Path) -> Result<PathBuf> {
    let name = hdr.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.strip_suffix(".gz").unwrap_or(&name).trim_end_matches(".hdr").trim_end_matches(".HDR").to_string();
    for ext in [".img", ".img.gz", ".IMG"] {
        let p = hdr.with_file_name(format!("{stem}{ext}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(Error::invalid(hdr, format!("NIfTI header/image pair: {stem}.img not found beside the header")))
}

impl PlaneReader for NiftiReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::file(&self.meta.source, "the input");
        f.add_file(self.stream.path(), "the NIfTI image file of the input");
        f
    }
    fn resident_bytes(&self) -> u64 {
        SeqStream::resident_bytes(self.compression)
    }
    /// The patient frame (sform, else qform, else assumed), in LPS.
    fn orientation(&self) -> Orientation {
        self.orientation.clone()
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        let off = plane_offset(&self.meta.source, self.data_offset, z, self.plane_bytes)?;
        self.stream.read_samples(off, self.meta.dtype, self.header.big_endian, self.rescale, out)
    }
}
