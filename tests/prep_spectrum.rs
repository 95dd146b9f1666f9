//! fv-prep against mathematics: the file's half-spectrum (plus the mean's DC term) must equal a
//! reference DFT of the same bordered, padded, windowed volume, computed here in f64 (a naive
//! triple sum for tiny sizes, a naive separable DFT for small ones, rustfft f64 for a bigger one),
//! and the inverse transform of the file must reproduce the input voxels.

use fv::prep::{self, NonFinite, PrepOptions, PrepPlan};
use fv::spectral::{signed_freq, window_factor, Window};
use fv::store::Fvs;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use fv::{Error, C32, C64};
use rand::{Rng, SeedableRng};
use std::f64::consts::PI;
use std::path::PathBuf;

struct MemReader {
    meta: VolumeMeta,
    data: Vec<f32>,
}

impl PlaneReader for MemReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        let n = self.meta.dims[0] * self.meta.dims[1];
        out.copy_from_slice(&self.data[z * n..(z + 1) * n]);
        Ok(())
    }
}

fn random_volume(dims: [usize; 3], seed: u64, offset: f32) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..dims.iter().product::<usize>()).map(|_| offset + rng.gen_range(-1.0f32..1.0)).collect()
}

fn reader(dims: [usize; 3], data: Vec<f32>) -> MemReader {
    MemReader {
        meta: VolumeMeta { dims, spacing: [1.0, 1.5, 2.0], dtype: Dtype::F32, source: PathBuf::from("mem") },
        data,
    }
}

/// The bordered, padded volume of the plan (f64), x fastest.
fn padded(plan: &PrepPlan, data: &[f32]) -> Vec<f64> {
    let [nx, ny, _] = plan.dims;
    let [xo, yo, zo] = plan.dims_orig;
    let b = plan.border;
    let mut v = vec![0f64; plan.dims.iter().product()];
    for z in 0..zo {
        for y in 0..yo {
            for x in 0..xo {
                v[(x + b[0]) + nx * ((y + b[1]) + ny * (z + b[2]))] = data[x + xo * (y + yo * z)] as f64;
            }
        }
    }
    v
}

/// Naive 1D DFT along `axis` of a 3D array (exact sum, f64).
fn dft_axis(v: &[C64], dims: [usize; 3], axis: usize) -> Vec<C64> {
    let n = dims[axis];
    let stride = [1, dims[0], dims[0] * dims[1]][axis];
    let mut out = vec![C64::new(0.0, 0.0); v.len()];
    for i in 0..v.len() {
        let k = (i / stride) % n;
        let base = i - k * stride;
        let mut s = C64::new(0.0, 0.0);
        for m in 0..n {
            s += v[base + m * stride] * C64::from_polar(1.0, -2.0 * PI * ((k * m) % n) as f64 / n as f64);
        }
        out[i] = s;
    }
    out
}

/// Full 3D spectrum by the direct triple sum (tiny sizes only).
fn dft3_direct(v: &[f64], d: [usize; 3]) -> Vec<C64> {
    let mut out = vec![C64::new(0.0, 0.0); v.len()];
    for kz in 0..d[2] {
        for ky in 0..d[1] {
            for kx in 0..d[0] {
                let mut s = C64::new(0.0, 0.0);
                for z in 0..d[2] {
                    for y in 0..d[1] {
                        for x in 0..d[0] {
                            let ph = (kx * x) as f64 / d[0] as f64
                                + (ky * y) as f64 / d[1] as f64
                                + (kz * z) as f64 / d[2] as f64;
                            s += v[x + d[0] * (y + d[1] * z)] * C64::from_polar(1.0, -2.0 * PI * ph);
                        }
                    }
                }
                out[kx + d[0] * (ky + d[1] * kz)] = s;
            }
        }
    }
    out
}

fn fft3_rustfft(v: &[f64], d: [usize; 3], inverse: bool, input: Option<&[C64]>) -> Vec<C64> {
    let mut a: Vec<C64> = match input {
        Some(c) => c.to_vec(),
        None => v.iter().map(|&x| C64::new(x, 0.0)).collect(),
    };
    let mut planner = rustfft::FftPlanner::<f64>::new();
    for axis in 0..3 {
        let n = d[axis];
        let fft = if inverse { planner.plan_fft_inverse(n) } else { planner.plan_fft_forward(n) };
        let stride = [1, d[0], d[0] * d[1]][axis];
        let mut buf = vec![C64::new(0.0, 0.0); n];
        for i in 0..a.len() {
            if (i / stride) % n != 0 {
                continue;
            }
            for m in 0..n {
                buf[m] = a[i + m * stride];
            }
            fft.process(&mut buf);
            for m in 0..n {
                a[i + m * stride] = buf[m];
            }
        }
    }
    a
}

enum Oracle {
    Direct,
    Separable,
    RustFft,
}

/// Reference full spectrum of the padded volume, windowed.
fn reference(plan: &PrepPlan, data: &[f32], oracle: Oracle) -> Vec<C64> {
    let d = plan.dims;
    let v = padded(plan, data);
    let mut f = match oracle {
        Oracle::Direct => dft3_direct(&v, d),
        Oracle::Separable => {
            let c: Vec<C64> = v.iter().map(|&x| C64::new(x, 0.0)).collect();
            dft_axis(&dft_axis(&dft_axis(&c, d, 0), d, 1), d, 2)
        }
        Oracle::RustFft => fft3_rustfft(&v, d, false, None),
    };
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

fn run_case(dims: [usize; 3], border: usize, window: Window, mem: Option<u64>, oracle: Oracle, seed: u64) -> PrepPlan {
    run_case_bz(dims, border, window, mem, None, oracle, seed)
}

fn run_case_bz(
    dims: [usize; 3],
    border: usize,
    window: Window,
    mem: Option<u64>,
    max_bz: Option<usize>,
    oracle: Oracle,
    seed: u64,
) -> PrepPlan {
    let data = random_volume(dims, seed, 10.0);
    let mut opts = PrepOptions { border, window, threads: 2, max_slab_planes: max_bz, ..Default::default() };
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
    assert_eq!(hd.half_dims(), [plan.dims[0] / 2 + 1, plan.dims[1], plan.dims[2]]);
    for a in 0..3 {
        assert!(plan.dims[a] >= 3 && plan.dims[a] >= dims[a] + 2 * border);
        assert!(fv::spectral::is_smooth(plan.dims[a]));
    }
    let got = file_half(&fvs);
    let want = reference(&plan, &data, oracle);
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
    let rel = maxdiff / maxref;
    assert!(rel < 1e-5, "dims {dims:?} border {border} window {window:?} mem {mem:?}: rel err {rel:e}");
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
        let inv = fft3_rustfft(&[], d, true, Some(&full));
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
        assert!(rms < 1e-5, "dims {dims:?}: inverse relative RMS {rms:e}");
    }
    plan
}

const SIZES: [[usize; 3]; 5] = [[1, 1, 1], [2, 3, 5], [7, 4, 1], [13, 11, 6], [16, 9, 17]];

#[test]
fn spectrum_matches_naive_dft_all_sizes_borders_windows() {
    for (i, &dims) in SIZES.iter().enumerate() {
        for border in [0, 1] {
            for window in [Window::None, Window::Hamming, Window::Hann] {
                let n: usize = dims.iter().map(|&d| d + 2 * border).product();
                let oracle = if n <= 200 { Oracle::Direct } else { Oracle::Separable };
                run_case(dims, border, window, None, oracle, 100 + i as u64);
            }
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
        let got = run_case_bz(dims, 1, Window::Hamming, Some(need), Some(1), Oracle::Separable, 200 + i as u64);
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
        let want = reference(&plan, &data, Oracle::Separable);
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
fn bigger_volume_against_rustfft_f64() {
    run_case([40, 33, 27], 1, Window::None, None, Oracle::RustFft, 5);
    run_case([40, 33, 27], 2, Window::Hamming, Some(9 << 20), Oracle::RustFft, 6);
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
    let want = reference(&plan, &clean, Oracle::Direct);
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
