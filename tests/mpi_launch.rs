//! fv-prep and fv-render under `mpirun` (cargo feature `mpi`; `.ci/run` runs this file with
//! `cargo test --release --features mpi --test mpi_launch` after installing Open MPI). Each output
//! is compared byte for byte with the same binary started without `mpirun` (the one-process path,
//! the code of the default build). Failure cases: a rank that meets a bad voxel, a rank killed with
//! SIGKILL mid-run; each rank's peak RSS is measured from outside with GNU time.
#![cfg(feature = "mpi")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const PREP: &str = env!("CARGO_BIN_EXE_fv-prep");
const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");

/// One mpirun at a time: Open MPI's launcher fails ("Out of resource") when several jobs start
/// at once in one session, and the test harness runs tests in parallel.
static ONE_JOB: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_job() -> std::sync::MutexGuard<'static, ()> {
    ONE_JOB.lock().unwrap_or_else(|e| e.into_inner())
}

fn mpirun(n: usize, cmd: &[&str]) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-n", &n.to_string()]);
    // Root needs Open MPI's explicit consent.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        c.arg("--allow-run-as-root");
    }
    c.args(cmd);
    c.stdin(Stdio::null());
    c
}

fn run(mut c: Command) -> Output {
    c.output().unwrap_or_else(|e| panic!("cannot start {c:?}: {e} (is Open MPI installed? `mpirun` must be on PATH)"))
}

fn ok(o: &Output, what: &str) {
    assert!(o.status.success(), "{what} failed: {}\n{}", o.status, String::from_utf8_lossy(&o.stderr));
}

/// A raw f32 volume with a CT-like offset (the mean's summation order shows in its bits).
fn write_raw(path: &Path, dims: [usize; 3], seed: u32, nan_at: Option<usize>) {
    let n = dims.iter().product::<usize>();
    let mut x = seed.wrapping_mul(2654435761).max(1);
    let mut bytes = Vec::with_capacity(n * 4);
    for i in 0..n {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        let v = if Some(i) == nan_at { f32::NAN } else { 1000.0 + (x % 20001) as f32 / 10000.0 - 1.0 };
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).unwrap();
}

fn raw_args(dims: [usize; 3]) -> Vec<String> {
    vec![
        "--raw-dims".into(),
        format!("{},{},{}", dims[0], dims[1], dims[2]),
        "--raw-dtype".into(),
        "f32".into(),
        "--raw-spacing".into(),
        "1,1.25,0.75".into(),
    ]
}

fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') || n.contains(".part") || n.starts_with(".tmp"))
        .collect()
}

fn s(v: &[String]) -> Vec<&str> {
    v.iter().map(|x| x.as_str()).collect()
}

#[test]
fn mpirun_prep_is_byte_identical_for_1_2_3_ranks() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    for (i, (dims, extra)) in [
        ([23usize, 14, 19], vec![]),
        ([16, 12, 10], vec!["--compress", "3", "--window", "hann"]),
        ([11, 9, 13], vec!["--border-fill", "zero", "--border", "1"]),
    ]
    .into_iter()
    .enumerate()
    {
        let input = d.path().join(format!("in{i}.raw"));
        write_raw(&input, dims, 7 + i as u32, None);
        let mut args: Vec<String> = vec![input.display().to_string()];
        args.extend(raw_args(dims));
        args.extend(["--threads", "1", "-q"].iter().map(|s| s.to_string()));
        args.extend(extra.iter().map(|s| s.to_string()));
        let reference = d.path().join(format!("ref{i}.fvs"));
        let mut c = Command::new(PREP);
        c.args(s(&args)).args(["-o", reference.to_str().unwrap()]);
        ok(&run(c), "fv-prep without mpirun");
        let want = std::fs::read(&reference).unwrap();
        for p in 1..=3 {
            let out = d.path().join(format!("mpi{i}_{p}.fvs"));
            let mut cmd = vec![PREP];
            cmd.extend(s(&args));
            cmd.extend(["-o", out.to_str().unwrap()]);
            let o = run(mpirun(p, &cmd));
            ok(&o, &format!("mpirun -n {p} fv-prep"));
            assert!(std::fs::read(&out).unwrap() == want, "case {i}: mpirun -n {p} fv-prep differs");
        }
    }
    assert!(leftovers(d.path()).is_empty(), "{:?}", leftovers(d.path()));
}

#[test]
fn mpirun_prep_with_a_bad_voxel_on_one_rank_ends_every_rank_with_one_message() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let dims = [12usize, 10, 9];
    let input = d.path().join("bad.raw");
    // (7, 9, 8): the last plane, which only the last rank scans.
    write_raw(&input, dims, 3, Some(8 * 120 + 9 * 12 + 7));
    let out = d.path().join("out.fvs");
    std::fs::write(&out, b"previous output").unwrap();
    let mut cmd: Vec<String> = vec![PREP.into(), input.display().to_string()];
    cmd.extend(raw_args(dims));
    cmd.extend(["-o".into(), out.display().to_string(), "-q".into()]);
    let o = run(mpirun(3, &s(&cmd)));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert_eq!(err.matches("non-finite voxel").count(), 1, "one message: {err}");
    assert!(err.contains("fv-prep: rank 2: ") && err.contains("(7, 9, 8)"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"previous output");
    assert!(leftovers(d.path()).is_empty(), "{:?}", leftovers(d.path()));
}

/// The pids of the ranks `mpirun` (pid `parent`) started, by rank.
fn ranks_of(parent: u32, n: usize) -> Option<Vec<u32>> {
    let mut found = vec![None; n];
    for e in std::fs::read_dir("/proc").ok()? {
        let Ok(pid) = e.ok()?.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let ppid: u32 = stat.rsplit(')').next()?.split_whitespace().nth(1)?.parse().ok()?;
        if ppid != parent {
            continue;
        }
        let Ok(env) = std::fs::read(format!("/proc/{pid}/environ")) else { continue };
        for kv in env.split(|&b| b == 0) {
            if let Some(r) = kv.strip_prefix(b"OMPI_COMM_WORLD_RANK=") {
                let r: usize = String::from_utf8_lossy(r).parse().ok()?;
                if r < n {
                    found[r] = Some(pid);
                }
            }
        }
    }
    found.into_iter().collect()
}

#[test]
fn mpirun_prep_with_a_rank_killed_mid_run_leaves_the_previous_output_and_no_files() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let scratch = tempfile::tempdir().unwrap();
    let dims = [200usize, 200, 200];
    let input = d.path().join("big.raw");
    write_raw(&input, dims, 5, None);
    let out = d.path().join("out.fvs");
    std::fs::write(&out, b"previous output").unwrap();
    let mut cmd: Vec<String> = vec![PREP.into(), input.display().to_string()];
    cmd.extend(raw_args(dims));
    cmd.extend(["-o", out.to_str().unwrap(), "--threads", "1", "--mem", "40M", "-q", "--scratch"].map(String::from));
    cmd.push(scratch.path().display().to_string());
    let mut child = mpirun(2, &s(&cmd)).stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    // Kill rank 1 once rank 0 has created the temporary output (pass 2: tiles being written).
    let t0 = Instant::now();
    let killed = loop {
        if child.try_wait().unwrap().is_some() {
            break false;
        }
        let part =
            std::fs::read_dir(d.path()).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".part"));
        if part {
            if let Some(pids) = ranks_of(child.id(), 2) {
                // SAFETY: kill has no memory preconditions; the pid is mpirun's child.
                unsafe { libc::kill(pids[1] as i32, libc::SIGKILL) };
                break true;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "no temporary output appeared");
        std::thread::sleep(Duration::from_millis(2));
    };
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(killed, "the prep ended before a rank could be killed: {err}");
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("signal 9") || err.contains("Killed"), "mpirun names the killed rank: {err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"previous output");
    assert!(leftovers(d.path()).is_empty(), "partial output left: {:?}", leftovers(d.path()));
    assert_eq!(std::fs::read_dir(scratch.path()).unwrap().count(), 0, "scratch left");
}

/// `cmd` under GNU time on every rank, each rank's report in its own file `time.RANK` of `dir`
/// (Open MPI names the rank): mpirun forwards the ranks' stderr in chunks, and two reports written
/// at once can interleave within a line there.
fn timed(dir: &Path, cmd: &[&str]) -> Vec<String> {
    let script = r#"exec /usr/bin/time -v -o "$0/time.$OMPI_COMM_WORLD_RANK" "$@""#;
    let mut v: Vec<String> = vec!["sh".into(), "-c".into(), script.into(), dir.display().to_string()];
    v.extend(cmd.iter().map(|a| a.to_string()));
    v
}

/// Peak RSS in bytes of each rank, from the GNU time reports that [`timed`] left in `dir` (which
/// it then empties for the next run).
fn peaks(dir: &Path) -> Vec<u64> {
    let mut reports: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    reports.sort();
    let p = reports
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).unwrap();
            let kb = text
                .lines()
                .find_map(|l| l.trim().strip_prefix("Maximum resident set size (kbytes): "))
                .unwrap_or_else(|| panic!("no peak RSS in {}: {text}", f.display()));
            kb.trim().parse::<u64>().unwrap() * 1024
        })
        .collect();
    for f in &reports {
        std::fs::remove_file(f).unwrap();
    }
    p
}

#[test]
fn mpirun_ranks_stay_within_their_memory_budget() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let dims = [160usize, 160, 160];
    let input = d.path().join("vol.raw");
    write_raw(&input, dims, 11, None);
    let out = d.path().join("vol.fvs");
    let mem: u64 = 48 << 20;
    let reports = tempfile::tempdir().unwrap();
    let mut cmd: Vec<String> = vec![PREP.into(), input.display().to_string()];
    cmd.extend(raw_args(dims));
    cmd.extend(["-o", out.to_str().unwrap(), "--threads", "1", "--mem", "48M", "-q"].map(String::from));
    let o = run(mpirun(2, &s(&timed(reports.path(), &s(&cmd)))));
    ok(&o, "mpirun -n 2 time fv-prep");
    let p = peaks(reports.path());
    assert_eq!(p.len(), 2, "one report per rank");
    for (r, &b) in p.iter().enumerate() {
        assert!(b <= mem, "fv-prep rank {r}: peak RSS {b} > --mem {mem}");
    }
    // fv-render, a batch split by frames, under a budget.
    let mut cmd: Vec<String> = vec![RENDER.into(), out.display().to_string()];
    let png = d.path().join("f.png");
    cmd.extend(
        ["-o", png.to_str().unwrap(), "--turntable", "2", "--threads", "1", "--mem", "64M", "-q"].map(String::from),
    );
    let o = run(mpirun(2, &s(&timed(reports.path(), &s(&cmd)))));
    ok(&o, "mpirun -n 2 time fv-render");
    let p = peaks(reports.path());
    assert_eq!(p.len(), 2, "one report per rank");
    for (r, &b) in p.iter().enumerate() {
        assert!(b <= 64 << 20, "fv-render rank {r}: peak RSS {b} > --mem 64M");
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p: PathBuf = e.unwrap().path();
            (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn mpirun_render_batches_are_byte_identical_for_1_2_3_ranks() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let dims = [24usize, 20, 18];
    let input = d.path().join("v.raw");
    write_raw(&input, dims, 2, None);
    let fvs = d.path().join("v.fvs");
    let mut c = Command::new(PREP);
    c.arg(&input).args(raw_args(dims)).args(["-o", fvs.to_str().unwrap(), "-q"]);
    ok(&run(c), "fv-prep");
    let views = d.path().join("views.json");
    std::fs::write(
        &views,
        r#"[{"name": "iso", "iso": 1000.2, "view_dir": [1, 0.5, 0.3], "output": "iso.exr"},
            {"name": "dvr", "azimuth": 30, "elevation": 20, "zoom": 1.5},
            {"name": "win", "zoom": 4, "size": "40x30", "center": [10, 9, 8]}]"#,
    )
    .unwrap();
    let fvs = fvs.to_str().unwrap();
    let views = views.to_str().unwrap();
    let cases: Vec<Vec<&str>> = vec![
        vec!["--turntable", "5", "--contact-sheet", "SHEET", "--shading", "on"],
        vec!["--views", views, "--aov", "normal,depth", "--resample", "catmull-rom"],
        vec!["--views", views, "--aov", "normal,depth"],
        vec!["--views", views, "--aov", "normal,depth", "--warp", "4ef"],
    ];
    for (i, case) in cases.iter().enumerate() {
        let run_in = |dir: &Path, p: Option<usize>| {
            std::fs::create_dir_all(dir).unwrap();
            let out = dir.join(if i == 0 { "t.png" } else { "v.exr" });
            let sheet = dir.join("sheet.png");
            let mut cmd = vec![RENDER, fvs, "-o", out.to_str().unwrap(), "--threads", "1", "-q"];
            cmd.extend(case.iter().map(|a| if *a == "SHEET" { sheet.to_str().unwrap() } else { a }));
            let o = match p {
                None => run({
                    let mut c = Command::new(cmd[0]);
                    c.args(&cmd[1..]).current_dir(dir);
                    c
                }),
                Some(p) => run({
                    let mut c = mpirun(p, &cmd);
                    c.current_dir(dir);
                    c
                }),
            };
            ok(&o, &format!("fv-render case {i} on {p:?} ranks"));
            files(dir)
        };
        let want = run_in(&d.path().join(format!("ref{i}")), None);
        assert!(want.len() >= 3, "case {i}: {:?}", want.iter().map(|f| &f.0).collect::<Vec<_>>());
        for p in 1..=3 {
            let got = run_in(&d.path().join(format!("mpi{i}_{p}")), Some(p));
            let names = |v: &[(String, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
            assert_eq!(names(&got), names(&want), "case {i}, {p} ranks");
            for (g, w) in got.iter().zip(&want) {
                assert!(g.1 == w.1, "case {i}, {p} ranks: {} differs", g.0);
            }
        }
    }
}

#[test]
fn mpirun_render_of_a_corrupt_file_ends_every_rank_with_one_message() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let dims = [20usize, 18, 16];
    let input = d.path().join("v.raw");
    write_raw(&input, dims, 4, None);
    let fvs = d.path().join("v.fvs");
    let mut c = Command::new(PREP);
    c.arg(&input).args(raw_args(dims)).args(["-o", fvs.to_str().unwrap(), "-q"]);
    ok(&run(c), "fv-prep");
    // A flipped byte inside the last tile (the file ends with it): its checksum no longer matches.
    let mut b = std::fs::read(&fvs).unwrap();
    let n = b.len();
    b[n - 100] ^= 0x40;
    let bad = d.path().join("bad.fvs");
    std::fs::write(&bad, &b).unwrap();
    let out = d.path().join("t.png");
    let first = d.path().join("t_0000.png");
    std::fs::write(&first, b"previous frame").unwrap();
    let cmd = [RENDER, bad.to_str().unwrap(), "-o", out.to_str().unwrap(), "--turntable", "3", "--threads", "1", "-q"];
    let o = run(mpirun(2, &cmd));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert_eq!(err.matches("checksum mismatch").count(), 1, "one message: {err}");
    assert_eq!(std::fs::read(&first).unwrap(), b"previous frame");
    let names: Vec<String> = files(d.path()).into_iter().map(|f| f.0).collect();
    assert_eq!(names, ["bad.fvs", "t_0000.png", "v.fvs", "v.raw"], "no partial or new output");
}

/// A raw f32 blob (smooth, on a CT-like offset, a little noise): iso crossings, opaque cores.
fn write_blob(path: &Path, dims: [usize; 3]) {
    let mut bytes = Vec::with_capacity(dims.iter().product::<usize>() * 4);
    let mut x_: u32 = 12345;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let r2: f64 = [x, y, z]
                    .iter()
                    .zip(dims)
                    .map(|(&c, n)| {
                        let t = (c as f64 + 0.5) / n as f64 - 0.45;
                        t * t
                    })
                    .sum();
                x_ ^= x_ << 13;
                x_ ^= x_ >> 17;
                x_ ^= x_ << 5;
                let v = 1000.0 + 1000.0 * (-r2 / 0.05).exp() + (x_ % 1001) as f64 / 100.0 - 5.0;
                bytes.extend_from_slice(&(v as f32).to_le_bytes());
            }
        }
    }
    std::fs::write(path, bytes).unwrap();
}

fn prep_blob(d: &Path, dims: [usize; 3]) -> PathBuf {
    let input = d.join("blob.raw");
    write_blob(&input, dims);
    let fvs = d.join("blob.fvs");
    let mut c = Command::new(PREP);
    c.arg(&input).args(raw_args(dims)).args(["-o", fvs.to_str().unwrap(), "-q"]);
    ok(&run(c), "fv-prep");
    std::fs::remove_file(&input).unwrap();
    fvs
}

#[test]
fn mpirun_render_of_one_frame_is_byte_identical_for_1_2_3_ranks() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let fvs = prep_blob(d.path(), [26, 22, 19]);
    let fvs = fvs.to_str().unwrap();
    let cases: Vec<(&str, Vec<&str>)> = vec![
        ("iso", vec!["--iso", "1500", "--view-dir", "1,0.5,0.3", "--aov", "normal,depth"]),
        ("dvr", vec!["--tf", "ct-bone", "--shading", "on", "--azimuth", "30", "--elevation", "20"]),
        ("win", vec!["--zoom", "3", "--size", "40x30", "--center", "12,9,8", "--shading", "on"]),
        ("spatial", vec!["--resample", "catmull-rom", "--iso", "1500", "--azimuth", "70"]),
        ("4ef_iso", vec!["--warp", "4ef", "--iso", "1500", "--aov", "normal,depth", "--view-dir", "1,0.5,0.3"]),
        ("4ef_dvr", vec!["--warp", "4ef", "--shading", "on", "--aov", "normal,depth", "--azimuth", "15"]),
        ("4ef_win", vec!["--warp", "4ef", "--iso", "1400", "--zoom", "2.5", "--size", "36x28", "--center", "10,10,9"]),
        ("4ef_spatial", vec!["--warp", "4ef", "--resample", "cubic-4ef", "--elevation", "40"]),
    ];
    for (name, extra) in &cases {
        let out_of = |tag: &str| d.path().join(format!("{name}_{tag}.exr"));
        let args = |out: &Path| -> Vec<String> {
            let mut v: Vec<String> =
                [fvs, "-o", out.to_str().unwrap(), "--threads", "1", "-q"].iter().map(|s| s.to_string()).collect();
            v.extend(extra.iter().map(|s| s.to_string()));
            v
        };
        let reference = out_of("ref");
        let mut c = Command::new(RENDER);
        c.args(args(&reference));
        ok(&run(c), &format!("{name}: fv-render without mpirun"));
        let want = std::fs::read(&reference).unwrap();
        for p in 1..=3 {
            let out = out_of(&format!("p{p}"));
            let a = args(&out);
            let mut cmd = vec![RENDER];
            cmd.extend(s(&a));
            let o = run(mpirun(p, &cmd));
            ok(&o, &format!("{name}: mpirun -n {p} fv-render"));
            assert!(std::fs::read(&out).unwrap() == want, "{name}: mpirun -n {p} fv-render differs");
        }
    }
    assert!(leftovers(d.path()).is_empty(), "{:?}", leftovers(d.path()));
}

#[test]
fn mpirun_render_of_one_frame_from_a_corrupt_file_ends_every_rank_with_one_message() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let fvs = prep_blob(d.path(), [20, 18, 16]);
    let mut b = std::fs::read(&fvs).unwrap();
    let n = b.len();
    b[n - 100] ^= 0x40;
    let bad = d.path().join("bad.fvs");
    std::fs::write(&bad, &b).unwrap();
    let out = d.path().join("one.png");
    std::fs::write(&out, b"previous frame").unwrap();
    for p in [2, 3] {
        let cmd = [RENDER, bad.to_str().unwrap(), "-o", out.to_str().unwrap(), "--threads", "1", "-q"];
        let o = run(mpirun(p, &cmd));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{p} ranks: {err}");
        assert_eq!(err.matches("checksum mismatch").count(), 1, "{p} ranks, one message: {err}");
        assert_eq!(std::fs::read(&out).unwrap(), b"previous frame");
        let names: Vec<String> = files(d.path()).into_iter().map(|f| f.0).collect();
        assert_eq!(names, ["bad.fvs", "blob.fvs", "one.png"], "no partial or new output");
    }
}

/// CPU seconds a process has used (user + system), from /proc.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let f: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

#[test]
fn mpirun_render_of_one_frame_with_a_rank_killed_mid_run_leaves_the_previous_output_and_no_files() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let scratch = tempfile::tempdir().unwrap();
    let fvs = prep_blob(d.path(), [96, 96, 96]);
    let out = d.path().join("one.png");
    std::fs::write(&out, b"previous frame").unwrap();
    let cmd = [
        RENDER,
        fvs.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--threads",
        "1",
        "--zoom",
        "4",
        "--shading",
        "on",
        "-q",
        "--scratch",
        scratch.path().to_str().unwrap(),
    ];
    let mut child = mpirun(2, &cmd).stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    // Kill rank 1 once it has worked for a while (the K stage and its exchange are under way).
    let t0 = Instant::now();
    let killed = loop {
        if child.try_wait().unwrap().is_some() {
            break false;
        }
        if let Some(pids) = ranks_of(child.id(), 2) {
            if cpu_seconds(pids[1]).is_some_and(|s| s >= 0.3) {
                // SAFETY: kill has no memory preconditions; the pid is mpirun's child.
                unsafe { libc::kill(pids[1] as i32, libc::SIGKILL) };
                break true;
            }
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "the ranks never started");
        std::thread::sleep(Duration::from_millis(5));
    };
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(killed, "the render ended before a rank could be killed: {err}");
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("signal 9") || err.contains("Killed"), "mpirun names the killed rank: {err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"previous frame");
    assert!(leftovers(d.path()).is_empty(), "partial output left: {:?}", leftovers(d.path()));
    assert_eq!(std::fs::read_dir(scratch.path()).unwrap().count(), 0, "scratch left");
}

#[test]
fn mpirun_ranks_of_one_frame_stay_within_their_memory_budget() {
    let _job = one_job();
    let d = tempfile::tempdir().unwrap();
    let fvs = prep_blob(d.path(), [128, 128, 128]);
    let png = d.path().join("one.png");
    let reports = tempfile::tempdir().unwrap();
    for (mem, extra) in [(64u64 << 20, vec!["--shading", "on"]), (48 << 20, vec!["--iso", "1500", "--warp", "4ef"])] {
        let m = format!("{}M", mem >> 20);
        let mut cmd: Vec<&str> = vec![RENDER, fvs.to_str().unwrap(), "-o", png.to_str().unwrap()];
        cmd.extend(["--threads", "1", "--mem", &m, "-q"]);
        cmd.extend(extra.iter().copied());
        let o = run(mpirun(2, &s(&timed(reports.path(), &cmd))));
        ok(&o, "mpirun -n 2 time fv-render (one frame)");
        let p = peaks(reports.path());
        assert_eq!(p.len(), 2, "one report per rank");
        eprintln!("one frame {extra:?} under --mem {m}: peak RSS per rank {p:?} bytes");
        for (r, &b) in p.iter().enumerate() {
            assert!(b <= mem, "fv-render {extra:?} rank {r}: peak RSS {b} > --mem {mem}");
        }
    }
}
