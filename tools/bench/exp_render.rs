//! Render experiments: 3 (gradient accuracy, thesis §6.2.4, Figs. 6.11/6.12), 4 (zoom on the slices vs
//! in the warp, §6.2.5, Fig. 6.13), 5 (speed–accuracy Pareto charts) and 6 (stage timings of the
//! standard scene, Tables 6.3/6.4, and the FFT throughput rustfft alone reaches). Every render is a
//! real `render_file` of a `.fvs` prepared from the sampled exact function; the ground truth is the
//! same function (`render_field`, and its analytic gradient at each hit).

use super::chart::{self, Chart, Marker, Series};
use super::raycast;
use super::scene::{self, Prepared, View, RESAMPLERS};
use super::{Ctx, Suite};
use fv::plan::{Warp, ZoomIn};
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
    // fv-render's default image stage: every slice evaluated where each pixel's ray crosses it.
    View {
        dir: ISO_DIR,
        zoom,
        step,
        iso: Some(0.5),
        zoom_in: ZoomIn::Slices,
        warp: Warp::Exact,
        threads: 0,
        size: None,
    }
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
        "protocol": format!("iso 0.5, view dir {ISO_DIR:?}, zoom {}, step {}; image stage --warp exact (fv-render's default: each slice evaluated where every pixel's ray crosses it; the exact render evaluates the analytic function and gradient at the same crossings, so only the reconstruction from the samples differs); normal AOV vs the exact render's normal where both hit the same surface (alpha >= 0.99, depths within one voxel); vs_gradient_at_hit: vs the analytic gradient at the hit point reconstructed from pixel + depth AOV; grey images 255 = 20 degrees", s.grad_zoom, s.grad_step),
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
    // The reference: the exact function where every pixel's own ray crosses each slice (the
    // exact image stage of the analytic render), so the warp's own error is counted too.
    let exact = scene::render_exact(&field, 0, &vs, &look, p.range)?;
    let mut rows = serde_json::Map::new();
    for name in ["fourier", "cubic-4ef", "linear"] {
        // The experiment is about the 4EF path's two places to zoom; the exact image stage (which
        // has no intermediate image to zoom) is the comparison.
        for (warp, zi, label) in STAGES {
            let v = View { zoom_in: zi, warp, ..vs.clone() };
            let (r, times) = scene::render_fvs(&p, &v, name, &look, &scratch, s.runs)?;
            let st = scene::angle_errors_vs(&r, &exact, field.spacing()[0])?;
            let png = format!("exp4_{name}_{}.png", label.replace(' ', "_"));
            fv::render::write_output(&ctx.out.join(&png), &r.img, &look, false).map_err(|e| e.to_string())?;
            rows.insert(
                format!("{name}/{label}"),
                json!({"rms_vs_exact": scene::rms_rgba(&r.img, &exact.img), "mean_deg": st.mean, "p95_deg": st.p95,
                       "seconds_median": r.seconds, "seconds": times, "slice_size": r.plan.zoomed().map(|z| z.m), "image": png,
                       "load_avg_1min": super::load_avg()}),
            );
        }
    }
    let png = "exp4_analytic.png".to_string();
    fv::render::write_output(&ctx.out.join(&png), &exact.img, &look, false).map_err(|e| e.to_string())?;
    Ok(json!({
        "protocol": format!("rho_mlext iso 0.5, view {ISO_DIR:?}, zoom {} step {}; --warp 4ef with the zoom done on the slices (zero padding / kernel: '4ef') or in the warp (4EF filter of the unzoomed intermediate image: '4ef warp-zoom'), and --warp exact (no intermediate image) for comparison; RMS of RGBA and normal error against the exact render with the exact image stage (the analytic function and gradient where every pixel's ray crosses each slice)", vs.zoom, vs.step),
        "results": rows,
        "analytic_image": png,
    }))
}

struct Scene {
    name: &'static str,
    field: Box<dyn Field>,
    iso: Option<f64>,
    dir: [f64; 3],
}

/// The image stages of experiment 5: fv-render's default (every slice evaluated where each pixel's
/// ray crosses it) and the thesis's 4EF warp of an intermediate image zoomed on the slices or in
/// the warp.
const STAGES: [(Warp, ZoomIn, &str); 3] = [
    (Warp::Exact, ZoomIn::Slices, "exact"),
    (Warp::Cubic4ef, ZoomIn::Slices, "4ef"),
    (Warp::Cubic4ef, ZoomIn::Warp, "4ef warp-zoom"),
];

/// CPU seconds (user + system, all threads) of this process so far.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct it is given and reads nothing else.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

/// One point of a chart: label ("resampler (stage)"), wall seconds, CPU seconds, error.
struct Pt {
    label: String,
    resampler: &'static str,
    stage: &'static str,
    step: f64,
    wall: f64,
    cpu: f64,
    err: f64,
}

/// The Pareto analysis of one metric: the front (by wall time and by CPU time), whether Fourier is
/// on it, and whether it is on it anywhere but at its own fastest configuration; plus, for every
/// Fourier point, the lowest error any other resampler reaches in at most the same wall time.
fn pareto_report(pts: &[Pt]) -> Value {
    let front_of = |x: &dyn Fn(&Pt) -> f64| chart::pareto(&pts.iter().map(|p| (x(p), p.err)).collect::<Vec<_>>());
    let name = |i: usize| format!("{} step {}", pts[i].label, pts[i].step);
    let fourier: Vec<usize> = (0..pts.len()).filter(|&i| pts[i].resampler == "fourier").collect();
    let analyse = |front: &[usize], x: &dyn Fn(&Pt) -> f64| {
        let fastest = fourier.iter().copied().min_by(|&a, &b| x(&pts[a]).total_cmp(&x(&pts[b])));
        let on: Vec<usize> = front.iter().copied().filter(|i| pts[*i].resampler == "fourier").collect();
        let beyond: Vec<String> = on.iter().filter(|&&i| Some(i) != fastest).map(|&i| name(i)).collect();
        json!({
            "front": front.iter().map(|&i| name(i)).collect::<Vec<_>>(),
            "fourier_on_front": !on.is_empty(),
            "fourier_fastest": fastest.map(name),
            "fourier_on_front_beyond_fastest": !beyond.is_empty(),
            "fourier_front_points_beyond_fastest": beyond,
        })
    };
    let wall = front_of(&|p| p.wall);
    let cpu = front_of(&|p| p.cpu);
    let mut by_wall = analyse(&wall, &|p| p.wall);
    by_wall["by_cpu_time"] = analyse(&cpu, &|p| p.cpu);
    let best = |f: &dyn Fn(&Pt) -> bool| {
        pts.iter().filter(|p| f(p) && p.err.is_finite()).map(|p| p.err).fold(f64::INFINITY, f64::min)
    };
    by_wall["lowest_error_fourier"] = json!(best(&|p| p.resampler == "fourier"));
    by_wall["lowest_error_other"] = json!(best(&|p| p.resampler != "fourier"));
    by_wall["fourier_vs_others_at_equal_time"] = fourier
        .iter()
        .map(|&i| {
            let p = &pts[i];
            let other = pts
                .iter()
                .filter(|q| q.resampler != "fourier" && q.wall <= p.wall && q.err.is_finite())
                .min_by(|a, b| a.err.total_cmp(&b.err));
            json!({"fourier": name(i), "seconds": p.wall, "error": p.err,
                   "best_other_within_time": other.map(|q| format!("{} step {}", q.label, q.step)),
                   "best_other_error": other.map(|q| q.err)})
        })
        .collect();
    by_wall
}

pub fn speed_accuracy(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let scratch = ctx.scratch.path().to_path_buf();
    let scenes = vec![
        Scene { name: "dvr_rho_mlext", field: Box::new(MarschnerLobbExt), iso: None, dir: DVR_DIR },
        Scene { name: "iso_rho_mlext", field: Box::new(MarschnerLobbExt), iso: Some(0.5), dir: STD_DIR },
        Scene { name: "iso_rho_ml", field: Box::new(MarschnerLobb), iso: Some(0.5), dir: STD_DIR },
    ];
    let finest = s.sa_steps.iter().copied().fold(f64::INFINITY, f64::min);
    let mut out = serde_json::Map::new();
    for sc in &scenes {
        let field = sc.field.as_ref();
        // fv-prep's default border and fill (issue #11): the new default on the chart.
        let border = fv::prep::default_border(fv::prep::DEFAULT_FILL);
        let p = scene::prepare_field(field, border, Window::None, &scratch, sc.name)?;
        let look = scene::look(p.range, sc.iso.is_some())?;
        let base = View {
            dir: sc.dir,
            zoom: s.sa_zoom,
            step: s.sa_ref_step,
            iso: sc.iso,
            zoom_in: ZoomIn::Slices,
            warp: Warp::Exact,
            threads: 0,
            size: None,
        };
        // The picture's size is the camera's (the same for every image stage).
        let size_plan = fv::plan::RenderPlan::new(&p.geom, &base.options(fv::plan::Resampler::Fourier))
            .map_err(|e| e.to_string())?;
        let contract = raycast::Contract::new(field, sc.dir, s.sa_zoom, size_plan.width(), size_plan.height());
        let rlook = scene::ref_look(&look);
        let reference = match sc.iso {
            Some(iso) => raycast::iso(&contract, field, iso, s.sa_ref_step, &rlook),
            None => raycast::dvr(&contract, field, s.sa_ref_step, &rlook),
        };
        let err_of = |img: &fv::render::film::Planes| -> Result<(f64, Option<scene::IsoVsRef>), String> {
            let rms = scene::rms_vs_ref(img, &reference);
            Ok((rms, if sc.iso.is_some() { Some(scene::iso_vs_ref(img, &reference)?) } else { None }))
        };
        let iso_json = |st: &Option<scene::IsoVsRef>| match st {
            Some(st) => json!({"mean_angle_deg": st.mean_deg, "median_angle_deg": st.median_deg,
                               "mean_depth_error": st.mean_depth, "median_depth_error": st.median_depth,
                               "both_hit": st.both, "only_render_hits": st.only_render, "only_reference_hits": st.only_reference}),
            None => Value::Null,
        };
        let mut images = serde_json::Map::new();
        let mut put_images =
            |key: String, img: &fv::render::film::Planes, st: &Option<scene::IsoVsRef>| -> Result<(), String> {
                let png = format!("exp5_{}_{}_err.png", sc.name, key.replace([' ', '/'], "_"));
                chart::write_grey(&ctx.out.join(&png), img.w, img.h, &scene::error_image(img, &reference))?;
                let mut e = json!({"rgba_error": png});
                if let Some(st) = st {
                    let png = format!("exp5_{}_{}_normal_err.png", sc.name, key.replace([' ', '/'], "_"));
                    chart::write_grey(&ctx.out.join(&png), st.w, st.h, &scene::iso_error_image(st))?;
                    e["normal_error"] = json!(png);
                }
                images.insert(key, e);
                Ok(())
            };
        // fv's own --analytic render with the exact image stage at every step: the exact function
        // at fv's sample positions, i.e. what a perfect reconstruction would give at that step.
        let mut analytic = Vec::new();
        for &step in s.sa_steps.iter().chain([s.sa_ref_step].iter()) {
            let v = View { step, ..base.clone() };
            let a = scene::render_exact(field, border, &v, &look, p.range)?;
            let (rms, st) = err_of(&a.img)?;
            if step == finest {
                put_images(format!("analytic step {step}"), &a.img, &st)?;
            }
            analytic.push(json!({"step": step, "rms": rms, "iso": iso_json(&st), "seconds": a.seconds}));
        }
        let mut pts: Vec<Pt> = Vec::new();
        let mut pts_angle: Vec<Pt> = Vec::new();
        let mut rows = Vec::new();
        for name in RESAMPLERS {
            for (warp, zi, label) in STAGES {
                for &step in &s.sa_steps {
                    let v = View { step, zoom_in: zi, warp, ..base.clone() };
                    let c0 = cpu_seconds();
                    let (r, times) = scene::render_fvs(&p, &v, name, &look, &scratch, s.runs)?;
                    let cpu = (cpu_seconds() - c0) / s.runs.max(1) as f64;
                    let (rms, st) = err_of(&r.img)?;
                    let lab = format!("{name} ({label})");
                    if step == finest {
                        put_images(format!("{name} {label} step {step}"), &r.img, &st)?;
                    }
                    let pt =
                        |err| Pt { label: lab.clone(), resampler: name, stage: label, step, wall: r.seconds, cpu, err };
                    pts.push(pt(rms));
                    if let Some(st) = &st {
                        pts_angle.push(pt(st.mean_deg));
                    }
                    rows.push(json!({"resampler": name, "image_stage": label, "warp": warp.name(), "zoom_in": format!("{zi:?}").to_lowercase(),
                                     "step": step, "seconds_median": r.seconds, "seconds": times, "cpu_seconds_mean": cpu,
                                     "rms": rms, "iso": iso_json(&st), "load_avg_1min": super::load_avg()}));
                }
            }
        }
        let mut result = json!({
            "image": [reference.w, reference.h],
            "reference": format!("fv-bench's own ray caster (tools/bench/raycast.rs): the exact function along each pixel's ray, {} every {} voxel from the box entry; {:.1} s",
                                 if sc.iso.is_some() { "first crossing by marching plus bisection, exact normal and depth," } else { "emission-absorption samples" }, s.sa_ref_step, reference.seconds),
            "analytic_exact_stage": analytic,
            "rows": rows,
            "error_images": images,
        });
        let metrics: Vec<(&str, &Vec<Pt>)> =
            if sc.iso.is_some() { vec![("rms", &pts), ("angle", &pts_angle)] } else { vec![("rms", &pts)] };
        for (metric, set) in metrics {
            let xy: Vec<(f64, f64)> = set.iter().map(|p| (p.wall, p.err)).collect();
            let front = chart::pareto(&xy);
            let mut names: Vec<String> = set.iter().map(|p| p.label.clone()).collect();
            names.dedup();
            let series: Vec<Series> = names
                .iter()
                .map(|n| {
                    let st = set.iter().find(|p| &p.label == n).map_or("exact", |p| p.stage);
                    let mut se =
                        Series::new(n.clone(), set.iter().filter(|p| &p.label == n).map(|p| (p.wall, p.err)).collect());
                    se.marker = match st {
                        "exact" => Marker::Circle,
                        "4ef" => Marker::Triangle,
                        _ => Marker::Cross,
                    };
                    se
                })
                .collect();
            let title = format!(
                "{}: wall time vs {} (grey: Pareto front; o exact, ^ 4ef, x 4ef warp-zoom)",
                sc.name,
                if metric == "rms" { "image RMS" } else { "mean normal error" }
            );
            let files = chart::draw(
                &ctx.out.join(format!("exp5_{}_{}", sc.name, metric)),
                &Chart {
                    title: &title,
                    x_label: "wall time (s, median)",
                    y_label: if metric == "rms" {
                        "RMS error vs ray-cast reference"
                    } else {
                        "mean angular error (deg)"
                    },
                    log_x: true,
                    log_y: true,
                    front: Some(front.iter().map(|&i| xy[i]).collect()),
                },
                &series,
            )?;
            ctx.add_charts(files);
            result[format!("pareto_{metric}")] = pareto_report(set);
        }
        out.insert(sc.name.into(), result);
    }
    Ok(json!({
        "prep": format!("fv-prep default: border {}, fill {}", fv::prep::default_border(fv::prep::DEFAULT_FILL), fv::prep::DEFAULT_FILL.name()),
        "protocol": format!("DVR scene: view {DVR_DIR:?}; iso scenes: view {STD_DIR:?}; whole picture (fv's default size), zoom {}, steps {:?}; every resampler with each image stage: exact (--warp exact, the default), 4ef (--warp 4ef, zoom on the slices), 4ef warp-zoom (--warp 4ef --zoom-in warp); time = median wall time of {} runs (all cores; CPU time recorded too); error against fv-bench's own ray caster (the exact function along each pixel's ray, step {}): RMS of RGBA, and for iso the mean angle between the normal AOV and the exact normal at the true first crossing over the pixels where both hit; error images at step {finest}: max |RGBA error| per pixel, 255 = {}; normal error 255 = 20 degrees", s.sa_zoom, s.sa_steps, s.runs, s.sa_ref_step, scene::ERR_IMAGE_FULL_SCALE),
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
            warp: Warp::Exact,
            threads,
            size: None,
        };
        let label = if threads == 0 {
            format!("{}_threads", rayon::current_num_threads())
        } else {
            format!("{threads}_thread")
        };
        let mut rows = serde_json::Map::new();
        // Every resampler with fv-render's default image stage (exact), and the Fourier method with
        // the thesis's 4EF warp (`fourier/4ef`), whose slice stage is the zoomed 2D inverse FFTs the
        // throughput figures below count.
        let mut methods: Vec<(&str, Warp, String)> = if threads == 1 {
            vec![("fourier", Warp::Exact, "fourier".into())]
        } else {
            RESAMPLERS.iter().map(|&n| (n, Warp::Exact, n.to_string())).collect()
        };
        methods.insert(1, ("fourier", Warp::Cubic4ef, "fourier/4ef".into()));
        for (name, warp, key) in methods {
            // the median of s.runs for the Fourier method on all cores; one run for the slower
            // spatial baselines and the single-thread run (bounds the full suite's time)
            let runs = if name == "fourier" && threads == 0 { s.runs } else { 1 };
            let v = View { warp, ..v.clone() };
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
                "k_pad": k_pad, "slice_size": pl.zoomed().map(|z| z.m), "image": [pl.width(), pl.height()],
                "warp": warp.name(), "load_avg_1min": super::load_avg(),
            });
            if name == "fourier" && warp == Warp::Cubic4ef {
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
            rows.insert(key, row);
        }
        per.insert(label, Value::Object(rows));
    }
    Ok(json!({
        "protocol": format!("rho_mlext 41x41x80 (border 0), view {STD_DIR:?}, step {}, zoom {}, iso 0.5, shading, normal AOV; --warp exact (the default) for every resampler, and fourier/4ef = --warp 4ef (the thesis's pipeline: zoomed slices, intermediate image, 4EF warp); thesis Table 6.3 (one thread) and 6.4", s.std_step, s.std_zoom),
        "prep_seconds": p.prep_seconds,
        "renders": per,
        "fft_throughput": throughput,
        "thesis_table_6_3_seconds": {"riga_rendering": 888.225, "riga_preprocessing": 8.952, "k_inverse_ft": 7.292, "per_slice_ij_inverse_ft": 0.106, "warping": 1.652},
        "thesis_table_6_4_seconds": {"extent_2": 1883.693, "extent_4": 2639.742, "extent_6": 4553.953, "fd": 888.225},
    }))
}
