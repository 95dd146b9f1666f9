//! MetaImage (ITK) reader. Consumes a `.mhd` header with a detached data file, or a `.mha` with
//! the data after the header (`ElementDataFile = LOCAL`), raw or zlib-compressed
//! (`CompressedData = True`); produces z-planes of f32. Streams: raw data is read by seeking,
//! compressed data decodes sequentially.

use super::formats::{
    check_dims, check_plane_args, convert_samples, plane_offset, Compression, Orientation, OrientationSource, SeqStream,
};
use super::{Dtype, PlaneReader, VolumeMeta};
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;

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
    big_endian: bool,
    plane_bytes: usize,
    buf: Vec<u8>,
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

impl MetaImageReader {
    pub fn open(path: &Path) -> Result<MetaImageReader> {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut r = BufReader::new(f);
        let mut fields: BTreeMap<String, String> = BTreeMap::new();
        let mut header_len: u64 = 0;
        let mut line = Vec::new();
        let mut data_file = None;
        loop {
            line.clear();
            let n = r.read_until(b'\n', &mut line).map_err(|e| Error::io(path, e))?;
            if n == 0 {
                break;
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
                data_file = Some(v);
                break;
            }
            fields.insert(k, v);
        }
        let Some(data_file) = data_file else {
            return Err(Error::invalid(path, "MetaImage header has no ElementDataFile line"));
        };
        let get = |k: &str| fields.get(k).map(|s| s.as_str());
        if let Some(t) = get("ObjectType") {
            if !t.eq_ignore_ascii_case("Image") {
                return Err(Error::unsupported(path, format!("MetaImage ObjectType {t} (only Image)")));
            }
        }
        let ndims = get("NDims")
            .ok_or_else(|| Error::invalid(path, "MetaImage header has no NDims"))?
            .parse::<usize>()
            .map_err(|_| Error::invalid(path, "MetaImage NDims is not an integer"))?;
        if !(1..=3).contains(&ndims) {
            return Err(Error::unsupported(path, format!("MetaImage NDims = {ndims} (only 1 to 3)")));
        }
        let ds = get("DimSize").ok_or_else(|| Error::invalid(path, "MetaImage header has no DimSize"))?;
        let ds: Vec<u64> = ds
            .split_whitespace()
            .map(|t| {
                t.parse::<u64>().map_err(|_| Error::invalid(path, format!("MetaImage DimSize: {t:?} is not a size")))
            })
            .collect::<Result<_>>()?;
        if ds.len() != ndims {
            return Err(Error::invalid(path, format!("MetaImage DimSize has {} values, NDims is {ndims}", ds.len())));
        }
        let mut dims = [1u64; 3];
        dims[..ndims].copy_from_slice(&ds);
        if let Some(c) = get("ElementNumberOfChannels") {
            if c.trim() != "1" {
                return Err(Error::unsupported(path, format!("MetaImage ElementNumberOfChannels = {c} (only 1)")));
            }
        }
        let et = get("ElementType").ok_or_else(|| Error::invalid(path, "MetaImage header has no ElementType"))?;
        let dtype = match et {
            "MET_UCHAR" => Dtype::U8,
            "MET_CHAR" => Dtype::I8,
            "MET_USHORT" => Dtype::U16,
            "MET_SHORT" => Dtype::I16,
            "MET_UINT" | "MET_ULONG" => Dtype::U32,
            "MET_INT" | "MET_LONG" => Dtype::I32,
            "MET_FLOAT" => Dtype::F32,
            "MET_DOUBLE" => Dtype::F64,
            other => return Err(Error::unsupported(path, format!("MetaImage ElementType {other}"))),
        };
        let dims = check_dims(path, dims, dtype.size())?;
        let mut spacing = [1.0f64; 3];
        if let Some(v) = get("ElementSpacing").or(get("ElementSize")) {
            let s = parse_nums(path, "ElementSpacing", v)?;
            if s.len() != ndims || s.iter().any(|&x| x <= 0.0) {
                return Err(Error::invalid(
                    path,
                    format!("MetaImage ElementSpacing {v:?}: need {ndims} positive values"),
                ));
            }
            spacing[..ndims].copy_from_slice(&s);
        }
        let big_endian = get("ElementByteOrderMSB").or(get("BinaryDataByteOrderMSB")).map(parse_bool).unwrap_or(false);
        let compressed = get("CompressedData").map(parse_bool).unwrap_or(false);
        // Orientation: TransformMatrix (Rotation, Orientation) is row-major direction columns;
        // Offset (Position, Origin) is the first voxel centre. MetaImage is LPS by ITK convention.
        let tm = get("TransformMatrix").or(get("Rotation")).or(get("Orientation"));
        let off = get("Offset").or(get("Position")).or(get("Origin"));
        let orientation = if ndims == 3 && (tm.is_some() || off.is_some()) {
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
            Orientation::from_affine(aff, false, OrientationSource::MetaImage)
                .ok_or_else(|| Error::invalid(path, "MetaImage TransformMatrix has a zero or non-finite axis"))?
        } else {
            Orientation::assumed()
        };
        let (data_path, file_offset) = if data_file.eq_ignore_ascii_case("LOCAL") {
            (path.to_path_buf(), header_len)
        } else if data_file.starts_with("LIST") || data_file.contains('%') {
            return Err(Error::unsupported(
                path,
                format!("MetaImage ElementDataFile = {data_file} (slice lists/patterns; only LOCAL or one file)"),
            ));
        } else {
            let p = path.parent().unwrap_or(Path::new(".")).join(&data_file);
            (p, 0)
        };
        let plane_bytes = dims[0] * dims[1] * dtype.size();
        let total = crate::util::checked_product(
            path,
            "volume size",
            &[dims[0] as u64, dims[1] as u64, dims[2] as u64, dtype.size() as u64],
        )?;
        let len = std::fs::metadata(&data_path).map_err(|e| Error::io(&data_path, e))?.len();
        let mut header_bytes = 0u64;
        if let Some(h) = get("HeaderSize") {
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
        let compression =
            if compressed {
                if let Some(cs) = get("CompressedDataSize") {
                    let cs: u64 = cs
                        .parse()
                        .map_err(|_| Error::invalid(path, "MetaImage CompressedDataSize is not an integer"))?;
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
                Compression::Zlib
            } else {
                if len < start.saturating_add(total) {
                    return Err(Error::invalid(
                        &data_path,
                        format!(
                        "truncated MetaImage data: {} bytes after offset {start}, header needs {total} ({}×{}×{}×{})",
                        len.saturating_sub(start),
                        dims[0], dims[1], dims[2], dtype.size()
                    ),
                    ));
                }
                Compression::None
            };
        Ok(MetaImageReader {
            meta: VolumeMeta { dims, spacing, dtype, source: path.to_path_buf() },
            orientation,
            stream: SeqStream::new(&data_path, start, compression),
            big_endian,
            plane_bytes,
            buf: Vec::new(),
        })
    }

    /// The patient frame (TransformMatrix/Offset, LPS), or assumed identity.
    pub fn orientation(&self) -> &Orientation {
        &self.orientation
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
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_args(&self.meta, z, out)?;
        let off = plane_offset(&self.meta.source, 0, z, self.plane_bytes)?;
        self.buf.resize(self.plane_bytes, 0);
        self.stream.read_at(off, &mut self.buf)?;
        convert_samples(&self.buf, self.meta.dtype, self.big_endian, 1.0, 0.0, out);
        Ok(())
    }
}
