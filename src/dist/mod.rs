//! Distribution layer: the communicator the distributed stages call, whatever carries the bytes.
//!
//! Consumes a [`Transport`] (one process: [`Local`]; ranks as threads of one process:
//! [`threads::run`]; MPI ranks under `mpirun`: `mpi::Mpi`, cargo feature `mpi`); produces
//! [`Comm`], whose every operation is *collective and status-carrying*: each rank hands in its own
//! `Result`, and if any rank failed, every rank gets an error at the same step (the failing rank's
//! own error, the others [`Error::Rank`] with its message and exit code). A rank that fails
//! therefore carries its error to the next collective call instead of returning early, and all
//! ranks leave together; rank 0 alone prints it ([`Comm::should_report`]). Memory: every buffer is
//! the caller's, moved in and out (no hidden copies beyond one status byte per message).
//!
//! Used by `prep::dist` (fv-prep by slabs and pencils) and by fv-render's batch split
//! ([`for_each_frame`]); the binaries pick the transport with [`init`].

#[cfg(feature = "mpi")]
pub mod mpi;
pub mod threads;

use crate::{Error, Result};
use std::cell::Cell;
use std::ops::Range;

/// Moves bytes between ranks. Implementations only move bytes and report their own failures
/// (interrupt, a peer that vanished); [`Comm`] adds the failure agreement on top. Every rank calls
/// the collective methods in the same order.
pub trait Transport {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// Human name of the transport, for messages ("one process", "threads", "MPI").
    fn name(&self) -> &'static str;
    /// Every rank's buffer, in rank order, on every rank.
    fn all_gather(&self, mine: Vec<u8>) -> Result<Vec<Vec<u8>>>;
    /// `send` holds the bytes for rank 0, 1, … back to back (`counts[q]` for rank q); returns the
    /// bytes received from each rank back to back and their counts, in rank order.
    fn all_to_all(&self, send: Vec<u8>, counts: &[usize]) -> Result<(Vec<u8>, Vec<usize>)>;
    /// Root's buffer on every rank (the others' `buf` is ignored).
    fn broadcast(&self, root: usize, buf: Vec<u8>) -> Result<Vec<u8>>;
    /// Point to point, in order per pair of ranks.
    fn send(&self, dest: usize, buf: Vec<u8>) -> Result<()>;
    fn recv(&self, src: usize) -> Result<Vec<u8>>;
    /// True once an operation was abandoned (interrupt while waiting): the transport must not be
    /// shut down cleanly (MPI_Finalize would wait for it).
    fn abandoned(&self) -> bool {
        false
    }
    /// Ends every rank of the job now (a failure the other ranks cannot learn by a collective).
    fn abort(&self, _code: u8) {}
}

/// The single-process transport: every collective is the identity.
pub struct Local {
    queue: std::cell::RefCell<std::collections::VecDeque<Vec<u8>>>,
}

impl Local {
    pub fn new() -> Local {
        Local { queue: Default::default() }
    }
}

impl Default for Local {
    fn default() -> Self {
        Local::new()
    }
}

impl Transport for Local {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn name(&self) -> &'static str {
        "one process"
    }
    fn all_gather(&self, mine: Vec<u8>) -> Result<Vec<Vec<u8>>> {
        Ok(vec![mine])
    }
    fn all_to_all(&self, send: Vec<u8>, counts: &[usize]) -> Result<(Vec<u8>, Vec<usize>)> {
        Ok((send, counts.to_vec()))
    }
    fn broadcast(&self, _root: usize, buf: Vec<u8>) -> Result<Vec<u8>> {
        Ok(buf)
    }
    fn send(&self, _dest: usize, buf: Vec<u8>) -> Result<()> {
        self.queue.borrow_mut().push_back(buf);
        Ok(())
    }
    fn recv(&self, _src: usize) -> Result<Vec<u8>> {
        self.queue.borrow_mut().pop_front().ok_or_else(|| Error::usage("dist: receive without a matching send"))
    }
}

/// Status tag appended to each message (one byte; an error adds its text before it).
const OK: u8 = 0;
const FAILED: u8 = 1;

/// A failure as it travels between ranks: the rank where it happened, its exit code and text.
#[derive(Clone, Debug, PartialEq)]
struct Failure {
    rank: usize,
    code: u8,
    message: String,
}

impl Failure {
    fn of(e: &Error, my_rank: usize) -> Failure {
        match e {
            Error::Rank { rank, code, message } => Failure { rank: *rank, code: *code, message: message.clone() },
            e => Failure { rank: my_rank, code: e.exit_code(), message: e.to_string() },
        }
    }
    fn encode(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(self.message.len() + 10);
        v.extend_from_slice(self.message.as_bytes());
        v.extend_from_slice(&(self.rank as u64).to_le_bytes());
        v.push(self.code);
        v.push(FAILED);
        v
    }
    fn into_error(self) -> Error {
        if self.code == 130 && self.message == Error::Interrupted.to_string() {
            return Error::Rank { rank: self.rank, code: 130, message: "interrupted".into() };
        }
        Error::Rank { rank: self.rank, code: self.code, message: self.message }
    }
}

/// Appends the OK tag, or replaces the message by the encoded failure.
fn tag(r: Result<Vec<u8>>, my_rank: usize) -> (Vec<u8>, Option<Error>) {
    match r {
        Ok(mut v) => {
            v.push(OK);
            (v, None)
        }
        Err(e) => (Failure::of(&e, my_rank).encode(), Some(e)),
    }
}

/// Splits a tagged message into its payload or the failure it carries.
fn untag(mut v: Vec<u8>, from: usize) -> std::result::Result<Vec<u8>, Failure> {
    let bad = || Failure { rank: from, code: 4, message: "dist: malformed message".into() };
    match v.pop() {
        Some(OK) => Ok(v),
        Some(FAILED) if v.len() >= 9 => {
            let code = v.pop().ok_or_else(bad)?;
            let n = v.len();
            let rank = u64::from_le_bytes(v[n - 8..].try_into().map_err(|_| bad())?) as usize;
            v.truncate(n - 8);
            Err(Failure { rank, code, message: String::from_utf8_lossy(&v).into_owned() })
        }
        _ => Err(bad()),
    }
}

/// The communicator of a run: rank, size and the status-carrying collectives.
pub struct Comm {
    t: Box<dyn Transport>,
    /// Set when a collective returned an error on every rank (so only rank 0 reports it).
    agreed_failure: Cell<bool>,
    /// Payload bytes this rank sent to other ranks (for the benchmarks' bytes-per-frame).
    sent: Cell<u64>,
}

impl Comm {
    pub fn new(t: Box<dyn Transport>) -> Comm {
        Comm { t, agreed_failure: Cell::new(false), sent: Cell::new(0) }
    }

    /// The one-process communicator.
    pub fn local() -> Comm {
        Comm::new(Box::new(Local::new()))
    }

    pub fn rank(&self) -> usize {
        self.t.rank()
    }
    pub fn size(&self) -> usize {
        self.t.size()
    }
    pub fn is_root(&self) -> bool {
        self.rank() == 0
    }
    pub fn transport_name(&self) -> &'static str {
        self.t.name()
    }
    /// Payload bytes sent to other ranks so far.
    pub fn bytes_sent(&self) -> u64 {
        self.sent.get()
    }
    /// Whether the transport must be left without a clean shutdown (see [`Transport::abandoned`]).
    pub fn abandoned(&self) -> bool {
        self.t.abandoned()
    }

    /// Whether this rank should print `e`: every rank learned an agreed failure, so rank 0 alone
    /// prints it; an interrupt reaches every rank (mpirun forwards the signal), so rank 0 again;
    /// anything else (a failure outside the collective discipline) is printed where it happened.
    pub fn should_report(&self, e: &Error) -> bool {
        let everyone_knows = self.agreed_failure.get() || matches!(e, Error::Interrupted);
        self.is_root() || !everyone_knows
    }

    /// Whether this is the one-process communicator (no launcher, or a binary without MPI).
    pub fn is_local(&self) -> bool {
        self.t.name() == Local::new().name()
    }

    /// The end of a binary that failed with `e`: prints the one message (rank 0 for a failure
    /// every rank knows, else the rank where it happened, prefixed with its rank), and when the
    /// other ranks cannot know (a failure outside a collective) ends the whole job. Returns the
    /// exit code.
    pub fn fail(&self, program: &str, e: &Error) -> u8 {
        if self.should_report(e) {
            if self.size() > 1 && !self.is_root() && !matches!(e, Error::Rank { .. }) {
                eprintln!("{program}: rank {}: {e}", self.rank());
            } else {
                eprintln!("{program}: {e}");
            }
        }
        let everyone_knows = self.agreed_failure.get() || matches!(e, Error::Interrupted);
        if self.size() > 1 && !everyone_knows && !self.abandoned() {
            self.t.abort(e.exit_code());
        }
        e.exit_code()
    }

    fn count_sent(&self, bytes: usize) {
        self.sent.set(self.sent.get() + bytes as u64);
    }

    /// Resolves the per-rank statuses of one collective step: Ok if nobody failed, else the lowest
    /// failing rank's error (this rank's own error when it is that rank).
    fn resolve(&self, failures: Vec<Option<Failure>>, mine: Option<Error>) -> Result<()> {
        let first = failures.into_iter().enumerate().find_map(|(q, f)| f.map(|f| (q, f)));
        match first {
            None => Ok(()),
            Some((q, f)) => {
                self.agreed_failure.set(true);
                match mine {
                    Some(e) if q == self.rank() => Err(e),
                    _ => Err(f.into_error()),
                }
            }
        }
    }

    /// Every rank's status; Ok only if every rank is Ok. The barrier of the layer.
    pub fn agree(&self, status: Result<()>) -> Result<()> {
        self.all_gather(status.map(|()| Vec::new())).map(|_| ())
    }

    /// Agrees on the status of `r` and hands back its value when every rank is Ok (this rank's
    /// own error when it failed first, else the first failing rank's).
    pub fn check<T>(&self, r: Result<T>) -> Result<T> {
        match r {
            Ok(v) => self.agree(Ok(())).map(|()| v),
            Err(e) => Err(self.agree(Err(e)).expect_err("a failed status never agrees")),
        }
    }

    /// Every rank's bytes in rank order, on every rank.
    pub fn all_gather(&self, mine: Result<Vec<u8>>) -> Result<Vec<Vec<u8>>> {
        let (msg, err) = tag(mine, self.rank());
        self.count_sent(msg.len() * (self.size() - 1));
        let all = self.t.all_gather(msg)?;
        let mut out = Vec::with_capacity(all.len());
        let mut failures = Vec::with_capacity(all.len());
        for (q, m) in all.into_iter().enumerate() {
            match untag(m, q) {
                Ok(v) => {
                    out.push(v);
                    failures.push(None);
                }
                Err(f) => {
                    out.push(Vec::new());
                    failures.push(Some(f));
                }
            }
        }
        self.resolve(failures, err)?;
        Ok(out)
    }

    /// All-to-all exchange: `send` holds the bytes for rank 0, 1, … back to back (`counts[q]` for
    /// rank q). Returns the bytes from each rank back to back and their counts. The caller bounds
    /// the sizes (the exchange of a distributed transpose is done in rounds of bounded chunks).
    pub fn all_to_all(&self, mine: Result<(Vec<u8>, Vec<usize>)>) -> Result<(Vec<u8>, Vec<usize>)> {
        let p = self.size();
        // The status goes first (a small all-gather), so payloads travel without a tag copy.
        let (data, err) = match mine {
            Ok((d, c)) if c.len() == p && c.iter().sum::<usize>() == d.len() => (Some((d, c)), None),
            Ok((d, c)) => (
                None,
                Some(Error::usage(format!("dist: all-to-all of {} bytes with counts {c:?} for {p} ranks", d.len()))),
            ),
            Err(e) => (None, Some(e)),
        };
        self.agree(match err {
            Some(e) => Err(e),
            None => Ok(()),
        })?;
        let (d, c) = data.expect("agreed: this rank has its data");
        self.count_sent(d.len() - c[self.rank()]);
        self.t.all_to_all(d, &c)
    }

    /// Root's bytes on every rank, once every rank is Ok.
    pub fn broadcast(&self, root: usize, mine: Result<Vec<u8>>) -> Result<Vec<u8>> {
        let (buf, status) = match mine {
            Ok(v) => (v, Ok(())),
            Err(e) => (Vec::new(), Err(e)),
        };
        self.agree(status)?;
        if self.rank() == root {
            self.count_sent(buf.len() * (self.size() - 1));
        }
        self.t.broadcast(root, buf)
    }

    /// Ordered gather at `root`, status first: every rank's status is agreed before any payload
    /// moves (so a rank that failed anywhere ends every rank by taking part in whatever step the
    /// others are at with its error), then root calls `fold(q, bytes)` for q = 0, 1, … in rank
    /// order, one message at a time. The outer error is one every rank has; the inner one is a
    /// failing fold, on root only (root still receives every message), for root to carry to its
    /// next collective step.
    pub fn gather_ordered(
        &self,
        root: usize,
        mine: Result<Vec<u8>>,
        fold: &mut dyn FnMut(usize, Vec<u8>) -> Result<()>,
    ) -> Result<Result<()>> {
        let (buf, status) = match mine {
            Ok(v) => (v, Ok(())),
            Err(e) => (Vec::new(), Err(e)),
        };
        self.agree(status)?;
        if self.rank() != root {
            self.count_sent(buf.len());
            self.t.send(root, buf)?;
            return Ok(Ok(()));
        }
        let mut own = Some(buf);
        let mut outcome = Ok(());
        for q in 0..self.size() {
            let m = if q == root { own.take().expect("own message once") } else { self.t.recv(q)? };
            if outcome.is_ok() {
                outcome = fold(q, m);
            }
        }
        Ok(outcome)
    }

    /// Ordered reduction at `root`: every rank's bytes reach the root, which calls `fold(q, bytes)`
    /// for q = 0, 1, … in rank order, holding one message at a time (so a fold that composites
    /// partial images front to back, or sums in a fixed order, gives the same result for any
    /// number of ranks). Then every rank learns the outcome (a failing rank, or a failing fold).
    pub fn reduce_ordered(
        &self,
        root: usize,
        mine: Result<Vec<u8>>,
        fold: &mut dyn FnMut(usize, Vec<u8>) -> Result<()>,
    ) -> Result<()> {
        let me = self.rank();
        let (msg, err) = tag(mine, me);
        let mut outcome: Result<()> = Ok(());
        if me != root {
            self.count_sent(msg.len());
            self.t.send(root, msg)?;
            if let Some(e) = err {
                outcome = Err(e);
            }
        } else {
            let mut own = Some(msg);
            let mut own_err = err;
            for q in 0..self.size() {
                let m = if q == me { own.take().expect("own message once") } else { self.t.recv(q)? };
                match untag(m, q) {
                    Ok(v) => {
                        if outcome.is_ok() {
                            outcome = fold(q, v);
                        }
                    }
                    Err(f) => {
                        if outcome.is_ok() {
                            outcome = Err(match own_err.take() {
                                Some(e) if q == me => e,
                                _ => f.into_error(),
                            });
                        }
                    }
                }
            }
        }
        self.agree(outcome)
    }
}

/// The part of `0..n` that rank `r` of `p` owns: contiguous, in rank order, sizes differing by at
/// most one (the first `n % p` ranks get one more).
pub fn split(n: usize, p: usize, r: usize) -> Range<usize> {
    let (q, rem) = (n / p, n % p);
    let start = r * q + r.min(rem);
    start..start + q + usize::from(r < rem)
}

/// Renders a batch of `n` frames split across ranks by whole frames: in round k, rank q renders
/// frame k·P + q with `render` (if it exists), and rank 0 hands the round's frames to `deliver`
/// in frame order (its own directly, the others' through `encode`/`decode`, one at a time): only
/// rank 0 writes outputs. Any rank's failure ends every rank at the end of that round; no frame
/// after the failing one is delivered.
pub fn for_each_frame<T>(
    comm: &Comm,
    n: usize,
    render: &mut dyn FnMut(usize) -> Result<T>,
    encode: &dyn Fn(&T) -> Vec<u8>,
    decode: &dyn Fn(&[u8]) -> Result<T>,
    deliver: &mut dyn FnMut(usize, T) -> Result<()>,
) -> Result<()> {
    let p = comm.size();
    for k in 0..n.div_ceil(p) {
        let i = k * p + comm.rank();
        let mine = if i < n { render(i).map(Some) } else { Ok(None) };
        // Rank 0 comes first in frame order: its frame is delivered before the others arrive.
        let msg = match mine {
            Ok(Some(t)) if comm.is_root() => deliver(i, t).map(|()| Vec::new()),
            Ok(Some(t)) => Ok(encode(&t)),
            Ok(None) => Ok(Vec::new()),
            Err(e) => Err(e),
        };
        comm.reduce_ordered(0, msg, &mut |q, bytes| {
            let f = k * p + q;
            if q == 0 || f >= n {
                return Ok(());
            }
            deliver(f, decode(&bytes)?)
        })?;
    }
    Ok(())
}

/// Ranks in the environment a launcher set up (Open MPI, MPICH/PMI, Slurm), if any.
pub fn launcher_size() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "SLURM_NTASKS"]
        .iter()
        .find_map(|v| std::env::var(v).ok().and_then(|s| s.trim().parse::<usize>().ok()))
}

/// The communicator for a binary: MPI when the `mpi` feature is built in and the process was
/// started by an MPI launcher (`mpirun`, `srun`), else one process. A binary without the feature
/// started as one of several ranks refuses to run (each rank would write the same output).
pub fn init(program: &str) -> Result<Comm> {
    let launched = launcher_size();
    #[cfg(feature = "mpi")]
    if launched.is_some() {
        return Ok(Comm::new(Box::new(mpi::Mpi::init()?)));
    }
    if let Some(n) = launched.filter(|&n| n > 1) {
        return Err(Error::usage(format!(
            "{program} was started as one of {n} MPI ranks but built without the `mpi` feature \
             (build it with `cargo build --release --features mpi`); refusing to run {n} copies that \
             would each write the same output"
        )));
    }
    Ok(Comm::local())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_in_order() {
        for n in [0, 1, 2, 5, 7, 100] {
            for p in 1..6 {
                let parts: Vec<_> = (0..p).map(|r| split(n, p, r)).collect();
                assert_eq!(parts[0].start, 0);
                assert_eq!(parts[p - 1].end, n);
                for w in parts.windows(2) {
                    assert_eq!(w[0].end, w[1].start);
                    assert!(w[0].len() >= w[1].len() && w[0].len() <= w[1].len() + 1);
                }
            }
        }
    }

    #[test]
    fn failures_travel_with_rank_code_and_text() {
        let e = Error::invalid("/x.raw", "bad voxel");
        let (m, own) = tag(Err(e), 2);
        assert!(own.is_some());
        let f = untag(m, 2).unwrap_err();
        assert_eq!(f, Failure { rank: 2, code: 3, message: "/x.raw: bad voxel".into() });
        assert_eq!(f.into_error().to_string(), "rank 2: /x.raw: bad voxel");
        // A forwarded failure keeps its origin.
        let fwd = Error::Rank { rank: 1, code: 5, message: "budget".into() };
        assert_eq!(untag(tag(Err(fwd), 0).0, 0).unwrap_err().rank, 1);
        assert_eq!(untag(tag(Ok(vec![7, 8]), 0).0, 0).unwrap(), vec![7, 8]);
        assert!(untag(vec![], 0).is_err());
        assert!(untag(vec![9], 0).is_err());
    }

    #[test]
    fn local_collectives_are_identities() {
        let c = Comm::local();
        assert_eq!((c.rank(), c.size()), (0, 1));
        assert_eq!(c.all_gather(Ok(vec![1, 2])).unwrap(), vec![vec![1, 2]]);
        assert_eq!(c.all_to_all(Ok((vec![3, 4], vec![2]))).unwrap(), (vec![3, 4], vec![2]));
        assert_eq!(c.broadcast(0, Ok(vec![5])).unwrap(), vec![5]);
        let mut seen = Vec::new();
        c.reduce_ordered(0, Ok(vec![6]), &mut |q, b| {
            seen.push((q, b));
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, vec![(0, vec![6])]);
        let e = c.agree(Err(Error::usage("no"))).unwrap_err();
        assert!(matches!(e, Error::Usage(_)), "own error comes back as itself: {e:?}");
        assert!(c.should_report(&e));
        assert_eq!(c.bytes_sent(), 0);
    }
}
