//! The memory budget measured from outside the process (issue 13 item 2): fv-prep and fv-render
//! run under `shared/tools/memcap`, a hard memory cgroup whose limit is the budget + 10 % (page
//! cache charged, as on a machine with only that much memory), and their peak RSS must stay within
//! `--mem`. Each case runs at the smallest budget the plan accepts (found from the plan's own
//! budget errors, so the measurement is as tight as the plan allows) and, for renders, also at the
//! planned peak of the in-RAM plan (the K-stage output held whole). Formats: every encoding of the
//! real CT (`shared/data`, its reader buffers and caches included); renders: the exact image and
//! the 4EF warp, zero padding and chirp-z, the Fourier and the spatial resamplers, DVR and iso.
//!
//! memcap needs root and a memory cgroup. Where it cannot run, the test fails and says so, unless
//! `FV_MEMCAP=off` is set: then the peak RSS is measured with `/usr/bin/time -v` only (no hard
//! limit), every figure is still asserted, and each case prints that it ran without memcap.
//! `FV_MEMCAP=/path/to/memcap` names another copy. `-- --nocapture` prints the figures.

use std::path::{Path, PathBuf};
use std::process::Command;

const PREP: &str = env!("CARGO_BIN_EXE_fv-prep");
const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");
const SYNTH: &str = env!("CARGO_BIN_EXE_fv-synth");
const MIB: f64 = 1048576.0;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn data_dir() -> PathBuf {
    let d = std::env::var_os("FV_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    assert!(d.join("ct-head").is_dir(), "real data missing: {} (set FV_DATA)", d.display());
    d
}

enum Meter {
    Memcap(PathBuf),
    /// `FV_MEMCAP=off`: /usr/bin/time -v only.
    Time,
}

fn meter() -> Meter {
    match std::env::var("FV_MEMCAP").ok().as_deref() {
        Some("off") => {
            eprintln!("mem_budget: FV_MEMCAP=off: peak RSS from /usr/bin/time -v only, no hard cgroup limit");
            return Meter::Time;
        }
        Some(p) => return Meter::Memcap(PathBuf::from(p)),
        None => {}
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/tools/memcap");
    assert!(p.is_file(), "memcap not found at {} (set FV_MEMCAP=/path/to/memcap, or FV_MEMCAP=off)", p.display());
    Meter::Memcap(p)
}

/// What one run under the meter showed.
struct Measured {
    rc: i32,
    peak_rss: u64,
    /// memcap only: the cgroup's peak, page cache included.
    cgroup_peak: Option<u64>,
    oom_kills: u64,
    stderr: String,
}

fn field<'a>(line: &'a str, key: &str) -> &'a str {
    let at = line.find(&format!(" {key}=")).unwrap_or_else(|| panic!("no {key}= in '{line}'")) + key.len() + 2;
    line[at..].split_whitespace().next().unwrap()
}

fn mib(v: &str) -> u64 {
    (v.trim_end_matches("MiB").parse::<f64>().unwrap() * MIB) as u64
}

/// Runs `cmd` under memcap with the hard limit `limit`, or under /usr/bin/time.
fn measure(m: &Meter, limit: u64, cmd: &[&str]) -> Measured {
    match m {
        Meter::Memcap(memcap) => {
            let o = Command::new(memcap).arg(limit.to_string()).args(cmd).output().unwrap();
            let stderr = String::from_utf8_lossy(&o.stderr).to_string();
            let Some(line) = stderr.lines().find(|l| l.starts_with("memcap: rc=")) else {
                panic!(
                    "memcap could not run the command (exit {:?}): {}\nThis test needs root and a memory cgroup; \
                     FV_MEMCAP=off measures with /usr/bin/time -v only.",
                    o.status.code(),
                    stderr.trim()
                );
            };
            Measured {
                rc: o.status.code().unwrap_or(-1),
                peak_rss: mib(field(line, "peak_rss")),
                cgroup_peak: Some(mib(field(line, "cgroup_peak"))),
                oom_kills: field(line, "oom_kills").parse().unwrap(),
                stderr,
            }
        }
        Meter::Time => {
            let tmp = tempfile::NamedTempFile::new().unwrap();
            let o = Command::new("/usr/bin/time").arg("-v").arg("-o").arg(tmp.path()).args(cmd).output().unwrap();
            let t = std::fs::read_to_string(tmp.path()).unwrap();
            let kb: u64 = t
                .lines()
                .find_map(|l| l.trim().strip_prefix("Maximum resident set size (kbytes): "))
                .unwrap_or_else(|| panic!("/usr/bin/time gave no peak RSS: {t}"))
                .parse()
                .unwrap();
            Measured {
                rc: o.status.code().unwrap_or(-1),
                peak_rss: kb * 1024,
                cgroup_peak: None,
                oom_kills: 0,
                stderr: String::from_utf8_lossy(&o.stderr).to_string(),
            }
        }
    }
}

/// The smallest `--mem` the plan of `cmd` (which must not yet hold `--mem`) accepts: start tiny and
/// take the need each budget error names until the plan succeeds (`plan_args` make the run stop
/// after planning).
fn smallest_budget(cmd: &[&str], plan_args: &[&str]) -> u64 {
    let mut mem = 1u64 << 20;
    for _ in 0..8 {
        let o =
            Command::new(cmd[0]).args(&cmd[1..]).args(plan_args).args(["--mem", &mem.to_string()]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        match o.status.code() {
            Some(0) => return mem,
            Some(5) => {
                let need: u64 = err
                    .split(" bytes)")
                    .next()
                    .and_then(|h| h.rsplit('(').next())
                    .and_then(|n| n.parse().ok())
                    .unwrap_or_else(|| panic!("budget error without the need in bytes: {err}"));
                assert!(need > mem, "the plan asks for {need} bytes at --mem {mem}: {err}");
                mem = need;
            }
            c => panic!("{cmd:?} --mem {mem}: exit {c:?}: {err}"),
        }
    }
    panic!("{cmd:?}: no budget found in 8 steps");
}

/// Runs `cmd --mem MEM` under the meter with the limit MEM + 10 % and asserts that it succeeded and
/// stayed within MEM. `planned` is the plan's own peak, printed beside the measurement.
fn within_budget(m: &Meter, what: &str, cmd: &[&str], mem: u64, planned: Option<u64>) -> Measured {
    let mut c = cmd.to_vec();
    let ms = mem.to_string();
    c.extend(["--mem", &ms]);
    let limit = mem + mem / 10;
    let r = measure(m, limit, &c);
    eprintln!(
        "{what}: --mem {:.1} MiB, planned peak {}, measured peak RSS {:.1} MiB{}{}",
        mem as f64 / MIB,
        planned.map(|p| format!("{:.1} MiB", p as f64 / MIB)).unwrap_or_else(|| "-".into()),
        r.peak_rss as f64 / MIB,
        r.cgroup_peak
            .map(|p| format!(", cgroup peak {:.1} MiB (page cache included)", p as f64 / MIB))
            .unwrap_or_default(),
        if matches!(m, Meter::Time) { " [FV_MEMCAP=off: no hard limit]" } else { "" }
    );
    assert!(r.oom_kills == 0 && r.rc != 137, "{what}: killed at the limit {limit} (--mem {mem} + 10 %): {}", r.stderr);
    assert_eq!(r.rc, 0, "{what}: failed under --mem {mem}: {}", r.stderr);
    assert!(
        r.peak_rss <= mem,
        "{what}: peak RSS {:.1} MiB exceeds --mem {:.1} MiB (planned peak {planned:?})",
        r.peak_rss as f64 / MIB,
        mem as f64 / MIB
    );
    r
}

fn planned_peak(cmd: &[&str], mem: u64) -> u64 {
    let o = Command::new(cmd[0])
        .args(&cmd[1..])
        .args(["--print-plan", "--json", "--mem", &mem.to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["memory"]["peak"].as_u64().unwrap()
}

/// fv-prep's planned peak: the largest pass of `--print-plan`'s "memory pass 0 …, pass 1 …, pass 2 …".
fn prep_planned_peak(cmd: &[&str], mem: u64) -> u64 {
    let o = Command::new(cmd[0]).args(&cmd[1..]).args(["--print-plan", "--mem", &mem.to_string()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let line = text.lines().find(|l| l.trim_start().starts_with("memory")).unwrap_or_else(|| panic!("{text}"));
    let passes: Vec<u64> = line
        .split("pass ")
        .skip(1)
        .map(|p| fv::util::parse_bytes(p.split_whitespace().nth(1).unwrap().trim_end_matches(',')).unwrap())
        .collect();
    assert_eq!(passes.len(), 3, "{line}");
    passes.into_iter().max().unwrap()
}

#[test]
fn prep_within_budget_for_every_format() {
    let m = meter();
    let ct = data_dir().join("ct-head");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ct.fvs");
    let raw = ["--raw-dims", "256,256,108", "--raw-dtype", "i16", "--raw-spacing", "0.9570312,0.9570312,1.5"];
    for (file, extra) in [
        ("ct-head.raw", &raw[..]),
        ("ct-head.nhdr", &[][..]),
        ("ct-head.nrrd", &[][..]),
        ("ct-head.nii.gz", &[][..]),
        ("ct-head.tif", &[][..]),
        ("ct-head.ome.zarr", &[][..]),
        ("dicom", &[][..]),
    ] {
        let input = ct.join(file);
        let mut cmd = vec![PREP, s(&input), "-o", s(&out), "-q", "--threads", "2"];
        cmd.extend(extra);
        let mem = smallest_budget(&cmd, &["--print-plan"]);
        within_budget(&m, &format!("fv-prep {file}"), &cmd, mem, Some(prep_planned_peak(&cmd, mem)));
        assert!(fv::store::Fvs::open(&out).is_ok(), "{file}: the output opens");
        std::fs::remove_file(&out).unwrap();
    }
    // A larger synthetic volume, where the planned buffers dominate the fixed part.
    let nrrd = tmp.path().join("p.nrrd");
    let o = Command::new(SYNTH).args(["phantom", "--dims", "200,180,160", "-q", "-o", s(&nrrd)]).output().unwrap();
    assert!(o.status.success());
    let cmd = [PREP, s(&nrrd), "-o", s(&out), "-q", "--threads", "2"];
    let mem = smallest_budget(&cmd, &["--print-plan"]);
    within_budget(&m, "fv-prep phantom 200x180x160", &cmd, mem, Some(prep_planned_peak(&cmd, mem)));
    within_budget(&m, "fv-prep phantom 200x180x160, --mem ×3", &cmd, 3 * mem, Some(prep_planned_peak(&cmd, 3 * mem)));
}

#[test]
fn render_within_budget_for_every_path() {
    let m = meter();
    let tmp = tempfile::tempdir().unwrap();
    let nrrd = tmp.path().join("p.nrrd");
    let fvs = tmp.path().join("p.fvs");
    let o = Command::new(SYNTH).args(["phantom", "--dims", "160,150,140", "-q", "-o", s(&nrrd)]).output().unwrap();
    assert!(o.status.success());
    let o = Command::new(PREP).args([s(&nrrd), "-o", s(&fvs), "-q"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_file(&nrrd).unwrap();
    let png = tmp.path().join("r.png");
    let exr = tmp.path().join("r.exr");
    let base = [RENDER, s(&fvs), "-q", "--threads", "2", "--view-dir", "1,0.7,0.4", "--tf", "ct-bone", "--step", "0.7"];
    let window = ["--zoom", "6", "--size", "200x160"];
    let cases: Vec<(&str, Vec<&str>, &Path)> = vec![
        ("exact, DVR", vec![], &png),
        ("exact, iso, AOVs", vec!["--iso", "1100", "--aov", "normal,depth"], &exr),
        ("exact, perspective", vec!["--perspective", "35"], &png),
        ("4ef, DVR", vec!["--warp", "4ef"], &png),
        ("4ef, zoom-6 window, chirp-z", [&["--warp", "4ef", "--slice-eval", "chirp-z"][..], &window].concat(), &png),
        ("4ef, zoom-6 window, zero-pad", [&["--warp", "4ef", "--slice-eval", "zero-pad"][..], &window].concat(), &png),
        ("exact, linear", vec!["--resample", "linear"], &png),
        ("4ef, catmull-rom", vec!["--resample", "catmull-rom", "--warp", "4ef"], &png),
    ];
    for (what, extra, out) in cases {
        // planned without -o (with -o, --print-plan also renders)
        let plan_cmd = [&base[..], &extra].concat();
        let cmd = [&plan_cmd[..], &["-o", s(out)]].concat();
        let small = smallest_budget(&plan_cmd, &["--print-plan", "--json"]);
        let full = planned_peak(&plan_cmd, 1 << 40);
        within_budget(
            &m,
            &format!("fv-render {what}, smallest budget"),
            &cmd,
            small,
            Some(planned_peak(&plan_cmd, small)),
        );
        if full > small {
            within_budget(&m, &format!("fv-render {what}, K-stage output in RAM"), &cmd, full, Some(full));
        } else {
            eprintln!("fv-render {what}: the in-RAM plan is the smallest ({:.1} MiB)", full as f64 / MIB);
        }
        assert!(out.is_file());
        std::fs::remove_file(out).unwrap();
    }
}
