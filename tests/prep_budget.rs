//! Budget and plan behaviour of fv-prep, plus measurement runs (ignored by default) used to check
//! the memory budget under `/usr/bin/time -v` and the zstd ratio on a phantom:
//! `FV_N=256 FV_MEM=64M /usr/bin/time -v target/release/deps/prep_budget-* --ignored measure_phantom`.

use fv::prep::{self, BorderFill, PrepOptions, PrepPlan};
use fv::spectral::Window;
use fv::store::Fvs;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use fv::{Error, C32};
use std::path::PathBuf;

/// A CT-like phantom generated plane by plane (never held whole): a u16-valued ellipsoid "body"
/// with two denser spheres and a hollow, quantised to integers like a scanner's output.
struct Phantom {
    meta: VolumeMeta,
}

impl Phantom {
    fn new(dims: [usize; 3]) -> Phantom {
        Phantom { meta: VolumeMeta { dims, spacing: [1.0; 3], dtype: Dtype::U16, source: PathBuf::from("phantom") } }
    }
}

impl PlaneReader for Phantom {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        let [nx, ny, nz] = self.meta.dims;
        let c = |i: usize, n: usize| (i as f64 + 0.5) / n as f64 * 2.0 - 1.0;
        let w = c(z, nz);
        for y in 0..ny {
            let v = c(y, ny);
            for x in 0..nx {
                let u = c(x, nx);
                let mut d = 0.0;
                if u * u / 0.8 + v * v / 0.6 + w * w / 0.9 < 1.0 {
                    d = 1000.0;
                }
                if (u - 0.3).powi(2) + v * v + w * w < 0.04 {
                    d = 1800.0;
                }
                if (u + 0.3).powi(2) + (v - 0.1).powi(2) + w * w < 0.02 {
                    d = 0.0;
                }
                out[x + nx * y] = d;
            }
        }
        Ok(())
    }
}

#[test]
fn plan_sizes_and_budget_error() {
    let meta = Phantom::new([41, 41, 80]).meta;
    let zero = PrepOptions { border: 1, fill: BorderFill::Zero, ..Default::default() };
    let plan = PrepPlan::new(&meta, &zero).unwrap();
    // 41 + 2 = 43 (prime) → 48 = 2⁴·3 (cheaper than 45 = 3²·5, the next smooth length, by
    // `fft_cost`); 80 + 2 = 82 = 2·41 → 84.
    assert_eq!(plan.dims, [48, 48, 84]);
    assert_eq!(plan.half, [25, 48, 84]);
    assert_eq!(plan.border, [1, 1, 1]);
    assert_eq!(plan.slab_planes, 84, "a 1G budget holds the whole volume per slab");
    // The default: the predicting fill over a border of 8 (gaps of at least 16: 4 continued
    // samples beyond each face, 8 to close).
    let d = PrepPlan::new(&meta, &PrepOptions::default()).unwrap();
    assert_eq!((d.fill, d.border), (prep::DEFAULT_FILL, [8, 8, 8]));
    assert!(d.dims.iter().zip(&meta.dims).all(|(&n, &o)| n >= o + 16 && fv::spectral::is_smooth(n)), "{d}");
    let p0 = PrepPlan::new(&meta, &PrepOptions { border: 0, ..Default::default() }).unwrap();
    assert_eq!(p0.dims, [42, 42, 80]);
    // Axes of 1 and 2 voxels become 3 even without a border.
    let tiny = VolumeMeta { dims: [1, 2, 5], ..meta.clone() };
    let pt = PrepPlan::new(&tiny, &PrepOptions { border: 0, ..Default::default() }).unwrap();
    assert_eq!(pt.dims, [3, 3, 5]);
    // A budget too small fails early, naming the minimum; the minimum itself works.
    let e = PrepPlan::new(&meta, &PrepOptions { mem: 1 << 20, ..Default::default() }).unwrap_err();
    let need = match &e {
        Error::Budget { need, have, .. } => {
            assert_eq!(*have, 1 << 20);
            *need
        }
        other => panic!("{other:?}"),
    };
    assert!(e.to_string().contains("--mem"), "{e}");
    assert_eq!(e.exit_code(), 5);
    assert!(PrepPlan::new(&meta, &PrepOptions { mem: need, ..Default::default() }).is_ok());
    // Planned memory never exceeds the budget, across budgets.
    for mem in [need, need + (1 << 20), 32 << 20, 64 << 20, 1 << 30] {
        let p = PrepPlan::new(&meta, &PrepOptions { mem, threads: 2, ..Default::default() }).unwrap();
        assert!(p.mem_pass.iter().all(|&m| m <= mem), "{p}");
        assert!(p.slab_planes >= 1 && p.n_slabs * p.slab_planes >= p.dims[2]);
    }
    // Bad options are usage errors.
    assert!(matches!(
        PrepPlan::new(&meta, &PrepOptions { compression: 23, ..Default::default() }),
        Err(Error::Usage(_))
    ));
    assert!(matches!(
        PrepPlan::new(&meta, &PrepOptions { tile: Some([0, 1, 1]), ..Default::default() }),
        Err(Error::Usage(_))
    ));
    let text = plan.to_string();
    assert!(text.contains("[48, 48, 84]") && text.contains("pass 1") && text.contains("border fill  zero"), "{text}");
}

#[test]
fn reader_plan_mismatch_is_an_error() {
    let plan = PrepPlan::new(&Phantom::new([8, 8, 8]).meta, &PrepOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let e = prep::run(&mut Phantom::new([8, 8, 9]), &plan, &dir.path().join("x.fvs"), true).unwrap_err();
    assert!(matches!(e, Error::Usage(_)));
}

#[test]
fn compressed_output_equals_uncompressed() {
    let dims = [24, 20, 18];
    let dir = tempfile::tempdir().unwrap();
    let mut spectra = Vec::new();
    let mut sizes = Vec::new();
    for level in [0u8, 3] {
        let opts = PrepOptions {
            compression: level,
            window: Window::Hamming,
            threads: 2,
            fill: BorderFill::Zero,
            border: 1,
            ..Default::default()
        };
        let plan = PrepPlan::new(&Phantom::new(dims).meta, &opts).unwrap();
        let out = dir.path().join(format!("p{level}.fvs"));
        let rep = prep::run(&mut Phantom::new(dims), &plan, &out, true).unwrap();
        let f = Fvs::open(&out).unwrap();
        assert_eq!(f.header().compression, level);
        let h = f.header().half_dims();
        let mut s = vec![C32::new(0.0, 0.0); h.iter().product()];
        f.read_box([0; 3], h, &mut s).unwrap();
        spectra.push(s);
        sizes.push(rep.bytes_written);
        if level > 0 {
            assert!(rep.compression_ratio() > 1.0);
        }
        // The summary is in stored voxel coordinates and sees the zero border and the phantom range.
        let r = f.summary().range_in_box([0; 3], f.header().dims).unwrap();
        assert_eq!(r, [0.0, 1800.0]);
        assert_eq!(f.summary().range_in_box([0; 3], [1, 1, 1]).unwrap()[0], 0.0);
        assert_eq!(f.header().value_min, 0.0);
        assert_eq!(f.header().value_max, 1800.0);
    }
    assert_eq!(spectra[0], spectra[1], "compression must be lossless");
    assert!(sizes[1] < sizes[0]);
}

/// Measurement run (see the module header). Prints the plan, the report and the zstd ratio.
#[test]
#[ignore]
fn measure_phantom() {
    let n: usize = std::env::var("FV_N").ok().and_then(|s| s.parse().ok()).unwrap_or(128);
    let mem = fv::util::parse_bytes(&std::env::var("FV_MEM").unwrap_or_else(|_| "64M".into())).unwrap();
    let level: u8 = std::env::var("FV_ZSTD").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let dims = [n, n, n];
    let opts = PrepOptions { mem, compression: level, threads: 2, ..Default::default() };
    let plan = PrepPlan::new(&Phantom::new(dims).meta, &opts).unwrap();
    eprintln!("{plan}");
    let dir = tempfile::tempdir_in(std::env::var("FV_DIR").unwrap_or_else(|_| ".".into())).unwrap();
    let out = dir.path().join("m.fvs");
    let rep = prep::run(&mut Phantom::new(dims), &plan, &out, true).unwrap();
    eprintln!("{rep:?}\ncompression ratio {:.3}", rep.compression_ratio());
}

/// Measurement (not a check): ns per c2c point of rustfft for the stored lengths fv-prep chooses
/// between, against `prep::plan::fft_cost` (the model the choice uses), normalised to 1024.
/// `cargo test --release --test prep_budget -- --ignored measure_fft_lengths --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_fft_lengths() {
    use std::time::Instant;
    let lens = [1024usize, 1029, 1050, 1080, 1120, 1152, 1176, 1200, 1260, 1280, 525, 540, 560, 576];
    let time = |n: usize| {
        let fft = rustfft::FftPlanner::<f32>::new().plan_fft_forward(n);
        let mut data = vec![C32::new(0.5, -0.25); n * 64];
        let mut scratch = vec![C32::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        let mut best = f64::INFINITY;
        for _ in 0..7 {
            let t = Instant::now();
            for _ in 0..20 {
                fft.process_with_scratch(&mut data, &mut scratch);
            }
            best = best.min(t.elapsed().as_secs_f64() / (20.0 * 64.0 * n as f64));
        }
        best * 1e9
    };
    let base = time(1024);
    let model_base = prep::plan::fft_cost(1024) / 1024.0;
    for n in lens {
        let ns = time(n);
        println!(
            "n {n}: {ns:.3} ns/point ({:.2}× 1024), model cost/point {:.2}× 1024",
            ns / base,
            prep::plan::fft_cost(n) / n as f64 / model_base
        );
    }
}
