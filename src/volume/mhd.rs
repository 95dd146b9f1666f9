//! MetaImage (ITK) reader. Consumes a `.mhd` header with a detached data file, or a `.mha` with
//! the data after the header (`ElementDataFile = LOCAL`), raw or zlib-compressed
//! (`CompressedData = True`); produces z-planes of f32. Streams: raw data is read by seeking,
//! compressed data decodes sequentially.

use super::io::{check_dims, check_plane_request, open_regular, plane_offset, Compression, Rescale, SeqStream, Sizes};
use super::meta::{Dtype, Orientation, OrientationSource, PlaneReader, VolumeMeta, LPS};
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// True when `head` looks like a MetaImage header (a known key on the first line).
pub fn sniff(head: &[u8]) -> bool {
    let s = String::from_utf8_lossy(head);
    let first = s.lines().next().unwrap_or("").trim_start();
    ["ObjectType", "NDims", "Comment", "ObjectSubType"]
        .iter()
        .any(|k| first.starts_with(k) && first[k.len()..].trim_start().starts_with('='))
}

/// Streaming MetaImage reader.
pub struct MetaImageReader {
    meta: VolumeMeta,
    orientation: Orientation,
    stream: SeqStream,
    compression: Compression,
    big_endian: bool,
    plane_bytes: usize,
}

fn parse_nums(path: &Path, key: &str, v: &str) -> Result<Vec<f64>> {
    v.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| Error::invalid(path, format!("MetaImage {key}: {t:?} is not a number")))
        })
        .collect()
}

fn parse_bool(v: &str) -> bool {
    matches!(v.trim().to_ascii_lowercase().as_str(), "true" | "1" | "yes")
}

/// The header's `key = value` fields up to `ElementDataFile` (the last one), its value and the
/// header's length in bytes (where `LOCAL` data starts).
struct Fields {
    map: BTreeMap<String, String>,
    data_file: String,
    header_len: u64,
}

impl Fields {
    fn read(path: &Path) -> Result<Fields> {
        let (f, _) = open_regular(path)?;
        let mut r = BufReader::new(f);
        let mut map = BTreeMap::new();
        let mut header_len: u64 = 0;
        let mut line = Vec::new();
        loop {
            line.clear();
            let n = r.read_until(b'\n', &mut line).map_err(|e| Error::io(path, e))?;
            if n == 0 {
                return Err(Error::invalid(path, "MetaImage header has no ElementDataFile line"));
            }
            header_len += n as u64;
            if header_len > 1 << 20 {
                return Err(Error::invalid(path, "MetaImage header longer than 1 MiB (no ElementDataFile line)"));
            }
            let text = String::from_utf8_lossy(&line);
            let text = text.trim();
            if text.is_empty() {
                continue;
            }
            let Some((k, v)) = text.split_once('=') else {
                return Err(Error::invalid(path, format!("MetaImage header line without '=': {text:?}")));
            };
            let (k, v) = (k.trim().to_string(), v.trim().to_string());
            if k == "ElementDataFile" {
                return Ok(Fields { map, data_file: v, header_len });
            }
            map.insert(k, v);
        }
    }

    fn get(&self, k: &str) -> Option<&str> {
        self.map.get(k).map(|s| s.as_str())
    }
}

/// NDims and DimSize (missing axes of 1- and 2-D images are 1).
fn dimensions(path: &Path, f: &Fields) -> Result<(usize, [u64; 3])> {
    if let Some(t) = f.get("ObjectType") {
        if !t.eq_ignore_ascii_case("Image") {
            return Err(Error::unsupported(path, format!("MetaImage ObjectType {t} (only Image)")));
        }
    }
    let ndims = f
        .get("NDims")
        .ok_or_else(|| Error::invalid(path, "MetaImage header has no NDims"))?
        .parse::<usize>()
        .map_err(|_| Error::invalid(path, "MetaImage NDims is not an integer"))?;
    if !(1..=3).contains(&ndims) {
        return Err(Error::unsupported(path, format!("MetaImage NDims = {ndims} (only 1 to 3)")));
    }
    let ds = f.get("DimSize").ok_or_else(|| Error::invalid(path, "MetaImage header has no DimSize"))?;
    let ds: Vec<u64> = ds
        .split_whitespace()
        .map(|t| t.parse::<u64>().map_err(|_| Error::invalid(path, format!("MetaImage DimSize: {t:?} is not a size"))))
        .collect::<Result<_>>()?;
    if ds.len() != ndims {
        return Err(Error::invalid(path, format!("MetaImage DimSize has {} values, NDims is {ndims}", ds.len())));
    }
    let mut dims = [1u64; 3];
    dims[..ndims].copy_from_slice(&ds);
    if let Some(c) = f.get("ElementNumberOfChannels") {
        if c.trim() != "1" {
            return Err(Error::unsupported(path, format!("MetaImage ElementNumberOfChannels = {c} (only 1)")));
        }
    }
    Ok((ndims, dims))
}

fn element_type(path: &Path, f: &Fields) -> Result<Dtype> {
    let et = f.get("ElementType").ok_or_else(|| Error::invalid(path, "MetaImage header has no ElementType"))?;
    Ok(match et {
        "MET_UCHAR" => Dtype::U8,
        "MET_CHAR" => Dtype::I8,
        "MET_USHORT" => Dtype::U16,
        "MET_SHORT" => Dtype::I16,
        "MET_UINT" | "MET_ULONG" => Dtype::U32,
        "MET_INT" | "MET_LONG" => Dtype::I32,
        "MET_FLOAT" => Dtype::F32,
        "MET_DOUBLE" => Dtype::F64,
        other => return Err(Error::unsupported(path, format!("MetaImage ElementType {other}"))),
    })
}

fn spacing(path: &Path, f: &Fields, ndims: usize) -> Result<[f64; 3]> {
    let mut spacing = [1.0f64; 3];
    if let Some(v) = f.get("ElementSpacing").or(f.get("ElementSize")) {
        let s = parse_nums(path, "ElementSpacing", v)?;
        if s.len() != ndims || s.iter().any(|&x| x <= 0.0) {
            return Err(Error::invalid(path, format!("MetaImage ElementSpacing {v:?}: need {ndims} positive values")));
        }
        spacing[..ndims].copy_from_slice(&s);
    }
    Ok(spacing)
}

/// TransformMatrix (Rotation, Orientation) holds the axis directions; Offset (Position, Origin)
/// the first voxel centre. MetaImage is LPS by ITK convention.
fn orientation(path: &Path, f: &Fields, ndims: usize) -> Result<Orientation> {
    let tm = f.get("TransformMatrix").or(f.get("Rotation")).or(f.get("Orientation"));
    let off = f.get("Offset").or(f.get("Position")).or(f.get("Origin"));
    if ndims != 3 || (tm.is_none() && off.is_none()) {
        return Ok(Orientation::assumed());
    }
    let m = match tm {
        Some(v) => parse_nums(path, "TransformMatrix", v)?,
        None => vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    };
    let o = match off {
        Some(v) => parse_nums(path, "Offset", v)?,
        None => vec![0.0; 3],
    };
    if m.len() != 9 || o.len() != 3 {
        return Err(Error::invalid(path, "MetaImage TransformMatrix needs 9 values and Offset 3"));
    }
    // ITK writes the direction matrix D row by row with D's columns the axis directions:
    // the values are D[0][0] D[0][1] D[0][2] D[1][0] ... (MetaIO stores it transposed
    // for reading as columns: axis a's direction is (m[3a], m[3a+1], m[3a+2])).
    let aff = [[m[0], m[3], m[6], o[0]], [m[1], m[4], m[7], o[1]], [m[2], m[5], m[8], o[2]]];
    Orientation::from_affine(aff, LPS, OrientationSource::MetaImage)
        .ok_or_else(|| Error::invalid(path, "MetaImage TransformMatrix has a zero or non-finite axis"))
}

/// Where the voxel bytes are: the file, the offset of the first (compressed or raw) byte, and
/// the compression; checks that the file holds them.
fn data_location(path: &Path, f: &Fields, sizes: &Sizes, dtype: Dtype) -> Result<(PathBuf, u64, Compression)> {
    let data_file = &f.data_file;
    let (data_path, file_offset) = if data_file.eq_ignore_ascii_case("LOCAL") {
        (path.to_path_buf(), f.header_len)
    } else if data_file.starts_with("LIST") || data_file.contains('%') {
        return Err(Error::unsupported(
            path,
            format!("MetaImage ElementDataFile = {data_file} (slice lists/patterns; only LOCAL or one file)"),
        ));
    } else {
        (path.parent().unwrap_or(Path::new(".")).join(data_file), 0)
    };
    let compressed = f.get("CompressedData").map(parse_bool).unwrap_or(false);
    let total = sizes.total_bytes;
    let len = std::fs::metadata(&data_path).map_err(|e| Error::io(&data_path, e))?.len();
    let mut header_bytes = 0u64;
    if let Some(h) = f.get("HeaderSize") {
        let h: i64 = h.parse().map_err(|_| Error::invalid(path, "MetaImage HeaderSize is not an integer"))?;
        if h == -1 && !compressed {
            // -1: the data is the last `total` bytes of the file.
            header_bytes = len.checked_sub(file_offset.saturating_add(total)).ok_or_else(|| {
                Error::invalid(&data_path, format!("truncated MetaImage data: {len} bytes, need {total}"))
            })?;
        } else if h > 0 {
            header_bytes = h as u64;
        }
    }
    let start = file_offset.saturating_add(header_bytes);
    if !compressed {
        if len < start.saturating_add(total) {
            let d = sizes.dims;
            return Err(Error::invalid(
                &data_path,
                format!(
                    "truncated MetaImage data: {} bytes after offset {start}, header needs {total} ({}×{}×{}×{})",
                    len.saturating_sub(start),
                    d[0],
                    d[1],
                    d[2],
                    dtype.size()
                ),
            ));
        }
        return Ok((data_path, start, Compression::None));
    }
    if let Some(cs) = f.get("CompressedDataSize") {
        let cs: u64 = cs.parse().map_err(|_| Error::invalid(path, "MetaImage CompressedDataSize is not an integer"))?;
        if len < start.saturating_add(cs) {
            return Err(Error::invalid(
                &data_path,
                format!(
                    "truncated MetaImage data: CompressedDataSize {cs} but only {} bytes after the header",
                    len.saturating_sub(start)
                ),
            ));
        }
    }
    Ok((data_path, start, Compression::Zlib))
}

impl MetaImageReader {
    pub fn open(path: &Path) -> Result<MetaImageReader> {
        let f = Fields::read(path)?;
        let (ndims, dims) = dimensions(path, &f)?;
        let dtype = element_type(path, &f)?;
        let sizes = check_dims(path, dims, dtype)?;
        let spacing = spacing(path, &f, ndims)?;
        let big_endian =
            f.get("ElementByteOrderMSB").or(f.get("BinaryDataByteOrderMSB")).map(parse_bool).unwrap_or(false);
        let orientation = orientation(path, &f, ndims)?;
        let (data_path, start, compression) = data_location(path, &f, &sizes, dtype)?;
        Ok(MetaImageReader {
            meta: VolumeMeta { dims: sizes.dims, spacing, dtype, source: path.to_path_buf() },
            orientation,
            stream: SeqStream::new(&data_path, start, compression),
            compression,
            big_endian,
            plane_bytes: sizes.plane_bytes,
        })
    }
}

impl PlaneReader for MetaImageReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::file(&self.meta.source, "the input");
        f.add_file(self.stream.path(), "the MetaImage data file of the input");
        f
    }
    fn resident_bytes(&self) -> u64 {
        SeqStream::resident_bytes(self.compression)
    }
    /// The patient frame (TransformMatrix/Offset, LPS), or assumed identity.
    fn orientation(&self) -> Orientation {
        self.orientation.clone()
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        let off = plane_offset(&self.meta.source, 0, z, self.plane_bytes)?;
        self.stream.read_samples(off, self.meta.dtype, self.big_endian, Rescale::NONE, out)
    }
}
