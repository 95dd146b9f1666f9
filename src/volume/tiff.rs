//! TIFF reader (the `tiff` crate decodes). Consumes a multi-page TIFF (page p = slice z = p), an
//! ImageJ "hyperstack" written as one IFD with contiguous raw planes, or a directory of
//! single-page TIFF slices sorted naturally by file name; produces z-planes of f32 (values as
//! stored: TIFF has no rescale). Spacing: 1/XResolution, 1/YResolution (ResolutionUnit or the
//! ImageJ `unit=`), z from the ImageJ `spacing=` (1 when absent), all converted to mm.
//! One page is decoded per plane request.

use super::io::{
    check_dims, check_plane_request, convert_samples, list_dir_files, lower_name, open_regular, plane_offset, Rescale,
};
use super::meta::{Dtype, PlaneReader, VolumeMeta};
use crate::{Error, Result};
use std::cmp::Ordering;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

type Dec = Decoder<BufReader<File>>;

/// True when `head` (a file's first bytes) starts with a TIFF or BigTIFF byte-order mark.
pub fn sniff(head: &[u8]) -> bool {
    [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"].iter().any(|m| head.starts_with(&m[..]))
}

/// True when the file name ends in `.tif` or `.tiff` (any case).
pub fn is_tiff_name(p: &Path) -> bool {
    let n = lower_name(p);
    n.ends_with(".tif") || n.ends_with(".tiff")
}

/// Natural order of names: digit runs compare as numbers ("s2" < "s10"), the rest case-insensitively.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    fn runs(s: &str) -> Vec<(bool, String)> {
        let mut v: Vec<(bool, String)> = Vec::new();
        for c in s.chars() {
            let d = c.is_ascii_digit();
            match v.last_mut() {
                Some((ld, run)) if *ld == d => run.push(c),
                _ => v.push((d, c.to_string())),
            }
        }
        v
    }
    let (ra, rb) = (runs(a), runs(b));
    for (x, y) in ra.iter().zip(rb.iter()) {
        let o = match (x.0, y.0) {
            (true, true) => {
                let (tx, ty) = (x.1.trim_start_matches('0'), y.1.trim_start_matches('0'));
                tx.len().cmp(&ty.len()).then_with(|| tx.cmp(ty))
            }
            _ => x.1.to_lowercase().cmp(&y.1.to_lowercase()),
        };
        if o != Ordering::Equal {
            return o;
        }
    }
    ra.len().cmp(&rb.len()).then_with(|| a.cmp(b))
}

fn terr(path: &Path, what: &str, e: tiff::TiffError) -> Error {
    match e {
        tiff::TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            Error::invalid(path, format!("truncated TIFF ({what})"))
        }
        tiff::TiffError::IoError(io) => Error::io(path, io),
        tiff::TiffError::UnsupportedError(u) => Error::unsupported(path, format!("TIFF {what}: {u}")),
        e => Error::invalid(path, format!("bad TIFF ({what}): {e}")),
    }
}

/// The tiff crate's limits while only tags are read: a tag's value count sizes an allocation
/// before its values are read, so a damaged count must not ask for terabytes (found by
/// tests/robust_fuzz.rs: 137 GB, the process aborted). 64 MiB holds any real tag (strip offsets
/// of 2M strips, a long OME-XML description).
fn tag_limits() -> Limits {
    let mut l = Limits::default();
    l.decoding_buffer_size = 64 << 20;
    l.ifd_value_size = 64 << 20;
    l.intermediate_buffer_size = 64 << 20;
    l
}

/// The limits for decoding a page of `plane_bytes` (validated, and counted in the reader's
/// resident bytes): the page and its compressed strips, no more.
fn page_limits(plane_bytes: u64) -> Limits {
    let mut l = tag_limits();
    let n = usize::try_from(plane_bytes).unwrap_or(usize::MAX).max(64 << 20);
    l.decoding_buffer_size = n;
    l.intermediate_buffer_size = n;
    l
}

fn open_decoder(path: &Path) -> Result<Dec> {
    let (f, _) = open_regular(path)?;
    Ok(Decoder::new(BufReader::new(f)).map_err(|e| terr(path, "header", e))?.with_limits(tag_limits()))
}

/// What one page declares.
#[derive(Clone, Debug, PartialEq)]
struct PageInfo {
    width: u32,
    height: u32,
    colortype: tiff::ColorType,
    sample_format: u16,
}

fn page_info(path: &Path, d: &mut Dec, page: usize) -> Result<PageInfo> {
    let what = format!("page {page}");
    let (width, height) = d.dimensions().map_err(|e| terr(path, &what, e))?;
    let colortype = d.colortype().map_err(|e| terr(path, &what, e))?;
    // One value per sample (a list for RGB): the first decides, mixed formats are refused by colortype.
    let sample_format = match d.find_tag(Tag::SampleFormat).map_err(|e| terr(path, &what, e))? {
        None => 1,
        Some(v) => {
            first_unsigned(&v).ok_or_else(|| Error::invalid(path, format!("TIFF {what}: bad SampleFormat {v:?}")))?
        }
    };
    Ok(PageInfo { width, height, colortype, sample_format })
}

fn first_unsigned(v: &tiff::decoder::ifd::Value) -> Option<u16> {
    use tiff::decoder::ifd::Value::*;
    match v {
        Byte(x) => Some(*x as u16),
        Short(x) => Some(*x),
        Unsigned(x) => u16::try_from(*x).ok(),
        UnsignedBig(x) => u16::try_from(*x).ok(),
        List(l) => l.first().and_then(first_unsigned),
        _ => None,
    }
}

fn page_dtype(path: &Path, p: &PageInfo) -> Result<Dtype> {
    use tiff::ColorType::Gray;
    let dt = match (p.colortype, p.sample_format) {
        (Gray(8), 1) => Dtype::U8,
        (Gray(8), 2) => Dtype::I8,
        (Gray(16), 1) => Dtype::U16,
        (Gray(16), 2) => Dtype::I16,
        (Gray(32), 1) => Dtype::U32,
        (Gray(32), 2) => Dtype::I32,
        (Gray(32), 3) => Dtype::F32,
        (Gray(64), 3) => Dtype::F64,
        (c, f) => {
            return Err(Error::unsupported(
                path,
                format!("TIFF pixel type {c:?} with SampleFormat {f} (only one grey channel of 8/16/32-bit integers or 32/64-bit floats)"),
            ))
        }
    };
    Ok(dt)
}

/// ImageJ description fields (`key=value` lines).
fn imagej_field(desc: &str, key: &str) -> Option<String> {
    desc.lines().find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix('=')).map(|v| v.trim().to_string()))
}

fn unit_to_mm(u: &str) -> Option<f64> {
    match u.trim().to_lowercase().as_str() {
        "mm" | "millimeter" | "millimetre" => Some(1.0),
        "cm" | "centimeter" | "centimetre" => Some(10.0),
        "m" | "meter" | "metre" => Some(1000.0),
        "micron" | "um" | "µm" | "\\u00b5m" | "micrometer" | "micrometre" => Some(1e-3),
        "nm" | "nanometer" | "nanometre" => Some(1e-6),
        "inch" | "in" => Some(25.4),
        _ => None,
    }
}

/// Spacing (mm) of the current page plus ImageJ's image count and whether it declares a
/// contiguous hyperstack.
fn page_spacing(path: &Path, d: &mut Dec) -> Result<([f64; 3], Option<u64>)> {
    let rational = |v: tiff::decoder::ifd::Value| -> Option<f64> {
        use tiff::decoder::ifd::Value::*;
        match v {
            Rational(n, dn) if n > 0 && dn > 0 => Some(dn as f64 / n as f64),
            RationalBig(n, dn) if n > 0 && dn > 0 => Some(dn as f64 / n as f64),
            Float(f) if f > 0.0 => Some(1.0 / f as f64),
            Double(f) if f > 0.0 => Some(1.0 / f),
            _ => None,
        }
    };
    let xr = d.find_tag(Tag::XResolution).map_err(|e| terr(path, "XResolution", e))?.and_then(rational);
    let yr = d.find_tag(Tag::YResolution).map_err(|e| terr(path, "YResolution", e))?.and_then(rational);
    let ru = d.find_tag_unsigned::<u16>(Tag::ResolutionUnit).map_err(|e| terr(path, "ResolutionUnit", e))?.unwrap_or(2);
    let desc = match d.find_tag(Tag::ImageDescription) {
        Ok(Some(v)) => v.into_string().unwrap_or_default(),
        _ => String::new(),
    };
    let imagej = desc.starts_with("ImageJ=");
    let ij_unit = imagej_field(&desc, "unit").and_then(|u| unit_to_mm(&u));
    let unit = match ru {
        2 if !imagej => 25.4,
        3 => 10.0,
        _ => ij_unit.unwrap_or(1.0),
    };
    let sx = xr.map(|v| v * unit).unwrap_or(1.0);
    let sy = yr.map(|v| v * unit).or(xr.map(|v| v * unit)).unwrap_or(1.0);
    let sz = imagej_field(&desc, "spacing")
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(|v| v * ij_unit.unwrap_or(1.0))
        .unwrap_or(1.0);
    if imagej {
        // Hyperstacks interleave channels/time points with the slices: refuse rather than mix them.
        for key in ["channels", "frames"] {
            if let Some(n) = imagej_field(&desc, key).and_then(|s| s.parse::<u64>().ok()) {
                if n > 1 {
                    return Err(Error::unsupported(
                        path,
                        format!("ImageJ hyperstack with {key}={n} (only one channel and time point)"),
                    ));
                }
            }
        }
    }
    let images = if imagej { imagej_field(&desc, "images").and_then(|s| s.parse::<u64>().ok()) } else { None };
    for (a, s) in [sx, sy, sz].iter().enumerate() {
        if !(s.is_finite() && *s > 0.0) {
            return Err(Error::invalid(path, format!("TIFF spacing along axis {a} is {s}")));
        }
    }
    Ok(([sx, sy, sz], images))
}

enum Source {
    /// One file, page z is plane z.
    Pages { dec: Dec },
    /// ImageJ contiguous stack: raw planes from `offset` in the file's byte order.
    Contiguous { file: File, offset: u64, big_endian: bool },
    /// One file per plane.
    Files { files: Vec<PathBuf> },
}

/// TIFF plane reader.
pub struct TiffReader {
    meta: VolumeMeta,
    source: Source,
    page: PageInfo,
    buf: Vec<u8>,
}

impl TiffReader {
    /// Opens a multi-page TIFF file or a directory of TIFF slices.
    pub fn open(path: &Path) -> Result<TiffReader> {
        if path.is_dir() {
            return Self::open_dir(path);
        }
        let mut dec = open_decoder(path)?;
        let first = page_info(path, &mut dec, 0)?;
        let dtype = page_dtype(path, &first)?;
        let (spacing, images) = page_spacing(path, &mut dec)?;
        let mut pages = 1u64;
        while dec.more_images() {
            dec.next_image().map_err(|e| terr(path, &format!("page {pages}"), e))?;
            let p = page_info(path, &mut dec, pages as usize)?;
            if p != first {
                return Err(Error::invalid(
                    path,
                    format!(
                        "TIFF page {pages} is {}×{} {:?} (SampleFormat {}), page 0 is {}×{} {:?} (SampleFormat {}): inconsistent sizes",
                        p.width, p.height, p.colortype, p.sample_format, first.width, first.height, first.colortype, first.sample_format
                    ),
                ));
            }
            pages += 1;
        }
        let sizes = check_dims(path, [first.width as u64, first.height as u64, pages], dtype)?;
        let dims = sizes.dims;
        let plane_bytes = sizes.plane_bytes as u64;
        let source = match images {
            Some(n) if n > 1 && pages == 1 => {
                // ImageJ writes stacks over 4 GiB as one IFD followed by contiguous raw planes.
                dec.seek_to_image(0).map_err(|e| terr(path, "page 0", e))?;
                let comp = dec
                    .find_tag_unsigned::<u16>(Tag::Compression)
                    .map_err(|e| terr(path, "Compression", e))?
                    .unwrap_or(1);
                if comp != 1 {
                    return Err(Error::unsupported(path, "compressed ImageJ contiguous stack"));
                }
                let offs = dec.get_tag_u64_vec(Tag::StripOffsets).map_err(|e| terr(path, "StripOffsets", e))?;
                let offset = *offs.first().ok_or_else(|| Error::invalid(path, "TIFF without strip offsets"))?;
                let len = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
                let need = crate::util::checked_product(path, "stack size", &[plane_bytes, n])?
                    .checked_add(offset)
                    .unwrap_or(u64::MAX);
                if len < need {
                    return Err(Error::invalid(
                        path,
                        format!("truncated ImageJ stack: {n} images need {need} bytes, the file has {len}"),
                    ));
                }
                let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
                let mut bo = [0u8; 2];
                file.read_exact(&mut bo).map_err(|e| Error::io(path, e))?;
                let big_endian = &bo == b"MM";
                let dims = check_dims(path, [first.width as u64, first.height as u64, n], dtype)?.dims;
                return Ok(TiffReader {
                    meta: VolumeMeta { dims, spacing, dtype, source: path.to_path_buf() },
                    source: Source::Contiguous { file, offset, big_endian },
                    page: first,
                    buf: Vec::new(),
                });
            }
            _ => Source::Pages { dec: dec.with_limits(page_limits(plane_bytes)) },
        };
        Ok(TiffReader {
            meta: VolumeMeta { dims, spacing, dtype, source: path.to_path_buf() },
            source,
            page: first,
            buf: Vec::new(),
        })
    }

    /// Opens a directory of single-page TIFF slices, slice z = the z-th name in natural order.
    pub fn open_dir(dir: &Path) -> Result<TiffReader> {
        let mut files: Vec<PathBuf> = list_dir_files(dir)?.into_iter().filter(|p| is_tiff_name(p)).collect();
        if files.is_empty() {
            return Err(Error::invalid(dir, "no .tif/.tiff files in the directory"));
        }
        files.sort_by(|a, b| {
            natural_cmp(&a.file_name().unwrap().to_string_lossy(), &b.file_name().unwrap().to_string_lossy())
        });
        let mut dec = open_decoder(&files[0])?;
        let first = page_info(&files[0], &mut dec, 0)?;
        let dtype = page_dtype(&files[0], &first)?;
        let (spacing, _) = page_spacing(&files[0], &mut dec)?;
        for f in &files[1..] {
            let mut d = open_decoder(f)?;
            let p = page_info(f, &mut d, 0)?;
            if p != first {
                return Err(Error::invalid(
                    f,
                    format!(
                        "slice is {}×{} {:?} (SampleFormat {}), {} is {}×{} {:?} (SampleFormat {}): inconsistent sizes",
                        p.width,
                        p.height,
                        p.colortype,
                        p.sample_format,
                        files[0].display(),
                        first.width,
                        first.height,
                        first.colortype,
                        first.sample_format
                    ),
                ));
            }
        }
        let dims = check_dims(dir, [first.width as u64, first.height as u64, files.len() as u64], dtype)?.dims;
        Ok(TiffReader {
            meta: VolumeMeta { dims, spacing, dtype, source: dir.to_path_buf() },
            source: Source::Files { files },
            page: first,
            buf: Vec::new(),
        })
    }
}

fn copy_result(path: &Path, r: DecodingResult, out: &mut [f32]) -> Result<()> {
    macro_rules! cp {
        ($v:expr) => {{
            if $v.len() != out.len() {
                return Err(Error::invalid(
                    path,
                    format!("TIFF page decoded to {} samples, expected {}", $v.len(), out.len()),
                ));
            }
            for (o, x) in out.iter_mut().zip($v.iter()) {
                *o = *x as f32;
            }
        }};
    }
    match r {
        DecodingResult::U8(v) => cp!(v),
        DecodingResult::I8(v) => cp!(v),
        DecodingResult::U16(v) => cp!(v),
        DecodingResult::I16(v) => cp!(v),
        DecodingResult::U32(v) => cp!(v),
        DecodingResult::I32(v) => cp!(v),
        DecodingResult::F32(v) => cp!(v),
        DecodingResult::F64(v) => cp!(v),
        DecodingResult::U64(_) | DecodingResult::I64(_) => {
            return Err(Error::unsupported(path, "64-bit integer TIFF samples"))
        }
    }
    Ok(())
}

impl PlaneReader for TiffReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn input_files(&self) -> crate::guard::InputFiles {
        match &self.source {
            Source::Files { files } => {
                let mut f = crate::guard::InputFiles::default();
                f.add_dir(&self.meta.source, "the input TIFF slice directory");
                for p in files {
                    f.add_file(p, "a slice of the input TIFF stack");
                }
                f
            }
            _ => crate::guard::InputFiles::file(&self.meta.source, "the input"),
        }
    }
    /// A contiguous stack reads one plane of bytes; a page decodes into a plane-sized result
    /// (the `tiff` crate's) from compressed strips of at most about as much, plus its file buffer.
    fn resident_bytes(&self) -> u64 {
        let plane = (self.meta.dims[0] * self.meta.dims[1] * self.meta.dtype.size()) as u64;
        match self.source {
            Source::Contiguous { .. } => plane,
            Source::Pages { .. } | Source::Files { .. } => 2 * plane + (1 << 16),
        }
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        let path = self.meta.source.clone();
        match &mut self.source {
            Source::Pages { dec } => {
                let what = format!("page {z}");
                dec.seek_to_image(z).map_err(|e| terr(&path, &what, e))?;
                let r = dec.read_image().map_err(|e| terr(&path, &what, e))?;
                copy_result(&path, r, out)
            }
            Source::Files { files } => {
                let f = files[z].clone();
                let mut dec = open_decoder(&f)?;
                let p = page_info(&f, &mut dec, 0)?;
                if p != self.page {
                    return Err(Error::invalid(&f, "slice changed since the directory was opened"));
                }
                let plane = (self.meta.dims[0] * self.meta.dims[1] * self.meta.dtype.size()) as u64;
                let r = dec.with_limits(page_limits(plane)).read_image().map_err(|e| terr(&f, "page 0", e))?;
                copy_result(&f, r, out)
            }
            Source::Contiguous { file, offset, big_endian } => {
                let dt = self.meta.dtype;
                let pb = self.meta.dims[0] * self.meta.dims[1] * dt.size();
                let at = plane_offset(&path, *offset, z, pb)?;
                self.buf.resize(pb, 0);
                file.seek(SeekFrom::Start(at))
                    .and_then(|_| file.read_exact(&mut self.buf))
                    .map_err(|e| Error::io(&path, e))?;
                convert_samples(&self.buf, dt, *big_endian, Rescale::NONE, out);
                Ok(())
            }
        }
    }
}
