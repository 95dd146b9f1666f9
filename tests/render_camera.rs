//! The camera contract, checked against an independent ray caster: for each pixel the ray of the
//! contract (C + ((p_x + 0.5 − W/2)/Z)·s·r + ((H/2 − p_y − 0.5)/Z)·s·u along d) is marched through the
//! exact function and its first iso crossing found by bisection; the shear-warp render of the same
//! function (`--analytic` path, iso mode, depth AOV) must put the surface at the same depth.

use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
use fv::render::{self, tf::TransferFunction, Appearance};
use fv::synth::Field;
use fv::view::{Camera, ViewSpec};
use glam::DVec3;

fn first_hit(field: &dyn Field, cam: &Camera, x: f64, y: f64, iso: f64, dims: [usize; 3], sp: [f64; 3]) -> Option<f64> {
    let o = cam.plane_point(x, y);
    let inside = |p: DVec3| (0..3).all(|a| p[a] >= 0.0 && p[a] <= (dims[a] as f64 - 1.0) * sp[a]);
    let val = |p: DVec3| field.value([p.x / sp[0], p.y / sp[1], p.z / sp[2]]);
    let h = 0.01;
    let mut t = -200.0;
    let mut prev: Option<(f64, f64)> = None;
    while t < 200.0 {
        let p = o + t * cam.d;
        if inside(p) {
            let v = val(p);
            if let Some((tp, vp)) = prev {
                if (vp < iso) != (v < iso) {
                    let (mut a, mut b) = (tp, t);
                    for _ in 0..40 {
                        let m = 0.5 * (a + b);
                        if (val(o + m * cam.d) < iso) == (vp < iso) {
                            a = m
                        } else {
                            b = m
                        }
                    }
                    return Some(0.5 * (a + b));
                }
            }
            prev = Some((t, v));
        } else {
            prev = None;
        }
        t += h;
    }
    None
}

/// A smooth blob off the centre, anisotropic spacing: one closed iso-surface without folds.
struct Blob {
    dims: [usize; 3],
    sp: [f64; 3],
    c: [f64; 3],
    sigma: f64,
}

impl Field for Blob {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn spacing(&self) -> [f64; 3] {
        self.sp
    }
    fn value(&self, idx: [f64; 3]) -> f64 {
        let r2: f64 = (0..3).map(|a| ((idx[a] - self.c[a]) * self.sp[a]).powi(2)).sum();
        (-r2 / (2.0 * self.sigma * self.sigma)).exp()
    }
    fn gradient(&self, idx: [f64; 3]) -> [f64; 3] {
        let v = self.value(idx);
        std::array::from_fn(|a| -v * (idx[a] - self.c[a]) * self.sp[a] * self.sp[a] / (self.sigma * self.sigma))
    }
}

#[test]
fn iso_depth_matches_an_independent_ray_caster() {
    let dims = [24, 20, 17];
    let field = Blob { dims, sp: [1.0, 0.8, 1.3], c: [13.0, 8.5, 7.0], sigma: 3.0 };
    let sp = field.spacing();
    let geom = StoredGeom::like_prep(dims, sp, 1);
    let iso = 0.5;
    let views = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [0.7, 0.71, 0.1],
        [0.71, 0.7, -0.1],
        [-0.3, 0.5, 0.8],
    ];
    for v in views {
        let o = RenderOptions {
            view: ViewSpec {
                dir: v,
                up: None,
                center: None,
                zoom: 2.0,
                size: None,
                projection: fv::view::Projection::Orthographic,
            },
            step: 0.05,
            iso: Some(iso),
            shading: false,
            aov_normal: false,
            aov_depth: true,
            resampler: Resampler::Fourier,
            warp: fv::plan::Warp::Cubic4ef,
            zoom_in: ZoomIn::Slices,
            slice_eval: SliceEval::Auto,
            mem: 1 << 30,
            threads: fv::util::all_threads(),
            space_skip: true,
        };
        let plan = RenderPlan::new(&geom, &o).unwrap();
        let look = Appearance {
            tf: TransferFunction::preset("grey", 0.0, 1.0).unwrap(),
            shading: None,
            background: [0.0; 3],
            iso_rgb: [1.0; 3],
        };
        let (img, _) = render::render_field(&field, &plan, &look, [0.0, 1.0], true).unwrap();
        let (w, h) = (img.w, img.h);
        let zc = img.names.iter().position(|n| n == "Z").unwrap();
        let mut errs = Vec::new();
        for py in 2..h - 2 {
            for px in 2..w - 2 {
                // interior of the hit mask only (the warp filter mixes depths across silhouettes)
                let all_hit = (py - 2..=py + 2).all(|yy| (px - 2..=px + 2).all(|xx| img.ch[3][yy * w + xx] > 0.999));
                if !all_hit {
                    continue;
                }
                let Some(t) = first_hit(&field, &plan.cam(), px as f64 + 0.5, py as f64 + 0.5, iso, dims, sp) else {
                    continue;
                };
                // depth of the ray point at parameter t: (o + t d − C)·d = t
                errs.push(img.ch[zc][py * w + px] as f64 - t);
            }
        }
        assert!(errs.len() > 20, "view {v:?}: too few interior hits ({})", errs.len());
        errs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let median = errs[errs.len() / 2];
        let worst = errs[0].abs().max(errs[errs.len() - 1].abs());
        eprintln!(
            "view {v:?} (K = {}): {} interior hits, depth error worst {worst:.2e}, median {median:.2e}",
            plan.k_axis(),
            errs.len()
        );
        assert!(worst < 0.02, "view {v:?} (K = {}): depth error up to {worst}", plan.k_axis());
        assert!(median.abs() < 0.005, "view {v:?} (K = {}): median depth error {median}", plan.k_axis());
    }
}
