//! The real data sets of `shared/data`: every encoding the format readers handle must decode to
//! the voxels whose SHA-256 `expected.json` gives (in its dtype, little-endian, x fastest), with
//! its spacing within its relative tolerance.

use fv::volume::PlaneReader;
use fv::volume::{self, Format, OpenOptions, OrientationSource};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn data_dir() -> PathBuf {
    if let Ok(d) = std::env::var("FV_DATA") {
        return PathBuf::from(d);
    }
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    assert!(
        d.join("ct-head/expected.json").is_file(),
        "shared data not found at {} (set FV_DATA to the shared/data folder)",
        d.display()
    );
    d
}

struct Expected {
    dims: [usize; 3],
    spacing: [f64; 3],
    tol: f64,
    dtype: String,
    sha: String,
    slices: Vec<String>,
}

fn expected(set: &str) -> Expected {
    let p = data_dir().join(set).join("expected.json");
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let v3 = |k: &str| -> Vec<f64> { j[k].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    let d = v3("dims");
    let s = v3("spacing");
    assert_eq!(j["byte_order_of_sha256"].as_str().unwrap_or("little-endian"), "little-endian");
    Expected {
        dims: [d[0] as usize, d[1] as usize, d[2] as usize],
        spacing: [s[0], s[1], s[2]],
        tol: j["spacing_tolerance_relative"].as_f64().unwrap(),
        dtype: j["dtype"].as_str().unwrap().to_string(),
        sha: j["voxels_sha256"].as_str().unwrap().to_string(),
        slices: j["slice_sha256"].as_array().unwrap().iter().map(|x| x.as_str().unwrap().to_string()).collect(),
    }
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Converts one plane to the expected dtype's LE bytes; every value must be exactly representable.
fn plane_bytes(dtype: &str, plane: &[f32], out: &mut Vec<u8>) {
    out.clear();
    for &v in plane {
        assert_eq!(v, v.round(), "non-integral voxel {v}");
        match dtype {
            "int16" => {
                assert!((-32768.0..=32767.0).contains(&v), "{v} out of int16");
                out.extend_from_slice(&(v as i16).to_le_bytes());
            }
            "uint8" => {
                assert!((0.0..=255.0).contains(&v), "{v} out of uint8");
                out.push(v as u8);
            }
            other => panic!("dtype {other} not handled by the test"),
        }
    }
}

fn check(set: &str, r: &mut dyn PlaneReader) {
    let e = expected(set);
    let m = r.meta().clone();
    assert_eq!(m.dims, e.dims, "{}: dims", m.source.display());
    for a in 0..3 {
        let rel = (m.spacing[a] - e.spacing[a]).abs() / e.spacing[a];
        assert!(rel <= e.tol, "{}: spacing {:?} vs {:?}", m.source.display(), m.spacing, e.spacing);
    }
    let mut plane = vec![0f32; m.dims[0] * m.dims[1]];
    let mut bytes = Vec::new();
    let mut all = Sha256::new();
    let mut bad = Vec::new();
    for z in 0..m.dims[2] {
        r.read_plane(z, &mut plane).unwrap();
        plane_bytes(&e.dtype, &plane, &mut bytes);
        all.update(&bytes);
        if hex(&Sha256::digest(&bytes)) != e.slices[z] {
            bad.push(z);
        }
    }
    assert!(bad.is_empty(), "{}: slices with wrong content: {bad:?}", m.source.display());
    assert_eq!(hex(&all.finalize()), e.sha, "{}: voxels_sha256", m.source.display());
}

fn open(path: &Path, format: Format) -> volume::Opened {
    assert_eq!(volume::detect(path), Some(format), "{}", path.display());
    volume::open(path, &OpenOptions::default()).unwrap()
}

#[test]
fn ct_nifti_gz() {
    let p = data_dir().join("ct-head/ct-head.nii.gz");
    let mut o = open(&p, Format::Nifti);
    // sform diag(-sx, -sy, sz) in RAS is the LPS identity.
    assert_eq!(o.orientation.source, OrientationSource::NiftiSform);
    assert_eq!(o.orientation.axes, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(o.orientation.origin, [0.0, 0.0, 0.0]);
    check("ct-head", o.reader.as_mut());
}

#[test]
fn ct_dicom_series() {
    let p = data_dir().join("ct-head/dicom");
    let mut o = open(&p, Format::Dicom);
    assert_eq!(o.orientation.source, OrientationSource::Dicom);
    assert_eq!(o.orientation.axes, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(o.orientation.origin, [0.0, 0.0, 0.0]);
    check("ct-head", o.reader.as_mut());
    let s = fv::volume::dicom::list_series(&p).unwrap();
    assert_eq!(s.len(), 1);
    assert_eq!(s[0].files, 108);
    assert_eq!(s[0].modality, "CT");
}

/// File names that sort in the wrong z order (by InstanceNumber, top slice first, and with a
/// reversed numbering) must not matter.
#[test]
fn ct_dicom_renamed_files() {
    let src = data_dir().join("ct-head/dicom");
    let tmp = tempfile::tempdir().unwrap();
    let mut names: Vec<_> = std::fs::read_dir(&src).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    for (i, f) in names.iter().enumerate() {
        // Interleave so that name order is neither z order nor its reverse.
        let k = (i * 37) % names.len();
        std::fs::copy(f, tmp.path().join(format!("IM{k:04}"))).unwrap();
    }
    std::fs::write(tmp.path().join("README.txt"), "not dicom").unwrap();
    let mut o = open(tmp.path(), Format::Dicom);
    check("ct-head", o.reader.as_mut());
    // Backwards and random access give the same planes as forward reads.
    let n = 256 * 256;
    let (mut a, mut b) = (vec![0f32; n], vec![0f32; n]);
    o.reader.read_plane(100, &mut a).unwrap();
    o.reader.read_plane(3, &mut b).unwrap();
    o.reader.read_plane(100, &mut b).unwrap();
    assert_eq!(a, b);
}

#[test]
fn ct_tiff_multipage() {
    let p = data_dir().join("ct-head/ct-head.tif");
    let mut o = open(&p, Format::Tiff);
    assert!(!o.orientation.is_known());
    check("ct-head", o.reader.as_mut());
}

#[test]
fn ct_ome_zarr() {
    let p = data_dir().join("ct-head/ct-head.ome.zarr");
    let mut o = open(&p, Format::OmeZarr);
    check("ct-head", o.reader.as_mut());
    let levels = fv::volume::zarr::list_levels(&p).unwrap();
    assert_eq!(levels.len(), 1);
    assert_eq!(levels[0].shape, vec![108, 256, 256]);
    assert!(fv::volume::zarr::ZarrReader::open(&p, 1).is_err());
}

#[test]
fn mri_nifti_gz() {
    let p = data_dir().join("mri-colin27/ch2better.nii.gz");
    let mut o = open(&p, Format::Nifti);
    // sform diag(0.5) RAS, origin (-75, -107, -69.5): in LPS x and y flip.
    assert_eq!(o.orientation.axes, [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(o.orientation.origin, [75.0, 107.0, -69.5]);
    check("mri-colin27", o.reader.as_mut());
}

/// Backwards requests on a gzip stream reopen it and still give the right plane.
#[test]
fn nifti_gz_backwards() {
    let e = expected("mri-colin27");
    let p = data_dir().join("mri-colin27/ch2better.nii.gz");
    let mut r = fv::volume::nifti::NiftiReader::open(&p).unwrap();
    let mut plane = vec![0f32; e.dims[0] * e.dims[1]];
    let mut bytes = Vec::new();
    for z in [200usize, 10, 11, 150, 0] {
        r.read_plane(z, &mut plane).unwrap();
        plane_bytes(&e.dtype, &plane, &mut bytes);
        assert_eq!(hex(&Sha256::digest(&bytes)), e.slices[z], "plane {z}");
    }
}

/// Every real file is recognised as what it is; raw and non-volume files are not claimed.
#[test]
fn real_files_are_recognised_by_content() {
    let d = data_dir().join("ct-head");
    let want = [
        ("ct-head.nrrd", Some(Format::Nrrd)),
        ("ct-head.nhdr", Some(Format::Nrrd)),
        ("ct-head.nii.gz", Some(Format::Nifti)),
        ("ct-head.tif", Some(Format::Tiff)),
        ("ct-head.ome.zarr", Some(Format::OmeZarr)),
        ("dicom", Some(Format::Dicom)),
        ("ct-head.raw", None),
        ("expected.json", None),
    ];
    for (name, f) in want {
        assert_eq!(volume::detect(&d.join(name)), f, "{name}");
    }
    // The NRRD declares `space: left-posterior-superior` with diagonal directions: the LPS identity.
    let o = volume::open(&d.join("ct-head.nrrd"), &OpenOptions::default()).unwrap();
    assert_eq!(o.orientation.source, OrientationSource::Nrrd);
    assert_eq!(o.orientation.axes, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    // The detached header gives only spacings: no frame.
    let o = volume::open(&d.join("ct-head.nhdr"), &OpenOptions::default()).unwrap();
    assert_eq!(o.orientation.source, OrientationSource::Assumed);
}

/// The CT's OME-Zarr store (written by another tool, zstd chunks) transcoded chunk by chunk to
/// zlib and to uncompressed chunks (the `.zarray` compressor set to `{"id": "zlib"}` / `null`),
/// then read through fv: the same voxels as expected.json's checksums.
#[test]
fn ct_ome_zarr_zlib_and_uncompressed_chunks() {
    use std::io::Write;
    let src = data_dir().join("ct-head/ct-head.ome.zarr");
    let tmp = tempfile::tempdir().unwrap();
    for (name, compressor) in [("zlib", r#"{"id": "zlib", "level": 1}"#), ("none", "null")] {
        let dst = tmp.path().join(format!("ct-{name}.ome.zarr"));
        let mut chunks = 0;
        let mut stack = vec![src.clone()];
        while let Some(dir) = stack.pop() {
            let out = dst.join(dir.strip_prefix(&src).unwrap());
            std::fs::create_dir_all(&out).unwrap();
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                let to = out.join(p.file_name().unwrap());
                let fname = p.file_name().unwrap().to_string_lossy().to_string();
                if p.is_dir() {
                    stack.push(p);
                } else if fname == ".zarray" {
                    let a = std::fs::read_to_string(&p).unwrap();
                    let (i, j) = (a.find("\"compressor\"").unwrap(), a.find("\"zarr_format\"").unwrap());
                    let a = format!("{}\"compressor\": {compressor},\n  {}", &a[..i], &a[j..]);
                    std::fs::write(&to, a).unwrap();
                } else if fname.starts_with('.') {
                    std::fs::copy(&p, &to).unwrap();
                } else {
                    let raw = zstd::decode_all(std::fs::File::open(&p).unwrap()).unwrap();
                    let bytes = if name == "zlib" {
                        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
                        z.write_all(&raw).unwrap();
                        z.finish().unwrap()
                    } else {
                        raw
                    };
                    std::fs::write(&to, bytes).unwrap();
                    chunks += 1;
                }
            }
        }
        assert!(chunks >= 16, "{name}: {chunks} chunks transcoded");
        let mut o = open(&dst, Format::OmeZarr);
        check("ct-head", o.reader.as_mut());
    }
}
