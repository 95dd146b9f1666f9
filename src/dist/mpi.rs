//! The MPI transport (cargo feature `mpi`): rsmpi initialises MPI (threading level "funneled":
//! only the main thread calls MPI, rayon workers compute) and gives the world communicator; the
//! byte moves are MPI's non-blocking collectives and point-to-point calls on buffers this module
//! owns, completed by polling `MPI_Test` so that a signal (mpirun forwards SIGINT/SIGTERM, and
//! sends SIGTERM when another rank died) is noticed while waiting: the wait returns
//! `Error::Interrupted`, the pending request and its buffers are leaked on purpose (MPI may still
//! write into them), and MPI is not finalised (`MPI_Finalize` would wait for the dead peer).

use super::Transport;
use crate::{interrupt, Error, Result};
use mpi::ffi;
use mpi::raw::AsRaw;
use mpi::topology::Communicator;
use std::cell::Cell;
use std::os::raw::{c_int, c_void};
use std::time::Duration;

/// Tag of fv's point-to-point messages (lengths and payloads alternate, in order per pair).
const TAG: c_int = 7;

pub struct Mpi {
    /// `None` once handed to `Drop` (finalised) — or leaked when an operation was abandoned.
    universe: Option<mpi::environment::Universe>,
    world: ffi::MPI_Comm,
    rank: usize,
    size: usize,
    abandoned: Cell<bool>,
}

impl Mpi {
    /// Initialises MPI (once per process).
    pub fn init() -> Result<Mpi> {
        let (universe, _level) = mpi::initialize_with_threading(mpi::Threading::Funneled)
            .ok_or_else(|| Error::usage("MPI was already initialised in this process"))?;
        let w = universe.world();
        let (rank, size) = (w.rank() as usize, w.size() as usize);
        let world = w.as_raw();
        // Errors come back as codes (turned into fv errors) instead of aborting the job unexplained.
        // SAFETY: a plain call on the world communicator with a predefined handler.
        unsafe { ffi::MPI_Comm_set_errhandler(world, ffi::RSMPI_ERRORS_RETURN) };
        Ok(Mpi { universe: Some(universe), world, rank, size, abandoned: Cell::new(false) })
    }

    /// An MPI return code as a result.
    fn rc(&self, rc: c_int, call: &str) -> Result<()> {
        if rc == ffi::MPI_SUCCESS as c_int {
            return Ok(());
        }
        let mut buf = vec![0u8; ffi::MPI_MAX_ERROR_STRING as usize + 1];
        let mut len: c_int = 0;
        // SAFETY: `buf` has room for MPI_MAX_ERROR_STRING characters.
        unsafe { ffi::MPI_Error_string(rc, buf.as_mut_ptr() as *mut std::os::raw::c_char, &mut len) };
        buf.truncate(len.max(0) as usize);
        Err(Error::io(
            format!("MPI rank {}", self.rank),
            std::io::Error::other(format!("{call} failed: {}", String::from_utf8_lossy(&buf))),
        ))
    }

    /// Waits for `req`, polling so that an interrupt is seen. On interrupt the request is left
    /// pending: the caller must leak every buffer it uses.
    fn complete(&self, req: &mut ffi::MPI_Request) -> Result<()> {
        let mut pause = Duration::from_micros(20);
        loop {
            let mut flag: c_int = 0;
            // SAFETY: `req` is a live request started by this module; its buffers outlive it.
            let rc = unsafe { ffi::MPI_Test(req, &mut flag, ffi::RSMPI_STATUS_IGNORE) };
            if let Err(e) = self.rc(rc, "MPI_Test") {
                self.abandoned.set(true);
                return Err(e);
            }
            if flag != 0 {
                return Ok(());
            }
            if interrupt::check().is_err() {
                self.abandoned.set(true);
                return Err(Error::Interrupted);
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(1));
        }
    }

    /// Completes `req`; on failure leaks `keep` (the buffers MPI may still touch).
    fn finish<K>(&self, mut req: ffi::MPI_Request, keep: K) -> Result<K> {
        match self.complete(&mut req) {
            Ok(()) => Ok(keep),
            Err(e) => {
                std::mem::forget(keep);
                Err(e)
            }
        }
    }

    fn u8t() -> ffi::MPI_Datatype {
        // SAFETY: a constant handle exported by the MPI library.
        unsafe { ffi::RSMPI_UINT8_T }
    }
    fn u64t() -> ffi::MPI_Datatype {
        // SAFETY: as above.
        unsafe { ffi::RSMPI_UINT64_T }
    }
}

/// MPI counts and displacements are C ints.
fn count(n: usize) -> Result<c_int> {
    c_int::try_from(n).map_err(|_| {
        Error::usage(format!("dist: a message of {n} bytes exceeds MPI's count limit of {} bytes", c_int::MAX))
    })
}

fn counts_and_displs(counts: &[usize]) -> Result<(Vec<c_int>, Vec<c_int>)> {
    let mut c = Vec::with_capacity(counts.len());
    let mut d = Vec::with_capacity(counts.len());
    let mut off = 0usize;
    for &n in counts {
        c.push(count(n)?);
        d.push(count(off)?);
        off += n;
    }
    count(off)?;
    Ok((c, d))
}

/// A buffer with its own allocation even when empty: two empty `Vec`s share one dangling
/// address, and MPI rejects a send buffer equal to the receive buffer (MPI_ERR_ARG).
fn owned(mut v: Vec<u8>) -> Vec<u8> {
    v.reserve(1);
    v
}

fn null_request() -> ffi::MPI_Request {
    // SAFETY: a constant handle exported by the MPI library.
    unsafe { ffi::RSMPI_REQUEST_NULL }
}

impl Transport for Mpi {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn name(&self) -> &'static str {
        "MPI"
    }
    fn abandoned(&self) -> bool {
        self.abandoned.get()
    }
    fn abort(&self, code: u8) {
        // SAFETY: a plain call on the world communicator; it does not return on success.
        unsafe { ffi::MPI_Abort(self.world, c_int::from(code)) };
    }

    fn all_gather(&self, mine: Vec<u8>) -> Result<Vec<Vec<u8>>> {
        let p = self.size;
        let len = Box::new([mine.len() as u64]);
        let mut lens = vec![0u64; p];
        let mut req = null_request();
        // SAFETY: the buffers live in `keep` until the request completes (or are leaked).
        let rc = unsafe {
            ffi::MPI_Iallgather(
                len.as_ptr() as *const c_void,
                1,
                Self::u64t(),
                lens.as_mut_ptr() as *mut c_void,
                1,
                Self::u64t(),
                self.world,
                &mut req,
            )
        };
        self.rc(rc, "MPI_Iallgather")?;
        let (_len, lens) = self.finish(req, (len, lens))?;
        let lens: Vec<usize> = lens.into_iter().map(|l| l as usize).collect();
        let (c, d) = counts_and_displs(&lens)?;
        let total: usize = lens.iter().sum();
        let mut recv = owned(vec![0u8; total]);
        let mine = owned(mine);
        let mut req = null_request();
        let n = count(mine.len())?;
        // SAFETY: as above.
        let rc = unsafe {
            ffi::MPI_Iallgatherv(
                mine.as_ptr() as *const c_void,
                n,
                Self::u8t(),
                recv.as_mut_ptr() as *mut c_void,
                c.as_ptr(),
                d.as_ptr(),
                Self::u8t(),
                self.world,
                &mut req,
            )
        };
        self.rc(rc, "MPI_Iallgatherv")?;
        let (_mine, recv, _c, _d) = self.finish(req, (mine, recv, c, d))?;
        let mut out = Vec::with_capacity(p);
        let mut off = 0;
        for l in lens {
            out.push(recv[off..off + l].to_vec());
            off += l;
        }
        Ok(out)
    }

    fn all_to_all(&self, send: Vec<u8>, counts: &[usize]) -> Result<(Vec<u8>, Vec<usize>)> {
        let p = self.size;
        let sc: Vec<u64> = counts.iter().map(|&c| c as u64).collect();
        let mut rcv = vec![0u64; p];
        let mut req = null_request();
        // SAFETY: the buffers live in `keep` until the request completes (or are leaked).
        let rc = unsafe {
            ffi::MPI_Ialltoall(
                sc.as_ptr() as *const c_void,
                1,
                Self::u64t(),
                rcv.as_mut_ptr() as *mut c_void,
                1,
                Self::u64t(),
                self.world,
                &mut req,
            )
        };
        self.rc(rc, "MPI_Ialltoall")?;
        let (_sc, rcv) = self.finish(req, (sc, rcv))?;
        let rcv: Vec<usize> = rcv.into_iter().map(|c| c as usize).collect();
        let (s_c, s_d) = counts_and_displs(counts)?;
        let (r_c, r_d) = counts_and_displs(&rcv)?;
        let mut recv = owned(vec![0u8; rcv.iter().sum()]);
        let send = owned(send);
        let mut req = null_request();
        // SAFETY: as above.
        let rc = unsafe {
            ffi::MPI_Ialltoallv(
                send.as_ptr() as *const c_void,
                s_c.as_ptr(),
                s_d.as_ptr(),
                Self::u8t(),
                recv.as_mut_ptr() as *mut c_void,
                r_c.as_ptr(),
                r_d.as_ptr(),
                Self::u8t(),
                self.world,
                &mut req,
            )
        };
        self.rc(rc, "MPI_Ialltoallv")?;
        let (send, recv, ..) = self.finish(req, (send, recv, s_c, s_d, r_c, r_d))?;
        drop(send);
        Ok((recv, rcv))
    }

    fn broadcast(&self, root: usize, buf: Vec<u8>) -> Result<Vec<u8>> {
        let mut len = Box::new([buf.len() as u64]);
        let mut req = null_request();
        let r = count(root)?;
        // SAFETY: the buffers live until the request completes (or are leaked).
        let rc = unsafe { ffi::MPI_Ibcast(len.as_mut_ptr() as *mut c_void, 1, Self::u64t(), r, self.world, &mut req) };
        self.rc(rc, "MPI_Ibcast")?;
        let len = self.finish(req, len)?;
        if len[0] == 0 {
            // every rank has the length now: an empty message needs no second call (Open MPI
            // rejects the dangling pointer of an empty Vec as an argument)
            return Ok(Vec::new());
        }
        let mut buf = if self.rank == root { buf } else { vec![0u8; len[0] as usize] };
        let n = count(buf.len())?;
        let mut req = null_request();
        // SAFETY: as above.
        let rc = unsafe { ffi::MPI_Ibcast(buf.as_mut_ptr() as *mut c_void, n, Self::u8t(), r, self.world, &mut req) };
        self.rc(rc, "MPI_Ibcast")?;
        self.finish(req, buf)
    }

    fn send(&self, dest: usize, buf: Vec<u8>) -> Result<()> {
        let len = Box::new([buf.len() as u64]);
        let (d, n) = (count(dest)?, count(buf.len())?);
        let mut req = null_request();
        // SAFETY: the buffers live until the request completes (or are leaked).
        let rc =
            unsafe { ffi::MPI_Isend(len.as_ptr() as *const c_void, 1, Self::u64t(), d, TAG, self.world, &mut req) };
        self.rc(rc, "MPI_Isend")?;
        let _len = self.finish(req, len)?;
        let mut req = null_request();
        // SAFETY: as above.
        let rc = unsafe { ffi::MPI_Isend(buf.as_ptr() as *const c_void, n, Self::u8t(), d, TAG, self.world, &mut req) };
        self.rc(rc, "MPI_Isend")?;
        self.finish(req, buf).map(drop)
    }

    fn recv(&self, src: usize) -> Result<Vec<u8>> {
        let mut len = Box::new([0u64]);
        let s = count(src)?;
        let mut req = null_request();
        // SAFETY: the buffers live until the request completes (or are leaked).
        let rc =
            unsafe { ffi::MPI_Irecv(len.as_mut_ptr() as *mut c_void, 1, Self::u64t(), s, TAG, self.world, &mut req) };
        self.rc(rc, "MPI_Irecv")?;
        let len = self.finish(req, len)?;
        let mut buf = vec![0u8; len[0] as usize];
        let n = count(buf.len())?;
        let mut req = null_request();
        // SAFETY: as above.
        let rc =
            unsafe { ffi::MPI_Irecv(buf.as_mut_ptr() as *mut c_void, n, Self::u8t(), s, TAG, self.world, &mut req) };
        self.rc(rc, "MPI_Irecv")?;
        self.finish(req, buf)
    }
}

impl Drop for Mpi {
    fn drop(&mut self) {
        if let Some(u) = self.universe.take() {
            if self.abandoned.get() {
                // A request is still pending: finalising would wait for it forever.
                std::mem::forget(u);
            }
        }
    }
}
