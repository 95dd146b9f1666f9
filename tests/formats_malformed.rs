//! Malformed and edge-case inputs, built in a tempdir from copies of the shared CT or from
//! small synthetic files: every one must give a typed error naming the file and the problem
//! (never a panic), and the synthetic good files must decode to the values written.

use dicom_core::value::DataSetSequence;
use dicom_core::{DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::tags;
use dicom_object::mem::InMemDicomObject;
use fv::volume::PlaneReader;
use fv::volume::{self, Format, OpenOptions};
use fv::Error;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

fn data_dir() -> PathBuf {
    if let Ok(d) = std::env::var("FV_DATA") {
        return PathBuf::from(d);
    }
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    assert!(d.join("ct-head/expected.json").is_file(), "shared data not found at {}", d.display());
    d
}

fn ct_expected() -> serde_json::Value {
    let p = data_dir().join("ct-head/expected.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The DICOM files of the CT, in z order (k = 0..107), from expected.json.
fn ct_files_by_k() -> Vec<PathBuf> {
    let j = ct_expected();
    let mut v: Vec<(u64, String)> = j["files"]["dicom/"]["files_by_k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["k"].as_u64().unwrap(), f["file"].as_str().unwrap().to_string()))
        .collect();
    v.sort();
    v.into_iter().map(|(_, f)| data_dir().join("ct-head/dicom").join(f)).collect()
}

fn ct_slice_sha(k: usize) -> String {
    ct_expected()["slice_sha256"][k].as_str().unwrap().to_string()
}

fn i16_sha(plane: &[f32]) -> String {
    let mut b = Vec::with_capacity(plane.len() * 2);
    for &v in plane {
        assert_eq!(v, v.round());
        b.extend_from_slice(&(v as i16).to_le_bytes());
    }
    Sha256::digest(&b).iter().map(|x| format!("{x:02x}")).collect()
}

/// Copies the CT series into a tempdir, skipping slice indices in `skip`.
fn copy_series(skip: &[usize]) -> (tempfile::TempDir, Vec<PathBuf>) {
    let tmp = tempfile::tempdir().unwrap();
    let mut out = Vec::new();
    for (k, f) in ct_files_by_k().iter().enumerate() {
        let dst = tmp.path().join(f.file_name().unwrap());
        if !skip.contains(&k) {
            std::fs::copy(f, &dst).unwrap();
        }
        out.push(dst);
    }
    (tmp, out)
}

fn edit_dicom(path: &Path, f: impl FnOnce(&mut InMemDicomObject)) {
    let mut obj = dicom_object::open_file(path).unwrap();
    f(&mut obj);
    obj.write_to_file(path).unwrap();
}

/// The reader of `path`, recognised by content.
fn open(path: &Path) -> fv::Result<Box<dyn PlaneReader>> {
    volume::open(path, &OpenOptions::default()).map(|o| o.reader)
}

/// The error of opening `path`, whose format must be recognised.
fn open_err(path: &Path) -> Error {
    assert!(volume::detect(path).is_some(), "{}: format not recognised", path.display());
    match open(path) {
        Ok(_) => panic!("{} opened, expected an error", path.display()),
        Err(e) => e,
    }
}

/// Reads every plane; returns the first error.
fn read_all(r: &mut dyn PlaneReader) -> fv::Result<()> {
    let m = r.meta().clone();
    let mut p = vec![0f32; m.dims[0] * m.dims[1]];
    for z in 0..m.dims[2] {
        r.read_plane(z, &mut p)?;
    }
    Ok(())
}

fn assert_msg(e: &Error, path_part: &str, words: &[&str]) {
    let s = e.to_string();
    assert!(s.contains(path_part), "error {s:?} does not name {path_part:?}");
    for w in words {
        assert!(s.contains(w), "error {s:?} does not say {w:?}");
    }
}

// ---------------------------------------------------------------- DICOM

#[test]
fn dicom_missing_slice_is_a_gap() {
    let (tmp, files) = copy_series(&[50]);
    let e = open_err(tmp.path());
    assert!(matches!(e, Error::Invalid { .. }));
    let before = files[49].file_name().unwrap().to_string_lossy().to_string();
    let after = files[51].file_name().unwrap().to_string_lossy().to_string();
    assert_msg(&e, &tmp.path().display().to_string(), &["gap", "1 missing", &before, &after]);
}

#[test]
fn dicom_uneven_spacing() {
    let (tmp, files) = copy_series(&[]);
    edit_dicom(&files[30], |o| {
        o.put(DataElement::new(tags::IMAGE_POSITION_PATIENT, VR::DS, PrimitiveValue::from("0\\0\\45.9")));
    });
    let e = open_err(tmp.path());
    assert_msg(&e, "", &["uneven slice spacing"]);
}

#[test]
fn dicom_duplicate_position() {
    let (tmp, files) = copy_series(&[]);
    edit_dicom(&files[30], |o| {
        o.put(DataElement::new(tags::IMAGE_POSITION_PATIENT, VR::DS, PrimitiveValue::from("0\\0\\43.5")));
    });
    let e = open_err(tmp.path());
    assert_msg(&e, "", &["same position"]);
}

#[test]
fn dicom_inconsistent_sizes() {
    let (tmp, files) = copy_series(&[]);
    edit_dicom(&files[7], |o| {
        o.put(DataElement::new(tags::ROWS, VR::US, PrimitiveValue::from(128u16)));
    });
    let e = open_err(tmp.path());
    let name = files[7].file_name().unwrap().to_string_lossy().to_string();
    assert_msg(&e, &name, &["inconsistent slices", "256×128"]);
}

#[test]
fn dicom_several_series_listed_and_chosen() {
    let (tmp, files) = copy_series(&[]);
    let other = "1.2.826.0.1.3680043.8.498.1";
    for f in &files[100..] {
        edit_dicom(f, |o| {
            o.put(DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, PrimitiveValue::from(other)));
        });
    }
    let main_uid = ct_expected()["files"]["dicom/"]["series_instance_uid"].as_str().unwrap().to_string();
    let e = open_err(tmp.path());
    assert_msg(&e, "", &["2 DICOM series", other, &main_uid, "8 file(s)", "100 file(s)"]);
    let list = fv::volume::dicom::list_series(tmp.path()).unwrap();
    assert_eq!(list.len(), 2);
    let opts = OpenOptions { dicom_series: Some(main_uid), ..Default::default() };
    let mut o = volume::open(tmp.path(), &opts).unwrap();
    assert_eq!(o.reader.meta().dims, [256, 256, 100]);
    let mut p = vec![0f32; 256 * 256];
    for k in [0usize, 57, 99] {
        o.reader.read_plane(k, &mut p).unwrap();
        assert_eq!(i16_sha(&p), ct_slice_sha(k), "plane {k}");
    }
    let opts = OpenOptions { dicom_series: Some(other.into()), ..Default::default() };
    let mut o = volume::open(tmp.path(), &opts).unwrap();
    assert_eq!(o.reader.meta().dims, [256, 256, 8]);
    o.reader.read_plane(0, &mut p).unwrap();
    assert_eq!(i16_sha(&p), ct_slice_sha(100));
    let opts = OpenOptions { dicom_series: Some("9.9.9".into()), ..Default::default() };
    assert!(volume::open(tmp.path(), &opts).is_err());
}

/// Patches the transfer syntax UID in the file meta group (same dataset bytes).
fn patch_transfer_syntax(path: &Path, new: &str) {
    let mut b = std::fs::read(path).unwrap();
    let old = b"1.2.840.10008.1.2.1\0";
    let at = b.windows(old.len()).position(|w| w == old).unwrap();
    assert!(at < 400);
    let mut v = new.as_bytes().to_vec();
    if v.len() % 2 == 1 {
        v.push(0);
    }
    let grow = v.len() as i64 - old.len() as i64;
    assert_eq!(u16::from_le_bytes([b[at - 2], b[at - 1]]) as usize, old.len());
    b[at - 2..at].copy_from_slice(&(v.len() as u16).to_le_bytes());
    b.splice(at..at + old.len(), v);
    // (0002,0000) group length right after "DICM".
    assert_eq!(&b[132..136], &[2, 0, 0, 0]);
    let gl = u32::from_le_bytes(b[140..144].try_into().unwrap()) as i64 + grow;
    b[140..144].copy_from_slice(&(gl as u32).to_le_bytes());
    std::fs::write(path, b).unwrap();
}

#[test]
fn dicom_unsupported_transfer_syntax() {
    let (tmp, files) = copy_series(&[]);
    // JPEG XL lossless: not decodable by any build of fv (dicom-pixeldata's `jpegxl` is not enabled).
    patch_transfer_syntax(&files[12], "1.2.840.10008.1.2.4.110");
    let e = open_err(tmp.path());
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    let name = files[12].file_name().unwrap().to_string_lossy().to_string();
    assert_msg(&e, &name, &["1.2.840.10008.1.2.4.110", "JPEG XL"]);
    // An undecodable file of another series does not stop the chosen one.
    let (tmp, files) = copy_series(&[]);
    edit_dicom(&files[107], |o| {
        o.put(DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, PrimitiveValue::from("1.2.3")));
    });
    patch_transfer_syntax(&files[107], "1.2.840.10008.1.2.4.110");
    let main_uid = ct_expected()["files"]["dicom/"]["series_instance_uid"].as_str().unwrap().to_string();
    let opts = OpenOptions { dicom_series: Some(main_uid), ..Default::default() };
    let o = volume::open(tmp.path(), &opts).unwrap();
    assert_eq!(o.reader.meta().dims, [256, 256, 107]);
    let opts = OpenOptions { dicom_series: Some("1.2.3".into()), ..Default::default() };
    let e = volume::open(tmp.path(), &opts).unwrap_err();
    assert_msg(&e, &files[107].file_name().unwrap().to_string_lossy(), &["JPEG XL"]);
    // Native pixel data labelled JPEG-LS (decodable by this build): the headers open, and reading
    // the planes gives a typed error naming the file, not a panic or wrong values.
    #[cfg(feature = "jpeg-ls")]
    {
        let (tmp, files) = copy_series(&[]);
        patch_transfer_syntax(&files[12], "1.2.840.10008.1.2.4.80");
        let mut o = volume::open(tmp.path(), &OpenOptions::default()).unwrap();
        let d = o.reader.meta().dims;
        let mut plane = vec![0f32; d[0] * d[1]];
        let errs: Vec<String> =
            (0..d[2]).filter_map(|z| o.reader.read_plane(z, &mut plane).err()).map(|e| e.to_string()).collect();
        assert_eq!(errs.len(), 1, "{errs:?}");
        assert!(errs[0].contains(&*files[12].file_name().unwrap().to_string_lossy()), "{}", errs[0]);
    }
    // An unknown UID.
    let (tmp, files) = copy_series(&[]);
    patch_transfer_syntax(&files[3], "1.2.3.4.5.6");
    let e = open_err(tmp.path());
    assert_msg(&e, &files[3].file_name().unwrap().to_string_lossy(), &["1.2.3.4.5.6", "unknown"]);
}

#[test]
fn dicom_truncated_pixel_data() {
    let (tmp, files) = copy_series(&[]);
    let b = std::fs::read(&files[20]).unwrap();
    std::fs::write(&files[20], &b[..b.len() - 5000]).unwrap();
    let r = open(tmp.path());
    // Either the open or the read of plane 20 names the file.
    let e = match r {
        Err(e) => e,
        Ok(mut r) => read_all(r.as_mut()).unwrap_err(),
    };
    assert_msg(&e, &files[20].file_name().unwrap().to_string_lossy(), &[]);
}

#[test]
fn dicom_rescale_and_signed_pixels() {
    // Store HU directly as signed 16 bit, with slope 2 / intercept -3 applied to half-values.
    let (tmp, files) = copy_series(&[]);
    let keep: Vec<_> = files[..4].to_vec();
    for f in &files[4..] {
        std::fs::remove_file(f).unwrap();
    }
    let mut originals = Vec::new();
    for f in &keep {
        let obj = dicom_object::open_file(f).unwrap();
        let px = obj.element(tags::PIXEL_DATA).unwrap().to_multi_int::<u16>().unwrap();
        originals.push(px.clone());
        edit_dicom(f, |o| {
            // value = stored·2 − 3  ⇒ stored = (HU + 3) / 2, use HU = 2·s − 3 for s = px − 1024 (signed).
            let s: Vec<u16> = px.iter().map(|&v| (v as i32 - 1024) as i16 as u16).collect();
            o.put(DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::U16(s.into())));
            o.put(DataElement::new(tags::PIXEL_REPRESENTATION, VR::US, PrimitiveValue::from(1u16)));
            o.put(DataElement::new(tags::BITS_STORED, VR::US, PrimitiveValue::from(16u16)));
            o.put(DataElement::new(tags::HIGH_BIT, VR::US, PrimitiveValue::from(15u16)));
            o.put(DataElement::new(tags::RESCALE_SLOPE, VR::DS, PrimitiveValue::from("2")));
            o.put(DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, PrimitiveValue::from("-3")));
        });
    }
    let mut r = open(tmp.path()).unwrap();
    assert_eq!(r.meta().dtype, fv::volume::Dtype::I16);
    let mut p = vec![0f32; 256 * 256];
    for k in 0..4 {
        r.read_plane(k, &mut p).unwrap();
        for (i, (&v, &o)) in p.iter().zip(originals[k].iter()).enumerate() {
            let want = 2.0 * (o as f32 - 1024.0) - 3.0;
            assert_eq!(v, want, "plane {k} voxel {i}");
        }
    }
}

/// A multi-frame file (frames in shuffled z order, per-frame positions) read frame by frame,
/// both from direct file offsets and (with data after PixelData) through the decoder.
#[test]
fn dicom_multiframe() {
    let files = ct_files_by_k();
    let order = [3usize, 0, 4, 1, 2];
    let mut pixels: Vec<u16> = Vec::new();
    for &k in &order {
        let o = dicom_object::open_file(&files[k]).unwrap();
        pixels.extend(o.element(tags::PIXEL_DATA).unwrap().to_multi_int::<u16>().unwrap());
    }
    let tmp = tempfile::tempdir().unwrap();
    for trailing in [false, true] {
        let mut obj = dicom_object::open_file(&files[0]).unwrap();
        obj.put(DataElement::new(tags::SOP_CLASS_UID, VR::UI, PrimitiveValue::from("1.2.840.10008.5.1.4.1.1.2.1")));
        obj.put(DataElement::new(tags::NUMBER_OF_FRAMES, VR::IS, PrimitiveValue::from("5")));
        obj.remove_element(tags::IMAGE_POSITION_PATIENT);
        let per: Vec<InMemDicomObject> = order
            .iter()
            .map(|&k| {
                let pos = InMemDicomObject::from_element_iter([DataElement::new(
                    tags::IMAGE_POSITION_PATIENT,
                    VR::DS,
                    PrimitiveValue::from(format!("0\\0\\{}", k as f64 * 1.5)),
                )]);
                InMemDicomObject::from_element_iter([DataElement::new(
                    tags::PLANE_POSITION_SEQUENCE,
                    VR::SQ,
                    DataSetSequence::from(vec![pos]),
                )])
            })
            .collect();
        obj.put(DataElement::new(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE, VR::SQ, DataSetSequence::from(per)));
        obj.put(DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::U16(pixels.clone().into())));
        if trailing {
            obj.put(DataElement::new(dicom_core::Tag(0xFFFC, 0xFFFC), VR::OB, PrimitiveValue::U8(vec![0u8; 8].into())));
        }
        let p = tmp.path().join(format!("multi{trailing}.dcm"));
        obj.write_to_file(&p).unwrap();
        assert_eq!(volume::detect(&p), Some(Format::Dicom));
        let mut o = volume::open(&p, &OpenOptions::default()).unwrap();
        assert_eq!(o.reader.meta().dims, [256, 256, 5]);
        assert!((o.reader.meta().spacing[2] - 1.5).abs() < 1e-12);
        let mut pl = vec![0f32; 256 * 256];
        for k in [4usize, 0, 2, 1, 3] {
            o.reader.read_plane(k, &mut pl).unwrap();
            assert_eq!(i16_sha(&pl), ct_slice_sha(k), "trailing {trailing} plane {k}");
        }
    }
}

// ---------------------------------------------------------------- NIfTI

/// A NIfTI-1 header for `dims` of `datatype`/`bitpix`, little- or big-endian, single file.
fn nifti1_header(dims: [i16; 3], datatype: i16, bitpix: i16, be: bool, slope: f32, inter: f32) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    let w16 = |h: &mut Vec<u8>, o: usize, v: i16| {
        h[o..o + 2].copy_from_slice(&if be { v.to_be_bytes() } else { v.to_le_bytes() })
    };
    let w32 = |h: &mut Vec<u8>, o: usize, v: i32| {
        h[o..o + 4].copy_from_slice(&if be { v.to_be_bytes() } else { v.to_le_bytes() })
    };
    let wf = |h: &mut Vec<u8>, o: usize, v: f32| {
        h[o..o + 4].copy_from_slice(&if be { v.to_be_bytes() } else { v.to_le_bytes() })
    };
    w32(&mut h, 0, 348);
    w16(&mut h, 40, 3);
    for a in 0..3 {
        w16(&mut h, 42 + 2 * a, dims[a]);
    }
    w16(&mut h, 48, 1);
    w16(&mut h, 70, datatype);
    w16(&mut h, 72, bitpix);
    for (a, s) in [1.0f32, 0.5, 2.0, 3.0].iter().enumerate() {
        wf(&mut h, 76 + 4 * a, *s);
    }
    wf(&mut h, 108, 352.0);
    wf(&mut h, 112, slope);
    wf(&mut h, 116, inter);
    h[123] = 2;
    h[344..348].copy_from_slice(b"n+1\0");
    h
}

fn write(path: &Path, parts: &[&[u8]]) {
    let mut f = std::fs::File::create(path).unwrap();
    for p in parts {
        f.write_all(p).unwrap();
    }
}

#[test]
fn nifti_synthetic_variants() {
    let tmp = tempfile::tempdir().unwrap();
    let dims = [3i16, 2, 4];
    let vals: Vec<i16> = (0..24).map(|i| i * 7 - 50).collect();
    for be in [false, true] {
        let h = nifti1_header(dims, 4, 16, be, 2.0, 10.0);
        let d: Vec<u8> = vals.iter().flat_map(|v| if be { v.to_be_bytes() } else { v.to_le_bytes() }).collect();
        let p = tmp.path().join(format!("v{be}.nii"));
        write(&p, &[&h, &d]);
        // also gzip
        let pg = tmp.path().join(format!("v{be}.nii.gz"));
        let mut enc =
            flate2::write::GzEncoder::new(std::fs::File::create(&pg).unwrap(), flate2::Compression::default());
        enc.write_all(&h).unwrap();
        enc.write_all(&d).unwrap();
        enc.finish().unwrap();
        for path in [&p, &pg] {
            let mut o = volume::open(path, &OpenOptions::default()).unwrap();
            assert_eq!(o.format, Format::Nifti);
            let m = o.reader.meta().clone();
            assert_eq!(m.dims, [3, 2, 4]);
            assert_eq!(m.spacing, [0.5, 2.0, 3.0]);
            assert!(!o.orientation.is_known());
            let mut pl = vec![0f32; 6];
            for z in [3usize, 0, 2] {
                o.reader.read_plane(z, &mut pl).unwrap();
                for i in 0..6 {
                    assert_eq!(pl[i], vals[z * 6 + i] as f32 * 2.0 + 10.0);
                }
            }
        }
    }
    // slope 0 means no scaling.
    let h = nifti1_header([2, 1, 1], 2, 8, false, 0.0, 5.0);
    let p = tmp.path().join("s0.nii");
    write(&p, &[&h, &[7u8, 9]]);
    let mut r = open(&p).unwrap();
    let mut pl = vec![0f32; 2];
    r.read_plane(0, &mut pl).unwrap();
    assert_eq!(pl, [7.0, 9.0]);
}

#[test]
fn nifti2_and_pair() {
    let tmp = tempfile::tempdir().unwrap();
    // NIfTI-2, f32 data.
    let mut h = vec![0u8; 544];
    h[0..4].copy_from_slice(&540i32.to_le_bytes());
    h[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
    h[12..14].copy_from_slice(&16i16.to_le_bytes());
    h[14..16].copy_from_slice(&32i16.to_le_bytes());
    for (a, v) in [3i64, 2, 2, 2, 1, 1, 1, 1].iter().enumerate() {
        h[16 + 8 * a..24 + 8 * a].copy_from_slice(&v.to_le_bytes());
    }
    for (a, v) in [1.0f64, 1.25, 1.5, 1.75].iter().enumerate() {
        h[104 + 8 * a..112 + 8 * a].copy_from_slice(&v.to_le_bytes());
    }
    h[168..176].copy_from_slice(&544i64.to_le_bytes());
    h[176..184].copy_from_slice(&1.0f64.to_le_bytes());
    let vals: Vec<f32> = (0..8).map(|i| i as f32 * 0.25 - 1.0).collect();
    let d: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let p = tmp.path().join("two.nii");
    write(&p, &[&h, &d]);
    let mut r = open(&p).unwrap();
    assert_eq!(r.meta().spacing, [1.25, 1.5, 1.75]);
    let mut pl = vec![0f32; 4];
    r.read_plane(1, &mut pl).unwrap();
    assert_eq!(pl, vals[4..8]);
    // .hdr / .img pair (magic ni1, vox_offset 0).
    let mut h = nifti1_header([2, 2, 1], 512, 16, false, 1.0, 0.0);
    h.truncate(348);
    h[108..112].copy_from_slice(&0f32.to_le_bytes());
    h[344..348].copy_from_slice(b"ni1\0");
    write(&tmp.path().join("pair.hdr"), &[&h]);
    let d: Vec<u8> = [1u16, 2, 60000, 4].iter().flat_map(|v| v.to_le_bytes()).collect();
    write(&tmp.path().join("pair.img"), &[&d]);
    let mut r = open(&tmp.path().join("pair.hdr")).unwrap();
    r.read_plane(0, &mut pl).unwrap();
    assert_eq!(pl, [1.0, 2.0, 60000.0, 4.0]);
}

#[test]
fn nifti_bad_headers() {
    let tmp = tempfile::tempdir().unwrap();
    let data = vec![0u8; 3 * 2 * 4 * 2];
    let cases: Vec<(&str, Box<dyn Fn(&mut Vec<u8>)>, &str)> = vec![
        ("sizeof.nii", Box::new(|h| h[0..4].copy_from_slice(&349i32.to_le_bytes())), "sizeof_hdr"),
        ("bitpix.nii", Box::new(|h| h[72..74].copy_from_slice(&8i16.to_le_bytes())), "bitpix"),
        ("dtype.nii", Box::new(|h| h[70..72].copy_from_slice(&1234i16.to_le_bytes())), "datatype"),
        ("complex.nii", Box::new(|h| h[70..72].copy_from_slice(&32i16.to_le_bytes())), "complex64"),
        ("dim0.nii", Box::new(|h| h[42..44].copy_from_slice(&0i16.to_le_bytes())), "dim[1]"),
        ("ndim.nii", Box::new(|h| h[40..42].copy_from_slice(&9i16.to_le_bytes())), "dim[0]"),
        ("pixdim.nii", Box::new(|h| h[80..84].copy_from_slice(&0f32.to_le_bytes())), "pixdim[1]"),
        ("voxoff.nii", Box::new(|h| h[108..112].copy_from_slice(&100f32.to_le_bytes())), "vox_offset"),
        ("magic.nii", Box::new(|h| h[344..348].copy_from_slice(b"abc\0")), "magic"),
        (
            "4d.nii",
            Box::new(|h| {
                h[40..42].copy_from_slice(&4i16.to_le_bytes());
                h[48..50].copy_from_slice(&5i16.to_le_bytes());
            }),
            "5 volumes",
        ),
        ("huge.nii", Box::new(|h| h[46..48].copy_from_slice(&30000i16.to_le_bytes())), "truncated NIfTI data"),
    ];
    for (name, edit, word) in cases {
        let mut h = nifti1_header([3, 2, 4], 4, 16, false, 1.0, 0.0);
        edit(&mut h);
        let p = tmp.path().join(name);
        write(&p, &[&h, &data]);
        let e = fv::volume::nifti::NiftiReader::open(&p).err().unwrap_or_else(|| panic!("{name} opened"));
        assert_msg(&e, name, &[word]);
    }
    // Too short to hold a header.
    let p = tmp.path().join("short.nii");
    write(&p, &[&nifti1_header([3, 2, 4], 4, 16, false, 1.0, 0.0)[..200]]);
    let e = fv::volume::nifti::NiftiReader::open(&p).err().unwrap();
    assert_msg(&e, "short.nii", &["NIfTI"]);
}

#[test]
fn nifti_truncated_gzip() {
    let tmp = tempfile::tempdir().unwrap();
    let b = std::fs::read(data_dir().join("ct-head/ct-head.nii.gz")).unwrap();
    let p = tmp.path().join("cut.nii.gz");
    std::fs::write(&p, &b[..b.len() / 2]).unwrap();
    let mut r = open(&p).unwrap();
    let e = read_all(r.as_mut()).unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert_msg(&e, "cut.nii.gz", &["truncated gzip stream"]);
    // Corrupt bytes in the middle of the deflate stream.
    let mut c = b.clone();
    for x in &mut c[b.len() / 3..b.len() / 3 + 64] {
        *x ^= 0x5a;
    }
    let p = tmp.path().join("corrupt.nii.gz");
    std::fs::write(&p, &c).unwrap();
    let mut r = open(&p).unwrap();
    let e = read_all(r.as_mut()).unwrap_err();
    assert_msg(&e, "corrupt.nii.gz", &["gzip stream"]);
}

// ---------------------------------------------------------------- MetaImage

#[test]
fn metaimage_variants() {
    let tmp = tempfile::tempdir().unwrap();
    let vals: Vec<u16> = (0..60).map(|i| i * 1000).collect();
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    let head = |extra: &str, file: &str| {
        format!(
            "ObjectType = Image\nNDims = 3\nDimSize = 5 4 3\nElementSpacing = 0.5 0.25 2\nTransformMatrix = 0 1 0 -1 0 0 0 0 1\nOffset = 1 2 3\n{extra}ElementType = MET_USHORT\nElementDataFile = {file}\n"
        )
    };
    write(&tmp.path().join("a.raw"), &[&le]);
    write(&tmp.path().join("a.mhd"), &[head("", "a.raw").as_bytes()]);
    write(&tmp.path().join("b.mha"), &[head("ElementByteOrderMSB = True\n", "LOCAL").as_bytes(), &be]);
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    z.write_all(&le).unwrap();
    let zc = z.finish().unwrap();
    write(
        &tmp.path().join("c.mha"),
        &[head(&format!("CompressedData = True\nCompressedDataSize = {}\n", zc.len()), "LOCAL").as_bytes(), &zc],
    );
    for name in ["a.mhd", "b.mha", "c.mha"] {
        let mut o = volume::open(&tmp.path().join(name), &OpenOptions::default()).unwrap();
        assert_eq!(o.format, Format::MetaImage, "{name}");
        assert_eq!(o.reader.meta().dims, [5, 4, 3]);
        assert_eq!(o.reader.meta().spacing, [0.5, 0.25, 2.0]);
        assert_eq!(o.orientation.axes, [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(o.orientation.origin, [1.0, 2.0, 3.0]);
        let mut pl = vec![0f32; 20];
        for zz in [2usize, 0, 1] {
            o.reader.read_plane(zz, &mut pl).unwrap();
            for i in 0..20 {
                assert_eq!(pl[i], vals[zz * 20 + i] as f32, "{name}");
            }
        }
    }
    // Truncated data, truncated zlib, unknown type, missing data file.
    write(&tmp.path().join("t.mha"), &[head("", "LOCAL").as_bytes(), &le[..100]]);
    assert_msg(&open_err(&tmp.path().join("t.mha")), "t.mha", &["truncated MetaImage data"]);
    write(&tmp.path().join("tz.mha"), &[head("CompressedData = True\n", "LOCAL").as_bytes(), &zc[..zc.len() / 2]]);
    let mut r = open(&tmp.path().join("tz.mha")).unwrap();
    assert_msg(&read_all(r.as_mut()).unwrap_err(), "tz.mha", &["zlib stream"]);
    let h = head("", "LOCAL").replace("MET_USHORT", "MET_FANCY");
    write(&tmp.path().join("u.mha"), &[h.as_bytes(), &le]);
    assert_msg(&open_err(&tmp.path().join("u.mha")), "u.mha", &["MET_FANCY"]);
    write(&tmp.path().join("m.mhd"), &[head("", "nothere.raw").as_bytes()]);
    assert_msg(&open_err(&tmp.path().join("m.mhd")), "nothere.raw", &[]);
    let h = head("", "LOCAL").replace("DimSize = 5 4 3", "DimSize = 5 4");
    write(&tmp.path().join("d.mha"), &[h.as_bytes(), &le]);
    assert_msg(&open_err(&tmp.path().join("d.mha")), "d.mha", &["DimSize"]);
}

// ---------------------------------------------------------------- TIFF

fn write_tiff_i16(path: &Path, w: u32, h: u32, pages: &[Vec<i16>]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
    for p in pages {
        enc.write_image::<tiff::encoder::colortype::GrayI16>(w, h, p).unwrap();
    }
}

#[test]
fn tiff_directory_natural_order() {
    let tmp = tempfile::tempdir().unwrap();
    let names = ["slice10.tif", "slice2.tif", "slice1.tif", "Slice3.TIF"];
    let z_of = [3i16, 1, 0, 2];
    for (n, z) in names.iter().zip(z_of) {
        let px: Vec<i16> = (0..6).map(|i| z * 100 + i - 300).collect();
        write_tiff_i16(&tmp.path().join(n), 3, 2, &[px]);
    }
    std::fs::write(tmp.path().join("notes.txt"), "x").unwrap();
    let mut o = volume::open(tmp.path(), &OpenOptions::default()).unwrap();
    assert_eq!(o.format, Format::Tiff);
    assert_eq!(o.reader.meta().dims, [3, 2, 4]);
    let mut pl = vec![0f32; 6];
    for z in [3usize, 0, 1, 2] {
        o.reader.read_plane(z, &mut pl).unwrap();
        let want: Vec<f32> = (0..6).map(|i| (z as i16 * 100 + i - 300) as f32).collect();
        assert_eq!(pl, want, "z {z}");
    }
    // One slice of a different size.
    write_tiff_i16(&tmp.path().join("slice11.tif"), 3, 3, &[vec![0; 9]]);
    let e = open_err(tmp.path());
    assert_msg(&e, "slice11.tif", &["inconsistent sizes"]);
}

#[test]
fn tiff_multipage_inconsistent_and_truncated() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("mixed.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::GrayI16>(2, 2, &[1, 2, 3, 4]).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray8>(2, 2, &[1, 2, 3, 4]).unwrap();
    }
    assert_msg(&open_err(&p), "mixed.tif", &["page 1", "inconsistent sizes"]);
    let b = std::fs::read(data_dir().join("ct-head/ct-head.tif")).unwrap();
    let p = tmp.path().join("cut.tif");
    std::fs::write(&p, &b[..b.len() / 3]).unwrap();
    let e = match open(&p) {
        Err(e) => e,
        Ok(mut r) => read_all(r.as_mut()).unwrap_err(),
    };
    assert_msg(&e, "cut.tif", &[]);
    // ImageJ hyperstack with two channels: refused (pages would interleave channels and slices).
    let p = tmp.path().join("channels.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        for _ in 0..4 {
            let mut im = enc.new_image::<tiff::encoder::colortype::GrayI16>(2, 2).unwrap();
            im.encoder()
                .write_tag(
                    tiff::tags::Tag::ImageDescription,
                    "ImageJ=1.11a\nimages=4\nchannels=2\nslices=2\nhyperstack=true\n",
                )
                .unwrap();
            im.write_data(&[1i16, 2, 3, 4]).unwrap();
        }
    }
    assert_msg(&open_err(&p), "channels.tif", &["channels=2"]);
    // RGB is refused by name.
    let p = tmp.path().join("rgb.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::RGB8>(1, 1, &[1, 2, 3]).unwrap();
    }
    assert_msg(&open_err(&p), "rgb.tif", &["unsupported", "RGB"]);
}

#[test]
fn natural_sort() {
    use fv::volume::tiff::natural_cmp;
    let mut v = vec!["a10", "a2", "a01", "b1", "A3", "a2b"];
    v.sort_by(|a, b| natural_cmp(a, b));
    assert_eq!(v, ["a01", "a2", "a2b", "A3", "a10", "b1"]);
}

// ---------------------------------------------------------------- OME-Zarr

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let t = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}

#[test]
fn zarr_corrupt_and_unsupported() {
    let tmp = tempfile::tempdir().unwrap();
    let z = tmp.path().join("img.ome.zarr");
    copy_dir(&data_dir().join("ct-head/ct-head.ome.zarr"), &z);
    // Truncated chunk.
    let c = z.join("0/1/2/3");
    let b = std::fs::read(&c).unwrap();
    std::fs::write(&c, &b[..b.len() / 2]).unwrap();
    let mut r = open(&z).unwrap();
    let e = read_all(r.as_mut()).unwrap_err();
    assert_msg(&e, "0/1/2/3", &["chunk"]);
    // Missing chunk reads as fill value (0).
    std::fs::remove_file(&c).unwrap();
    let mut r = open(&z).unwrap();
    let mut pl = vec![1f32; 256 * 256];
    r.read_plane(64, &mut pl).unwrap();
    assert!(pl[128 * 256 + 192..128 * 256 + 256].iter().all(|&v| v == 0.0));
    // blosc compressor → unsupported naming it.
    let za = z.join("0/.zarray");
    let s = std::fs::read_to_string(&za).unwrap().replace("\"zstd\"", "\"blosc\"");
    std::fs::write(&za, s).unwrap();
    let e = open_err(&z);
    assert!(matches!(e, Error::Unsupported { .. }));
    assert_msg(&e, ".zarray", &["blosc"]);
    // Shape disagreeing with the axes.
    let s = std::fs::read_to_string(&za).unwrap().replace("\"blosc\"", "\"zstd\"").replacen("108,", "1,108,", 1);
    std::fs::write(&za, s).unwrap();
    let e = open_err(&z);
    assert_msg(&e, "", &["dimensions"]);
}

/// A small Zarr v3 / NGFF 0.5 image with a partial edge chunk and gzip.
#[test]
fn zarr_v3_small() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("v3.zarr");
    std::fs::create_dir_all(d.join("s0")).unwrap();
    std::fs::write(
        d.join("zarr.json"),
        r#"{"zarr_format":3,"node_type":"group","attributes":{"ome":{"version":"0.5","multiscales":[{"axes":[
        {"name":"c","type":"channel"},{"name":"z","type":"space","unit":"micrometer"},{"name":"y","type":"space","unit":"micrometer"},{"name":"x","type":"space","unit":"micrometer"}],
        "datasets":[{"path":"s0","coordinateTransformations":[{"type":"scale","scale":[1,4,2,3]}]}]}]}}}"#,
    )
    .unwrap();
    std::fs::write(
        d.join("s0/zarr.json"),
        r#"{"zarr_format":3,"node_type":"array","shape":[1,3,3,5],"data_type":"uint16",
        "chunk_grid":{"name":"regular","configuration":{"chunk_shape":[1,2,2,4]}},
        "chunk_key_encoding":{"name":"default","configuration":{"separator":"/"}},
        "codecs":[{"name":"bytes","configuration":{"endian":"little"}},{"name":"gzip","configuration":{"level":5}}],
        "fill_value":7}"#,
    )
    .unwrap();
    let val = |x: usize, y: usize, z: usize| (x + 10 * y + 100 * z) as u16;
    for kz in 0..2 {
        for ky in 0..2 {
            for kx in 0..2 {
                if (kz, ky, kx) == (1, 1, 1) {
                    continue; // missing → fill value
                }
                let mut b = Vec::new();
                for z in 0..2 {
                    for y in 0..2 {
                        for x in 0..4 {
                            let (gx, gy, gz) = (kx * 4 + x, ky * 2 + y, kz * 2 + z);
                            b.extend_from_slice(&val(gx, gy, gz).to_le_bytes());
                        }
                    }
                }
                let dir = d.join(format!("s0/c/0/{kz}/{ky}"));
                std::fs::create_dir_all(&dir).unwrap();
                let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
                e.write_all(&b).unwrap();
                std::fs::write(dir.join(kx.to_string()), e.finish().unwrap()).unwrap();
            }
        }
    }
    let mut o = volume::open(&d, &OpenOptions::default()).unwrap();
    assert_eq!(o.format, Format::OmeZarr);
    let m = o.reader.meta().clone();
    assert_eq!(m.dims, [5, 3, 3]);
    assert_eq!(m.spacing, [0.003, 0.002, 0.004]);
    let mut pl = vec![0f32; 15];
    for z in [2usize, 0, 1] {
        o.reader.read_plane(z, &mut pl).unwrap();
        for y in 0..3 {
            for x in 0..5 {
                let want = if z >= 2 && y >= 2 && x >= 4 { 7.0 } else { val(x, y, z) as f32 };
                assert_eq!(pl[y * 5 + x], want, "({x},{y},{z})");
            }
        }
    }
}

#[test]
fn unknown_and_empty_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    for p in [tmp.path().to_path_buf(), tmp.path().join("x.bin")] {
        std::fs::write(tmp.path().join("x.bin"), b"hello").unwrap();
        assert_eq!(volume::detect(&p), None);
        assert_msg(&open(&p).err().unwrap(), &p.display().to_string(), &["supported formats"]);
    }
    // A .nii that is empty: recognised by extension, clear error.
    let p = tmp.path().join("empty.nii");
    std::fs::write(&p, b"").unwrap();
    assert_msg(&open_err(&p), "empty.nii", &["NIfTI"]);
    // A .dcm that is garbage.
    let p = tmp.path().join("junk.dcm");
    std::fs::write(&p, vec![0u8; 300]).unwrap();
    assert_msg(&open_err(&p), "junk.dcm", &["DICOM"]);
    // Plane index out of range is an error, not a panic.
    let mut r = open(&data_dir().join("ct-head/ct-head.tif")).unwrap();
    let mut pl = vec![0f32; 256 * 256];
    assert!(r.read_plane(108, &mut pl).is_err());
    assert!(r.read_plane(0, &mut pl[..10]).is_err());
}
