//! The Fourier pipeline against the exact function: a band-limited periodic volume (smooth sizes,
//! no border, so the stored volume is exactly the periodic signal) rendered from its `.fvs` must
//! equal the exact function evaluated at the same sample positions, for views along every axis in
//! both directions and oblique ones — this exercises all three K cases, including the Hermitian
//! rebuild when K is the file's halved axis.

mod common;
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, ZoomIn};
use fv::render::{self, film::Planes, shade::Shading, tf::TransferFunction, Appearance};
use fv::synth::Bandlimited;
use fv::view::ViewSpec;

fn opts(dir: [f64; 3], zoom: f64, step: f64) -> RenderOptions {
    RenderOptions {
        view: ViewSpec { dir, up: None, center: None, zoom, size: None },
        step,
        iso: None,
        shading: true,
        aov_normal: true,
        aov_depth: false,
        resampler: Resampler::Fourier,
        zoom_in: ZoomIn::Slices,
        mem: 1 << 30,
        threads: 0,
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
    let geom = StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing };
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
        for c in 0..4 {
            let d = max_diff(&a, &b, c);
            assert!(d < 2e-4, "view {v:?} (K = {}): channel {c} differs by {d}", plan.k_axis);
        }
        // normals agree too (unit vectors; looser where the gradient is tiny)
        let d = max_diff(&a, &b, 4);
        assert!(d < 2e-2, "view {v:?}: normals differ by {d}");
    }
}

fn prep_bandlimited(dims: [usize; 3], seed: u64, dir: &std::path::Path) -> (fv::store::Fvs, StoredGeom, [f64; 2]) {
    let field = Bandlimited::new(dims, seed);
    let path = dir.join(format!("bl-{seed}.fvs"));
    let mut vol = common::sample(&field);
    common::prep(&mut vol, 1, &path);
    let fvs = fv::store::Fvs::open(&path).unwrap();
    let h = fvs.header();
    let geom = StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing };
    let range = [h.value_min, h.value_max];
    (fvs, geom, range)
}

/// Bit-identical output for any thread count and for the slice store in RAM or in a scratch file.
#[test]
fn identical_for_any_threads_and_memory() {
    let dir = tempfile::tempdir().unwrap();
    let (fvs, geom, range) = prep_bandlimited([21, 17, 19], 3, dir.path());
    for v in [[0.4, -0.3, 1.0], [1.0, 0.7, 0.2], [-0.2, 1.0, -0.6]] {
        let mut results = Vec::new();
        for (threads, mem) in [(1usize, 1u64 << 30), (2, 1 << 30), (3, 1 << 30), (2, 26 << 20)] {
            let mut o = opts(v, 1.5, 0.5);
            o.threads = threads;
            o.mem = mem;
            let mut plan = RenderPlan::new(&geom, &o).unwrap();
            if mem < 1 << 30 {
                // as when the budget is too small for the store: the same data through a scratch file
                plan.memory.slices_in_ram = false;
            }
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
    let geom = StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing };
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
        (plan.k_axis, img)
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
