//! fv-render: renders a view of a `.fvs` half-spectrum file (or an exact function) within a memory budget.

use clap::Parser;
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, ZoomIn};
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
  fv-render head.fvs -o x.png --print-plan"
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
    /// Direction the camera looks along, object space (default 0,1,0: a front view with +z up).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    view_dir: Option<String>,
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
    /// With --print-plan: JSON instead of text.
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

fn parse_size(s: &str) -> Result<[usize; 2]> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| Error::usage(format!("--size {s}: expected WxH, e.g. 512x512")))?;
    let p = |t: &str| t.trim().parse::<usize>().map_err(|_| Error::usage(format!("--size {s}: expected WxH with positive integers")));
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 {
        return Err(Error::usage(format!("--size {s}: the image is empty")));
    }
    Ok([w, h])
}

fn run() -> Result<()> {
    fv::util::tune_allocator();
    fv::interrupt::install();
    let args = Args::parse();
    let out = args.output.clone();
    if out.is_none() && !args.print_plan {
        return Err(Error::usage("-o OUT.png|OUT.exr is required"));
    }
    if let Some(o) = &out {
        match o.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("png") | Some("exr") => {}
            _ => return Err(Error::usage(format!("{}: output must end in .png or .exr", o.display()))),
        }
    }
    let dir = match (&args.view_dir, args.azimuth, args.elevation) {
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
            return Err(Error::usage("give either --view-dir or --azimuth/--elevation, not both"))
        }
        (Some(v), None, None) => parse_vec3("--view-dir", v)?,
        (None, a, e) if a.is_some() || e.is_some() => ViewSpec::dir_from_angles(a.unwrap_or(0.0), e.unwrap_or(0.0)),
        _ => [0.0, 1.0, 0.0],
    };
    let view = ViewSpec {
        dir,
        up: args.up.as_deref().map(|u| parse_vec3("--up", u)).transpose()?,
        center: args.center.as_deref().map(|c| parse_vec3("--center", c)).transpose()?,
        zoom: args.zoom,
        size: args.size.as_deref().map(parse_size).transpose()?,
    };
    let mut aov_normal = false;
    let mut aov_depth = false;
    if let Some(a) = &args.aov {
        for t in a.split(',') {
            match t.trim() {
                "normal" => aov_normal = true,
                "depth" => aov_depth = true,
                other => return Err(Error::usage(format!("--aov {other}: expected normal and/or depth"))),
            }
        }
        if (aov_normal || aov_depth) && out.as_ref().is_some_and(|o| o.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"))) {
            return Err(Error::usage("--aov needs an .exr output"));
        }
    }
    let resampler = Resampler::from_name(&args.resample).ok_or_else(|| {
        Error::usage(format!("--resample {}: expected fourier, linear, catmull-rom, bspline or cubic-4ef", args.resample))
    })?;
    let opts = RenderOptions {
        view,
        step: args.step,
        iso: args.iso,
        shading: args.shading == "on",
        aov_normal,
        aov_depth,
        resampler,
        zoom_in: if args.zoom_in == "warp" { ZoomIn::Warp } else { ZoomIn::Slices },
        mem: fv::util::parse_size(&args.mem)?,
        threads: args.threads,
    };
    if let Some(iso) = args.iso {
        if !iso.is_finite() {
            return Err(Error::usage("--iso must be finite"));
        }
    }
    let bg = parse_vec3("--background", &args.background)?;
    let pool = fv::util::thread_pool(args.threads)?;
    let scratch = args.scratch.clone().unwrap_or_else(std::env::temp_dir);

    pool.install(|| -> Result<()> {
        let (geom, value_range, fvs, field): (StoredGeom, [f64; 2], Option<fv::store::Fvs>, Option<Box<dyn fv::synth::Field>>) =
            match (&args.volume, &args.analytic) {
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
        let plan = RenderPlan::new(&geom, &opts)?;
        if args.print_plan {
            if args.json {
                println!("{}", serde_json::to_string_pretty(&plan).map_err(|e| Error::usage(e.to_string()))?);
            } else {
                print!("{}", plan.describe());
            }
            if out.is_none() {
                return Ok(());
            }
        }
        let tf = match args.tf.as_str() {
            p if p.ends_with(".json") => TransferFunction::from_json_file(std::path::Path::new(p))?,
            p => TransferFunction::preset(p, value_range[0], value_range[1])?,
        };
        let iso_rgb = if args.iso.is_some() && args.tf != "grey" {
            let c = tf.eval(args.iso.unwrap_or(0.0) as f32);
            [c[0], c[1], c[2]]
        } else {
            [1.0, 1.0, 1.0]
        };
        let look = Appearance {
            tf,
            shading: if opts.shading { Some(Shading::default()) } else { None },
            background: [bg[0] as f32, bg[1] as f32, bg[2] as f32],
            iso_rgb,
        };
        let (img, report) = match (&fvs, &field) {
            (Some(f), _) => render::render_file(f, &plan, &look, &scratch, args.quiet)?,
            (None, Some(field)) => render::render_field(field.as_ref(), &plan, &look, value_range, args.quiet)?,
            _ => unreachable!("either a file or a field"),
        };
        let out = out.as_ref().expect("checked above");
        render::write_output(out, &img, &look, args.png16)?;
        if !args.quiet {
            eprintln!(
                "fv-render: {} ({}x{}), K stage {:.3}s, slices {:.3}s ({} composited, {} skipped{}), warp {:.3}s",
                out.display(),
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
        Ok(())
    })
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fv-render: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
