//! The Fourier pipeline against the exact function: a band-limited periodic volume (smooth sizes,
//! no border, so the stored volume is exactly the periodic signal) rendered from its `.fvs` must
//! equal the exact function evaluated at the same sample positions, for views along every axis in
//! both directions and oblique ones — this exercises all three K cases, including the Hermitian
//! rebuild when K is the file's halved axis.

mod common;
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
use fv::render::{self, film::Planes, shade::Shading, tf::TransferFunction, Appearance};
use fv::synth::Bandlimited;
use fv::view::ViewSpec;

fn opts(dir: [f64; 3], zoom: f64, step: f64) -> RenderOptions {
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
        warp: fv::plan::Warp::Cubic4ef,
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

/// Channels 0..n of `a` and `b` agree to `tol` everywhere; `what` names the case.
fn assert_close(a: &Planes, b: &Planes, n: usize, tol: f32, what: &str) {
    for c in 0..n {
        let d = max_diff(a, b, c);
        assert!(d < tol, "{what}: channel {c} differs by {d}");
    }
}

#[test]
fn bandlimited_matches_exact_function_on_every_axis() {
    let dims = [12, 10, 9];
    let field = Bandlimited::new(dims, 7);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bl.fvs");
    let mut vol = common::sample(&field);
    common::prep(&mut vol, 0, &path);
    let fvs = fv::store::Fvs::open(&path).unwrap();
    let h = fvs.header();
    assert_eq!(h.dims, dims, "smooth sizes with no border are stored as they are");
    let geom = StoredGeom::from(h);
    let range = [h.value_min, h.value_max];
    let views = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [1.0, 0.3, -0.2],
        [-0.25, 0.9, 0.4],
        [0.3, -0.45, -0.8],
    ];
    for v in views {
        let o = opts(v, 2.0, 0.7);
        let plan = RenderPlan::new(&geom, &o).unwrap();
        let l = look(range);
        let (a, _) = render::render_file(&fvs, &plan, &l, dir.path(), true).unwrap();
        let (b, _) = render::render_field(&field, &plan, &l, range, true).unwrap();
        let alpha: f32 = b.ch[3].iter().sum();
        assert!(alpha > 1.0, "view {v:?}: the exact render is not empty");
        // Float32 rounding (README): RGBA in [0, 1] within 1e-6 (8 ulp of 1.0; measured 4.2e-7),
        // the unit normals within 2e-5 (normalising a small gradient magnifies its rounding;
        // measured 6.3e-6). `-- --nocapture` prints the figures.
        for c in 0..7 {
            let (d, tol) = (max_diff(&a, &b, c), if c < 4 { 1e-6 } else { 2e-5 });
            eprintln!("view {v:?} (K = {}): channel {c} max diff {d:e}", plan.k_axis());
            assert!(d < tol, "view {v:?} (K = {}): channel {c} differs by {d} (tolerance {tol})", plan.k_axis());
        }
    }
}

fn prep_bandlimited(dims: [usize; 3], seed: u64, dir: &std::path::Path) -> (fv::store::Fvs, StoredGeom, [f64; 2]) {
    let mut vol = common::sample(&Bandlimited::new(dims, seed));
    prep_open(&mut vol, 1, &dir.join(format!("bl-{seed}.fvs")))
}

/// Prepares `vol` with `border` into `path` and opens it: the file, its geometry and value range.
fn prep_open(
    vol: &mut common::MemVolume,
    border: usize,
    path: &std::path::Path,
) -> (fv::store::Fvs, StoredGeom, [f64; 2]) {
    common::prep(vol, border, path);
    let fvs = fv::store::Fvs::open(path).unwrap();
    let h = fvs.header();
    let geom = StoredGeom::from(h);
    let range = [h.value_min, h.value_max];
    (fvs, geom, range)
}

/// Bit-identical output for any thread count and for the slice store in RAM or in a scratch file.
#[test]
fn identical_for_any_threads_and_memory() {
    let dir = tempfile::tempdir().unwrap();
    let (fvs, geom, range) = prep_bandlimited([21, 17, 19], 3, dir.path());
    for (v, eval) in [
        ([0.4, -0.3, 1.0], SliceEval::Auto),
        ([1.0, 0.7, 0.2], SliceEval::Auto),
        ([-0.2, 1.0, -0.6], SliceEval::Auto),
        ([1.0, 0.7, 0.2], SliceEval::ChirpZ),
    ] {
        let mut results = Vec::new();
        for (threads, mem) in [(1usize, 1u64 << 30), (2, 1 << 30), (3, 1 << 30), (2, 26 << 20)] {
            let mut o = opts(v, 1.5, 0.5);
            o.slice_eval = eval;
            o.threads = threads;
            o.mem = mem;
            if mem < 1 << 30 {
                // a budget too small for the K-stage output in RAM: the same data through a scratch file
                let big = RenderPlan::new(&geom, &o).unwrap();
                o.mem = big.memory().phases[1].total() - big.k_stage().store_bytes() / 2;
            }
            let plan = RenderPlan::new(&geom, &o).unwrap();
            assert_eq!(plan.k_stage().in_ram(), mem >= 1 << 30, "{}", plan.describe());
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let (img, _) = pool.install(|| render::render_file(&fvs, &plan, &look(range), dir.path(), true)).unwrap();
            results.push(img);
        }
        for r in &results[1..] {
            assert_eq!(r.ch, results[0].ch, "view {v:?}: output depends on threads or memory");
        }
    }
    // the scratch file was removed
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left.len(), 1, "only the .fvs remains: {left:?}");
}

/// Views just either side of a principal-axis switch (45° between x and y) give nearly the same
/// picture: the sample positions change, the band-limited function does not. What may change is the
/// quadrature along the rays (where the first and last samples fall inside the box), so the change
/// across the switch must stay within the step's own discretization error on either side (measured
/// against a render with a five times finer step).
#[test]
fn continuous_across_principal_axis_switch() {
    let dir = tempfile::tempdir().unwrap();
    let field = Bandlimited::new([20, 20, 16], 5);
    let path = dir.path().join("bl.fvs");
    let mut vol = common::sample(&field);
    common::prep(&mut vol, 0, &path);
    let fvs = fv::store::Fvs::open(&path).unwrap();
    let h = fvs.header();
    let geom = StoredGeom::from(h);
    let pt = |value: f64, a: f32| fv::render::tf::TfPoint { value, rgba: [1.0, 1.0, 1.0, a] };
    let tf = TransferFunction::new(vec![pt(h.value_min, 0.0), pt(h.value_max, 0.05)], 1.0, std::path::Path::new("t"))
        .unwrap();
    let l = Appearance { tf, shading: Some(Shading::default()), background: [0.0; 3], iso_rgb: [1.0; 3] };
    let at = |deg: f64, step: f64| {
        let a = deg.to_radians();
        // zoom 3: the intermediate image is then finely sampled, so the warp filter (whose grid
        // differs on the two sides) adds little of its own
        let mut o = opts([a.cos(), a.sin(), 0.15], 3.0, step);
        o.view.size = Some([120, 120]);
        let plan = RenderPlan::new(&geom, &o).unwrap();
        let (img, _) = render::render_file(&fvs, &plan, &l, dir.path(), true).unwrap();
        (plan.k_axis(), img)
    };
    let mean_diff = |a: &Planes, b: &Planes| {
        let n = a.ch[0].len() as f32;
        (0..4).map(|c| a.ch[c].iter().zip(&b.ch[c]).map(|(x, y)| (x - y).abs()).sum::<f32>() / n).fold(0.0, f32::max)
    };
    let (ka, a) = at(44.9, 0.5);
    let (kb, b) = at(45.1, 0.5);
    assert_eq!((ka, kb), (0, 1), "the switch happens between the two views");
    let (_, af) = at(44.9, 0.1);
    let (_, bf) = at(45.1, 0.1);
    let d_switch = mean_diff(&a, &b);
    let d_same = mean_diff(&a, &af) + mean_diff(&b, &bf);
    eprintln!(
        "axis switch 44.9° / 45.1°: mean change across the switch {d_switch:.2e}, step errors of the two sides {d_same:.2e}, at step 0.1 {:.2e}",
        mean_diff(&af, &bf)
    );
    if std::env::var("FV_DEBUG").is_ok() {
        for y in (0..120).step_by(3) {
            let row: String = (0..120)
                .step_by(3)
                .map(|x| {
                    let d = (a.ch[3][y * 120 + x] - b.ch[3][y * 120 + x]).abs();
                    if d > 0.01 {
                        '#'
                    } else if d > 0.002 {
                        '+'
                    } else if a.ch[3][y * 120 + x] > 0.0 {
                        '.'
                    } else {
                        ' '
                    }
                })
                .collect();
            eprintln!("{row}");
        }
    }
    assert!(d_switch <= 2.0 * d_same, "mean change across the switch {d_switch} vs the step error {d_same}");
    // and with the finer step the two sides converge
    let d_fine = mean_diff(&af, &bf);
    assert!(d_fine < 0.5 * d_switch, "finer step: {d_fine} vs {d_switch}");
}

/// A zoomed-in window (`--zoom 6`, a 40×36 picture off the centre) evaluated by chirp-z on the
/// window only equals the exact function at the same sample positions, and equals the zero-padding
/// evaluation of the whole zoomed slices, on every K case (including the halved axis) and oblique
/// views; the window's pixels also equal the same pixels of a larger picture.
#[test]
fn zoomed_window_by_chirp_z_matches_exact_and_zero_padding() {
    let dir = tempfile::tempdir().unwrap();
    // smooth sizes and no border: the stored volume is exactly the periodic band-limited signal
    for (dims, seed) in [([12usize, 10, 9], 7u64), ([15, 14, 16], 3)] {
        let field = Bandlimited::new(dims, seed);
        let mut vol = common::sample(&field);
        let (fvs, geom, range) = prep_open(&mut vol, 0, &dir.path().join(format!("w-{seed}.fvs")));
        assert_eq!(geom.dims, dims);
        let l = look(range);
        let c = [0.45 * dims[0] as f64, 0.55 * dims[1] as f64, 0.5 * dims[2] as f64];
        for v in [
            [1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.3, -0.2],
            [-0.25, 0.9, 0.4],
            [0.3, -0.45, -0.8],
        ] {
            let run = |eval: SliceEval, size: [usize; 2]| {
                let mut o = opts(v, 6.0, 0.6);
                o.view.size = Some(size);
                o.view.center = Some(c);
                o.slice_eval = eval;
                let plan = RenderPlan::new(&geom, &o).unwrap();
                let (img, _) = render::render_file(&fvs, &plan, &l, dir.path(), true).unwrap();
                (plan, img)
            };
            let (plan, czt) = run(SliceEval::ChirpZ, [40, 36]);
            assert_eq!(plan.zoomed().unwrap().eval, SliceEval::ChirpZ);
            assert!(
                plan.warp_layout().unwrap().size[0] < plan.warp_layout().unwrap().full[0]
                    && plan.warp_layout().unwrap().size[1] < plan.warp_layout().unwrap().full[1],
                "view {v:?}: the intermediate image is a window"
            );
            let (_, pad) = run(SliceEval::ZeroPad, [40, 36]);
            let (exact, _) = render::render_field(&field, &plan, &l, range, true).unwrap();
            let alpha: f32 = exact.ch[3].iter().sum();
            assert!(alpha > 1.0, "view {v:?}: the exact render is not empty");
            // The figures docs/BENCHMARKS.md quotes (`-- --nocapture` shows them); asserted below.
            eprintln!(
                "{v:?} {dims:?}: czt-exact {} pad-exact {} czt-pad {}",
                max_diff(&czt, &exact, 0),
                max_diff(&pad, &exact, 0),
                max_diff(&czt, &pad, 0)
            );
            // float32 rounding (README, BENCHMARKS: worst 7.5e-7 measured)
            assert_close(&czt, &exact, 4, 2e-6, &format!("view {v:?} dims {dims:?}: chirp-z vs exact"));
            assert_close(&pad, &exact, 4, 2e-6, &format!("view {v:?} dims {dims:?}: zero padding vs exact"));
            assert_close(&czt, &pad, 4, 2e-6, &format!("view {v:?} dims {dims:?}: chirp-z vs zero padding"));
            // the same pixels in a picture twice the size (same centre): crop offset (20, 18)
            let (_, big) = run(SliceEval::ChirpZ, [80, 72]);
            for ch in 0..4 {
                for y in 0..36 {
                    for x in 0..40 {
                        let (p, q) = (czt.ch[ch][y * 40 + x], big.ch[ch][(y + 18) * 80 + x + 20]);
                        assert!((p - q).abs() < 1e-5, "view {v:?}: window pixel ({x},{y}) ch {ch}: {p} vs {q}");
                    }
                }
            }
        }
    }
}

/// The plan picks the chirp-z for a small window into a strongly zoomed large volume and zero
/// padding for a whole-volume view; it refuses the chirp-z for a minified slice.
#[test]
fn plan_chooses_the_slice_evaluation_by_cost() {
    let geom = StoredGeom { dims_orig: [512; 3], border: [0; 3], dims: [512; 3], spacing: [1.0; 3] };
    let mut o = opts([1.0, 0.7, 0.5], 8.0, 1.0);
    o.view.size = Some([256, 256]);
    let p = RenderPlan::new(&geom, &o).unwrap();
    assert_eq!(p.zoomed().unwrap().eval, SliceEval::ChirpZ, "{}", p.describe());
    let win = p.warp_layout().unwrap().size;
    assert!(win[0] < 600 && win[1] < 600, "window {}×{}", win[0], win[1]);
    let o1 = opts([1.0, 0.7, 0.5], 1.0, 1.0);
    let p1 = RenderPlan::new(&geom, &o1).unwrap();
    assert_eq!(p1.zoomed().unwrap().eval, SliceEval::ZeroPad, "{}", p1.describe());
    let mut o2 = opts([1.0, 0.7, 0.5], 0.5, 1.0);
    o2.slice_eval = SliceEval::ChirpZ;
    assert!(RenderPlan::new(&geom, &o2).is_err());
}

/// K = x with small tiles: the K stage then reads only the half of y it needs, direct and mirrored
/// (y = 0 in its own box). On full-band data (noise added, so every bin matters, the Nyquist rows
/// included) the picture equals the one from a file with one tile row, which reads whole planes.
#[test]
fn halved_axis_with_small_tiles_reads_what_it_needs() {
    let dims = [12, 10, 9];
    let field = Bandlimited::new(dims, 11);
    let dir = tempfile::tempdir().unwrap();
    let mut vol = common::sample(&field);
    let mut x = 12345u64;
    for v in vol.data.iter_mut() {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *v += 0.3 * ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5);
    }
    let open = |tile: Option<[usize; 3]>, name: &str, vol: &mut common::MemVolume| {
        let path = dir.path().join(name);
        let po = fv::prep::PrepOptions { border: 0, tile, ..Default::default() };
        let pp = fv::prep::PrepPlan::new(&vol.meta, &po).unwrap();
        fv::prep::run(vol, &pp, &path, true).unwrap();
        fv::store::Fvs::open(&path).unwrap()
    };
    let small = open(Some([3, 3, 2]), "small.fvs", &mut vol);
    let whole = open(None, "whole.fvs", &mut vol);
    let h = small.header();
    assert_eq!(h.tile, [3, 3, 2]);
    assert_eq!(whole.header().tile_counts()[1], 1);
    let geom = StoredGeom::from(h);
    let range = [h.value_min, h.value_max];
    for v in [[1.0, 0.2, 0.1], [-1.0, 0.3, -0.4], [1.0, -0.5, 0.6]] {
        let plan = RenderPlan::new(&geom, &opts(v, 2.0, 0.7)).unwrap();
        assert_eq!(plan.k_axis(), 0);
        assert!(fv::plan::kstage::mirror_y0(10, plan.samples().h_i(), 3) > 0, "the split read is exercised");
        let l = look(range);
        let (a, _) = render::render_file(&small, &plan, &l, dir.path(), true).unwrap();
        let (b, _) = render::render_file(&whole, &plan, &l, dir.path(), true).unwrap();
        assert!(b.ch[3].iter().sum::<f32>() > 1.0);
        assert_close(&a, &b, 7, 1e-6, &format!("view {v:?}"));
    }
}

/// With the chirp-z the slices are evaluated at the requested zoom itself (no FFT-friendly
/// rounding of the padded length), and still equal the exact function.
#[test]
fn chirp_z_uses_the_exact_zoom() {
    let dims = [12usize, 10, 9];
    let field = Bandlimited::new(dims, 4);
    let dir = tempfile::tempdir().unwrap();
    // unit and anisotropic spacings: the exact zoom differs per slice axis (ζ = zoom·s_axis/s_min)
    for spacing in [[1.0, 1.0, 1.0], [1.0, 0.7, 1.3]] {
        let mut vol = common::sample(&field);
        vol.meta.spacing = spacing;
        let (fvs, geom, range) = prep_open(&mut vol, 0, &dir.path().join(format!("bl-{}.fvs", spacing[1])));
        let l = look(range);
        let smin = spacing.iter().cloned().fold(f64::INFINITY, f64::min);
        for v in [[0.2, 1.0, -0.3], [1.0, 0.4, 0.3], [0.1, -0.3, 1.0]] {
            let mut o = opts(v, 5.3, 0.6);
            o.view.size = Some([30, 28]);
            o.slice_eval = SliceEval::ChirpZ;
            let plan = RenderPlan::new(&geom, &o).unwrap();
            let want = [5.3 * spacing[plan.perm()[0]] / smin, 5.3 * spacing[plan.perm()[1]] / smin];
            eprintln!(
                "spacing {spacing:?} view {v:?}: chirp-z zeta {:?}, requested {want:?}, difference {:.1e}",
                plan.zoomed().unwrap().zeta,
                (0..2).map(|t| (plan.zoomed().unwrap().zeta[t] - want[t]).abs()).fold(0.0, f64::max)
            );
            for t in 0..2 {
                assert!(
                    (plan.zoomed().unwrap().zeta[t] - want[t]).abs() < 1e-12,
                    "{:?} vs {want:?}\n{}",
                    plan.zoomed().unwrap().zeta,
                    plan.describe()
                );
            }
            o.slice_eval = SliceEval::ZeroPad;
            let pad = RenderPlan::new(&geom, &o).unwrap();
            assert_ne!(
                pad.zoomed().unwrap().zeta,
                plan.zoomed().unwrap().zeta,
                "zero padding rounds the zoom to a padded length"
            );
            let (a, _) = render::render_file(&fvs, &plan, &l, dir.path(), true).unwrap();
            let (b, _) = render::render_field(&field, &plan, &l, range, true).unwrap();
            assert!(b.ch[3].iter().sum::<f32>() > 1.0);
            assert_close(&a, &b, 4, 1e-5, &format!("spacing {spacing:?} view {v:?}"));
        }
    }
}

/// A picture that shows none of the volume costs no K stage and is empty; the chirp-z is refused
/// for the spatial resamplers.
#[test]
fn nothing_visible_and_option_errors() {
    let dims = [12usize, 10, 9];
    let dir = tempfile::tempdir().unwrap();
    let (fvs, geom, range) = prep_bandlimited(dims, 2, dir.path());
    let mut o = opts([0.3, 1.0, 0.2], 4.0, 0.5);
    o.view.center = Some([500.0, 500.0, 500.0]);
    o.view.size = Some([16, 16]);
    let plan = RenderPlan::new(&geom, &o).unwrap();
    let (img, rep) = render::render_file(&fvs, &plan, &look(range), dir.path(), true).unwrap();
    assert_eq!((rep.slices_composited, rep.slices_skipped), (0, plan.slice_count()));
    assert!(img.ch[3].iter().all(|&a| a == 0.0));
    assert_eq!((img.w, img.h), (16, 16));
    let mut o = opts([0.3, 1.0, 0.2], 4.0, 0.5);
    o.resampler = Resampler::from_name("linear").unwrap();
    o.slice_eval = SliceEval::ChirpZ;
    let e = RenderPlan::new(&geom, &o).unwrap_err().to_string();
    assert!(e.contains("chirp-z") && e.contains("linear"), "{e}");
}
