//! Render experiments: 3 (gradient accuracy, thesis §6.2.4, Figs. 6.11/6.12), 4 (zoom on the slices vs
//! in the warp, §6.2.5, Fig. 6.13), 5 (speed–accuracy Pareto charts) and 6 (stage timings of the
//! standard scene, Tables 6.3/6.4, and the FFT throughput rustfft alone reaches). Every render is a
//! real `render_file` of a `.fvs` prepared from the sampled exact function; the ground truth is the
//! same function (`render_field`, and its analytic gradient at each hit).

use super::chart::{self, Chart, Series};
use super::scene::{self, Prepared, View, RESAMPLERS};
use super::{Ctx, Suite};
use fv::plan::ZoomIn;
use fv::spectral::Window;
use fv::synth::{Field, MarschnerLobb, MarschnerLobbExt};
use serde_json::{json, Value};
use std::time::Instant;

/// Looking down at the surface (the camera enters where ρ < 0.5), along the main diagonal.
const ISO_DIR: [f64; 3] = [-1.0, -1.0, -1.0];
/// The thesis's standard view vector (1,1,1) (§6.2.3), as the camera's looking direction from above.
const STD_DIR: [f64; 3] = [-1.0, -1.0, -1.0];
/// The DVR scene of the speed–accuracy chart: nearly down the z axis.
const DVR_DIR: [f64; 3] = [-0.3, -0.2, -1.0];

fn datasets() -> Vec<(&'static str, Box<dyn Field>)> {
    vec![("rho_ml", Box::new(MarschnerLobb)), ("rho_mlext", Box::new(MarschnerLobbExt))]
}

fn iso_view(zoom: f64, step: f64) -> View {
    View { dir: ISO_DIR, zoom, step, iso: Some(0.5), zoom_in: ZoomIn::Slices, threads: 0, size: None }
}

pub fn gradients(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let v = iso_view(s.grad_zoom, s.grad_step);
    let mut out = serde_json::Map::new();
    let scratch = ctx.scratch.path().to_path_buf();
    for (ds, field) in datasets() {
        let mut per_border = serde_json::Map::new();
        for border in [0usize, 1] {
            let p = scene::prepare_field(field.as_ref(), border, Window::None, &scratch, ds)?;
            let look = scene::look(p.range, true)?;
            let mut rows = serde_json::Map::new();
            let exact = scene::render_exact(field.as_ref(), border, &v, &look, p.range)?;
            let tol = field.spacing()[0];
            {
                // The exact render's own normals against the gradient at the reconstructed hit point:
                // what the hit search (linear root between samples) and the warp filter of N and Z add
                // on their own.
                let st = scene::angle_errors(&exact, field.as_ref())?;
                rows.insert("analytic".into(), json!({"vs_gradient_at_hit": {"mean_deg": st.mean, "p95_deg": st.p95, "max_deg": st.max, "hits": st.hits, "iso_residual_median": st.iso_residual}, "seconds": exact.seconds}));
            }
            for name in RESAMPLERS {
                let (r, _) = scene::render_fvs(&p, &v, name, &look, &scratch, 1)?;
                let st = scene::angle_errors_vs(&r, &exact, tol)?;
                let hit = scene::angle_errors(&r, field.as_ref())?;
                let png = format!("exp3_{ds}_border{border}_{name}.png");
                chart::write_grey(&ctx.out.join(&png), st.w, st.h, &scene::angle_image(&st))?;
                rows.insert(
                    name.into(),
                    json!({"mean_deg": st.mean, "p95_deg": st.p95, "max_deg": st.max, "hits": st.hits, "depth_diff_median": st.iso_residual,
                           "vs_gradient_at_hit": {"mean_deg": hit.mean, "p95_deg": hit.p95, "max_deg": hit.max, "hits": hit.hits, "iso_residual_median": hit.iso_residual},
                           "seconds": r.seconds, "finite": scene::all_finite(&r.img), "image": png}),
                );
            }
            let best = RESAMPLERS
                .iter()
                .min_by(|a, b| {
                    rows[**a]["mean_deg"]
                        .as_f64()
                        .unwrap_or(f64::INFINITY)
                        .total_cmp(&rows[**b]["mean_deg"].as_f64().unwrap_or(f64::INFINITY))
                })
                .map(|s| s.to_string());
            rows.insert("lowest_mean".into(), json!(best));
            per_border.insert(format!("border{border}"), Value::Object(rows));
        }
        out.insert(ds.into(), Value::Object(per_border));
    }
    // Chart: mean angular error per resampler, one series per dataset/border.
    let mut series = Vec::new();
    for (ds, _) in datasets() {
        for b in ["border0", "border1"] {
            let pts = RESAMPLERS
                .iter()
                .enumerate()
                .filter_map(|(i, n)| Some((i as f64, out[ds][b][*n]["mean_deg"].as_f64()?)))
                .collect();
            let mut se = Series::new(format!("{ds} {b}"), pts);
            se.line = true;
            series.push(se);
        }
    }
    let files = chart::draw(
        &ctx.out.join("exp3_gradient_error"),
        &Chart {
            title: "Mean normal error at iso 0.5 (x: 0 fourier, 1 linear, 2 catmull-rom, 3 bspline, 4 cubic-4ef)",
            x_label: "resampler",
            y_label: "mean angular error (degrees)",
            log_x: false,
            log_y: true,
            front: None,
        },
        &series,
    )?;
    ctx.add_charts(files);
    Ok(json!({
        "protocol": format!("iso 0.5, view dir {ISO_DIR:?}, zoom {}, step {}; normal AOV vs the exact render's normal (analytic gradient at the same ray samples, same warp) where both hit the same surface (alpha >= 0.99, depths within one voxel); vs_gradient_at_hit: vs the analytic gradient at the hit point reconstructed from pixel + depth AOV; grey images 255 = 20 degrees", s.grad_zoom, s.grad_step),
        "results": out,
    }))
}

pub fn zoom_quality(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let field = MarschnerLobbExt;
    let scratch = ctx.scratch.path().to_path_buf();
    let p = scene::prepare_field(&field, 0, Window::None, &scratch, "rho_mlext")?;
    let look = scene::look(p.range, true)?;
    // The thesis's zoom 10 (Fig. 6.13) in the full suite, at a coarser step than exp. 3 to bound the time.
    let vs = if s.name == "full" && !s.tiny { iso_view(10.0, 0.5) } else { iso_view(s.grad_zoom, s.grad_step) };
    let exact = scene::render_exact(&field, 0, &vs, &look, p.range)?;
    let mut rows = serde_json::Map::new();
    for name in ["fourier", "cubic-4ef", "linear"] {
        for (zi, label) in [(ZoomIn::Slices, "slices"), (ZoomIn::Warp, "warp")] {
            let v = View { zoom_in: zi, ..vs.clone() };
            let (r, times) = scene::render_fvs(&p, &v, name, &look, &scratch, s.runs)?;
            let st = scene::angle_errors_vs(&r, &exact, field.spacing()[0])?;
            let png = format!("exp4_{name}_zoom_in_{label}.png");
            fv::render::write_output(&ctx.out.join(&png), &r.img, &look, false).map_err(|e| e.to_string())?;
            rows.insert(
                format!("{name}/{label}"),
                json!({"rms_vs_exact": scene::rms_rgba(&r.img, &exact.img), "mean_deg": st.mean, "p95_deg": st.p95,
                       "seconds_median": r.seconds, "seconds": times, "slice_size": r.plan.zoomed().map(|z| z.m), "image": png}),
            );
        }
    }
    let png = "exp4_analytic.png".to_string();
    fv::render::write_output(&ctx.out.join(&png), &exact.img, &look, false).map_err(|e| e.to_string())?;
    Ok(json!({
        "protocol": format!("rho_mlext iso 0.5, view {ISO_DIR:?}, zoom {} step {}; zoom done on the slices (zero padding / kernel) or in the warp (4EF filter of the unzoomed intermediate image); RMS of RGBA against the exact render", vs.zoom, vs.step),
        "results": rows,
        "analytic_image": png,
    }))
}

struct Scene {
    name: &'static str,
    field: Box<dyn Field>,
    iso: Option<f64>,
}

pub fn speed_accuracy(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let scratch = ctx.scratch.path().to_path_buf();
    let scenes = vec![
        Scene { name: "dvr_rho_mlext", field: Box::new(MarschnerLobbExt), iso: None },
        Scene { name: "iso_rho_mlext", field: Box::new(MarschnerLobbExt), iso: Some(0.5) },
        Scene { name: "iso_rho_ml", field: Box::new(MarschnerLobb), iso: Some(0.5) },
    ];
    let mut out = serde_json::Map::new();
    for sc in &scenes {
        // fv-prep's default border and fill (issue #11): the new default on the chart.
        let border = fv::prep::default_border(fv::prep::DEFAULT_FILL);
        let p = scene::prepare_field(sc.field.as_ref(), border, Window::None, &scratch, sc.name)?;
        let look = scene::look(p.range, sc.iso.is_some())?;
        let base = View {
            dir: STD_DIR,
            zoom: s.sa_zoom,
            step: s.sa_ref_step,
            iso: sc.iso,
            zoom_in: ZoomIn::Slices,
            threads: 0,
            size: None,
        };
        let reference = scene::render_exact(sc.field.as_ref(), border, &base, &look, p.range)?;
        let mut pts = Vec::new();
        let mut rows = Vec::new();
        for name in RESAMPLERS {
            for (zi, label) in [(ZoomIn::Slices, "slices"), (ZoomIn::Warp, "warp")] {
                for &step in &s.sa_steps {
                    let v = View { step, zoom_in: zi, ..base.clone() };
                    let (r, times) = scene::render_fvs(&p, &v, name, &look, &scratch, s.runs)?;
                    let rms = scene::rms_rgba(&r.img, &reference.img);
                    let ang =
                        if sc.iso.is_some() { scene::angle_errors(&r, sc.field.as_ref())?.mean } else { f64::NAN };
                    pts.push((format!("{name} ({label})"), r.seconds, rms, ang));
                    rows.push(json!({"resampler": name, "zoom_in": label, "step": step, "seconds_median": r.seconds,
                                     "seconds": times, "rms": rms, "mean_angle_deg": ang}));
                }
            }
        }
        let mut result = json!({"rows": rows, "reference": format!("exact render, step {}, zoom {} on the slices", s.sa_ref_step, s.sa_zoom)});
        let metrics: &[(&str, usize)] = if sc.iso.is_some() { &[("rms", 2), ("angle", 3)] } else { &[("rms", 2)] };
        for &(metric, col) in metrics {
            let xy: Vec<(f64, f64)> = pts.iter().map(|p| (p.1, if col == 2 { p.2 } else { p.3 })).collect();
            let front = chart::pareto(&xy);
            let on_front: Vec<String> =
                front.iter().map(|&i| format!("{} step {}", pts[i].0, rows[i]["step"])).collect();
            let fourier_on = front.iter().any(|&i| pts[i].0.starts_with("fourier"));
            let mut names: Vec<String> = pts.iter().map(|p| p.0.clone()).collect();
            names.dedup();
            let series: Vec<Series> = names
                .iter()
                .map(|n| {
                    Series::new(n.clone(), pts.iter().zip(&xy).filter(|(p, _)| &p.0 == n).map(|(_, q)| *q).collect())
                })
                .collect();
            let title = format!(
                "{}: wall time vs {} (grey: Pareto front)",
                sc.name,
                if col == 2 { "image RMS" } else { "mean normal error" }
            );
            let files = chart::draw(
                &ctx.out.join(format!("exp5_{}_{}", sc.name, metric)),
                &Chart {
                    title: &title,
                    x_label: "wall time (s, median)",
                    y_label: if col == 2 { "RMS error vs exact render" } else { "mean angular error (deg)" },
                    log_x: true,
                    log_y: true,
                    front: Some(front.iter().map(|&i| xy[i]).collect()),
                },
                &series,
            )?;
            ctx.add_charts(files);
            result[format!("pareto_{metric}")] = json!({"front": on_front, "fourier_on_front": fourier_on});
        }
        out.insert(sc.name.into(), result);
    }
    Ok(json!({
        "prep": format!("fv-prep default: border {}, fill {}", fv::prep::default_border(fv::prep::DEFAULT_FILL), fv::prep::DEFAULT_FILL.name()),
        "protocol": format!("iso scenes: view {STD_DIR:?}, whole picture; DVR scene: view {DVR_DIR:?}, central half of the slice (square image of 0.5*41*zoom pixels); zoom {}, steps {:?}, each resampler with the zoom on the slices and in the warp; time = median of {} runs (all cores); error against the exact render at step {}", s.sa_zoom, s.sa_steps, s.runs, s.sa_ref_step),
        "scenes": out,
    }))
}

/// Flops of one pruned inverse 2D transform of an I′×J′ slice from N_I/2+1 nonzero columns
/// (NUMERICS §7: columns along J′ complex, then c2r rows).
fn slice_fft_flops(n_i: usize, m_i: usize, m_j: usize) -> f64 {
    let l2 = |n: usize| (n as f64).log2();
    (n_i / 2 + 1) as f64 * 5.0 * m_j as f64 * l2(m_j) + m_j as f64 * 2.5 * m_i as f64 * l2(m_i)
}

/// Times `count` pruned inverse 2D transforms with rustfft/realfft alone (what the library's FFTs can
/// reach at best), on `threads` threads; returns GFLOP/s.
fn fft2_throughput(n_i: usize, m_i: usize, m_j: usize, count: usize, threads: usize) -> Result<f64, String> {
    use rayon::prelude::*;
    let cols = n_i / 2 + 1;
    let ifft = rustfft::FftPlanner::<f32>::new().plan_fft_inverse(m_j);
    let c2r = realfft::RealFftPlanner::<f32>::new().plan_fft_inverse(m_i);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())?;
    let z = fv::C32::new(0.0, 0.0);
    let per = count.div_ceil(threads.max(1));
    let t = Instant::now();
    // One worker per thread with its buffers allocated once; the input is refilled before every
    // transform (as the pipeline fills its padded spectrum) so the values stay finite.
    pool.install(|| {
        (0..threads.max(1)).into_par_iter().for_each(|_| {
            let mut colbuf = vec![z; cols * m_j];
            let mut row = vec![z; m_i / 2 + 1];
            let mut real = vec![0f32; m_i];
            let mut scr = vec![z; ifft.get_inplace_scratch_len().max(c2r.get_scratch_len())];
            for _ in 0..per {
                colbuf.fill(fv::C32::new(1.0, 0.5));
                for c in colbuf.chunks_exact_mut(m_j) {
                    ifft.process_with_scratch(c, &mut scr);
                }
                for j in 0..m_j {
                    row.fill(z);
                    for c in 0..cols.min(row.len()) {
                        row[c] = colbuf[c * m_j + j];
                    }
                    row[0].im = 0.0;
                    if m_i % 2 == 0 {
                        let l = row.len() - 1;
                        row[l].im = 0.0;
                    }
                    let _ = c2r.process_with_scratch(&mut row, &mut real, &mut scr);
                }
            }
        })
    });
    let count = per * threads.max(1);
    let secs = t.elapsed().as_secs_f64();
    Ok(count as f64 * slice_fft_flops(n_i, m_i, m_j) / secs / 1e9)
}

/// Times a batch of complex inverse FFTs of length `n`; returns GFLOP/s.
fn fft1_throughput(n: usize, count: usize, threads: usize) -> Result<f64, String> {
    use rayon::prelude::*;
    let ifft = rustfft::FftPlanner::<f32>::new().plan_fft_inverse(n);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| e.to_string())?;
    let per = count.div_ceil(threads.max(1));
    let t = Instant::now();
    pool.install(|| {
        (0..threads.max(1)).into_par_iter().for_each(|_| {
            let mut b = vec![fv::C32::new(0.0, 0.0); n];
            let mut scr = vec![fv::C32::new(0.0, 0.0); ifft.get_inplace_scratch_len()];
            for _ in 0..per {
                b.fill(fv::C32::new(1.0, 0.25));
                ifft.process_with_scratch(&mut b, &mut scr);
            }
        })
    });
    let count = per * threads.max(1);
    let secs = t.elapsed().as_secs_f64();
    Ok(count as f64 * 5.0 * n as f64 * (n as f64).log2() / secs / 1e9)
}

pub fn stage_timings(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let field = MarschnerLobbExt;
    let scratch = ctx.scratch.path().to_path_buf();
    let p: Prepared = scene::prepare_field(&field, 0, Window::None, &scratch, "rho_mlext_std")?;
    let look = scene::look(p.range, true)?;
    let threads_list: Vec<usize> = if s.name == "full" && !s.tiny { vec![0, 1] } else { vec![0] };
    let mut per = serde_json::Map::new();
    let mut throughput = Value::Null;
    for &threads in &threads_list {
        let v = View {
            dir: STD_DIR,
            zoom: s.std_zoom,
            step: s.std_step,
            iso: Some(0.5),
            zoom_in: ZoomIn::Slices,
            threads,
            size: None,
        };
        let label = if threads == 0 {
            format!("{}_threads", rayon::current_num_threads())
        } else {
            format!("{threads}_thread")
        };
        let mut rows = serde_json::Map::new();
        let methods: Vec<&str> = if threads == 1 { vec!["fourier"] } else { RESAMPLERS.to_vec() };
        for name in methods {
            // the median of s.runs for the Fourier method on all cores; one run for the slower
            // spatial baselines and the single-thread run (bounds the full suite's time)
            let runs = if name == "fourier" && threads == 0 { s.runs } else { 1 };
            let (r, times) = scene::render_fvs(&p, &v, name, &look, &scratch, runs)?;
            let pl = &r.plan;
            let ks = pl.samples();
            let (h_i, n_i, n_j, k_pad) = (ks.h_i(), ks.n_i(), ks.n_j(), ks.k_pad());
            let [m_i, m_j] = pl.zoomed().map_or([n_i, n_j], |z| z.m);
            let slices = r.report.slices_composited;
            let k_flops = 2.0 * h_i as f64 * n_j as f64 * 5.0 * k_pad as f64 * (k_pad as f64).log2();
            // four real fields per slice, two per complex transform along I′ (NUMERICS §7)
            let s_flops = 4.0 * slice_fft_flops(n_i, m_i, m_j) * slices as f64;
            let mut row = json!({
                "seconds_median": r.seconds, "seconds": times,
                "seconds_k_stage": r.report.seconds_k_stage, "seconds_slices": r.report.seconds_slices, "seconds_warp": r.report.seconds_warp,
                "slices_composited": slices, "slices_skipped": r.report.slices_skipped,
                "per_slice_seconds": r.report.seconds_slices / slices.max(1) as f64,
                "k_pad": k_pad, "slice_size": [m_i, m_j], "image": [pl.width(), pl.height()],
            });
            if name == "fourier" {
                row["k_stage_fft_gflops_achieved"] = json!(k_flops / r.report.seconds_k_stage / 1e9);
                row["slice_fft_gflops_achieved"] = json!(s_flops / r.report.seconds_slices / 1e9);
                if throughput.is_null() {
                    let nt = if threads == 0 { rayon::current_num_threads() } else { threads };
                    let count2 = if s.tiny { 8 } else { 200 };
                    let pencils = (2 * h_i * n_j).max(1);
                    throughput = json!({
                        "slice_fft_size": [m_i, m_j], "k_fft_len": k_pad, "threads": nt,
                        "rustfft_pruned_2d_c2r_gflops": fft2_throughput(n_i, m_i, m_j, count2, nt)?,
                        "rustfft_pruned_2d_c2r_gflops_1_thread": fft2_throughput(n_i, m_i, m_j, count2, 1)?,
                        "rustfft_c2c_k_gflops": fft1_throughput(k_pad, pencils, nt)?,
                        "rustfft_c2c_k_gflops_1_thread": fft1_throughput(k_pad, pencils, 1)?,
                        "flop_convention": "complex FFT 5 n log2 n, real 2.5 n log2 n; slice = 4 fields of the pruned 2D inverse (N_I/2+1 columns)",
                    });
                }
            }
            rows.insert(name.into(), row);
        }
        per.insert(label, Value::Object(rows));
    }
    Ok(json!({
        "protocol": format!("rho_mlext 41x41x80 (border 0), view {STD_DIR:?}, step {}, zoom {}, iso 0.5, shading, normal AOV; thesis Table 6.3 (one thread) and 6.4", s.std_step, s.std_zoom),
        "prep_seconds": p.prep_seconds,
        "renders": per,
        "fft_throughput": throughput,
        "thesis_table_6_3_seconds": {"riga_rendering": 888.225, "riga_preprocessing": 8.952, "k_inverse_ft": 7.292, "per_slice_ij_inverse_ft": 0.106, "warping": 1.652},
        "thesis_table_6_4_seconds": {"extent_2": 1883.693, "extent_4": 2639.742, "extent_6": 4553.953, "fd": 888.225},
    }))
}
