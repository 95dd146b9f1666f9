//! Sizes computed from user numbers (issue 13 item 8): a huge `--zoom` or a far `--center` without
//! `--size`, and an absurd `--threads` (fv-prep's plan already refused one), are usage errors (exit 2, one line, no output) — never a
//! wrapped-round 1-pixel image, a panic, or a machine stalled by a million threads.

use std::process::{Command, Stdio};

const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");

/// Runs fv-render; (exit code, stderr).
fn render(args: &[&str]) -> (i32, String) {
    let o = Command::new(RENDER).args(args).stdin(Stdio::null()).output().unwrap();
    (o.status.code().unwrap_or(-1), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn huge_zoom_or_far_centre_without_size_is_a_usage_error() {
    let d = tempfile::tempdir().unwrap();
    let png = d.path().join("z.png");
    let out = png.to_str().unwrap();
    for extra in [
        &["--zoom", "1e25", "--zoom-in", "warp", "--warp", "4ef"][..],
        &["--zoom", "1e300", "--zoom-in", "warp", "--warp", "4ef"],
        &["--zoom", "2000", "--zoom-in", "warp", "--warp", "4ef"],
        &["--zoom", "1e25"],
        &["--zoom", "2000"],
        &["--center", "1e300,0,0"],
        &["--center", "0,0,-1e200", "--zoom-in", "warp", "--warp", "4ef"],
    ] {
        let mut args = vec!["--analytic", "marschner-lobb", "-o", out, "-q"];
        args.extend(extra);
        let (c, e) = render(&args);
        assert_eq!(c, 2, "{extra:?}: {e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(e.contains("--size"), "the message names the fix: {e}");
        assert!(!png.exists(), "{extra:?}: no image is written");
    }
    // With --size a huge zoom is a (tiny) window: fine.
    let (c, e) = render(&[
        "--analytic",
        "marschner-lobb",
        "-o",
        out,
        "-q",
        "--zoom",
        "1e6",
        "--zoom-in",
        "warp",
        "--warp",
        "4ef",
        "--size",
        "8x8",
    ]);
    assert_eq!(c, 0, "{e}");
    let dec = png::Decoder::new(std::fs::File::open(&png).unwrap()).read_info().unwrap();
    assert_eq!((dec.info().width, dec.info().height), (8, 8));
}

#[test]
fn absurd_thread_counts_are_refused_before_any_thread_starts() {
    let d = tempfile::tempdir().unwrap();
    let png = d.path().join("t.png");
    let (c, e) = render(&["--analytic", "marschner-lobb", "-o", png.to_str().unwrap(), "--threads", "1000000"]);
    assert_eq!(c, 2, "{e}");
    assert!(e.starts_with("fv-render: --threads 1000000") && e.lines().count() == 1, "{e}");
    assert!(!png.exists());
}
