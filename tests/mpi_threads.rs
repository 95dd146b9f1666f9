//! The distributed algorithms on P ranks run as threads of this process (`dist::threads`), against
//! the one-process path: the same `.fvs` bytes for P = 1, 2, 3 (odd, even and prime sizes, a
//! window, compression, tiny slabs that force many exchange rounds), one clear error on every rank
//! when one rank's planes are bad, and nothing left at the output. The same code runs over MPI in
//! `tests/mpi_launch.rs` (feature `mpi`).

use fv::dist::{self, Comm};
use fv::prep::{self, dist::DistPrepPlan, BorderFill, PrepOptions, PrepPlan};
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
        // The default is the predicting fill (made in space per plane, its mean summed from the
        // filled planes); the zero border and the widest linear fill (taps of 3 planes per face, on
        // the first and last ranks) too.
        ([13, 7, 11], PrepOptions { threads: 1, fill: BorderFill::Zero, border: 1, ..Default::default() }),
        (
            [9, 11, 10],
            PrepOptions {
                threads: 2,
                fill: BorderFill::Curvature,
                border: 2,
                max_slab_planes: Some(3),
                ..Default::default()
            },
        ),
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
    // 1 MiB above the planned base (code, threads, allocator): small slabs.
    for mem in [64u64 << 20, fv::budget::BASE_BYTES + (1 << 20)] {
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

// ---- one frame on P ranks (fv::render::dist) -------------------------------------------------

/// fv-render's arguments as the binary parses them.
#[derive(clap::Parser, Debug)]
#[command(name = "fv-render")]
struct RenderCli {
    #[command(flatten)]
    args: fv::batch::RenderArgs,
}

fn render_config(args: &[String]) -> fv::Result<fv::batch::RenderConfig> {
    use clap::Parser;
    let cli = RenderCli::try_parse_from(std::iter::once("fv-render".to_string()).chain(args.iter().cloned()))
        .map_err(|e| fv::Error::usage(e.to_string()))?;
    fv::batch::RenderConfig::new(cli.args)
}

/// A smooth blob on a CT-like offset with a little noise: opaque cores (early termination), iso
/// crossings and transparent margins.
fn blob(dims: [usize; 3], seed: u64) -> MemVolume {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut data = Vec::with_capacity(dims.iter().product());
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
                data.push((1000.0 + 1000.0 * (-r2 / 0.05).exp() + rng.gen_range(-5.0..5.0)) as f32);
            }
        }
    }
    MemVolume {
        meta: VolumeMeta { dims, spacing: [1.0, 1.25, 0.75], dtype: Dtype::F32, source: PathBuf::from("memory") },
        data,
    }
}

fn prep_file(vol: &MemVolume, out: &Path) {
    one_process(vol, &PrepOptions { threads: 1, ..Default::default() }, out);
}

/// Every channel's bits, with the size and names.
fn bits(img: &fv::render::film::Planes) -> (usize, usize, Vec<String>, Vec<Vec<u32>>) {
    (img.w, img.h, img.names.clone(), img.ch.iter().map(|c| c.iter().map(|v| v.to_bits()).collect()).collect())
}

/// The picture of `args` in one process, and on P ranks as threads (with each rank's report).
fn one_and_distributed(
    args: &[String],
    p: usize,
) -> (fv::render::film::Planes, Vec<fv::Result<(Option<fv::render::film::Planes>, fv::render::dist::FrameReport)>>) {
    let config = render_config(args).unwrap();
    let batch = fv::batch::Batch::open(config, &Comm::local()).unwrap();
    assert_eq!(batch.len(), 1);
    let (want, _) = fv::util::thread_pool(batch.plans[0].threads()).unwrap().install(|| batch.render(0)).unwrap();
    let got = dist::threads::run(p, |comm: &Comm| {
        let batch = fv::batch::Batch::open(render_config(args)?, comm)?;
        let look = batch.appearance(0)?;
        let scratch = batch.config.settings.scratch.clone().unwrap_or_else(std::env::temp_dir);
        let input = match &batch.source {
            fv::batch::Source::File(f) => fv::render::Input::File { fvs: f, scratch: &scratch },
            fv::batch::Source::Field(field) => {
                fv::render::Input::Field { field: field.as_ref(), range: batch.value_range }
            }
        };
        let mut img = None;
        let rep = fv::render::dist::render_frame(comm, &batch.plans[0], input, &look, true, &mut |i| {
            img = Some(i);
            Ok(())
        })?;
        Ok((img, rep))
    });
    (want, got)
}

#[test]
fn one_frame_on_p_ranks_is_byte_identical_to_one_process() {
    let d = tempfile::tempdir().unwrap();
    let fvs = d.path().join("blob.fvs");
    prep_file(&blob([26, 22, 19], 5), &fvs);
    // big enough that a small budget puts the K-stage output in a scratch file
    let big = d.path().join("big.fvs");
    prep_file(&blob([64, 64, 64], 7), &big);
    let scratch = d.path().join("scratch");
    std::fs::create_dir(&scratch).unwrap();
    let base = |file: &Path, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [file.to_str().unwrap(), "-o", "unused.exr", "--threads", "1", "-q", "--scratch"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.push(scratch.display().to_string());
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let cases: Vec<(&str, Vec<&str>)> = vec![
        ("iso", vec!["--iso", "1500", "--view-dir", "1,0.5,0.3", "--aov", "normal,depth"]),
        // a small budget: the K-stage output in a scratch file, bands of 5 rows, 7 exchange rounds
        ("small budget", vec!["--mem", "27M", "--iso", "1500", "--view-dir", "0.2,1,0.4"]),
        ("dvr shaded", vec!["--tf", "ct-bone", "--shading", "on", "--azimuth", "30", "--elevation", "20"]),
        ("window", vec!["--zoom", "3", "--size", "40x30", "--center", "12,9,8", "--shading", "on"]),
        ("spatial", vec!["--resample", "catmull-rom", "--iso", "1500", "--azimuth", "70"]),
        ("4ef dvr", vec!["--warp", "4ef", "--shading", "on", "--aov", "normal,depth", "--azimuth", "15"]),
        (
            "4ef iso window",
            vec!["--warp", "4ef", "--iso", "1400", "--zoom", "2.5", "--size", "36x28", "--center", "10,10,9"],
        ),
        ("4ef spatial", vec!["--warp", "4ef", "--resample", "cubic-4ef", "--elevation", "40"]),
        ("perspective", vec!["--perspective", "40", "--shading", "on", "--azimuth", "200"]),
        // nothing of the volume in the picture: no K stage, only the gather
        ("nothing visible", vec!["--center", "500,500,500", "--size", "20x16"]),
        // an exact function: no K stage, every rank evaluates its rows' samples
        ("analytic", vec!["--iso", "0.5", "--view-dir", "1,1,1", "--zoom", "2"]),
    ];
    for (name, extra) in &cases {
        let args = match *name {
            "analytic" => ["--analytic", "marschner-lobb", "-o", "unused.exr", "--threads", "1", "-q"]
                .iter()
                .chain(extra)
                .map(|s| s.to_string())
                .collect(),
            "small budget" => base(&big, extra),
            _ => base(&fvs, extra),
        };
        if *name == "small budget" {
            let b = fv::batch::Batch::open(render_config(&args).unwrap(), &Comm::local()).unwrap();
            assert!(!b.plans[0].k_stage().in_ram(), "the K-stage output goes to a scratch file");
        }
        for p in 1..=3 {
            let (want, got) = one_and_distributed(&args, p);
            let mut reports = Vec::new();
            for (q, r) in got.into_iter().enumerate() {
                let (img, rep) = r.unwrap_or_else(|e| panic!("{name}, P = {p}, rank {q}: {e}"));
                assert_eq!(img.is_some(), q == 0, "{name}: only rank 0 has the picture");
                if let Some(img) = img {
                    assert!(bits(&img) == bits(&want), "{name}: P = {p} differs from one process");
                }
                reports.push(rep);
            }
            let r0 = &reports[0];
            assert_eq!(r0.rows.len(), p);
            assert_eq!(r0.rows[0].start, 0);
            assert_eq!(r0.rows[p - 1].end, *r0.rows.iter().map(|r| &r.end).max().unwrap());
            let sent: u64 = r0.bytes_sent.iter().sum();
            assert_eq!(sent, r0.bytes_predicted, "{name}, P = {p}: bytes sent {:?}", r0.bytes_sent);
            if p == 1 {
                assert_eq!(sent, 0);
            }
        }
    }
    assert_eq!(std::fs::read_dir(&scratch).unwrap().count(), 0, "scratch left");
}

#[test]
fn one_frame_on_p_ranks_with_a_corrupt_tile_fails_every_rank_with_one_error() {
    let d = tempfile::tempdir().unwrap();
    let fvs = d.path().join("blob.fvs");
    prep_file(&blob([20, 18, 16], 6), &fvs);
    // A flipped byte inside the last tile: its checksum no longer matches.
    let mut b = std::fs::read(&fvs).unwrap();
    let n = b.len();
    b[n - 100] ^= 0x40;
    let bad = d.path().join("bad.fvs");
    std::fs::write(&bad, &b).unwrap();
    let args: Vec<String> =
        [bad.to_str().unwrap(), "-o", "unused.png", "--threads", "1", "-q"].iter().map(|s| s.to_string()).collect();
    for p in [2, 3] {
        let got = {
            dist::threads::run(p, |comm: &Comm| {
                let batch = fv::batch::Batch::open(render_config(&args)?, comm)?;
                let mut delivered = false;
                let look = batch.appearance(0)?;
                let scratch = std::env::temp_dir();
                let fv::batch::Source::File(f) = &batch.source else { unreachable!() };
                let input = fv::render::Input::File { fvs: f, scratch: &scratch };
                let r = fv::render::dist::render_frame(comm, &batch.plans[0], input, &look, true, &mut |_| {
                    delivered = true;
                    Ok(())
                });
                r.map(|_| delivered)
            })
        };
        let errs: Vec<fv::Error> = got.into_iter().map(|r| r.expect_err("every rank fails")).collect();
        let own: Vec<usize> = (0..p).filter(|&q| !matches!(errs[q], fv::Error::Rank { .. })).collect();
        assert!(!own.is_empty() && own.len() < p, "the ranks that read the bad tile: {errs:?}");
        for (q, e) in errs.iter().enumerate() {
            assert!(e.to_string().contains("checksum"), "rank {q}: {e}");
            assert_eq!(e.exit_code(), 3, "rank {q}: {e}");
        }
    }
}
