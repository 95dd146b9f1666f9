//! fv-bench: the quality and speed–accuracy benchmarks of fv against the thesis's experiments
//! (Artner 2004, §6.2). Consumes nothing but the library (the volumes are the exact functions of
//! `fv::synth`, sampled in memory and prepared with `fv::prep`), plus the sibling binaries `fv-synth`,
//! `fv-prep` and `fv-render` for the memory experiment; produces `DIR/results.json` (every figure,
//! the machine, the commit) and the charts `DIR/*.png` + `DIR/*.svg`.
//!
//! `--suite quick` takes minutes, `--suite full` the thesis's sizes; `--tiny` shrinks everything
//! for the test suite (structure only, never timings).

#[path = "bench/chart.rs"]
mod chart;
#[path = "bench/exp_memory.rs"]
mod exp_memory;
#[path = "bench/exp_render.rs"]
mod exp_render;
#[path = "bench/exp_slices.rs"]
mod exp_slices;
#[path = "bench/exp_stability.rs"]
mod exp_stability;
#[path = "bench/raycast.rs"]
mod raycast;
#[path = "bench/scene.rs"]
mod scene;
#[path = "bench/slice.rs"]
mod slice;
#[path = "bench/summary.rs"]
mod summary;

use clap::Parser;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(name = "fv-bench", version, about = "Quality and speed–accuracy benchmarks (thesis §6.2)")]
struct Cli {
    /// quick (minutes) or full (the thesis's sizes; ~15 minutes on 2 cores).
    #[arg(long, default_value = "quick", value_parser = ["quick", "full"])]
    suite: String,
    /// Output directory for results.json and the charts.
    #[arg(short, long)]
    output: PathBuf,
    /// Shrink every size to seconds (for the test suite; the numbers are not meaningful).
    #[arg(long)]
    tiny: bool,
    /// Include the 1024³ volume in the memory experiment (full suite only; large disk and time).
    #[arg(long)]
    huge: bool,
    /// Run only these experiments (comma separated numbers 1..8; default all).
    #[arg(long, value_name = "1,2,...")]
    only: Option<String>,
    /// Only rewrite DIR/summary.md from an existing DIR/results.json (no experiment is run).
    #[arg(long)]
    summarize: bool,
    /// With --summarize: also copy the summary's marked blocks (`<!-- fv-bench:N -->`) into this
    /// Markdown file (docs/BENCHMARKS.md), every image it links under `bench/` from DIR into the
    /// file's `bench/` folder, and DIR/results.json as `bench/results-SUITE.json` there.
    #[arg(long, value_name = "FILE", requires = "summarize")]
    update_doc: Option<PathBuf>,
    /// Timed repetitions per configuration (median is reported; at least 3 outside --tiny).
    #[arg(long)]
    runs: Option<usize>,
}

/// Sizes and parameters of one suite.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Suite {
    pub name: String,
    pub tiny: bool,
    pub huge: bool,
    pub runs: usize,
    /// Exp. 1 zoom factors.
    pub zooms: Vec<usize>,
    /// Exp. 2 shifts (samples, both axes).
    pub shifts: Vec<f64>,
    /// Exp. 3 zoom and step of the iso renders (exp. 4 uses zoom 10 in the full suite).
    pub grad_zoom: f64,
    pub grad_step: f64,
    /// Exp. 5: steps and the output zoom of the speed–accuracy scenes; the reference step.
    pub sa_steps: Vec<f64>,
    pub sa_zoom: f64,
    pub sa_ref_step: f64,
    /// Exp. 6: the standard scene's zoom and step (thesis: 10 and 0.1).
    pub std_zoom: f64,
    pub std_step: f64,
    /// Exp. 7: phantom sizes and the --mem values.
    pub mem_sizes: Vec<usize>,
    pub mem_budgets: Vec<String>,
    pub mem_budget_size: usize,
}

impl Suite {
    fn new(name: &str, tiny: bool, huge: bool, runs: Option<usize>) -> Suite {
        let full = name == "full";
        let mut s = Suite {
            name: name.into(),
            tiny,
            huge: huge && full,
            runs: runs.unwrap_or(3).max(1),
            zooms: (2..=10).collect(),
            shifts: (0..=10).map(|i| i as f64 / 10.0).collect(),
            grad_zoom: if full { 8.0 } else { 4.0 },
            grad_step: if full { 0.2 } else { 0.25 },
            sa_steps: if full { vec![1.0, 0.5, 0.25, 0.1] } else { vec![1.0, 0.5, 0.25] },
            sa_zoom: 3.0,
            sa_ref_step: if full { 0.05 } else { 0.1 },
            std_zoom: if full { 10.0 } else { 4.0 },
            std_step: if full { 0.1 } else { 0.25 },
            mem_sizes: if full { vec![64, 128, 256, 512] } else { vec![64, 96] },
            mem_budgets: vec!["64M".into(), "128M".into(), "256M".into(), "1G".into()],
            mem_budget_size: if full { 256 } else { 96 },
        };
        if s.huge {
            s.mem_sizes.push(1024);
        }
        if tiny {
            s.runs = runs.unwrap_or(1).max(1);
            s.zooms = vec![2, 3];
            s.shifts = vec![0.0, 0.25, 0.5];
            s.grad_zoom = 1.5;
            s.grad_step = 0.7;
            s.sa_steps = vec![1.0, 0.7];
            s.sa_zoom = 1.5;
            s.sa_ref_step = 0.5;
            s.std_zoom = 1.5;
            s.std_step = 0.7;
            s.mem_sizes = vec![16, 24];
            s.mem_budgets = vec!["64M".into(), "1G".into()];
            s.mem_budget_size = 24;
        }
        s
    }
}

/// Where the outputs go and what has been written.
pub struct Ctx {
    pub out: PathBuf,
    pub charts: Vec<String>,
    pub scratch: tempfile::TempDir,
}

impl Ctx {
    pub fn add_charts(&mut self, files: Vec<PathBuf>) {
        for f in files {
            let name = f.strip_prefix(&self.out).unwrap_or(&f).display().to_string();
            self.charts.push(name);
        }
    }
}

/// The 1-, 5- and 15-minute load averages (`/proc/loadavg`), recorded beside every timing: the
/// machine's cores are shared, and a load above the core count slows every wall time.
pub fn load_avg() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = s.split_whitespace().take(3).filter_map(|x| x.parse().ok()).collect();
    (v.len() == 3).then(|| [v[0], v[1], v[2]])
}

fn command_output(cmd: &str, args: &[&str]) -> Option<String> {
    let o = std::process::Command::new(cmd).args(args).output().ok()?;
    o.status.success().then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

/// The commit and whether tracked files differ from it, taken when the run starts (editing the
/// tree during a run must not change what the run says it measured).
fn git_state() -> Value {
    json!({
        "git_commit": command_output("git", &["rev-parse", "HEAD"]),
        "git_dirty": command_output("git", &["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty()),
    })
}

fn machine(git: &Value) -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|s| {
        s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|s| s.trim().to_string())
    });
    let mem_total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines().find(|l| l.starts_with("MemTotal")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
    });
    json!({
        "uname": command_output("uname", &["-a"]),
        "nproc": command_output("nproc", &[]).and_then(|s| s.parse::<u64>().ok()),
        "cpu_model": cpu,
        "mem_total": mem_total,
        "rayon_threads": rayon::current_num_threads(),
        "git_commit": git["git_commit"],
        "git_dirty": git["git_dirty"],
        "load_avg_at_end": load_avg(),
    })
}

/// Before any work: the output directory must not be, hold or lie inside what fv-bench reads (the
/// sibling binaries it runs; with `--summarize`, `DIR/results.json`, which must not be `DIR/summary.md`).
fn check_output_dir(cli: &Cli) -> Result<(), String> {
    let mut inputs = fv::guard::InputFiles::default();
    if cli.summarize {
        inputs.add_file(&cli.output.join("results.json"), "the results it summarizes");
        return fv::guard::check_output(&cli.output.join("summary.md"), "-o", &inputs).map_err(|e| e.to_string());
    }
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(|d| d.to_path_buf())) {
        for name in ["fv-bench", "fv-synth", "fv-prep", "fv-render"] {
            inputs.add_file(&dir.join(name), format!("the {name} binary it runs"));
        }
    }
    fv::guard::check_output_dir(&cli.output, "-o", &inputs).map_err(|e| e.to_string())
}

/// `--update-doc FILE`: the marked blocks, the linked images and the raw results (see `Cli`).
fn update_doc(file: &std::path::Path, dir: &std::path::Path, doc: &Value, summary_text: &str) -> Result<(), String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
    let (new_text, keys) = summary::update_doc(&text, summary_text)?;
    let bench_dir = file.parent().unwrap_or(std::path::Path::new(".")).join("bench");
    // every image the document links under bench/ must come from this run
    let mut images = Vec::new();
    for part in new_text.split("](bench/").skip(1) {
        if let Some(end) = part.find(')') {
            let name = &part[..end];
            if name.ends_with(".png") || name.ends_with(".svg") {
                images.push(name.to_string());
            }
        }
    }
    images.sort();
    images.dedup();
    let missing: Vec<&String> = images.iter().filter(|n| !dir.join(n).is_file()).collect();
    if !missing.is_empty() {
        return Err(format!("{} links images this run did not write: {missing:?}", file.display()));
    }
    std::fs::create_dir_all(&bench_dir).map_err(|e| format!("{}: {e}", bench_dir.display()))?;
    // copying a file onto itself would truncate it
    let same = |a: &std::path::Path, b: &std::path::Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y);
    if same(dir, &bench_dir) {
        return Err(format!(
            "-o {} is the document's own bench/ folder; give the run's output directory",
            dir.display()
        ));
    }
    for n in &images {
        std::fs::copy(dir.join(n), bench_dir.join(n)).map_err(|e| format!("{n}: {e}"))?;
    }
    let suite = doc["suite"]["name"].as_str().unwrap_or("unknown");
    let raw = bench_dir.join(format!("results-{suite}.json"));
    std::fs::copy(dir.join("results.json"), &raw).map_err(|e| format!("{}: {e}", raw.display()))?;
    fv::util::write_atomic(file, new_text.as_bytes()).map_err(|e| e.to_string())?;
    eprintln!(
        "fv-bench: {}: replaced blocks {keys:?}, copied {} images and {}",
        file.display(),
        images.len(),
        raw.display()
    );
    Ok(())
}

fn run(cli: Cli) -> Result<bool, String> {
    fv::interrupt::install();
    check_output_dir(&cli)?;
    std::fs::create_dir_all(&cli.output).map_err(|e| format!("{}: {e}", cli.output.display()))?;
    if cli.summarize {
        let path = cli.output.join("results.json");
        let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let doc: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let md = cli.output.join("summary.md");
        let summary_text = summary::markdown(&doc);
        fv::util::write_atomic(&md, summary_text.as_bytes()).map_err(|e| e.to_string())?;
        if let Some(file) = &cli.update_doc {
            update_doc(file, &cli.output, &doc, &summary_text)?;
        }
        return Ok(true);
    }
    let suite = Suite::new(&cli.suite, cli.tiny, cli.huge, cli.runs);
    let only: Option<Vec<usize>> = match &cli.only {
        None => None,
        Some(s) => Some(
            s.split(',')
                .map(|t| t.trim().parse::<usize>().map_err(|_| format!("--only {s}: expected numbers 1..8")))
                .collect::<Result<_, _>>()?,
        ),
    };
    let scratch = tempfile::Builder::new().prefix("fv-bench-").tempdir().map_err(|e| format!("scratch: {e}"))?;
    let mut ctx = Ctx { out: cli.output.clone(), charts: Vec::new(), scratch };
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let t_all = Instant::now();
    let load_start = load_avg();
    let git = git_state();
    type Exp = fn(&mut Ctx, &Suite) -> Result<Value, String>;
    let exps: [(usize, &str, Exp); 8] = [
        (1, "super_sampling", exp_slices::super_sampling),
        (2, "shifting", exp_slices::shifting),
        (3, "gradient_accuracy", exp_render::gradients),
        (4, "zoom_quality", exp_render::zoom_quality),
        (5, "speed_accuracy", exp_render::speed_accuracy),
        (6, "stage_timings", exp_render::stage_timings),
        (7, "memory", exp_memory::memory),
        (8, "stability", exp_stability::stability),
    ];
    let mut results = serde_json::Map::new();
    let mut ok = true;
    for (n, name, f) in exps {
        if let Some(o) = &only {
            if !o.contains(&n) {
                continue;
            }
        }
        eprintln!("fv-bench: experiment {n} ({name})");
        let load_before = load_avg();
        let t = Instant::now();
        let v = match f(&mut ctx, &suite) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("fv-bench: experiment {n} ({name}) failed: {e}");
                ok = false;
                json!({"error": e})
            }
        };
        let secs = t.elapsed().as_secs_f64();
        eprintln!("fv-bench: experiment {n} done in {secs:.1} s");
        results.insert(
            name.into(),
            json!({"number": n, "seconds": secs, "load_avg_before": load_before, "load_avg_after": load_avg(), "result": v}),
        );
    }
    let doc = json!({
        "tool": "fv-bench",
        "command": command,
        "suite": suite,
        "machine": machine(&git),
        "fonts": chart::have_font(),
        "seconds_total": t_all.elapsed().as_secs_f64(),
        "load_avg_at_start": load_start,
        "experiments": results,
        "charts": ctx.charts,
    });
    let path = cli.output.join("results.json");
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    fv::util::write_atomic(&path, text.as_bytes()).map_err(|e| e.to_string())?;
    let md = cli.output.join("summary.md");
    fv::util::write_atomic(&md, summary::markdown(&doc).as_bytes()).map_err(|e| e.to_string())?;
    eprintln!("fv-bench: wrote {} and {} chart files", path.display(), ctx.charts.len());
    Ok(ok)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("fv-bench: some experiments failed (see results.json)");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("fv-bench: {e}");
            ExitCode::from(2)
        }
    }
}
