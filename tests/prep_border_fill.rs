//! The border fill against mathematics (issue #11): volumes that do not vanish at their faces,
//! prepared with fv-prep's default, rendered by the Fourier path and compared with an independent
//! ray caster of the exact function (tests/common/raycast.rs, `dvr_quadrature`); the interpolant of a prepared ρ_ml
//! near its faces against the exact function; and no change where there is nothing to fill.

mod common;

use common::raycast::{self, Contract, Projection};
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, Warp, ZoomIn};
use fv::prep::{BorderFill, PrepOptions, PrepPlan};
use fv::render::{self, tf::TfPoint, tf::TransferFunction, Appearance};
use fv::spectral::naive;
use fv::store::Fvs;
use fv::synth::{Bandlimited, Field, MarschnerLobb, MarschnerLobbExt, Sinusoid};
use fv::view::ViewSpec;
use fv::{C32, C64};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::path::Path;

/// The band-limited scene of issue #11: 40×36×32, every term's frequency ≤ 0.2 cycles/voxel on
/// every axis, values in [0.05, 0.95]; periodic with the input's own extents (so not with the
/// stored ones once there is a border).
fn bandlimited_scene() -> Bandlimited {
    let dims = [40usize, 36, 32];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let kmax = dims.map(|n| (0.2 * n as f64).floor() as i64);
    let mut terms: Vec<Sinusoid> = (0..10)
        .map(|_| Sinusoid {
            amplitude: rng.gen_range(0.3..1.0),
            k: [0, 1, 2].map(|a| rng.gen_range(-kmax[a]..=kmax[a])),
            phase: rng.gen_range(0.0..std::f64::consts::TAU),
        })
        .collect();
    let sum: f64 = terms.iter().map(|t| t.amplitude).sum();
    for t in &mut terms {
        t.amplitude *= Bandlimited::AMPLITUDE / sum;
    }
    Bandlimited::from_terms(dims, terms)
}

/// A transfer-function point: density → straight RGB and opacity per unit step.
#[derive(Clone, Copy)]
struct Point {
    value: f64,
    rgba: [f64; 4],
}

/// A smooth ramp over [lo, hi]: transparent dark blue to warm and more opaque.
fn ramp(lo: f64, hi: f64) -> Vec<Point> {
    vec![
        Point { value: lo, rgba: [0.1, 0.2, 0.9, 0.0] },
        Point { value: lo + 0.5 * (hi - lo), rgba: [0.6, 0.6, 0.5, 0.1] },
        Point { value: hi, rgba: [1.0, 0.85, 0.3, 0.3] },
    ]
}

fn look(points: &[Point]) -> Appearance {
    let pts = points.iter().map(|p| TfPoint { value: p.value, rgba: p.rgba.map(|c| c as f32) }).collect();
    Appearance {
        tf: TransferFunction::new(pts, 1.0, Path::new("ramp")).unwrap(),
        shading: None,
        background: [0.0; 3],
        iso_rgb: [1.0; 3],
    }
}

fn prep(field: &dyn Field, opts: &PrepOptions, out: &Path) -> Fvs {
    let mut vol = common::sample(field);
    let plan = PrepPlan::new(&vol.meta, opts).unwrap();
    fv::prep::run(&mut vol, &plan, out, true).unwrap();
    Fvs::open(out).unwrap()
}

fn geom(fvs: &Fvs) -> StoredGeom {
    let h = fvs.header();
    StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing }
}

fn dvr_options(dir: [f64; 3], zoom: f64, step: f64) -> RenderOptions {
    dvr_options_warp(dir, zoom, step, Warp::Exact)
}

/// [`dvr_options`] with the image stage `warp` (fv-render's default is `exact`).
fn dvr_options_warp(dir: [f64; 3], zoom: f64, step: f64, warp: Warp) -> RenderOptions {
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
        shading: false,
        aov_normal: false,
        aov_depth: false,
        resampler: Resampler::Fourier,
        warp,
        zoom_in: ZoomIn::Slices,
        slice_eval: SliceEval::Auto,
        mem: 1 << 30,
        threads: fv::util::all_threads(),
    }
}

const VIEWS: [[f64; 3]; 2] = [[0.2, -0.3, -0.93], [1.0, 1.0, 1.0001]];

/// RMS of the Fourier renders of each of `files` against the independent ray caster, per view and
/// zoom (`[file][view × zoom]`), on every `every`-th pixel in both directions. The files must share
/// their input box (the reference is computed once per view and zoom).
fn rms_against_ray_caster(field: &dyn Field, files: &[&Fvs], tf: &[Point], step: f64, every: usize) -> Vec<Vec<f64>> {
    let dir = tempfile::tempdir().unwrap();
    let look = look(tf);
    let rlook = raycast::Look { tf: &look.tf, shading: None, opaque: 1.0 };
    let mut out = vec![Vec::new(); files.len()];
    for v in VIEWS {
        for zoom in [4.0, 10.0] {
            let mut reference: Option<Vec<[f64; 4]>> = None;
            for (i, fvs) in files.iter().enumerate() {
                let plan = RenderPlan::new(&geom(fvs), &dvr_options(v, zoom, step)).unwrap();
                let (img, _) = render::render_file(fvs, &plan, &look, dir.path(), true).unwrap();
                let (w, h) = (img.w, img.h);
                let pixels: Vec<(usize, usize)> =
                    (0..h).step_by(every).flat_map(|y| (0..w).step_by(every).map(move |x| (x, y))).collect();
                let r = reference.get_or_insert_with(|| {
                    let c = Contract {
                        dims: field.dims(),
                        spacing: field.spacing(),
                        dir: v,
                        up: None,
                        center: None,
                        zoom,
                        width: w,
                        height: h,
                        projection: Projection::Orthographic,
                    };
                    pixels.par_iter().map(|&(x, y)| raycast::dvr_quadrature(&c, field, x, y, 0.05, &rlook)).collect()
                });
                let mut s = 0.0;
                for (q, &(x, y)) in pixels.iter().enumerate() {
                    for ch in 0..4 {
                        s += (img.ch[ch][y * w + x] as f64 - r[q][ch]).powi(2);
                    }
                }
                out[i].push((s / (4 * pixels.len()) as f64).sqrt());
            }
        }
    }
    out
}

/// The default prep against the thesis's zero border of one voxel: the bound, and at
/// least the relative improvement (its figures were measured with a more sensitive
/// picture: 0.041 → 0.015 for the band-limited scene, 0.027 → 0.022 for ρ_mlext).
fn check_default_against_zero_border(field: &dyn Field, tf_range: Option<[f64; 2]>, bound: f64, today: f64) {
    let dir = tempfile::tempdir().unwrap();
    let fvs = prep(field, &PrepOptions::default(), &dir.path().join("d.fvs"));
    let zero = PrepOptions { fill: BorderFill::Zero, border: 1, ..Default::default() };
    let fz = prep(field, &zero, &dir.path().join("z.fvs"));
    let [lo, hi] = tf_range.unwrap_or([fvs.header().value_min, fvs.header().value_max]);
    let rms = rms_against_ray_caster(field, &[&fvs, &fz], &ramp(lo, hi), 0.1, 3);
    eprintln!("default prep RMS {:?}; zero border 1 RMS {:?} (views {VIEWS:?} × zoom 4, 10)", rms[0], rms[1]);
    for (d, z) in rms[0].iter().zip(&rms[1]) {
        assert!(*d <= bound && *d <= z * bound / today, "default {:?} vs zero border {:?}", rms[0], rms[1]);
    }
}

#[test]
fn bandlimited_scene_default_prep_against_the_ray_caster() {
    check_default_against_zero_border(&bandlimited_scene(), None, 0.015, 0.041);
}

#[test]
fn rho_mlext_default_prep_against_the_ray_caster() {
    check_default_against_zero_border(&MarschnerLobbExt, Some([0.0, 1.0]), 0.022, 0.027);
}

/// The full spectrum (f64) of a prepared file, mean's DC term added back.
fn full_spectrum(fvs: &Fvs) -> Vec<C64> {
    let hd = fvs.header();
    let (d, h) = (hd.dims, hd.half_dims());
    let mut half = vec![C32::new(0.0, 0.0); h.iter().product()];
    fvs.read_box([0; 3], h, &mut half).unwrap();
    let at = |x: usize, y: usize, z: usize| {
        let c = half[x + h[0] * (y + h[1] * z)];
        C64::new(c.re as f64, c.im as f64)
    };
    let mut full = vec![C64::new(0.0, 0.0); d.iter().product()];
    for z in 0..d[2] {
        for y in 0..d[1] {
            for x in 0..d[0] {
                full[x + d[0] * (y + d[1] * z)] =
                    if x < h[0] { at(x, y, z) } else { at(d[0] - x, (d[1] - y) % d[1], (d[2] - z) % d[2]).conj() };
            }
        }
    }
    full[0] += hd.mean * d.iter().map(|&n| n as f64).product::<f64>();
    full
}

/// The stored volume's trigonometric interpolant on the y–z plane through input voxel x = `i` of
/// the box of `o` samples at input offset `at` of the prepared file (zoom `zoom`: points j/zoom,
/// k/zoom of that box), by the naive oracle's weights: z contracted first, then the 2D plane as
/// two matrix products.
fn yz_slice_of(fvs: &Fvs, i: f64, zoom: usize, o: [usize; 3], at: [usize; 3]) -> (usize, usize, Vec<f64>) {
    let hd = fvs.header();
    let (d, b) = (hd.dims, [0, 1, 2].map(|a| hd.border[a] + at[a]));
    let full = full_spectrum(fvs);
    let wx = naive::interp_weights(d[0], i + b[0] as f64, false);
    // plane[ky][kz] = Σ_kx wx·F
    let mut plane = vec![C64::new(0.0, 0.0); d[1] * d[2]];
    for kz in 0..d[2] {
        for ky in 0..d[1] {
            let mut s = C64::new(0.0, 0.0);
            for kx in 0..d[0] {
                s += wx[kx] * full[kx + d[0] * (ky + d[1] * kz)];
            }
            plane[ky + d[1] * kz] = s;
        }
    }
    let (mj, mk) = ((o[1] - 1) * zoom + 1, (o[2] - 1) * zoom + 1);
    let wy: Vec<Vec<C64>> =
        (0..mj).map(|j| naive::interp_weights(d[1], j as f64 / zoom as f64 + b[1] as f64, false)).collect();
    let wz: Vec<Vec<C64>> =
        (0..mk).map(|k| naive::interp_weights(d[2], k as f64 / zoom as f64 + b[2] as f64, false)).collect();
    // rows[kz][j] = Σ_ky wy[j][ky]·plane[ky][kz]
    let mut rows = vec![C64::new(0.0, 0.0); d[2] * mj];
    for kz in 0..d[2] {
        for (j, w) in wy.iter().enumerate() {
            rows[kz * mj + j] = (0..d[1]).map(|ky| w[ky] * plane[ky + d[1] * kz]).sum();
        }
    }
    let mut out = vec![0.0; mj * mk];
    for (k, w) in wz.iter().enumerate() {
        for j in 0..mj {
            out[k * mj + j] = (0..d[2]).map(|kz| w[kz] * rows[kz * mj + j]).sum::<C64>().re;
        }
    }
    (mj, mk, out)
}

/// Max error of the zoomed y–z slice through x = `i` of a prepared ρ_ml against ρ_ml: within 3
/// samples of a z face (and not of a y face), within 3 samples of a y face, and in the interior
/// (further than 3 from every face).
fn face_errors(fvs: &Fvs, i: f64, zoom: usize) -> [f64; 3] {
    face_errors_of(fvs, i, zoom, 0).0
}

/// [`face_errors`] of ρ_ml's box at input offset (0, `at`, `at`) of the prepared file, and where
/// (y, z) the y-face maximum is.
fn face_errors_of(fvs: &Fvs, i: f64, zoom: usize, at: usize) -> ([f64; 3], [f64; 2]) {
    let o = MarschnerLobb::DIMS;
    let (mj, mk, v) = yz_slice_of(fvs, i, zoom, o, [0, at, at]);
    let [_, ny, nz] = o;
    let mut where_y = [0.0; 2];
    let (mut ez, mut ey, mut ein) = (0f64, 0f64, 0f64);
    for k in 0..mk {
        for j in 0..mj {
            let (y, z) = (j as f64 / zoom as f64, k as f64 / zoom as f64);
            let e = (v[k * mj + j] - MarschnerLobb.value([i, y, z])).abs();
            let near_z = z <= 3.0 || z >= (nz - 1) as f64 - 3.0;
            let near_y = y <= 3.0 || y >= (ny - 1) as f64 - 3.0;
            match (near_z, near_y) {
                (true, false) => ez = ez.max(e),
                (_, true) => {
                    if e > ey {
                        ey = e;
                        where_y = [y, z];
                    }
                }
                (false, false) => ein = ein.max(e),
            }
        }
    }
    ([ez, ey, ein], where_y)
}

/// ρ_ml continued by its own formula `b` samples beyond its y and z faces (x: its 41 samples).
struct MarschnerLobbBeyond {
    b: usize,
}

impl Field for MarschnerLobbBeyond {
    fn dims(&self) -> [usize; 3] {
        let [x, y, z] = MarschnerLobb::DIMS;
        [x, y + 2 * self.b, z + 2 * self.b]
    }
    fn spacing(&self) -> [f64; 3] {
        MarschnerLobb.spacing()
    }
    fn value(&self, p: [f64; 3]) -> f64 {
        let b = self.b as f64;
        MarschnerLobb.value([p[0], p[1] - b, p[2] - b])
    }
    fn gradient(&self, _: [f64; 3]) -> [f64; 3] {
        [0.0; 3]
    }
}

/// Measurement (not a check): the ρ_ml slice-zoom face errors for every fill and border, and with
/// the border holding ρ_ml's own continuation (what an ideal fill would store), printed.
/// `cargo test --release --test prep_border_fill -- --ignored measure_rho_ml_faces --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_rho_ml_faces() {
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for (fill, border) in [
        (BorderFill::Zero, 1),
        (BorderFill::Blend, 4),
        (BorderFill::Slope, 1),
        (BorderFill::Slope, 4),
        (BorderFill::Slope, 8),
        (BorderFill::Slope, 16),
        (BorderFill::Curvature, 4),
        (BorderFill::Curvature, 8),
    ] {
        let f = prep(&MarschnerLobb, &PrepOptions { fill, border, ..Default::default() }, &dir.path().join("m.fvs"));
        rows.push((format!("{} border {border}", fill.name()), f, 0));
    }
    for b in [4usize, 8, 16] {
        let f = prep(&MarschnerLobbBeyond { b }, &PrepOptions::default(), &dir.path().join(format!("b{b}.fvs")));
        rows.push((format!("rho_ml itself {b} beyond y, z faces, then slope border 4"), f, b));
    }
    for (name, f, at) in &rows {
        for i in [20.0, 30.0] {
            let ([ez, ey, ein], w) = face_errors_of(f, i, 4, *at);
            println!(
                "| {name} | x = {i} | {ez:.4} | {ey:.4} (at y = {:.2}, z = {:.2}) | {ein:.4} | {:.1} |",
                w[0],
                w[1],
                ey / ein
            );
        }
    }
}

#[test]
fn rho_ml_slice_zoom_near_its_faces() {
    let dir = tempfile::tempdir().unwrap();
    let fvs = prep(&MarschnerLobb, &PrepOptions::default(), &dir.path().join("ml.fvs"));
    let zero = PrepOptions { fill: BorderFill::Zero, border: 1, ..Default::default() };
    let fz = prep(&MarschnerLobb, &zero, &dir.path().join("ml0.fvs"));
    for i in [20.0, 30.0] {
        let [ez, ey, ein] = face_errors(&fvs, i, 4);
        let [ez0, ey0, ein0] = face_errors(&fz, i, 4);
        eprintln!(
            "rho_ml y–z slice x = {i}, zoom 4: default fill z faces {ez:.4}, y faces {ey:.4}, interior {ein:.4}; \
             zero border {ez0:.4}, {ey0:.4}, {ein0:.4}"
        );
        // The z seam (a jump of 0.8 with the zero border) is gone: near the z faces the error is that
        // of the interior. (Near the y faces of these slices ρ_ml oscillates at 0.47 cycles/voxel,
        // just under Nyquist: there no fill brings the error to the interior's, see
        // docs/BENCHMARKS.md "Border fills".)
        assert!(ez <= 2.0 * ein, "x = {i}: z faces {ez} vs interior {ein}");
        assert!(ez0 > 2.0 * ein0 && ez0 > 5.0 * ez, "the zero border's seam dominates: {ez0} vs {ein0}, {ez}");
    }
}

/// A smooth bump that is exactly zero within 5 voxels of every face.
struct InnerBump {
    dims: [usize; 3],
}

impl Field for InnerBump {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn spacing(&self) -> [f64; 3] {
        [1.0; 3]
    }
    fn value(&self, p: [f64; 3]) -> f64 {
        let mut v = 1.0;
        for a in 0..3 {
            let (lo, hi) = (5.0, self.dims[a] as f64 - 6.0);
            if p[a] <= lo || p[a] >= hi {
                return 0.0;
            }
            v *= (std::f64::consts::PI * (p[a] - lo) / (hi - lo)).sin().powi(4);
        }
        v
    }
    fn gradient(&self, _: [f64; 3]) -> [f64; 3] {
        [0.0; 3]
    }
}

#[test]
fn nothing_to_fill_renders_as_the_zero_border() {
    let field = InnerBump { dims: [23, 20, 17] };
    let dir = tempfile::tempdir().unwrap();
    let border = fv::prep::default_border(fv::prep::DEFAULT_FILL);
    let filled = prep(&field, &PrepOptions::default(), &dir.path().join("f.fvs"));
    let zero =
        prep(&field, &PrepOptions { fill: BorderFill::Zero, border, ..Default::default() }, &dir.path().join("z.fvs"));
    assert_eq!(filled.header().dims, zero.header().dims);
    let look = look(&ramp(0.0, 1.0));
    for v in VIEWS {
        let plan = RenderPlan::new(&geom(&filled), &dvr_options(v, 3.0, 0.5)).unwrap();
        let (a, _) = render::render_file(&filled, &plan, &look, dir.path(), true).unwrap();
        let (b, _) = render::render_file(&zero, &plan, &look, dir.path(), true).unwrap();
        let worst = (0..4).flat_map(|c| a.ch[c].iter().zip(&b.ch[c]).map(|(x, y)| (x - y).abs())).fold(0f32, f32::max);
        assert!(worst <= 1e-6, "view {v:?}: max difference {worst}");
    }
}

/// Measurement (not a check): RMS against the ray caster for every fill and border, printed.
/// `cargo test --release --test prep_border_fill -- --ignored measure_fills --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_fills() {
    let bl = bandlimited_scene();
    let fields: [(&str, &dyn Field, [f64; 2]); 2] =
        [("bandlimited", &bl, [0.0, 0.0]), ("rho_mlext", &MarschnerLobbExt, [0.0, 1.0])];
    let dir = tempfile::tempdir().unwrap();
    let step: f64 = std::env::var("FV_STEP").ok().and_then(|s| s.parse().ok()).unwrap_or(0.1);
    for (name, field, range) in fields {
        let cases = [
            (BorderFill::Zero, 0),
            (BorderFill::Zero, 1),
            (BorderFill::Zero, 4),
            (BorderFill::Blend, 4),
            (BorderFill::Slope, 1),
            (BorderFill::Slope, 4),
            (BorderFill::Slope, 8),
            (BorderFill::Curvature, 4),
        ];
        for (fill, border) in cases {
            {
                let fvs = prep(field, &PrepOptions { fill, border, ..Default::default() }, &dir.path().join("m.fvs"));
                let (lo, hi) = if name == "bandlimited" {
                    (fvs.header().value_min, fvs.header().value_max)
                } else {
                    (range[0], range[1])
                };
                let rms = rms_against_ray_caster(field, &[&fvs], &ramp(lo, hi), step, 4).remove(0);
                println!(
                    "{name} fill {} border {border} dims {:?} step {step}: RMS {:?} (views {VIEWS:?} × zoom 4, 10)",
                    fill.name(),
                    fvs.header().dims,
                    rms.iter().map(|r| (r * 1e4).round() / 1e4).collect::<Vec<_>>()
                );
            }
        }
    }
}
