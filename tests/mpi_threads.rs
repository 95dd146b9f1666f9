//! The distributed algorithms on P ranks run as threads of this process (`dist::threads`), against
//! the one-process path: the same `.fvs` bytes for P = 1, 2, 3 (odd, even and prime sizes, a
//! window, compression, tiny slabs that force many exchange rounds), one clear error on every rank
//! when one rank's planes are bad, and nothing left at the output. The same code runs over MPI in
//! `tests/mpi_launch.rs` (feature `mpi`).

use fv::dist::{self, Comm};
use fv::prep::{self, dist::DistPrepPlan, PrepOptions, PrepPlan};
use fv::spectral::Window;
use fv::volume::mem::MemVolume;
use fv::volume::{Dtype, VolumeMeta};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};

fn volume(dims: [usize; 3], seed: u64) -> MemVolume {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = dims.iter().product();
    // A large offset (as CT data has) makes the mean's summation order visible in its bits.
    let data = (0..n).map(|_| 1000.0 + rng.gen_range(-1.0f32..1.0)).collect();
    MemVolume {
        meta: VolumeMeta { dims, spacing: [1.0, 1.25, 0.75], dtype: Dtype::F32, source: PathBuf::from("memory") },
        data,
    }
}

fn one_process(vol: &MemVolume, opts: &PrepOptions, out: &Path) -> Vec<u8> {
    let mut v = MemVolume { meta: vol.meta.clone(), data: vol.data.clone() };
    let plan = PrepPlan::new(&v.meta, opts).unwrap();
    prep::run(&mut v, &plan, out, true).unwrap();
    std::fs::read(out).unwrap()
}

fn distributed(vol: &MemVolume, opts: &PrepOptions, p: usize, out: &Path) -> Vec<fv::Result<prep::PrepReport>> {
    dist::threads::run(p, |comm: &Comm| {
        let mut v = MemVolume { meta: vol.meta.clone(), data: vol.data.clone() };
        prep::dist::run(comm, &mut v, opts, out, true)
    })
}

fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

#[test]
fn distributed_prep_is_byte_identical_for_any_rank_count() {
    let d = tempfile::tempdir().unwrap();
    let cases: Vec<([usize; 3], PrepOptions)> = vec![
        ([13, 7, 11], PrepOptions { threads: 1, ..Default::default() }),
        (
            [20, 9, 17],
            PrepOptions {
                threads: 2,
                window: Window::Hamming,
                tile: Some([4, 3, 5]),
                max_slab_planes: Some(2),
                ..Default::default()
            },
        ),
        ([1, 2, 5], PrepOptions { threads: 1, border: 0, ..Default::default() }),
        ([16, 16, 6], PrepOptions { threads: 2, compression: 3, tile: Some([3, 4, 2]), ..Default::default() }),
    ];
    for (i, (dims, opts)) in cases.iter().enumerate() {
        let vol = volume(*dims, i as u64);
        let reference = one_process(&vol, opts, &d.path().join(format!("ref{i}.fvs")));
        for p in 1..=3 {
            let out = d.path().join(format!("dist{i}_{p}.fvs"));
            let reports = distributed(&vol, opts, p, &out);
            for r in &reports {
                r.as_ref().unwrap();
            }
            let bytes = std::fs::read(&out).unwrap();
            assert!(bytes == reference, "case {i} {dims:?}: P = {p} differs from one process");
            assert_eq!(reports[0].as_ref().unwrap().bytes_written, bytes.len() as u64);
            // The tiles and scratch are shared out: every rank has its part.
            let tiles: u64 = reports.iter().map(|r| r.as_ref().unwrap().tile_bytes_raw).sum();
            let half = [dims[0], dims[1], dims[2]]; // only a sanity floor: every sample stored once
            assert!(tiles >= (half.iter().product::<usize>() * 8 / 2) as u64);
        }
        assert!(leftovers(d.path()).is_empty(), "{:?}", leftovers(d.path()));
    }
}

#[test]
fn distributed_plan_splits_planes_and_fits_the_exchange_in_the_budget() {
    let vol = volume([30, 20, 40], 9);
    for mem in [64u64 << 20, 9 << 20] {
        let opts = PrepOptions { threads: 1, mem, ..Default::default() };
        let plans: Vec<DistPrepPlan> = (0..3).map(|r| DistPrepPlan::new(&vol.meta, &opts, 3, r).unwrap()).collect();
        let one = PrepPlan::new(&vol.meta, &opts).unwrap();
        let nz = one.dims[2];
        assert_eq!(plans[0].planes.start, 0);
        assert_eq!(plans[2].planes.end, nz);
        assert_eq!(plans[0].planes.end, plans[1].planes.start);
        for p in &plans {
            assert_eq!(p.base.tile, one.tile, "the file's tile shape is the one-process one");
            assert!(p.mem_pass.iter().all(|&m| m <= mem), "{:?} within {mem}", p.mem_pass);
            assert_eq!(p.rounds1, plans[0].rounds1);
        }
    }
    let tiny = PrepOptions { threads: 1, mem: 100 << 10, ..Default::default() };
    let e = DistPrepPlan::new(&vol.meta, &tiny, 2, 0).unwrap_err();
    assert_eq!(e.exit_code(), 5, "{e}");
}

#[test]
fn one_rank_with_a_bad_plane_fails_every_rank_and_leaves_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out.fvs");
    std::fs::write(&out, b"previous output").unwrap();
    let mut vol = volume([12, 10, 9], 3);
    // A NaN in the last input plane: only the last rank scans it.
    let n = vol.data.len();
    vol.data[n - 5] = f32::NAN;
    let opts = PrepOptions { threads: 1, ..Default::default() };
    for p in [2, 3] {
        let r = distributed(&vol, &opts, p, &out);
        let errs: Vec<String> = r.iter().map(|r| r.as_ref().unwrap_err().to_string()).collect();
        let last = p - 1;
        assert!(errs[last].contains("non-finite voxel"), "{errs:?}");
        for (q, e) in errs.iter().enumerate() {
            assert!(e.contains("non-finite voxel NaN at (x, y, z) = (7, 9, 8)"), "rank {q}: {e}");
            if q != last {
                assert!(e.starts_with(&format!("rank {last}: ")), "rank {q}: {e}");
            }
        }
        assert!(r.iter().all(|r| r.as_ref().unwrap_err().exit_code() == 3));
        assert_eq!(std::fs::read(&out).unwrap(), b"previous output");
        assert!(leftovers(d.path()).is_empty(), "{:?}", leftovers(d.path()));
    }
}
