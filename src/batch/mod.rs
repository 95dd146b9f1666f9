//! fv-render's configuration and batch rendering: the command line's options as typed values
//! ([`RenderArgs`]), validated into a [`RenderConfig`] (the source, every frame, the contact
//! sheet), and a [`Batch`] that opens the source once, plans every frame before rendering any (a
//! bad view fails at once), then renders the frames in turn. The binary only parses, calls this
//! and reports.
//!
//! Where things go: per-frame options (camera and look, also in a `--views` file) are
//! [`FrameArgs`] in `frames`; options of the whole run (resampler, evaluation, outputs,
//! resources) are [`Settings`], whose [`Settings::options`] is the one place that builds the
//! library's `RenderOptions`. A new render option is a field of one of the two and a line there.

pub mod frames;

pub use frames::{
    check_outputs, frame_number, frames_from_views, parse_image_size, parse_vec3, parse_views, read_views,
    rotate_about, suffixed_path, turntable, Frame, FrameArgs, ImageSize, ViewEntry, MAX_FRAMES,
};

use crate::factor::StoredGeom;
use crate::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, Warp, ZoomIn};
use crate::render::film::Planes;
use crate::render::sheet::SheetLayout;
use crate::render::{self, Appearance, RenderReport};
use crate::resample::Kernel;
use crate::store::Fvs;
use crate::synth::Field;
use crate::{Error, Result};
use clap::builder::PossibleValue;
use frames::is_ext;
use std::path::{Path, PathBuf};

/// `--resample NAME`.
impl clap::ValueEnum for Resampler {
    fn value_variants<'a>() -> &'a [Self] {
        const ALL: [Resampler; 5] = [
            Resampler::Fourier,
            Resampler::Spatial(Kernel::Linear),
            Resampler::Spatial(Kernel::CatmullRom),
            Resampler::Spatial(Kernel::BSpline),
            Resampler::Spatial(Kernel::Cubic4ef),
        ];
        &ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

/// `--warp exact|4ef`.
impl clap::ValueEnum for Warp {
    fn value_variants<'a>() -> &'a [Self] {
        &[Warp::Exact, Warp::Cubic4ef]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

/// `--zoom-in slices|warp`.
impl clap::ValueEnum for ZoomIn {
    fn value_variants<'a>() -> &'a [Self] {
        &[ZoomIn::Slices, ZoomIn::Warp]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(match self {
            ZoomIn::Slices => "slices",
            ZoomIn::Warp => "warp",
        }))
    }
}

/// `--slice-eval auto|zero-pad|chirp-z`.
impl clap::ValueEnum for SliceEval {
    fn value_variants<'a>() -> &'a [Self] {
        &[SliceEval::Auto, SliceEval::ZeroPad, SliceEval::ChirpZ]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(match self {
            SliceEval::Auto => "auto",
            SliceEval::ZeroPad => "zero-pad",
            SliceEval::ChirpZ => "chirp-z",
        }))
    }
}

/// Extra EXR channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Aov {
    /// `N.X N.Y N.Z`: the unit gradient at the iso hit, or the opacity-weighted gradient direction.
    Normal,
    /// `Z`: the distance along the view direction from the image plane through the look-at point.
    Depth,
}

fn bytes_arg(s: &str) -> std::result::Result<u64, String> {
    crate::util::parse_bytes(s).map_err(|e| e.to_string())
}

/// The options of the whole run (every frame renders with them).
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct Settings {
    /// Resampler: fourier (zero padding, phase ramps, derivative theorem) or a spatial kernel.
    #[arg(long, value_enum, default_value = "fourier")]
    pub resample: Resampler,
    /// How the picture is formed: exact (every slice evaluated where each pixel's ray crosses it,
    /// composited straight into the image) or 4ef (the thesis's intermediate image, warped with
    /// the D0 C3 4EF filter).
    #[arg(long, value_enum, default_value = "exact")]
    pub warp: Warp,
    /// With --warp 4ef: where the zoom happens, on the slices (zero padding) or in the warp.
    #[arg(long, value_enum, default_value = "slices")]
    pub zoom_in: ZoomIn,
    /// With --warp 4ef: how the Fourier slices are evaluated: auto (the cheaper by the plan's
    /// estimate), zero-pad (the whole zoomed slice by inverse FFTs) or chirp-z (only the visible
    /// window; magnification).
    #[arg(long, value_enum, default_value = "auto")]
    pub slice_eval: SliceEval,
    /// Level of detail: auto (from the zoom: the largest L with 2^L ≤ 1/zoom), full (= 0), or a
    /// level L: only the spectrum's terms below 1/(2·2^L·s_min) cycles per unit are read and
    /// transformed (the exact low-pass); --step then counts voxels 2^L times the finest spacing.
    #[arg(long, default_value = "auto", value_parser = crate::plan::LodChoice::parse)]
    pub lod: crate::plan::LodChoice,
    /// Extra EXR channels: normal (N.X, N.Y, N.Z) and/or depth (Z), comma separated.
    #[arg(long, value_enum, value_delimiter = ',', value_name = "normal,depth")]
    pub aov: Vec<Aov>,
    /// 16-bit PNG output.
    #[arg(long)]
    pub png16: bool,
    /// Peak resident memory budget for the whole process (e.g. 512M, 2G).
    #[arg(long, default_value = "1G", value_parser = bytes_arg)]
    pub mem: u64,
    /// Directory for scratch files (default: the system temporary directory).
    #[arg(long)]
    pub scratch: Option<PathBuf>,
    /// Worker threads (0 = all cores); the image does not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// With the exact image, evaluate every crossing, also those whose density bounds already
    /// show that they add nothing (transparent, or no iso-surface there): the picture is the
    /// same byte for byte; this measures what the skipping saves.
    #[arg(long)]
    pub no_space_skip: bool,
}

impl Settings {
    /// The library's options for frame `f` under the budget `mem` (the whole budget, or what a
    /// contact sheet leaves).
    pub fn options(&self, f: &Frame, mem: u64) -> RenderOptions {
        RenderOptions {
            view: f.view(),
            step: f.step(),
            iso: f.args.iso,
            shading: f.shading(),
            aov_normal: self.aov.contains(&Aov::Normal),
            aov_depth: self.aov.contains(&Aov::Depth),
            resampler: self.resample,
            warp: self.warp,
            zoom_in: self.zoom_in,
            slice_eval: self.slice_eval,
            mem,
            threads: if self.threads == 0 { crate::util::all_threads() } else { self.threads },
            space_skip: !self.no_space_skip,
        }
    }
}

/// fv-render's command line, typed (clap derives the parsing; [`RenderConfig::new`] validates).
#[derive(clap::Args, Clone, Debug)]
pub struct RenderArgs {
    /// The .fvs file written by fv-prep (omit with --analytic).
    pub volume: Option<PathBuf>,
    /// Output image: .png (8-bit sRGB) or .exr (linear float, premultiplied RGBA + AOVs).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Render an exact function instead of a file: marschner-lobb, marschner-lobb-ext, or
    /// bandlimited:X,Y,Z:SEED (the fv-synth volumes, on the same sample positions).
    #[arg(long)]
    pub analytic: Option<String>,
    /// Border the analytic geometry assumes (as fv-prep --border, so sample positions match).
    #[arg(long, default_value_t = 1)]
    pub analytic_border: usize,
    #[command(flatten)]
    pub frame: FrameArgs,
    /// Render N frames turning around the up axis, starting at the given view; files OUT_0000.png, ….
    #[arg(long, value_name = "N")]
    pub turntable: Option<usize>,
    /// Render the named views of a JSON file (schema in docs/FORMATS.md), each with its own options.
    #[arg(long, value_name = "FILE.json")]
    pub views: Option<PathBuf>,
    /// Also tile every frame into one PNG (with -o optional for --turntable/--views).
    #[arg(long, value_name = "SHEET.png")]
    pub contact_sheet: Option<PathBuf>,
    #[command(flatten)]
    pub settings: Settings,
    /// Print the plan (factorization, sizes, memory per stage); with -o or --contact-sheet, then
    /// render as well, else exit without rendering.
    #[arg(long)]
    pub print_plan: bool,
    /// With --print-plan: JSON instead of text (one object; an array of them for several frames).
    #[arg(long)]
    pub json: bool,
    /// No progress bar or summary.
    #[arg(short, long)]
    pub quiet: bool,
}

/// What is rendered: a `.fvs` file or an exact function.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    File(PathBuf),
    /// `render::analytic::by_name`, sampled where fv-prep with this border would sample.
    Analytic {
        name: String,
        border: usize,
    },
}

/// `--print-plan` and its format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanFormat {
    Text,
    Json,
}

/// A validated fv-render run.
#[derive(Clone, Debug)]
pub struct RenderConfig {
    pub source: SourceSpec,
    pub frames: Vec<Frame>,
    pub sheet: Option<PathBuf>,
    pub settings: Settings,
    pub print_plan: Option<PlanFormat>,
    /// Render after printing the plan (an output or a sheet was asked for).
    pub render: bool,
    /// Behind the contact sheet: the command line's background (a views file's frames may differ).
    pub sheet_background: [f64; 3],
    pub quiet: bool,
}

impl RenderConfig {
    pub fn new(a: RenderArgs) -> Result<RenderConfig> {
        let out = a.output.as_deref();
        // Checked even when a views file gives its own directions: a bad command line is an error.
        let base = Frame::new("view", a.frame.clone(), a.output.clone())?;
        let need_output = a.contact_sheet.is_none() && !a.print_plan;
        let frames = match (a.turntable, &a.views) {
            (Some(_), Some(_)) => return Err(Error::usage("give either --turntable or --views, not both")),
            (Some(n), None) => {
                if need_output && out.is_none() {
                    return Err(Error::usage(
                        "--turntable needs -o OUT.png (frames OUT_0000.png, …) or --contact-sheet",
                    ));
                }
                turntable(&base, n, out)?
            }
            (None, Some(v)) => frames_from_views(&a.frame, &read_views(v)?, out, need_output)?,
            (None, None) => {
                if need_output && out.is_none() {
                    return Err(Error::usage("-o OUT.png|OUT.exr is required"));
                }
                vec![base]
            }
        };
        if let Some(s) = &a.contact_sheet {
            if !is_ext(s, "png") {
                return Err(Error::usage(format!("--contact-sheet {}: must end in .png", s.display())));
            }
        }
        check_outputs(&frames, a.contact_sheet.as_deref())?;
        check_outputs_are_not_inputs(&a, &frames)?;
        if !a.settings.aov.is_empty() {
            if let Some(o) = frames.iter().filter_map(|f| f.output.as_ref()).find(|o| !is_ext(o, "exr")) {
                return Err(Error::usage(format!("--aov needs .exr outputs ({} is not)", o.display())));
            }
        }
        let source = match (a.volume, a.analytic) {
            (Some(_), Some(_)) => return Err(Error::usage("give a VOLUME.fvs or --analytic, not both")),
            (None, None) => return Err(Error::usage("a VOLUME.fvs (or --analytic NAME) is required")),
            (Some(p), None) => SourceSpec::File(p),
            (None, Some(name)) => SourceSpec::Analytic { name, border: a.analytic_border },
        };
        let print_plan = a.print_plan.then_some(if a.json { PlanFormat::Json } else { PlanFormat::Text });
        Ok(RenderConfig {
            source,
            frames,
            render: print_plan.is_none() || a.output.is_some() || a.contact_sheet.is_some(),
            sheet: a.contact_sheet,
            sheet_background: a.frame.background.unwrap_or([0.0; 3]),
            settings: a.settings,
            print_plan,
            quiet: a.quiet,
        })
    }
}

/// Before any work: no frame, `--views` output or contact sheet may be the volume, the `--views`
/// file or a transfer-function file (compared by file identity, `fv::guard`).
fn check_outputs_are_not_inputs(a: &RenderArgs, frames: &[Frame]) -> Result<()> {
    let mut inputs = crate::guard::InputFiles::default();
    if let Some(v) = &a.volume {
        inputs.add_file(v, "the input volume");
    }
    if let Some(v) = &a.views {
        inputs.add_file(v, "the --views file");
    }
    for f in frames.iter().filter(|f| f.tf().ends_with(".json")) {
        inputs.add_file(Path::new(f.tf()), "the transfer-function file");
    }
    for f in frames {
        if let Some(o) = &f.output {
            let flag = if frames.len() == 1 { "-o".to_string() } else { format!("output of frame {:?}", f.name) };
            crate::guard::check_output(o, &flag, &inputs)?;
        }
    }
    if let Some(s) = &a.contact_sheet {
        crate::guard::check_output(s, "--contact-sheet", &inputs)?;
    }
    Ok(())
}

/// An opened source: the file (validated and mapped) or the exact function.
pub enum Source {
    File(Fvs),
    Field(Box<dyn Field>),
}

/// A run ready to render: the source opened once, every frame planned, the sheet laid out.
pub struct Batch {
    pub config: RenderConfig,
    pub source: Source,
    pub geom: StoredGeom,
    /// Data range of the source (the transfer-function presets are placed on it).
    pub value_range: [f64; 2],
    pub plans: Vec<RenderPlan>,
    pub sheet: Option<SheetLayout>,
}

impl Batch {
    /// Opens the source and plans every frame, for this rank of `comm` (one process: the single
    /// rank). Everything view-independent is done here, once.
    pub fn open(config: RenderConfig, comm: &crate::dist::Comm) -> Result<Batch> {
        let (source, geom, value_range) = match &config.source {
            SourceSpec::File(p) => {
                let f = Fvs::open(p)?;
                let h = f.header();
                let (g, r) = (StoredGeom::from(h), [h.value_min, h.value_max]);
                (Source::File(f), g, r)
            }
            SourceSpec::Analytic { name, border } => {
                let field = render::analytic::by_name(name)?;
                let g = StoredGeom::like_prep(field.dims(), field.spacing(), *border);
                let r = render::analytic::value_range(field.as_ref());
                (Source::Field(field), g, r)
            }
        };
        let mem = config.settings.mem;
        // --lod crops a stored spectrum: an exact function renders at full resolution
        let lod = match (&source, config.settings.lod) {
            (Source::Field(_), crate::plan::LodChoice::Auto) => crate::plan::LodChoice::Level(0),
            (Source::Field(_), crate::plan::LodChoice::Level(l)) if l > 0 => {
                return Err(Error::usage(format!(
                    "--lod {l} crops a stored spectrum; --analytic renders the exact function"
                )))
            }
            (_, l) => l,
        };
        let plan_all = |mem: u64| -> Result<Vec<RenderPlan>> {
            config.frames.iter().map(|f| RenderPlan::with_lod(&geom, &config.settings.options(f, mem), lod)).collect()
        };
        // Plan every frame first, so a bad view fails before anything is rendered. The contact
        // sheet stays in memory throughout; under MPI, rank 0 also holds one frame received from
        // another rank (its bytes and the decoded image). The frames are planned with the rest
        // (the image does not depend on the budget, so every rank renders the same pixels).
        let mut plans = plan_all(mem)?;
        let frame_bytes = plans.iter().map(|p| p.width() as u64 * p.height() as u64 * 4 * 8).max().unwrap_or(0);
        let receive = if comm.size() > 1 && comm.is_root() { 2 * frame_bytes } else { 0 };
        let sheet = match &config.sheet {
            None => None,
            Some(_) => Some(SheetLayout::new(&plans.iter().map(|p| [p.width(), p.height()]).collect::<Vec<_>>())?),
        };
        let held = sheet.as_ref().map_or(0, |l| l.bytes()) + receive;
        if held > 0 {
            if held >= mem / 2 {
                let what = if sheet.is_some() { "contact sheet" } else { "a frame received from another rank" };
                return Err(Error::budget(what, held.saturating_mul(2), mem));
            }
            plans = plan_all(mem - held)?;
        }
        Ok(Batch { config, source, geom, value_range, plans, sheet })
    }

    pub fn len(&self) -> usize {
        self.plans.len()
    }
    pub fn is_empty(&self) -> bool {
        self.plans.is_empty()
    }

    /// The look of frame `i`.
    pub fn appearance(&self, i: usize) -> Result<Appearance> {
        self.config.frames[i].appearance(self.value_range)
    }

    /// Renders frame `i` (in the calling thread pool).
    pub fn render(&self, i: usize) -> Result<(Planes, RenderReport)> {
        let (plan, quiet) = (&self.plans[i], self.config.quiet);
        let look = self.appearance(i)?;
        match &self.source {
            Source::File(f) => {
                let scratch = self.config.settings.scratch.clone().unwrap_or_else(std::env::temp_dir);
                render::render_file(f, plan, &look, &scratch, quiet)
            }
            Source::Field(field) => render::render_field(field.as_ref(), plan, &look, self.value_range, quiet),
        }
    }

    /// Writes frame `i`'s image to its output, if it has one.
    pub fn write(&self, i: usize, img: &Planes) -> Result<()> {
        match &self.config.frames[i].output {
            Some(out) => render::write_output(out, img, &self.appearance(i)?, self.config.settings.png16),
            None => Ok(()),
        }
    }

    /// An empty contact sheet, when one is asked for.
    pub fn new_sheet(&self) -> Result<Option<Planes>> {
        self.sheet.as_ref().map(|l| l.new_image()).transpose()
    }

    /// Pastes frame `i` into the sheet.
    pub fn paste(&self, sheet: &mut Planes, i: usize, img: &Planes) -> Result<()> {
        match &self.sheet {
            Some(l) => l.paste(sheet, i, img),
            None => Err(Error::usage("no contact sheet was asked for")),
        }
    }

    /// Writes the contact sheet to its path.
    pub fn write_sheet(&self, sheet: &Planes) -> Result<()> {
        let path = self.config.sheet.as_deref().ok_or_else(|| Error::usage("no contact sheet was asked for"))?;
        let bg = self.config.sheet_background.map(|v| v as f32);
        render::film::write_png(path, sheet, bg, self.config.settings.png16)
    }

    /// Predicted bytes of spectrum the K stage of each frame reads (None for an exact function).
    pub fn bytes_read(&self) -> Vec<Option<u64>> {
        self.plans
            .iter()
            .map(|p| match &self.source {
                Source::File(f) => Some(predicted_bytes_read(f, p)),
                Source::Field(_) => None,
            })
            .collect()
    }

    /// The plans as `--print-plan` prints them.
    pub fn describe(&self, format: PlanFormat) -> Result<String> {
        let bytes = self.bytes_read();
        let frames = &self.config.frames;
        match format {
            PlanFormat::Json => {
                let list = frames
                    .iter()
                    .zip(&self.plans)
                    .zip(&bytes)
                    .map(|((f, p), b)| plan_json(f, p, *b))
                    .collect::<Result<Vec<_>>>()?;
                let v = match <[_; 1]>::try_from(list) {
                    Ok([one]) => one,
                    Err(list) => serde_json::Value::Array(list),
                };
                let text = serde_json::to_string_pretty(&v).map_err(|e| Error::usage(e.to_string()))?;
                Ok(text + "\n")
            }
            PlanFormat::Text => {
                let file_bytes = match &self.source {
                    Source::File(f) => Some(f.file_len()),
                    Source::Field(_) => None,
                };
                let mut s = match &self.source {
                    Source::File(f) => {
                        let h = f.header();
                        format!(
                            "stored: {:?} of the input {:?} at border {:?}, border fill {}\n",
                            h.dims,
                            h.dims_orig,
                            h.border,
                            h.fill.name()
                        )
                    }
                    Source::Field(_) => String::new(),
                };
                s.extend(frames.iter().zip(&self.plans).zip(&bytes).map(|((f, p), b)| plan_text(f, p, *b, file_bytes)));
                if let (Some(p), Some(l)) = (&self.config.sheet, &self.sheet) {
                    s.push_str(&format!(
                        "contact sheet {}: {}×{} cells of {}×{}, {}×{} pixels\n",
                        p.display(),
                        l.cols,
                        l.rows,
                        l.cell_w,
                        l.cell_h,
                        l.width,
                        l.height
                    ));
                }
                Ok(s)
            }
        }
    }
}

/// The plan as JSON, with what the plan itself leaves out: the frame, the camera and the bytes read.
fn plan_json(f: &Frame, plan: &RenderPlan, bytes_read: Option<u64>) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(plan).map_err(|e| Error::usage(e.to_string()))?;
    if let serde_json::Value::Object(m) = &mut v {
        let c = plan.cam();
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
    let c = plan.cam();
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
            crate::util::format_bytes(b),
            crate::util::format_bytes(t)
        )),
        _ => s.push_str("bytes read: none (analytic field)\n"),
    }
    s
}

/// A rendered frame as bytes, for sending it to the rank that writes it (`dist::for_each_frame`):
/// width, height, channel count, then each channel's name and its f32 samples, little endian.
pub fn frame_to_bytes(img: &Planes) -> Vec<u8> {
    let mut v = Vec::with_capacity(24 + img.ch.iter().map(|c| c.len() * 4 + 16).sum::<usize>());
    for n in [img.w, img.h, img.ch.len()] {
        v.extend_from_slice(&(n as u64).to_le_bytes());
    }
    for (name, c) in img.names.iter().zip(&img.ch) {
        v.extend_from_slice(&(name.len() as u64).to_le_bytes());
        v.extend_from_slice(name.as_bytes());
        v.extend_from_slice(bytemuck::cast_slice(c));
    }
    v
}

/// The inverse of [`frame_to_bytes`]; a malformed message is an error, not a panic.
pub fn frame_from_bytes(b: &[u8]) -> Result<Planes> {
    let bad = || Error::usage("dist: malformed frame message");
    let mut pos = 0usize;
    let mut take = |n: usize| -> Result<&[u8]> {
        let s = b.get(pos..pos.checked_add(n).ok_or_else(bad)?).ok_or_else(bad)?;
        pos += n;
        Ok(s)
    };
    let mut num = || -> Result<usize> { Ok(u64::from_le_bytes(take(8)?.try_into().map_err(|_| bad())?) as usize) };
    let (w, h, nch) = (num()?, num()?, num()?);
    let n = w.checked_mul(h).filter(|n| n.checked_mul(4 * nch.max(1)).is_some_and(|t| t <= b.len())).ok_or_else(bad)?;
    let mut names = Vec::with_capacity(nch);
    let mut ch = Vec::with_capacity(nch);
    for _ in 0..nch {
        let len = u64::from_le_bytes(take(8)?.try_into().map_err(|_| bad())?) as usize;
        names.push(String::from_utf8(take(len)?.to_vec()).map_err(|_| bad())?);
        let s = take(n.checked_mul(4).ok_or_else(bad)?)?;
        ch.push(s.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4"))).collect());
    }
    if pos != b.len() {
        return Err(bad());
    }
    let img = Planes { w, h, names, ch };
    img.validate(Path::new("frame"))?;
    Ok(img)
}

/// Bytes of stored spectrum the K stage of `plan` reads from `fvs` (the K-stage recipe's own
/// prediction, from the very boxes it reads).
pub fn predicted_bytes_read(fvs: &Fvs, plan: &RenderPlan) -> u64 {
    plan.k_stage().predicted_bytes_read(fvs)
}

#[cfg(test)]
mod tests;

/// fv-render's single frame on several ranks: [`render::dist::render_frame`] of the batch's one frame; rank 0
/// writes it (and pastes it into the contact sheet, if any) and reports.
pub fn render_batch_frame(comm: &crate::dist::Comm, batch: &Batch, mut sheet: Option<&mut Planes>) -> Result<()> {
    let t = std::time::Instant::now();
    let plan = &batch.plans[0];
    // A transfer-function file one rank cannot read ends every rank here.
    let look = comm.check(batch.appearance(0))?;
    let scratch = batch.config.settings.scratch.clone().unwrap_or_else(std::env::temp_dir);
    let input = match &batch.source {
        Source::File(f) => render::Input::File { fvs: f, scratch: &scratch },
        Source::Field(field) => render::Input::Field { field: field.as_ref(), range: batch.value_range },
    };
    let quiet = batch.config.quiet;
    let rep = render::dist::render_frame(comm, plan, input, &look, quiet, &mut |img| {
        batch.write(0, &img)?;
        match sheet.as_mut() {
            Some(s) => batch.paste(s, 0, &img),
            None => Ok(()),
        }
    })?;
    if comm.is_root() && !quiet {
        let f = &batch.config.frames[0];
        let rows: Vec<String> = rep.rows.iter().map(|r| format!("{}..{}", r.start, r.end)).collect();
        eprintln!(
            "fv-render: {} ({}x{}) on {} ranks ({}) by accumulator rows [{}], rank 0: K stage {:.3}s, slices {:.3}s; \
             {} sent by all ranks (predicted {}); {:.3}s",
            f.output.as_ref().map(|o| o.display().to_string()).unwrap_or_else(|| format!("frame {}", f.name)),
            plan.width(),
            plan.height(),
            comm.size(),
            comm.transport_name(),
            rows.join(", "),
            rep.report.seconds_k_stage,
            rep.report.seconds_slices,
            crate::util::format_bytes(rep.bytes_sent.iter().sum()),
            crate::util::format_bytes(rep.bytes_predicted),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
