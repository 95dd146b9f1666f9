//! Features the README lists, tested on output values through the binaries (issue 13 item 7):
//! `--png16`, `--aov` (normal, depth), `--slice-eval`, `--zoom-in warp`, `--resample` with the
//! spatial kernels, fv-prep `--compress`, and fv-demo.
//!
//! The references: a band-limited volume from fv-synth, prepped without a border, is exactly its
//! periodic signal, and `--analytic bandlimited:…` renders that function exactly on the same plan
//! (the same slice positions, the same warp), so a file render must equal the analytic one to
//! float32 rounding whatever the slice evaluation or zoom placement; a spatial kernel must not.

use std::path::{Path, PathBuf};
use std::process::Command;

const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");
const PREP: &str = env!("CARGO_BIN_EXE_fv-prep");
const SYNTH: &str = env!("CARGO_BIN_EXE_fv-synth");

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn run(bin: &str, args: &[&str]) -> String {
    let o = Command::new(bin).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{bin} {}: exit {:?}: {}",
        args.join(" "),
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into()
}

fn fails(bin: &str, args: &[&str]) -> (i32, String) {
    let o = Command::new(bin).args(args).output().unwrap();
    (o.status.code().unwrap_or(-1), String::from_utf8_lossy(&o.stderr).into())
}

const DIMS: &str = "12,10,9";
const SEED: &str = "3";

/// The band-limited volume (smooth sizes) as NRRD and prepped with `--border 0` (extra prep args).
fn bandlimited(dir: &Path, prep: &[&str]) -> PathBuf {
    let nrrd = dir.join("bl.nrrd");
    if !nrrd.exists() {
        run(SYNTH, &["bandlimited", "--dims", DIMS, "--seed", SEED, "-q", "-o", s(&nrrd)]);
    }
    let fvs = dir.join(format!("bl{}.fvs", prep.join("").replace('-', "")));
    let mut a = vec![s(&nrrd), "-o", s(&fvs), "--border", "0", "-q"];
    a.extend(prep);
    run(PREP, &a);
    fvs
}

fn analytic() -> String {
    format!("bandlimited:{DIMS}:{SEED}")
}

fn exr(path: &Path) -> fv::render::film::Planes {
    fv::render::film::read_exr(path).unwrap()
}

/// Renders `source` (a .fvs, or `--analytic` with border 0) with `args` into `out`.
fn render(source: Option<&Path>, out: &Path, args: &[&str]) {
    let a = analytic();
    let mut v: Vec<&str> = match source {
        Some(p) => vec![s(p)],
        None => vec!["--analytic", &a, "--analytic-border", "0"],
    };
    v.extend(["-o", s(out), "-q"]);
    v.extend(args);
    run(RENDER, &v);
}

fn max_diff(a: &fv::render::film::Planes, b: &fv::render::film::Planes, channels: &[&str]) -> f32 {
    channels
        .iter()
        .map(|n| {
            let (x, y) = (a.channel(n).unwrap(), b.channel(n).unwrap());
            x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
        })
        .fold(0.0, f32::max)
}

fn mean_diff(a: &fv::render::film::Planes, b: &fv::render::film::Planes) -> f64 {
    let n = (a.w * a.h * 4) as f64;
    RGBA.iter()
        .map(|c| {
            let (x, y) = (a.channel(c).unwrap(), b.channel(c).unwrap());
            x.iter().zip(y).map(|(p, q)| (p - q).abs() as f64).sum::<f64>()
        })
        .sum::<f64>()
        / n
}

const RGBA: [&str; 4] = ["R", "G", "B", "A"];

fn plan_json(source: &Path, args: &[&str]) -> serde_json::Value {
    let mut v = vec![s(source), "--print-plan", "--json"];
    v.extend(args);
    serde_json::from_str(&run(RENDER, &v)).unwrap()
}

fn covered(img: &fv::render::film::Planes) -> usize {
    img.channel("A").unwrap().iter().filter(|&&a| a > 0.01).count()
}

#[test]
fn png16_is_the_exr_composited_and_encoded_at_16_bits() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let view = ["--zoom", "3", "--view-dir", "1,0.4,0.3", "--background", "0.2,0.1,0.05", "--step", "0.5"];
    let (e, p16, p8) = (d.join("v.exr"), d.join("v16.png"), d.join("v8.png"));
    render(None, &e, &view);
    render(None, &p16, &[&view[..], &["--png16"]].concat());
    render(None, &p8, &view);
    let img = exr(&e);
    let read = |p: &Path| {
        let mut rd = png::Decoder::new(std::fs::File::open(p).unwrap()).read_info().unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        assert_eq!((info.width as usize, info.height as usize), (img.w, img.h));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        (info.bit_depth, buf)
    };
    let (d16, b16) = read(&p16);
    let (d8, b8) = read(&p8);
    assert_eq!((d16, d8), (png::BitDepth::Sixteen, png::BitDepth::Eight));
    let bg = [0.2f32, 0.1, 0.05];
    let a = img.channel("A").unwrap();
    let mut fine = 0;
    for i in 0..img.w * img.h {
        for (c, n) in ["R", "G", "B"].iter().enumerate() {
            // docs: C + (1 − A)·bg, the exact sRGB curve, rounded to nearest
            let lin = img.channel(n).unwrap()[i] as f64 + (1.0 - a[i].clamp(0.0, 1.0) as f64) * bg[c] as f64;
            let e = fv::render::film::srgb_encode(lin);
            let v16 = u16::from_be_bytes([b16[6 * i + 2 * c], b16[6 * i + 2 * c + 1]]);
            assert_eq!(v16, (e * 65535.0).round() as u16, "pixel {i} channel {n}");
            assert_eq!(b8[3 * i + c], (e * 255.0).round() as u8, "pixel {i} channel {n}");
            fine += (v16 % 257 != 0) as usize;
        }
    }
    assert!(fine > img.w * img.h, "the 16-bit file carries levels between the 8-bit ones ({fine})");
    assert!(covered(&img) > 10);
}

#[test]
fn aov_normal_is_unit_and_depth_is_the_distance_from_the_image_plane() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = bandlimited(d, &[]);
    let dir = [0.6f64, 0.7, -0.4];
    let n = (dir.iter().map(|v| v * v).sum::<f64>()).sqrt();
    let delta = 1.5;
    // The look-at point moved by delta along the view: the same ray lines and slices, so the same
    // hits, each delta closer to the image plane.
    let c0 = [6.0, 5.0, 4.0];
    let c1: Vec<String> = (0..3).map(|i| format!("{}", c0[i] + delta * dir[i] / n)).collect();
    let (a, b) = (d.join("a.exr"), d.join("b.exr"));
    let view =
        ["--zoom", "2", "--size", "40x36", "--view-dir", "0.6,0.7,-0.4", "--iso", "0.5", "--aov", "normal,depth"];
    render(Some(&fvs), &a, &[&view[..], &["--center", "6,5,4"]].concat());
    render(Some(&fvs), &b, &[&view[..], &["--center", &c1.join(",")]].concat());
    let (ia, ib) = (exr(&a), exr(&b));
    for name in ["N.X", "N.Y", "N.Z", "Z"] {
        assert!(ia.channel(name).is_some(), "--aov normal,depth writes {name}");
    }
    let hits = covered(&ia);
    assert!(hits > 100 && hits < ia.w * ia.h - 100, "a partly covered iso view ({hits} hits)");
    let alpha = ia.channel("A").unwrap();
    let (za, zb) = (ia.channel("Z").unwrap(), ib.channel("Z").unwrap());
    for i in 0..ia.w * ia.h {
        if alpha[i] < 1.0 {
            continue;
        }
        let nv = ["N.X", "N.Y", "N.Z"].map(|c| ia.channel(c).unwrap()[i] as f64);
        let len = nv.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((len - 1.0).abs() < 1e-4, "pixel {i}: |N| = {len}");
        assert!((za[i] as f64 - zb[i] as f64 - delta).abs() < 1e-3, "pixel {i}: Z {} then {}", za[i], zb[i]);
    }
    // the hit is the exact function's: the same depths and normals as --analytic
    let c = d.join("c.exr");
    render(None, &c, &[&view[..], &["--center", "6,5,4"]].concat());
    let ic = exr(&c);
    assert!(max_diff(&ia, &ic, &["A", "Z"]) < 1e-3, "{}", max_diff(&ia, &ic, &["A", "Z"]));
}

#[test]
fn slice_eval_and_zoom_in_warp_evaluate_the_stored_function() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = bandlimited(d, &[]);
    let view = ["--warp", "4ef", "--zoom", "2.3", "--size", "48x40", "--view-dir", "1,0.3,0.2", "--step", "0.5"];
    let mut images = Vec::new();
    for (what, extra, eval) in [
        ("zero-pad", &["--slice-eval", "zero-pad"][..], "ZeroPad"),
        ("chirp-z", &["--slice-eval", "chirp-z"][..], "ChirpZ"),
        ("zoom in the warp", &["--zoom-in", "warp"][..], "ZeroPad"),
    ] {
        let args = [&view[..], extra].concat();
        let plan = plan_json(&fvs, &args);
        assert_eq!(plan["slices"]["Zoomed"]["eval"], eval, "{what}: {plan}");
        let zeta = plan["slices"]["Zoomed"]["zeta"][0].as_f64().unwrap();
        if what == "zoom in the warp" {
            assert!(zeta <= 1.0, "{what}: slices at their own resolution, ζ = {zeta}");
        } else {
            assert!(zeta > 2.0, "{what}: the slices carry the zoom, ζ = {zeta}");
        }
        let (f, a) = (d.join(format!("{what}-f.exr")), d.join(format!("{what}-a.exr")));
        render(Some(&fvs), &f, &args);
        render(None, &a, &args);
        let (fi, ai) = (exr(&f), exr(&a));
        let err = max_diff(&fi, &ai, &RGBA);
        assert!(err < 1e-5, "{what}: the file render differs from the exact function by {err}");
        assert!(covered(&fi) > 100);
        images.push((what, fi));
    }
    // the three place their samples differently: different pictures of the same function
    for i in 0..3 {
        for j in i + 1..3 {
            let dd = max_diff(&images[i].1, &images[j].1, &RGBA);
            assert!(dd > 1e-5, "{} vs {}: {dd}", images[i].0, images[j].0);
        }
    }
    // chirp-z only magnifies: a minified view is refused, naming the option
    let (code, err) = fails(
        RENDER,
        &[s(&fvs), "-o", s(&d.join("x.png")), "--warp", "4ef", "--zoom", "0.5", "--slice-eval", "chirp-z"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("chirp-z") && err.lines().count() == 1, "{err}");
}

#[test]
fn spatial_resamplers_interpolate_the_stored_voxels() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = bandlimited(d, &[]);
    let view = ["--zoom", "2", "--size", "40x36", "--view-dir", "1,0.45,0.3", "--step", "0.5", "--tf", "grey"];
    let exact = d.join("exact.exr");
    render(None, &exact, &view);
    for warp in ["exact", "4ef"] {
        let mut errs = Vec::new();
        for k in ["fourier", "linear", "catmull-rom", "bspline", "cubic-4ef"] {
            let args = [&view[..], &["--resample", k, "--warp", warp]].concat();
            let plan = plan_json(&fvs, &args);
            assert_eq!(plan["resampler"], k);
            let out = d.join(format!("{k}-{warp}.exr"));
            render(Some(&fvs), &out, &args);
            let img = exr(&out);
            let reference = if warp == "exact" {
                exr(&exact)
            } else {
                let a = d.join(format!("exact-{warp}.exr"));
                render(None, &a, &[&view[..], &["--warp", warp]].concat());
                exr(&a)
            };
            // mean over pixels and RGBA: the largest errors sit where the kernels meet the box's
            // faces, which they clamp while the function is periodic
            let err = mean_diff(&img, &reference);
            errs.push((k, err, img));
        }
        let fourier = errs[0].1;
        assert!(fourier < 1e-6, "--warp {warp}: Fourier reproduces the band-limited function ({fourier})");
        eprintln!("--warp {warp}: mean errors {:?}", errs.iter().map(|e| (e.0, e.1)).collect::<Vec<_>>());
        for (k, err, _) in &errs[1..] {
            // a kernel of finite support cannot reproduce it, but it interpolates the same data
            assert!(
                *err > 1e-3 && *err < 0.05,
                "--warp {warp} --resample {k}: mean error {err} against the exact function"
            );
        }
        // the cubic interpolants are better than linear interpolation on this smooth function
        let get = |name: &str| errs.iter().find(|e| e.0 == name).unwrap().1;
        for cubic in ["catmull-rom", "cubic-4ef"] {
            assert!(
                get(cubic) < get("linear"),
                "--warp {warp}: {cubic} {} against linear {}",
                get(cubic),
                get("linear")
            );
        }
        for i in 1..errs.len() {
            for j in i + 1..errs.len() {
                assert!(
                    errs[i].2.ch != errs[j].2.ch,
                    "--warp {warp}: {} and {} give the same image",
                    errs[i].0,
                    errs[j].0
                );
            }
        }
    }
}

#[test]
fn compress_shrinks_the_file_and_changes_no_render() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let nrrd = d.join("p.nrrd");
    run(SYNTH, &["phantom", "--dims", "128", "-q", "-o", s(&nrrd)]);
    let (plain, packed) = (d.join("plain.fvs"), d.join("packed.fvs"));
    run(PREP, &[s(&nrrd), "-o", s(&plain), "-q"]);
    run(PREP, &[s(&nrrd), "-o", s(&packed), "-q", "--compress", "9"]);
    let (hp, hc) = (fv::store::Fvs::open(&plain).unwrap(), fv::store::Fvs::open(&packed).unwrap());
    assert_eq!((hp.header().compression, hc.header().compression), (0, 9));
    let (lp, lc) = (std::fs::metadata(&plain).unwrap().len(), std::fs::metadata(&packed).unwrap().len());
    // f32 spectra barely compress: README and BENCHMARKS state a file ratio of 1.063 on the 128³
    // phantom with the default prep (zstd is deterministic for a level and input; measured 1.0634
    // at levels 1, 3 and 9)
    let ratio = lp as f64 / lc as f64;
    eprintln!("--compress 9 on the 128³ phantom: {lp} → {lc} bytes, ratio {ratio:.4}");
    assert!((1.058..1.068).contains(&ratio), "--compress 9: {lc} bytes against {lp} uncompressed (ratio {ratio})");
    for (what, args) in [("dvr", &["--tf", "ct-bone"][..]), ("iso", &["--iso", "1500", "--aov", "normal,depth"][..])] {
        let (a, b) = (d.join(format!("{what}-plain.exr")), d.join(format!("{what}-packed.exr")));
        let view = ["--view-dir", "1,0.6,0.3", "--zoom", "1.5"];
        render(Some(&plain), &a, &[&view[..], args].concat());
        render(Some(&packed), &b, &[&view[..], args].concat());
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "{what}: compression changed the picture");
        assert!(covered(&exr(&a)) > 100, "{what}");
    }
}

/// fv-demo's DVR picture is fv-render's on the demo's .fvs with the demo's transfer function,
/// view and background (the equivalent command, so a reader can reproduce it); its iso picture
/// shows the surface.
#[test]
fn fv_demo_is_fv_render_on_its_phantom() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("demo");
    let o = Command::new(env!("CARGO_BIN_EXE_fv-demo")).arg(&d).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["phantom.fvs", "phantom-dvr.png", "phantom-iso.png"] {
        assert!(d.join(f).is_file(), "fv-demo wrote {f}");
    }
    let tf = tmp.path().join("demo-tf.json");
    std::fs::write(
        &tf,
        r#"{"points": [
            {"value": 0, "rgba": [0.0, 0.0, 0.0, 0.0]},
            {"value": 900, "rgba": [0.8, 0.5, 0.4, 0.0]},
            {"value": 1000, "rgba": [0.9, 0.55, 0.45, 0.004]},
            {"value": 1100, "rgba": [0.9, 0.6, 0.5, 0.01]},
            {"value": 1400, "rgba": [0.9, 0.8, 0.7, 0.0]},
            {"value": 1900, "rgba": [1.0, 0.97, 0.9, 0.05]},
            {"value": 2600, "rgba": [1.0, 1.0, 1.0, 0.5]}
        ], "step": 1.0}"#,
    )
    .unwrap();
    let out = tmp.path().join("dvr.png");
    run(
        RENDER,
        &[
            s(&d.join("phantom.fvs")),
            "-o",
            s(&out),
            "-q",
            "--tf",
            s(&tf),
            "--azimuth",
            "-60",
            "--elevation",
            "20",
            "--zoom",
            "2",
            "--step",
            "0.5",
            "--background",
            "0.02,0.02,0.03",
        ],
    );
    assert!(
        std::fs::read(&out).unwrap() == std::fs::read(d.join("phantom-dvr.png")).unwrap(),
        "fv-demo's DVR picture is not fv-render's with the same settings"
    );
    // the iso picture: the background at the corner, the surface (lit, so not one colour) inside
    let mut rd = png::Decoder::new(std::fs::File::open(d.join("phantom-iso.png")).unwrap()).read_info().unwrap();
    let mut buf = vec![0; rd.output_buffer_size()];
    let info = rd.next_frame(&mut buf).unwrap();
    let corner = &buf[..3];
    let w = info.width as usize;
    let h = info.height as usize;
    let mid = 3 * (w * (h / 2) + w / 2);
    assert_ne!(&buf[mid..mid + 3], corner, "the centre shows the surface");
    let distinct: std::collections::HashSet<&[u8]> = buf[..3 * w * h].chunks(3).collect();
    assert!(distinct.len() > 50, "a shaded surface has many colours ({})", distinct.len());
}

/// `--eye` at the point `--perspective` would put it (view.rs: E = C − D·d, D = (H·s/(2Z)) /
/// tan(FOV/2)) gives the same picture and depths.
#[test]
fn eye_is_the_perspective_camera_placed_by_hand() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = bandlimited(d, &[]);
    let (c, dir, zoom, h, fov) = ([6.0f64, 5.0, 4.0], [0.5f64, 1.0, 0.3], 2.0, 36.0, 30.0f64);
    let n = dir.iter().map(|v| v * v).sum::<f64>().sqrt();
    let dist = (h / (2.0 * zoom)) / (0.5 * fov.to_radians()).tan();
    let eye: Vec<String> = (0..3).map(|i| format!("{:.15}", c[i] - dist * dir[i] / n)).collect();
    let common = ["--zoom", "2", "--size", "40x36", "--center", "6,5,4", "--aov", "depth", "--step", "0.5"];
    let (a, b, o) = (d.join("fov.exr"), d.join("eye.exr"), d.join("ortho.exr"));
    render(Some(&fvs), &a, &[&common[..], &["--view-dir", "0.5,1,0.3", "--perspective", "30"]].concat());
    render(Some(&fvs), &b, &[&common[..], &["--eye", &eye.join(",")]].concat());
    render(Some(&fvs), &o, &[&common[..], &["--view-dir", "0.5,1,0.3"]].concat());
    let (ia, ib, io) = (exr(&a), exr(&b), exr(&o));
    assert!(covered(&ia) > 100);
    let same = max_diff(&ia, &ib, &["R", "G", "B", "A", "Z"]);
    assert!(same < 1e-4, "--eye against --perspective: {same}");
    let ortho = max_diff(&ia, &io, &RGBA);
    assert!(ortho > 1e-2, "perspective and orthographic differ ({ortho})");
}

/// `--raw-header-bytes` skips a header: fv-synth's NRRD read as headerless raw past its header
/// renders as the NRRD does; one voxel off does not.
#[test]
fn raw_header_bytes_skips_the_header() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let fvs = bandlimited(d, &[]);
    let nrrd = d.join("bl.nrrd");
    let data = 12 * 10 * 9 * 4;
    let header = std::fs::metadata(&nrrd).unwrap().len() - data;
    let raw_prep = |skip: u64, out: &Path| {
        let skip = skip.to_string();
        let a = [
            s(&nrrd),
            "-o",
            s(out),
            "-q",
            "--border",
            "0",
            "--raw-dims",
            DIMS,
            "--raw-dtype",
            "f32",
            "--raw-header-bytes",
            &skip,
        ];
        let o = Command::new(PREP).args(a).output().unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stderr).to_string())
    };
    let (raw, off) = (d.join("raw.fvs"), d.join("off.fvs"));
    let (code, err) = raw_prep(header, &raw);
    assert_eq!(code, Some(0), "{err}");
    let view = ["--zoom", "2", "--view-dir", "1,0.4,0.2", "--step", "0.5"];
    let (a, b) = (d.join("nrrd.exr"), d.join("raw.exr"));
    render(Some(&fvs), &a, &view);
    render(Some(&raw), &b, &view);
    assert_eq!(exr(&a).ch, exr(&b).ch, "the raw read past the header is the NRRD's volume");
    // four bytes short: every voxel shifted by one, so a different volume (or a refused file)
    let (code, _) = raw_prep(header - 4, &off);
    if code == Some(0) {
        let c = d.join("off.exr");
        render(Some(&off), &c, &view);
        assert_ne!(exr(&a).ch, exr(&c).ch, "--raw-header-bytes is not ignored");
    }
}
