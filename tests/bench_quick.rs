//! Runs the real `fv-bench --suite quick --tiny` and checks the structure of results.json, that every
//! chart it lists exists (PNG and SVG), and the figures whose bound is known from mathematics (never
//! a timing): band-limited slices are zoomed and shifted to float32 rounding, the Fourier method has
//! the lowest error on ρ_mlext, a sampled step overshoots by the sinc value (14.1%) and by < 0.5%
//! with the Hamming window (NUMERICS §6), ρ_mlext is exact along z while ρ_ml rings at its seam, and
//! the failure cases give finite output without NaN.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn num(v: &Value, what: &str) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{what}: not a number: {v}"))
}

fn run_bench(dir: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_fv-bench"))
        .args(["--suite", "quick", "--tiny", "-o"])
        .arg(dir)
        .output()
        .expect("run fv-bench");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let text =
        std::fs::read_to_string(dir.join("results.json")).unwrap_or_else(|e| panic!("results.json: {e}\n{stderr}"));
    let v: Value = serde_json::from_str(&text).expect("results.json is JSON");
    assert!(out.status.success(), "fv-bench failed:\n{stderr}");
    v
}

#[test]
fn quick_tiny_suite_structure_and_known_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let v = run_bench(dir.path());

    // machine and provenance
    let m = &v["machine"];
    assert!(m["uname"].is_string() && m["nproc"].as_u64().unwrap_or(0) >= 1, "machine: {m}");
    assert!(m.get("cpu_model").is_some() && m.get("git_commit").is_some());
    assert_eq!(v["suite"]["name"], "quick");
    assert_eq!(v["suite"]["tiny"], true);

    // every experiment ran and none failed
    let e = &v["experiments"];
    for (n, name) in [
        "super_sampling",
        "shifting",
        "gradient_accuracy",
        "zoom_quality",
        "speed_accuracy",
        "stage_timings",
        "memory",
        "stability",
    ]
    .iter()
    .enumerate()
    {
        assert_eq!(e[name]["number"], n as u64 + 1, "{name}");
        assert!(e[name]["result"].get("error").is_none(), "{name} failed: {}", e[name]["result"]["error"]);
    }

    // charts exist, PNG and SVG, non-empty
    let charts = v["charts"].as_array().expect("charts list");
    assert!(charts.len() >= 20, "{} charts", charts.len());
    for c in charts {
        let p = dir.path().join(c.as_str().unwrap());
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        if p.extension().unwrap() == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", p.display());
        } else {
            assert!(String::from_utf8_lossy(&bytes).contains("<svg"), "{}", p.display());
        }
    }
    for stem in ["exp1_supersampling", "exp2_shifting", "exp5_dvr_rho_mlext_rms", "exp7_memory_vs_size"] {
        assert!(
            dir.path().join(format!("{stem}.png")).is_file() && dir.path().join(format!("{stem}.svg")).is_file(),
            "{stem}"
        );
    }

    // 1, 2: the thesis's result on ρ_mlext, and float32 rounding on a band-limited slice
    for (exp, key, flag) in [
        ("super_sampling", "zoom", "fourier_lowest_at_every_zoom"),
        ("shifting", "shift", "fourier_lowest_at_every_shift"),
    ] {
        let r = &e[exp]["result"];
        assert_eq!(r[flag]["holds"], true, "{exp}: {}", r[flag]);
        let rows = r["bandlimited"]["fourier"].as_array().unwrap();
        assert!(!rows.is_empty());
        for row in rows {
            let rms = num(&row["rms"], exp);
            assert!(rms < 1e-6, "{exp} band-limited at {key} {}: fourier RMS {rms}", row[key]);
        }
        // and the spatial kernels are not (they are the comparison, not exact)
        let lin = r["bandlimited"]["linear"].as_array().unwrap();
        assert!(lin.iter().any(|row| num(&row["rms"], exp) > 1e-3), "{exp}: linear is exact?");
    }

    // 3: gradients; every render finite, angles in range
    let g = &e["gradient_accuracy"]["result"]["results"];
    for ds in ["rho_ml", "rho_mlext"] {
        for b in ["border0", "border1"] {
            for m in ["fourier", "linear", "catmull-rom", "bspline", "cubic-4ef"] {
                let r = &g[ds][b][m];
                assert_eq!(r["finite"], true, "{ds} {b} {m}");
                let mean = num(&r["mean_deg"], "mean angle");
                assert!((0.0..=180.0).contains(&mean) && r["hits"].as_u64().unwrap() > 0, "{ds} {b} {m}: {r}");
                assert!(dir.path().join(r["image"].as_str().unwrap()).is_file());
            }
        }
    }

    // 5: every resampler with every image stage (exact, 4ef, 4ef warp-zoom) at every step, against
    // fv-bench's own ray caster; Pareto fronts for every scene; the error images exist
    let sa = &e["speed_accuracy"]["result"]["scenes"];
    let steps = v["suite"]["sa_steps"].as_array().unwrap().len();
    for sc in ["dvr_rho_mlext", "iso_rho_mlext", "iso_rho_ml"] {
        let x = &sa[sc];
        let metrics: &[&str] = if sc.starts_with("iso") { &["pareto_rms", "pareto_angle"] } else { &["pareto_rms"] };
        for m in metrics {
            assert!(!x[m]["front"].as_array().unwrap().is_empty(), "{sc} {m}");
            assert!(x[m]["fourier_on_front"].is_boolean() && x[m]["fourier_on_front_beyond_fastest"].is_boolean());
            assert!(x[m]["by_cpu_time"]["fourier_on_front_beyond_fastest"].is_boolean());
        }
        let rows = x["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 5 * 3 * steps, "{sc}: 5 resamplers x 3 image stages x {steps} steps");
        for stage in ["exact", "4ef", "4ef warp-zoom"] {
            assert!(rows.iter().filter(|r| r["image_stage"] == stage).count() == 5 * steps, "{sc} {stage}");
        }
        for r in rows {
            let rms = num(&r["rms"], "rms");
            assert!(rms > 0.0 && rms < 0.5, "{sc}: {r}");
            if sc.starts_with("iso") {
                assert!(r["iso"]["both_hit"].as_u64().unwrap() > 0, "{sc}: {r}");
            }
        }
        let imgs = x["error_images"].as_object().unwrap();
        // the analytic render and 5 resamplers x 3 stages at the finest step
        assert_eq!(imgs.len(), 1 + 15, "{sc}: {imgs:?}");
        for im in imgs.values() {
            for k in ["rgba_error", "normal_error"] {
                if let Some(f) = im.get(k) {
                    let b = std::fs::read(dir.path().join(f.as_str().unwrap())).unwrap();
                    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{f}");
                }
            }
            assert_eq!(im.get("normal_error").is_some(), sc.starts_with("iso"), "{sc}");
        }
    }

    // 7: the real binaries were measured, and every run stayed within its --mem (BENCHMARKS)
    let mem = &e["memory"]["result"];
    for row in mem["by_size"].as_array().unwrap() {
        assert_eq!(row["prep"]["ok"], true, "{row}");
        assert_eq!(row["render"]["ok"], true, "{row}");
        assert!(row["prep"]["peak_rss_bytes"].as_u64().unwrap() > 0);
    }
    let budgets = mem["by_budget"].as_array().unwrap();
    assert!(!budgets.is_empty());
    for row in budgets {
        let limit = num(&row["mem_mib"], "mem_mib") * 1048576.0;
        for tool in ["prep", "render"] {
            assert_eq!(row[tool]["ok"], true, "{tool} at --mem {}: {row}", row["mem"]);
            let peak = num(&row[tool]["peak_rss_bytes"], "peak");
            assert!(peak > 0.0 && peak <= limit, "{tool} at --mem {}: peak RSS {peak} B", row["mem"]);
            assert_eq!(row[format!("{tool}_within_budget")], true, "{row}");
        }
    }

    // 8: stability figures with known bounds
    let s = &e["stability"]["result"];
    let edge = &s["hard_edge_zoom16"];
    let rect = num(&edge["none"]["edge_overshoot_percent"], "rect overshoot");
    assert!((13.5..14.7).contains(&rect), "sinc overshoot of a sampled step is 14.1%, got {rect}");
    let ham = num(&edge["hamming"]["edge_overshoot_percent"], "hamming overshoot");
    assert!(ham < 0.5, "Hamming overshoot {ham}% (NUMERICS §6: < 0.5%)");
    let ring = &s["ringing_z_line"];
    assert!(num(&ring["rho_mlext"]["max_error_interior"], "mlext") < 1e-5, "{}", ring["rho_mlext"]);
    assert!(num(&ring["rho_mlext"]["overshoot_above_1"], "mlext") < 1e-5);
    assert!(num(&ring["rho_ml"]["overshoot_above_1"], "ml") > 0.05, "the ρ_ml z-seam must ring: {}", ring["rho_ml"]);
    assert!(
        num(&ring["rho_ml_hamming"]["overshoot_above_1"], "ml+hamming")
            < num(&ring["rho_ml"]["overshoot_above_1"], "ml")
    );
    // a whole shift of 5.3 as one phase ramp wraps the right edge round (NUMERICS §9: ~5% of the object)
    let w = &s["wrap_leakage"][0];
    assert_eq!(w["shift"], 5.3);
    let full = num(&w["full_ramp_energy_in_wrapped_columns"], "wrap");
    assert!(full > 0.01 && full < 0.5, "{w}");
    for case in ["huge_zoom", "tiny_step", "constant_volume_dvr", "constant_volume_iso"] {
        assert_eq!(s[case]["finite"], true, "{case}: {}", s[case]);
        assert_eq!(s[case]["nan_values"], 0, "{case}");
    }
    // band-limited volume at huge zoom and tiny step: still the exact function
    for case in ["huge_zoom", "tiny_step"] {
        assert!(num(&s[case]["max_abs_diff_vs_exact"], case) < 1e-3, "{case}: {}", s[case]);
    }
    for (k, r) in s["small_dimensions"].as_object().unwrap() {
        assert!(r.get("error").is_none(), "{k}: {r}");
        assert_eq!(r["finite"], true, "{k}");
        assert_eq!(r["nan_values"], 0, "{k}");
    }
    for (name, sw) in s["axis_switch"].as_object().unwrap() {
        let k = sw["k_axes"].as_array().unwrap();
        assert_ne!(k[1], k[2], "{name}: the two views straddle the switch");
        assert!(num(&sw["mean_abs_diff_across_switch_44.95_45.05"], name).is_finite());
    }
}

/// Regression: a 12×10×1 band-limited volume prepared with a one-voxel border and rendered looking
/// nearly along z once panicked in the K stage (no resampled slice inside the one-sample extent).
/// The plan now puts a slice exactly on a one-sample axis, and an empty slice range renders empty.
#[test]
fn small_dimension_with_border_renders() {
    use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
    use fv::synth::Field;
    let field = fv::synth::Bandlimited::new([12, 10, 1], 4);
    let d = field.dims();
    let data: Vec<f32> =
        (0..d[0] * d[1]).map(|p| field.value([(p % d[0]) as f64, (p / d[0]) as f64, 0.0]) as f32).collect();
    struct Mem(fv::volume::VolumeMeta, Vec<f32>);
    impl fv::volume::PlaneReader for Mem {
        fn meta(&self) -> &fv::volume::VolumeMeta {
            &self.0
        }
        fn read_plane(&mut self, _z: usize, out: &mut [f32]) -> fv::Result<()> {
            out.copy_from_slice(&self.1);
            Ok(())
        }
    }
    let meta =
        fv::volume::VolumeMeta { dims: d, spacing: [1.0; 3], dtype: fv::volume::Dtype::F32, source: "memory".into() };
    let mut vol = Mem(meta, data);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.fvs");
    let plan = fv::prep::PrepPlan::new(&vol.0, &fv::prep::PrepOptions { border: 1, ..Default::default() }).unwrap();
    fv::prep::run(&mut vol, &plan, &path, true).unwrap();
    let fvs = fv::store::Fvs::open(&path).unwrap();
    let h = fvs.header();
    let geom = fv::factor::StoredGeom::from(h);
    // both image stages: fv-render's default (exact) and the 4EF warp of the original report
    for warp in [fv::plan::Warp::Exact, fv::plan::Warp::Cubic4ef] {
        let opts = RenderOptions {
            view: fv::view::ViewSpec {
                dir: [0.4, -0.3, 1.0],
                up: None,
                center: None,
                zoom: 2.0,
                size: Some([40, 40]),
                projection: fv::view::Projection::Orthographic,
            },
            step: 0.5,
            iso: None,
            shading: true,
            aov_normal: true,
            aov_depth: true,
            resampler: Resampler::Fourier,
            warp,
            zoom_in: ZoomIn::Slices,
            slice_eval: SliceEval::Auto,
            mem: 1 << 30,
            threads: fv::util::all_threads(),
            space_skip: true,
        };
        let rp = RenderPlan::new(&geom, &opts).unwrap();
        let look = fv::render::Appearance {
            tf: fv::render::tf::TransferFunction::preset("grey", h.value_min, h.value_max).unwrap(),
            shading: None,
            background: [0.0; 3],
            iso_rgb: [1.0; 3],
        };
        let (img, _) = fv::render::render_file(&fvs, &rp, &look, dir.path(), true)
            .expect("renders (or a typed error), never panics");
        assert!(img.ch.iter().all(|c| c.iter().all(|v| v.is_finite())));
        assert_eq!(rp.slice_count(), 1, "one resampled slice lies exactly on the one-sample axis");
        assert!(img.ch[3].iter().sum::<f32>() > 0.0, "{warp:?}: the one-sample slab is drawn");
    }
}

/// BENCHMARKS, experiment 3 (full suite, the sizes the document reports): the Fourier
/// (derivative-theorem) normals have the lowest mean error of all resamplers in every case (ρ_ml and
/// ρ_mlext, border 0 and 1), and a one-voxel border lowers the Fourier error on both. The angles are
/// deterministic; the run takes about a minute of CPU.
#[test]
fn gradient_accuracy_full_suite_as_documented() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fv-bench"))
        .args(["--suite", "full", "--only", "3", "-o"])
        .arg(dir.path())
        .output()
        .expect("run fv-bench");
    assert!(out.status.success(), "fv-bench failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap()).unwrap();
    let g = &v["experiments"]["gradient_accuracy"]["result"]["results"];
    let mean = |ds: &str, b: &str, m: &str| num(&g[ds][b][m]["mean_deg"], "mean angle");
    for ds in ["rho_ml", "rho_mlext"] {
        for b in ["border0", "border1"] {
            let f = mean(ds, b, "fourier");
            for m in ["linear", "catmull-rom", "bspline", "cubic-4ef"] {
                assert!(f < mean(ds, b, m), "{ds} {b}: fourier {f}° is not below {m} {}°", mean(ds, b, m));
            }
            assert_eq!(g[ds][b]["lowest_mean"], "fourier", "{ds} {b}");
        }
        assert!(mean(ds, "border1", "fourier") < mean(ds, "border0", "fourier"), "{ds}: border 1 helps Fourier");
    }
}

/// BENCHMARKS, experiment 5 (full suite, one timed run per configuration: the errors do not depend
/// on the timing): against fv-bench's own ray caster, the Fourier method with the exact image stage
/// (fv-render's default) has a lower DVR image error than every spatial resampler with any image
/// stage at any step, and a lower error than the Fourier method through the 4EF warp at every step;
/// on both iso scenes its mean normal error is below the 4EF-warp path's and below every spatial
/// resampler's at every step. The comparison's floor (fv's analytic render at the reference's step)
/// is small: the ray caster and fv agree on the camera contract. The Pareto fronts are wall-time
/// observations and are not asserted.
#[test]
fn speed_accuracy_full_suite_errors_as_documented() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_fv-bench"))
        .args(["--suite", "full", "--only", "5", "--runs", "1", "-o"])
        .arg(dir.path())
        .output()
        .expect("run fv-bench");
    assert!(out.status.success(), "fv-bench failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap()).unwrap();
    let r = &v["experiments"]["speed_accuracy"]["result"];
    let ref_step = num(&v["suite"]["sa_ref_step"], "ref step");
    for (sc, iso) in [("dvr_rho_mlext", false), ("iso_rho_mlext", true), ("iso_rho_ml", true)] {
        let x = &r["scenes"][sc];
        let rows = x["rows"].as_array().unwrap();
        let err = |q: &Value| if iso { num(&q["iso"]["mean_angle_deg"], "angle") } else { num(&q["rms"], "rms") };
        let pick = |m: &str, stage: &str| -> Vec<&Value> {
            rows.iter().filter(|q| q["resampler"] == m && q["image_stage"] == stage).collect()
        };
        let exact = pick("fourier", "exact");
        let warped = pick("fourier", "4ef");
        assert_eq!(exact.len(), 4, "{sc}");
        let worst_exact = exact.iter().map(|q| err(q)).fold(0.0, f64::max);
        for q in rows.iter().filter(|q| q["resampler"] != "fourier") {
            assert!(
                worst_exact < err(q),
                "{sc}: fourier (exact) up to {worst_exact} is not below {} ({}) step {}: {}",
                q["resampler"],
                q["image_stage"],
                q["step"],
                err(q)
            );
        }
        for (e, w) in exact.iter().zip(&warped) {
            assert_eq!(e["step"], w["step"]);
            assert!(err(e) < err(w), "{sc} step {}: exact {} vs 4ef {}", e["step"], err(e), err(w));
        }
        let floor = x["analytic_exact_stage"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| num(&q["step"], "step") == ref_step)
            .expect("the analytic render at the reference step");
        if iso {
            let a = num(&floor["iso"]["mean_angle_deg"], "floor angle");
            assert!(a < 0.5, "{sc}: fv's analytic render vs the ray caster: {a} degrees");
        } else {
            let e = num(&floor["rms"], "floor rms");
            assert!(e < 1e-3, "{sc}: fv's analytic render vs the ray caster: RMS {e}");
        }
    }
}
