//! Small shared helpers: byte sizes, atomic output files, progress bars.

use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Parses a byte size such as `512M`, `2G`, `1.5GiB`, `1000000` (binary multiples: K = 1024).
pub fn parse_bytes(s: &str) -> Result<u64> {
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    let stripped = lower.trim_end_matches("ib").trim_end_matches('b');
    let (num, mult) = match stripped.chars().last() {
        Some('k') => (&stripped[..stripped.len() - 1], 1u64 << 10),
        Some('m') => (&stripped[..stripped.len() - 1], 1u64 << 20),
        Some('g') => (&stripped[..stripped.len() - 1], 1u64 << 30),
        Some('t') => (&stripped[..stripped.len() - 1], 1u64 << 40),
        _ => (stripped, 1u64),
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| Error::usage(format!("invalid size '{s}': expected e.g. 512M, 2G or a byte count")))?;
    if !v.is_finite() || v <= 0.0 || v * mult as f64 > 1.0e18 {
        return Err(Error::usage(format!("invalid size '{s}': must be positive and below 1 EB")));
    }
    Ok((v * mult as f64) as u64)
}

/// Formats a byte count for humans: `512M`, `1.50G`.
pub fn format_bytes(b: u64) -> String {
    const K: f64 = 1024.0;
    let f = b as f64;
    if f >= K * K * K {
        format!("{:.2}G", f / (K * K * K))
    } else if f >= K * K {
        format!("{:.1}M", f / (K * K))
    } else if f >= K {
        format!("{:.1}K", f / K)
    } else {
        format!("{b}B")
    }
}

/// Formats a byte count for humans, rounded up (`8401120` → `8.1M`), so that the text parsed back
/// by [`parse_bytes`] is never below `b`: what a "use --mem X" hint needs.
pub fn format_bytes_ceil(b: u64) -> String {
    const K: f64 = 1024.0;
    let f = b as f64;
    let up = |unit: f64, scale: f64| (f / unit * scale).ceil() / scale;
    if f >= K * K * K {
        format!("{:.2}G", up(K * K * K, 100.0))
    } else if f >= K * K {
        format!("{:.1}M", up(K * K, 10.0))
    } else if f >= K {
        format!("{:.1}K", up(K, 10.0))
    } else {
        format!("{b}B")
    }
}

/// An output file written under a temporary name in the target directory and renamed into place
/// by [`AtomicFile::commit`] after an fsync. Dropping it without commit removes the temporary file,
/// so an error or an interrupt never leaves a partial output and never touches an existing target.
pub struct AtomicFile {
    target: PathBuf,
    tmp: Option<tempfile::NamedTempFile>,
}

impl AtomicFile {
    pub fn create(target: &Path) -> Result<Self> {
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if target.is_dir() {
            return Err(Error::invalid(target, "output path is a directory"));
        }
        let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".part")
            .tempfile_in(&dir)
            .map_err(|e| Error::io(&dir, e))?;
        Ok(AtomicFile { target: target.to_path_buf(), tmp: Some(tmp) })
    }

    pub fn file(&self) -> &std::fs::File {
        self.tmp.as_ref().expect("not committed").as_file()
    }

    pub fn file_mut(&mut self) -> &mut std::fs::File {
        self.tmp.as_mut().expect("not committed").as_file_mut()
    }

    pub fn path(&self) -> &Path {
        self.tmp.as_ref().expect("not committed").path()
    }

    pub fn target(&self) -> &Path {
        &self.target
    }

    /// fsyncs and renames into place.
    pub fn commit(mut self) -> Result<()> {
        let tmp = self.tmp.take().expect("committed twice");
        // tempfile creates 0600; an output is an ordinary file (0666 less the umask, like `>`).
        set_default_permissions(tmp.as_file(), &self.target)?;
        tmp.as_file().sync_all().map_err(|e| Error::io(&self.target, e))?;
        tmp.persist(&self.target).map_err(|e| Error::io(&self.target, e.error))?;
        if let Some(dir) = self.target.parent() {
            let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file_mut().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file_mut().flush()
    }
}

fn set_default_permissions(f: &std::fs::File, target: &Path) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    // umask can only be read by setting it; restore it at once (no other thread creates files here).
    let mask = unsafe {
        let m = libc::umask(0o022);
        libc::umask(m);
        m
    };
    f.set_permissions(std::fs::Permissions::from_mode(0o666 & !(mask as u32))).map_err(|e| Error::io(target, e))
}

/// Writes `bytes` atomically to `target`.
pub fn write_atomic(target: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(target)?;
    f.write_all(bytes).map_err(|e| Error::io(target, e))?;
    f.commit()
}

/// A progress bar on stderr, hidden when stderr is not a terminal or when `quiet`.
pub fn progress(len: u64, msg: &str, quiet: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if quiet || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(msg.to_string());
    pb
}

/// Most worker threads a `--threads` accepts: a typo such as `--threads 1000000` would otherwise
/// spawn a million threads (and stall the machine) before anything is planned.
pub const MAX_THREADS: usize = 1024;

/// Builds a rayon pool with `threads` workers (0 = all cores; at most [`MAX_THREADS`]).
pub fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    if threads > MAX_THREADS {
        return Err(Error::usage(format!("--threads {threads}: at most {MAX_THREADS} (0 = all cores)")));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::usage(format!("cannot start {threads} threads: {e}")))
}

/// Checked product of sizes, as an error naming `what` on overflow.
pub fn checked_product(path: &Path, what: &str, factors: &[u64]) -> Result<u64> {
    factors
        .iter()
        .try_fold(1u64, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| Error::invalid(path, format!("{what} overflows 64 bits ({factors:?})")))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn sizes() {
        assert_eq!(parse_bytes("512M").unwrap(), 512 << 20);
        assert_eq!(parse_bytes("2G").unwrap(), 2 << 30);
        assert_eq!(parse_bytes("2GiB").unwrap(), 2 << 30);
        assert_eq!(parse_bytes("1.5k").unwrap(), 1536);
        assert_eq!(parse_bytes("1000").unwrap(), 1000);
        assert!(parse_bytes("-1G").is_err());
        assert!(parse_bytes("abc").is_err());
        assert!(parse_bytes("0").is_err());
    }
    #[test]
    fn thread_counts_are_bounded() {
        // Regression: --threads 1000000 spawned threads until the machine stalled.
        let e = thread_pool(1_000_000).err().expect("refused").to_string();
        assert!(e.contains("--threads 1000000") && e.contains("at most"), "{e}");
        assert!(thread_pool(MAX_THREADS + 1).is_err());
        assert_eq!(thread_pool(3).unwrap().current_num_threads(), 3);
    }
    #[test]
    fn ceil_sizes_parse_back_to_at_least_the_value() {
        assert_eq!(format_bytes_ceil(8401120), "8.1M");
        assert_eq!(format_bytes_ceil(8 << 20), "8.0M");
        for b in [1u64, 1023, 1024, 1025, 25952816, (3 << 30) + 1, 999_999_999_999] {
            let s = format_bytes_ceil(b);
            assert!(parse_bytes(&s).unwrap() >= b, "{b} -> {s}");
        }
    }
    #[test]
    fn atomic_leaves_nothing_on_drop() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("out.bin");
        std::fs::write(&t, b"old").unwrap();
        {
            let mut f = AtomicFile::create(&t).unwrap();
            f.write_all(b"new").unwrap();
        }
        assert_eq!(std::fs::read(&t).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        let mut f = AtomicFile::create(&t).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read(&t).unwrap(), b"new");
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&t).unwrap().permissions().mode() & 0o777;
        assert_ne!(mode, 0o600, "outputs get the umask's permissions, not tempfile's");
    }
}

/// Makes freed buffers go back to the operating system. glibc raises its mmap threshold after a
/// large buffer is freed, so later buffers of the same size come from the heap arenas (one per
/// thread) and stay resident after they are freed; over a render that piles up hundreds of MiB
/// that no stage holds. A fixed threshold keeps every large buffer in its own mapping, released
/// on free, so the resident set follows the plan's accounting. Binaries call this first.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before any threads exist.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
        libc::mallopt(libc::M_ARENA_MAX, 2);
    }
}

/// Parses the command line with clap, keeping the binaries' error contract: `--help`/`--version`
/// print and return `Ok(None)`; any other clap error becomes one `Error::Usage` line (clap's own
/// message spans several lines).
pub fn parse_cli<T: clap::Parser>() -> Result<Option<T>> {
    match T::try_parse() {
        Ok(c) => Ok(Some(c)),
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                return Ok(None);
            }
            let msg = e.to_string();
            let text: Vec<&str> = msg
                .lines()
                .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
                .map(|l| l.trim().trim_start_matches("error: "))
                .filter(|l| !l.is_empty())
                .collect();
            Err(Error::usage(format!("{} (see --help)", text.join(" "))))
        }
    }
}

/// The worker threads of the current rayon pool ("all cores" outside any pool): what a caller
/// that does not choose a thread count passes to the plans.
pub fn all_threads() -> usize {
    rayon::current_num_threads().max(1)
}
