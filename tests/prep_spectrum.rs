//! fv-prep against mathematics: the file's half-spectrum (plus the mean's DC term) must equal the
//! naive f64 DFT (`spectral::naive`, direct sums) of the same bordered, padded, filled, windowed
//! volume, built here from the fill's definition (docs/FORMAT.md), and the inverse transform of the
//! file must reproduce the input voxels. Inputs come through `volume::mem::MemVolume`.

use fv::prep::{self, BorderFill, NonFinite, PrepOptions, PrepPlan};
use fv::spectral::{naive, signed_freq, window_factor, Window};
use fv::store::Fvs;
use fv::volume::mem::MemVolume;
use fv::volume::{Dtype, VolumeMeta};
use fv::{Error, C32, C64};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

fn random_volume(dims: [usize; 3], seed: u64, offset: f32) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..dims.iter().product::<usize>()).map(|_| offset + rng.gen_range(-1.0f32..1.0)).collect()
}

fn reader(dims: [usize; 3], data: Vec<f32>) -> MemVolume {
    MemVolume {
        meta: VolumeMeta { dims, spacing: [1.0, 1.5, 2.0], dtype: Dtype::F32, source: PathBuf::from("mem") },
        data,
    }
}

/// The C^∞ step of the fill definition (docs/FORMAT.md): e^{−1/τ} / (e^{−1/τ} + e^{−1/(1−τ)}).
fn step(tau: f64) -> f64 {
    let (a, b) = ((-1.0 / tau).exp(), (-1.0 / (1.0 - tau)).exp());
    a / (a + b)
}

/// The continuation of a face to distance t from its sample f[0], by Newton's backward
/// differences of f[0], f[1], … (the face first, then inwards) up to order q − 1.
fn continue_face(f: &[f64], q: usize, t: f64) -> f64 {
    let mut v = f[0];
    if q >= 2 {
        v += t * (f[0] - f[1]);
    }
    if q >= 3 {
        v += t * (t + 1.0) / 2.0 * (f[0] - 2.0 * f[1] + f[2]);
    }
    v
}

/// [`fill_line`] of an axis (0 = x, 1 = y, 2 = z): `predict` on x and y continues the line by
/// `fv::prep::fill::continue_face` (the predictor, tested against mathematics in its unit tests)
/// e = min(4, (G − 8)/2, border) samples beyond each face, stored as f32, then fills the rest as
/// `slope` of the continued line; on z it is `slope`.
fn fill_axis(x: &[f64], off: usize, len: usize, fill: BorderFill, axis: usize) -> Vec<f64> {
    use fv::prep::fill::{continue_face, PREDICT_CLOSURE, PREDICT_EXTEND, PREDICT_FIT, PREDICT_ORDER};
    if fill != BorderFill::Predict {
        return fill_line(x, off, len, fill);
    }
    let n = x.len();
    let e = PREDICT_EXTEND.min((len - n).saturating_sub(PREDICT_CLOSURE) / 2).min(off).min(len - off - n);
    if axis == 2 || e == 0 {
        return fill_line(x, off, len, BorderFill::Slope);
    }
    let l = PREDICT_FIT.min(n);
    let (mut hi, mut lo) = (vec![0.0; e], vec![0.0; e]);
    continue_face(&x[n - l..], PREDICT_ORDER, &mut hi);
    let rev: Vec<f64> = x[..l].iter().rev().copied().collect();
    continue_face(&rev, PREDICT_ORDER, &mut lo);
    let f32r = |v: &f64| *v as f32 as f64;
    let ext: Vec<f64> = lo.iter().rev().map(f32r).chain(x.iter().copied()).chain(hi.iter().map(f32r)).collect();
    fill_line(&ext, off - e, len, BorderFill::Slope)
}

/// One stored line of length `len` with the input `x` at `off` and the gap filled by definition:
/// gap sample t (1..=G after the last input sample, G = len − n) is (1 − S)·(high face continued by
/// t) + S·(low face continued by G + 1 − t), S = step(t / (G + 1)); zeros for the zero fill.
fn fill_line(x: &[f64], off: usize, len: usize, fill: BorderFill) -> Vec<f64> {
    let n = x.len();
    let mut out = vec![0.0; len];
    out[off..off + n].copy_from_slice(x);
    let q = fill.taps().min(n);
    if q == 0 {
        return out;
    }
    let hi: Vec<f64> = (0..q).map(|j| x[n - 1 - j]).collect();
    let lo: Vec<f64> = (0..q).map(|j| x[j]).collect();
    let g = len - n;
    for t in 1..=g {
        let s = step(t as f64 / (g + 1) as f64);
        let v = (1.0 - s) * continue_face(&hi, q, t as f64) + s * continue_face(&lo, q, (g + 1 - t) as f64);
        out[(off + n - 1 + t) % len] = v;
    }
    out
}

/// A filled sample as the next axis's fill reads it: `predict` fills in space and stores the x- and
/// y-filled planes as f32 before the next axis is filled (its predictor sees those values); the
/// linear fills are exact in f64 here.
fn stored(v: f64, fill: BorderFill) -> f64 {
    if fill == BorderFill::Predict {
        v as f32 as f64
    } else {
        v
    }
}

/// The stored (bordered, padded, filled) volume of the plan in f64, x fastest: the input placed at
/// the border offset, then the gap of every line filled along x, then y, then z.
fn padded(plan: &PrepPlan, data: &[f32]) -> Vec<f64> {
    let d = plan.dims;
    let o = plan.dims_orig;
    let b = plan.border;
    let mut v = vec![0f64; d.iter().product()];
    let idx = |x: usize, y: usize, z: usize| x + d[0] * (y + d[1] * z);
    for z in 0..o[2] {
        for y in 0..o[1] {
            let row: Vec<f64> = (0..o[0]).map(|x| data[x + o[0] * (y + o[1] * z)] as f64).collect();
            for (x, val) in fill_axis(&row, b[0], d[0], plan.fill, 0).into_iter().enumerate() {
                v[idx(x, y + b[1], z + b[2])] = stored(val, plan.fill);
            }
        }
    }
    for z in b[2]..b[2] + o[2] {
        for x in 0..d[0] {
            let line: Vec<f64> = (b[1]..b[1] + o[1]).map(|y| v[idx(x, y, z)]).collect();
            for (y, val) in fill_axis(&line, b[1], d[1], plan.fill, 1).into_iter().enumerate() {
                v[idx(x, y, z)] = stored(val, plan.fill);
            }
        }
    }
    for y in 0..d[1] {
        for x in 0..d[0] {
            let line: Vec<f64> = (b[2]..b[2] + o[2]).map(|z| v[idx(x, y, z)]).collect();
            for (z, val) in fill_axis(&line, b[2], d[2], plan.fill, 2).into_iter().enumerate() {
                v[idx(x, y, z)] = val;
            }
        }
    }
    v
}

/// Inverse 3D DFT (unnormalised) by naive sums: conj(DFT(conj X)).
fn idft3(x: &[C64], d: [usize; 3]) -> Vec<C64> {
    let c: Vec<C64> = x.iter().map(|v| v.conj()).collect();
    naive::dft_nd(&c, &d).into_iter().map(|v| v.conj()).collect()
}

/// Reference full spectrum of the stored volume (naive separable DFT, f64), windowed.
fn reference(plan: &PrepPlan, data: &[f32]) -> Vec<C64> {
    let d = plan.dims;
    let mut f = naive::rdft3(&padded(plan, data), d);
    for kz in 0..d[2] {
        for ky in 0..d[1] {
            for kx in 0..d[0] {
                let w = window_factor(plan.window, signed_freq(kx, d[0]), d[0])
                    * window_factor(plan.window, signed_freq(ky, d[1]), d[1])
                    * window_factor(plan.window, signed_freq(kz, d[2]), d[2]);
                f[kx + d[0] * (ky + d[1] * kz)] *= w;
            }
        }
    }
    f
}

/// Whole half-spectrum from the file, with the mean's DC contribution added back.
fn file_half(fvs: &Fvs) -> Vec<C64> {
    let h = fvs.header().half_dims();
    let mut out = vec![C32::new(0.0, 0.0); h.iter().product()];
    fvs.read_box([0; 3], h, &mut out).unwrap();
    let mut r: Vec<C64> = out.iter().map(|c| C64::new(c.re as f64, c.im as f64)).collect();
    let n: f64 = fvs.header().dims.iter().map(|&d| d as f64).product();
    r[0] += fvs.header().mean * n;
    r
}

fn run_case(
    dims: [usize; 3],
    border: usize,
    fill: BorderFill,
    window: Window,
    mem: Option<u64>,
    seed: u64,
) -> PrepPlan {
    run_case_bz(dims, border, fill, window, mem, None, seed)
}

fn run_case_bz(
    dims: [usize; 3],
    border: usize,
    fill: BorderFill,
    window: Window,
    mem: Option<u64>,
    max_bz: Option<usize>,
    seed: u64,
) -> PrepPlan {
    let data = random_volume(dims, seed, 10.0);
    let mut opts = PrepOptions { border, fill, window, threads: 2, max_slab_planes: max_bz, ..Default::default() };
    if let Some(m) = mem {
        opts.mem = m;
    }
    let plan = PrepPlan::new(&reader(dims, data.clone()).meta, &opts).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.fvs");
    let rep = prep::run(&mut reader(dims, data.clone()), &plan, &out, true).unwrap();
    assert_eq!(rep.nonfinite_replaced, 0);
    let fvs = Fvs::open(&out).unwrap();
    let hd = fvs.header();
    assert_eq!(hd.dims_orig, dims);
    assert_eq!(hd.dims, plan.dims);
    assert_eq!(hd.fill, fill);
    assert_eq!(hd.half_dims(), [plan.dims[0] / 2 + 1, plan.dims[1], plan.dims[2]]);
    for a in 0..3 {
        assert!(plan.dims[a] >= 3 && plan.dims[a] >= dims[a] + 2 * border);
        assert!(fv::spectral::is_smooth(plan.dims[a]));
    }
    let got = file_half(&fvs);
    let want = reference(&plan, &data);
    let d = plan.dims;
    let h = hd.half_dims();
    let (mut maxref, mut maxdiff) = (0f64, 0f64);
    for kz in 0..d[2] {
        for ky in 0..d[1] {
            for kx in 0..h[0] {
                let w = want[kx + d[0] * (ky + d[1] * kz)];
                let g = got[kx + h[0] * (ky + h[1] * kz)];
                maxref = maxref.max(w.norm());
                maxdiff = maxdiff.max((w - g).norm());
            }
        }
    }
    // Float32 rounding; `curvature` continues white noise with weights up to ±90 (noise gain 77 on
    // long gaps, docs/BENCHMARKS.md), which the stored spectrum's rounding follows.
    let tol = if fill == BorderFill::Curvature { 1e-4 } else { 1e-5 };
    let rel = maxdiff / maxref;
    eprintln!("dims {dims:?} border {border} {fill:?} window {window:?}: spectrum vs naive DFT, max relative error {rel:.2e} (bound {tol:.0e})");
    assert!(rel < tol, "dims {dims:?} border {border} {fill:?} window {window:?} mem {mem:?}: rel err {rel:e}");
    // The inverse transform of the file reproduces the input (window off only).
    if window == Window::None {
        let mut full = vec![C64::new(0.0, 0.0); d.iter().product()];
        for kz in 0..d[2] {
            for ky in 0..d[1] {
                for kx in 0..d[0] {
                    full[kx + d[0] * (ky + d[1] * kz)] = if kx < h[0] {
                        got[kx + h[0] * (ky + h[1] * kz)]
                    } else {
                        let (mx, my, mz) = (d[0] - kx, (d[1] - ky) % d[1], (d[2] - kz) % d[2]);
                        got[mx + h[0] * (my + h[1] * mz)].conj()
                    };
                }
            }
        }
        let inv = idft3(&full, d);
        let n = d.iter().product::<usize>() as f64;
        let b = plan.border;
        let (mut e2, mut v2) = (0f64, 0f64);
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let v = data[x + dims[0] * (y + dims[1] * z)] as f64;
                    let r = inv[(x + b[0]) + d[0] * ((y + b[1]) + d[1] * (z + b[2]))].re / n;
                    e2 += (r - v).powi(2);
                    v2 += v * v;
                }
            }
        }
        let rms = (e2 / v2).sqrt();
        eprintln!("dims {dims:?} {fill:?}: inverse of the file vs the input, relative RMS {rms:.2e} (bound {tol:.0e})");
        assert!(rms < tol, "dims {dims:?} {fill:?}: inverse relative RMS {rms:e}");
    }
    plan
}

const SIZES: [[usize; 3]; 5] = [[1, 1, 1], [2, 3, 5], [7, 4, 1], [13, 11, 6], [16, 9, 17]];

#[test]
fn spectrum_matches_naive_dft_all_sizes_borders_windows() {
    for (i, &dims) in SIZES.iter().enumerate() {
        for border in [0, 1] {
            for window in [Window::None, Window::Hamming, Window::Hann] {
                run_case(dims, border, BorderFill::Zero, window, None, 100 + i as u64);
            }
        }
    }
}

#[test]
fn every_fill_matches_its_definition_all_sizes() {
    for (i, &dims) in SIZES.iter().enumerate() {
        for fill in BorderFill::ALL {
            for (border, window) in [(1, Window::None), (3, Window::Hamming), (4, Window::None)] {
                run_case(dims, border, fill, window, None, 300 + i as u64);
            }
        }
        // `predict` continues lines only where the gap leaves 8 to close: its default border 8.
        for window in [Window::None, Window::Hann] {
            run_case(dims, 8, BorderFill::Predict, window, None, 400 + i as u64);
        }
    }
}

#[test]
fn tiny_budget_forces_many_slabs_and_tiles() {
    for (i, &dims) in SIZES.iter().enumerate() {
        let meta = reader(dims, vec![]).meta;
        // The smallest budget the planner accepts, found through its own budget error.
        let need = match PrepPlan::new(&meta, &PrepOptions { mem: 1, threads: 2, ..Default::default() }) {
            Err(Error::Budget { need, .. }) => need,
            other => panic!("expected a budget error, got {other:?}"),
        };
        assert!(matches!(
            PrepPlan::new(&meta, &PrepOptions { mem: need - 1, threads: 2, ..Default::default() }),
            Err(Error::Budget { .. })
        ));
        let plan = PrepPlan::new(&meta, &PrepOptions { mem: need, threads: 2, ..Default::default() }).unwrap();
        assert!(plan.mem_pass.iter().all(|&m| m <= need));
        // At the minimum the pass-2 columns shrink to single pencils.
        assert_eq!(&plan.tile[..2], &[1, 1], "{plan}");
        let got = run_case_bz(dims, 1, BorderFill::Zero, Window::Hamming, Some(need), Some(1), 200 + i as u64);
        assert_eq!(got.slab_planes, 1);
        assert_eq!(got.n_slabs, got.dims[2]);
    }
}

#[test]
fn forced_small_tiles_and_slabs() {
    let dims = [13, 11, 6];
    let data = random_volume(dims, 7, -3.0);
    for (tile, bz) in [([1, 1, 1], 1), ([2, 3, 4], 2), ([3, 5, 2], 3), ([64, 64, 64], 100)] {
        let opts = PrepOptions {
            fill: BorderFill::Slope,
            tile: Some(tile),
            max_slab_planes: Some(bz),
            threads: 2,
            window: Window::Hann,
            ..Default::default()
        };
        let plan = PrepPlan::new(&reader(dims, data.clone()).meta, &opts).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.fvs");
        prep::run(&mut reader(dims, data.clone()), &plan, &out, true).unwrap();
        let fvs = Fvs::open(&out).unwrap();
        let got = file_half(&fvs);
        let want = reference(&plan, &data);
        let (d, h) = (plan.dims, fvs.header().half_dims());
        let mut worst = 0f64;
        let mut maxref = 0f64;
        for kz in 0..d[2] {
            for ky in 0..d[1] {
                for kx in 0..h[0] {
                    let w = want[kx + d[0] * (ky + d[1] * kz)];
                    maxref = maxref.max(w.norm());
                    worst = worst.max((w - got[kx + h[0] * (ky + h[1] * kz)]).norm());
                }
            }
        }
        assert!(worst / maxref < 1e-5, "tile {tile:?} bz {bz}: {:e}", worst / maxref);
        // Only the produced file remains: the scratch file is gone.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}

#[test]
fn bigger_volume_against_the_naive_dft() {
    run_case([40, 33, 27], 1, BorderFill::Zero, Window::None, None, 5);
    run_case([40, 33, 27], 2, BorderFill::Zero, Window::Hamming, Some(30 << 20), 6);
    run_case([40, 33, 27], 4, BorderFill::Slope, Window::None, Some(30 << 20), 7);
}

#[test]
fn nonfinite_voxels_error_or_zero() {
    let dims = [5, 4, 3];
    let mut data = random_volume(dims, 3, 1.0);
    data[2 + 5 * (1 + 4 * 2)] = f32::NAN;
    data[4] = f32::INFINITY;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.fvs");
    let plan = PrepPlan::new(&reader(dims, data.clone()).meta, &PrepOptions::default()).unwrap();
    let err = prep::run(&mut reader(dims, data.clone()), &plan, &out, true).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("(4, 0, 0)"), "{msg}");
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    let opts = PrepOptions { nonfinite: NonFinite::Zero, ..Default::default() };
    let plan = PrepPlan::new(&reader(dims, data.clone()).meta, &opts).unwrap();
    let rep = prep::run(&mut reader(dims, data.clone()), &plan, &out, true).unwrap();
    assert_eq!(rep.nonfinite_replaced, 2);
    let fvs = Fvs::open(&out).unwrap();
    assert_eq!(fvs.header().nonfinite_replaced, 2);
    let mut clean = data.clone();
    clean.iter_mut().filter(|v| !v.is_finite()).for_each(|v| *v = 0.0);
    let got = file_half(&fvs);
    let want = reference(&plan, &clean);
    let d = plan.dims;
    let h = fvs.header().half_dims();
    for kz in 0..d[2] {
        for ky in 0..d[1] {
            for kx in 0..h[0] {
                let diff = (want[kx + d[0] * (ky + d[1] * kz)] - got[kx + h[0] * (ky + h[1] * kz)]).norm();
                assert!(diff < 1e-4 * want[0].norm());
            }
        }
    }
}
