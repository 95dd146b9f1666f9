//! Typed library errors. Every variant carries what was expected and what was found, so that the
//! binaries can print one line `fv-xxx: <file>: <problem>` and choose an exit code by kind.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system I/O failure on a named file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Input data that is malformed, inconsistent or out of range (bad header, truncated file,
    /// checksum mismatch, non-finite voxels, ...).
    #[error("{}: {what}", path.display())]
    Invalid { path: PathBuf, what: String },
    /// Input that is well-formed but uses something fv does not implement.
    #[error("{}: unsupported: {what}", path.display())]
    Unsupported { path: PathBuf, what: String },
    /// Impossible or contradictory options.
    #[error("{0}")]
    Usage(String),
    /// An output that is (or would be written inside) one of the inputs: refused before any work.
    /// `what` is the whole message, naming the option, the output and the input.
    #[error("{what}")]
    OutputIsInput { output: PathBuf, input: PathBuf, what: String },
    /// The memory budget is too small for a stage.
    #[error("--mem {have_h} is too small: {stage} needs at least {need_h} ({need} bytes); use --mem {need_h} or more")]
    Budget { stage: String, need: u64, have: u64, need_h: String, have_h: String },
    /// SIGINT/SIGTERM arrived; outputs were not written and scratch files are removed.
    #[error("interrupted")]
    Interrupted,
    /// Another rank of a distributed (MPI) run failed: its message and exit code, as every rank
    /// learns them at the next collective step (`dist::Comm`).
    #[error("rank {rank}: {message}")]
    Rank { rank: usize, code: u8, message: String },
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    pub fn invalid(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        Error::Invalid { path: path.into(), what: what.into() }
    }
    pub fn unsupported(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        Error::Unsupported { path: path.into(), what: what.into() }
    }
    pub fn usage(what: impl Into<String>) -> Self {
        Error::Usage(what.into())
    }
    pub fn budget(stage: impl Into<String>, need: u64, have: u64) -> Self {
        Error::Budget {
            stage: stage.into(),
            need,
            have,
            need_h: crate::util::format_bytes_ceil(need),
            have_h: crate::util::format_bytes(have),
        }
    }

    /// Exit code by kind: 2 usage, 3 bad input, 4 I/O failure, 5 budget, 130 interrupted (another
    /// rank's failure keeps that rank's code).
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Usage(_) | Error::OutputIsInput { .. } => 2,
            Error::Invalid { .. } | Error::Unsupported { .. } => 3,
            Error::Io { .. } => 4,
            Error::Budget { .. } => 5,
            Error::Interrupted => 130,
            Error::Rank { code, .. } => *code,
        }
    }
}
