//! fv-render's batch modes and plan output, on small exact fields and a small prepped volume:
//! --turntable names and frame 0 = the single view, the contact sheet holds the frames' pixels,
//! --views applies each entry's options, --print-plan --json is parseable and its predicted
//! bytes read agree with the tile index, and usage errors are one line with exit code 2.

mod common;

use std::path::Path;
use std::process::Command;

fn fv_render(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_fv-render")).args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

fn ok(args: &[&str]) -> String {
    let (code, out, err) = fv_render(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    out
}

fn png_rgb(path: &Path) -> (usize, usize, Vec<u8>) {
    let dec = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut rd = dec.read_info().unwrap();
    let mut buf = vec![0; rd.output_buffer_size()];
    let info = rd.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (info.width as usize, info.height as usize, buf)
}

const FIELD: &str = "bandlimited:12,10,9:3";

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn turntable_and_contact_sheet() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("spin.png");
    let sheet = tmp.path().join("sheet.png");
    let common = ["--analytic", FIELD, "--zoom", "2", "--size", "30x20", "--step", "1", "-q"];
    let mut args = vec!["-o", s(&out), "--turntable", "3", "--contact-sheet", s(&sheet), "--view", "left"];
    args.extend(common);
    ok(&args);
    for i in 0..3 {
        assert!(tmp.path().join(format!("spin_000{i}.png")).is_file());
    }
    assert!(!tmp.path().join("spin_0003.png").exists() && !out.exists());
    // Frame 0 is the starting view itself.
    let single = tmp.path().join("single.png");
    let mut args = vec!["-o", s(&single), "--view", "left"];
    args.extend(common);
    ok(&args);
    let f0 = png_rgb(&tmp.path().join("spin_0000.png"));
    assert_eq!(f0, png_rgb(&single));
    // The frames turn: frame 1 differs from frame 0.
    assert!(png_rgb(&tmp.path().join("spin_0001.png")).2 != f0.2);
    // Sheet: 2×2 cells of 30×20 with a 2-pixel gap; cell k holds frame k's pixels exactly.
    let (w, h, px) = png_rgb(&sheet);
    assert_eq!((w, h), (2 * 32 + 2, 2 * 22 + 2));
    for (k, (cx, cy)) in [(0usize, 0usize), (1, 0), (0, 1)].into_iter().enumerate() {
        let (fw, fh, f) = png_rgb(&tmp.path().join(format!("spin_000{k}.png")));
        for y in 0..fh {
            let row0 = ((2 + cy * 22 + y) * w + 2 + cx * 32) * 3;
            assert_eq!(&px[row0..row0 + fw * 3], &f[y * fw * 3..(y + 1) * fw * 3], "frame {k} row {y}");
        }
    }
    // The empty fourth cell and the gaps are background (black).
    assert!(px[((2 + 22 + 5) * w + 2 + 32 + 5) * 3..][..3].iter().all(|&c| c == 0));
    assert!(px[..w * 3 * 2].iter().all(|&c| c == 0));
    // The sheet alone (no -o) works, and writes no frames.
    let tmp2 = tempfile::tempdir().unwrap();
    let sheet2 = tmp2.path().join("only.png");
    let mut args = vec!["--turntable", "3", "--contact-sheet", s(&sheet2), "--view", "left"];
    args.extend(common);
    ok(&args);
    assert_eq!(std::fs::read_dir(tmp2.path()).unwrap().count(), 1);
    assert_eq!(png_rgb(&sheet2), (w, h, px));
}

#[test]
fn views_file_options_apply() {
    let tmp = tempfile::tempdir().unwrap();
    let views = tmp.path().join("views.json");
    let exr = tmp.path().join("b.exr");
    std::fs::write(
        &views,
        format!(
            r#"{{"views": [
                {{"name": "a", "view": "superior", "size": "16x12", "zoom": 1}},
                {{"name": "b", "view_dir": [1, 0.5, 0.2], "iso": 0.5, "shading": false, "output": "{}"}},
                {{"name": "c", "azimuth": 30, "elevation": 10, "size": [20, 20], "tf": "ct-bone", "step": 2}}
            ]}}"#,
            s(&exr)
        ),
    )
    .unwrap();
    let out = tmp.path().join("v.png");
    ok(&["--analytic", FIELD, "--views", s(&views), "-o", s(&out), "-q", "--zoom", "2"]);
    assert_eq!(png_rgb(&tmp.path().join("v_a.png")).0, 16);
    let c = png_rgb(&tmp.path().join("v_c.png"));
    assert_eq!((c.0, c.1), (20, 20));
    assert!(exr.is_file() && !tmp.path().join("v_b.png").exists());
    // View "a" equals the single render with the same options.
    let single = tmp.path().join("s.png");
    ok(&["--analytic", FIELD, "-o", s(&single), "-q", "--view", "superior", "--size", "16x12", "--zoom", "1"]);
    assert_eq!(png_rgb(&single), png_rgb(&tmp.path().join("v_a.png")));
    // The plan of every view, as JSON: one entry per frame with its own size and step.
    let j: serde_json::Value = serde_json::from_str(&ok(&[
        "--analytic",
        FIELD,
        "--views",
        s(&views),
        "--print-plan",
        "--json",
        "--zoom",
        "2",
    ]))
    .unwrap();
    let a = j.as_array().unwrap();
    assert_eq!(a.len(), 3);
    assert_eq!(
        (a[0]["frame"].as_str(), a[0]["width"].as_u64(), a[0]["height"].as_u64()),
        (Some("a"), Some(16), Some(12))
    );
    assert_eq!(a[1]["iso"].as_f64(), Some(0.5));
    assert_eq!(a[1]["output"].as_str(), Some(s(&exr)));
    assert!((a[2]["step_ratio"].as_f64().unwrap() - 2.0).abs() < 0.5);
    // The superior preset looks down −z with anterior (−y) up.
    let cam = &a[0]["camera"];
    assert_eq!(cam["dir"], serde_json::json!([0.0, 0.0, -1.0]));
    assert_eq!(cam["up"], serde_json::json!([0.0, -1.0, 0.0]));
    assert!(a[0]["bytes_read"].is_null()); // an analytic field reads no file
}

#[test]
fn print_plan_predicts_bytes_read_from_the_tile_index() {
    let tmp = tempfile::tempdir().unwrap();
    let field = fv::render::analytic::by_name("bandlimited:20,18,17:5").unwrap();
    let mut vol = common::sample(field.as_ref());
    let fvs = tmp.path().join("v.fvs");
    // small tiles, so that the K = x reads can skip tile rows
    let opts = fv::prep::plan::PrepOptions { border: 1, tile: Some([4, 5, 4]), ..Default::default() };
    let pp = fv::prep::plan::PrepPlan::new(&vol.meta, &opts).unwrap();
    fv::prep::run(&mut vol, &pp, &fvs, true).unwrap();
    let f = fv::store::Fvs::open(&fvs).unwrap();
    let counts = f.header().tile_counts();
    let mut total = 0;
    for x in 0..counts[0] {
        for y in 0..counts[1] {
            for z in 0..counts[2] {
                total += f.tile_entry([x, y, z]).unwrap().len;
            }
        }
    }
    let plan = |dir: &str| -> serde_json::Value {
        serde_json::from_str(&ok(&[s(&fvs), "--print-plan", "--json", "--view-dir", dir, "--mem", "1G"])).unwrap()
    };
    // With a 1G budget the K stage reads the whole spectrum in one band: each tile once along
    // z or y; along x the Hermitian rebuild reads the tiles holding y < N_y/2 + 1 (direct) and
    // those holding y = 0 or y ≥ N_y − N_y/2 (mirrored).
    let h = f.header();
    let (ny, ty) = (h.dims[1], h.tile[1]);
    let tile_rows = |y0: usize, y1: usize| -> u64 {
        let mut sum = 0;
        for x in 0..counts[0] {
            for y in y0 / ty..=(y1 - 1) / ty {
                for z in 0..counts[2] {
                    sum += f.tile_entry([x, y, z]).unwrap().len;
                }
            }
        }
        sum
    };
    let hi = ny / 2 + 1;
    let along_x = tile_rows(0, hi) + tile_rows(ny - hi + 1, ny) + tile_rows(0, 1);
    assert!(counts[1] >= 4 && along_x < 2 * total, "K = x reads less than every tile twice");
    for (dir, k, want) in [("0,0.1,1", 2, total), ("0.1,1,0", 1, total), ("1,0.1,0.2", 0, along_x)] {
        let p = plan(dir);
        assert_eq!(p["k_axis"].as_u64(), Some(k), "{dir}");
        assert_eq!(p["memory"]["k_band"].as_u64(), p["n_j"].as_u64(), "{dir}: one band");
        assert_eq!(p["bytes_read"].as_u64(), Some(want), "{dir}");
    }
    // The text form says it too.
    let text = ok(&[s(&fvs), "--print-plan", "--view-dir", "0,0.1,1"]);
    assert!(text.contains("bytes read (predicted"), "{text}");
    assert!(text.contains("camera: dir"), "{text}");
}

#[test]
fn batch_usage_errors_are_one_line_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let views = tmp.path().join("v.json");
    std::fs::write(&views, r#"[{"name": "a", "colour": 3}]"#).unwrap();
    let dup = tmp.path().join("d.json");
    std::fs::write(&dup, r#"[{"name": "a", "output": "x.png"}, {"name": "b", "output": "x.png"}]"#).unwrap();
    let f = ["--analytic", FIELD];
    let cases: Vec<(Vec<&str>, &str, i32)> = vec![
        (vec!["--view", "sideways", "-o", "x.png"], "sideways", 2),
        (vec!["--view", "left", "--view-dir", "1,0,0", "-o", "x.png"], "only one", 2),
        (vec!["--turntable", "0", "-o", "x.png"], "--turntable", 2),
        (vec!["--turntable", "3"], "--turntable", 2),
        (vec!["--turntable", "3", "--views", s(&views), "-o", "x.png"], "not both", 2),
        (vec!["--turntable", "3", "-o", "x.png", "--contact-sheet", "s.exr"], ".png", 2),
        (vec!["--views", s(&views), "-o", "x.png"], "colour", 3),
        (vec!["--views", s(&dup)], "both", 2),
        (vec!["--views", "/nonexistent/v.json", "-o", "x.png"], "/nonexistent/v.json", 4),
        (vec!["-o", "x.png", "--aov", "depth"], ".exr", 2),
        (vec!["-o", "x.png", "--frobnicate"], "--frobnicate", 2),
        (vec![], "-o", 2),
    ];
    for (extra, want, code_want) in cases {
        let mut args: Vec<&str> = f.to_vec();
        args.extend(&extra);
        let (code, _, err) = fv_render(&args);
        assert_eq!(code, code_want, "{args:?}: {err}");
        assert!(err.starts_with("fv-render: ") && err.trim_end().lines().count() == 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: expected '{want}' in {err}");
    }
}
