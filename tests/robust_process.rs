//! Process-level robustness of the real binaries (issue 6): SIGINT / SIGTERM mid-run (exit 130, no
//! output, no scratch or temporary file, a previous output intact), SIGKILL mid-write (no
//! valid-looking partial output), a full disk (a 2 MiB tmpfs: the tests run as root, in CI too, and
//! fail saying so when it cannot be mounted), and concurrent renders of one `.fvs` by several
//! processes (identical images).

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

#[path = "common/process.rs"]
mod process;
use process::{fill, interrupt, signal, wait_for, Tmpfs};

const PREP: &str = env!("CARGO_BIN_EXE_fv-prep");
const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");
const SYNTH: &str = env!("CARGO_BIN_EXE_fv-synth");

fn ok(cmd: &mut Command) {
    let o = cmd.stdin(Stdio::null()).output().unwrap();
    assert!(o.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&o.stderr));
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

fn phantom(dir: &Path, n: usize) -> PathBuf {
    let p = dir.join(format!("p{n}.nrrd"));
    ok(Command::new(SYNTH).args(["phantom", "--dims", &format!("{n},{n},{n}"), "-q", "-o"]).arg(&p));
    p
}

fn prep(input: &Path, out: &Path) {
    ok(Command::new(PREP).arg(input).arg("-o").arg(out).arg("-q"));
}

/// Some process holds an unlinked file named `prefix…` in `dir` open (its /proc fd link reads
/// "DIR/NAME (deleted)").
fn open_unlinked(dir: &Path, prefix: &str) -> bool {
    let want = dir.join(prefix).to_string_lossy().into_owned();
    let Ok(procs) = std::fs::read_dir("/proc") else { return false };
    procs.flatten().any(|p| {
        std::fs::read_dir(p.path().join("fd")).is_ok_and(|fds| {
            fds.flatten().any(|fd| {
                std::fs::read_link(fd.path()).is_ok_and(|l| {
                    l.to_string_lossy().starts_with(&want) && l.to_string_lossy().ends_with(" (deleted)")
                })
            })
        })
    })
}

fn has_entry(dir: &Path, pred: impl Fn(&str) -> bool) -> bool {
    std::fs::read_dir(dir).map(|r| r.flatten().any(|e| pred(&e.file_name().to_string_lossy()))).unwrap_or(false)
}

#[test]
fn prep_sigint_and_sigterm_leave_nothing_and_keep_the_previous_output() {
    let d = tempfile::tempdir().unwrap();
    let small = d.path().join("s.nrrd");
    ok(Command::new(SYNTH).args(["bandlimited", "--dims", "8", "-q", "-o"]).arg(&small));
    let input = phantom(d.path(), 192);
    let out = d.path().join("out.fvs");
    prep(&small, &out);
    let previous = std::fs::read(&out).unwrap();
    let before = names(d.path());
    // Two moments per signal: during pass 0 (as soon as the process exists) and once the temporary
    // output exists (passes 1–2).
    for sig in [libc::SIGINT, libc::SIGTERM] {
        for late in [false, true] {
            let mut got = None;
            for _ in 0..5 {
                let mut cmd = Command::new(PREP);
                cmd.arg(&input).arg("-o").arg(&out).args(["--mem", "64M", "-q", "--threads", "1"]);
                let dir = d.path().to_path_buf();
                let ready = move || !late || has_entry(&dir, |n| n.starts_with(".out.fvs.") && n.ends_with(".part"));
                if let Some(r) = interrupt(cmd, &ready, sig) {
                    got = Some(r);
                    break;
                }
                // It finished first: that is a correct run; restore the previous output and retry.
                std::fs::write(&out, &previous).unwrap();
            }
            let (code, err) = got.expect("fv-prep was never caught mid-run in 5 attempts");
            assert_eq!(code, Some(130), "signal {sig} (late {late}): {err}");
            assert_eq!(err.trim(), "fv-prep: interrupted", "one line: {err}");
            assert_eq!(std::fs::read(&out).unwrap(), previous, "the previous output is intact");
            assert_eq!(names(d.path()), before, "no temporary or scratch file is left");
        }
    }
    fv::store::Fvs::open(&out).unwrap().verify_all().unwrap();
}

#[test]
fn render_sigint_and_sigterm_remove_the_scratch_file() {
    let d = tempfile::tempdir().unwrap();
    let input = phantom(d.path(), 128);
    let fvs = d.path().join("p.fvs");
    prep(&input, &fvs);
    let scratch = tempfile::tempdir().unwrap();
    let png = d.path().join("p.png");
    std::fs::write(&png, b"previous image").unwrap();
    let before = names(d.path());
    for sig in [libc::SIGINT, libc::SIGTERM] {
        let mut got = None;
        for _ in 0..5 {
            let mut cmd = Command::new(RENDER);
            // 32M puts the slice store in a scratch file (see --print-plan).
            cmd.arg(&fvs).arg("-o").arg(&png).args(["--mem", "32M", "-q", "--threads", "1", "--scratch"]);
            cmd.arg(scratch.path());
            let sdir = scratch.path().to_path_buf();
            // the scratch file is unlinked as soon as it is made: look for it among open files
            let ready = move || open_unlinked(&sdir, ".fv-render-slices.");
            if let Some(r) = interrupt(cmd, &ready, sig) {
                got = Some(r);
                break;
            }
            std::fs::write(&png, b"previous image").unwrap();
        }
        let (code, err) = got.expect("fv-render was never caught mid-run in 5 attempts");
        assert_eq!(code, Some(130), "signal {sig}: {err}");
        assert_eq!(err.trim(), "fv-render: interrupted", "{err}");
        assert_eq!(std::fs::read(&png).unwrap(), b"previous image");
        assert_eq!(names(d.path()), before);
        assert!(names(scratch.path()).is_empty(), "scratch left: {:?}", names(scratch.path()));
    }
}

/// SIGKILL cannot be caught: the K-stage scratch file is unlinked when it is made, so a killed
/// fv-render (an MPI rank stopped by mpirun, say) leaves nothing in --scratch either.
#[test]
fn render_sigkill_leaves_no_scratch_file() {
    let d = tempfile::tempdir().unwrap();
    let input = phantom(d.path(), 128);
    let fvs = d.path().join("p.fvs");
    prep(&input, &fvs);
    let scratch = tempfile::tempdir().unwrap();
    let png = d.path().join("p.png");
    std::fs::write(&png, b"previous image").unwrap();
    let before = names(d.path());
    let mut killed = false;
    for _ in 0..5 {
        let mut child = Command::new(RENDER)
            .arg(&fvs)
            .arg("-o")
            .arg(&png)
            .args(["--mem", "32M", "-q", "--threads", "1", "--scratch"])
            .arg(scratch.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let sdir = scratch.path().to_path_buf();
        if wait_for(&mut child, || open_unlinked(&sdir, ".fv-render-slices.")) {
            signal(&child, libc::SIGKILL);
            let st = child.wait().unwrap();
            assert_eq!(st.signal(), Some(libc::SIGKILL));
            killed = true;
            break;
        }
        child.wait().unwrap();
        std::fs::write(&png, b"previous image").unwrap();
    }
    assert!(killed, "fv-render was never caught with its scratch file open in 5 attempts");
    assert_eq!(std::fs::read(&png).unwrap(), b"previous image");
    assert_eq!(names(d.path()), before);
    assert!(names(scratch.path()).is_empty(), "scratch left: {:?}", names(scratch.path()));
}

#[test]
fn sigkill_mid_write_leaves_no_valid_looking_output() {
    let d = tempfile::tempdir().unwrap();
    let input = phantom(d.path(), 192);
    let out = d.path().join("k.fvs");
    let mut killed = false;
    for _ in 0..5 {
        let mut child = Command::new(PREP)
            .arg(&input)
            .arg("-o")
            .arg(&out)
            .args(["--mem", "64M", "-q", "--threads", "1"])
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let dir = d.path().to_path_buf();
        if wait_for(&mut child, || has_entry(&dir, |n| n.starts_with(".k.fvs.") && n.ends_with(".part"))) {
            signal(&child, libc::SIGKILL);
        }
        let st = child.wait().unwrap();
        if st.signal() == Some(libc::SIGKILL) {
            killed = true;
            break;
        }
        std::fs::remove_file(&out).unwrap();
    }
    assert!(killed, "fv-prep was never caught mid-write");
    assert!(!out.exists(), "the target must not exist after a kill");
    // What a kill leaves is a hidden `.k.fvs.*.part` temporary, and nothing in the directory opens
    // as a valid .fvs.
    for n in names(d.path()) {
        let p = d.path().join(&n);
        if n == "p192.nrrd" {
            continue;
        }
        assert!(n.starts_with(".k.fvs.") && n.ends_with(".part"), "unexpected leftover {n}");
        assert!(fv::store::Fvs::open(&p).is_err(), "{n} looks like a valid .fvs");
    }
}

#[test]
fn full_disk_fails_cleanly_and_keeps_previous_outputs() {
    let t = Tmpfs::mount("2M");
    let work = tempfile::tempdir().unwrap();
    let input = phantom(work.path(), 64);
    // fv-prep: the statvfs check refuses before any work (output ≈ 2.3 MB > 2 MiB).
    let out = t.path().join("p.fvs");
    std::fs::write(&out, b"previous").unwrap();
    let o = Command::new(PREP).arg(&input).arg("-o").arg(&out).arg("-q").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    assert!(err.contains("not enough free disk space"), "{err}");
    assert_eq!(err.lines().count(), 1);
    assert_eq!(std::fs::read(&out).unwrap(), b"previous");
    // fv-synth: runs into ENOSPC while writing (4 MiB into 2 MiB).
    let nrrd = t.path().join("big.nrrd");
    std::fs::write(&nrrd, b"previous").unwrap();
    let o = Command::new(SYNTH).args(["phantom", "--dims", "128,128,128", "-q", "-o"]).arg(&nrrd).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    assert!(err.contains("No space left on device"), "{err}");
    assert_eq!(std::fs::read(&nrrd).unwrap(), b"previous");
    assert_eq!(names(t.path()), vec!["big.nrrd", "p.fvs"]);
    // fv-render: the PNG write hits ENOSPC; the previous image survives, no temporary is left.
    let fvs = work.path().join("p.fvs");
    prep(&input, &fvs);
    let png = t.path().join("p.png");
    std::fs::write(&png, b"previous image").unwrap();
    fill(t.path(), 2048);
    let o = Command::new(RENDER).arg(&fvs).arg("-o").arg(&png).arg("-q").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert_eq!(std::fs::read(&png).unwrap(), b"previous image");
    assert_eq!(names(t.path()), vec!["big.nrrd", "filler", "p.fvs", "p.png"]);
    // fv-render's scratch slice store on a full disk: the smallest budget fv-render accepts (it
    // names it) keeps the K-stage output in a scratch file, as the printed plan shows.
    std::fs::remove_file(t.path().join("filler")).unwrap();
    fill(t.path(), 4096);
    // (Each refusal names the need of the first stage that does not fit; follow them.)
    let mut mem = "1M".to_string();
    let o = loop {
        let o = Command::new(RENDER).arg(&fvs).args(["--print-plan", "--json", "--mem", &mem]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.success() {
            break o;
        }
        assert_eq!(o.status.code(), Some(5), "{err}");
        let next = err.split("use --mem ").nth(1).and_then(|s| s.split_whitespace().next()).expect("names a minimum");
        assert_ne!(next, mem, "--mem {mem} is refused with the hint to use --mem {mem}");
        mem = next.to_string();
    };
    let mem = mem.as_str();
    let plan: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let store = &plan["memory"];
    assert_eq!(store["slices_in_ram"], false, "--mem {mem}: the K-stage output must go to the scratch file: {store}");
    assert!(store["slice_store_bytes"].as_u64().unwrap() > 2 << 20, "the store does not fit the 2 MiB tmpfs: {store}");
    let out2 = work.path().join("q.png");
    let o = Command::new(RENDER)
        .arg(&fvs)
        .arg("-o")
        .arg(&out2)
        .args(["-q", "--mem", mem, "--scratch"])
        .arg(t.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "--mem {mem}: {err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains(".fv-render-slices.") && err.contains("No space left on device"), "{err}");
    assert!(!out2.exists());
    assert_eq!(names(t.path()), vec!["big.nrrd", "filler", "p.fvs", "p.png"], "the scratch file is removed");
}

#[test]
fn concurrent_renders_of_one_file_are_identical() {
    let d = tempfile::tempdir().unwrap();
    let input = phantom(d.path(), 48);
    let fvs = d.path().join("p.fvs");
    prep(&input, &fvs);
    let children: Vec<(PathBuf, Child)> = (0..4)
        .map(|i| {
            let png = d.path().join(format!("r{i}.png"));
            let c = Command::new(RENDER)
                .arg(&fvs)
                .arg("-o")
                .arg(&png)
                .args(["-q", "--threads", "1", "--azimuth", "30", "--elevation", "20", "--tf", "ct-bone"])
                .args(["--mem", "64M", "--scratch"])
                .arg(d.path())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (png, c)
        })
        .collect();
    let mut images = Vec::new();
    for (png, c) in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        images.push(std::fs::read(&png).unwrap());
    }
    assert!(images.len() == 4 && images.iter().all(|im| im == &images[0]), "renders differ");
    assert!(images[0].len() > 100);
    assert!(names(d.path()).iter().all(|n| !n.starts_with('.')), "{:?}", names(d.path()));
}
