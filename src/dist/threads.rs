//! Ranks as threads of one process: a [`Transport`] over in-memory FIFO queues, one per ordered
//! pair of ranks (messages between two ranks stay in order, as MPI guarantees). It runs the
//! distributed algorithms for P > 1 without an MPI installation — the tests compare its output
//! with the one-process path byte for byte; the MPI transport is then checked over `mpirun`.
//! A rank whose thread ends (normally or by an error that skipped a collective) is marked gone,
//! so a peer waiting for it fails instead of hanging, as `mpirun` ends a job whose rank exited.

use super::{Comm, Transport};
use crate::{interrupt, Error, Result};
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

struct Shared {
    p: usize,
    /// queues[src * p + dst], plus which ranks have ended.
    state: Mutex<(Vec<VecDeque<Vec<u8>>>, Vec<bool>)>,
    cv: Condvar,
}

/// One rank's end of the in-process transport.
pub struct Threads {
    rank: usize,
    shared: Arc<Shared>,
}

impl Drop for Threads {
    fn drop(&mut self) {
        let mut st = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        st.1[self.rank] = true;
        self.shared.cv.notify_all();
    }
}

impl Transport for Threads {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.shared.p
    }
    fn name(&self) -> &'static str {
        "threads"
    }
    fn all_gather(&self, mine: Vec<u8>) -> Result<Vec<Vec<u8>>> {
        for q in 0..self.shared.p {
            self.send(q, mine.clone())?;
        }
        (0..self.shared.p).map(|q| self.recv(q)).collect()
    }
    fn all_to_all(&self, send: Vec<u8>, counts: &[usize]) -> Result<(Vec<u8>, Vec<usize>)> {
        let mut off = 0;
        for (q, &c) in counts.iter().enumerate() {
            self.send(q, send[off..off + c].to_vec())?;
            off += c;
        }
        let mut out = Vec::new();
        let mut rc = Vec::with_capacity(self.shared.p);
        for q in 0..self.shared.p {
            let m = self.recv(q)?;
            rc.push(m.len());
            out.extend_from_slice(&m);
        }
        Ok((out, rc))
    }
    fn broadcast(&self, root: usize, buf: Vec<u8>) -> Result<Vec<u8>> {
        if self.rank == root {
            for q in 0..self.shared.p {
                self.send(q, buf.clone())?;
            }
        }
        self.recv(root)
    }
    fn send(&self, dest: usize, buf: Vec<u8>) -> Result<()> {
        let p = self.shared.p;
        let mut st = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        st.0[self.rank * p + dest].push_back(buf);
        self.shared.cv.notify_all();
        Ok(())
    }
    fn recv(&self, src: usize) -> Result<Vec<u8>> {
        let p = self.shared.p;
        let mut st = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(m) = st.0[src * p + self.rank].pop_front() {
                return Ok(m);
            }
            if st.1[src] {
                return Err(Error::usage(format!("dist: rank {src} ended while rank {} waited for it", self.rank)));
            }
            interrupt::check()?;
            st = self.shared.cv.wait_timeout(st, Duration::from_millis(50)).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

/// Runs `f` on `p` ranks, each a thread with its own [`Comm`]; returns their results in rank order.
pub fn run<T: Send>(p: usize, f: impl Fn(&Comm) -> T + Sync) -> Vec<T> {
    assert!(p >= 1, "at least one rank");
    let shared =
        Arc::new(Shared { p, state: Mutex::new((vec![VecDeque::new(); p * p], vec![false; p])), cv: Condvar::new() });
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..p)
            .map(|rank| {
                let shared = shared.clone();
                let f = &f;
                s.spawn(move || f(&Comm::new(Box::new(Threads { rank, shared }))))
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("rank thread panicked")).collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collectives_on_three_ranks() {
        let out = run(3, |c| {
            let me = c.rank() as u8;
            let g = c.all_gather(Ok(vec![me; me as usize + 1])).unwrap();
            assert_eq!(g, vec![vec![0], vec![1, 1], vec![2, 2, 2]]);
            // rank r sends q+10r bytes... one byte per destination here: [10r + q]
            let send: Vec<u8> = (0..3).map(|q| 10 * me + q).collect();
            let (recv, counts) = c.all_to_all(Ok((send, vec![1, 1, 1]))).unwrap();
            assert_eq!(counts, vec![1, 1, 1]);
            assert_eq!(recv, (0..3).map(|r| 10 * r + me).collect::<Vec<u8>>());
            let b = c.broadcast(1, Ok(vec![me + 100])).unwrap();
            assert_eq!(b, vec![101]);
            let mut order = Vec::new();
            c.reduce_ordered(0, Ok(vec![me]), &mut |q, v| {
                order.push((q, v[0]));
                Ok(())
            })
            .unwrap();
            if me == 0 {
                assert_eq!(order, vec![(0, 0), (1, 1), (2, 2)]);
            } else {
                assert!(order.is_empty());
            }
            c.bytes_sent()
        });
        assert!(out.iter().all(|&b| b > 0));
    }

    #[test]
    fn one_failing_rank_fails_every_rank_with_its_message() {
        let out = run(3, |c| {
            let mine = if c.rank() == 1 { Err(Error::invalid("/data/in.raw", "truncated")) } else { Ok(()) };
            let e = c.agree(mine).unwrap_err();
            (e.to_string(), e.exit_code(), c.should_report(&e))
        });
        assert_eq!(out[0], ("rank 1: /data/in.raw: truncated".to_string(), 3, true));
        assert_eq!(out[1], ("/data/in.raw: truncated".to_string(), 3, false));
        assert_eq!(out[2], ("rank 1: /data/in.raw: truncated".to_string(), 3, false));
        // In a reduction: a failing sender and a failing fold.
        let out = run(3, |c| {
            let mine = if c.rank() == 2 { Err(Error::usage("bad view")) } else { Ok(vec![1]) };
            c.reduce_ordered(0, mine, &mut |_, _| Ok(())).unwrap_err().to_string()
        });
        assert!(out.iter().all(|s| s.ends_with("bad view")), "{out:?}");
        let out = run(2, |c| {
            c.reduce_ordered(0, Ok(vec![1]), &mut |q, _| if q == 1 { Err(Error::usage("disk full")) } else { Ok(()) })
                .unwrap_err()
                .to_string()
        });
        assert_eq!(out, vec!["disk full".to_string(), "rank 0: disk full".to_string()]);
        // In an all-to-all: nobody exchanges, everybody fails.
        let out = run(2, |c| {
            let mine = if c.rank() == 0 { Err(Error::budget("exchange", 10, 5)) } else { Ok((vec![0, 0], vec![1, 1])) };
            c.all_to_all(mine).unwrap_err().exit_code()
        });
        assert_eq!(out, vec![5, 5]);
    }

    #[test]
    fn frames_split_by_rank_arrive_in_order() {
        for p in 1..=4 {
            let out = run(p, |c| {
                let mut got = Vec::new();
                let mut rendered = Vec::new();
                for_each_frame_test(c, 7, &mut rendered, &mut got).unwrap();
                (rendered, got)
            });
            let mut all: Vec<usize> = out.iter().flat_map(|(r, _)| r.clone()).collect();
            all.sort();
            assert_eq!(all, (0..7).collect::<Vec<_>>(), "each frame rendered once");
            assert_eq!(out[0].1, (0..7).map(|i| (i, vec![i as u8])).collect::<Vec<_>>());
            assert!(out[1..].iter().all(|(_, g)| g.is_empty()), "only rank 0 delivers");
        }
    }

    fn for_each_frame_test(
        c: &Comm,
        n: usize,
        rendered: &mut Vec<usize>,
        got: &mut Vec<(usize, Vec<u8>)>,
    ) -> Result<()> {
        super::super::for_each_frame(
            c,
            n,
            &mut |i| {
                rendered.push(i);
                Ok(vec![i as u8])
            },
            &|v: &Vec<u8>| v.clone(),
            &|b: &[u8]| Ok(b.to_vec()),
            &mut |i, b| {
                got.push((i, b));
                Ok(())
            },
        )
    }

    #[test]
    fn a_rank_that_leaves_early_does_not_hang_the_others() {
        let out = run(2, |c| if c.rank() == 1 { Ok(()) } else { c.agree(Ok(())) });
        assert!(out[0].as_ref().unwrap_err().to_string().contains("rank 1 ended"));
    }
}
