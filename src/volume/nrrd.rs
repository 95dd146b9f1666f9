//! NRRD volumes (magic `NRRD0001`..`NRRD0005`). Consumes an attached `.nrrd` or a detached `.nhdr`
//! header with its data file; produces z-planes of f32. Raw data is read by offset through
//! [`RawReader`]; gzip data is decoded as a stream ([`SeqStream`]: through one 1 MiB chunk, never
//! a plane or the whole volume), and a backwards plane request reopens the stream. The patient
//! frame comes from `space` + `space directions` + `space origin`. Also writes the NRRD header that
//! `fv-synth` emits.
//!
//! Supported: `type` (every NRRD spelling of 8/16/32-bit integers, float, double), `dimension` 3 (or
//! 4 with a leading axis of size 1), `sizes`, `spacings` or `space directions` (spacing = norm of the
//! direction vector), `endian`, `encoding` raw | gzip, `data file` (one file, relative to the header's
//! directory), `byte skip` (−1 for raw), `line skip`, comments and key/value pairs. Everything else
//! that changes how bytes are read is refused with an `Unsupported` error naming it.

use super::io::{
    check_dims, check_plane_request, check_spacing, open_regular, plane_offset, Compression, Rescale, SeqStream,
};
use super::meta::{Dtype, Orientation, OrientationSource, PlaneReader, VolumeMeta};
use super::raw::RawReader;
use crate::{Error, Result};
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Longest header we read before deciding the file is not a sane NRRD header.
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Deflate cannot compress better than about 1032:1, so sizes claiming more than this many
/// decompressed bytes per compressed byte are wrong (and must not drive an allocation).
const MAX_DEFLATE_RATIO: u64 = 1032;

/// Data encodings we decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Raw,
    Gzip,
}

/// A parsed and validated NRRD header.
#[derive(Clone, Debug, PartialEq)]
pub struct NrrdHeader {
    /// Format version from the magic (1..=5).
    pub version: u32,
    pub dtype: Dtype,
    /// Sizes of the three spatial axes (a leading size-1 axis of a 4D file is dropped).
    pub dims: [usize; 3],
    /// Spacing per spatial axis: `spacings`, or the norm of each `space directions` vector; 1 if absent.
    pub spacing: [f64; 3],
    /// `space directions` of the spatial axes, when given.
    pub space_directions: Option<[[f64; 3]; 3]>,
    /// `space origin`, when given.
    pub space_origin: Option<[f64; 3]>,
    /// `space` (e.g. `left-posterior-superior`), lower case, when given.
    pub space: Option<String>,
    pub big_endian: bool,
    pub encoding: Encoding,
    /// File holding the data: the header itself (attached) or the resolved detached data file.
    pub data_path: PathBuf,
    /// Byte offset in `data_path` where line skipping starts (end of the header if attached, else 0).
    pub data_start: u64,
    pub line_skip: u64,
    /// −1: the data is the last bytes of the (raw) file.
    pub byte_skip: i64,
}

impl NrrdHeader {
    /// The patient frame: `space directions` (and `space origin`) in an anatomical `space`
    /// converted to LPS; assumed when either is missing or the space is not anatomical.
    pub fn orientation(&self) -> Orientation {
        // Signs that take the space's coordinates to LPS.
        let to_lps = match self.space.as_deref() {
            Some("left-posterior-superior" | "lps") => [1.0, 1.0, 1.0],
            Some("right-anterior-superior" | "ras") => [-1.0, -1.0, 1.0],
            Some("left-anterior-superior" | "las") => [1.0, -1.0, 1.0],
            _ => return Orientation::assumed(),
        };
        let Some(d) = self.space_directions else { return Orientation::assumed() };
        let o = self.space_origin.unwrap_or([0.0; 3]);
        // Affine columns are the axis vectors (d[a] is axis a's direction times its spacing).
        let m = [0, 1, 2].map(|r| [d[0][r], d[1][r], d[2][r], o[r]]);
        Orientation::from_affine(m, to_lps, OrientationSource::Nrrd).unwrap_or_else(Orientation::assumed)
    }
}

fn bad(path: &Path, what: impl Into<String>) -> Error {
    Error::invalid(path, what)
}

fn parse_dtype(path: &Path, s: &str) -> Result<Dtype> {
    let norm = s.split_whitespace().collect::<Vec<_>>().join(" ").to_ascii_lowercase();
    Ok(match norm.as_str() {
        "signed char" | "int8" | "int8_t" => Dtype::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Dtype::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => Dtype::I16,
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Dtype::U16,
        "int" | "signed int" | "int32" | "int32_t" => Dtype::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => Dtype::U32,
        "float" => Dtype::F32,
        "double" => Dtype::F64,
        "longlong"
        | "long long"
        | "long long int"
        | "signed long long"
        | "signed long long int"
        | "int64"
        | "int64_t"
        | "ulonglong"
        | "unsigned long long"
        | "unsigned long long int"
        | "uint64"
        | "uint64_t" => return Err(Error::unsupported(path, format!("64-bit integer voxels (type: {s})"))),
        "block" => return Err(Error::unsupported(path, "block voxels (type: block)")),
        _ => return Err(bad(path, format!("unknown NRRD type '{s}'"))),
    })
}

fn parse_encoding(path: &Path, s: &str) -> Result<Encoding> {
    match s.trim().to_ascii_lowercase().as_str() {
        "raw" => Ok(Encoding::Raw),
        "gzip" | "gz" => Ok(Encoding::Gzip),
        "ascii" | "text" | "txt" | "hex" | "bzip2" | "bz2" | "zstd" | "zrl" => {
            Err(Error::unsupported(path, format!("NRRD encoding '{}' (fv reads raw and gzip)", s.trim())))
        }
        _ => Err(bad(path, format!("unknown NRRD encoding '{}'", s.trim()))),
    }
}

fn parse_num<T: std::str::FromStr>(path: &Path, field: &str, s: &str) -> Result<T> {
    s.parse::<T>().map_err(|_| bad(path, format!("{field}: cannot parse '{s}'")))
}

/// Parses a vector `(a,b,c)`; `none` gives `None`.
fn parse_vector(path: &Path, field: &str, s: &str) -> Result<Option<Vec<f64>>> {
    if s.eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let inner = s
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad(path, format!("{field}: expected a vector like (1,0,0), found '{s}'")))?;
    let v = inner.split(',').map(|t| parse_num::<f64>(path, field, t.trim())).collect::<Result<Vec<_>>>()?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err(bad(path, format!("{field}: non-finite component in '{s}'")));
    }
    Ok(Some(v))
}

/// Splits a list of vectors `(a,b,c) (d,e,f) none` into tokens.
fn vector_tokens(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut depth = 0;
    for ch in s.chars() {
        match ch {
            '(' => {
                depth += 1;
                cur.push(ch);
            }
            ')' => {
                depth -= 1;
                cur.push(ch);
                if depth == 0 {
                    out.push(std::mem::take(&mut cur));
                }
            }
            c if c.is_whitespace() && depth == 0 => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            c => {
                if depth > 0 {
                    if !c.is_whitespace() {
                        cur.push(c);
                    }
                } else {
                    cur.push(c);
                }
            }
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Reads the header lines of `path`: returns (lines, byte offset just past the blank line that ends
/// an attached header, or `None` when the header ends at EOF).
fn read_header_lines(path: &Path, file: &File, len: u64) -> Result<(Vec<String>, Option<u64>)> {
    let mut r = BufReader::new(file.take(MAX_HEADER_BYTES.min(len)));
    let mut lines = Vec::new();
    let mut pos = 0u64;
    let mut buf = Vec::new();
    loop {
        buf.clear();
        let n = r.read_until(b'\n', &mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            if pos >= MAX_HEADER_BYTES {
                return Err(bad(path, format!("NRRD header is longer than {MAX_HEADER_BYTES} bytes (no blank line)")));
            }
            return Ok((lines, None));
        }
        pos += n as u64;
        let ended = buf.last() == Some(&b'\n');
        let text = std::str::from_utf8(&buf)
            .map_err(|_| bad(path, format!("NRRD header line {} is not text", lines.len() + 1)))?;
        let text = text.trim_end_matches(['\n', '\r']);
        if text.is_empty() && !lines.is_empty() {
            return Ok((lines, Some(pos)));
        }
        if !ended && pos >= MAX_HEADER_BYTES {
            return Err(bad(path, format!("NRRD header is longer than {MAX_HEADER_BYTES} bytes (no blank line)")));
        }
        lines.push(text.to_string());
    }
}

/// Parses and validates the header of `path` (no data is read, but the data file must exist).
pub fn parse_header(path: &Path) -> Result<NrrdHeader> {
    let (file, len) = open_regular(path)?;
    // The magic is checked before any other line, so a non-NRRD file is named as such rather than
    // by whatever its second "line" happens to contain.
    let mut first = [0u8; 9];
    let n = {
        use std::os::unix::fs::FileExt;
        file.read_at(&mut first, 0).map_err(|e| Error::io(path, e))?
    };
    let magic = String::from_utf8_lossy(&first[..n]);
    let magic = magic.trim_end_matches(['\n', '\r']);
    let version = match magic.strip_prefix("NRRD000").and_then(|v| v.parse::<u32>().ok()) {
        Some(v @ 1..=5) => v,
        Some(v) => {
            return Err(Error::unsupported(path, format!("NRRD format version {v} (fv reads NRRD0001..NRRD0005)")))
        }
        None => return Err(bad(path, "not a NRRD file (missing NRRD000x magic)")),
    };
    let (lines, end) = read_header_lines(path, &file, len)?;
    if lines.first().map(String::as_str) != Some(magic) {
        return Err(bad(path, "not a NRRD file (the first line must be exactly the NRRD000x magic)"));
    }

    let mut dtype = None;
    let mut dimension: Option<usize> = None;
    let mut sizes: Option<Vec<u64>> = None;
    let mut spacings: Option<Vec<f64>> = None;
    let mut directions: Option<Vec<Option<Vec<f64>>>> = None;
    let mut origin: Option<Vec<f64>> = None;
    let mut space: Option<String> = None;
    let mut endian: Option<bool> = None;
    let mut encoding = None;
    let mut data_file: Option<String> = None;
    let mut line_skip = 0u64;
    let mut byte_skip = 0i64;
    let mut seen = std::collections::HashSet::new();

    for (no, line) in lines.iter().enumerate().skip(1) {
        if line.starts_with('#') {
            continue;
        }
        // Key/value pairs ("key:=value") carry no layout information.
        if let Some(i) = line.find(":=") {
            if !line[..i].contains(": ") {
                continue;
            }
        }
        let Some((field, desc)) = line.split_once(": ") else {
            return Err(bad(path, format!("NRRD header line {}: expected 'field: value', found '{line}'", no + 1)));
        };
        let field = field.trim().to_ascii_lowercase();
        let desc = desc.trim();
        if !seen.insert(field.clone()) {
            return Err(bad(path, format!("NRRD field '{field}' is given twice")));
        }
        match field.as_str() {
            "type" => dtype = Some(parse_dtype(path, desc)?),
            "dimension" => {
                let d: usize = parse_num(path, "dimension", desc)?;
                if !(d == 3 || d == 4) {
                    return Err(bad(path, format!("dimension: fv reads 3D volumes, found dimension {d}")));
                }
                dimension = Some(d);
            }
            "sizes" => {
                sizes = Some(
                    desc.split_whitespace().map(|t| parse_num::<u64>(path, "sizes", t)).collect::<Result<Vec<_>>>()?,
                )
            }
            "spacings" => {
                spacings = Some(
                    desc.split_whitespace()
                        .map(|t| {
                            if t.eq_ignore_ascii_case("nan") {
                                Ok(f64::NAN)
                            } else {
                                parse_num::<f64>(path, "spacings", t)
                            }
                        })
                        .collect::<Result<Vec<_>>>()?,
                )
            }
            "space directions" => {
                directions = Some(
                    vector_tokens(desc)
                        .iter()
                        .map(|t| parse_vector(path, "space directions", t))
                        .collect::<Result<Vec<_>>>()?,
                )
            }
            "space origin" => {
                origin = parse_vector(path, "space origin", &desc.split_whitespace().collect::<String>())?;
            }
            "space" => space = Some(desc.to_ascii_lowercase()),
            "endian" => {
                endian = Some(match desc.to_ascii_lowercase().as_str() {
                    "little" => false,
                    "big" => true,
                    _ => return Err(bad(path, format!("endian: expected little or big, found '{desc}'"))),
                })
            }
            "encoding" => encoding = Some(parse_encoding(path, desc)?),
            "data file" | "datafile" => {
                let toks: Vec<&str> = desc.split_whitespace().collect();
                if toks.first().is_some_and(|t| t.eq_ignore_ascii_case("list")) {
                    return Err(Error::unsupported(path, "multi-file NRRD data (data file: LIST)"));
                }
                if toks.len() > 1 && desc.contains('%') {
                    return Err(Error::unsupported(
                        path,
                        format!("multi-file NRRD data (data file: {desc}); join the slices into one file"),
                    ));
                }
                if desc.is_empty() {
                    return Err(bad(path, "data file: empty file name"));
                }
                data_file = Some(desc.to_string());
            }
            "line skip" | "lineskip" => line_skip = parse_num(path, "line skip", desc)?,
            "byte skip" | "byteskip" => {
                byte_skip = parse_num(path, "byte skip", desc)?;
                if byte_skip < -1 {
                    return Err(bad(path, format!("byte skip must be -1 or at least 0, found {byte_skip}")));
                }
            }
            "block size" | "blocksize" => {}
            // Descriptive fields that do not change how voxels are read.
            _ => {}
        }
    }

    let dimension = dimension.ok_or_else(|| bad(path, "NRRD header has no 'dimension' field"))?;
    let dtype = dtype.ok_or_else(|| bad(path, "NRRD header has no 'type' field"))?;
    let encoding = encoding.ok_or_else(|| bad(path, "NRRD header has no 'encoding' field"))?;
    let sizes = sizes.ok_or_else(|| bad(path, "NRRD header has no 'sizes' field"))?;
    if sizes.len() != dimension {
        return Err(bad(
            path,
            format!("sizes: expected {dimension} sizes (dimension {dimension}), found {}", sizes.len()),
        ));
    }
    // A 4D volume is accepted only as a 3D volume with a leading axis of one sample (e.g. one
    // "component"); the spatial axes are then axes 1..4.
    let first = if dimension == 4 {
        if sizes[0] != 1 {
            return Err(Error::unsupported(
                path,
                format!("4D NRRD with {} samples on axis 0 (fv reads scalar 3D volumes)", sizes[0]),
            ));
        }
        1
    } else {
        0
    };
    let mut dims = [0usize; 3];
    for a in 0..3 {
        let s = sizes[first + a];
        dims[a] = usize::try_from(s).map_err(|_| bad(path, format!("sizes: {s} is too large")))?;
    }
    // Validates positivity and that the byte count fits in 64 bits.
    let total = check_dims(path, dims.map(|d| d as u64), dtype)?.total_bytes;

    let big_endian = match endian {
        Some(b) => b,
        None if dtype.size() == 1 => false,
        None => {
            return Err(bad(path, format!("NRRD header has no 'endian' field, required for {} data", dtype.name())))
        }
    };

    let mut spacing = [1.0f64; 3];
    let mut space_directions = None;
    if let Some(dirs) = &directions {
        if dirs.len() != dimension {
            return Err(bad(path, format!("space directions: expected {dimension} entries, found {}", dirs.len())));
        }
        let mut m = [[0.0f64; 3]; 3];
        for a in 0..3 {
            let v = dirs[first + a]
                .as_ref()
                .ok_or_else(|| bad(path, format!("space directions: spatial axis {a} is 'none'")))?;
            if v.len() != 3 {
                return Err(Error::unsupported(
                    path,
                    format!("space directions with {} components (fv reads 3D space)", v.len()),
                ));
            }
            m[a] = [v[0], v[1], v[2]];
            spacing[a] = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        }
        space_directions = Some(m);
    } else if let Some(sp) = &spacings {
        if sp.len() != dimension {
            return Err(bad(path, format!("spacings: expected {dimension} values, found {}", sp.len())));
        }
        for a in 0..3 {
            // A negative spacing only flips the axis direction; fv keeps index order.
            spacing[a] = sp[first + a].abs();
        }
    }
    check_spacing(path, spacing)?;
    let space_origin = match origin {
        Some(o) if o.len() == 3 => Some([o[0], o[1], o[2]]),
        Some(o) => return Err(Error::unsupported(path, format!("space origin with {} components", o.len()))),
        None => None,
    };

    if byte_skip == -1 && encoding != Encoding::Raw {
        return Err(bad(path, "byte skip -1 is only allowed with raw encoding"));
    }

    let (data_path, data_start) = match data_file {
        Some(name) => {
            let p = Path::new(&name);
            let resolved =
                if p.is_absolute() { p.to_path_buf() } else { path.parent().unwrap_or(Path::new(".")).join(p) };
            (resolved, 0)
        }
        None => match end {
            Some(off) => (path.to_path_buf(), off),
            None => {
                return Err(bad(path, "NRRD header ends without a blank line and names no 'data file': no voxel data"))
            }
        },
    };
    let _ = total;
    Ok(NrrdHeader {
        version,
        dtype,
        dims,
        spacing,
        space_directions,
        space_origin,
        space,
        big_endian,
        encoding,
        data_path,
        data_start,
        line_skip,
        byte_skip,
    })
}

/// Skips `lines` newline-terminated lines of `file` from `start`; returns the offset after them.
fn skip_lines(path: &Path, file: &File, start: u64, lines: u64) -> Result<u64> {
    if lines == 0 {
        return Ok(start);
    }
    let mut f = file;
    f.seek(SeekFrom::Start(start)).map_err(|e| Error::io(path, e))?;
    let mut r = BufReader::new(f);
    let mut pos = start;
    let mut buf = Vec::new();
    for i in 0..lines {
        buf.clear();
        // Bounded line length: a binary file without newlines must not be read into memory whole.
        let n = (&mut r).take(MAX_HEADER_BYTES).read_until(b'\n', &mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 || buf.last() != Some(&b'\n') {
            return Err(bad(path, format!("line skip {lines}: data ends (or a line is too long) at line {}", i + 1)));
        }
        pos += n as u64;
    }
    Ok(pos)
}

enum Inner {
    Raw(RawReader),
    /// Gzip data decoded as a stream; `skip` decompressed bytes (NRRD's byte skip) come first.
    Gzip {
        stream: SeqStream,
        skip: u64,
        plane_bytes: usize,
        total: u64,
    },
}

/// A NRRD volume read plane by plane.
pub struct NrrdReader {
    meta: VolumeMeta,
    header: NrrdHeader,
    inner: Inner,
}

impl NrrdReader {
    pub fn open(path: &Path) -> Result<NrrdReader> {
        let header = parse_header(path)?;
        let dp = header.data_path.clone();
        let (file, len) = open_regular(&dp)?;
        let start = skip_lines(&dp, &file, header.data_start, header.line_skip)?;
        let sizes = check_dims(path, header.dims.map(|d| d as u64), header.dtype)?;
        let (plane_bytes, total) = (sizes.plane_bytes, sizes.total_bytes);
        let meta =
            VolumeMeta { dims: header.dims, spacing: header.spacing, dtype: header.dtype, source: path.to_path_buf() };
        let inner = match header.encoding {
            Encoding::Raw => {
                let offset = if header.byte_skip == -1 {
                    // The data are the last bytes of the file.
                    len.checked_sub(total).filter(|&o| o >= start).ok_or_else(|| {
                        bad(&dp, format!("byte skip -1: expected {total} bytes of {} data, the file has only {} after the header", header.dtype.name(), len.saturating_sub(start)))
                    })?
                } else {
                    start.checked_add(header.byte_skip as u64).ok_or_else(|| bad(&dp, "byte skip overflows"))?
                };
                Inner::Raw(RawReader::from_file(
                    path,
                    file,
                    len,
                    &dp,
                    header.dims,
                    header.dtype,
                    header.spacing,
                    header.big_endian,
                    offset,
                )?)
            }
            Encoding::Gzip => {
                let skip = header.byte_skip as u64;
                check_gzip(&dp, &file, start, len, total, skip)?;
                Inner::Gzip { stream: SeqStream::new(&dp, start, Compression::Gzip), skip, plane_bytes, total }
            }
        };
        Ok(NrrdReader { meta, header, inner })
    }

    pub fn header(&self) -> &NrrdHeader {
        &self.header
    }
}

fn gzip_error(path: &Path, e: std::io::Error, got: u64, want: u64) -> Error {
    match e.kind() {
        std::io::ErrorKind::UnexpectedEof => bad(
            path,
            format!("gzip data is truncated: the stream ends after {got} of the expected {want} decompressed bytes"),
        ),
        std::io::ErrorKind::InvalidInput | std::io::ErrorKind::InvalidData => {
            bad(path, format!("corrupt gzip data after {got} decompressed bytes: {e}"))
        }
        _ => Error::io(path, e),
    }
}

/// Cheap checks at open: the gzip magic, and the size footer (ISIZE, length mod 2^32 of the last
/// member). Only when the footer disagrees (truncated file, wrong sizes, or a multi-member stream)
/// the whole stream is decoded to count its bytes exactly.
fn check_gzip(path: &Path, file: &File, start: u64, len: u64, total: u64, skip: u64) -> Result<()> {
    use std::os::unix::fs::FileExt;
    let avail = len.saturating_sub(start);
    if avail < 18 {
        return Err(bad(path, format!("gzip data is truncated: only {avail} bytes after the header")));
    }
    let want = skip.checked_add(total).ok_or_else(|| bad(path, "byte skip overflows"))?;
    if want / MAX_DEFLATE_RATIO > avail {
        return Err(bad(
            path,
            format!("sizes need {want} decompressed bytes, more than {avail} bytes of gzip data can hold (truncated data or wrong sizes)"),
        ));
    }
    let mut magic = [0u8; 2];
    file.read_exact_at(&mut magic, start).map_err(|e| Error::io(path, e))?;
    if magic != [0x1f, 0x8b] {
        return Err(bad(path, "encoding is gzip but the data does not start with the gzip magic bytes"));
    }
    let mut foot = [0u8; 4];
    file.read_exact_at(&mut foot, len - 4).map_err(|e| Error::io(path, e))?;
    if u32::from_le_bytes(foot) as u64 == want & 0xffff_ffff {
        return Ok(());
    }
    let mut f = file.try_clone().map_err(|e| Error::io(path, e))?;
    f.seek(SeekFrom::Start(start)).map_err(|e| Error::io(path, e))?;
    let mut dec = flate2::read::MultiGzDecoder::new(BufReader::with_capacity(1 << 16, f));
    let mut got = 0u64;
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = dec.read(&mut buf).map_err(|e| gzip_error(path, e, got, want))?;
        if n == 0 {
            break;
        }
        got += n as u64;
        if got > want {
            break;
        }
    }
    if got != want {
        let rel = if got < want { "truncated or sizes too large" } else { "sizes too small" };
        return Err(bad(
            path,
            format!(
                "gzip data decompresses to {}{got} bytes, expected {want} ({rel})",
                if got > want { "more than " } else { "" }
            ),
        ));
    }
    Ok(())
}

impl PlaneReader for NrrdReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }

    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::file(&self.meta.source, "the input");
        f.add_file(&self.header.data_path, "the NRRD data file of the input");
        f
    }

    fn resident_bytes(&self) -> u64 {
        match &self.inner {
            Inner::Raw(r) => r.resident_bytes(),
            Inner::Gzip { .. } => SeqStream::resident_bytes(Compression::Gzip),
        }
    }

    fn orientation(&self) -> Orientation {
        self.header.orientation()
    }

    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        let (dtype, big) = (self.meta.dtype, self.header.big_endian);
        match &mut self.inner {
            Inner::Raw(r) => r.read_plane(z, out),
            Inner::Gzip { stream, skip, plane_bytes, total } => {
                let at = plane_offset(&self.header.data_path, *skip, z, *plane_bytes)?;
                stream.read_samples(at, dtype, big, Rescale::NONE, out)?;
                if z + 1 == self.meta.dims[2] {
                    // The stream must end exactly after the last plane.
                    stream.expect_end(*skip + *total)?;
                }
                Ok(())
            }
        }
    }
}

/// The NRRD0004 header `fv-synth` writes: raw encoding, little endian, `space directions` (diagonal,
/// from `spacing`) and `space origin`, so any NRRD reader places voxel (i,j,k) at origin + (i·sx, j·sy, k·sz).
pub fn write_header(
    dims: [usize; 3],
    dtype: Dtype,
    spacing: [f64; 3],
    origin: [f64; 3],
    comments: &[String],
) -> String {
    let t = match dtype {
        Dtype::U8 => "uint8",
        Dtype::I8 => "int8",
        Dtype::U16 => "uint16",
        Dtype::I16 => "int16",
        Dtype::U32 => "uint32",
        Dtype::I32 => "int32",
        Dtype::F32 => "float",
        Dtype::F64 => "double",
    };
    let mut h = String::from("NRRD0004\n");
    for c in comments {
        for l in c.lines() {
            h.push_str(&format!("# {l}\n"));
        }
    }
    h.push_str(&format!("type: {t}\ndimension: 3\nspace dimension: 3\n"));
    h.push_str(&format!("sizes: {} {} {}\n", dims[0], dims[1], dims[2]));
    h.push_str(&format!("space directions: ({},0,0) (0,{},0) (0,0,{})\n", spacing[0], spacing[1], spacing[2]));
    h.push_str("kinds: domain domain domain\n");
    if dtype.size() > 1 {
        h.push_str("endian: little\n");
    }
    h.push_str("encoding: raw\n");
    h.push_str(&format!("space origin: ({},{},{})\n\n", origin[0], origin[1], origin[2]));
    h
}
