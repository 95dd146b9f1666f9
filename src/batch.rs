//! Batch rendering helpers for `fv-render` (pure parsing and planning, no rendering). Consumes the
//! command-line view options, a `--views` JSON file or a `--turntable` count; produces the list of
//! [`Frame`]s one process renders from one opened `.fvs`, the output file names, the layout of a
//! contact sheet (and the pasting of frames into it), the anatomical view presets, and the bytes
//! of spectrum a plan reads.
//!
//! Orientation: the `.fvs` file does not record the patient frame, so the presets of [`ViewPreset`]
//! are defined in the volume's index/object space under the common LPS-like convention
//! (x → patient left, y → posterior, z → superior). [`preset_for_axes`] maps a preset into index
//! space for a known frame (fv-prep prints that suggestion when the file's frame is not identity).

use crate::plan::RenderPlan;
use crate::render::film::Planes;
use crate::store::Fvs;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Named anatomical views, in LPS: the camera sits on the named side of the patient and looks
/// across the volume toward the opposite side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewPreset {
    Anterior,
    Posterior,
    Left,
    Right,
    Superior,
    Inferior,
}

pub const PRESET_NAMES: &str = "anterior, posterior, left, right, superior, inferior";

impl ViewPreset {
    pub fn from_name(s: &str) -> Option<ViewPreset> {
        use ViewPreset::*;
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "anterior" | "front" => Anterior,
            "posterior" | "back" => Posterior,
            "left" => Left,
            "right" => Right,
            "superior" | "top" => Superior,
            "inferior" | "bottom" => Inferior,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            ViewPreset::Anterior => "anterior",
            ViewPreset::Posterior => "posterior",
            ViewPreset::Left => "left",
            ViewPreset::Right => "right",
            ViewPreset::Superior => "superior",
            ViewPreset::Inferior => "inferior",
        }
    }

    /// (view direction, up) in LPS. Side views keep superior up; the axial views put anterior up
    /// (the radiological habit), so every preset is a non-mirrored picture of the patient.
    pub fn dir_up_lps(self) -> ([f64; 3], [f64; 3]) {
        match self {
            // Camera in front of the face (−y) looking toward +y (posterior).
            ViewPreset::Anterior => ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            ViewPreset::Posterior => ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
            // Camera on the patient's left (+x) looking toward −x.
            ViewPreset::Left => ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            ViewPreset::Right => ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            // Camera above the head looking down (−z), anterior (−y) up.
            ViewPreset::Superior => ([0.0, 0.0, -1.0], [0.0, -1.0, 0.0]),
            ViewPreset::Inferior => ([0.0, 0.0, 1.0], [0.0, -1.0, 0.0]),
        }
    }
}

/// The preset's (direction, up) in index space for a volume whose index axes point along
/// `axes[a]` (unit LPS vectors, as `volume::formats::Orientation::axes`): the components of the
/// LPS vectors on the index axes (the axes are orthonormal for every reader).
pub fn preset_for_axes(p: ViewPreset, axes: &[[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
    let (d, u) = p.dir_up_lps();
    let to_index = |v: [f64; 3]| -> [f64; 3] {
        std::array::from_fn(|a| {
            let c = axes[a][0] * v[0] + axes[a][1] * v[1] + axes[a][2] * v[2];
            // Tidy round-off so suggestions print as 0, ±1.
            if c.abs() < 1e-12 {
                0.0
            } else {
                c
            }
        })
    };
    (to_index(d), to_index(u))
}

/// True when `axes` is the identity (within 1e-6): the presets are then exact.
pub fn is_identity(axes: &[[f64; 3]; 3]) -> bool {
    (0..3).all(|a| (0..3).all(|b| (axes[a][b] - if a == b { 1.0 } else { 0.0 }).abs() < 1e-6))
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

/// One image to render: the camera and look of one frame and where it goes.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Name (view name, or the frame number of a turntable).
    pub name: String,
    pub dir: [f64; 3],
    pub up: Option<[f64; 3]>,
    pub center: Option<[f64; 3]>,
    pub zoom: f64,
    pub size: Option<[usize; 2]>,
    pub step: f64,
    pub tf: String,
    pub iso: Option<f64>,
    pub shading: bool,
    pub background: [f64; 3],
    /// None: the frame only goes into the contact sheet.
    pub output: Option<PathBuf>,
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

/// Most frames one batch accepts (a guard against a typo such as `--turntable 3600000`).
pub const MAX_FRAMES: usize = 10_000;

/// `n` frames around the up axis: frame f looks along `base.dir` rotated by 360°·f/n about the
/// up vector (the given one, or the camera's default for the starting view), which stays fixed.
/// Outputs are `-o` with `_0000`, `_0001`, … appended to the stem (None without `-o`).
pub fn turntable(base: &Frame, n: usize, out: Option<&Path>) -> Result<Vec<Frame>> {
    if n == 0 || n > MAX_FRAMES {
        return Err(Error::usage(format!("--turntable {n}: expected 1..={MAX_FRAMES} frames")));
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

/// `--size` in a views file: `"512x384"` or `[512, 384]`.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(untagged)]
pub enum SizeSpec {
    Text(String),
    Pair([usize; 2]),
}

/// One entry of a `--views` file (docs/FORMATS.md, "Batch rendering"). Absent fields take the
/// command line's values.
#[derive(Clone, Debug, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewEntry {
    pub name: String,
    pub view: Option<String>,
    pub view_dir: Option<[f64; 3]>,
    pub azimuth: Option<f64>,
    pub elevation: Option<f64>,
    pub up: Option<[f64; 3]>,
    pub center: Option<[f64; 3]>,
    pub zoom: Option<f64>,
    pub size: Option<SizeSpec>,
    pub step: Option<f64>,
    pub tf: Option<String>,
    pub iso: Option<f64>,
    pub shading: Option<bool>,
    pub background: Option<[f64; 3]>,
    pub output: Option<PathBuf>,
}

/// Parses `WxH` (both positive).
pub fn parse_size(flag: &str, s: &str) -> Result<[usize; 2]> {
    let (w, h) =
        s.split_once(['x', 'X']).ok_or_else(|| Error::usage(format!("{flag} {s}: expected WxH, e.g. 512x512")))?;
    let p = |t: &str| {
        t.trim().parse::<usize>().map_err(|_| Error::usage(format!("{flag} {s}: expected WxH with positive integers")))
    };
    let (w, h) = (p(w)?, p(h)?);
    if w == 0 || h == 0 {
        return Err(Error::usage(format!("{flag} {s}: the image is empty")));
    }
    Ok([w, h])
}

/// The view direction from the mutually exclusive ways of giving it; `None` when none is given.
/// Returns (direction, preset up).
pub fn view_direction(
    preset: Option<&str>,
    view_dir: Option<[f64; 3]>,
    azimuth: Option<f64>,
    elevation: Option<f64>,
) -> Result<Option<([f64; 3], Option<[f64; 3]>)>> {
    let angles = azimuth.is_some() || elevation.is_some();
    let given = preset.is_some() as u8 + view_dir.is_some() as u8 + angles as u8;
    if given > 1 {
        return Err(Error::usage("give only one of --view, --view-dir or --azimuth/--elevation"));
    }
    if let Some(p) = preset {
        let p = ViewPreset::from_name(p)
            .ok_or_else(|| Error::usage(format!("--view {p}: expected one of {PRESET_NAMES}")))?;
        let (d, u) = p.dir_up_lps();
        return Ok(Some((d, Some(u))));
    }
    if let Some(d) = view_dir {
        return Ok(Some((d, None)));
    }
    if angles {
        for a in [azimuth, elevation].into_iter().flatten() {
            if !a.is_finite() {
                return Err(Error::usage("--azimuth/--elevation must be finite"));
            }
        }
        let d = crate::view::ViewSpec::dir_from_angles(azimuth.unwrap_or(0.0), elevation.unwrap_or(0.0));
        return Ok(Some((d, None)));
    }
    Ok(None)
}

/// Parses a `--views` file's text (`source` names it in errors): a JSON array of [`ViewEntry`],
/// or an object `{"views": [...]}`. Names must be non-empty, unique and usable in a file name.
pub fn parse_views(source: &Path, text: &str) -> Result<Vec<ViewEntry>> {
    // Parsed in two steps so an error names the entry and the field (serde's untagged enums don't).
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
        .map(|(i, v)| {
            serde_json::from_value::<ViewEntry>(v)
                .map_err(|e| Error::invalid(source, format!("views file: view #{}: {e}", i + 1)))
        })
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

/// Reads and parses a `--views` file.
pub fn read_views(path: &Path) -> Result<Vec<ViewEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_views(path, &text)
}

/// One frame per view entry, the entry's fields over `base` (the command line). Output: the
/// entry's `output`, else `-o` with `_NAME` appended to the stem, else none (contact sheet only;
/// an error when there is no sheet either, reported by the caller via `need_output`).
pub fn frames_from_views(
    base: &Frame,
    views: &[ViewEntry],
    out: Option<&Path>,
    need_output: bool,
) -> Result<Vec<Frame>> {
    views
        .iter()
        .map(|v| {
            let ctx = |e: Error| Error::usage(format!("view {:?}: {e}", v.name));
            let mut f = base.clone();
            f.name = v.name.clone();
            if let Some((d, u)) = view_direction(v.view.as_deref(), v.view_dir, v.azimuth, v.elevation).map_err(ctx)? {
                f.dir = d;
                f.up = u;
            }
            if v.up.is_some() {
                f.up = v.up;
            }
            if v.center.is_some() {
                f.center = v.center;
            }
            if let Some(z) = v.zoom {
                f.zoom = z;
            }
            if let Some(s) = &v.size {
                f.size = Some(match s {
                    SizeSpec::Text(t) => parse_size("size", t).map_err(ctx)?,
                    SizeSpec::Pair(p) if p[0] > 0 && p[1] > 0 => *p,
                    SizeSpec::Pair(p) => return Err(ctx(Error::usage(format!("size {p:?}: the image is empty")))),
                });
            }
            if let Some(s) = v.step {
                f.step = s;
            }
            if let Some(t) = &v.tf {
                f.tf = t.clone();
            }
            if v.iso.is_some() {
                f.iso = v.iso;
            }
            if let Some(s) = v.shading {
                f.shading = s;
            }
            if let Some(b) = v.background {
                f.background = b;
            }
            f.output = match (&v.output, out) {
                (Some(o), _) => Some(o.clone()),
                (None, Some(o)) => Some(suffixed_path(o, &v.name)),
                (None, None) if need_output => {
                    return Err(ctx(Error::usage("no output: give \"output\", -o or --contact-sheet")))
                }
                (None, None) => None,
            };
            Ok(f)
        })
        .collect()
}

/// Checks that no two frames write the same file (and none writes the contact sheet).
pub fn check_outputs(frames: &[Frame], sheet: Option<&Path>) -> Result<()> {
    let mut seen = std::collections::HashMap::new();
    if let Some(s) = sheet {
        seen.insert(s.to_path_buf(), "the contact sheet".to_string());
    }
    for f in frames {
        if let Some(o) = &f.output {
            match o.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
                Some("png") | Some("exr") => {}
                _ => {
                    return Err(Error::usage(format!(
                        "{}: output of {:?} must end in .png or .exr",
                        o.display(),
                        f.name
                    )))
                }
            }
            if let Some(prev) = seen.insert(o.clone(), format!("frame {:?}", f.name)) {
                return Err(Error::usage(format!("{}: written by both {prev} and frame {:?}", o.display(), f.name)));
            }
        }
    }
    Ok(())
}

/// Grid of a contact sheet: `cols` × `rows` cells of the largest frame size, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SheetLayout {
    pub cols: usize,
    pub rows: usize,
    pub cell_w: usize,
    pub cell_h: usize,
    pub width: usize,
    pub height: usize,
}

/// Gap between cells and around the sheet, pixels.
pub const SHEET_GAP: usize = 2;

impl SheetLayout {
    /// A near-square grid (cols = ⌈√n⌉) for frames of the given sizes.
    pub fn new(sizes: &[[usize; 2]]) -> Result<SheetLayout> {
        let n = sizes.len();
        if n == 0 {
            return Err(Error::usage("contact sheet: no frames"));
        }
        let mut cols = 1;
        while cols * cols < n {
            cols += 1;
        }
        let rows = n.div_ceil(cols);
        let cell_w = sizes.iter().map(|s| s[0]).max().unwrap_or(1);
        let cell_h = sizes.iter().map(|s| s[1]).max().unwrap_or(1);
        let side = |cells: usize, cell: usize| {
            cells
                .checked_mul(cell.checked_add(SHEET_GAP)?)?
                .checked_add(SHEET_GAP)
                .filter(|&v| v <= crate::view::MAX_IMAGE_SIDE)
        };
        match (side(cols, cell_w), side(rows, cell_h)) {
            (Some(width), Some(height)) => Ok(SheetLayout { cols, rows, cell_w, cell_h, width, height }),
            _ => Err(Error::usage(format!(
                "contact sheet of {cols}×{rows} cells of {cell_w}×{cell_h} exceeds {} pixels a side",
                crate::view::MAX_IMAGE_SIDE
            ))),
        }
    }

    /// Bytes of the RGBA f32 sheet image.
    pub fn bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * 16
    }

    /// Top-left pixel of frame `i` (centred in its cell when smaller than the cell).
    pub fn origin(&self, i: usize, size: [usize; 2]) -> [usize; 2] {
        let (c, r) = (i % self.cols, i / self.cols);
        [
            SHEET_GAP + c * (self.cell_w + SHEET_GAP) + (self.cell_w - size[0].min(self.cell_w)) / 2,
            SHEET_GAP + r * (self.cell_h + SHEET_GAP) + (self.cell_h - size[1].min(self.cell_h)) / 2,
        ]
    }

    /// An empty (transparent) RGBA sheet.
    pub fn new_image(&self) -> Result<Planes> {
        Planes::new(self.width, self.height, &["R", "G", "B", "A"])
    }

    /// Copies the R, G, B, A channels of frame `i` into its cell (premultiplied, as rendered).
    pub fn paste(&self, sheet: &mut Planes, i: usize, frame: &Planes) -> Result<()> {
        if i >= self.cols * self.rows || frame.w > self.cell_w || frame.h > self.cell_h {
            return Err(Error::usage(format!(
                "contact sheet: frame {i} ({}×{}) does not fit its cell",
                frame.w, frame.h
            )));
        }
        if sheet.w != self.width || sheet.h != self.height {
            return Err(Error::usage("contact sheet: image size does not match its layout"));
        }
        let [x0, y0] = self.origin(i, [frame.w, frame.h]);
        for name in ["R", "G", "B", "A"] {
            let src =
                frame.channel(name).ok_or_else(|| Error::usage(format!("contact sheet: frame {i} has no {name}")))?;
            let ci = sheet.names.iter().position(|n| n == name).expect("sheet has RGBA");
            let dst = &mut sheet.ch[ci];
            for y in 0..frame.h {
                let d = (y0 + y) * self.width + x0;
                dst[d..d + frame.w].copy_from_slice(&src[y * frame.w..(y + 1) * frame.w]);
            }
        }
        Ok(())
    }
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

/// Bytes of stored spectrum the K stage of `plan` reads from `fvs`: it reads bands of
/// `plan.memory.k_band` rows along J, each as one box (runs of z-rows, plus the mirrored rows of
/// the Hermitian rebuild, when K = x), and every box reads each tile it touches whole (the CRC
/// covers the tile). Mirrors `render::kpencil::run`.
pub fn predicted_bytes_read(fvs: &Fvs, plan: &RenderPlan) -> u64 {
    let h = fvs.header();
    let half = h.half_dims();
    let tile = h.tile;
    let box_bytes = |lo: [usize; 3], hi: [usize; 3]| -> u64 {
        if (0..3).any(|a| hi[a] <= lo[a]) {
            return 0;
        }
        let t0: [usize; 3] = std::array::from_fn(|a| lo[a] / tile[a]);
        let t1: [usize; 3] = std::array::from_fn(|a| (hi[a] - 1) / tile[a]);
        let mut sum = 0;
        for ty in t0[1]..=t1[1] {
            for tx in t0[0]..=t1[0] {
                for tz in t0[2]..=t1[2] {
                    sum += fvs.tile_entry([tx, ty, tz]).map_or(0, |e| e.len);
                }
            }
        }
        sum
    };
    let band = plan.memory.k_band.max(1);
    let mut total = 0;
    for j0 in (0..plan.n_j).step_by(band) {
        let j1 = (j0 + band).min(plan.n_j);
        // the very boxes the K stage reads (one function for both)
        total += crate::render::kpencil::band_boxes(plan, half, tile, j0, j1)
            .iter()
            .map(|(_, lo, hi)| box_bytes(*lo, *hi))
            .sum::<u64>();
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Frame {
        Frame {
            name: "view".into(),
            dir: [0.0, 1.0, 0.0],
            up: None,
            center: None,
            zoom: 1.0,
            size: None,
            step: 0.5,
            tf: "grey".into(),
            iso: None,
            shading: true,
            background: [0.0; 3],
            output: Some("out.png".into()),
        }
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn presets_are_unmirrored_views_of_the_patient() {
        // right = d × up must be the patient's left for anterior (viewer faces the patient), and
        // every preset's up is perpendicular to its direction.
        let (d, u) = ViewPreset::Anterior.dir_up_lps();
        assert_eq!(cross(d, u), [1.0, 0.0, 0.0]);
        let (d, u) = ViewPreset::Posterior.dir_up_lps();
        assert_eq!(cross(d, u), [-1.0, 0.0, 0.0]);
        let (d, u) = ViewPreset::Left.dir_up_lps();
        // Seen from the patient's left the face is on the image's left, the back of the head right.
        assert_eq!(cross(d, u), [0.0, 1.0, 0.0]);
        let (d, u) = ViewPreset::Superior.dir_up_lps();
        // Seen from above with the nose up, the patient's right is on the image's right.
        assert_eq!(cross(d, u), [-1.0, 0.0, 0.0]);
        for name in PRESET_NAMES.split(", ") {
            let p = ViewPreset::from_name(name).unwrap();
            assert_eq!(p.name(), name);
            let (d, u) = p.dir_up_lps();
            assert_eq!(d[0] * u[0] + d[1] * u[1] + d[2] * u[2], 0.0);
            assert_eq!(norm(d), 1.0);
        }
        assert_eq!(ViewPreset::from_name("ANTERIOR"), Some(ViewPreset::Anterior));
        assert_eq!(ViewPreset::from_name("sideways"), None);
    }

    #[test]
    fn presets_map_through_a_known_frame() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(is_identity(&id));
        assert_eq!(preset_for_axes(ViewPreset::Anterior, &id), ViewPreset::Anterior.dir_up_lps());
        // The Colin27 MRI: i → right (−x LPS), j → anterior (−y), k → superior.
        let mri = [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(!is_identity(&mri));
        let (d, u) = preset_for_axes(ViewPreset::Anterior, &mri);
        assert_eq!((d, u), ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]));
        // A permuted frame: i → superior, j → left, k → posterior.
        let perm = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let (d, u) = preset_for_axes(ViewPreset::Anterior, &perm);
        assert_eq!((d, u), ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]));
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
        let fr = frames_from_views(&base(), &v, Some(Path::new("o/out.png")), true).unwrap();
        assert_eq!(fr[0].dir, [0.0, 1.0, 0.0]);
        assert_eq!(fr[0].up, Some([0.0, 0.0, 1.0]));
        assert_eq!((fr[0].zoom, fr[0].size, fr[0].tf.as_str()), (0.5, Some([64, 48]), "ct-bone"));
        assert_eq!(fr[0].output.as_deref(), Some(Path::new("o/out_front.png")));
        assert_eq!(fr[1].dir, [1.0, 1.0, 1.0]);
        assert_eq!((fr[1].iso, fr[1].shading, fr[1].step), (Some(100.0), false, 1.0));
        assert_eq!((fr[1].size, fr[1].up, fr[1].background), (Some([32, 32]), Some([0.0, 0.0, -1.0]), [1.0; 3]));
        assert_eq!(fr[1].output.as_deref(), Some(Path::new("x/iso.exr")));
        assert_eq!(fr[1].tf, "grey");
        assert!(close(fr[2].dir, crate::view::ViewSpec::dir_from_angles(90.0, 0.0)));
        check_outputs(&fr, Some(Path::new("sheet.png"))).unwrap();
        // A bare array works too; no output anywhere is an error only when needed.
        let v = parse_views(src, r#"[{"name": "a"}]"#).unwrap();
        assert!(frames_from_views(&base(), &v, None, true).is_err());
        assert_eq!(frames_from_views(&base(), &v, None, false).unwrap()[0].output, None);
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
        assert!(err("not json").contains("v.json"));
        let fr = |t: &str| {
            let v = parse_views(src, t).unwrap();
            frames_from_views(&base(), &v, Some(Path::new("o.png")), true).map(|_| ()).unwrap_err().to_string()
        };
        assert!(fr(r#"[{"name": "a", "view": "anterior", "view_dir": [1,0,0]}]"#).contains("only one"));
        assert!(fr(r#"[{"name": "a", "view": "sideways"}]"#).contains("sideways"));
        assert!(fr(r#"[{"name": "a", "size": "0x5"}]"#).contains("empty"));
        assert!(fr(r#"[{"name": "a", "size": [0, 5]}]"#).contains("empty"));
        // Two frames writing one file, and bad extensions.
        let v = parse_views(src, r#"[{"name": "a", "output": "s.png"}, {"name": "b", "output": "s.png"}]"#).unwrap();
        let f = frames_from_views(&base(), &v, None, true).unwrap();
        assert!(check_outputs(&f, None).unwrap_err().to_string().contains("both"));
        let v = parse_views(src, r#"[{"name": "a", "output": "sheet.png"}]"#).unwrap();
        let f = frames_from_views(&base(), &v, None, true).unwrap();
        assert!(check_outputs(&f, Some(Path::new("sheet.png"))).is_err());
        let v = parse_views(src, r#"[{"name": "a", "output": "a.jpg"}]"#).unwrap();
        let f = frames_from_views(&base(), &v, None, true).unwrap();
        assert!(check_outputs(&f, None).unwrap_err().to_string().contains(".png"));
    }

    #[test]
    fn sheet_layout_and_paste() {
        let l = SheetLayout::new(&[[3, 2]; 5]).unwrap();
        assert_eq!((l.cols, l.rows, l.cell_w, l.cell_h), (3, 2, 3, 2));
        assert_eq!((l.width, l.height), (3 * 5 + 2, 2 * 4 + 2));
        let one = SheetLayout::new(&[[4, 4]]).unwrap();
        assert_eq!((one.cols, one.rows, one.width), (1, 1, 8));
        assert!(SheetLayout::new(&[]).is_err());
        assert!(SheetLayout::new(&[[30_000, 2]; 2]).is_err());
        // Paste frame 4 (column 1, row 1); a smaller frame is centred.
        let mut sheet = l.new_image().unwrap();
        let mut f = Planes::new(3, 2, &["R", "G", "B", "A"]).unwrap();
        for (c, ch) in f.ch.iter_mut().enumerate() {
            for (i, v) in ch.iter_mut().enumerate() {
                *v = (c * 10 + i) as f32;
            }
        }
        l.paste(&mut sheet, 4, &f).unwrap();
        let a = sheet.channel("A").unwrap();
        let r = sheet.channel("R").unwrap();
        let x0 = SHEET_GAP + (3 + SHEET_GAP);
        let y0 = SHEET_GAP + (2 + SHEET_GAP);
        assert_eq!(r[y0 * l.width + x0], 0.0);
        assert_eq!(r[(y0 + 1) * l.width + x0 + 2], 5.0);
        assert_eq!(a[(y0 + 1) * l.width + x0 + 2], 35.0);
        let nonzero = sheet.ch.iter().flatten().filter(|v| **v != 0.0).count();
        assert_eq!(nonzero, 4 * 6 - 1); // every pasted value but R[0] = 0
        let small = Planes::new(1, 1, &["R", "G", "B", "A"]).unwrap();
        assert_eq!(l.origin(0, [1, 1]), [SHEET_GAP + 1, SHEET_GAP]);
        l.paste(&mut sheet, 0, &small).unwrap();
        assert!(l.paste(&mut sheet, 6, &small).is_err());
        let big = Planes::new(4, 2, &["R", "G", "B", "A"]).unwrap();
        assert!(l.paste(&mut sheet, 0, &big).is_err());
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

    #[test]
    fn view_direction_exclusive() {
        assert_eq!(view_direction(None, None, None, None).unwrap(), None);
        let (d, u) = view_direction(Some("superior"), None, None, None).unwrap().unwrap();
        assert_eq!((d, u), ([0.0, 0.0, -1.0], Some([0.0, -1.0, 0.0])));
        assert!(view_direction(Some("top"), Some([1.0, 0.0, 0.0]), None, None).is_err());
        assert!(view_direction(None, Some([1.0, 0.0, 0.0]), Some(3.0), None).is_err());
        assert!(view_direction(None, None, Some(f64::NAN), None).is_err());
        assert_eq!(parse_size("--size", "12X7").unwrap(), [12, 7]);
        assert!(parse_size("--size", "12").is_err());
    }
}
