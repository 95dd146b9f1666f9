//! fv-prep on damaged copies of the real CT in every format: one line `fv-prep: <file>: <problem>`
//! on stderr and exit code 3 (malformed/unsupported input), never a panic or a partial output.

use std::path::{Path, PathBuf};
use std::process::Command;

fn data_dir() -> PathBuf {
    let d = match std::env::var("FV_DATA") {
        Ok(d) => PathBuf::from(d),
        Err(_) => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    };
    assert!(
        d.join("ct-head/expected.json").is_file(),
        "shared data not found at {} (set FV_DATA to the shared/data folder)",
        d.display()
    );
    d.join("ct-head")
}

fn truncated(src: &Path, dst: &Path, keep: usize) {
    let b = std::fs::read(src).unwrap();
    std::fs::write(dst, &b[..keep.min(b.len())]).unwrap();
}

fn copy_dir(src: &Path, dst: &Path, skip: &dyn Fn(&str) -> bool) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        if skip(&name) {
            continue;
        }
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst.join(&name), skip);
        } else {
            std::fs::copy(e.path(), dst.join(&name)).unwrap();
        }
    }
}

/// (input, text the message must contain besides the input's name)
fn cases(tmp: &Path) -> Vec<(PathBuf, &'static str)> {
    let ct = data_dir();
    let mut v = Vec::new();
    // NIfTI: gzip stream cut in the middle of the data.
    let p = tmp.join("cut.nii.gz");
    truncated(&ct.join("ct-head.nii.gz"), &p, 3_000_000);
    v.push((p, ""));
    // NRRD: attached gzip data cut.
    let p = tmp.join("cut.nrrd");
    truncated(&ct.join("ct-head.nrrd"), &p, 2_000_000);
    v.push((p, ""));
    // TIFF: pages beyond the end of the file.
    let p = tmp.join("cut.tif");
    truncated(&ct.join("ct-head.tif"), &p, 5_000_000);
    v.push((p, ""));
    // MetaImage: a header claiming more slices than the raw file holds.
    std::fs::copy(ct.join("ct-head.raw"), tmp.join("ct.raw")).unwrap();
    let p = tmp.join("big.mhd");
    std::fs::write(
        &p,
        "ObjectType = Image\nNDims = 3\nDimSize = 256 256 200\nElementType = MET_SHORT\n\
         ElementSpacing = 0.957 0.957 1.5\nElementDataFile = ct.raw\n",
    )
    .unwrap();
    v.push((p, "ct.raw")); // the message names the data file the header points to
                           // DICOM: one slice missing from the middle of the series → a gap.
    let files: Vec<String> = {
        let e: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(ct.join("expected.json")).unwrap()).unwrap();
        e["files"]["dicom/"]["files_by_k"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["file"].as_str().unwrap().into())
            .collect()
    };
    let p = tmp.join("dicom_gap");
    let gone = files[50].clone();
    copy_dir(&ct.join("dicom"), &p, &|n| n == gone);
    v.push((p, "missing"));
    // DICOM: one file truncated inside its pixel data.
    let p = tmp.join("dicom_cut");
    copy_dir(&ct.join("dicom"), &p, &|_| false);
    let f = p.join(&files[20]);
    let len = std::fs::metadata(&f).unwrap().len() as usize;
    truncated(&ct.join("dicom").join(&files[20]), &f, len - 1000);
    v.push((p, ""));
    // OME-Zarr: a damaged array description.
    let p = tmp.join("bad.ome.zarr");
    copy_dir(&ct.join("ct-head.ome.zarr"), &p, &|_| false);
    std::fs::write(p.join("0/.zarray"), "{\"shape\": [108, 256,").unwrap();
    v.push((p, ""));
    v
}

#[test]
fn damaged_inputs_fail_with_one_line_and_exit_3() {
    let tmp = tempfile::tempdir().unwrap();
    for (input, want) in cases(tmp.path()) {
        let out = tmp.path().join("out.fvs");
        let o = Command::new(env!("CARGO_BIN_EXE_fv-prep"))
            .args([input.as_os_str(), "-o".as_ref(), out.as_os_str(), "-q".as_ref(), "--mem".as_ref(), "256M".as_ref()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{}: {err}", input.display());
        assert!(err.starts_with("fv-prep: ") && err.trim_end().lines().count() == 1, "{}: {err}", input.display());
        let name = input.file_name().unwrap().to_string_lossy().into_owned();
        let dir = input.to_string_lossy().into_owned();
        // The input, a file inside it (DICOM, Zarr) or the data file it points to (MetaImage).
        assert!(
            err.contains(&name) || err.contains(&dir) || want == "ct.raw",
            "{}: the message names no file: {err}",
            input.display()
        );
        assert!(err.contains(want), "{}: expected '{want}' in {err}", input.display());
        assert!(!out.exists(), "{}: a partial output was left", input.display());
    }
}
