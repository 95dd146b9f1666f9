//! Experiment 7: peak resident memory and wall time of the real `fv-prep` and `fv-render` binaries
//! (run under `/usr/bin/time -v`) against the volume size (CT-like phantom from `fv-synth`) and
//! against `--mem`; fits the exponent of time vs N. The binaries are found next to this executable.

use super::chart::{self, Chart, Series};
use super::{Ctx, Suite};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::Command;

fn sibling(name: &str) -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
    let dir = exe.parent().ok_or("current_exe has no directory")?;
    let p = dir.join(name);
    if p.is_file() {
        Ok(p)
    } else {
        Err(format!("{} not found next to fv-bench (build every binary: cargo build --release --bins)", p.display()))
    }
}

/// One measured run: exit status, peak RSS (bytes), wall seconds, and stderr's last line on failure.
#[derive(Debug)]
struct Measured {
    ok: bool,
    rss: Option<u64>,
    seconds: Option<f64>,
    message: String,
}

fn parse_wall(s: &str) -> Option<f64> {
    // "h:mm:ss" or "m:ss.ss"
    let parts: Vec<&str> = s.trim().split(':').collect();
    let mut t = 0.0;
    for p in parts {
        t = t * 60.0 + p.trim().parse::<f64>().ok()?;
    }
    Some(t)
}

fn timed(bin: &Path, args: &[String]) -> Result<Measured, String> {
    let time = Path::new("/usr/bin/time");
    if !time.is_file() {
        return Err("/usr/bin/time not found (apt-get install time)".into());
    }
    let out =
        Command::new(time).arg("-v").arg(bin).args(args).output().map_err(|e| format!("{}: {e}", bin.display()))?;
    let err = String::from_utf8_lossy(&out.stderr);
    let mut rss = None;
    let mut seconds = None;
    for l in err.lines() {
        let l = l.trim();
        if let Some(v) = l.strip_prefix("Maximum resident set size (kbytes):") {
            rss = v.trim().parse::<u64>().ok().map(|k| k * 1024);
        }
        if l.starts_with("Elapsed (wall clock) time") {
            seconds = l.rsplit_once("): ").and_then(|(_, v)| parse_wall(v));
        }
    }
    let message = err.lines().find(|l| l.contains("fv-")).unwrap_or("").trim().to_string();
    Ok(Measured { ok: out.status.success(), rss, seconds, message })
}

fn run_ok(bin: &Path, args: &[String]) -> Result<(), String> {
    let out = Command::new(bin).args(args).output().map_err(|e| format!("{}: {e}", bin.display()))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{} {:?}: {}", bin.display(), args, String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Least-squares slope of log y against log x.
pub fn loglog_slope(pts: &[(f64, f64)]) -> Option<f64> {
    let p: Vec<(f64, f64)> = pts.iter().filter(|(x, y)| *x > 0.0 && *y > 0.0).map(|(x, y)| (x.ln(), y.ln())).collect();
    if p.len() < 2 {
        return None;
    }
    let n = p.len() as f64;
    let (mx, my) = (p.iter().map(|q| q.0).sum::<f64>() / n, p.iter().map(|q| q.1).sum::<f64>() / n);
    let sxx: f64 = p.iter().map(|q| (q.0 - mx).powi(2)).sum();
    let sxy: f64 = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

fn m_json(m: &Measured) -> Value {
    json!({"ok": m.ok, "peak_rss_bytes": m.rss, "seconds": m.seconds, "message": if m.ok { Value::Null } else { json!(m.message) }})
}

fn render_args(fvs: &Path, png: &Path, mem: &str) -> Vec<String> {
    ["-q", "--view-dir", "1,0.7,0.5", "--step", "1", "--zoom", "1", "--mem", mem, "-o"]
        .iter()
        .map(|s| s.to_string())
        .chain([png.display().to_string(), fvs.display().to_string()])
        .collect()
}

fn prep_args(nrrd: &Path, fvs: &Path, mem: &str) -> Vec<String> {
    vec![nrrd.display().to_string(), "-o".into(), fvs.display().to_string(), "-q".into(), "--mem".into(), mem.into()]
}

pub fn memory(ctx: &mut Ctx, s: &Suite) -> Result<Value, String> {
    let (synth, prep, render) = (sibling("fv-synth")?, sibling("fv-prep")?, sibling("fv-render")?);
    let dir = ctx.scratch.path().join("memory");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let make = |n: usize| -> Result<PathBuf, String> {
        let nrrd = dir.join(format!("phantom{n}.nrrd"));
        run_ok(
            &synth,
            &["phantom".into(), "--dims".into(), n.to_string(), "-q".into(), "-o".into(), nrrd.display().to_string()],
        )?;
        Ok(nrrd)
    };
    let mut by_size = Vec::new();
    let (mut t_prep, mut t_render, mut r_prep, mut r_render) = (vec![], vec![], vec![], vec![]);
    for &n in &s.mem_sizes {
        let nrrd = make(n)?;
        let fvs = dir.join(format!("phantom{n}.fvs"));
        let png = dir.join(format!("phantom{n}.png"));
        let mp = timed(&prep, &prep_args(&nrrd, &fvs, "2G"))?;
        let mr = if mp.ok {
            timed(&render, &render_args(&fvs, &png, "2G"))?
        } else {
            Measured { ok: false, rss: None, seconds: None, message: "no .fvs".into() }
        };
        let nf = n as f64;
        if let (true, Some(t), Some(r)) = (mp.ok, mp.seconds, mp.rss) {
            t_prep.push((nf, t));
            r_prep.push((nf, r as f64 / (1 << 20) as f64));
        }
        if let (true, Some(t), Some(r)) = (mr.ok, mr.seconds, mr.rss) {
            t_render.push((nf, t));
            r_render.push((nf, r as f64 / (1 << 20) as f64));
        }
        by_size.push(json!({"n": n, "input_bytes": std::fs::metadata(&nrrd).map(|m| m.len()).ok(),
                            "fvs_bytes": std::fs::metadata(&fvs).map(|m| m.len()).ok(), "prep": m_json(&mp), "render": m_json(&mr)}));
        let _ = std::fs::remove_file(&nrrd);
        let _ = std::fs::remove_file(&fvs);
    }
    // Against --mem at one size.
    let n = s.mem_budget_size;
    let nrrd = make(n)?;
    let mut by_budget = Vec::new();
    let (mut bp, mut br) = (vec![], vec![]);
    let fvs_full = dir.join("budget-ref.fvs");
    let ref_prep = timed(&prep, &prep_args(&nrrd, &fvs_full, "2G"))?;
    for b in &s.mem_budgets {
        let bytes = fv::util::parse_bytes(b).map_err(|e| e.to_string())? as f64 / (1 << 20) as f64;
        let fvs = dir.join(format!("budget-{b}.fvs"));
        let png = dir.join(format!("budget-{b}.png"));
        let mp = timed(&prep, &prep_args(&nrrd, &fvs, b))?;
        let src = if ref_prep.ok { &fvs_full } else { &fvs };
        let mr = timed(&render, &render_args(src, &png, b))?;
        if let (true, Some(r)) = (mp.ok, mp.rss) {
            bp.push((bytes, r as f64 / (1 << 20) as f64));
        }
        if let (true, Some(r)) = (mr.ok, mr.rss) {
            br.push((bytes, r as f64 / (1 << 20) as f64));
        }
        by_budget.push(json!({"mem": b, "mem_mib": bytes, "prep": m_json(&mp), "render": m_json(&mr),
                              "prep_within_budget": mp.rss.map(|r| r as f64 / (1 << 20) as f64 <= bytes),
                              "render_within_budget": mr.rss.map(|r| r as f64 / (1 << 20) as f64 <= bytes)}));
        let _ = std::fs::remove_file(&fvs);
    }
    let files = chart::draw(
        &ctx.out.join("exp7_memory_vs_size"),
        &Chart {
            title: "Peak RSS vs volume size N (phantom N^3, --mem 2G)",
            x_label: "N",
            y_label: "peak RSS (MiB)",
            log_x: true,
            log_y: true,
            front: None,
        },
        &[Series::new("fv-prep", r_prep.clone()), Series::new("fv-render", r_render.clone())],
    )?;
    ctx.add_charts(files);
    let files = chart::draw(
        &ctx.out.join("exp7_time_vs_size"),
        &Chart {
            title: "Wall time vs volume size N",
            x_label: "N",
            y_label: "seconds",
            log_x: true,
            log_y: true,
            front: None,
        },
        &[Series::new("fv-prep", t_prep.clone()), Series::new("fv-render", t_render.clone())],
    )?;
    ctx.add_charts(files);
    let mut ident: Vec<(f64, f64)> = bp.iter().chain(&br).map(|p| (p.0, p.0)).collect();
    ident.sort_by(|a, b| a.0.total_cmp(&b.0));
    ident.dedup();
    let mut lim = Series::new("budget (y = x)", ident);
    lim.line = true;
    let title = format!("Peak RSS vs --mem (phantom {n}^3)");
    let files = chart::draw(
        &ctx.out.join("exp7_memory_vs_budget"),
        &Chart {
            title: &title,
            x_label: "--mem (MiB)",
            y_label: "peak RSS (MiB)",
            log_x: true,
            log_y: true,
            front: None,
        },
        &[Series::new("fv-prep", bp), Series::new("fv-render", br), lim],
    )?;
    ctx.add_charts(files);
    Ok(json!({
        "protocol": "fv-synth phantom N^3 (u16); fv-prep --mem 2G; fv-render --view-dir 1,0.7,0.5 --step 1 --zoom 1 (grey TF, shading); /usr/bin/time -v peak RSS and wall time",
        "by_size": by_size,
        "time_exponent_prep": loglog_slope(&t_prep),
        "time_exponent_render": loglog_slope(&t_render),
        "budget_size": n,
        "by_budget": by_budget,
    }))
}
