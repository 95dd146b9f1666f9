//! fv-render: renders views of a `.fvs` half-spectrum file (or an exact function) within a memory budget.
//! Thin: parses the arguments into `batch::Frame`s (one view, a `--turntable` or a `--views` file),
//! opens the volume once, plans every frame (failing before any rendering), renders them in turn and
//! writes each image and the optional contact sheet.

use clap::Parser;
use fv::batch::{self, Frame, SheetLayout};
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
use fv::render::{self, shade::Shading, tf::TransferFunction, Appearance};
use fv::view::ViewSpec;
use fv::{Error, Result};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "fv-render",
    version,
    about = "Render a .fvs volume with the Fourier-domain shear-warp (sinc resampling, derivative-theorem gradients)",
    after_help = "Examples:
  fv-render head.fvs -o head.png --tf ct-bone --azimuth 90 --elevation 10
  fv-render head.fvs -o head.exr --aov normal,depth --zoom 2 --mem 512M
  fv-render ml.fvs -o iso.png --iso 0.5 --view-dir 1,1,1 --zoom 10 --step 0.05
  fv-render --analytic marschner-lobb-ext -o truth.png --iso 0.5 --view-dir 1,1,1 --zoom 10
  fv-render head.fvs -o face.png --tf ct-skin --view anterior --zoom 0.5
  fv-render head.fvs -o spin.png --turntable 36 --contact-sheet sheet.png --tf ct-bone
  fv-render head.fvs -o shots.png --views views.json    (schema: docs/FORMATS.md)
  fv-render head.fvs -o x.png --print-plan --json"
)]
struct Args {
    /// The .fvs file written by fv-prep (omit with --analytic).
    volume: Option<PathBuf>,
    /// Output image: .png (8-bit sRGB) or .exr (linear float, premultiplied RGBA + AOVs).
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Render an exact function instead of a file: marschner-lobb, marschner-lobb-ext, or
    /// bandlimited:X,Y,Z:SEED (the fv-synth volumes, on the same sample positions).
    #[arg(long)]
    analytic: Option<String>,
    /// Border the analytic geometry assumes (as fv-prep --border, so sample positions match).
    #[arg(long, default_value_t = 1)]
    analytic_border: usize,
    /// Direction the camera looks along, in the volume's index/object space (x, y, z = the file's
    /// voxel axes i, j, k); default 0,1,0 with +z up.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    view_dir: Option<String>,
    /// Anatomical view preset (anterior, posterior, left, right, superior, inferior): direction and
    /// up assuming the voxel axes are LPS (x → patient left, y → posterior, z → superior).
    #[arg(long, value_name = "PRESET")]
    view: Option<String>,
    /// Render N frames turning around the up axis, starting at the given view; files OUT_0000.png, ….
    #[arg(long, value_name = "N")]
    turntable: Option<usize>,
    /// Render the named views of a JSON file (schema in docs/FORMATS.md), each with its own options.
    #[arg(long, value_name = "FILE.json")]
    views: Option<PathBuf>,
    /// Also tile every frame into one PNG (with -o optional for --turntable/--views).
    #[arg(long, value_name = "SHEET.png")]
    contact_sheet: Option<PathBuf>,
    /// Camera azimuth in degrees (with --elevation): the camera sits at (cos e·cos a, cos e·sin a, sin e) from the centre.
    #[arg(long, allow_hyphen_values = true)]
    azimuth: Option<f64>,
    #[arg(long, allow_hyphen_values = true)]
    elevation: Option<f64>,
    /// Up hint (default +z, or +y when the view is parallel to z).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    up: Option<String>,
    /// Look-at point in world units (default: the centre of the box of voxel centres).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    center: Option<String>,
    /// Pixels per voxel of the smallest spacing.
    #[arg(long, default_value_t = 1.0)]
    zoom: f64,
    /// Image size WxH (default: the smallest image holding the whole volume).
    #[arg(long, value_name = "WxH")]
    size: Option<String>,
    /// Distance between samples along a ray, in units of the smallest spacing.
    #[arg(long, default_value_t = 0.5, allow_hyphen_values = true)]
    step: f64,
    /// Transfer function: a preset (ct-bone, ct-skin, mri, grey) or a JSON file (docs/TF.md).
    #[arg(long, default_value = "grey")]
    tf: String,
    /// Blinn–Phong shading with a headlight, gradients from the derivative theorem.
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    shading: String,
    /// Background colour behind the volume in PNG output (linear RGB 0..1).
    #[arg(long, value_name = "R,G,B", default_value = "0,0,0")]
    background: String,
    /// Render the shaded first crossing of this density (the Marschner–Lobb test mode).
    #[arg(long, allow_hyphen_values = true)]
    iso: Option<f64>,
    /// Extra EXR channels: normal (N.X, N.Y, N.Z) and/or depth (Z), comma separated.
    #[arg(long, value_name = "normal,depth")]
    aov: Option<String>,
    /// Resampler: fourier, linear, catmull-rom, bspline, cubic-4ef.
    #[arg(long, default_value = "fourier")]
    resample: String,
    /// Where the zoom happens: on the slices (zero padding) or in the warp.
    #[arg(long, default_value = "slices", value_parser = ["slices", "warp"])]
    zoom_in: String,
    /// How the Fourier slices are evaluated: auto (the cheaper by the plan's estimate), zero-pad
    /// (the whole zoomed slice by inverse FFTs) or chirp-z (only the visible window; magnification).
    #[arg(long, default_value = "auto", value_parser = ["auto", "zero-pad", "chirp-z"])]
    slice_eval: String,
    /// 16-bit PNG output.
    #[arg(long)]
    png16: bool,
    /// Peak resident memory budget for the whole process (e.g. 512M, 2G).
    #[arg(long, default_value = "1G")]
    mem: String,
    /// Directory for scratch files (default: the system temporary directory).
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// Worker threads (0 = all cores); the image does not depend on it.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Print the plan (factorization, sizes, memory per stage) and exit without rendering.
    #[arg(long)]
    print_plan: bool,
    /// With --print-plan: JSON instead of text (one object; an array of them for several frames).
    #[arg(long)]
    json: bool,
    /// No progress bar or summary.
    #[arg(short, long)]
    quiet: bool,
}

fn parse_vec3(flag: &str, s: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| Error::usage(format!("{flag} {s}: expected three numbers X,Y,Z")))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        return Err(Error::usage(format!("{flag} {s}: expected three finite numbers X,Y,Z")));
    }
    Ok([v[0], v[1], v[2]])
}

fn is_ext(p: &std::path::Path, ext: &str) -> bool {
    p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// The frames the command line asks for.
fn frames(args: &Args) -> Result<Vec<Frame>> {
    let out = args.output.as_deref();
    let view_dir = args.view_dir.as_deref().map(|v| parse_vec3("--view-dir", v)).transpose()?;
    let (dir, preset_up) = batch::view_direction(args.view.as_deref(), view_dir, args.azimuth, args.elevation)?
        .unwrap_or(([0.0, 1.0, 0.0], None));
    let up = args.up.as_deref().map(|u| parse_vec3("--up", u)).transpose()?;
    let base = Frame {
        name: "view".into(),
        dir,
        up: up.or(preset_up),
        center: args.center.as_deref().map(|c| parse_vec3("--center", c)).transpose()?,
        zoom: args.zoom,
        size: args.size.as_deref().map(|s| batch::parse_size("--size", s)).transpose()?,
        step: args.step,
        tf: args.tf.clone(),
        iso: args.iso,
        shading: args.shading == "on",
        background: parse_vec3("--background", &args.background)?,
        output: out.map(|o| o.to_path_buf()),
    };
    let need_output = args.contact_sheet.is_none() && !args.print_plan;
    let frames = match (args.turntable, &args.views) {
        (Some(_), Some(_)) => return Err(Error::usage("give either --turntable or --views, not both")),
        (Some(n), None) => {
            if need_output && out.is_none() {
                return Err(Error::usage("--turntable needs -o OUT.png (frames OUT_0000.png, …) or --contact-sheet"));
            }
            batch::turntable(&base, n, out)?
        }
        (None, Some(v)) => batch::frames_from_views(&base, &batch::read_views(v)?, out, need_output)?,
        (None, None) => {
            if need_output && out.is_none() {
                return Err(Error::usage("-o OUT.png|OUT.exr is required"));
            }
            vec![base]
        }
    };
    if let Some(s) = &args.contact_sheet {
        if !is_ext(s, "png") {
            return Err(Error::usage(format!("--contact-sheet {}: must end in .png", s.display())));
        }
    }
    batch::check_outputs(&frames, args.contact_sheet.as_deref())?;
    for f in &frames {
        if let Some(iso) = f.iso {
            if !iso.is_finite() {
                return Err(Error::usage(format!("--iso of {:?} must be finite", f.name)));
            }
        }
    }
    Ok(frames)
}

fn render_options(args: &Args, f: &Frame, mem: u64, aov: [bool; 2], resampler: Resampler) -> RenderOptions {
    RenderOptions {
        view: ViewSpec { dir: f.dir, up: f.up, center: f.center, zoom: f.zoom, size: f.size },
        step: f.step,
        iso: f.iso,
        shading: f.shading,
        aov_normal: aov[0],
        aov_depth: aov[1],
        resampler,
        zoom_in: if args.zoom_in == "warp" { ZoomIn::Warp } else { ZoomIn::Slices },
        slice_eval: SliceEval::from_name(&args.slice_eval).unwrap_or(SliceEval::Auto),
        mem,
        threads: args.threads,
    }
}

/// The plan as JSON, with what the plan itself leaves out: the frame, the camera and the bytes read.
fn plan_json(f: &Frame, plan: &RenderPlan, bytes_read: Option<u64>) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(plan).map_err(|e| Error::usage(e.to_string()))?;
    if let serde_json::Value::Object(m) = &mut v {
        let c = &plan.cam;
        m.insert("frame".into(), serde_json::json!(f.name));
        m.insert("output".into(), serde_json::json!(f.output.as_ref().map(|o| o.display().to_string())));
        m.insert(
            "camera".into(),
            serde_json::json!({
                "dir": c.d.to_array(), "right": c.r.to_array(), "up": c.u.to_array(),
                "center": c.c.to_array(), "zoom": c.zoom, "pixel_world": c.s / c.zoom,
            }),
        );
        // Predicted from the file's tile index (the plan's own field is not filled in).
        m.insert("bytes_read".into(), serde_json::json!(bytes_read));
    }
    Ok(v)
}

fn plan_text(f: &Frame, plan: &RenderPlan, bytes_read: Option<u64>, file_bytes: Option<u64>) -> String {
    let c = &plan.cam;
    let mut s = format!(
        "frame {}{}\ncamera: dir ({:.4}, {:.4}, {:.4}), right ({:.4}, {:.4}, {:.4}), up ({:.4}, {:.4}, {:.4}), centre ({:.3}, {:.3}, {:.3}), zoom {}\n",
        f.name,
        f.output.as_ref().map(|o| format!(" → {}", o.display())).unwrap_or_default(),
        c.d.x, c.d.y, c.d.z, c.r.x, c.r.y, c.r.z, c.u.x, c.u.y, c.u.z, c.c.x, c.c.y, c.c.z, c.zoom
    );
    s.push_str(&plan.describe());
    match (bytes_read, file_bytes) {
        (Some(b), Some(t)) => s.push_str(&format!(
            "bytes read (predicted, K stage): {} of the {} file\n",
            fv::util::format_bytes(b),
            fv::util::format_bytes(t)
        )),
        _ => s.push_str("bytes read: none (analytic field)\n"),
    }
    s
}

/// Before any work: no frame, `--views` output or contact sheet may be the volume, the `--views`
/// file or a transfer-function file (compared by file identity, `fv::guard`).
fn check_outputs_are_not_inputs(args: &Args, frames: &[Frame]) -> Result<()> {
    let mut inputs = fv::guard::InputFiles::default();
    if let Some(v) = &args.volume {
        inputs.add_file(v, "the input volume");
    }
    if let Some(v) = &args.views {
        inputs.add_file(v, "the --views file");
    }
    for f in frames.iter().filter(|f| f.tf.ends_with(".json")) {
        inputs.add_file(std::path::Path::new(&f.tf), "the transfer-function file");
    }
    for f in frames {
        if let Some(o) = &f.output {
            let flag = if frames.len() == 1 { "-o".to_string() } else { format!("output of frame {:?}", f.name) };
            fv::guard::check_output(o, &flag, &inputs)?;
        }
    }
    if let Some(s) = &args.contact_sheet {
        fv::guard::check_output(s, "--contact-sheet", &inputs)?;
    }
    Ok(())
}

fn run(comm: &fv::dist::Comm) -> Result<()> {
    let Some(args) = fv::util::parse_cli::<Args>()? else {
        return Ok(());
    };
    let frames = frames(&args)?;
    check_outputs_are_not_inputs(&args, &frames)?;
    let mut aov = [false, false];
    if let Some(a) = &args.aov {
        for t in a.split(',') {
            match t.trim() {
                "normal" => aov[0] = true,
                "depth" => aov[1] = true,
                other => return Err(Error::usage(format!("--aov {other}: expected normal and/or depth"))),
            }
        }
        if let Some(f) = frames.iter().find(|f| f.output.as_ref().is_some_and(|o| !is_ext(o, "exr"))) {
            return Err(Error::usage(format!(
                "--aov needs .exr outputs ({} is not)",
                f.output.as_ref().expect("some").display()
            )));
        }
    }
    let resampler = Resampler::from_name(&args.resample).ok_or_else(|| {
        Error::usage(format!(
            "--resample {}: expected fourier, linear, catmull-rom, bspline or cubic-4ef",
            args.resample
        ))
    })?;
    let mem = fv::util::parse_size(&args.mem)?;
    let pool = fv::util::thread_pool(args.threads)?;
    let scratch = args.scratch.clone().unwrap_or_else(std::env::temp_dir);

    // Everything view-independent is done once: the file is opened, validated and mapped here.
    // MPI is called from this thread only; the pool renders (see `dist`).
    let (geom, value_range, fvs, field): (
        StoredGeom,
        [f64; 2],
        Option<fv::store::Fvs>,
        Option<Box<dyn fv::synth::Field>>,
    ) = match (&args.volume, &args.analytic) {
        (Some(_), Some(_)) => return Err(Error::usage("give a VOLUME.fvs or --analytic, not both")),
        (None, None) => return Err(Error::usage("a VOLUME.fvs (or --analytic NAME) is required")),
        (Some(p), None) => {
            let f = fv::store::Fvs::open(p)?;
            let h = f.header();
            let g = StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing };
            (g, [h.value_min, h.value_max], Some(f), None)
        }
        (None, Some(name)) => {
            let field = fv::render::analytic::by_name(name)?;
            let g = StoredGeom::like_prep(field.dims(), field.spacing(), args.analytic_border);
            let r = fv::render::analytic::value_range(field.as_ref());
            (g, r, None, Some(field))
        }
    };
    // Plan every frame first, so a bad view fails before anything is rendered. The contact
    // sheet stays in memory throughout; the frames get the rest of the budget. Under MPI, rank 0
    // also holds one frame received from another rank (its bytes and the decoded image); the
    // image does not depend on the budget, so every rank still renders the same pixels.
    let plan_all = |mem: u64| -> Result<Vec<RenderPlan>> {
        frames.iter().map(|f| RenderPlan::new(&geom, &render_options(&args, f, mem, aov, resampler))).collect()
    };
    let mut plans = plan_all(mem)?;
    let frame_bytes = plans.iter().map(|p| p.width as u64 * p.height as u64 * 4 * 8).max().unwrap_or(0);
    let receive = if comm.size() > 1 && comm.is_root() { 2 * frame_bytes } else { 0 };
    let sheet = match &args.contact_sheet {
        None => None,
        Some(p) => {
            let sizes: Vec<[usize; 2]> = plans.iter().map(|p| [p.width, p.height]).collect();
            Some((p.clone(), SheetLayout::new(&sizes)?))
        }
    };
    let held = sheet.as_ref().map_or(0, |(_, l)| l.bytes()) + receive;
    if held > 0 {
        if held >= mem / 2 {
            let what = if sheet.is_some() { "contact sheet" } else { "a frame received from another rank" };
            return Err(Error::budget(what, held.saturating_mul(2), mem));
        }
        plans = plan_all(mem - held)?;
    }
    if args.print_plan {
        if comm.is_root() {
            print_plans(&args, &frames, &plans, fvs.as_ref(), sheet.as_ref())?;
        }
        if args.output.is_none() && sheet.is_none() {
            return Ok(());
        }
    }
    let mut sheet_img = sheet.as_ref().filter(|_| comm.is_root()).map(|(_, l)| l.new_image()).transpose()?;
    let quiet = args.quiet;
    let who = if comm.size() > 1 { format!("rank {}: ", comm.rank()) } else { String::new() };
    // Whole frames per rank; rank 0 writes every output in frame order.
    fv::dist::for_each_frame(
        comm,
        frames.len(),
        &mut |i| {
            let (f, plan) = (&frames[i], &plans[i]);
            let look = appearance(f, value_range)?;
            let (img, report) = pool.install(|| match (&fvs, &field) {
                (Some(file), _) => render::render_file(file, plan, &look, &scratch, quiet),
                (None, Some(field)) => render::render_field(field.as_ref(), plan, &look, value_range, quiet),
                _ => unreachable!("either a file or a field"),
            })?;
            if !quiet {
                eprintln!(
                    "fv-render: {who}{} ({}x{}), K stage {:.3}s, slices {:.3}s ({} composited, {} skipped{}), warp {:.3}s",
                    f.output.as_ref().map(|o| o.display().to_string()).unwrap_or_else(|| format!("frame {}", f.name)),
                    plan.width,
                    plan.height,
                    report.seconds_k_stage,
                    report.seconds_slices,
                    report.slices_composited,
                    report.slices_skipped,
                    if report.stopped_early { ", stopped early: opaque" } else { "" },
                    report.seconds_warp
                );
            }
            Ok(img)
        },
        &batch::frame_to_bytes,
        &batch::frame_from_bytes,
        &mut |i, img| {
            let f = &frames[i];
            if let Some(out) = &f.output {
                render::write_output(out, &img, &appearance(f, value_range)?, args.png16)?;
            }
            if let (Some((_, layout)), Some(s)) = (&sheet, sheet_img.as_mut()) {
                layout.paste(s, i, &img)?;
            }
            Ok(())
        },
    )?;
    if let (Some((path, _)), Some(img)) = (&sheet, &sheet_img) {
        let bg = parse_vec3("--background", &args.background)?;
        fv::render::film::write_png(path, img, bg.map(|v| v as f32), args.png16)?;
        if !args.quiet {
            eprintln!("fv-render: contact sheet {} ({}x{}, {} frames)", path.display(), img.w, img.h, frames.len());
        }
    }
    if comm.size() > 1 && !args.quiet && comm.is_root() {
        eprintln!(
            "fv-render: {} frames on {} ranks ({}), {} sent by rank 0",
            frames.len(),
            comm.size(),
            comm.transport_name(),
            fv::util::format_bytes(comm.bytes_sent())
        );
    }
    Ok(())
}

/// The transfer function, shading and colours of a frame.
fn appearance(f: &Frame, value_range: [f64; 2]) -> Result<Appearance> {
    let tf = match f.tf.as_str() {
        p if p.ends_with(".json") => TransferFunction::from_json_file(std::path::Path::new(p))?,
        p => TransferFunction::preset(p, value_range[0], value_range[1])?,
    };
    let iso_rgb = match f.iso {
        Some(iso) if f.tf != "grey" => {
            let c = tf.eval(iso as f32);
            [c[0], c[1], c[2]]
        }
        _ => [1.0, 1.0, 1.0],
    };
    Ok(Appearance {
        tf,
        shading: if f.shading { Some(Shading::default()) } else { None },
        background: f.background.map(|v| v as f32),
        iso_rgb,
    })
}

/// `--print-plan`: every frame's plan (text or JSON) and the contact sheet's layout.
fn print_plans(
    args: &Args,
    frames: &[Frame],
    plans: &[RenderPlan],
    fvs: Option<&fv::store::Fvs>,
    sheet: Option<&(PathBuf, SheetLayout)>,
) -> Result<()> {
    let bytes: Vec<Option<u64>> = plans.iter().map(|p| fvs.map(|f| batch::predicted_bytes_read(f, p))).collect();
    let single = frames.len() == 1;
    if args.json {
        let list =
            frames.iter().zip(plans).zip(&bytes).map(|((f, p), b)| plan_json(f, p, *b)).collect::<Result<Vec<_>>>()?;
        let v = if single { list.into_iter().next().expect("one") } else { serde_json::Value::Array(list) };
        println!("{}", serde_json::to_string_pretty(&v).map_err(|e| Error::usage(e.to_string()))?);
    } else {
        for ((f, p), b) in frames.iter().zip(plans).zip(&bytes) {
            print!("{}", plan_text(f, p, *b, fvs.map(|f| f.file_len())));
        }
        if let Some((p, l)) = sheet {
            println!(
                "contact sheet {}: {}×{} cells of {}×{}, {}×{} pixels",
                p.display(),
                l.cols,
                l.rows,
                l.cell_w,
                l.cell_h,
                l.width,
                l.height
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    fv::util::tune_allocator();
    fv::interrupt::install();
    let comm = match fv::dist::init("fv-render") {
        Ok(c) => c,
        Err(e) => {
            eprintln!("fv-render: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    match run(&comm) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => ExitCode::from(comm.fail("fv-render", &e)),
    }
}
