//! Level of detail (#12, `plan::lod`) against mathematics: a band-limited periodic volume (smooth
//! sizes, no border, so the stored volume is exactly the periodic signal) made of terms well below a
//! level's cutoff and terms well above it renders at that level equal, to float32 rounding, to the
//! exact render (the exact function at the same sample positions, `render_field`) of the same sum
//! with the high terms removed — for both image stages (`--warp exact` and `4ef`), zooms that
//! `auto` maps to levels 1 and 2 and explicit levels, isotropic and anisotropic spacing (an axis
//! that keeps everything), and views along every principal axis (K = x is the Hermitian rebuild)
//! and oblique ones. Also: the bytes the K stage reads are the plan's prediction, and at zoom 0.25
//! at most 1/16 of the file.

mod common;
use fv::factor::StoredGeom;
use fv::plan::{LodChoice, RenderOptions, RenderPlan, Resampler, SliceEval, Warp, ZoomIn};
use fv::render::{self, film::Planes, shade::Shading, tf::TransferFunction, Appearance};
use fv::synth::{Bandlimited, Sinusoid};
use fv::view::ViewSpec;
use rand::{Rng, SeedableRng};

fn opts(dir: [f64; 3], zoom: f64, step: f64, warp: Warp) -> RenderOptions {
    RenderOptions {
        view: ViewSpec {
            dir,
            up: None,
            center: None,
            zoom,
            size: None,
            projection: fv::view::Projection::Orthographic,
        },
        step,
        iso: None,
        shading: true,
        aov_normal: true,
        aov_depth: false,
        resampler: Resampler::Fourier,
        warp,
        zoom_in: ZoomIn::Slices,
        slice_eval: SliceEval::Auto,
        mem: 1 << 30,
        threads: fv::util::all_threads(),
        space_skip: true,
    }
}

fn look(range: [f64; 2]) -> Appearance {
    Appearance {
        tf: TransferFunction::preset("grey", range[0], range[1]).unwrap(),
        shading: Some(Shading::default()),
        background: [0.0; 3],
        iso_rgb: [1.0; 3],
    }
}

fn max_diff(a: &Planes, b: &Planes, ch: usize) -> f32 {
    a.ch[ch].iter().zip(&b.ch[ch]).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Terms of a sum: `n_low` with every |k_a| ≤ `low`·k_a (well below level `level`'s cutoff on every
/// axis) and `n_high` with some |k_a| ≥ `high`·(k_a + 1) (well above it on that axis), all strictly
/// below the stored Nyquist.
fn terms(geom: &StoredGeom, level: u32, n_low: usize, n_high: usize, seed: u64) -> (Vec<Sinusoid>, Vec<Sinusoid>) {
    let lod = fv::plan::Lod::new(level, geom).expect("the level crops this volume");
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let top = |a: usize| ((geom.dims[a] - 1) / 2) as i64;
    let kmax = |a: usize| lod.kmax[a].map_or(top(a), |k| k as i64);
    let mut amp = || r.gen_range(0.3..1.0);
    let mut low = Vec::new();
    let mut rr = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1);
    for _ in 0..n_low {
        let k = [0, 1, 2].map(|a| {
            let b = (0.5 * kmax(a) as f64).floor() as i64;
            rr.gen_range(-b..=b)
        });
        low.push(Sinusoid { amplitude: amp(), k, phase: rr.gen_range(0.0..std::f64::consts::TAU) });
    }
    let cropped: Vec<usize> = (0..3).filter(|&a| lod.kmax[a].is_some()).collect();
    let mut high = Vec::new();
    for t in 0..n_high {
        let a = cropped[t % cropped.len()];
        let mut k = [0, 1, 2].map(|b| rr.gen_range(-top(b)..=top(b)));
        let lo = ((1.6 * (kmax(a) + 1) as f64).ceil() as i64).min(top(a));
        assert!(lo > kmax(a) + 1, "axis {a}: no room above the cutoff");
        k[a] = rr.gen_range(lo..=top(a)) * if rr.gen_bool(0.5) { 1 } else { -1 };
        high.push(Sinusoid { amplitude: amp(), k, phase: rr.gen_range(0.0..std::f64::consts::TAU) });
    }
    let sum: f64 = low.iter().chain(&high).map(|t| t.amplitude).sum();
    for t in low.iter_mut().chain(high.iter_mut()) {
        t.amplitude *= 0.45 / sum;
    }
    (low, high)
}

struct Case {
    dims: [usize; 3],
    spacing: [f64; 3],
    level: u32,
}

/// Both warps, several views and zooms: the render of the file at the level equals the exact render
/// of the low terms alone; and it is not the render of the whole sum (the test can fail).
#[test]
fn a_level_renders_the_lowpassed_function() {
    let cases = [
        Case { dims: [64, 54, 60], spacing: [1.0; 3], level: 2 },
        Case { dims: [48, 40, 45], spacing: [1.0; 3], level: 1 },
        // anisotropic: z (spacing 2) keeps every term at level 1, y is cropped less than x
        Case { dims: [40, 36, 30], spacing: [1.0, 1.5, 2.0], level: 1 },
    ];
    let views = [[1.0, 0.3, -0.2], [-0.25, 0.9, 0.4], [0.3, -0.45, -0.8], [0.0, 0.0, 1.0]];
    let dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for (ci, c) in cases.iter().enumerate() {
        let g = StoredGeom { dims_orig: c.dims, border: [0; 3], dims: c.dims, spacing: c.spacing };
        let (low, high) = terms(&g, c.level, 6, 6, 40 + ci as u64);
        let full = Bandlimited::from_terms(c.dims, low.iter().chain(&high).cloned().collect());
        let lowpassed = Bandlimited::from_terms(c.dims, low.clone());
        let path = dir.path().join(format!("v{ci}.fvs"));
        let mut vol = common::sample(&full);
        vol.meta.spacing = c.spacing;
        common::prep(&mut vol, 0, &path);
        let fvs = fv::store::Fvs::open(&path).unwrap();
        let h = fvs.header();
        assert_eq!(h.dims, c.dims, "smooth sizes with no border are stored as they are");
        let geom = StoredGeom::from(h);
        let range = [h.value_min, h.value_max];
        let l = look(range);
        // zoom → level by auto, and explicit levels at other zooms
        let zooms: Vec<(f64, LodChoice)> = match c.level {
            2 => vec![(0.25, LodChoice::Auto), (0.2, LodChoice::Auto), (0.6, LodChoice::Level(2))],
            _ => vec![(0.5, LodChoice::Auto), (0.3, LodChoice::Auto), (1.0, LodChoice::Level(1))],
        };
        for (vi, v) in views.iter().enumerate() {
            for warp in [Warp::Exact, Warp::Cubic4ef] {
                // two zooms per view and warp keep the test short; all of them over the views
                for &(zoom, choice) in zooms.iter().cycle().skip(vi).take(2) {
                    let o = opts(*v, zoom, 0.7, warp);
                    let plan = RenderPlan::with_lod(&geom, &o, choice).unwrap();
                    let lod = plan.lod().expect("the plan has a level");
                    assert_eq!(lod.level, c.level, "zoom {zoom}");
                    let (a, _) = render::render_file(&fvs, &plan, &l, dir.path(), true).unwrap();
                    let (b, _) = render::render_field(&lowpassed, &plan, &l, range, true).unwrap();
                    let (f, _) = render::render_field(&full, &plan, &l, range, true).unwrap();
                    let alpha: f32 = b.ch[3].iter().sum();
                    assert!(alpha > 1.0, "the exact render is not empty");
                    let what = format!(
                        "case {ci} {:?} level {} view {v:?} (K = {}) zoom {zoom} {warp:?}",
                        c.dims,
                        c.level,
                        plan.k_axis()
                    );
                    // float32 rounding: RGBA within 2e-6 on the 4EF path (zero-padded slices; 16 ulp of 1.0, as
                    // render_fourier), 1e-5 on the exact image (its ES taps reach ≤ 6e-6 of the
                    // slice's scale, spectral::points); unit normals 1e-4 (normalising a small
                    // gradient magnifies its rounding). `-- --nocapture` prints the figures.
                    let mut worst = [0.0f32; 2];
                    for ch in 0..7 {
                        let d = max_diff(&a, &b, ch);
                        let tol = match (ch < 4, warp) {
                            (true, Warp::Cubic4ef) => 2e-6,
                            (true, Warp::Exact) => 1e-5,
                            (false, _) => 1e-4,
                        };
                        worst[(ch >= 4) as usize] = worst[(ch >= 4) as usize].max(d);
                        assert!(d < tol, "{what}: channel {ch} differs by {d} (tolerance {tol})");
                    }
                    // the high terms are visible at this sampling: the level removed them
                    let removed = (0..4).map(|ch| max_diff(&a, &f, ch)).fold(0.0, f32::max);
                    assert!(removed > 1e-3, "{what}: the high terms change the picture by only {removed}");
                    eprintln!("{what}: RGBA {:.1e}, normals {:.1e}; the high terms {removed:.3}", worst[0], worst[1]);
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 3 * 4 * 2 * 2);
}

/// `auto` is full resolution at zoom ≥ 1, and a level is never chosen for a spatial resampler;
/// explicit levels that cannot apply are usage errors.
#[test]
fn auto_and_errors() {
    let g = StoredGeom { dims_orig: [64; 3], border: [0; 3], dims: [64; 3], spacing: [1.0; 3] };
    for zoom in [1.0, 1.5, 4.0] {
        let p = RenderPlan::with_lod(&g, &opts([1.0, 0.7, 0.5], zoom, 1.0, Warp::Exact), LodChoice::Auto).unwrap();
        assert!(p.lod().is_none(), "zoom {zoom}");
        let full = RenderPlan::new(&g, &opts([1.0, 0.7, 0.5], zoom, 1.0, Warp::Exact)).unwrap();
        assert_eq!(p.describe(), full.describe(), "auto at zoom {zoom} is the full-resolution plan");
    }
    let p = RenderPlan::with_lod(&g, &opts([1.0, 0.7, 0.5], 0.25, 1.0, Warp::Exact), LodChoice::Auto).unwrap();
    let l = p.lod().unwrap();
    assert_eq!((l.level, l.coarse), (2, [15; 3])); // |k| < 64/8: 2·7 + 1 = 15 (smooth)
                                                   // the step counts coarse voxels: a quarter of the slices, the same true step × 4
    let full = RenderPlan::new(&g, &opts([1.0, 0.7, 0.5], 0.25, 1.0, Warp::Exact)).unwrap();
    let ratio = p.comp().step_world / full.comp().step_world;
    assert!((ratio - 4.0).abs() < 0.3, "{ratio}");
    assert_eq!((p.samples().n_i(), p.samples().n_j(), p.samples().h_i()), (15, 15, 8));
    assert!(p.describe().contains("level of detail: 2"));
    let mut o = opts([1.0, 0.7, 0.5], 0.25, 1.0, Warp::Exact);
    o.resampler = Resampler::from_name("linear").unwrap();
    assert!(RenderPlan::with_lod(&g, &o, LodChoice::Auto).unwrap().lod().is_none());
    assert!(RenderPlan::with_lod(&g, &o, LodChoice::Level(1)).is_err());
    let mut o = opts([1.0, 0.7, 0.5], 2.0, 1.0, Warp::Cubic4ef);
    o.slice_eval = SliceEval::ChirpZ;
    assert!(RenderPlan::with_lod(&g, &o, LodChoice::Level(1)).is_err());
}

/// The K stage at a level reads exactly the bytes the plan predicts (every kept box, each touched
/// tile whole) and, at zoom 0.25 (level 2), at most 1/16 of the file — for every K case.
#[test]
fn bytes_read_follow_the_level() {
    let dims = [126, 120, 125];
    let field = Bandlimited::new(dims, 9);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.fvs");
    let mut vol = common::sample(&field);
    // small tiles, so that the boxes can skip them
    let popts = fv::prep::plan::PrepOptions { border: 1, tile: Some([8, 8, 8]), ..Default::default() };
    let pp = fv::prep::plan::PrepPlan::new(&vol.meta, &popts).unwrap();
    fv::prep::run(&mut vol, &pp, &path, true).unwrap();
    let fvs = fv::store::Fvs::open(&path).unwrap();
    let geom = StoredGeom::from(fvs.header());
    let range = [fvs.header().value_min, fvs.header().value_max];
    let file = fvs.file_len();
    for (v, k) in [([1.0, 0.7, 0.5], 0), ([0.3, 1.0, -0.2], 1), ([0.2, -0.4, 1.0], 2)] {
        for (zoom, mem) in [(0.25, 1u64 << 30), (0.5, 1 << 30), (0.5, 25 << 20)] {
            let mut o = opts(v, zoom, 1.0, Warp::Exact);
            o.mem = mem;
            let plan = RenderPlan::with_lod(&geom, &o, LodChoice::Auto).unwrap();
            assert_eq!(plan.k_axis(), k);
            let predicted = plan.k_stage().predicted_bytes_read(&fvs);
            let before = fvs.bytes_read();
            render::render_file(&fvs, &plan, &look(range), dir.path(), true).unwrap();
            let read = fvs.bytes_read() - before;
            eprintln!(
                "view {v:?} zoom {zoom} mem {mem}: band {} of {}, read {read} of {file} (1/{:.1})",
                plan.k_stage().band(),
                plan.k_stage().n_j(),
                file as f64 / read as f64
            );
            assert_eq!(read, predicted, "view {v:?} zoom {zoom} mem {mem}");
            if mem < 1 << 30 {
                assert!(plan.k_stage().band() < plan.k_stage().n_j(), "a small budget reads in bands");
            }
            if zoom == 0.25 {
                assert!(16 * read <= file, "view {v:?}: {read} of {file}");
            }
        }
    }
}
