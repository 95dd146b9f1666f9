//! Experiment 8: where the methods fail, each case with the number that says how (NUMERICS §9):
//! the ρ_ml z-seam vs ρ_mlext (ringing of the zoomed z-line), a hard edge with and without a window
//! (overshoot % of the jump), views within 0.1° of a principal-axis switch, huge zoom and tiny step,
//! volumes with a dimension of 1 or 2, a constant volume, and shifts larger than a voxel
//! (wrap-around leakage of a full phase ramp vs the renderer's integer placement + fractional ramp),
//! and every border fill on volumes that do not vanish at their faces (error near the faces and in
//! the interior, overshoot).

use super::scene::{self, View};
use super::slice::{self, Img};
use super::{Ctx, Suite};
use fv::plan::{Warp, ZoomIn};
use fv::spectral::Window;
use fv::synth::{Bandlimited, Field, MarschnerLobb, MarschnerLobbExt};
use serde_json::{json, Value};

/// The z-line through x = y = 0 of a field (i = j = 20), zoomed ×`f` by the Fourier method on the
/// x = 0 slice (y fast, z slow), against the exact function on the line.
fn z_line(field: &dyn Field, f: usize, window: Window) -> Result<Value, String> {
    let d = field.dims();
    let img = Img::from_fn(d[1], d[2], |j, k| field.value([20.0, j, k]));
    let out = slice::fourier(&img, d[1] * f, d[2] * f, [0.0, 0.0], window)?;
    let col = 20 * f;
    let nz = d[2] as f64;
    let (mut max_e_seam, mut max_e_in, mut over, mut under) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for r in 0..out.h {
        let t = r as f64 / f as f64;
        if t > nz - 1.0 {
            continue; // the wrap interval between the last sample and the periodic copy of the first
        }
        let v = out.v[r * out.w + col];
        let e = (v - field.value([20.0, 20.0, t])).abs();
        if t < 2.0 || t > nz - 3.0 {
            max_e_seam = max_e_seam.max(e);
        } else if t >= 5.0 && t <= nz - 6.0 {
            max_e_in = max_e_in.max(e);
        }
        // ρ ∈ [0, 1]: anything outside is overshoot of the reconstruction
        over = over.max(v - 1.0);
        under = under.max(-v);
    }
    Ok(
        json!({"zoom": f, "window": format!("{window:?}"), "max_error_near_seam": max_e_seam, "max_error_interior": max_e_in,
              "overshoot_above_1": over, "undershoot_below_0": under}),
    )
}

/// A y–z slice (fast y, slow z) of `field` through x index `xi`, prepared along both axes as fv-prep
/// does (`fill`, `border` per side), zoomed ×`f` by the Fourier method and compared with the exact
/// function over the whole input box: max error within 3 samples of a z face (not of a y face),
/// of a y face, and in the interior; overshoot beyond the exact range.
fn faces(field: &dyn Field, xi: f64, f: usize, fill: fv::prep::BorderFill, border: usize) -> Result<Value, String> {
    let d = field.dims();
    let img = Img::from_fn(d[1], d[2], |j, k| field.value([xi, j, k]));
    let (st, b) = slice::bordered(&img, fill, border);
    let out = slice::fourier(&st, st.w * f, st.h * f, [0.0, 0.0], Window::None)?;
    let (lo, hi) = img.v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, c), &v| (a.min(v), c.max(v)));
    let (mut ez, mut ey, mut ein, mut over) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for r in 0..=(d[2] - 1) * f {
        for c in 0..=(d[1] - 1) * f {
            let (y, z) = (c as f64 / f as f64, r as f64 / f as f64);
            let v = out.v[(r + b * f) * out.w + c + b * f];
            let e = (v - field.value([xi, y, z])).abs();
            let near_z = z <= 3.0 || z >= (d[2] - 1) as f64 - 3.0;
            let near_y = y <= 3.0 || y >= (d[1] - 1) as f64 - 3.0;
            match (near_z, near_y) {
                (true, false) => ez = ez.max(e),
                (_, true) => ey = ey.max(e),
                (false, false) => ein = ein.max(e),
            }
            over = over.max(v - hi).max(lo - v);
        }
    }
    Ok(
        json!({"fill": fill.name(), "border": border, "stored": [st.w, st.h], "max_error_z_faces": ez, "max_error_y_faces": ey,
              "max_error_interior": ein, "overshoot_beyond_range": over}),
    )
}

/// A smooth volume cut through its middle: a Gaussian blob centred on the z = 0 face.
struct HalfBlob;
impl Field for HalfBlob {
    fn dims(&self) -> [usize; 3] {
        [41, 41, 41]
    }
    fn spacing(&self) -> [f64; 3] {
        [1.0; 3]
    }
    fn value(&self, p: [f64; 3]) -> f64 {
        let r2 = (p[0] - 20.0).powi(2) + (p[1] - 20.0).powi(2) + p[2].powi(2);
        (-r2 / (2.0 * 9.0f64.powi(2))).exp()
    }
    fn gradient(&self, _: [f64; 3]) -> [f64; 3] {
        [0.0; 3]
    }
}

/// Every fill on volumes that do not vanish at their faces: ρ_ml (non-periodic on every axis),
/// ρ_mlext, a band-limited volume (periodic with its own extents, so not with the stored ones) and
/// a smooth volume cut through its middle.
fn border_fills(f: usize) -> Result<Value, String> {
    use fv::prep::BorderFill;
    let bl = Bandlimited::new([41, 41, 41], 9);
    let fields: [(&str, &dyn Field); 4] =
        [("rho_ml", &MarschnerLobb), ("rho_mlext", &MarschnerLobbExt), ("bandlimited", &bl), ("half_blob", &HalfBlob)];
    let mut out = serde_json::Map::new();
    for (name, field) in fields {
        let mut rows = Vec::new();
        for fill in BorderFill::ALL {
            for border in [1usize, 4, 8] {
                rows.push(faces(field, 20.0, f, fill, border)?);
            }
        }
        rows.push(faces(field, 20.0, f, BorderFill::Zero, 0)?);
        out.insert(name.into(), Value::Array(rows));
    }
    Ok(Value::Object(out))
}

/// A sampled hard edge zoomed ×16: a slab (1 for 20 ≤ i < 44, constant along y: the 1D step of
/// NUMERICS §6) and a square (the same edge in both axes: at the corners the separable overshoots
/// multiply). Overshoot and undershoot in % of the jump.
fn hard_edge(window: Window) -> Result<Value, String> {
    let n = 64;
    let inside = |t: f64| (20.0..44.0).contains(&t);
    let measure = |img: &Img| -> Result<(f64, f64), String> {
        let out = slice::fourier(img, n * 16, n * 16, [0.0, 0.0], window)?;
        let max = out.v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let min = out.v.iter().cloned().fold(f64::INFINITY, f64::min);
        Ok((100.0 * (max - 1.0), -100.0 * min))
    };
    let (eo, eu) = measure(&Img::from_fn(n, n, |i, _| if inside(i) { 1.0 } else { 0.0 }))?;
    let (co, cu) = measure(&Img::from_fn(n, n, |i, j| if inside(i) && inside(j) { 1.0 } else { 0.0 }))?;
    Ok(json!({"window": format!("{window:?}"), "edge_overshoot_percent": eo, "edge_undershoot_percent": eu,
              "corner_overshoot_percent": co, "corner_undershoot_percent": cu}))
}

/// Energy fraction of a shifted ρ_mlext slice that lands where a true shift puts nothing (x < a):
/// a full phase ramp of `a` samples wraps the right edge round; the renderer's way (integer part as
/// a placement offset, only the fraction as a ramp) leaves only the sub-pixel ramp's own wrap.
fn wrap_leakage(a: f64) -> Result<Value, String> {
    let field = MarschnerLobbExt;
    let img = Img::from_fn(41, 41, |i, j| field.value([i, j, 59.0]));
    let total: f64 = img.v.iter().map(|v| v * v).sum();
    let ramp = slice::fourier(&img, 41, 41, [a, 0.0], Window::None)?;
    let cut = a.floor() as usize;
    let wrapped = |o: &Img, cols: usize| -> f64 {
        (0..o.h).flat_map(|j| (0..cols).map(move |i| (j, i))).map(|(j, i)| o.v[j * o.w + i].powi(2)).sum()
    };
    let ramp_leak = wrapped(&ramp, cut) / total;
    let fr = a - a.floor();
    let sub = slice::fourier(&img, 41, 41, [fr, 0.0], Window::None)?;
    // With placement the columns left of floor(a) are empty by construction; what can still leak is
    // the sub-pixel ramp's own wrap, confined to the first placed column (x(−fr) mixes the periodic
    // copy of the last column in): its whole energy is an upper bound.
    let placed_leak = if fr > 0.0 { wrapped(&sub, 1) / total } else { 0.0 };
    Ok(json!({"shift": a, "full_ramp_energy_in_wrapped_columns": ramp_leak, "wrapped_columns": cut,
              "fractional_ramp_energy_in_column_0_upper_bound": placed_leak}))
}

/// [`render_pair_inner`], with a panic of the library turned into an error naming the case (so one
/// failing case is reported instead of ending the benchmark).
fn render_pair(field: &dyn Field, border: usize, v: &View, ctx: &Ctx, name: &str) -> Result<Value, String> {
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| render_pair_inner(field, border, v, ctx, name)));
    match r {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(format!("PANIC in the library: {msg}"))
        }
    }
}

fn render_pair_inner(field: &dyn Field, border: usize, v: &View, ctx: &Ctx, name: &str) -> Result<Value, String> {
    let scratch = ctx.scratch.path().to_path_buf();
    let p = scene::prepare_field(field, border, Window::None, &scratch, name)?;
    let look = scene::look(p.range, v.iso.is_some())?;
    let (r, _) = scene::render_fvs(&p, v, "fourier", &look, &scratch, 1)?;
    let e = scene::render_exact(field, border, v, &look, p.range)?;
    let nan = r.img.ch.iter().map(|c| c.iter().filter(|x| x.is_nan()).count()).sum::<usize>();
    let maxd = (0..4)
        .map(|c| r.img.ch[c].iter().zip(&e.img.ch[c]).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max))
        .fold(0f32, f32::max);
    Ok(
        json!({"finite": scene::all_finite(&r.img), "nan_values": nan, "max_abs_diff_vs_exact": maxd, "rms_vs_exact": scene::rms_rgba(&r.img, &e.img),
              "seconds": r.seconds, "k_pad": r.plan.samples().k_pad(), "slice_size": r.plan.zoomed().map(|z| z.m), "alpha_sum": r.img.ch[3].iter().map(|&a| a as f64).sum::<f64>()}),
    )
}

/// A constant field (every sample `c`).
struct Constant {
    dims: [usize; 3],
    c: f64,
}
impl Field for Constant {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn spacing(&self) -> [f64; 3] {
        [1.0; 3]
    }
    fn value(&self, _: [f64; 3]) -> f64 {
        self.c
    }
    fn gradient(&self, _: [f64; 3]) -> [f64; 3] {
        [0.0; 3]
    }
}

fn axis_switch(ctx: &Ctx, s: &Suite) -> Result<Value, String> {
    let scratch = ctx.scratch.path().to_path_buf();
    let mut out = serde_json::Map::new();
    let fields: Vec<(&str, Box<dyn Field>)> =
        vec![("rho_mlext", Box::new(MarschnerLobbExt)), ("bandlimited", Box::new(Bandlimited::new([24, 24, 20], 5)))];
    for (name, field) in fields {
        let p = scene::prepare_field(field.as_ref(), 0, Window::None, &scratch, &format!("switch-{name}"))?;
        let look = scene::look(p.range, false)?;
        let at = |deg: f64| -> Result<(usize, fv::render::film::Planes), String> {
            let a = deg.to_radians();
            let v = View {
                dir: [a.cos(), a.sin(), -0.3],
                zoom: if s.tiny { 1.5 } else { 3.0 },
                step: 0.5,
                iso: None,
                zoom_in: ZoomIn::Slices,
                warp: Warp::Exact,
                threads: 0,
                size: Some([160, 160]),
            };
            let (r, _) = scene::render_fvs(&p, &v, "fourier", &look, &scratch, 1)?;
            Ok((r.plan.k_axis(), r.img))
        };
        let mean_diff = |a: &fv::render::film::Planes, b: &fv::render::film::Planes| -> f64 {
            (0..4)
                .map(|c| {
                    a.ch[c].iter().zip(&b.ch[c]).map(|(x, y)| (x - y).abs() as f64).sum::<f64>() / a.ch[c].len() as f64
                })
                .fold(0.0, f64::max)
        };
        let (k0, a0) = at(44.85)?;
        let (k1, a1) = at(44.95)?;
        let (k2, a2) = at(45.05)?;
        out.insert(
            name.into(),
            json!({"k_axes": [k0, k1, k2], "mean_abs_diff_across_switch_44.95_45.05": mean_diff(&a1, &a2),
                   "mean_abs_diff_same_side_44.85_44.95": mean_diff(&a0, &a1)}),
        );
    }
    Ok(Value::Object(out))
}

pub fn stability(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let zf = if s.tiny { 4 } else { 10 };
    let ringing = json!({
        "rho_ml": z_line(&MarschnerLobb, zf, Window::None)?,
        "rho_ml_hamming": z_line(&MarschnerLobb, zf, Window::Hamming)?,
        "rho_mlext": z_line(&MarschnerLobbExt, zf, Window::None)?,
    });
    let edge = json!({
        "none": hard_edge(Window::None)?,
        "hamming": hard_edge(Window::Hamming)?,
        "hann": hard_edge(Window::Hann)?,
    });
    let wrap = json!([wrap_leakage(5.3)?, wrap_leakage(1.5)?]);
    let fills = border_fills(if s.tiny { 2 } else { 4 })?;
    let switch = axis_switch(ctx, s)?;
    let bl = Bandlimited::new([12, 10, 9], 3);
    let (hz, hs) = if s.tiny { (8.0, 0.2) } else { (40.0, 0.05) };
    let base = View {
        dir: [0.4, -0.3, 1.0],
        zoom: hz,
        step: 0.5,
        iso: None,
        zoom_in: ZoomIn::Slices,
        warp: Warp::Exact,
        threads: 0,
        size: None,
    };
    let huge_zoom = render_pair(&bl, 0, &base, ctx, "bl-huge-zoom")?;
    let tiny_step = render_pair(&bl, 0, &View { zoom: 2.0, step: hs / 2.0, ..base.clone() }, ctx, "bl-tiny-step")?;
    let mut small_dims = serde_json::Map::new();
    for dims in [[12usize, 10, 1], [12, 2, 9], [1, 1, 7], [2, 2, 2]] {
        for border in [0usize, 1] {
            let f = Bandlimited::new(dims, 4);
            let v = View { zoom: 2.0, size: Some([40, 40]), ..base.clone() };
            let key = format!("{}x{}x{}_border{border}", dims[0], dims[1], dims[2]);
            let r = render_pair(&f, border, &v, ctx, &key).unwrap_or_else(|e| json!({"error": e}));
            small_dims.insert(key, r);
        }
    }
    let c = Constant { dims: [8, 8, 8], c: 7.0 };
    let cv = View { zoom: 2.0, ..base.clone() };
    let constant_dvr = render_pair(&c, 1, &cv, ctx, "const").unwrap_or_else(|e| json!({"error": e}));
    let constant_iso = render_pair(&c, 0, &View { iso: Some(7.0), ..cv.clone() }, ctx, "const-iso")
        .unwrap_or_else(|e| json!({"error": e}));
    Ok(json!({
        "ringing_z_line": ringing,
        "border_fills_yz_slice_x20": fills,
        "hard_edge_zoom16": edge,
        "wrap_leakage": wrap,
        "axis_switch": switch,
        "huge_zoom": huge_zoom,
        "tiny_step": tiny_step,
        "small_dimensions": small_dims,
        "constant_volume_dvr": constant_dvr,
        "constant_volume_iso": constant_iso,
    }))
}
