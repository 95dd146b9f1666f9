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
        space_skip: true,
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

/// The axes (u, w), u < w, of the plane that holds axis `fixed` constant: y–z for x, x–z for y,
/// x–y for z.
fn in_plane(fixed: usize) -> (usize, usize) {
    match fixed {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

const AXIS: [&str; 3] = ["x", "y", "z"];

/// The naive oracle of a prepared file: its full spectrum (f64) and where an input box sits in it,
/// independent of fv's render pipeline.
struct Oracle {
    full: Vec<C64>,
    d: [usize; 3],
    /// Stored coordinate of the box's sample 0 on each axis: the border plus the box's input offset.
    b: [usize; 3],
}

impl Oracle {
    /// The box at input offset `at` of the prepared file.
    fn new(fvs: &Fvs, at: [usize; 3]) -> Self {
        let hd = fvs.header();
        Oracle { full: full_spectrum(fvs), d: hd.dims, b: [0, 1, 2].map(|a| hd.border[a] + at[a]) }
    }

    /// The stored volume's trigonometric interpolant on the plane that holds axis `fixed` at input
    /// voxel coordinate `c`, over the box of `o` samples, zoom `zoom` on the in-plane axes
    /// (u, w) = `in_plane(fixed)`: points u = j/zoom, w = k/zoom, returned as (mj, mk, v[k·mj + j]).
    /// By the naive oracle's weights: axis `fixed` contracted first, in one pass over the spectrum
    /// in storage order (for z: plane by plane), then the 2D plane as two matrix products.
    fn plane(&self, fixed: usize, c: f64, zoom: usize, o: [usize; 3]) -> (usize, usize, Vec<f64>) {
        let (d, b, full) = (self.d, self.b, &self.full);
        let (u, w) = in_plane(fixed);
        let wf = naive::interp_weights(d[fixed], c + b[fixed] as f64, false);
        // plane[ku + d[u]·kw] = Σ_kf wf[kf]·F
        let mut plane = vec![C64::new(0.0, 0.0); d[u] * d[w]];
        for kz in 0..d[2] {
            for ky in 0..d[1] {
                let row = &full[d[0] * (ky + d[1] * kz)..][..d[0]];
                match fixed {
                    0 => plane[ky + d[1] * kz] = wf.iter().zip(row).map(|(a, f)| a * f).sum(),
                    1 => {
                        let a = wf[ky];
                        for (p, f) in plane[d[0] * kz..][..d[0]].iter_mut().zip(row) {
                            *p += a * f;
                        }
                    }
                    _ => {
                        let a = wf[kz];
                        for (p, f) in plane[d[0] * ky..][..d[0]].iter_mut().zip(row) {
                            *p += a * f;
                        }
                    }
                }
            }
        }
        let (mj, mk) = ((o[u] - 1) * zoom + 1, (o[w] - 1) * zoom + 1);
        let weights = |a: usize, m: usize| -> Vec<Vec<C64>> {
            (0..m).map(|j| naive::interp_weights(d[a], j as f64 / zoom as f64 + b[a] as f64, false)).collect()
        };
        let (wu, ww) = (weights(u, mj), weights(w, mk));
        // rows[kw][j] = Σ_ku wu[j][ku]·plane[ku][kw]
        let mut rows = vec![C64::new(0.0, 0.0); d[w] * mj];
        for kw in 0..d[w] {
            let col = &plane[d[u] * kw..][..d[u]];
            for (j, wj) in wu.iter().enumerate() {
                rows[kw * mj + j] = wj.iter().zip(col).map(|(a, p)| a * p).sum();
            }
        }
        let mut out = vec![0.0; mj * mk];
        for (k, wk) in ww.iter().enumerate() {
            for j in 0..mj {
                out[k * mj + j] = (0..d[w]).map(|kw| wk[kw] * rows[kw * mj + j]).sum::<C64>().re;
            }
        }
        (mj, mk, out)
    }
}

/// Max errors of a zoomed plane of a prepared ρ_ml against ρ_ml, classified by the in-plane axes
/// (u, w) only: within 3 samples of a u face (corners included), within 3 samples of a w face (and
/// not of a u face), and the interior (further than 3 samples from every face of u and w).
#[derive(Clone, Copy, Debug)]
struct FaceErrors {
    /// [u faces, w faces]
    near: [f64; 2],
    interior: f64,
    /// (u, w) of the largest face error
    worst: [f64; 2],
}

impl FaceErrors {
    fn face(&self) -> f64 {
        self.near[0].max(self.near[1])
    }
    /// The ratio: max error within 3 samples of a face over the interior max error.
    fn ratio(&self) -> f64 {
        self.face() / self.interior
    }
}

/// [`FaceErrors`] of the plane holding axis `fixed` at input voxel `c` of the ρ_ml box of `oracle`,
/// zoom `zoom`.
fn plane_errors(oracle: &Oracle, fixed: usize, c: f64, zoom: usize) -> FaceErrors {
    let o = MarschnerLobb::DIMS;
    let (u, w) = in_plane(fixed);
    let (mj, mk, v) = oracle.plane(fixed, c, zoom, o);
    let near = |a: usize, t: f64| t <= 3.0 || t >= (o[a] - 1) as f64 - 3.0;
    let mut r = FaceErrors { near: [0.0; 2], interior: 0.0, worst: [0.0; 2] };
    for k in 0..mk {
        for j in 0..mj {
            let (pu, pw) = (j as f64 / zoom as f64, k as f64 / zoom as f64);
            let mut p = [c; 3];
            p[u] = pu;
            p[w] = pw;
            let e = (v[k * mj + j] - MarschnerLobb.value(p)).abs();
            assert!(e.is_finite(), "{} = {c}: error {e} at {p:?}", AXIS[fixed]);
            let slot = match (near(u, pu), near(w, pw)) {
                (true, _) => 0,
                (false, true) => 1,
                (false, false) => {
                    r.interior = r.interior.max(e);
                    continue;
                }
            };
            if e > r.face() {
                r.worst = [pu, pw];
            }
            r.near[slot] = r.near[slot].max(e);
        }
    }
    r
}

/// Planes of one orientation (axis `fixed` at 0, 1, …, 40, or at 0.5, 1.5, …, 39.5): per plane, and
/// the maxima over the orientation.
struct Orientation {
    fixed: usize,
    /// (coordinate on axis `fixed`, errors) per plane
    planes: Vec<(f64, FaceErrors)>,
    /// largest face error of all planes, and its plane
    face: (f64, f64),
    /// largest interior error of all planes, and its plane
    interior: (f64, f64),
}

impl Orientation {
    /// Every input voxel plane.
    fn of(oracle: &Oracle, fixed: usize, zoom: usize) -> Self {
        Self::at(oracle, fixed, zoom, 0.0)
    }
    /// The planes `offset` + 0, 1, … within the box (`offset` in [0, 1)).
    fn at(oracle: &Oracle, fixed: usize, zoom: usize, offset: f64) -> Self {
        let n = MarschnerLobb::DIMS[fixed] - if offset > 0.0 { 1 } else { 0 };
        let planes: Vec<(f64, FaceErrors)> =
            (0..n).map(|c| c as f64 + offset).map(|c| (c, plane_errors(oracle, fixed, c, zoom))).collect();
        let arg = |f: &dyn Fn(&FaceErrors) -> f64| {
            planes.iter().map(|(c, e)| (f(e), *c)).fold((0f64, 0.0), |m, x| if x.0 > m.0 { x } else { m })
        };
        let (face, interior) = (arg(&|e| e.face()), arg(&|e| e.interior));
        Orientation { fixed, planes, face, interior }
    }
    /// The criterion over the orientation as a whole: max face error over max interior error.
    fn ratio(&self) -> f64 {
        self.face.0 / self.interior.0
    }
    /// [`Self::ratio`] with the classification of the box instead of the plane: a plane within 3
    /// samples of a face of axis `fixed` is near a face everywhere, and only the other planes'
    /// in-plane interiors are interior. Returns (face max, interior max).
    fn box_maxima(&self) -> (f64, f64) {
        let n = (MarschnerLobb::DIMS[self.fixed] - 1) as f64;
        let (mut face, mut inner) = (0f64, 0f64);
        for (c, e) in &self.planes {
            if *c <= 3.0 || *c >= n - 3.0 {
                face = face.max(e.face()).max(e.interior);
            } else {
                face = face.max(e.face());
                inner = inner.max(e.interior);
            }
        }
        (face, inner)
    }
    /// The planes whose own ratio exceeds 2.
    fn over(&self) -> Vec<(f64, FaceErrors)> {
        self.planes.iter().copied().filter(|(_, e)| e.ratio() > 2.0).collect()
    }
    /// One line: planes over 2× (coordinate and ratio), the largest per-plane ratio, the maxima over
    /// the orientation and their ratio.
    fn summary(&self) -> String {
        let (u, w) = in_plane(self.fixed);
        let a = AXIS[self.fixed];
        let over = self.over();
        let (worst, at) =
            self.planes.iter().map(|(c, e)| (e.ratio(), *c)).fold((0f64, 0.0), |m, x| if x.0 > m.0 { x } else { m });
        let (first, last) = (self.planes[0].0, self.planes[self.planes.len() - 1].0);
        format!(
            "| {}–{} ({a} = {first}…{last}) | {} of {}: {} | {worst:.2} ({a} = {at}) | {:.4} ({a} = {}) | {:.4} ({a} = {}) | {:.2} | {:.2} |",
            AXIS[u],
            AXIS[w],
            over.len(),
            self.planes.len(),
            over.iter().map(|(c, e)| format!("{c} ({:.1})", e.ratio())).collect::<Vec<_>>().join(", "),
            self.face.0,
            self.face.1,
            self.interior.0,
            self.interior.1,
            self.ratio(),
            self.box_maxima().0 / self.box_maxima().1
        )
    }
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
        (BorderFill::Predict, 8),
        (BorderFill::Predict, 10),
        (BorderFill::Predict, 12),
    ] {
        let f = prep(&MarschnerLobb, &PrepOptions { fill, border, ..Default::default() }, &dir.path().join("m.fvs"));
        rows.push((format!("{} border {border}", fill.name()), f, 0));
    }
    for b in [4usize, 8, 16] {
        let opts = PrepOptions { fill: BorderFill::Slope, border: 4, ..Default::default() };
        let f = prep(&MarschnerLobbBeyond { b }, &opts, &dir.path().join(format!("b{b}.fvs")));
        rows.push((format!("rho_ml itself {b} beyond y, z faces, then slope border 4"), f, b));
    }
    // FV_X="0 5 10": other y–z planes than x = 20 and 30.
    let xs: Vec<f64> = std::env::var("FV_X")
        .map(|v| v.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .unwrap_or(vec![20.0, 30.0]);
    for (name, f, at) in &rows {
        let oracle = Oracle::new(f, [0, *at, *at]);
        for &i in &xs {
            let e = plane_errors(&oracle, 0, i, 4);
            let [ey, ez] = e.near;
            println!(
                "| {name} | x = {i} | {ez:.4} | {ey:.4} | {:.4} | {:.1} | face max at y = {:.2}, z = {:.2} |",
                e.interior,
                ey / e.interior,
                e.worst[0],
                e.worst[1]
            );
        }
    }
}

/// Measurement (not a check): the ρ_ml slice zoom (×4) on every plane of every orientation, for the
/// default prep and for the zero border 1: per plane the max error within 3 samples of a face of
/// each in-plane axis and in the interior, and per orientation the planes over 2× and the maxima.
/// `FV_OFFSET=0.5`: the planes between the input voxels instead (0.5, 1.5, …, 39.5).
/// `cargo test --release --test prep_border_fill -- --ignored measure_rho_ml_planes --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_rho_ml_planes() {
    let dir = tempfile::tempdir().unwrap();
    let preps = [
        ("default (predict, border 8)", PrepOptions::default()),
        ("zero, border 1", PrepOptions { fill: BorderFill::Zero, border: 1, ..Default::default() }),
    ];
    let offset: f64 = std::env::var("FV_OFFSET").ok().map(|v| v.parse().unwrap()).unwrap_or(0.0);
    let mut summary = Vec::new();
    for (name, opts) in preps {
        let f = prep(&MarschnerLobb, &opts, &dir.path().join("m.fvs"));
        let (fill, dims) = (f.header().fill, f.header().dims);
        println!("\n{name}: fill {fill:?}, stored {dims:?}");
        let oracle = Oracle::new(&f, [0; 3]);
        for fixed in [0, 1, 2] {
            let (u, w) = in_plane(fixed);
            let o = Orientation::at(&oracle, fixed, 4, offset);
            println!(
                "\n| {} | {} faces | {} faces | interior | ratio | largest face error at |",
                AXIS[fixed], AXIS[u], AXIS[w]
            );
            println!("|---|---|---|---|---|---|");
            for (c, e) in &o.planes {
                println!(
                    "| {c} | {:.4} | {:.4} | {:.4} | {:.2}{} | {} = {:.2}, {} = {:.2} |",
                    e.near[0],
                    e.near[1],
                    e.interior,
                    e.ratio(),
                    if e.ratio() > 2.0 { " **> 2**" } else { "" },
                    AXIS[u],
                    e.worst[0],
                    AXIS[w],
                    e.worst[1]
                );
            }
            summary.push(format!("| {name} {}", o.summary()));
        }
    }
    println!("\n| prep | planes | planes with ratio > 2 (ratio) | largest ratio | max face error | max interior error | whole orientation | whole, box classification |");
    println!("|---|---|---|---|---|---|---|---|");
    for s in summary {
        println!("{s}");
    }
}

/// The criterion for a slice zoom of ρ_ml (non-periodic on every axis), in every
/// orientation: the stored volume's trigonometric interpolant by the naive oracle (independent of
/// fv's render pipeline) on planes through input voxels, zoom 4, against ρ_ml; the error within 3
/// samples of a face of either in-plane axis against the interior's (further than 3 from every
/// in-plane face).
#[test]
fn rho_ml_slice_zoom_near_its_faces() {
    let dir = tempfile::tempdir().unwrap();
    let fvs = prep(&MarschnerLobb, &PrepOptions::default(), &dir.path().join("ml.fvs"));
    let zero = PrepOptions { fill: BorderFill::Zero, border: 1, ..Default::default() };
    let fz = prep(&MarschnerLobb, &zero, &dir.path().join("ml0.fvs"));
    let (od, oz) = (Oracle::new(&fvs, [0; 3]), Oracle::new(&fz, [0; 3]));
    // The three orientations' planes through (20, 20, 20) agree on the lines they share.
    let (mj, _, yz) = od.plane(0, 20.0, 4, MarschnerLobb::DIMS);
    let (_, _, xz) = od.plane(1, 20.0, 4, MarschnerLobb::DIMS);
    let (_, _, xy) = od.plane(2, 20.0, 4, MarschnerLobb::DIMS);
    for t in 0..mj {
        // x = 20, z = 20 (y = t/4); y = 20, z = 20 (x = t/4); x = 20, y = 20 (z = t/4)
        let (a, b) = (yz[80 * mj + t], xy[t * mj + 80]);
        let (c, d) = (xz[80 * mj + t], xy[80 * mj + t]);
        let (e, f) = (yz[t * mj + 80], xz[t * mj + 80]);
        assert!(
            (a - b).abs() < 1e-9 && (c - d).abs() < 1e-9 && (e - f).abs() < 1e-9,
            "t = {t}: {a} {b}, {c} {d}, {e} {f}"
        );
    }
    // The central plane of each orientation (and the y–z plane x = 30 of the first check):
    // within 3 samples of a face of each in-plane axis at most twice the interior's error. Faces x
    // and y: ρ_ml's chirp at up to 0.47 cycles/voxel, which the default continues by each line's
    // predictor; faces z: ρ_ml's seam, a jump of 0.8 with the zero border, `slope` in the default.
    for (fixed, c) in [(0, 20.0), (0, 30.0), (1, 20.0), (2, 20.0)] {
        let (u, w) = in_plane(fixed);
        let (e, e0) = (plane_errors(&od, fixed, c, 4), plane_errors(&oz, fixed, c, 4));
        eprintln!(
            "rho_ml {}–{} slice {} = {c}, zoom 4: default {} faces {:.4}, {} faces {:.4}, interior {:.4} \
             ({:.2}×); zero border 1 {:.4}, {:.4}, {:.4} ({:.2}×)",
            AXIS[u],
            AXIS[w],
            AXIS[fixed],
            AXIS[u],
            e.near[0],
            AXIS[w],
            e.near[1],
            e.interior,
            e.ratio(),
            e0.near[0],
            e0.near[1],
            e0.interior,
            e0.ratio()
        );
        assert!(e.ratio() <= 2.0, "{} = {c}: faces {:?} vs interior {}", AXIS[fixed], e.near, e.interior);
        assert!(
            e0.ratio() > 2.0 && e0.face() > 5.0 * e.face(),
            "{} = {c}: the zero border's seam dominates: {e0:?} vs default {e:?}",
            AXIS[fixed]
        );
    }
    // Every plane of every orientation, on the input voxels (0…40 on the fixed axis) and between
    // them (0.5…39.5): over the orientation as a whole, the largest face error is at most twice the
    // largest interior error, and the zero border's is not. On the voxel planes with the planes'
    // own classification; on the planes between them with the box's (a plane within 3 samples of a
    // face of the fixed axis is near a face everywhere: with the planes' own, the zero border's
    // x = 0.5 plane ringing everywhere makes its whole-orientation ratio 1.98). Plane by plane the
    // ratio exceeds 2 on some planes (docs/BENCHMARKS.md "Border fills"), where the interior error
    // is small; the face errors there stay below the orientation's largest interior error.
    for fixed in [0, 1, 2] {
        let a = AXIS[fixed];
        let (o, o0) = (Orientation::of(&od, fixed, 4), Orientation::of(&oz, fixed, 4));
        let (h, h0) = (Orientation::at(&od, fixed, 4, 0.5), Orientation::at(&oz, fixed, 4, 0.5));
        for (name, x) in [("default", &o), ("zero border 1", &o0), ("default", &h), ("zero border 1", &h0)] {
            eprintln!("{name}: {}", x.summary());
        }
        assert!(o.ratio() <= 2.0, "{a} planes: face max {:?} vs interior max {:?}", o.face, o.interior);
        assert!(o0.ratio() > 2.0, "{a} planes, zero border 1: {:?} vs {:?}", o0.face, o0.interior);
        for (x, x0) in [(&o, &o0), (&h, &h0)] {
            let ((f, i), (f0, i0)) = (x.box_maxima(), x0.box_maxima());
            assert!(f <= 2.0 * i, "{a} planes from {}, box classification: {f} vs {i}", x.planes[0].0);
            assert!(
                f0 > 2.0 * i0,
                "{a} planes from {}, zero border 1, box classification: {f0} vs {i0}",
                x.planes[0].0
            );
            for (c, e) in x.over() {
                assert!(
                    e.face() <= x.interior.0,
                    "{a} = {c}: face error {e:?} above the largest interior error {:?}",
                    x.interior
                );
            }
        }
    }
}

/// What no border fill can beat (issue #11's face criterion plane by plane). A fill sees only the
/// samples; the best it can store is ρ_ml's own continuation. Here the y–z planes x = 0…40 are
/// interpolated from ρ_ml's exact values on a grid continued `keep` voxels beyond every face, then
/// tapered (a C^∞ step) to a constant over the next `margin − keep`, so that the periodic
/// extension's seam lies `margin` voxels from the data: the trigonometric interpolant of the
/// samples an ideal fill would store, by the periodic Dirichlet kernel (no fv code; ρ_ml written
/// out here). Zoom 4, faces and interior as in `plane_errors`. The central plane and x = 30 stay
/// within 2×, and so does every orientation as a whole, but planes x = 13, 17, 23 and 27 exceed 2×
/// in both settings: there ρ_ml's chirp, near Nyquist at r ≈ 1, aliases in the samples themselves,
/// so the per-plane ratio is a property of the sampled data, not of a fill.
#[test]
fn an_exact_continuation_also_exceeds_twice_the_interior_on_some_planes() {
    use std::f64::consts::PI;
    let rho = |x: f64, y: f64, z: f64| {
        let r = (x * x + y * y).sqrt();
        (1.0 - (PI * z / 2.0).sin() + 0.25 * (1.0 + (2.0 * PI * 6.0 * (PI * r / 2.0).cos()).cos())) / 2.5
    };
    // the formula is fv's ρ_ml on the data's voxels (voxel i ↔ −1 + i/20)
    for p in [[0.0, 0.0, 0.0], [3.0, 17.0, 40.0], [40.0, 21.5, 9.25]] {
        let v = rho(-1.0 + p[0] / 20.0, -1.0 + p[1] / 20.0, -1.0 + p[2] / 20.0);
        assert!((v - MarschnerLobb.value(p)).abs() < 1e-12, "{p:?}");
    }
    let dirichlet = |t: f64, l: usize| {
        let s = (PI * t / l as f64).sin();
        if s.abs() < 1e-14 {
            1.0
        } else {
            (PI * t).sin() / (l as f64 * s)
        }
    };
    let step = |u: f64| {
        let f = |u: f64| if u > 0.0 { (-1.0 / u).exp() } else { 0.0 };
        let u = u.clamp(0.0, 1.0);
        f(u) / (f(u) + f(1.0 - u))
    };
    let zoom = 4usize;
    let m = 40 * zoom + 1;
    for (margin, keep) in [(60i64, 20i64), (120, 60)] {
        let l = (41 + 2 * margin) as usize; // odd
        let idx: Vec<i64> = (-margin..41 + margin).collect();
        let w: Vec<f64> =
            idx.iter().map(|&i| 1.0 - step(((-i).max(i - 40) - keep).max(0) as f64 / (margin - keep) as f64)).collect();
        // interpolation weights of the zoomed points t = k/4 on the samples idx
        let wt: Vec<f64> = (0..m)
            .flat_map(|k| idx.iter().map(move |&i| (k as f64 / zoom as f64, i)))
            .map(|(t, i)| dirichlet(t - i as f64, l))
            .collect();
        let mut over = Vec::new();
        let (mut face_max, mut int_max) = (0f64, 0f64);
        let mut ratio_at = std::collections::BTreeMap::new();
        for c in 0..41usize {
            let x = -1.0 + c as f64 / 20.0;
            // samples s[j][k] (y index j, z index k), tapered to 0.5 far out
            let s: Vec<f64> = (0..l * l)
                .map(|jk| {
                    let (j, k) = (jk / l, jk % l);
                    let ww = w[j] * w[k];
                    rho(x, -1.0 + idx[j] as f64 / 20.0, -1.0 + idx[k] as f64 / 20.0) * ww + 0.5 * (1.0 - ww)
                })
                .collect();
            // a[ty][k] = Σ_j wt[ty][j] s[j][k]; v[ty][tz] = Σ_k a[ty][k] wt[tz][k]
            let mut a = vec![0f64; m * l];
            for ty in 0..m {
                for j in 0..l {
                    let wj = wt[ty * l + j];
                    let (row, src) = (&mut a[ty * l..(ty + 1) * l], &s[j * l..(j + 1) * l]);
                    for k in 0..l {
                        row[k] += wj * src[k];
                    }
                }
            }
            let near = |t: f64| t <= 3.0 || t >= 37.0;
            let (mut fe, mut ie) = (0f64, 0f64);
            for ty in 0..m {
                for tz in 0..m {
                    let v: f64 = (0..l).map(|k| a[ty * l + k] * wt[tz * l + k]).sum();
                    let (py, pz) = (ty as f64 / zoom as f64, tz as f64 / zoom as f64);
                    let e = (v - rho(x, -1.0 + py / 20.0, -1.0 + pz / 20.0)).abs();
                    if near(py) || near(pz) {
                        fe = fe.max(e);
                    } else {
                        ie = ie.max(e);
                    }
                }
            }
            face_max = face_max.max(fe);
            int_max = int_max.max(ie);
            ratio_at.insert(c, fe / ie);
            if fe > 2.0 * ie {
                over.push(c);
            }
        }
        let worst = ratio_at.values().fold(0f64, |a, &b| a.max(b));
        println!(
            "ρ_ml continued exactly {keep} voxels beyond its faces (seam {margin} away): y–z planes with face error \
             > 2× interior: {over:?}, largest ratio {worst:.2}; x = 20: {:.2}, x = 30: {:.2}; whole orientation \
             {:.2} (face max {face_max:.4}, interior max {int_max:.4})",
            ratio_at[&20],
            ratio_at[&30],
            face_max / int_max
        );
        for c in [13, 17, 23, 27] {
            assert!(over.contains(&c), "keep {keep}: plane x = {c} within 2× ({:.3})", ratio_at[&c]);
        }
        assert!(ratio_at[&20] <= 2.0 && ratio_at[&30] <= 2.0 && face_max <= 2.0 * int_max);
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

// ---- Measurement: the predictor's order, fit length and continuation chosen by simulation ----
// (`measure_predict_sim`): each line of ρ_ml continued in the test by a predictor (Burg's, the
// forward–backward least-squares one, or that one with the library's bound), then prepared with the
// slope fill, and the face errors of every y–z plane printed.

fn sim_burg(x: &[f64], p: usize) -> Vec<f64> {
    let n = x.len();
    let (mut f, mut b) = (x.to_vec(), x.to_vec());
    let mut a = vec![1.0];
    for m in 0..p.min(n.saturating_sub(1)) {
        let (mut num, mut den) = (0.0, 0.0);
        for i in m + 1..n {
            num += f[i] * b[i - 1];
            den += f[i] * f[i] + b[i - 1] * b[i - 1];
        }
        if den <= 1e-300 {
            break;
        }
        let k = -2.0 * num / den;
        for i in (m + 1..n).rev() {
            let fi = f[i] + k * b[i - 1];
            let bi = b[i - 1] + k * f[i];
            f[i] = fi;
            b[i] = bi;
        }
        let mut na = a.clone();
        na.push(0.0);
        for j in 1..=m + 1 {
            na[j] = a.get(j).copied().unwrap_or(0.0) + k * a[m + 1 - j];
        }
        a = na;
    }
    a[1..].to_vec()
}

fn sim_fbls(x: &[f64], p: usize) -> Vec<f64> {
    let n = x.len();
    let mut m = vec![vec![0.0; p + 1]; p];
    for i in 1..=p {
        for j in 0..=p {
            let mut s = 0.0;
            for t in p..n {
                s += x[t - i] * x[t - j] + x[t - p + i] * x[t - p + j];
            }
            if j == 0 {
                m[i - 1][p] = -s;
            } else {
                m[i - 1][j - 1] = s;
            }
        }
    }
    for c in 0..p {
        let piv = (c..p).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs())).unwrap();
        m.swap(c, piv);
        let d = m[c][c];
        if d.abs() < 1e-300 {
            return vec![0.0; p];
        }
        for r in 0..p {
            if r != c {
                let f = m[r][c] / d;
                for k in c..=p {
                    m[r][k] -= f * m[c][k];
                }
            }
        }
    }
    (0..p).map(|i| m[i][p] / m[i][i]).collect()
}

/// e samples continuing `x` beyond its end: the last `l` samples minus the face value, AR(p).
fn sim_extend(x: &[f64], p: usize, l: usize, e: usize, meth: u8) -> Vec<f64> {
    let n = x.len();
    let l = l.min(n);
    let seg = &x[n - l..];
    let c = seg[l - 1];
    let s: Vec<f64> = seg.iter().map(|v| v - c).collect();
    let p = p.min(l.saturating_sub(1) / 2);
    let run = |a: &[f64]| {
        let mut h = s.clone();
        for _ in 0..e {
            let m = h.len();
            let v: f64 = -a.iter().enumerate().map(|(j, aj)| aj * h[m - 1 - j]).sum::<f64>();
            h.push(v);
        }
        h
    };
    let mut h = run(&if meth == 0 { sim_burg(&s, p) } else { sim_fbls(&s, p) });
    let big = s.iter().fold(0f64, |m, v| m.max(v.abs()));
    if meth == 2 && h[l..].iter().any(|v| v.abs() > 1.5 * big) {
        h = run(&sim_burg(&s, p));
    }
    h[l..].iter().map(|v| v + c).collect()
}

/// The line continued e samples on both sides; with `blend`, instead one period: x then a gap of
/// e samples, the C^∞ blend of the two faces' continuations.
fn sim_line(x: &[f64], p: usize, l: usize, e: usize, meth: u8, blend: bool) -> Vec<f64> {
    let hi = sim_extend(x, p, l, e, meth);
    let rev: Vec<f64> = x.iter().rev().copied().collect();
    let lo = sim_extend(&rev, p, l, e, meth);
    if blend {
        let mut out = x.to_vec();
        for t in 1..=e {
            let s = fv::prep::fill::smooth_step(t as f64 / (e + 1) as f64);
            out.push((1.0 - s) * hi[t - 1] + s * lo[e - t]);
        }
        return out;
    }
    lo.iter().rev().chain(x).chain(&hi).copied().collect()
}

struct Grid {
    dims: [usize; 3],
    v: Vec<f64>,
}

impl Field for Grid {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn spacing(&self) -> [f64; 3] {
        [0.05; 3]
    }
    fn value(&self, p: [f64; 3]) -> f64 {
        let i = p.map(|c| c.round() as usize);
        self.v[i[0] + self.dims[0] * (i[1] + self.dims[1] * i[2])]
    }
    fn gradient(&self, _: [f64; 3]) -> [f64; 3] {
        [0.0; 3]
    }
}

/// ρ_ml continued along the axes `axes` (in that order) by `sim_line`.
fn sim_grid(axes: &[usize], p: usize, l: usize, e: usize, meth: u8, blend: bool) -> Grid {
    let o = MarschnerLobb::DIMS;
    let mut g = Grid { dims: o, v: Vec::new() };
    for z in 0..o[2] {
        for y in 0..o[1] {
            for x in 0..o[0] {
                g.v.push(MarschnerLobb.value([x as f64, y as f64, z as f64]));
            }
        }
    }
    for &a in axes {
        let d = g.dims;
        let mut nd = d;
        nd[a] += if blend { e } else { 2 * e };
        let mut nv = vec![0.0; nd.iter().product()];
        let (u, w) = ([1, 0, 0][a], [2, 2, 1][a]);
        for j in 0..d[w] {
            for i in 0..d[u] {
                let at = |k: usize, dd: [usize; 3]| {
                    let mut c = [0; 3];
                    c[a] = k;
                    c[u] = i;
                    c[w] = j;
                    c[0] + dd[0] * (c[1] + dd[1] * c[2])
                };
                let line: Vec<f64> = (0..d[a]).map(|k| g.v[at(k, d)]).collect();
                for (k, v) in sim_line(&line, p, l, e, meth, blend).into_iter().enumerate() {
                    nv[at(k, nd)] = v;
                }
            }
        }
        g = Grid { dims: nd, v: nv };
    }
    g
}

/// Measurement (not a check). `FV_SIM="meth p l e axes [b|e] [border]"`, cases separated by commas:
/// meth 0 Burg, 1 forward–backward least squares, 2 the latter bounded (Burg if its continuation
/// leaves 1.5× the fitted deviations), 9 ρ_ml itself; order p, fit length l, e samples beyond each
/// face along `axes` (e.g. "yz"); `b`: instead the whole gap of e as the C^∞ blend of the two
/// continuations (prepared with `--border 0`); then the slope fill (or the fill named last) with
/// `border` (default 4).
/// `FV_SIM_X="0 1 2 …"`: the planes.
/// `FV_SIM="2 3 7 4 y e 4" cargo test --release --test prep_border_fill -- --ignored measure_predict_sim --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_predict_sim() {
    let dir = tempfile::tempdir().unwrap();
    let spec = std::env::var("FV_SIM").unwrap_or("0 4 12 4 yz".into());
    for case in spec.split(',') {
        let w: Vec<&str> = case.split_whitespace().collect();
        let (meth, p, l, e): (u8, usize, usize, usize) =
            (w[0].parse().unwrap(), w[1].parse().unwrap(), w[2].parse().unwrap(), w[3].parse().unwrap());
        let axes: Vec<usize> = w[4].chars().map(|c| (c as u8 - b'x') as usize).collect();
        let blend = w.get(5) == Some(&"b");
        let g = if meth == 9 {
            let m = MarschnerLobbBeyond { b: e };
            let d = m.dims();
            let mut v = Vec::new();
            for z in 0..d[2] {
                for y in 0..d[1] {
                    for x in 0..d[0] {
                        v.push(m.value([x as f64, y as f64, z as f64]));
                    }
                }
            }
            Grid { dims: d, v }
        } else {
            sim_grid(&axes, p, l, e, meth, blend)
        };
        let border = w.get(6).map(|b| b.parse().unwrap()).unwrap_or(4);
        let fill = w.get(7).map(|f| BorderFill::from_name(f).unwrap()).unwrap_or(BorderFill::Slope);
        let opts = if blend {
            PrepOptions { border: 0, fill, ..Default::default() }
        } else {
            PrepOptions { border, fill, ..Default::default() }
        };
        let f = prep(&g, &opts, &dir.path().join("s.fvs"));
        assert!(!blend || f.header().dims[1..] == g.dims[1..], "{:?} {:?}", f.header().dims, g.dims);
        let e = if blend { 0 } else { e };
        let xo = if axes.contains(&0) { e } else { 0 };
        let (ye, ze) = (if axes.contains(&1) { e } else { 0 }, if axes.contains(&2) { e } else { 0 });
        let xs: Vec<f64> = std::env::var("FV_SIM_X")
            .map(|v| v.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .unwrap_or(vec![20.0, 30.0, 10.0, 35.0, 38.0]);
        let oracle = Oracle::new(&f, [xo, ye, ze]);
        for &i in &xs {
            let fe = plane_errors(&oracle, 0, i, 4);
            let ([ey, ez], ein) = (fe.near, fe.interior);
            println!(
                "{case} | x = {i} | z {ez:.4} | y {ey:.4} | in {ein:.4} | y/in {:.2} z/in {:.2}",
                ey / ein,
                ez / ein
            );
        }
    }
}

/// Measurement (not a check): the fills on white noise (σ = 1) and on a constant plus noise, per
/// line of 64 samples in a period of 80 (border 8): RMS and largest |value − face mean| of the gap
/// samples, over 20000 lines.
/// `cargo test --release --test prep_border_fill -- --ignored measure_noise_gain --nocapture`
#[test]
#[ignore = "measurement for docs/BENCHMARKS.md, prints a table"]
fn measure_noise_gain() {
    let (n, off, len) = (64usize, 8usize, 80usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for (name, f) in [
        ("slope", fv::prep::AxisFill::new(BorderFill::Slope, n, off, len)),
        ("curvature", fv::prep::AxisFill::new(BorderFill::Curvature, n, off, len)),
        ("predict", fv::prep::AxisFill::predicted(n, off, len)),
    ] {
        let (mut s2, mut worst, mut count) = (0f64, 0f64, 0usize);
        for _ in 0..20000 {
            let mut buf = vec![0f32; len];
            for v in &mut buf[off..off + n] {
                let (u1, u2): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen_range(0.0..1.0));
                *v = ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32;
            }
            f.apply_lines(&mut buf, 1);
            for (i, &v) in buf.iter().enumerate() {
                if i < off || i >= off + n {
                    s2 += (v as f64).powi(2);
                    worst = worst.max((v as f64).abs());
                    count += 1;
                }
            }
        }
        println!("| {name} | {:.2} | {worst:.1} |", (s2 / count as f64).sqrt());
    }
    // The linear fills' largest noise gain of a gap sample: the L2 norm of its weights on the face
    // taps (white noise σ = 1 at the taps gives that σ at the sample), gaps of 8 and 16.
    for fill in [BorderFill::Blend, BorderFill::Slope, BorderFill::Curvature] {
        let gains: Vec<String> = [8usize, 16]
            .iter()
            .map(|&g| {
                let f = fv::prep::AxisFill::new(fill, n, 0, n + g);
                let w = f.gap.iter().map(|s| s.w.iter().map(|w| w * w).sum::<f64>().sqrt()).fold(0.0, f64::max);
                format!("gap {g}: {w:.2}")
            })
            .collect();
        println!("largest noise gain (L2 norm of a gap sample's weights) {}: {}", fill.name(), gains.join(", "));
    }
}
