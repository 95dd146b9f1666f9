use super::*;
use clap::Parser;
use std::path::{Path, PathBuf};

/// fv-render's arguments as the binary parses them (the binary adds only its help text).
#[derive(Parser, Debug)]
#[command(name = "fv-render")]
struct Cli {
    #[command(flatten)]
    args: RenderArgs,
}

fn parse(args: &[&str]) -> std::result::Result<RenderArgs, clap::Error> {
    Cli::try_parse_from(std::iter::once("fv-render").chain(args.iter().copied())).map(|c| c.args)
}

fn config(args: &[&str]) -> Result<RenderConfig> {
    RenderConfig::new(parse(args).map_err(|e| Error::usage(e.to_string()))?)
}

fn base() -> Frame {
    Frame::new("view", FrameArgs::default(), Some("out.png".into())).unwrap()
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
}

#[test]
fn rotation_matches_exact_quarter_turns() {
    let v = rotate_about([1.0, 0.0, 0.0], [0.0, 0.0, 2.0], std::f64::consts::FRAC_PI_2);
    assert!(close(v, [0.0, 1.0, 0.0]), "{v:?}");
    let v = rotate_about([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], std::f64::consts::PI);
    assert!(close(v, [0.0, -1.0, 0.0]), "{v:?}");
    // The component along the axis is kept.
    let v = rotate_about([1.0, 0.0, 1.0], [0.0, 0.0, 1.0], std::f64::consts::PI);
    assert!(close(v, [-1.0, 0.0, 1.0]), "{v:?}");
}

#[test]
fn turntable_frames_and_names() {
    let fr = turntable(&base(), 4, Some(Path::new("dir/out.png"))).unwrap();
    assert_eq!(fr.len(), 4);
    let want = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]];
    for (f, w) in fr.iter().zip(want) {
        assert!(close(f.dir, w), "{:?} vs {w:?}", f.dir);
        assert_eq!(f.up, Some([0.0, 0.0, 1.0]));
    }
    assert_eq!(fr[0].output.as_deref(), Some(Path::new("dir/out_0000.png")));
    assert_eq!(fr[3].output.as_deref(), Some(Path::new("dir/out_0003.png")));
    assert_eq!(fr[3].name, "0003");
    // A single frame is the starting view; the default up for a z view is +y.
    let mut b = base();
    b.dir = [0.0, 0.0, -1.0];
    let one = turntable(&b, 1, None).unwrap();
    assert_eq!(one[0].dir, [0.0, 0.0, -1.0]);
    assert_eq!(one[0].up, Some([0.0, 1.0, 0.0]));
    assert_eq!(one[0].output, None);
    assert!(turntable(&base(), 0, None).is_err());
    assert!(turntable(&base(), MAX_FRAMES + 1, None).is_err());
    b.dir = [0.0; 3];
    assert!(turntable(&b, 3, None).is_err());
    assert_eq!(frame_number(7, 10), "0007");
    assert_eq!(frame_number(7, 10_000), "0007");
    assert_eq!(frame_number(7, 10_001), "00007");
    assert_eq!(suffixed_path(Path::new("noext"), "a"), PathBuf::from("noext_a"));
}

#[test]
fn views_file_parses_and_overrides() {
    let src = Path::new("v.json");
    let text = r#"{"views": [
        {"name": "front", "view": "anterior", "zoom": 0.5, "size": "64x48", "tf": "ct-bone"},
        {"name": "iso", "view_dir": [1, 1, 1], "iso": 100, "shading": false, "size": [32, 32],
         "output": "x/iso.exr", "step": 1, "background": [1, 1, 1], "up": [0, 0, -1]},
        {"name": "side", "azimuth": 90, "elevation": 0}
    ]}"#;
    let v = parse_views(src, text).unwrap();
    let fr = frames_from_views(&FrameArgs::default(), &v, Some(Path::new("o/out.png")), true).unwrap();
    assert_eq!(fr[0].dir, [0.0, 1.0, 0.0]);
    assert_eq!(fr[0].up, Some([0.0, 0.0, 1.0]));
    assert_eq!((fr[0].view().zoom, fr[0].view().size, fr[0].tf()), (0.5, Some([64, 48]), "ct-bone"));
    assert_eq!(fr[0].output.as_deref(), Some(Path::new("o/out_front.png")));
    assert_eq!(fr[1].dir, [1.0, 1.0, 1.0]);
    assert_eq!((fr[1].args.iso, fr[1].shading(), fr[1].step()), (Some(100.0), false, 1.0));
    assert_eq!((fr[1].view().size, fr[1].up, fr[1].background()), (Some([32, 32]), Some([0.0, 0.0, -1.0]), [1.0; 3]));
    assert_eq!(fr[1].output.as_deref(), Some(Path::new("x/iso.exr")));
    assert_eq!(fr[1].tf(), "grey");
    assert!(close(fr[2].dir, crate::view::ViewSpec::dir_from_angles(90.0, 0.0)));
    check_outputs(&fr, Some(Path::new("sheet.png"))).unwrap();
    // A bare array works too; no output anywhere is an error only when needed.
    let v = parse_views(src, r#"[{"name": "a"}]"#).unwrap();
    assert!(frames_from_views(&FrameArgs::default(), &v, None, true).is_err());
    assert_eq!(frames_from_views(&FrameArgs::default(), &v, None, false).unwrap()[0].output, None);
}

#[test]
fn views_entries_override_the_command_line() {
    // The command line: a preset with its own up overridden, a zoom, a tf.
    let cli = parse(&["--view", "left", "--up", "0,1,0", "--zoom", "3", "--tf", "ct-bone", "--step", "0.25"]).unwrap();
    let text = r#"[{"name": "same"}, {"name": "dir", "view_dir": [1, 0, 0]}, {"name": "pre", "view": "superior"},
                   {"name": "up", "up": [0, 0, -1], "zoom": 2}]"#;
    let v = parse_views(Path::new("v.json"), text).unwrap();
    let fr = frames_from_views(&cli.frame, &v, Some(Path::new("o.png")), true).unwrap();
    // no direction of its own: the command line's direction and up
    assert_eq!((fr[0].dir, fr[0].up), ([-1.0, 0.0, 0.0], Some([0.0, 1.0, 0.0])));
    assert_eq!((fr[0].view().zoom, fr[0].tf(), fr[0].step()), (3.0, "ct-bone", 0.25));
    // its own direction: the command line's up goes with the command line's direction
    assert_eq!((fr[1].dir, fr[1].up), ([1.0, 0.0, 0.0], None));
    assert_eq!((fr[2].dir, fr[2].up), ([0.0, 0.0, -1.0], Some([0.0, -1.0, 0.0])));
    // its own up under the command line's direction
    assert_eq!((fr[3].dir, fr[3].up, fr[3].view().zoom), ([-1.0, 0.0, 0.0], Some([0.0, 0.0, -1.0]), 2.0));
}

#[test]
fn views_file_errors_name_the_problem() {
    let src = Path::new("v.json");
    let err = |t: &str| parse_views(src, t).unwrap_err().to_string();
    assert!(err("[]").contains("empty"));
    assert!(err("[{\"name\": \"a\"}, {\"name\": \"a\"}]").contains("twice"));
    assert!(err("[{\"name\": \"../x\"}]").contains("name"));
    assert!(err("[{\"name\": \"a\", \"zoom\": \"big\"}]").contains("v.json"));
    assert!(err("[{\"name\": \"a\", \"colour\": 1}]").contains("colour"));
    assert!(err("[{\"zoom\": 1}]").contains("name"));
    assert!(err("[3]").contains("view #1"));
    assert!(err("not json").contains("v.json"));
    assert!(err(r#"[{"name": "a", "view": "sideways"}]"#).contains("sideways"));
    assert!(err(r#"[{"name": "a", "size": "0x5"}]"#).contains("empty"));
    assert!(err(r#"[{"name": "a", "size": [0, 5]}]"#).contains("empty"));
    assert!(err(r#"[{"name": "a", "size": "big"}]"#).contains("WxH"));
    let fr = |t: &str| {
        let v = parse_views(src, t).unwrap();
        frames_from_views(&FrameArgs::default(), &v, Some(Path::new("o.png")), true)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    assert!(fr(r#"[{"name": "a", "view": "anterior", "view_dir": [1,0,0]}]"#).contains("only one"));
    // Two frames writing one file, and bad extensions.
    let frames = |t: &str| frames_from_views(&FrameArgs::default(), &parse_views(src, t).unwrap(), None, true).unwrap();
    let f = frames(r#"[{"name": "a", "output": "s.png"}, {"name": "b", "output": "s.png"}]"#);
    assert!(check_outputs(&f, None).unwrap_err().to_string().contains("both"));
    let f = frames(r#"[{"name": "a", "output": "sheet.png"}]"#);
    assert!(check_outputs(&f, Some(Path::new("sheet.png"))).is_err());
    let f = frames(r#"[{"name": "a", "output": "a.jpg"}]"#);
    assert!(check_outputs(&f, None).unwrap_err().to_string().contains(".png"));
}

#[test]
fn directions_are_exclusive() {
    let dir = |a: &[&str]| parse(a).unwrap().frame.direction();
    assert_eq!(dir(&[]).unwrap(), None);
    assert_eq!(dir(&["--view", "superior"]).unwrap(), Some(([0.0, 0.0, -1.0], Some([0.0, -1.0, 0.0]))));
    assert_eq!(dir(&["--view", "TOP"]).unwrap(), Some(([0.0, 0.0, -1.0], Some([0.0, -1.0, 0.0]))));
    assert!(dir(&["--view", "top", "--view-dir", "1,0,0"]).is_err());
    assert!(dir(&["--view-dir", "1,0,0", "--azimuth", "3"]).is_err());
    assert!(dir(&["--azimuth", "NaN"]).is_err());
    assert_eq!(parse_image_size("12X7"), Ok(ImageSize([12, 7])));
    assert!(parse_image_size("12").is_err());
    assert!(parse_vec3("1,2").is_err() && parse_vec3("1,2,inf").is_err());
}

#[test]
fn command_line_to_render_options() {
    let c = config(&[
        "v.fvs",
        "-o",
        "a.exr",
        "--view-dir",
        "1,-2,3",
        "--zoom",
        "2",
        "--size",
        "30x20",
        "--step",
        "0.3",
        "--iso",
        "0.5",
        "--shading",
        "off",
        "--aov",
        "depth,normal",
        "--resample",
        "catmull-rom",
        "--zoom-in",
        "warp",
        "--slice-eval",
        "zero-pad",
        "--mem",
        "64M",
        "--threads",
        "3",
    ])
    .unwrap();
    assert_eq!(c.source, SourceSpec::File("v.fvs".into()));
    assert_eq!(c.frames.len(), 1);
    let o = c.settings.options(&c.frames[0], c.settings.mem);
    assert_eq!(
        o.view,
        crate::view::ViewSpec {
            dir: [1.0, -2.0, 3.0],
            up: None,
            center: None,
            zoom: 2.0,
            size: Some([30, 20]),
            projection: crate::view::Projection::Orthographic
        }
    );
    assert_eq!((o.step, o.iso, o.shading, o.aov_normal, o.aov_depth), (0.3, Some(0.5), false, true, true));
    assert_eq!(o.resampler, Resampler::Spatial(Kernel::CatmullRom));
    assert_eq!((o.zoom_in, o.slice_eval, o.mem, o.threads), (ZoomIn::Warp, SliceEval::ZeroPad, 64 << 20, 3));
    assert_eq!(o.warp, crate::plan::Warp::Exact);
    // The defaults.
    let c = config(&["--analytic", "marschner-lobb", "-o", "a.png"]).unwrap();
    assert_eq!(c.source, SourceSpec::Analytic { name: "marschner-lobb".into(), border: 1 });
    let o = c.settings.options(&c.frames[0], c.settings.mem);
    assert_eq!(
        o.view,
        crate::view::ViewSpec {
            dir: [0.0, 1.0, 0.0],
            up: None,
            center: None,
            zoom: 1.0,
            size: None,
            projection: crate::view::Projection::Orthographic
        }
    );
    assert_eq!((o.step, o.iso, o.shading, o.aov_normal, o.aov_depth), (0.5, None, true, false, false));
    assert_eq!(
        (o.resampler, o.zoom_in, o.slice_eval, o.mem, o.threads),
        (Resampler::Fourier, ZoomIn::Slices, SliceEval::Auto, 1 << 30, crate::util::all_threads())
    );
    assert_eq!((c.print_plan, c.render, c.sheet_background), (None, true, [0.0; 3]));
    // Every resampler name parses.
    for r in <Resampler as clap::ValueEnum>::value_variants() {
        let c = config(&["x.fvs", "-o", "a.png", "--resample", r.name()]).unwrap();
        assert_eq!(c.settings.resample, *r);
    }
}

#[test]
fn command_line_errors() {
    let usage = |a: &[&str]| config(a).unwrap_err().to_string();
    assert!(usage(&["x.fvs", "-o", "a.png", "--resample", "foo"]).contains("catmull-rom"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--aov", "colour"]).contains("normal"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--aov", "normal"]).contains(".exr"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--shading", "maybe"]).contains("on"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--size", "0x4"]).contains("empty"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--mem", "lots"]).contains("lots"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--view-dir", "1,0"]).contains("X,Y,Z"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--iso", "inf"]).contains("finite"));
    assert!(usage(&["x.fvs", "-o", "a.png", "--analytic", "marschner-lobb"]).contains("not both"));
    assert!(usage(&["-o", "a.png"]).contains("required"));
    assert!(usage(&["x.fvs"]).contains("-o"));
    assert!(usage(&["x.fvs", "--turntable", "3"]).contains("--contact-sheet"));
    assert!(usage(&["x.fvs", "--turntable", "3", "--views", "v.json", "-o", "a.png"]).contains("not both"));
    assert!(usage(&["x.fvs", "--turntable", "3", "--contact-sheet", "s.exr"]).contains(".png"));
    assert!(usage(&["x.fvs", "-o", "s.png", "--turntable", "1", "--contact-sheet", "s_0000.png"]).contains("both"));
    // --print-plan alone renders nothing; with -o it renders after printing.
    let c = config(&["x.fvs", "--print-plan", "--json"]).unwrap();
    assert_eq!((c.print_plan, c.render), (Some(PlanFormat::Json), false));
    let c = config(&["x.fvs", "--print-plan", "-o", "a.png"]).unwrap();
    assert_eq!((c.print_plan, c.render), (Some(PlanFormat::Text), true));
}

#[test]
fn frames_travel_as_bytes() {
    let mut f = Planes::new(3, 2, &["R", "G", "B", "A", "Z"]).unwrap();
    for (c, ch) in f.ch.iter_mut().enumerate() {
        for (i, v) in ch.iter_mut().enumerate() {
            *v = c as f32 * 0.5 - i as f32 / 7.0;
        }
    }
    let b = frame_to_bytes(&f);
    assert_eq!(frame_from_bytes(&b).unwrap(), f);
    assert!(frame_from_bytes(&b[..b.len() - 1]).is_err());
    assert!(frame_from_bytes(&[]).is_err());
    let mut huge = b.clone();
    huge[0..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(frame_from_bytes(&huge).is_err());
}
