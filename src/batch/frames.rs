//! The frames of a batch: the per-frame options ([`FrameArgs`], the same fields on the command
//! line and in a `--views` file), one resolved [`Frame`] per image, a `--turntable` around the up
//! axis, the `--views` JSON file, and the checks on output names.

use crate::presets::ViewPreset;
use crate::render::shade::Shading;
use crate::render::tf::TransferFunction;
use crate::render::Appearance;
use crate::view::{Projection, ViewSpec};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Most frames one batch accepts (a guard against a typo such as `--turntable 3600000`).
pub const MAX_FRAMES: usize = 10_000;

/// Defaults of the per-frame options (what the command line uses when a flag is absent).
pub const DEFAULT_DIR: [f64; 3] = [0.0, 1.0, 0.0];
pub const DEFAULT_ZOOM: f64 = 1.0;
pub const DEFAULT_STEP: f64 = 0.5;
pub const DEFAULT_TF: &str = "grey";

/// Parses `X,Y,Z` (three finite numbers).
pub fn parse_vec3(s: &str) -> std::result::Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| "expected three numbers X,Y,Z".to_string())?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err("expected three finite numbers X,Y,Z".into()),
    }
}

/// An image size in pixels, `WxH` on the command line, `"WxH"` or `[w, h]` in a views file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageSize(pub [usize; 2]);

/// Parses `WxH` (both positive integers).
pub fn parse_image_size(s: &str) -> std::result::Result<ImageSize, String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or("expected WxH, e.g. 512x512")?;
    let p = |t: &str| t.trim().parse::<usize>().map_err(|_| "expected WxH with positive integers".to_string());
    ImageSize::new([p(w)?, p(h)?])
}

impl ImageSize {
    pub fn new(wh: [usize; 2]) -> std::result::Result<ImageSize, String> {
        if wh[0] == 0 || wh[1] == 0 {
            return Err("the image is empty".into());
        }
        Ok(ImageSize(wh))
    }
}

impl<'de> serde::Deserialize<'de> for ImageSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Spec {
            Text(String),
            Pair([usize; 2]),
        }
        let spec = Spec::deserialize(d).map_err(|_| serde::de::Error::custom("size: expected \"WxH\" or [w, h]"))?;
        match spec {
            Spec::Text(t) => parse_image_size(&t).map_err(|e| format!("size {t:?}: {e}")),
            Spec::Pair(p) => ImageSize::new(p).map_err(|e| format!("size {p:?}: {e}")),
        }
        .map_err(serde::de::Error::custom)
    }
}

fn on_off() -> impl clap::builder::TypedValueParser<Value = bool> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(["on", "off"]).map(|s| s == "on")
}

/// The options of one frame. The command line gives them to every frame; an entry of a `--views`
/// file has the same fields (docs/FORMATS.md) and overrides the command line's. Absent means the
/// default (the `DEFAULT_*` constants). A new per-frame option is a field here, one line in
/// [`FrameArgs::over`] (the compiler asks for it) and its use in [`Frame`].
#[derive(clap::Args, serde::Deserialize, Clone, Debug, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FrameArgs {
    /// Anatomical view preset (anterior, posterior, left, right, superior, inferior): direction and
    /// up assuming the voxel axes are LPS (x → patient left, y → posterior, z → superior).
    #[arg(long, value_name = "PRESET", ignore_case = true)]
    pub view: Option<ViewPreset>,
    /// Direction the camera looks along, in the volume's index/object space (x, y, z = the file's
    /// voxel axes i, j, k); default 0,1,0 with +z up.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_vec3)]
    pub view_dir: Option<[f64; 3]>,
    /// Camera azimuth in degrees (with --elevation): the camera sits at (cos e·cos a, cos e·sin a, sin e) from the centre.
    #[arg(long, allow_hyphen_values = true)]
    pub azimuth: Option<f64>,
    #[arg(long, allow_hyphen_values = true)]
    pub elevation: Option<f64>,
    /// Up hint (default +z, or +y when the view is parallel to z).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_vec3)]
    pub up: Option<[f64; 3]>,
    /// Look-at point in world units (default: the centre of the box of voxel centres).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_vec3)]
    pub center: Option<[f64; 3]>,
    /// Pixels per voxel of the smallest spacing (default 1).
    #[arg(long, allow_hyphen_values = true)]
    pub zoom: Option<f64>,
    /// Image size WxH (default: the smallest image holding the whole volume).
    #[arg(long, value_name = "WxH", value_parser = parse_image_size)]
    pub size: Option<ImageSize>,
    /// Distance between samples along a ray, in units of the smallest spacing (default 0.5).
    #[arg(long, allow_hyphen_values = true)]
    pub step: Option<f64>,
    /// Transfer function: a preset (ct-bone, ct-skin, mri, grey) or a JSON file (docs/TF.md);
    /// default grey.
    #[arg(long)]
    pub tf: Option<String>,
    /// Render the shaded first crossing of this density (the Marschner–Lobb test mode).
    #[arg(long, allow_hyphen_values = true)]
    pub iso: Option<f64>,
    /// Blinn–Phong shading with a headlight, gradients from the derivative theorem (default on).
    #[arg(long, value_name = "on|off", value_parser = on_off())]
    pub shading: Option<bool>,
    /// Background colour behind the volume in PNG output (linear RGB 0..1; default 0,0,0).
    #[arg(long, value_name = "R,G,B", allow_hyphen_values = true, value_parser = parse_vec3)]
    pub background: Option<[f64; 3]>,
    /// Perspective camera with this vertical field of view in degrees: the eye sits behind the
    /// look-at point along the view direction, so that the image plane through it spans the view.
    #[arg(long, value_name = "FOV_DEG")]
    pub perspective: Option<f64>,
    /// Perspective camera with the eye at this world point, looking at --center (default the
    /// volume's centre); the field of view follows from the distance, the zoom and the size.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_vec3)]
    pub eye: Option<[f64; 3]>,
}

impl FrameArgs {
    /// True when any of the (mutually exclusive) ways of giving the direction is used.
    fn gives_direction(&self) -> bool {
        self.view.is_some()
            || self.view_dir.is_some()
            || self.azimuth.is_some()
            || self.elevation.is_some()
            || self.eye.is_some()
    }

    /// These options over `base`: each field given here wins. A direction given here replaces the
    /// base's direction and its up (a preset brings its own up; `up` here still overrides it).
    pub fn over(&self, base: &FrameArgs) -> FrameArgs {
        let own = self.gives_direction();
        let dir = if own { self } else { base };
        FrameArgs {
            view: dir.view,
            view_dir: dir.view_dir,
            azimuth: dir.azimuth,
            elevation: dir.elevation,
            up: if own { self.up } else { self.up.or(base.up) },
            center: self.center.or(base.center),
            zoom: self.zoom.or(base.zoom),
            size: self.size.or(base.size),
            step: self.step.or(base.step),
            tf: self.tf.clone().or_else(|| base.tf.clone()),
            iso: self.iso.or(base.iso),
            shading: self.shading.or(base.shading),
            background: self.background.or(base.background),
            // the eye is a way of giving the direction; a perspective angle is not
            eye: dir.eye,
            perspective: self.perspective.or(base.perspective),
        }
    }

    /// How rays leave the camera: `--perspective` or `--eye` (not both), else orthographic.
    pub fn projection(&self) -> Result<Projection> {
        match (self.perspective, self.eye) {
            (Some(_), Some(_)) => Err(Error::usage("give --perspective FOV or --eye X,Y,Z, not both")),
            (Some(fov), None) => Ok(Projection::Perspective { fov_deg: fov }),
            (None, Some(eye)) => Ok(Projection::Eye { eye }),
            (None, None) => Ok(Projection::Orthographic),
        }
    }

    /// The view direction and the preset's up, from the one way it is given; `None` when none is.
    pub fn direction(&self) -> Result<Option<([f64; 3], Option<[f64; 3]>)>> {
        let angles = self.azimuth.is_some() || self.elevation.is_some();
        let given = self.view.is_some() as u8 + self.view_dir.is_some() as u8 + angles as u8 + self.eye.is_some() as u8;
        if given > 1 {
            return Err(Error::usage("give only one of --view, --view-dir, --azimuth/--elevation or --eye"));
        }
        if let Some(p) = self.view {
            let (d, u) = p.dir_up_lps();
            return Ok(Some((d, Some(u))));
        }
        if let Some(d) = self.view_dir {
            return Ok(Some((d, None)));
        }
        if angles {
            let (a, e) = (self.azimuth.unwrap_or(0.0), self.elevation.unwrap_or(0.0));
            if !(a.is_finite() && e.is_finite()) {
                return Err(Error::usage("--azimuth/--elevation must be finite"));
            }
            return Ok(Some((ViewSpec::dir_from_angles(a, e), None)));
        }
        Ok(None)
    }
}

/// One image to render: its options resolved (the direction and up explicit, so that a turntable
/// can turn them) and where it goes.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Name (view name, or the frame number of a turntable).
    pub name: String,
    pub dir: [f64; 3],
    pub up: Option<[f64; 3]>,
    /// Everything else (the direction fields are resolved into `dir` and `up`).
    pub args: FrameArgs,
    /// None: the frame only goes into the contact sheet.
    pub output: Option<PathBuf>,
}

impl Frame {
    pub fn new(name: impl Into<String>, args: FrameArgs, output: Option<PathBuf>) -> Result<Frame> {
        let name = name.into();
        let (dir, preset_up) = args.direction()?.unwrap_or((DEFAULT_DIR, None));
        args.projection()?;
        if let Some(iso) = args.iso {
            if !iso.is_finite() {
                return Err(Error::usage(format!("--iso of {name:?} must be finite")));
            }
        }
        Ok(Frame { name, dir, up: args.up.or(preset_up), args, output })
    }

    /// The camera request (checked by `view::Camera::new`).
    pub fn view(&self) -> ViewSpec {
        ViewSpec {
            dir: self.dir,
            up: self.up,
            center: self.args.center,
            zoom: self.args.zoom.unwrap_or(DEFAULT_ZOOM),
            size: self.args.size.map(|s| s.0),
            // validated in Frame::new
            projection: self.args.projection().unwrap_or(Projection::Orthographic),
        }
    }
    pub fn step(&self) -> f64 {
        self.args.step.unwrap_or(DEFAULT_STEP)
    }
    pub fn shading(&self) -> bool {
        self.args.shading.unwrap_or(true)
    }
    pub fn tf(&self) -> &str {
        self.args.tf.as_deref().unwrap_or(DEFAULT_TF)
    }
    pub fn background(&self) -> [f64; 3] {
        self.args.background.unwrap_or([0.0; 3])
    }

    /// How the frame looks, for a volume whose values span `value_range` (the transfer-function
    /// presets are placed on it). An iso-surface takes the transfer function's colour at the iso
    /// value, except with the default `grey` ramp, whose dark low end would hide it: white then.
    pub fn appearance(&self, value_range: [f64; 2]) -> Result<Appearance> {
        let name = self.tf();
        let tf = if name.ends_with(".json") {
            TransferFunction::from_json_file(Path::new(name))?
        } else {
            TransferFunction::preset(name, value_range[0], value_range[1])?
        };
        let iso_rgb = match self.args.iso {
            Some(iso) if name != "grey" => {
                let c = tf.eval(iso as f32);
                [c[0], c[1], c[2]]
            }
            _ => [1.0; 3],
        };
        Ok(Appearance {
            tf,
            shading: self.shading().then(Shading::default),
            background: self.background().map(|v| v as f32),
            iso_rgb,
        })
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Rotates `v` by `angle` radians about the unit-normalised `axis` (right-handed, Rodrigues).
pub fn rotate_about(v: [f64; 3], axis: [f64; 3], angle: f64) -> [f64; 3] {
    let n = norm(axis);
    let k = [axis[0] / n, axis[1] / n, axis[2] / n];
    let (s, c) = angle.sin_cos();
    let kv = cross(k, v);
    let kd = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    std::array::from_fn(|i| v[i] * c + kv[i] * s + k[i] * kd * (1.0 - c))
}

/// `base` with `_suffix` appended to the file stem: `out.png` + `0003` → `out_0003.png`.
pub fn suffixed_path(base: &Path, suffix: &str) -> PathBuf {
    let stem = base.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = match base.extension() {
        Some(e) => format!("{stem}_{suffix}.{}", e.to_string_lossy()),
        None => format!("{stem}_{suffix}"),
    };
    base.with_file_name(name)
}

/// Frame number with at least 4 digits, more when `n` needs them (so names sort).
pub fn frame_number(i: usize, n: usize) -> String {
    let width = n.saturating_sub(1).to_string().len().max(4);
    format!("{i:0width$}")
}

/// `n` frames around the up axis: frame f looks along `base.dir` rotated by 360°·f/n about the
/// up vector (the given one, or the camera's default for the starting view), which stays fixed.
/// Outputs are `-o` with `_0000`, `_0001`, … appended to the stem (None without `-o`).
pub fn turntable(base: &Frame, n: usize, out: Option<&Path>) -> Result<Vec<Frame>> {
    if n == 0 || n > MAX_FRAMES {
        return Err(Error::usage(format!("--turntable {n}: expected 1..={MAX_FRAMES} frames")));
    }
    if base.args.eye.is_some() {
        return Err(Error::usage("--turntable turns the view direction; --eye fixes it (use --perspective FOV)"));
    }
    if !(base.dir.iter().all(|v| v.is_finite()) && norm(base.dir) > 1e-12) {
        return Err(Error::usage(format!("view direction {:?} must be a finite non-zero vector", base.dir)));
    }
    let up = base.up.unwrap_or_else(|| crate::view::default_up(base.dir));
    if !(up.iter().all(|v| v.is_finite()) && norm(up) > 1e-12) {
        return Err(Error::usage(format!("--up {up:?} must be a finite non-zero vector")));
    }
    Ok((0..n)
        .map(|f| {
            let angle = 2.0 * std::f64::consts::PI * f as f64 / n as f64;
            let num = frame_number(f, n);
            Frame {
                name: num.clone(),
                dir: rotate_about(base.dir, up, angle),
                up: Some(up),
                output: out.map(|o| suffixed_path(o, &num)),
                ..base.clone()
            }
        })
        .collect())
}

/// One entry of a `--views` file (docs/FORMATS.md, "Batch rendering"): a name, an optional output
/// and the frame options, which override the command line's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ViewEntry {
    pub name: String,
    pub output: Option<PathBuf>,
    pub args: FrameArgs,
}

/// Parses a `--views` file's text (`source` names it in errors): a JSON array of view objects, or
/// an object `{"views": [...]}`. Names must be non-empty, unique and usable in a file name.
pub fn parse_views(source: &Path, text: &str) -> Result<Vec<ViewEntry>> {
    // Parsed in steps so that an error names the entry and the field.
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| Error::invalid(source, format!("views file: {e}")))?;
    let list = match value {
        serde_json::Value::Array(a) => a,
        serde_json::Value::Object(mut o) if o.len() == 1 && o.contains_key("views") => match o.remove("views") {
            Some(serde_json::Value::Array(a)) => a,
            _ => return Err(Error::invalid(source, "views file: \"views\" must be a list")),
        },
        _ => return Err(Error::invalid(source, "views file: expected a list of views or {\"views\": [...]}")),
    };
    let views = list
        .into_iter()
        .enumerate()
        .map(|(i, v)| view_entry(v).map_err(|e| Error::invalid(source, format!("views file: view #{}: {e}", i + 1))))
        .collect::<Result<Vec<_>>>()?;
    if views.is_empty() {
        return Err(Error::invalid(source, "views file: the list of views is empty"));
    }
    if views.len() > MAX_FRAMES {
        return Err(Error::invalid(source, format!("views file: {} views (at most {MAX_FRAMES})", views.len())));
    }
    let mut seen = std::collections::HashSet::new();
    for v in &views {
        let bad_name = v.name.is_empty()
            || v.name.chars().any(|c| c == '/' || c == '\\' || c.is_control())
            || v.name.starts_with('.');
        if bad_name {
            return Err(Error::invalid(
                source,
                format!(
                    "views file: view name {:?} must be non-empty, not start with '.', and have no / or \\",
                    v.name
                ),
            ));
        }
        if !seen.insert(v.name.as_str()) {
            return Err(Error::invalid(source, format!("views file: view name {:?} appears twice", v.name)));
        }
    }
    Ok(views)
}

/// One view object: `name` and `output` taken out, the rest read as [`FrameArgs`].
fn view_entry(v: serde_json::Value) -> std::result::Result<ViewEntry, String> {
    let serde_json::Value::Object(mut o) = v else {
        return Err("expected an object with a \"name\"".into());
    };
    let name = match o.remove("name") {
        Some(serde_json::Value::String(s)) => s,
        Some(other) => return Err(format!("name {other}: expected a string")),
        None => return Err("missing field `name`".into()),
    };
    let output = match o.remove("output") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::String(s)) => Some(PathBuf::from(s)),
        Some(other) => return Err(format!("output {other}: expected a file name")),
    };
    let args = serde_json::from_value(serde_json::Value::Object(o)).map_err(|e| e.to_string())?;
    Ok(ViewEntry { name, output, args })
}

/// Reads and parses a `--views` file.
pub fn read_views(path: &Path) -> Result<Vec<ViewEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_views(path, &text)
}

/// One frame per view entry, the entry's options over `base` (the command line's). Output: the
/// entry's `output`, else `-o` with `_NAME` appended to the stem, else none (contact sheet only;
/// an error when there is no sheet either, `need_output`).
pub fn frames_from_views(
    base: &FrameArgs,
    views: &[ViewEntry],
    out: Option<&Path>,
    need_output: bool,
) -> Result<Vec<Frame>> {
    views
        .iter()
        .map(|v| {
            let ctx = |e: Error| Error::usage(format!("view {:?}: {e}", v.name));
            let output = match (&v.output, out) {
                (Some(o), _) => Some(o.clone()),
                (None, Some(o)) => Some(suffixed_path(o, &v.name)),
                (None, None) if need_output => {
                    return Err(ctx(Error::usage("no output: give \"output\", -o or --contact-sheet")))
                }
                (None, None) => None,
            };
            Frame::new(v.name.clone(), v.args.over(base), output).map_err(ctx)
        })
        .collect()
}

/// Checks that every output is `.png` or `.exr` and that no two frames write the same file (and
/// none writes the contact sheet).
pub fn check_outputs(frames: &[Frame], sheet: Option<&Path>) -> Result<()> {
    let mut seen = std::collections::HashMap::new();
    if let Some(s) = sheet {
        seen.insert(s.to_path_buf(), "the contact sheet".to_string());
    }
    for f in frames {
        if let Some(o) = &f.output {
            if !(is_ext(o, "png") || is_ext(o, "exr")) {
                return Err(Error::usage(format!("{}: output of {:?} must end in .png or .exr", o.display(), f.name)));
            }
            if let Some(prev) = seen.insert(o.clone(), format!("frame {:?}", f.name)) {
                return Err(Error::usage(format!("{}: written by both {prev} and frame {:?}", o.display(), f.name)));
            }
        }
    }
    Ok(())
}

/// True when `p` ends in `.ext` (any case).
pub fn is_ext(p: &Path, ext: &str) -> bool {
    p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}
