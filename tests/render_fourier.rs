//! The Fourier pipeline against the exact function: a band-limited periodic volume (smooth sizes,
//! no border, so the stored volume is exactly the periodic signal) rendered from its `.fvs` must
//! equal the exact function evaluated at the same sample positions, for views along every axis in
//! both directions and oblique ones — this exercises all three K cases, including the Hermitian
//! rebuild when K is the file's halved axis.

mod common;
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, ZoomIn};
use fv::render::{self, film::Planes, shade::Shading, tf::TransferFunction, Appearance};
use fv::synth::{Bandlimited, Field};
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
