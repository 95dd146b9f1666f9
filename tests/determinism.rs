//! Bit-identical output for any thread count (issue 13 item 1), through the binaries as a user runs
//! them: fv-prep's .fvs, and fv-render's EXR (every channel: RGBA, normal, depth) with `--threads`
//! 1, 2 and 3 for the exact image (DVR, iso, perspective), the 4EF warp (zero padding, chirp-z,
//! zoom in the warp), and every spatial resampler with both image stages. The volumes are small
//! synthetic ones from fv-synth: ρ_mlext (the chirp-z iso window) and the CT-like phantom
//! (the zoom-6 DVR window with `--tf ct-bone`).
//!
//! Each case also checks that its picture is not trivial (part covered, part not), so that a
//! render that skips everything, or covers everything at once, cannot pass for a deterministic
//! one: the thread dependence the issue found came from coverage that changes during the render.

use std::path::{Path, PathBuf};
use std::process::Command;

const THREADS: [&str; 3] = ["1", "2", "3"];

fn run(bin: &str, args: &[&str]) {
    let o = Command::new(bin).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{bin} {}: exit {:?}\n{}",
        args.join(" "),
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A volume from fv-synth, prepped with `--threads 1`, 2, 3 (and `--compress` when given):
/// the three files must be byte-identical. Returns the first.
fn synth_and_prep(dir: &Path, name: &str, synth: &[&str], prep: &[&str]) -> PathBuf {
    let nrrd = dir.join(format!("{name}.nrrd"));
    let mut a = synth.to_vec();
    a.extend(["-q", "-o", s(&nrrd)]);
    run(env!("CARGO_BIN_EXE_fv-synth"), &a);
    let mut files = Vec::new();
    for t in THREADS {
        let out = dir.join(format!("{name}-t{t}.fvs"));
        let mut a = vec![s(&nrrd), "-o", s(&out), "--threads", t, "-q"];
        a.extend(prep);
        run(env!("CARGO_BIN_EXE_fv-prep"), &a);
        files.push((t, std::fs::read(&out).unwrap()));
    }
    for (t, bytes) in &files[1..] {
        assert!(bytes == &files[0].1, "fv-prep {name} {prep:?}: the .fvs with --threads {t} differs from --threads 1");
    }
    dir.join(format!("{name}-t1.fvs"))
}

/// Renders `args` into EXR with every thread count; asserts identical bytes and a non-trivial
/// picture (coverage strictly between `min_cov` and 1 − `min_cov` of the pixels).
fn same_for_all_threads(fvs: &Path, dir: &Path, what: &str, args: &[&str], min_cov: f64) {
    let mut outs = Vec::new();
    for t in THREADS {
        let out = dir.join(format!("{what}-t{t}.exr"));
        let mut a = vec![s(fvs), "-o", s(&out), "--threads", t, "--aov", "normal,depth", "-q"];
        a.extend(args);
        run(env!("CARGO_BIN_EXE_fv-render"), &a);
        outs.push((t, out));
    }
    let first = std::fs::read(&outs[0].1).unwrap();
    let img = fv::render::film::read_exr(&outs[0].1).unwrap();
    let alpha = img.channel("A").unwrap();
    let covered = alpha.iter().filter(|&&a| a > 0.01).count() as f64 / alpha.len() as f64;
    eprintln!("{what}: {:.1} % covered", 100.0 * covered);
    assert!(
        covered > min_cov && covered < 1.0 - min_cov,
        "{what}: {:.1} % of the pixels covered; the case must be part covered to test anything",
        100.0 * covered
    );
    for n in ["N.X", "Z"] {
        assert!(img.channel(n).unwrap().iter().any(|&v| v != 0.0), "{what}: channel {n} is empty");
    }
    for (t, out) in &outs[1..] {
        let b = std::fs::read(out).unwrap();
        if b != first {
            let other = fv::render::film::read_exr(out).unwrap();
            let diff: Vec<String> = img
                .names
                .iter()
                .zip(img.ch.iter().zip(&other.ch))
                .map(|(n, (x, y))| {
                    format!("{n}: {} pixels", x.iter().zip(y).filter(|(a, b)| a.to_bits() != b.to_bits()).count())
                })
                .collect();
            panic!("{what} {args:?}: --threads {t} differs from --threads 1 ({})", diff.join(", "));
        }
    }
}

#[test]
fn marschner_lobb_ext_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = synth_and_prep(d, "mlext", &["marschner-lobb-ext"], &[]);
    // The case: a zoom-8 chirp-z window of the iso-surface (4EF warp), and the same
    // window with zero padding, the zoom in the warp, and the exact image.
    // World = index × 0.05; the iso-sheet ρ = 0.5 lies near z = 2.95, seen edge-on from the side.
    let window = [
        "--zoom",
        "8",
        "--size",
        "120x120",
        "--iso",
        "0.5",
        "--view-dir",
        "1,0.6,0.05",
        "--center",
        "1,1,2.9",
        "--step",
        "0.5",
    ];
    for (what, extra) in [
        ("iso-chirpz", &["--warp", "4ef", "--slice-eval", "chirp-z"][..]),
        ("iso-zeropad", &["--warp", "4ef", "--slice-eval", "zero-pad"][..]),
        ("iso-zoomwarp", &["--warp", "4ef", "--zoom-in", "warp"][..]),
        ("iso-exact", &["--warp", "exact"][..]),
    ] {
        let mut a = window.to_vec();
        a.extend(extra);
        same_for_all_threads(&fvs, d, what, &a, 0.02);
    }
    // The whole volume, DVR: exact (default), perspective, 4EF.
    let dvr = ["--zoom", "1.5", "--view-dir", "-0.4,1,0.5", "--step", "0.5", "--tf", "grey"];
    for (what, extra) in
        [("dvr-exact", &[][..]), ("dvr-perspective", &["--perspective", "30"][..]), ("dvr-4ef", &["--warp", "4ef"][..])]
    {
        let mut a = dvr.to_vec();
        a.extend(extra);
        same_for_all_threads(&fvs, d, what, &a, 0.02);
    }
}

#[test]
fn phantom_any_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // Compressed tiles are written by several threads too.
    let fvs = synth_and_prep(
        d,
        "phantom",
        &["phantom", "--dims", "48,44,40", "--dtype", "i16", "--seed", "2"],
        &["--compress", "3", "--window", "hamming"],
    );
    // The second case: a zoom-6 DVR window with ct-bone, 4EF (auto evaluation) and exact.
    // The window straddles the head's edge (centre of the volume 23.5,21.5,19.5).
    let window = [
        "--zoom",
        "6",
        "--size",
        "96x80",
        "--tf",
        "ct-bone",
        "--view-dir",
        "0.3,1,0.2",
        "--center",
        "42,21.5,19.5",
        "--step",
        "0.5",
    ];
    for (what, extra) in [("bone-4ef", &["--warp", "4ef"][..]), ("bone-exact", &[][..])] {
        let mut a = window.to_vec();
        a.extend(extra);
        same_for_all_threads(&fvs, d, what, &a, 0.02);
    }
    // Every spatial resampler, with the exact image and with the 4EF warp.
    let whole = ["--zoom", "1.5", "--view-dir", "1,0.5,-0.3", "--tf", "ct-bone", "--step", "0.5"];
    for k in ["linear", "catmull-rom", "bspline", "cubic-4ef"] {
        for warp in ["exact", "4ef"] {
            let mut a = whole.to_vec();
            a.extend(["--resample", k, "--warp", warp]);
            same_for_all_threads(&fvs, d, &format!("{k}-{warp}"), &a, 0.02);
        }
    }
}
