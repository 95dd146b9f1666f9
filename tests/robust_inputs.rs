//! Robustness of the binaries against bad inputs and bad output paths (issue 6): a directory, a FIFO,
//! an empty file, NaN/Inf voxels, absurd NRRD sizes, outputs whose parent is a regular file or lies
//! in /proc, a too-small --mem, `--help` with examples for every binary. Each failure must be one
//! line on stderr naming the file, with the documented exit code (2 usage, 3 bad input, 4 I/O,
//! 5 budget), and must leave nothing behind.

use std::path::Path;
use std::process::{Command, Stdio};

const PREP: &str = env!("CARGO_BIN_EXE_fv-prep");
const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");
const SYNTH: &str = env!("CARGO_BIN_EXE_fv-synth");

/// Runs a binary with stdin closed; returns (exit code, stderr).
fn run(bin: &str, args: &[&str]) -> (i32, String) {
    let o = Command::new(bin).args(args).stdin(Stdio::null()).output().expect("spawn");
    (o.status.code().unwrap_or(-1), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// One line, prefixed with the binary's name, mentioning `needle`.
fn assert_one_line(err: &str, prog: &str, needle: &str) {
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "expected a one-line error, got {err:?}");
    assert!(lines[0].starts_with(&format!("{prog}: ")), "{err:?}");
    assert!(lines[0].contains(needle), "{err:?} should mention {needle:?}");
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

fn synth16(dir: &Path) -> String {
    let p = dir.join("b.nrrd");
    let (c, e) = run(SYNTH, &["bandlimited", "--dims", "16", "-q", "-o", p.to_str().unwrap()]);
    assert_eq!(c, 0, "{e}");
    p.to_str().unwrap().to_string()
}

#[test]
fn help_with_examples_for_every_binary() {
    for bin in [PREP, RENDER, SYNTH] {
        let o = Command::new(bin).arg("--help").output().unwrap();
        assert!(o.status.success(), "{bin} --help");
        let s = String::from_utf8_lossy(&o.stdout);
        assert!(s.contains("Examples:"), "{bin} --help has no examples:\n{s}");
        let name = Path::new(bin).file_name().unwrap().to_str().unwrap();
        assert!(s.lines().filter(|l| l.trim_start().starts_with(name)).count() >= 2, "{bin}: examples call {name}");
    }
}

#[test]
fn unknown_flags_are_usage_errors() {
    for bin in [PREP, RENDER, SYNTH] {
        let (c, e) = run(bin, &["--no-such-flag"]);
        assert_eq!(c, 2, "{bin}: {e}");
    }
}

#[test]
fn fifo_input_is_refused_without_blocking() {
    // Regression: the format sniffers (and Fvs::open) used a blocking open(2), which waits forever
    // for a writer on a FIFO and cannot even be interrupted (the signal handler only sets a flag).
    let d = tempfile::tempdir().unwrap();
    let fifo = d.path().join("pipe.nrrd");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let f = fifo.to_str().unwrap();
    let out = d.path().join("o.fvs");
    let (code, err) = run(PREP, &[f, "-o", out.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert_one_line(&err, "fv-prep", "FIFO");
    let (code, err) = run(PREP, &[f, "--raw-dims", "4,4,4", "--raw-dtype", "u8", "-o", out.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert_one_line(&err, "fv-prep", "FIFO");
    let png = d.path().join("o.png");
    let (code, err) = run(RENDER, &[f, "-o", png.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert_one_line(&err, "fv-render", "not a regular file");
    assert_eq!(entries(d.path()), vec!["pipe.nrrd"]);
}

#[test]
fn directory_and_empty_inputs() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("adir");
    std::fs::create_dir(&dir).unwrap();
    let empty = d.path().join("empty.nrrd");
    std::fs::write(&empty, b"").unwrap();
    let out = d.path().join("o.fvs");
    let png = d.path().join("o.png");
    let (c, e) = run(PREP, &[dir.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-prep", "adir");
    let (c, e) = run(PREP, &[empty.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-prep", "empty.nrrd");
    // Regression: fv-render reported a directory as "No such device (os error 19)" (from mmap).
    let (c, e) = run(RENDER, &[dir.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-render", "is a directory");
    let (c, e) = run(RENDER, &[empty.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-render", "shorter than the 512-byte");
    let (c, e) = run(RENDER, &[d.path().join("missing.fvs").to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert_eq!(c, 4, "{e}");
    assert_one_line(&e, "fv-render", "missing.fvs");
    assert_eq!(entries(d.path()), vec!["adir", "empty.nrrd"]);
}

fn nrrd_f32(path: &Path, dims: [usize; 3], values: &[f32]) {
    let mut b = format!(
        "NRRD0004\ntype: float\ndimension: 3\nsizes: {} {} {}\nendian: little\nencoding: raw\n\n",
        dims[0], dims[1], dims[2]
    )
    .into_bytes();
    for v in values {
        b.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, b).unwrap();
}

#[test]
fn nan_and_inf_voxels() {
    let d = tempfile::tempdir().unwrap();
    for (name, bad) in [("nan", f32::NAN), ("inf", f32::INFINITY), ("ninf", f32::NEG_INFINITY)] {
        let mut v = vec![1.0f32; 8 * 8 * 8];
        v[3 + 8 * (5 + 8 * 6)] = bad;
        let input = d.path().join(format!("{name}.nrrd"));
        nrrd_f32(&input, [8, 8, 8], &v);
        let out = d.path().join(format!("{name}.fvs"));
        let (c, e) = run(PREP, &[input.to_str().unwrap(), "-o", out.to_str().unwrap(), "-q"]);
        assert_eq!(c, 3, "{e}");
        assert_one_line(&e, "fv-prep", "(x, y, z) = (3, 5, 6)");
        assert!(e.contains("--nonfinite zero"), "the message names the fix: {e}");
        assert!(!out.exists());
        let (c, e) = run(PREP, &[input.to_str().unwrap(), "-o", out.to_str().unwrap(), "-q", "--nonfinite", "zero"]);
        assert_eq!(c, 0, "{e}");
        assert!(e.contains("replaced 1 non-finite"), "{e}");
        let f = fv::store::Fvs::open(&out).unwrap();
        assert_eq!(f.header().nonfinite_replaced, 1);
        assert_eq!((f.header().value_min, f.header().value_max), (0.0, 1.0));
    }
    let names = entries(d.path());
    assert!(names.iter().all(|n| !n.starts_with('.')), "temporary files left: {names:?}");
}

#[test]
fn absurd_nrrd_sizes_fail_before_allocating() {
    let d = tempfile::tempdir().unwrap();
    let cases: &[(&str, &str)] = &[
        ("sizes: 4294967296 4294967296 4294967296", "huge"),
        ("sizes: 18446744073709551615 2 2", "overflow"),
        ("sizes: 0 4 4", "zero"),
        ("sizes: -3 4 4", "negative"),
        ("sizes: 100000 100000 100000", "larger than file"),
    ];
    for (i, (sizes, what)) in cases.iter().enumerate() {
        let p = d.path().join(format!("a{i}.nrrd"));
        let head = format!("NRRD0004\ntype: uint8\ndimension: 3\n{sizes}\nencoding: raw\n\n");
        let mut b = head.into_bytes();
        b.extend_from_slice(&[7u8; 64]);
        std::fs::write(&p, b).unwrap();
        let out = d.path().join("o.fvs");
        let (c, e) = run(PREP, &[p.to_str().unwrap(), "-o", out.to_str().unwrap(), "--mem", "64M"]);
        assert_eq!(c, 3, "{what}: {e}");
        assert_one_line(&e, "fv-prep", &format!("a{i}.nrrd"));
        assert!(!out.exists());
    }
    // Raw input whose --raw-dims do not fit the file.
    let p = d.path().join("r.raw");
    std::fs::write(&p, [0u8; 100]).unwrap();
    let (c, e) = run(PREP, &[p.to_str().unwrap(), "--raw-dims", "100,100,100", "--raw-dtype", "u16", "-o", "x.fvs"]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-prep", "r.raw");
    let (c, e) = run(
        PREP,
        &[p.to_str().unwrap(), "--raw-dims", "99999999999,99999999999,9999999", "--raw-dtype", "f64", "-o", "x.fvs"],
    );
    assert!(c == 3 || c == 2, "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
}

#[test]
fn unwritable_outputs() {
    // Tests run as root, so permission bits do not stop a write: use a parent that is a regular
    // file (ENOTDIR) and a directory of /proc (no regular files can be created there).
    let d = tempfile::tempdir().unwrap();
    let input = synth16(d.path());
    let fvs = d.path().join("b.fvs");
    assert_eq!(run(PREP, &[&input, "-o", fvs.to_str().unwrap(), "-q"]).0, 0);
    let file_parent = d.path().join("b.nrrd").join("out.fvs");
    let (c, e) = run(PREP, &[&input, "-o", file_parent.to_str().unwrap(), "-q"]);
    assert_eq!(c, 4, "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    let (c, e) = run(PREP, &[&input, "-o", "/proc/self/out.fvs", "-q"]);
    assert_eq!(c, 4, "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    let (c, e) = run(PREP, &[&input, "-o", d.path().to_str().unwrap(), "-q"]);
    assert_eq!(c, 3, "{e}");
    assert_one_line(&e, "fv-prep", "directory");
    for out in [d.path().join("b.nrrd").join("x.png").to_str().unwrap(), "/proc/self/x.png"] {
        let (c, e) = run(RENDER, &[fvs.to_str().unwrap(), "-o", out, "-q"]);
        assert_eq!(c, 4, "{out}: {e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    let (c, e) = run(SYNTH, &["bandlimited", "--dims", "8", "-q", "-o", file_parent.to_str().unwrap()]);
    assert_eq!(c, 4, "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert_eq!(entries(d.path()), vec!["b.fvs", "b.nrrd"]);
}

#[test]
fn too_small_budget_fails_early_with_the_minimum() {
    let d = tempfile::tempdir().unwrap();
    let input = synth16(d.path());
    let fvs = d.path().join("b.fvs");
    let (c, e) = run(PREP, &[&input, "-o", fvs.to_str().unwrap(), "--mem", "100K"]);
    assert_eq!(c, 5, "{e}");
    assert_one_line(&e, "fv-prep", "is too small");
    // The message names a budget that works: parse "use --mem X" and run with it.
    let need = e.split("use --mem ").nth(1).and_then(|s| s.split_whitespace().next()).expect("names the minimum");
    let (c, e2) = run(PREP, &[&input, "-o", fvs.to_str().unwrap(), "--mem", need, "-q"]);
    assert_eq!(c, 0, "--mem {need} from {e:?} should suffice: {e2}");
    let png = d.path().join("b.png");
    let (c, e) = run(RENDER, &[fvs.to_str().unwrap(), "-o", png.to_str().unwrap(), "--mem", "100K", "-q"]);
    assert_eq!(c, 5, "{e}");
    assert_one_line(&e, "fv-render", "is too small");
    assert!(!png.exists());
    let need = e.split("use --mem ").nth(1).and_then(|s| s.split_whitespace().next()).expect("names the minimum");
    let (c, e2) = run(RENDER, &[fvs.to_str().unwrap(), "-o", png.to_str().unwrap(), "--mem", need, "-q"]);
    assert_eq!(c, 0, "--mem {need} from {e:?} should suffice: {e2}");
}
