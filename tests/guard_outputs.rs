//! No binary may replace its input (#13 item 9): every output spelling that resolves to a file the
//! input consists of — the same name, `./name`, an absolute path, `dir/../name`, a symlink, a hard
//! link, a symlinked directory, a detached data file, a DICOM or TIFF slice, a Zarr chunk, anything
//! inside a directory input — is refused with exit code 2 before any work, the message names the
//! output and the input, and the input's bytes (hashed before and after) and its directory listing
//! are unchanged. A control run writing next to the input succeeds.

use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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
    d
}

/// SHA-256 over every file under `root` (relative names and bytes, sorted), symlinks as their
/// target text: changes when any byte, name or entry changes.
fn tree_hash(root: &Path) -> String {
    fn walk(base: &Path, p: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let md = std::fs::symlink_metadata(p).unwrap();
        let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
        if md.file_type().is_symlink() {
            out.push((rel, std::fs::read_link(p).unwrap().to_string_lossy().into_owned().into_bytes()));
        } else if md.is_dir() {
            out.push((rel + "/", Vec::new()));
            for e in std::fs::read_dir(p).unwrap() {
                walk(base, &e.unwrap().path(), out);
            }
        } else {
            let bytes = std::fs::read(p).unwrap();
            out.push((rel, Sha256::digest(&bytes).to_vec()));
        }
    }
    let mut v = Vec::new();
    walk(root, root, &mut v);
    v.sort();
    let mut h = Sha256::new();
    for (n, b) in v {
        h.update(n.as_bytes());
        h.update([0]);
        h.update(&b);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn run(bin: &str, dir: &Path, args: &[&str]) -> Output {
    Command::new(bin).current_dir(dir).args(args).output().unwrap()
}

fn prep(dir: &Path, args: &[&str]) -> Output {
    run(env!("CARGO_BIN_EXE_fv-prep"), dir, args)
}

/// Exit 2, one line naming the output spelling and the input, and the tree under `dir` unchanged.
fn assert_refused(o: &Output, out_spelling: &str, input_part: &str, before: &str, dir: &Path) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "-o {out_spelling}: expected exit 2, stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains("refusing to overwrite an input"), "{err}");
    assert!(err.contains(out_spelling), "message does not name the output {out_spelling:?}: {err}");
    assert!(err.contains(input_part), "message does not name the input {input_part:?}: {err}");
    assert_eq!(tree_hash(dir), before, "-o {out_spelling}: the input directory changed");
}

/// A 6×5×4 u16 NRRD volume (attached header), a ramp.
fn nrrd_bytes() -> Vec<u8> {
    let mut b = fv::volume::nrrd::write_header([6, 5, 4], fv::volume::Dtype::U16, [1.0; 3], [0.0; 3], &[]).into_bytes();
    for v in 0..120u16 {
        b.extend_from_slice(&(v * 7).to_le_bytes());
    }
    b
}

fn ramp_u16() -> Vec<u8> {
    (0..120u16).flat_map(|v| (v * 7).to_le_bytes()).collect()
}

#[test]
fn fv_prep_refuses_every_spelling_of_an_attached_nrrd() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::write(d.join("scan.nrrd"), nrrd_bytes()).unwrap();
    std::os::unix::fs::symlink("scan.nrrd", d.join("link.nrrd")).unwrap();
    std::fs::hard_link(d.join("scan.nrrd"), d.join("hard.nrrd")).unwrap();
    std::fs::create_dir(d.join("sub")).unwrap();
    std::os::unix::fs::symlink(".", d.join("here")).unwrap();
    let before = tree_hash(d);
    let abs = d.join("scan.nrrd").display().to_string();
    for out in
        ["scan.nrrd", "./scan.nrrd", abs.as_str(), "sub/../scan.nrrd", "link.nrrd", "hard.nrrd", "here/scan.nrrd"]
    {
        let o = prep(d, &["scan.nrrd", "-o", out, "-q"]);
        assert_refused(&o, out, "scan.nrrd", &before, d);
    }
    // The input given through a symlink, the output its real name.
    let o = prep(d, &["link.nrrd", "-o", "scan.nrrd", "-q"]);
    assert_refused(&o, "scan.nrrd", "link.nrrd", &before, d);
    // The directory the input lives in: an output must be a file name (exit 3, as before).
    let o = prep(d, &["scan.nrrd", "-o", ".", "-q"]);
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is a directory"));
    assert_eq!(tree_hash(d), before);
    // Control: an output beside the input is written, and the input stays as it was.
    let o = prep(d, &["scan.nrrd", "-o", "scan.fvs", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(d.join("scan.fvs").is_file());
    assert_eq!(std::fs::read(d.join("scan.nrrd")).unwrap(), nrrd_bytes());
}

#[test]
fn fv_prep_refuses_detached_data_files() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // NRRD: .nhdr + data file.
    std::fs::write(
        d.join("vol.nhdr"),
        "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 6 5 4\nendian: little\nencoding: raw\ndata file: vol.data\n\n",
    )
    .unwrap();
    std::fs::write(d.join("vol.data"), ramp_u16()).unwrap();
    std::os::unix::fs::symlink("vol.data", d.join("data-link.bin")).unwrap();
    // MetaImage: .mhd + data file.
    std::fs::write(
        d.join("img.mhd"),
        "ObjectType = Image\nNDims = 3\nDimSize = 6 5 4\nElementType = MET_USHORT\nElementDataFile = img.raw\n",
    )
    .unwrap();
    std::fs::write(d.join("img.raw"), ramp_u16()).unwrap();
    // NIfTI-1 pair: .hdr + .img.
    let mut h = vec![0u8; 348];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, v) in [3i16, 6, 5, 4, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    h[70..72].copy_from_slice(&512i16.to_le_bytes()); // uint16
    h[72..74].copy_from_slice(&16i16.to_le_bytes());
    for i in 0..4 {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&1f32.to_le_bytes());
    }
    h[344..348].copy_from_slice(b"ni1\0");
    std::fs::write(d.join("pair.hdr"), &h).unwrap();
    std::fs::write(d.join("pair.img"), ramp_u16()).unwrap();
    // Headerless raw.
    std::fs::write(d.join("ct.raw"), ramp_u16()).unwrap();
    let before = tree_hash(d);
    let raw = ["--raw-dims", "6,5,4", "--raw-dtype", "u16"];
    let abs_img = d.join("pair.img").display().to_string();
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (vec!["vol.nhdr", "-o", "vol.data"], "vol.data", "vol.data"),
        (vec!["vol.nhdr", "-o", "./vol.data"], "./vol.data", "vol.data"),
        (vec!["vol.nhdr", "-o", "data-link.bin"], "data-link.bin", "vol.data"),
        (vec!["vol.nhdr", "-o", "vol.nhdr"], "vol.nhdr", "vol.nhdr"),
        (vec!["img.mhd", "-o", "img.raw"], "img.raw", "img.raw"),
        (vec!["img.mhd", "-o", "img.mhd"], "img.mhd", "img.mhd"),
        (vec!["pair.hdr", "-o", "pair.img"], "pair.img", "pair.img"),
        (vec!["pair.hdr", "-o", &abs_img], &abs_img, "pair.img"),
        (vec!["pair.hdr", "-o", "pair.hdr"], "pair.hdr", "pair.hdr"),
        ([&["ct.raw", "-o", "ct.raw"][..], &raw[..]].concat(), "ct.raw", "ct.raw"),
        ([&["ct.raw", "-o", "./ct.raw"][..], &raw[..]].concat(), "./ct.raw", "ct.raw"),
    ];
    for (args, out, input) in cases {
        let o = prep(d, &[&args[..], &["-q"]].concat());
        assert_refused(&o, out, input, &before, d);
    }
    // Controls: every one of these inputs can be prepared beside itself.
    for (i, inp) in ["vol.nhdr", "img.mhd", "pair.hdr"].iter().enumerate() {
        let out = format!("ok{i}.fvs");
        let o = prep(d, &[inp, "-o", &out, "-q"]);
        assert!(o.status.success(), "{inp}: {}", String::from_utf8_lossy(&o.stderr));
    }
    assert_eq!(std::fs::read(d.join("vol.data")).unwrap(), ramp_u16());
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let t = dst.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}

#[test]
fn fv_prep_refuses_dicom_members_and_anything_inside_the_series() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    copy_dir(&data_dir().join("ct-head/dicom"), &d.join("series"));
    let mut names: Vec<String> = std::fs::read_dir(d.join("series"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let member = format!("series/{}", names[17]);
    std::fs::hard_link(d.join(&member), d.join("slice-copy.dcm")).unwrap();
    std::fs::create_dir(d.join("scratch")).unwrap();
    let before = tree_hash(d);
    for out in [member.as_str(), "series/new.fvs", "series", "./series/", "slice-copy.dcm"] {
        let o = prep(d, &["series", "-o", out, "-q"]);
        let input = if out == "slice-copy.dcm" { names[17].as_str() } else { "series" };
        assert_refused(&o, out, input, &before, d);
    }
    // A single DICOM file as the input: its hard link is refused too.
    let o = prep(d, &[&member, "-o", "slice-copy.dcm", "-q"]);
    assert_refused(&o, "slice-copy.dcm", &names[17], &before, d);
    // The scratch file may not be created inside the input either.
    let o = prep(d, &["series", "-o", "ct.fvs", "--scratch", "series", "-q"]);
    assert_refused(&o, "series", "series", &before, d);
    let o = prep(d, &["series", "-o", "ct.fvs", "--scratch", "scratch", "-q", "--mem", "64M"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn write_tiff_u16(path: &Path, pages: &[Vec<u16>]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
    for p in pages {
        enc.write_image::<tiff::encoder::colortype::Gray16>(6, 5, p).unwrap();
    }
}

#[test]
fn fv_prep_refuses_tiff_slices_and_stacks() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    std::fs::create_dir(d.join("slices")).unwrap();
    let page = |z: u16| (0..30u16).map(|i| i + 100 * z).collect::<Vec<u16>>();
    for z in 0..4 {
        write_tiff_u16(&d.join(format!("slices/s{z}.tif")), &[page(z)]);
    }
    write_tiff_u16(&d.join("stack.tif"), &(0..4).map(page).collect::<Vec<_>>());
    std::fs::hard_link(d.join("stack.tif"), d.join("stack-link.tif")).unwrap();
    std::os::unix::fs::symlink("slices", d.join("slices-link")).unwrap();
    let before = tree_hash(d);
    let cases = [
        ("slices", "slices/s2.tif", "slices"),
        ("slices", "slices/s9.tif", "slices"),
        ("slices", "slices-link/s0.tif", "slices"),
        ("slices-link", "slices/new.fvs", "slices-link"),
        ("stack.tif", "stack-link.tif", "stack.tif"),
        ("stack-link.tif", "./stack.tif", "stack-link.tif"),
    ];
    for (input, out, named) in cases {
        let o = prep(d, &[input, "-o", out, "-q"]);
        assert_refused(&o, out, named, &before, d);
    }
    let o = prep(d, &["slices", "-o", "slices.fvs", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn fv_prep_refuses_zarr_chunks_and_anything_inside_the_store() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    copy_dir(&data_dir().join("ct-head/ct-head.ome.zarr"), &d.join("ct.ome.zarr"));
    std::fs::create_dir(d.join("scratch")).unwrap();
    let before = tree_hash(d);
    let abs_chunk = d.join("ct.ome.zarr/0/0/0/0").display().to_string();
    for out in [
        "ct.ome.zarr/0/0/0/0",
        abs_chunk.as_str(),
        "ct.ome.zarr/0/.zarray",
        "ct.ome.zarr/.zattrs",
        "ct.ome.zarr/new.fvs",
        "ct.ome.zarr/0/9/new.fvs",
        "ct.ome.zarr",
    ] {
        let o = prep(d, &["ct.ome.zarr", "-o", out, "-q"]);
        assert_refused(&o, out, "ct.ome.zarr", &before, d);
    }
    let o = prep(d, &["ct.ome.zarr", "-o", "ct.fvs", "--scratch", "ct.ome.zarr/0", "-q"]);
    assert_refused(&o, "ct.ome.zarr/0", "ct.ome.zarr", &before, d);
    let o = prep(d, &["ct.ome.zarr", "-o", "ct.fvs", "--scratch", "scratch", "-q", "--mem", "64M"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A small `.fvs` in `d` (prepared from a tiny NRRD by the real fv-prep).
fn small_fvs(d: &Path, name: &str) {
    std::fs::write(d.join("src.nrrd"), nrrd_bytes()).unwrap();
    let o = prep(d, &["src.nrrd", "-o", name, "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn fv_render_refuses_outputs_that_are_its_inputs() {
    let render = env!("CARGO_BIN_EXE_fv-render");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    small_fvs(d, "vol.fvs");
    // Names an image output may have, pointing at the inputs.
    std::os::unix::fs::symlink("vol.fvs", d.join("vol-link.png")).unwrap();
    std::fs::hard_link(d.join("vol.fvs"), d.join("spin_0001.png")).unwrap();
    std::fs::hard_link(d.join("vol.fvs"), d.join("sheet.png")).unwrap();
    std::fs::write(d.join("views.json"), r#"[{"name": "a"}, {"name": "b", "output": "views-link.png"}]"#).unwrap();
    std::fs::hard_link(d.join("views.json"), d.join("views-link.png")).unwrap();
    std::fs::write(
        d.join("tf.json"),
        r#"{"points": [{"value": 0, "rgba": [0, 0, 0, 0]}, {"value": 900, "rgba": [1, 1, 1, 1]}]}"#,
    )
    .unwrap();
    std::os::unix::fs::symlink("tf.json", d.join("tf-link.exr")).unwrap();
    let before = tree_hash(d);
    let abs = d.join("vol-link.png").display().to_string();
    let cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (vec!["vol.fvs", "-o", "vol-link.png"], "vol-link.png", "vol.fvs"),
        (vec!["vol.fvs", "-o", &abs], &abs, "vol.fvs"),
        (vec!["vol.fvs", "-o", "spin.png", "--turntable", "3"], "spin_0001.png", "vol.fvs"),
        (vec!["vol.fvs", "--turntable", "2", "--contact-sheet", "sheet.png"], "sheet.png", "vol.fvs"),
        (vec!["vol.fvs", "-o", "x.png", "--views", "views.json"], "views-link.png", "views.json"),
        (vec!["vol.fvs", "-o", "tf-link.exr", "--tf", "tf.json"], "tf-link.exr", "tf.json"),
    ];
    for (args, out, input) in cases {
        let o = run(render, d, &[&args[..], &["-q"]].concat());
        assert_refused(&o, out, input, &before, d);
    }
    let o = run(render, d, &["vol.fvs", "-o", "ok.png", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn fv_bench_refuses_the_directory_of_the_binaries_it_runs() {
    let bench = env!("CARGO_BIN_EXE_fv-bench");
    let bin_dir = Path::new(bench).parent().unwrap();
    let stamp = |p: &Path| std::fs::metadata(p).ok().map(|m| m.len());
    let before = stamp(&bin_dir.join("results.json"));
    let o = run(bench, bin_dir, &["--suite", "quick", "--tiny", "--only", "1", "-o", "."]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("refusing to overwrite an input") && err.contains("binary it runs"), "{err}");
    assert_eq!(stamp(&bin_dir.join("results.json")), before, "fv-bench wrote into its binaries' directory");
    // --summarize: the summary must not be the results it reads.
    let tmp = tempfile::tempdir().unwrap();
    let mut f = std::fs::File::create(tmp.path().join("results.json")).unwrap();
    f.write_all(b"{}").unwrap();
    std::os::unix::fs::symlink("results.json", tmp.path().join("summary.md")).unwrap();
    let before = tree_hash(tmp.path());
    let o = run(bench, tmp.path(), &["--summarize", "-o", "."]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("refusing to overwrite an input") && err.contains("results.json"), "{err}");
    assert_eq!(tree_hash(tmp.path()), before);
}
