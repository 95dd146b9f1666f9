//! The real data of `shared/data` through the whole pipeline (fv-prep, then fv-render, as binaries):
//! every CT encoding decodes to the voxels of expected.json, preps to the same spectrum (identical
//! .fvs apart from the header's dtype/spacing rounding) and renders byte-identical images; the MRI
//! preps and renders; the CT pictures cover the expected part of the frame. Small renders only
//! (zoom 0.5, step 1). Data: `FV_DATA`, else `../shared/data` beside the repository (missing = fail).

use fv::store::Fvs;
use fv::volume::{self, OpenOptions};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::process::Command;

fn data_dir() -> PathBuf {
    let d = match std::env::var("FV_DATA") {
        Ok(d) => PathBuf::from(d),
        Err(_) => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    };
    assert!(
        d.join("ct-head/expected.json").is_file() && d.join("mri-colin27/expected.json").is_file(),
        "shared data not found at {} (set FV_DATA to the shared/data folder)",
        d.display()
    );
    d
}

fn expected(set: &str) -> serde_json::Value {
    let p = data_dir().join(set).join("expected.json");
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

fn run(bin: &str, args: &[&std::ffi::OsStr]) -> String {
    let o = Command::new(bin).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{bin} {args:?} failed: {err}");
    err
}

fn prep(input: &Path, out: &Path) -> String {
    run(
        env!("CARGO_BIN_EXE_fv-prep"),
        // The zero border keeps the mean check below simple (the readers are what is tested here).
        &[
            input.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--mem".as_ref(),
            "256M".as_ref(),
            "--border-fill".as_ref(),
            "zero".as_ref(),
        ],
    )
}

/// Renders at zoom 0.5 (unless `extra` gives one), step 1.
fn render(fvs: &Path, out: &Path, extra: &[&str]) {
    let mut args: Vec<&std::ffi::OsStr> = vec![fvs.as_os_str(), "-o".as_ref(), out.as_os_str(), "-q".as_ref()];
    let zoom: &[&str] = if extra.contains(&"--zoom") { &[] } else { &["--zoom", "0.5"] };
    for s in zoom.iter().chain(&["--step", "1", "--mem", "256M"]).chain(extra) {
        args.push(std::ffi::OsStr::new(*s));
    }
    run(env!("CARGO_BIN_EXE_fv-render"), &args);
}

/// SHA-256 of the decoded voxels in the data set's dtype, little-endian, x fastest.
fn voxel_sha(path: &Path, dtype: &str) -> String {
    let mut r = volume::open(path, &OpenOptions::default()).unwrap().reader;
    let d = r.meta().dims;
    let mut plane = vec![0f32; d[0] * d[1]];
    let mut h = Sha256::new();
    let mut bytes = Vec::with_capacity(plane.len() * 2);
    for z in 0..d[2] {
        r.read_plane(z, &mut plane).unwrap();
        bytes.clear();
        for &v in &plane {
            match dtype {
                "int16" => {
                    assert_eq!(v, v as i16 as f32, "{}: non-int16 value {v}", path.display());
                    bytes.extend_from_slice(&(v as i16).to_le_bytes());
                }
                "uint8" => {
                    assert_eq!(v, v as u8 as f32, "{}: non-uint8 value {v}", path.display());
                    bytes.push(v as u8);
                }
                other => panic!("dtype {other}"),
            }
        }
        h.update(&bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// RGB8 pixels and size of a PNG.
fn png_rgb(path: &Path) -> (usize, usize, Vec<u8>) {
    let dec = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut rd = dec.read_info().unwrap();
    let mut buf = vec![0; rd.output_buffer_size()];
    let info = rd.next_frame(&mut buf).unwrap();
    assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight), "{}", path.display());
    buf.truncate(info.buffer_size());
    (info.width as usize, info.height as usize, buf)
}

const CT: [&str; 6] = ["ct-head.nhdr", "ct-head.nrrd", "ct-head.nii.gz", "dicom", "ct-head.tif", "ct-head.ome.zarr"];

#[test]
fn ct_encodings_prep_and_render_identically() {
    let e = expected("ct-head");
    let sha = e["voxels_sha256"].as_str().unwrap();
    let spacing: Vec<f64> = e["spacing"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let dims: Vec<usize> = e["dims"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let tmp = tempfile::tempdir().unwrap();
    let mut first: Option<(fv::store::FvsHeader, Vec<u8>, Vec<u8>)> = None;
    for enc in CT {
        let input = data_dir().join("ct-head").join(enc);
        assert_eq!(voxel_sha(&input, "int16"), sha, "{enc}: decoded voxels");
        let fvs = tmp.path().join(format!("{enc}.fvs"));
        prep(&input, &fvs);
        let f = Fvs::open(&fvs).unwrap();
        let h = f.header().clone();
        assert_eq!(h.dims_orig.to_vec(), dims, "{enc}");
        for a in 0..3 {
            assert!((h.spacing[a] / spacing[a] - 1.0).abs() < 1e-6, "{enc}: spacing {:?}", h.spacing);
        }
        assert_eq!([h.value_min, h.value_max], [e["min"].as_f64().unwrap(), e["max"].as_f64().unwrap()], "{enc}");
        // The padded volume's mean: the original sum plus a zero border, over the padded count.
        let n_pad = (h.dims[0] * h.dims[1] * h.dims[2]) as f64;
        let mean = e["sum"].as_f64().unwrap() / n_pad;
        assert!((h.mean - mean).abs() < 1e-9 * mean.abs(), "{enc}: mean {} vs {mean}", h.mean);
        drop(f);
        // Everything after the header (index, summaries, every spectrum tile) is the same bytes.
        let body = std::fs::read(&fvs).unwrap()[fv::store::header::HEADER_LEN..].to_vec();
        let png = tmp.path().join(format!("{enc}.png"));
        render(&fvs, &png, &["--tf", "ct-bone", "--view", "posterior"]);
        let img = std::fs::read(&png).unwrap();
        match &first {
            None => first = Some((h, body, img)),
            Some((h0, b0, i0)) => {
                assert_eq!((h.dims, h.border, h.tile, h.mean), (h0.dims, h0.border, h0.tile, h0.mean), "{enc}");
                assert!(body == *b0, "{enc}: the .fvs body differs from {}'s", CT[0]);
                assert!(img == *i0, "{enc}: the rendered PNG differs from {}'s", CT[0]);
            }
        }
        std::fs::remove_file(&fvs).unwrap();
    }
}

/// Fraction of pixels brighter than the black background, and the mean brightness of the left
/// and right halves.
fn coverage(w: usize, h: usize, rgb: &[u8]) -> (f64, f64, f64) {
    let mut lit = 0;
    let mut half = [0f64; 2];
    for y in 0..h {
        for x in 0..w {
            let p = &rgb[(y * w + x) * 3..(y * w + x) * 3 + 3];
            let v = p.iter().map(|&c| c as u32).sum::<u32>();
            lit += (v > 30) as usize;
            if x != w / 2 || w % 2 == 0 {
                half[(x >= w / 2) as usize] += v as f64;
            }
        }
    }
    (lit as f64 / (w * h) as f64, half[0], half[1])
}

#[test]
fn ct_bone_and_skin_pictures() {
    let tmp = tempfile::tempdir().unwrap();
    let fvs = tmp.path().join("ct.fvs");
    prep(&data_dir().join("ct-head/ct-head.nrrd"), &fvs);
    // The face of this CT is at high j ("posterior" in the LPS labels the data carries, see
    // shared/data/README.md), so the posterior preset looks at the face.
    let mut stats = Vec::new();
    for (tf, extra) in [("ct-bone", None), ("ct-skin", None), ("ct-skin", Some("-400"))] {
        let png = tmp.path().join(format!("{tf}.png"));
        let mut args = vec!["--tf", tf, "--view", "posterior"];
        if let Some(iso) = extra {
            args.extend(["--iso", iso]);
        }
        render(&fvs, &png, &args);
        let (w, h, rgb) = png_rgb(&png);
        // 256·0.957 and 108·1.5 mm at 0.5 pixel per 0.957 mm: the box is 128 × 85 pixels.
        assert!((127..=131).contains(&w) && (84..=88).contains(&h), "{tf}: {w}×{h}");
        let (lit, left, right) = coverage(w, h, &rgb);
        // A head fills most of the frame, but not all of it (air around the skull, above the head).
        assert!((0.4..0.97).contains(&lit), "{tf} {extra:?}: {lit} of the pixels lit");
        // A face/skull seen from the front is nearly symmetric.
        assert!((left / right - 1.0).abs() < 0.2, "{tf} {extra:?}: halves {left} vs {right}");
        stats.push(rgb);
    }
    assert!(stats[0] != stats[1] && stats[1] != stats[2]);
    // The opposite view sees the head rest, not the same picture mirrored.
    let back = tmp.path().join("back.png");
    render(&fvs, &back, &["--tf", "ct-bone", "--view", "anterior"]);
    assert!(png_rgb(&back).2 != stats[0]);
}

#[test]
fn mri_prep_and_render() {
    let e = expected("mri-colin27");
    let input = data_dir().join("mri-colin27/ch2better.nii.gz");
    assert_eq!(voxel_sha(&input, "uint8"), e["voxels_sha256"].as_str().unwrap());
    let tmp = tempfile::tempdir().unwrap();
    let fvs = tmp.path().join("mri.fvs");
    let err = prep(&input, &fvs);
    // Its sform is not the LPS identity: fv-prep says which index direction is anterior.
    assert!(err.contains("--view-dir 0,-1,0 --up 0,0,1"), "{err}");
    let h = Fvs::open(&fvs).unwrap().header().clone();
    assert_eq!(h.dims_orig, [301, 370, 316]);
    assert_eq!([h.value_min, h.value_max], [e["min"].as_f64().unwrap(), e["max"].as_f64().unwrap()]);
    let png = tmp.path().join("mri.png");
    render(&fvs, &png, &["--tf", "mri", "--view-dir", "0,-1,0", "--zoom", "0.25"]);
    let (w, h, rgb) = png_rgb(&png);
    assert!((74..=77).contains(&w) && (78..=81).contains(&h), "{w}×{h}");
    let (lit, left, right) = coverage(w, h, &rgb);
    assert!((0.3..0.97).contains(&lit), "{lit}");
    assert!((left / right - 1.0).abs() < 0.25, "{left} vs {right}");
}

#[test]
fn prep_list_series_and_zarr_level() {
    let e = expected("ct-head");
    let uid = e["files"]["dicom/"]["series_instance_uid"].as_str().unwrap();
    let dicom = data_dir().join("ct-head/dicom");
    let zarr = data_dir().join("ct-head/ct-head.ome.zarr");
    let prep_bin = env!("CARGO_BIN_EXE_fv-prep");
    let o = Command::new(prep_bin).arg("--list").arg(&dicom).output().unwrap();
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    let cols: Vec<&str> = lines[1].split('\t').collect();
    assert_eq!((cols[0], cols[1], cols[4], cols[5]), (uid, "CT", "108", "256x256x108"), "{out}");
    let o = Command::new(prep_bin).arg("--list").arg(&zarr).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.lines().nth(1).unwrap().starts_with("0\t0\t[108, 256, 256]"), "{out}");
    let tmp = tempfile::tempdir().unwrap();
    let fvs = tmp.path().join("s.fvs");
    let run_prep = |args: &[&std::ffi::OsStr]| Command::new(prep_bin).args(args).arg("-q").output().unwrap();
    let o = run_prep(&[dicom.as_os_str(), "-o".as_ref(), fvs.as_os_str(), "--series".as_ref(), uid.as_ref()]);
    assert!(o.status.success() && fvs.is_file());
    // A wrong UID lists the real one; a level that does not exist, or --series on a non-DICOM
    // input, is refused before anything is written.
    let other = tmp.path().join("o.fvs");
    let o = run_prep(&[dicom.as_os_str(), "-o".as_ref(), other.as_os_str(), "--series".as_ref(), "1.2.3".as_ref()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains(uid) && err.contains("1.2.3"), "{err}");
    let o = run_prep(&[zarr.as_os_str(), "-o".as_ref(), other.as_os_str(), "--zarr-level".as_ref(), "1".as_ref()]);
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("level"));
    let nrrd = data_dir().join("ct-head/ct-head.nrrd");
    let o = run_prep(&[nrrd.as_os_str(), "-o".as_ref(), other.as_os_str(), "--series".as_ref(), uid.as_ref()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!other.exists());
}
