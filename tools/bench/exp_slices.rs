//! Experiments 1 (super-sampling, thesis §6.2.1, Fig. 6.6) and 2 (shifting, §6.2.2, Fig. 6.9) on the
//! 41×41 slice of ρ_mlext at z = 0 (k = 59), plus the same on a band-limited slice where the Fourier
//! method must be exact to float32 rounding. Produces RMS tables and charts.

use super::chart::{self, Chart, Series};
use super::slice::{self, Img, METHODS};
use super::{Ctx, Suite};
use fv::synth::{Bandlimited, Field, MarschnerLobbExt};
use serde_json::{json, Value};

/// The z = 0 slice (k = 59) of a field as a 41×41 image and the exact function on that plane.
fn slice_of(field: &dyn Field, k: f64) -> (Img, impl Fn(f64, f64) -> f64 + '_) {
    let d = field.dims();
    let img = Img::from_fn(d[0], d[1], |i, j| field.value([i, j, k]));
    (img, move |x: f64, y: f64| field.value([x, y, k]))
}

fn bandlimited() -> Bandlimited {
    // Periodic with the slice's own sizes in x and y, so the 41×41 slice is exactly band-limited.
    Bandlimited::new([41, 41, 80], 11)
}

pub fn super_sampling(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let ml = MarschnerLobbExt;
    let bl = bandlimited();
    let mut table = serde_json::Map::new();
    let mut series = Vec::new();
    let mut bl_table = serde_json::Map::new();
    for &m in METHODS.iter() {
        let mut pts = Vec::new();
        let mut rows = Vec::new();
        let mut bl_rows = Vec::new();
        for &f in &s.zooms {
            for (name, field) in [("ml", &ml as &dyn Field), ("bl", &bl as &dyn Field)] {
                let (img, exact) = slice_of(field, 59.0);
                let out = slice::zoom(&img, m, f)?;
                let refi = Img::from_fn(out.w, out.h, |x, y| exact(x / f as f64, y / f as f64));
                let (rms, interior) = slice::rms_framed(&out, &refi, 15);
                let row = json!({"zoom": f, "rms": rms, "rms_interior": interior});
                if name == "ml" {
                    pts.push((f as f64, rms));
                    rows.push(row);
                } else {
                    bl_rows.push(row);
                }
            }
        }
        table.insert(m.into(), Value::Array(rows));
        bl_table.insert(m.into(), Value::Array(bl_rows));
        series.push(Series::new(m, pts));
    }
    let stem = ctx.out.join("exp1_supersampling");
    let files = chart::draw(
        &stem,
        &Chart {
            title: "Super-sampling a 41x41 slice of rho_mlext (z = 0)",
            x_label: "zoom factor",
            y_label: "RMS error (15-sample frame zeroed)",
            log_x: false,
            log_y: true,
            front: None,
        },
        &series,
    )?;
    ctx.add_charts(files);
    let verdict = lowest_everywhere(&table, "zoom");
    Ok(json!({
        "protocol": "41x41 slice k=59 (z=0) of rho_mlext zoomed by f; output m <-> input m/f; exact rho on the same grid; 15-sample frame of the error zeroed; RMS over the whole image (rms) and over the interior (rms_interior)",
        "rho_mlext": table,
        "bandlimited": bl_table,
        "fourier_lowest_at_every_zoom": verdict,
    }))
}

pub fn shifting(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let ml = MarschnerLobbExt;
    let bl = bandlimited();
    let mut table = serde_json::Map::new();
    let mut bl_table = serde_json::Map::new();
    let mut series = Vec::new();
    for &m in METHODS.iter() {
        let mut pts = Vec::new();
        let mut rows = Vec::new();
        let mut bl_rows = Vec::new();
        for &a in &s.shifts {
            for (name, field) in [("ml", &ml as &dyn Field), ("bl", &bl as &dyn Field)] {
                let (img, exact) = slice_of(field, 59.0);
                let out = slice::shift(&img, m, [a, a])?;
                let refi = Img::from_fn(out.w, out.h, |x, y| exact(x - a, y - a));
                let (rms, interior) = slice::rms_framed(&out, &refi, 7);
                let row = json!({"shift": a, "rms": rms, "rms_interior": interior});
                if name == "ml" {
                    pts.push((a, rms));
                    rows.push(row);
                } else {
                    bl_rows.push(row);
                }
            }
        }
        table.insert(m.into(), Value::Array(rows));
        bl_table.insert(m.into(), Value::Array(bl_rows));
        series.push(Series::new(m, pts));
    }
    let stem = ctx.out.join("exp2_shifting");
    let files = chart::draw(
        &stem,
        &Chart {
            title: "Sub-pixel shift (x and y) of a 41x41 slice of rho_mlext",
            x_label: "shift (samples, both axes)",
            y_label: "RMS error (7-sample frame zeroed)",
            log_x: false,
            log_y: true,
            front: None,
        },
        &series,
    )?;
    ctx.add_charts(files);
    let verdict = lowest_everywhere(&table, "shift");
    Ok(json!({
        "protocol": "41x41 slice k=59 (z=0) of rho_mlext shifted by a in x and y: out[m] = x(m - a); exact rho at m - a; 7-sample frame zeroed; RMS",
        "rho_mlext": table,
        "bandlimited": bl_table,
        "fourier_lowest_at_every_shift": verdict,
    }))
}

/// Whether plain `fourier` has the lowest `rms` of all methods at every abscissa (shift 0 and
/// integer zooms where every interpolating method is exact are skipped: ties at rounding level).
fn lowest_everywhere(t: &serde_json::Map<String, Value>, key: &str) -> Value {
    let rows = |m: &str| t[m].as_array().cloned().unwrap_or_default();
    let four = rows("fourier");
    let mut fails = Vec::new();
    for (i, r) in four.iter().enumerate() {
        let x = r[key].as_f64().unwrap_or(f64::NAN);
        if key == "shift" && x.fract() == 0.0 {
            continue;
        }
        let fr = r["rms"].as_f64().unwrap_or(f64::NAN);
        for m in METHODS.iter().filter(|&&m| m != "fourier") {
            let o = rows(m)[i]["rms"].as_f64().unwrap_or(f64::NAN);
            if !(fr < o) {
                fails.push(json!({key: x, "beaten_by": m, "fourier": fr, "other": o}));
            }
        }
    }
    json!({"holds": fails.is_empty(), "exceptions": fails})
}
