//! One frame rendered by the P ranks of a job (`mpirun -n P fv-render VOL.fvs -o OUT …` with a
//! single view), byte-identical to the one-process render for every P. Consumes a [`Comm`] and
//! the frame's plan, source and look (every rank opened and planned them); produces the picture on
//! rank 0, which hands it to `deliver` (fv-render writes it) before every rank agrees on the end.
//!
//! **The split: rows of the accumulator image** (the picture itself for the exact image, the
//! intermediate image for `--warp 4ef`). Rank q composites the contiguous rows [`row_split`]
//! gives it, balanced by an estimate of each row's work; every other row is marked finished in its
//! coverage ([`Coverage::keep_rows`]). Each pixel is composited independently (its own ray, its own "over"
//! sequence in the fixed groups of the slice stage, its own iso state and pending hit), and marking
//! other pixels finished changes no computed value (the slice sources compute only the rows the
//! coverage asks for, each bit-identical to an unmasked evaluation). So every pixel sees exactly the
//! operations of the one-process render, in the same order: byte-identical by construction, for
//! DVR and iso alike. (Splitting by groups of slices, with partial images combined in order, would
//! also be exact for DVR, but iso hits carry state across groups — the previous sample, the
//! gradient stencil of a pending hit — so one split by rows serves every mode.)
//!
//! **The K stage**: rank q reads only the pencils of its share of the J rows
//! (`dist::split(N_J, P, q)`), in bands of ⌊band/3⌋ rows (`render::kpencil::run_rows`); after
//! each band every rank broadcasts its band in turn, so every rank ends with the whole K-stage
//! output (in RAM or in its own scratch file, as its plan decided). A pencil's values do not depend
//! on the rank or the band that computed it. Bytes moved: (P − 1) × the K-stage output
//! ([`predicted_bytes`]). Then rank 0 gathers the other ranks' accumulator rows in chunks of at
//! most [`GATHER_CHUNK`] bytes, finishes (warps, on the 4EF path) and delivers.
//!
//! **Memory per rank**: the one-process plan (each rank holds the whole K-stage output as one
//! process does), plus during the K stage one band computed, one sent and one received (3 ×
//! ⌊band/3⌋ ≤ band rows: the plan's band buffer; checked as a [`Phase`]), plus one gather chunk.
//! **Threads**: MPI is "funneled" (only a rank's main thread calls it): the render runs on the
//! rank's pool and sends each collective step to the main thread ([`RankShare`]).
//! **Failures**: every collective step of this module starts by agreeing on every rank's status,
//! so a rank that fails anywhere takes part in the next step with its error and every rank leaves
//! at that step with one message (rank 0 prints it, `Comm::fail`); rank 0 writes only after every
//! rank composited, so a failed job writes nothing.

use crate::budget::{bytes, Phase};
use crate::dist::{split, Comm};
use crate::plan::kstage::KStage;
use crate::plan::{ImageStage, RenderPlan};
use crate::render::film::Planes;
use crate::render::slicestore::SliceStore;
use crate::render::{self, kpencil, Appearance, Input, RenderReport, Share};
use crate::store::Fvs;
use crate::{Error, Result, C32};
use std::ops::Range;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Mutex};

/// Largest message of the final gather (whole accumulator rows; at least one row).
pub const GATHER_CHUNK: usize = 4 << 20;

/// What a distributed frame did, on every rank.
#[derive(Clone, Debug, Default)]
pub struct FrameReport {
    /// This rank's own render report (the K stage and its rows' slice stage).
    pub report: RenderReport,
    /// The accumulator rows each rank composited.
    pub rows: Vec<Range<usize>>,
    /// Bytes each rank sent during the frame (payload and status bytes, `Comm::bytes_sent`).
    pub bytes_sent: Vec<u64>,
    /// What [`predicted_bytes`] says they add up to.
    pub bytes_predicted: u64,
}

/// The accumulator rows of each of `p` ranks: contiguous, in rank order, covering every row,
/// balanced by an estimate of each row's work that depends on the plan's geometry only (so every
/// rank computes the same split): the exact image, the slices each pixel's ray crosses inside the
/// volume (plus one per pixel); the 4EF path, the intermediate pixels the warp reads.
pub fn row_split(plan: &RenderPlan, p: usize) -> Vec<Range<usize>> {
    let [w, h] = plan.target_size();
    let weight: Vec<f64> = match (plan.image(), plan.rays()) {
        (ImageStage::Exact(_), Some(_)) => (0..h).map(|y| exact_row_work(plan, y)).collect(),
        _ => {
            let cov = render::coverage(plan);
            (0..h).map(|y| cov.done[y * w..(y + 1) * w].iter().filter(|&&d| d == 0).count() as f64).collect()
        }
    };
    balanced(&weight, p)
}

/// Contiguous ranges of rows with about equal total weight (a row goes to the side that holds
/// the larger half of it); equal counts when nothing weighs.
fn balanced(weight: &[f64], p: usize) -> Vec<Range<usize>> {
    let h = weight.len();
    let total: f64 = weight.iter().sum();
    if !(total > 0.0 && total.is_finite()) {
        return (0..p).map(|q| split(h, p, q)).collect();
    }
    let mut cuts = vec![0usize; p + 1];
    cuts[p] = h;
    let (mut acc, mut y) = (0.0f64, 0usize);
    for q in 1..p {
        let target = total * q as f64 / p as f64;
        while y < h && acc + 0.5 * weight[y] <= target {
            acc += weight[y];
            y += 1;
        }
        cuts[q] = y;
    }
    (0..p).map(|q| cuts[q]..cuts[q + 1]).collect()
}

/// Slices crossed inside the volume's box by the rays of image row y, plus one per pixel.
fn exact_row_work(plan: &RenderPlan, y: usize) -> f64 {
    let Some(rays) = plan.rays() else { return 0.0 };
    let g = plan.geom();
    let kk = plan.perm()[2];
    let per_k = plan.k_stage().k_pad() as f64 / plan.k_stage().n_k() as f64;
    let yc = y as f64 + 0.5;
    let mut sum = 0.0;
    for x in 0..rays.width {
        let xc = x as f64 + 0.5;
        let (o, d) = (rays.origin_at(xc, yc), rays.dir_at(xc, yc));
        let (mut t0, mut t1) = (if rays.perspective { 0.0 } else { f64::NEG_INFINITY }, f64::INFINITY);
        for a in 0..3 {
            let (lo, hi) = (g.border[a] as f64, (g.border[a] + g.dims_orig[a]) as f64 - 1.0);
            if d[a].abs() < 1e-300 {
                if o[a] < lo || o[a] > hi {
                    t1 = f64::NEG_INFINITY;
                }
            } else {
                let (a0, a1) = ((lo - o[a]) / d[a], (hi - o[a]) / d[a]);
                t0 = t0.max(a0.min(a1));
                t1 = t1.min(a0.max(a1));
            }
        }
        sum += 1.0 + if t1 > t0 { (t1 - t0) * d[kk].abs() * per_k } else { 0.0 };
    }
    sum
}

/// Bytes of the K-stage output one rank's rows `rows` make (all kept slices and volumes).
fn k_rows_bytes(k: &KStage, rows: usize) -> u64 {
    bytes(&[k.h_i() as u64, rows as u64, 8, k.slice_count() as u64, k.volumes() as u64])
}

/// The bytes every rank together sends for one frame on `p` ranks with the row split `rows`,
/// K-stage bands `bands` (rank q's band rows) and `nch` accumulator channels: the K-stage output
/// (P − 1) times, the accumulator rows of ranks 1 … P − 1 once, and the status bytes of the
/// collective steps (one per message: P − 1 per rank and step; the first step also carries two
/// u64 per rank).
/// `file`: the source is a `.fvs` file (an exact function has no K stage).
pub fn predicted_bytes(
    plan: &RenderPlan,
    file: bool,
    p: usize,
    rows: &[Range<usize>],
    bands: &[usize],
    nch: usize,
) -> u64 {
    let pm = (p - 1) as u64;
    let [w, _] = plan.target_size();
    let k = plan.k_stage();
    let (mut payload, mut steps) = (0u64, 0u64);
    // A picture that shows none of the volume runs no K stage.
    if file && !render::coverage(plan).finished() {
        // the first step: two u64 per rank (rounds, band)
        payload += p as u64 * pm * 16;
        steps += 1;
        if k.slice_count() > 0 {
            let shares = (0..p).map(|q| split(k.n_j(), p, q));
            payload += pm * shares.clone().map(|s| k_rows_bytes(k, s.len())).sum::<u64>();
            // one broadcast per rank and round
            let rounds = shares.zip(bands).map(|(s, &b)| s.len().div_ceil(b.max(1))).max().unwrap_or(0);
            steps += (rounds * p) as u64;
        }
    }
    let row_bytes = (w * nch * 4) as u64;
    payload += rows.iter().skip(1).map(|r| r.len() as u64 * row_bytes).sum::<u64>();
    steps += gather_rounds(rows, w * nch * 4) as u64;
    payload + steps * p as u64 * pm
}

/// Rounds of the final gather: chunks of whole rows of at most [`GATHER_CHUNK`] bytes.
fn gather_rounds(rows: &[Range<usize>], row_bytes: usize) -> usize {
    let per = (GATHER_CHUNK / row_bytes.max(1)).max(1);
    rows.iter().skip(1).map(|r| r.len().div_ceil(per)).max().unwrap_or(0)
}

/// A step for the rank's main thread, which alone calls the communicator.
type Job = Box<dyn FnOnce(&Comm) + Send>;

/// One rank's part in the render, called from the render's pool: its collective steps go to the
/// rank's main thread as jobs and their results come back.
struct RankShare {
    jobs: Mutex<mpsc::Sender<Job>>,
    rank: usize,
    size: usize,
    rows: Range<usize>,
    mem: u64,
    threads: usize,
    /// Set once a collective step returned an error (every rank learned it at that step).
    agreed: AtomicBool,
    /// Every rank's K-stage band (rows per round), once agreed.
    bands: Mutex<Vec<usize>>,
}

impl RankShare {
    /// Runs `f` with the communicator on the main thread and waits for its result.
    fn call<R: Send + 'static>(&self, f: impl FnOnce(&Comm) -> Result<R> + Send + 'static) -> Result<R> {
        let gone = || Error::usage("dist: the rank's communicating thread ended");
        let (tx, rx) = mpsc::channel();
        let job: Job = Box::new(move |c: &Comm| {
            let _ = tx.send(f(c));
        });
        self.jobs.lock().unwrap_or_else(|e| e.into_inner()).send(job).map_err(|_| gone())?;
        let r = rx.recv().map_err(|_| gone())?;
        if r.is_err() {
            self.agreed.store(true, Ordering::SeqCst);
        }
        r
    }

    /// Ends every rank with this rank's own error at their next step (unless they know it already).
    fn fail<T>(&self, e: Error) -> Result<T> {
        if self.agreed.load(Ordering::SeqCst) {
            return Err(e);
        }
        let r = self.call(move |c| c.agree(Err(e)));
        Err(r.expect_err("a failed status never agrees"))
    }

    /// One exchange round: every rank in turn broadcasts its band (`mine`: rows j0.., the band's
    /// values) and every rank stores what it receives (`shares[r]`, `bands[r]`: rank r's rows and
    /// band, `round`: the round number).
    #[allow(clippy::too_many_arguments)]
    fn exchange(
        &self,
        k: &KStage,
        store: &mut SliceStore,
        mine: Option<(usize, usize, &[C32])>,
        round: usize,
        shares: &[Range<usize>],
        bands: &[usize],
        gather: &mut Vec<C32>,
    ) -> Result<()> {
        for r in 0..self.size {
            if r == self.rank {
                let msg = mine.map_or_else(Vec::new, |(_, _, out)| {
                    let b: &[u8] = bytemuck::cast_slice(out);
                    b.to_vec()
                });
                drop(self.call(move |c| c.broadcast(r, Ok(msg)))?);
                if let Some((j0, nb, out)) = mine {
                    scatter(k, store, j0, nb, bytemuck::cast_slice(out), gather)?;
                }
            } else {
                let got = self.call(move |c| c.broadcast(r, Ok(Vec::new())))?;
                let s = &shares[r];
                let j0 = s.start + round * bands[r];
                if j0 < s.end {
                    let nb = (j0 + bands[r]).min(s.end) - j0;
                    scatter(k, store, j0, nb, &got, gather)?;
                } else if !got.is_empty() {
                    return Err(Error::usage(format!("dist: rank {r} sent K-stage rows after its last band")));
                }
            }
        }
        Ok(())
    }

    fn k_stage_inner(&self, fvs: &Fvs, k: &KStage, scratch: &Path, pb: &indicatif::ProgressBar) -> Result<SliceStore> {
        let (p, me) = (self.size, self.rank);
        let shares: Vec<Range<usize>> = (0..p).map(|q| split(k.n_j(), p, q)).collect();
        let band = (k.band() / 3).max(1);
        // This rank's preparations, then every rank's status, rounds and band in one step.
        let used = k.slice_count();
        let local = exchange_phase(fvs, k, band, self.threads).check(self.mem).and_then(|()| {
            SliceStore::new(k.volumes(), k.slice_elems(), k.first(), used, k.in_ram() || used == 0, scratch)
        });
        let my_rounds = if used == 0 { 0 } else { shares[me].len().div_ceil(band) };
        let (msg, store) = match local {
            Ok(s) => (Ok([my_rounds as u64, band as u64].iter().flat_map(|v| v.to_le_bytes()).collect()), Some(s)),
            Err(e) => (Err(e), None),
        };
        let all = self.call(move |c| c.all_gather(msg))?;
        let mut store = store.expect("agreed: every rank is ready");
        let word = |v: &[u8], i: usize| -> Result<usize> {
            let b: [u8; 8] = v
                .get(8 * i..8 * i + 8)
                .and_then(|s| s.try_into().ok())
                .ok_or_else(|| Error::usage("dist: malformed K-stage agreement"))?;
            Ok(u64::from_le_bytes(b) as usize)
        };
        let mut bands = Vec::with_capacity(p);
        let mut rounds = 0;
        for v in &all {
            rounds = rounds.max(word(v, 0)?);
            bands.push(word(v, 1)?.max(1));
        }
        *self.bands.lock().unwrap_or_else(|e| e.into_inner()) = bands.clone();
        let mut round = 0usize;
        let mut gather = Vec::new();
        kpencil::run_rows(fvs, k, shares[me].clone(), band, pb, &mut |j0, nb, out| {
            self.exchange(k, &mut store, Some((j0, nb, out)), round, &shares, &bands, &mut gather)?;
            round += 1;
            Ok(())
        })?;
        while round < rounds {
            self.exchange(k, &mut store, None, round, &shares, &bands, &mut gather)?;
            round += 1;
        }
        store.seal()?;
        Ok(store)
    }
}

impl Share for RankShare {
    fn k_stage(&self, fvs: &Fvs, k: &KStage, scratch: &Path, pb: &indicatif::ProgressBar) -> Result<SliceStore> {
        match self.k_stage_inner(fvs, k, scratch, pb) {
            Ok(s) => Ok(s),
            Err(e) => self.fail(e),
        }
    }
    fn rows(&self) -> Range<usize> {
        self.rows.clone()
    }
}

/// Writes rows j0..j0+nb of every kept slice from `src` (`[row][vol][m − first][i]` as bytes) into
/// the store.
fn scatter(k: &KStage, store: &mut SliceStore, j0: usize, nb: usize, src: &[u8], gather: &mut Vec<C32>) -> Result<()> {
    let (h_i, used, nvol) = (k.h_i(), k.slice_count(), k.volumes());
    let row_len = nvol * used * h_i;
    if src.len() != nb * row_len * 8 {
        return Err(Error::usage(format!("dist: K-stage band of {} bytes, expected {}", src.len(), nb * row_len * 8)));
    }
    gather.resize(nb * h_i, C32::new(0.0, 0.0));
    for vol in 0..nvol {
        for m in k.first()..k.end() {
            let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut gather[..]);
            for r in 0..nb {
                let s = (r * row_len + (vol * used + m - k.first()) * h_i) * 8;
                dst[r * h_i * 8..(r + 1) * h_i * 8].copy_from_slice(&src[s..s + h_i * 8]);
            }
            store.write(vol, m, j0 * h_i, gather)?;
        }
    }
    Ok(())
}

/// The memory of the distributed K stage with bands of `band` rows: the slice store when in RAM,
/// the band's boxes read, and three bands of resampled pencils (computed, sent, received).
fn exchange_phase(fvs: &Fvs, k: &KStage, band: usize, threads: usize) -> Phase {
    let h = fvs.header();
    let mut p = Phase::new("K stage, distributed (bands exchanged between ranks)");
    if k.in_ram() {
        p.add("slice store (K-stage output in RAM)", k.store_bytes());
    }
    let boxes: u64 = k
        .band_boxes(h.half_dims(), h.tile, 0, band.min(k.n_j()))
        .iter()
        .map(|(_, lo, hi)| bytes(&[(hi[0] - lo[0]) as u64, (hi[1] - lo[1]) as u64, (hi[2] - lo[2]) as u64, 8]))
        .sum();
    p.add(format!("boxes of {band} rows read from the file"), boxes);
    p.add("resampled pencils of a band: computed, sent, received", k_rows_bytes(k, band).saturating_mul(3));
    p.add("band rows gathered for the store", bytes(&[k.h_i() as u64, band as u64, 8]));
    if !k.in_ram() {
        p.add(
            "scratch-file blocks (each slice's partial block, aligned staging)",
            SliceStore::file_overhead_bytes(k.volumes(), k.slice_count(), k.slice_elems(), k.h_i() * band),
        );
    }
    let block = 2 + 2 * kpencil::PENCIL_BLOCK as u64;
    p.add("pencil FFT scratch", bytes(&[k.k_pad().max(k.n_k()) as u64, 8, block, threads as u64]));
    p
}

/// Renders one frame on every rank of `comm` (see the module doc); rank 0 calls `deliver` with
/// the picture. Every rank returns the same outcome.
pub fn render_frame(
    comm: &Comm,
    plan: &RenderPlan,
    input: Input,
    look: &Appearance,
    quiet: bool,
    deliver: &mut dyn FnMut(Planes) -> Result<()>,
) -> Result<FrameReport> {
    let (p, me) = (comm.size(), comm.rank());
    let rows = row_split(plan, p);
    let sent0 = comm.bytes_sent();
    let (tx, rx) = mpsc::channel::<Job>();
    let share = RankShare {
        jobs: Mutex::new(tx),
        rank: me,
        size: p,
        rows: rows[me].clone(),
        mem: plan.mem(),
        threads: plan.threads(),
        agreed: AtomicBool::new(false),
        bands: Mutex::new(vec![1; p]),
    };
    let (result, agreed, bands) = std::thread::scope(|s| {
        let worker = s.spawn(move || {
            let r = render::accumulate(plan, input, look, quiet, Some(&share));
            let bands = share.bands.lock().unwrap_or_else(|e| e.into_inner()).clone();
            (r, share.agreed.load(Ordering::SeqCst), bands)
            // `share` (the jobs' sender) drops here: the loop below ends
        });
        for job in rx.iter() {
            job(comm);
        }
        worker.join().unwrap_or_else(|e| std::panic::resume_unwind(e))
    });
    let (mut acc, comp, report) = match result {
        Ok(v) => v,
        Err(e) if agreed => return Err(e),
        Err(e) => return Err(comm.agree(Err(e)).expect_err("a failed status never agrees")),
    };
    // Rank 0 gathers the rows of the others, a chunk of whole rows at a time.
    let [w, _] = plan.target_size();
    let nch = comp.nch;
    let row_f32 = w * nch;
    let per = (GATHER_CHUNK / (row_f32 * 4).max(1)).max(1);
    let chunk = |q: usize, k: usize| -> Range<usize> {
        let r = &rows[q];
        let a = (r.start + k * per).min(r.end);
        a..(a + per).min(r.end)
    };
    let mut status: Result<()> = Ok(());
    for k in 0..gather_rounds(&rows, row_f32 * 4) {
        let mine = match std::mem::replace(&mut status, Ok(())) {
            Err(e) => Err(e),
            Ok(()) if me == 0 => Ok(Vec::new()),
            Ok(()) => {
                let c = chunk(me, k);
                let b: &[u8] = bytemuck::cast_slice(&acc[c.start * row_f32..c.end * row_f32]);
                Ok(b.to_vec())
            }
        };
        let acc = &mut acc;
        status = comm.gather_ordered(0, mine, &mut |q, b| {
            if q == 0 {
                return Ok(());
            }
            let c = chunk(q, k);
            let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut acc[c.start * row_f32..c.end * row_f32]);
            if b.len() != dst.len() {
                return Err(Error::usage(format!(
                    "dist: rank {q} sent {} bytes of accumulator rows {c:?}, expected {}",
                    b.len(),
                    dst.len()
                )));
            }
            dst.copy_from_slice(&b);
            Ok(())
        })?;
    }
    let sent = comm.bytes_sent() - sent0;
    if me == 0 && status.is_ok() {
        let img = render::finish(plan, &comp, acc);
        status = deliver(img);
    } else {
        drop(acc);
    }
    // The last step: every rank's outcome (rank 0's gather and delivery) and bytes sent.
    let all = comm.all_gather(status.map(|()| sent.to_le_bytes().to_vec()))?;
    let bytes_sent =
        all.iter().map(|v| v.get(..8).and_then(|b| b.try_into().ok()).map_or(0, u64::from_le_bytes)).collect();
    Ok(FrameReport {
        report,
        bytes_predicted: predicted_bytes(plan, matches!(input, Input::File { .. }), p, &rows, &bands, nch),
        rows,
        bytes_sent,
    })
}
