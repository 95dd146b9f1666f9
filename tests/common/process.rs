//! Process helpers shared by the fault tests (robust_process, robust_faults): signals sent once
//! the child is seen catching them, a small tmpfs for the full-disk cases.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Waits until `cond` holds or the child exits; true when `cond` held while the child ran.
pub fn wait_for(child: &mut Child, cond: impl Fn() -> bool) -> bool {
    loop {
        if cond() {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// True once process `pid` has installed a handler for `sig` (the SigCgt mask of /proc/PID/status):
/// a signal sent earlier would take the default action, which no program can prevent.
pub fn catches(pid: u32, sig: i32) -> bool {
    let Ok(s) = std::fs::read_to_string(format!("/proc/{pid}/status")) else { return false };
    s.lines()
        .find_map(|l| l.strip_prefix("SigCgt:"))
        .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
        .is_some_and(|m| m & (1u64 << (sig - 1)) != 0)
}

pub fn signal(child: &Child, sig: i32) {
    // SAFETY: plain kill(2) on the pid of a child we spawned and have not reaped yet.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// Runs `cmd` until `ready` says it is mid-run, sends `sig`, and returns (exit code, stderr); None
/// when the run finished before it could be signalled (then the caller retries).
pub fn interrupt(mut cmd: Command, ready: &dyn Fn() -> bool, sig: i32) -> Option<(Option<i32>, String)> {
    let mut child = cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let pid = child.id();
    let running = wait_for(&mut child, || catches(pid, sig) && ready());
    if running {
        signal(&child, sig);
    }
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    if !running || o.status.success() {
        return None;
    }
    Some((o.status.code(), err))
}

/// A small tmpfs mounted for the test, unmounted on drop. Mounting needs root (CAP_SYS_ADMIN): the
/// tests run as root, in CI too, so a failure to mount fails the test rather than skipping it.
pub struct Tmpfs(tempfile::TempDir);

impl Tmpfs {
    pub fn mount(size: &str) -> Tmpfs {
        let d = tempfile::tempdir().unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(d.path())
            .output()
            .expect("run mount(8)");
        assert!(
            o.status.success(),
            "cannot mount a {size} tmpfs at {} (the full-disk test needs root: run the tests as root): {}",
            d.path().display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
        Tmpfs(d)
    }
    pub fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0.path()).status();
    }
}

/// Fills the filesystem of `dir` up to `leave` free bytes with one file.
pub fn fill(dir: &Path, leave: u64) {
    let c = std::ffi::CString::new(dir.to_str().unwrap()).unwrap();
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut st) }, 0);
    let free = st.f_bavail as u64 * st.f_frsize as u64;
    let n = free.saturating_sub(leave) as usize;
    std::fs::write(dir.join("filler"), vec![1u8; n]).unwrap();
}
