//! DICOM reader (dicom-rs: dicom-object parses, dicom-pixeldata decodes). Consumes a directory
//! holding a CT or MR image series (one file per slice, any file names) or a single multi-frame
//! file; produces z-planes of f32 after RescaleSlope/RescaleIntercept (HU for CT).
//!
//! Opening reads only the headers (up to PixelData) of all files and keeps a few numbers per
//! slice; each plane request then reads one file (or one frame). Slices are ordered by
//! ImagePositionPatient projected on the slice normal (row × column cosines), ascending — never
//! by file name or InstanceNumber — and the spacing along the normal must be uniform.

use super::io::{check_dims, check_plane_request, head_bytes, list_dir_files, open_regular};
use super::meta::{Dtype, Orientation, OrientationSource, PlaneReader, VolumeMeta};
use crate::{Error, Result};
use dicom_dictionary_std::tags;
use dicom_object::mem::InMemDicomObject;
use dicom_object::{DefaultDicomObject, OpenFileOptions};
use dicom_transfer_syntax_registry::{TransferSyntaxIndex, TransferSyntaxRegistry};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// SOP classes read as images (CT and MR, classic and enhanced).
const IMAGE_SOP_CLASSES: &[(&str, &str)] = &[
    ("1.2.840.10008.5.1.4.1.1.2", "CT Image Storage"),
    ("1.2.840.10008.5.1.4.1.1.2.1", "Enhanced CT Image Storage"),
    ("1.2.840.10008.5.1.4.1.1.2.2", "Legacy Converted Enhanced CT Image Storage"),
    ("1.2.840.10008.5.1.4.1.1.4", "MR Image Storage"),
    ("1.2.840.10008.5.1.4.1.1.4.1", "Enhanced MR Image Storage"),
    ("1.2.840.10008.5.1.4.1.1.4.4", "Legacy Converted Enhanced MR Image Storage"),
];

/// One series found in a directory.
#[derive(Clone, Debug, PartialEq)]
pub struct SeriesInfo {
    pub series_uid: String,
    pub modality: String,
    pub description: String,
    /// SOP class name (e.g. "CT Image Storage").
    pub sop_class: String,
    /// Number of files of the series.
    pub files: usize,
    /// Number of frames over all files (= slices).
    pub frames: usize,
    pub rows: u32,
    pub columns: u32,
}

/// What the reader keeps of one file's header.
#[derive(Clone, Debug)]
struct FileHeader {
    path: PathBuf,
    ts: String,
    /// Why the pixel data cannot be decoded (reported only if the file is used).
    ts_problem: Option<String>,
    sop_class: String,
    series_uid: String,
    modality: String,
    description: String,
    rows: u32,
    cols: u32,
    bits_allocated: u16,
    bits_stored: u16,
    high_bit: u16,
    signed: bool,
    frames: u32,
    /// Per frame: position, orientation, pixel spacing, slope, intercept.
    frame_geo: Vec<FrameGeo>,
    slice_thickness: Option<f64>,
    spacing_between: Option<f64>,
}

#[derive(Clone, Debug)]
struct FrameGeo {
    ipp: Option<[f64; 3]>,
    iop: Option<[f64; 6]>,
    pixel_spacing: Option<[f64; 2]>,
    slope: f64,
    intercept: f64,
}

/// True when `head` (a file's first bytes) has the DICOM preamble: "DICM" at byte 128.
pub fn sniff_head(head: &[u8]) -> bool {
    head.len() >= 132 && &head[128..132] == b"DICM"
}

/// True when `p` is a regular file with the DICOM preamble.
pub fn sniff(p: &Path) -> bool {
    sniff_head(&head_bytes(p, 132))
}

fn dcm_err(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::invalid(path, format!("DICOM: {what}"))
}

fn get_str(o: &InMemDicomObject, tag: dicom_core::Tag) -> Option<String> {
    o.get(tag).and_then(|e| e.to_str().ok()).map(|s| s.trim_end_matches(['\0', ' ']).trim().to_string())
}
fn get_f64s(o: &InMemDicomObject, tag: dicom_core::Tag) -> Option<Vec<f64>> {
    o.get(tag).and_then(|e| e.to_multi_float64().ok()).filter(|v| !v.is_empty())
}
fn get_u32(o: &InMemDicomObject, tag: dicom_core::Tag) -> Option<u32> {
    o.get(tag).and_then(|e| e.to_int::<u32>().ok())
}
/// First item of sequence `seq` in `o`.
fn item(o: &InMemDicomObject, seq: dicom_core::Tag) -> Option<&InMemDicomObject> {
    o.get(seq).and_then(|e| e.items()).and_then(|i| i.first())
}

fn arr<const N: usize>(v: Option<Vec<f64>>) -> Option<[f64; N]> {
    v.filter(|v| v.len() >= N && v.iter().all(|x| x.is_finite())).map(|v| {
        let mut a = [0.0; N];
        a.copy_from_slice(&v[..N]);
        a
    })
}

/// Reads the file meta group: the transfer syntax UID and, when its pixel data cannot be decoded
/// by this build, the error to give if the file turns out to be needed. A UID whose data set
/// cannot even be parsed is an error at once.
fn check_transfer_syntax(path: &Path) -> Result<(String, Option<String>)> {
    let mut f = BufReader::new(open_regular(path)?.0);
    f.seek(SeekFrom::Start(128)).map_err(|e| Error::io(path, e))?;
    let meta = dicom_object::meta::FileMetaTable::from_reader(&mut f)
        .map_err(|e| dcm_err(path, format!("bad file meta group: {e}")))?;
    let ts = meta.transfer_syntax().to_string();
    match TransferSyntaxRegistry.get(&ts) {
        None => Err(Error::unsupported(path, format!("DICOM transfer syntax {ts} is unknown"))),
        Some(t) if t.is_unsupported() || !t.can_decode_dataset() => Err(Error::unsupported(
            path,
            format!("DICOM transfer syntax {ts} ({}) cannot be read by this build", t.name()),
        )),
        Some(t) if !t.can_decode_all() => {
            // JPEG-LS is the one codec behind an optional feature (CharLS needs CMake and C++)
            let hint = if t.name().contains("JPEG-LS") {
                " (build fv with `--features jpeg-ls`, which needs CMake and a C++ compiler)"
            } else {
                ""
            };
            let why = format!(
                "DICOM transfer syntax {ts} ({}): its pixel data cannot be decoded by this build{hint}",
                t.name()
            );
            Ok((ts, Some(why)))
        }
        Some(_) => Ok((ts, None)),
    }
}

fn read_header(path: &Path) -> Result<Option<FileHeader>> {
    let (ts, ts_problem) = check_transfer_syntax(path)?;
    let obj = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .map_err(|e| dcm_err(path, format!("cannot read the header: {e}")))?;
    let sop_class = obj.meta().media_storage_sop_class_uid().trim_end_matches(['\0', ' ']).to_string();
    let o: &InMemDicomObject = &obj;
    let sop_class = get_str(o, tags::SOP_CLASS_UID).unwrap_or(sop_class);
    if !IMAGE_SOP_CLASSES.iter().any(|(u, _)| *u == sop_class) {
        return Ok(None);
    }
    let need_u32 = |tag, name: &str| get_u32(o, tag).ok_or_else(|| dcm_err(path, format!("missing or bad {name}")));
    let rows = need_u32(tags::ROWS, "Rows")?;
    let cols = need_u32(tags::COLUMNS, "Columns")?;
    let spp = get_u32(o, tags::SAMPLES_PER_PIXEL).unwrap_or(1);
    if spp != 1 {
        return Err(Error::unsupported(path, format!("DICOM SamplesPerPixel {spp} (only grey images)")));
    }
    let pi = get_str(o, tags::PHOTOMETRIC_INTERPRETATION).unwrap_or_else(|| "MONOCHROME2".into());
    if pi != "MONOCHROME1" && pi != "MONOCHROME2" {
        return Err(Error::unsupported(path, format!("DICOM PhotometricInterpretation {pi}")));
    }
    // Clamp before narrowing so that absurd values fail the check below instead of wrapping.
    let small = |v: u32| v.min(u16::MAX as u32) as u16;
    let bits_allocated = small(need_u32(tags::BITS_ALLOCATED, "BitsAllocated")?);
    let bits_stored = small(get_u32(o, tags::BITS_STORED).unwrap_or(bits_allocated as u32));
    let high_bit = small(get_u32(o, tags::HIGH_BIT).unwrap_or((bits_stored as u32).saturating_sub(1)));
    if !matches!(bits_allocated, 8 | 16 | 32)
        || bits_stored == 0
        || bits_stored > bits_allocated
        || high_bit >= bits_allocated
        || (high_bit as u32) + 1 < bits_stored as u32
    {
        return Err(Error::unsupported(
            path,
            format!("DICOM BitsAllocated {bits_allocated}, BitsStored {bits_stored}, HighBit {high_bit}"),
        ));
    }
    let signed = get_u32(o, tags::PIXEL_REPRESENTATION).unwrap_or(0) == 1;
    let frames = match get_str(o, tags::NUMBER_OF_FRAMES) {
        None => 1,
        Some(s) if s.is_empty() => 1,
        Some(s) => s
            .parse::<u32>()
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| dcm_err(path, format!("bad NumberOfFrames {s:?}")))?,
    };
    // Geometry: per-frame functional groups, then shared groups, then the top level.
    let shared = item(o, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame: Option<&[InMemDicomObject]> =
        o.get(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE).and_then(|e| e.items());
    if let Some(pf) = per_frame {
        if pf.len() != frames as usize {
            return Err(dcm_err(
                path,
                format!("PerFrameFunctionalGroupsSequence has {} items for {frames} frames", pf.len()),
            ));
        }
    }
    let top_slope = get_f64s(o, tags::RESCALE_SLOPE).and_then(|v| v.first().copied());
    let top_inter = get_f64s(o, tags::RESCALE_INTERCEPT).and_then(|v| v.first().copied());
    let lookup = |f: Option<&InMemDicomObject>, seq, tag| -> Option<Vec<f64>> {
        f.and_then(|f| item(f, seq)).and_then(|i| get_f64s(i, tag))
    };
    let mut frame_geo = Vec::with_capacity(frames as usize);
    for k in 0..frames as usize {
        let fi = per_frame.and_then(|p| p.get(k));
        let from = |seq, tag| lookup(fi, seq, tag).or_else(|| lookup(shared, seq, tag));
        let ipp = arr::<3>(from(tags::PLANE_POSITION_SEQUENCE, tags::IMAGE_POSITION_PATIENT).or_else(|| {
            if k == 0 || per_frame.is_none() {
                get_f64s(o, tags::IMAGE_POSITION_PATIENT)
            } else {
                None
            }
        }));
        // Classic files: top-level IPP belongs to frame 0 only (multi-frame without groups has none per frame).
        let ipp = if per_frame.is_none() && frames > 1 && k > 0 { None } else { ipp };
        let iop = arr::<6>(
            from(tags::PLANE_ORIENTATION_SEQUENCE, tags::IMAGE_ORIENTATION_PATIENT)
                .or_else(|| get_f64s(o, tags::IMAGE_ORIENTATION_PATIENT)),
        );
        let pixel_spacing = arr::<2>(
            from(tags::PIXEL_MEASURES_SEQUENCE, tags::PIXEL_SPACING).or_else(|| get_f64s(o, tags::PIXEL_SPACING)),
        );
        let slope = from(tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE, tags::RESCALE_SLOPE)
            .and_then(|v| v.first().copied())
            .or(top_slope)
            .unwrap_or(1.0);
        let intercept = from(tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE, tags::RESCALE_INTERCEPT)
            .and_then(|v| v.first().copied())
            .or(top_inter)
            .unwrap_or(0.0);
        if !(slope.is_finite() && intercept.is_finite() && slope != 0.0) {
            return Err(dcm_err(path, format!("bad RescaleSlope {slope} / RescaleIntercept {intercept}")));
        }
        frame_geo.push(FrameGeo { ipp, iop, pixel_spacing, slope, intercept });
    }
    let slice_thickness = lookup(shared, tags::PIXEL_MEASURES_SEQUENCE, tags::SLICE_THICKNESS)
        .or_else(|| get_f64s(o, tags::SLICE_THICKNESS))
        .and_then(|v| v.first().copied())
        .filter(|v| v.is_finite() && *v > 0.0);
    let spacing_between = lookup(shared, tags::PIXEL_MEASURES_SEQUENCE, tags::SPACING_BETWEEN_SLICES)
        .or_else(|| get_f64s(o, tags::SPACING_BETWEEN_SLICES))
        .and_then(|v| v.first().copied())
        .filter(|v| v.is_finite() && *v > 0.0);
    Ok(Some(FileHeader {
        path: path.to_path_buf(),
        ts,
        ts_problem,
        series_uid: get_str(o, tags::SERIES_INSTANCE_UID).unwrap_or_default(),
        modality: get_str(o, tags::MODALITY).unwrap_or_default(),
        description: get_str(o, tags::SERIES_DESCRIPTION).unwrap_or_default(),
        sop_class,
        rows,
        cols,
        bits_allocated,
        bits_stored,
        high_bit,
        signed,
        frames,
        frame_geo,
        slice_thickness,
        spacing_between,
    }))
}

/// Reads the headers of every DICOM file in `dir` (files without the DICM preamble, and non-image
/// objects such as DICOMDIR, are skipped).
fn scan_dir(dir: &Path) -> Result<Vec<FileHeader>> {
    let files = list_dir_files(dir)?;
    let mut out = Vec::new();
    for f in files {
        if !sniff(&f) {
            continue;
        }
        if let Some(h) = read_header(&f)? {
            out.push(h);
        }
    }
    if out.is_empty() {
        return Err(Error::invalid(dir, "no DICOM CT or MR image files in the directory"));
    }
    Ok(out)
}

fn sop_name(uid: &str) -> String {
    IMAGE_SOP_CLASSES.iter().find(|(u, _)| *u == uid).map(|(_, n)| n.to_string()).unwrap_or_else(|| uid.to_string())
}

fn group(headers: &[FileHeader]) -> BTreeMap<String, Vec<usize>> {
    let mut m: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, h) in headers.iter().enumerate() {
        m.entry(h.series_uid.clone()).or_default().push(i);
    }
    m
}

fn series_info(headers: &[FileHeader], idx: &[usize]) -> SeriesInfo {
    let h = &headers[idx[0]];
    SeriesInfo {
        series_uid: h.series_uid.clone(),
        modality: h.modality.clone(),
        description: h.description.clone(),
        sop_class: sop_name(&h.sop_class),
        files: idx.len(),
        frames: idx.iter().map(|&i| headers[i].frames as usize).sum(),
        rows: h.rows,
        columns: h.cols,
    }
}

/// The image series (CT/MR) in `dir`, by SeriesInstanceUID.
pub fn list_series(dir: &Path) -> Result<Vec<SeriesInfo>> {
    let headers = scan_dir(dir)?;
    Ok(group(&headers).values().map(|idx| series_info(&headers, idx)).collect())
}

/// Where one plane's pixels are.
#[derive(Clone, Debug)]
struct PlaneRef {
    file: usize,
    frame: u32,
    slope: f64,
    intercept: f64,
}

/// Pixel layout shared by all planes.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PixelFormat {
    rows: u32,
    cols: u32,
    bits_allocated: u16,
    bits_stored: u16,
    high_bit: u16,
    signed: bool,
}

/// How frames of a multi-frame file are fetched.
enum MultiFrame {
    /// Uncompressed: frames at `offset + frame·frame_bytes` in the file.
    Native { file: File, offset: u64 },
    /// Compressed: the whole object is kept (its encapsulated fragments) and frames are decoded one by one.
    Object(Box<DefaultDicomObject>),
}

/// DICOM series or multi-frame plane reader.
pub struct DicomReader {
    meta: VolumeMeta,
    orientation: Orientation,
    files: Vec<PathBuf>,
    planes: Vec<PlaneRef>,
    fmt: PixelFormat,
    multi: Option<MultiFrame>,
    series_uid: String,
    buf: Vec<u8>,
    /// Declared at open: see [`PlaneReader::resident_bytes`].
    resident: u64,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn normalize(a: [f64; 3]) -> Option<[f64; 3]> {
    let n = dot(a, a).sqrt();
    (n.is_finite() && n > 1e-6).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

fn dtype_of(f: &PixelFormat) -> Dtype {
    match (f.bits_allocated, f.signed) {
        (8, false) => Dtype::U8,
        (8, true) => Dtype::I8,
        (16, false) => Dtype::U16,
        (16, true) => Dtype::I16,
        (32, false) => Dtype::U32,
        _ => Dtype::I32,
    }
}

impl DicomReader {
    /// Opens the series in `dir`; `series` picks a SeriesInstanceUID when there are several.
    pub fn open_dir(dir: &Path, series: Option<&str>) -> Result<DicomReader> {
        let headers = scan_dir(dir)?;
        let groups = group(&headers);
        let idx = match series {
            Some(uid) => groups.get(uid).cloned().ok_or_else(|| {
                Error::invalid(
                    dir,
                    format!(
                        "no DICOM series {uid}; the directory holds: {}",
                        groups.values().map(|i| describe(&series_info(&headers, i))).collect::<Vec<_>>().join("; ")
                    ),
                )
            })?,
            None if groups.len() > 1 => {
                return Err(Error::invalid(
                    dir,
                    format!(
                        "{} DICOM series in the directory, choose one by SeriesInstanceUID: {}",
                        groups.len(),
                        groups.values().map(|i| describe(&series_info(&headers, i))).collect::<Vec<_>>().join("; ")
                    ),
                ))
            }
            None => groups.into_values().next().unwrap(),
        };
        let chosen: Vec<FileHeader> = idx.iter().map(|&i| headers[i].clone()).collect();
        drop(headers);
        if chosen.len() > 1 && chosen.iter().any(|h| h.frames > 1) {
            return Err(Error::unsupported(dir, "a series mixing several multi-frame files (open one file instead)"));
        }
        Self::build(dir, chosen)
    }

    /// Opens one DICOM file (multi-frame, or a single slice).
    pub fn open_file(path: &Path) -> Result<DicomReader> {
        let h = read_header(path)?.ok_or_else(|| {
            Error::unsupported(path, "DICOM object is not a CT or MR image (SOP class not supported)")
        })?;
        Self::build(path, vec![h])
    }

    fn build(source: &Path, headers: Vec<FileHeader>) -> Result<DicomReader> {
        if let Some(h) = headers.iter().find(|h| h.ts_problem.is_some()) {
            return Err(Error::unsupported(&h.path, h.ts_problem.clone().unwrap()));
        }
        let h0 = &headers[0];
        let fmt = PixelFormat {
            rows: h0.rows,
            cols: h0.cols,
            bits_allocated: h0.bits_allocated,
            bits_stored: h0.bits_stored,
            high_bit: h0.high_bit,
            signed: h0.signed,
        };
        let g0 = &h0.frame_geo[0];
        check_consistent(&headers, &fmt)?;
        let axes = SliceAxes::of(h0)?;
        let (planes, sz, origin) = stack(source, &headers, &axes)?;
        let n = planes.len();
        let dims = check_dims(source, [fmt.cols as u64, fmt.rows as u64, n as u64], dtype_of(&fmt))?.dims;
        let orientation = if g0.iop.is_some() {
            Orientation { axes: [axes.row, axes.col, axes.normal], origin, source: OrientationSource::Dicom }
        } else {
            Orientation::assumed()
        };
        let ps = axes.pixel_spacing;
        let files: Vec<PathBuf> = headers.iter().map(|h| h.path.clone()).collect();
        let multi = if h0.frames > 1 { Some(open_multiframe(h0, &fmt)?) } else { None };
        let frame_bytes = fmt.rows as u64 * fmt.cols as u64 * (fmt.bits_allocated / 8) as u64;
        let resident = match &multi {
            Some(MultiFrame::Native { .. }) => frame_bytes,
            // The object as stored (every compressed frame), and one decoded frame.
            Some(MultiFrame::Object(_)) => file_len(&h0.path)? + 2 * frame_bytes,
            // Each plane parses one whole file and decodes its frame.
            None => {
                let largest = headers.iter().map(|h| file_len(&h.path)).try_fold(0u64, |m, l| l.map(|l| m.max(l)))?;
                largest + 2 * frame_bytes
            }
        };
        Ok(DicomReader {
            meta: VolumeMeta { dims, spacing: [ps[1], ps[0], sz], dtype: dtype_of(&fmt), source: source.to_path_buf() },
            orientation,
            files,
            planes,
            fmt,
            multi,
            series_uid: h0.series_uid.clone(),
            buf: Vec::new(),
            resident,
        })
    }

    pub fn series_uid(&self) -> &str {
        &self.series_uid
    }
    /// File (and frame, 0-based) that plane `z` comes from.
    pub fn plane_source(&self, z: usize) -> Option<(&Path, u32)> {
        self.planes.get(z).map(|p| (self.files[p.file].as_path(), p.frame))
    }

    fn frame_bytes(&self) -> usize {
        self.fmt.rows as usize * self.fmt.cols as usize * (self.fmt.bits_allocated / 8) as usize
    }
}

/// Every slice must share the pixel format, orientation and pixel spacing of the first.
fn check_consistent(headers: &[FileHeader], fmt: &PixelFormat) -> Result<()> {
    let h0 = &headers[0];
    let g0 = &h0.frame_geo[0];
    let fmt = *fmt;
    for h in headers {
        let f = PixelFormat {
            rows: h.rows,
            cols: h.cols,
            bits_allocated: h.bits_allocated,
            bits_stored: h.bits_stored,
            high_bit: h.high_bit,
            signed: h.signed,
        };
        if f != fmt {
            return Err(dcm_err(
                &h.path,
                format!(
                    "inconsistent slices: {}×{} pixels, {} bits allocated ({} stored, {}), but {} has {}×{}, {} ({} stored, {})",
                    f.cols, f.rows, f.bits_allocated, f.bits_stored, if f.signed { "signed" } else { "unsigned" },
                    h0.path.display(), fmt.cols, fmt.rows, fmt.bits_allocated, fmt.bits_stored, if fmt.signed { "signed" } else { "unsigned" }
                ),
            ));
        }
        for g in &h.frame_geo {
            match (g.iop, g0.iop) {
                (Some(a), Some(b)) if a.iter().zip(b.iter()).all(|(x, y)| (x - y).abs() < 1e-4) => {}
                (None, None) => {}
                (a, b) => {
                    return Err(dcm_err(
                        &h.path,
                        format!("ImageOrientationPatient {a:?} differs from {b:?} in {}", h0.path.display()),
                    ))
                }
            }
            match (g.pixel_spacing, g0.pixel_spacing) {
                (Some(a), Some(b)) if (a[0] - b[0]).abs() <= 1e-6 * b[0] && (a[1] - b[1]).abs() <= 1e-6 * b[1] => {}
                (None, None) => {}
                (a, b) => {
                    return Err(dcm_err(
                        &h.path,
                        format!("PixelSpacing {a:?} differs from {b:?} in {}", h0.path.display()),
                    ))
                }
            }
        }
    }
    Ok(())
}

/// In-plane spacing (row, column: PixelSpacing order) and the row, column and normal directions of
/// the first slice.
struct SliceAxes {
    pixel_spacing: [f64; 2],
    row: [f64; 3],
    col: [f64; 3],
    normal: [f64; 3],
}

impl SliceAxes {
    fn of(h0: &FileHeader) -> Result<SliceAxes> {
        let g0 = &h0.frame_geo[0];
        let ps = match g0.pixel_spacing {
            Some(p) if p[0] > 0.0 && p[1] > 0.0 => p,
            Some(p) => return Err(dcm_err(&h0.path, format!("PixelSpacing {p:?} is not positive"))),
            None => [1.0, 1.0],
        };
        let (row_dir, col_dir) = match g0.iop {
            Some(iop) => {
                let r = normalize([iop[0], iop[1], iop[2]]);
                let c = normalize([iop[3], iop[4], iop[5]]);
                match (r, c) {
                    (Some(r), Some(c)) if dot(r, c).abs() < 1e-3 => (r, c),
                    _ => {
                        return Err(dcm_err(
                            &h0.path,
                            format!("ImageOrientationPatient {iop:?} is not two orthogonal unit vectors"),
                        ))
                    }
                }
            }
            None => ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        };
        let normal = normalize(cross(row_dir, col_dir)).unwrap();
        Ok(SliceAxes { pixel_spacing: ps, row: row_dir, col: col_dir, normal })
    }
}

/// Orders every frame by its position along the slice normal, checks the stacking (duplicates,
/// gaps, uneven steps, in-plane shifts) and returns the planes, the z spacing and the position of
/// the first plane.
fn stack(source: &Path, headers: &[FileHeader], axes: &SliceAxes) -> Result<(Vec<PlaneRef>, f64, [f64; 3])> {
    let h0 = &headers[0];
    let (ps, row_dir, col_dir, normal) = (axes.pixel_spacing, axes.row, axes.col, axes.normal);
    // All frames with their position along the normal.
    struct Item {
        plane: PlaneRef,
        ipp: Option<[f64; 3]>,
    }
    let mut items: Vec<Item> = Vec::new();
    for (fi, h) in headers.iter().enumerate() {
        for (k, g) in h.frame_geo.iter().enumerate() {
            items.push(Item {
                plane: PlaneRef { file: fi, frame: k as u32, slope: g.slope, intercept: g.intercept },
                ipp: g.ipp,
            });
        }
    }
    let n = items.len();
    let has_pos = items.iter().all(|i| i.ipp.is_some());
    let sz;
    if has_pos && n > 1 {
        let pos = |i: &Item| dot(i.ipp.unwrap(), normal);
        items.sort_by(|a, b| pos(a).total_cmp(&pos(b)));
        let p: Vec<f64> = items.iter().map(pos).collect();
        let name = |i: usize| {
            let it = &items[i];
            let f = &headers[it.plane.file].path;
            if headers[it.plane.file].frames > 1 {
                format!("{} frame {}", f.display(), it.plane.frame + 1)
            } else {
                f.display().to_string()
            }
        };
        let mut d: Vec<f64> = p.windows(2).map(|w| w[1] - w[0]).collect();
        for (i, &di) in d.iter().enumerate() {
            if di.abs() < 1e-4 {
                return Err(dcm_err(
                    source,
                    format!("two slices at the same position {:.4} mm along the normal: {} and {} (several acquisitions in one series?)", p[i], name(i), name(i + 1)),
                ));
            }
        }
        let step = (p[n - 1] - p[0]) / (n - 1) as f64;
        d.sort_by(f64::total_cmp);
        let median = d[d.len() / 2];
        let tol = 0.01 * median;
        for i in 0..n - 1 {
            let di = p[i + 1] - p[i];
            if (di - median).abs() > tol {
                let mult = (di / median).round();
                let what = if mult >= 2.0 && (di - mult * median).abs() <= tol * mult {
                    format!(
                        "gap in the series: {:.4} mm between slices at {:.4} mm ({}) and {:.4} mm ({}), the usual step is {:.4} mm (about {} missing slice(s))",
                        di, p[i], name(i), p[i + 1], name(i + 1), median, mult as i64 - 1
                    )
                } else {
                    format!(
                        "uneven slice spacing: {:.4} mm between {} and {}, the usual step is {:.4} mm",
                        di,
                        name(i),
                        name(i + 1),
                        median
                    )
                };
                return Err(dcm_err(source, what));
            }
        }
        // The slices must stack along the normal (no gantry tilt / shear).
        let i0 = items[0].ipp.unwrap();
        for (i, it) in items.iter().enumerate() {
            let q = it.ipp.unwrap();
            let dq = [q[0] - i0[0], q[1] - i0[1], q[2] - i0[2]];
            let (sr, sc) = (dot(dq, row_dir), dot(dq, col_dir));
            if sr.abs() > 0.05 * ps[1] || sc.abs() > 0.05 * ps[0] {
                return Err(Error::unsupported(
                    source,
                    format!(
                        "DICOM slices do not stack along the slice normal ({} is shifted by {:.4}, {:.4} mm in plane: gantry tilt?)",
                        name(i), sr, sc
                    ),
                ));
            }
        }
        sz = step;
    } else if n > 1 {
        if headers.len() > 1 {
            let missing = items.iter().find(|i| i.ipp.is_none()).unwrap();
            return Err(dcm_err(
                &headers[missing.plane.file].path,
                "ImagePositionPatient missing: slices cannot be ordered",
            ));
        }
        // Multi-frame without per-frame positions: frames in stored order.
        sz = h0.spacing_between.or(h0.slice_thickness).unwrap_or(1.0);
    } else {
        sz = h0.spacing_between.or(h0.slice_thickness).unwrap_or(1.0);
    }
    let origin = items[0].ipp.unwrap_or([0.0; 3]);
    Ok((items.into_iter().map(|i| i.plane).collect(), sz, origin))
}

fn file_len(p: &Path) -> Result<u64> {
    Ok(std::fs::metadata(p).map_err(|e| Error::io(p, e))?.len())
}

fn describe(s: &SeriesInfo) -> String {
    format!(
        "{} ({} {}, {} file(s), {} slice(s) of {}×{}{})",
        s.series_uid,
        s.modality,
        s.sop_class,
        s.files,
        s.frames,
        s.columns,
        s.rows,
        if s.description.is_empty() { String::new() } else { format!(", \"{}\"", s.description) }
    )
}

/// Prepares frame access for a multi-frame file: direct file offsets when the pixel data is
/// uncompressed and its element header is found where expected (the last element), else the
/// whole object is kept and frames are decoded from it.
fn open_multiframe(h: &FileHeader, fmt: &PixelFormat) -> Result<MultiFrame> {
    let path = &h.path;
    let frame_bytes = fmt.rows as u64 * fmt.cols as u64 * (fmt.bits_allocated / 8) as u64;
    let total = frame_bytes * h.frames as u64;
    let padded = total + (total & 1);
    let native = h.ts == "1.2.840.10008.1.2.1" || h.ts == "1.2.840.10008.1.2";
    if native {
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        if len >= padded + 12 {
            let off = len - padded;
            let mut head = [0u8; 12];
            file.seek(SeekFrom::Start(off - 12))
                .and_then(|_| file.read_exact(&mut head))
                .map_err(|e| Error::io(path, e))?;
            let l32 = (padded as u32).to_le_bytes();
            let explicit = head[0..4] == [0xE0, 0x7F, 0x10, 0x00]
                && (&head[4..6] == b"OW" || &head[4..6] == b"OB")
                && head[6..8] == [0, 0]
                && head[8..12] == l32;
            let implicit = head[4..8] == [0xE0, 0x7F, 0x10, 0x00] && head[8..12] == l32;
            if (explicit || implicit) && padded <= u32::MAX as u64 {
                return Ok(MultiFrame::Native { file, offset: off });
            }
        }
    }
    let obj = OpenFileOptions::new().open_file(path).map_err(|e| dcm_err(path, format!("cannot read: {e}")))?;
    Ok(MultiFrame::Object(Box::new(obj)))
}

/// Runs a codec on a damaged stream without letting it take the process down: some of
/// dicom-pixeldata's decoders index out of bounds on a truncated stream (RLE, found by
/// tests/formats_dicom_codecs.rs) instead of returning an error. The panic becomes this file's
/// typed error; the decoder owns nothing of ours that the unwinding could leave half-written.
/// The panic's report is silenced on this thread while the codec runs (a hook installed once,
/// chaining to the previous one for every other panic), so the user sees one line.
fn guarded<T, E: std::fmt::Display>(
    decode: impl FnOnce() -> std::result::Result<T, E>,
) -> std::result::Result<T, String> {
    use std::cell::Cell;
    thread_local!(static IN_CODEC: Cell<bool> = const { Cell::new(false) });
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CODEC.with(Cell::get) {
                prev(info)
            }
        }));
    });
    IN_CODEC.with(|c| c.set(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode));
    IN_CODEC.with(|c| c.set(false));
    match r {
        Ok(r) => r.map_err(|e| e.to_string()),
        Err(_) => Err("the codec failed on damaged pixel data".into()),
    }
}

/// Decodes stored samples to f32 with masking to BitsStored, sign extension and rescale.
fn convert_pixels(fmt: &PixelFormat, data: &[u8], slope: f64, intercept: f64, out: &mut [f32]) {
    let shift = (fmt.high_bit + 1 - fmt.bits_stored) as u32;
    let bits = fmt.bits_stored as u32;
    let mask: u64 = if bits >= 64 { u64::MAX } else { (1u64 << bits) - 1 };
    let conv = |raw: u64| -> f32 {
        let v = (raw >> shift) & mask;
        let s =
            if fmt.signed && bits < 64 && (v >> (bits - 1)) & 1 == 1 { v as i64 - (1i64 << bits) } else { v as i64 };
        (s as f64 * slope + intercept) as f32
    };
    match fmt.bits_allocated {
        8 => {
            for (o, &b) in out.iter_mut().zip(data) {
                *o = conv(b as u64);
            }
        }
        16 => {
            for (o, c) in out.iter_mut().zip(data.chunks_exact(2)) {
                *o = conv(u16::from_le_bytes([c[0], c[1]]) as u64);
            }
        }
        _ => {
            for (o, c) in out.iter_mut().zip(data.chunks_exact(4)) {
                *o = conv(u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as u64);
            }
        }
    }
}

fn check_decoded(path: &Path, fmt: &PixelFormat, d: &dicom_pixeldata::DecodedPixelData<'_>, need: usize) -> Result<()> {
    if d.rows() != fmt.rows
        || d.columns() != fmt.cols
        || d.bits_allocated() != fmt.bits_allocated
        || d.samples_per_pixel() != 1
    {
        return Err(dcm_err(
            path,
            format!(
                "pixel data decodes to {}×{}×{} samples of {} bits, the header says {}×{} of {}",
                d.columns(),
                d.rows(),
                d.samples_per_pixel(),
                d.bits_allocated(),
                fmt.cols,
                fmt.rows,
                fmt.bits_allocated
            ),
        ));
    }
    if d.data().len() < need {
        return Err(dcm_err(
            path,
            format!("pixel data has {} bytes, a frame needs {need} (truncated?)", d.data().len()),
        ));
    }
    Ok(())
}

impl PlaneReader for DicomReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::default();
        if self.meta.source.is_dir() {
            f.add_dir(&self.meta.source, "the input DICOM series directory");
        } else {
            f.add_file(&self.meta.source, "the input");
        }
        for p in &self.files {
            f.add_file(p, "a file of the input DICOM series");
        }
        f
    }
    fn resident_bytes(&self) -> u64 {
        self.resident
    }
    /// The patient frame (LPS): row and column cosines, slice normal, first slice position.
    fn orientation(&self) -> Orientation {
        self.orientation.clone()
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        use dicom_pixeldata::PixelDecoder;
        check_plane_request(&self.meta, z, out)?;
        let p = self.planes[z].clone();
        let path = self.files[p.file].clone();
        let fb = self.frame_bytes();
        match &mut self.multi {
            None => {
                let obj =
                    OpenFileOptions::new().open_file(&path).map_err(|e| dcm_err(&path, format!("cannot read: {e}")))?;
                let d = guarded(|| obj.decode_pixel_data_frame(0))
                    .map_err(|e| dcm_err(&path, format!("cannot decode pixel data: {e}")))?;
                check_decoded(&path, &self.fmt, &d, fb)?;
                convert_pixels(&self.fmt, &d.data()[..fb], p.slope, p.intercept, out);
            }
            Some(MultiFrame::Native { file, offset }) => {
                let at = *offset + p.frame as u64 * fb as u64;
                self.buf.resize(fb, 0);
                file.seek(SeekFrom::Start(at))
                    .and_then(|_| file.read_exact(&mut self.buf))
                    .map_err(|e| Error::io(&path, e))?;
                convert_pixels(&self.fmt, &self.buf, p.slope, p.intercept, out);
            }
            Some(MultiFrame::Object(obj)) => {
                let d = guarded(|| obj.decode_pixel_data_frame(p.frame))
                    .map_err(|e| dcm_err(&path, format!("cannot decode frame {}: {e}", p.frame + 1)))?;
                check_decoded(&path, &self.fmt, &d, fb)?;
                convert_pixels(&self.fmt, &d.data()[..fb], p.slope, p.intercept, out);
            }
        }
        Ok(())
    }
}
