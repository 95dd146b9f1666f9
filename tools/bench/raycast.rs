//! The benchmark's own exact reference: a ray caster that shares no code with fv's camera, plan or
//! pipeline (fv-bench does not use the test suite's caster). Each pixel's ray is built from the
//! camera contract of the README ("Camera": voxel (i,j,k) at (i·s_x, j·s_y, k·s_z); C the centre of
//! the box of voxel centres; r = normalize(d × up), u = r × d, up = +z or +y when d ∥ z; pixel
//! (p_x, p_y) is the ray through C + ((p_x + 0.5 − W/2)/Z)·s·r + ((H/2 − p_y − 0.5)/Z)·s·u along d;
//! only the box spanned by the voxel centres contributes), and the exact function (`Field`) is
//! evaluated along that ray:
//! - iso: the first crossing by marching with a fine step plus bisection, the exact normal there,
//!   and the depth as the contract defines it (signed distance along d from the image plane
//!   through C);
//! - DVR: the emission–absorption model with fine samples from the box entry along the ray, knowing
//!   nothing of fv's slice positions.
//!
//! Only the transfer function's piecewise-linear definition (`TransferFunction::eval_f64`), the
//! opacity correction formula and the Blinn–Phong formula are taken from fv: they are the
//! definitions being matched, not the things under test.

use fv::render::shade::Shading;
use fv::render::tf::{correct_alpha, TransferFunction};
use fv::synth::Field;
use rayon::prelude::*;

type V3 = [f64; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn mul(s: f64, a: V3) -> V3 {
    [s * a[0], s * a[1], s * a[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn normalize(a: V3) -> V3 {
    mul(1.0 / dot(a, a).sqrt(), a)
}

/// An orthographic camera of the contract with the default centre and up.
pub struct Contract {
    pub dims: [usize; 3],
    pub spacing: V3,
    pub d: V3,
    pub r: V3,
    pub u: V3,
    pub c: V3,
    pub s: f64,
    pub zoom: f64,
    pub width: usize,
    pub height: usize,
}

impl Contract {
    pub fn new(field: &dyn Field, dir: V3, zoom: f64, width: usize, height: usize) -> Contract {
        let (dims, spacing) = (field.dims(), field.spacing());
        let d = normalize(dir);
        let up = if dot(cross(d, [0.0, 0.0, 1.0]), cross(d, [0.0, 0.0, 1.0])) < 1e-18 {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        let r = normalize(cross(d, up));
        let u = cross(r, d);
        let c = std::array::from_fn(|a| 0.5 * (dims[a] as f64 - 1.0) * spacing[a]);
        let s = spacing.iter().cloned().fold(f64::INFINITY, f64::min);
        Contract { dims, spacing, d, r, u, c, s, zoom, width, height }
    }

    /// The pixel's point on the image plane through C.
    fn pixel_point(&self, px: usize, py: usize) -> V3 {
        let a = (px as f64 + 0.5 - self.width as f64 / 2.0) / self.zoom * self.s;
        let b = (self.height as f64 / 2.0 - py as f64 - 0.5) / self.zoom * self.s;
        add(self.c, add(mul(a, self.r), mul(b, self.u)))
    }

    /// The parameter interval along d of the ray from `o` inside the box of voxel centres.
    fn box_interval(&self, o: V3) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        for a in 0..3 {
            let hi = (self.dims[a] as f64 - 1.0) * self.spacing[a];
            if self.d[a].abs() < 1e-300 {
                if o[a] < 0.0 || o[a] > hi {
                    return None;
                }
                continue;
            }
            let (p, q) = (-o[a] / self.d[a], (hi - o[a]) / self.d[a]);
            t0 = t0.max(p.min(q));
            t1 = t1.min(p.max(q));
        }
        (t1 >= t0).then_some((t0, t1))
    }

    fn idx(&self, p: V3) -> V3 {
        std::array::from_fn(|a| p[a] / self.spacing[a])
    }

    fn world_gradient(&self, f: &dyn Field, p: V3) -> V3 {
        let g = f.gradient(self.idx(p));
        std::array::from_fn(|a| g[a] / self.spacing[a])
    }
}

/// One reference image: premultiplied RGBA per pixel, and for iso the exact normal and depth of
/// the first crossing (NaN where the ray misses).
pub struct Reference {
    pub w: usize,
    pub h: usize,
    pub rgba: Vec<[f64; 4]>,
    pub normal: Vec<[f64; 3]>,
    pub depth: Vec<f64>,
    pub seconds: f64,
}

/// What the reference composites: the TF (its exact piecewise-linear definition), the shading,
/// the iso surface colour, and the accumulated opacity at which a ray stops (fv's early
/// termination, `composite::OPAQUE`).
pub struct Look<'a> {
    pub tf: &'a TransferFunction,
    pub shading: Option<Shading>,
    pub iso_rgb: [f32; 3],
    pub opaque: f64,
}

fn shade(look: &Look, rgb: [f32; 3], grad: V3, view: V3) -> [f64; 3] {
    let out = match look.shading {
        None => rgb,
        Some(s) => {
            let l = dot(grad, grad).sqrt();
            if l > 0.0 && l.is_finite() {
                s.shade(rgb, mul(1.0 / l, grad).map(|v| v as f32), view.map(|v| v as f32))
            } else {
                s.ambient_only(rgb)
            }
        }
    };
    out.map(|v| v as f64)
}

/// Iso `iso`: marches each ray with steps of `h`·s from the box entry and bisects the first sign
/// change of f − iso (60 halvings).
pub fn iso(c: &Contract, f: &dyn Field, iso: f64, h: f64, look: &Look) -> Reference {
    let t = std::time::Instant::now();
    let n = c.width * c.height;
    let px: Vec<([f64; 4], [f64; 3], f64)> = (0..n)
        .into_par_iter()
        .map(|p| {
            let miss = ([0.0; 4], [f64::NAN; 3], f64::NAN);
            let o = c.pixel_point(p % c.width, p / c.width);
            let Some((t0, t1)) = c.box_interval(o) else { return miss };
            let val = |t: f64| f.value(c.idx(add(o, mul(t, c.d)))) - iso;
            let step = h * c.s;
            let (mut tp, mut vp, mut tt) = (t0, val(t0), t0);
            while tt < t1 {
                tt = (tt + step).min(t1);
                let v = val(tt);
                if (vp < 0.0) != (v < 0.0) || v == 0.0 {
                    let (mut a, mut b) = (tp, tt);
                    for _ in 0..60 {
                        let m = 0.5 * (a + b);
                        if (val(m) < 0.0) == (vp < 0.0) {
                            a = m
                        } else {
                            b = m
                        }
                    }
                    let th = 0.5 * (a + b);
                    let g = c.world_gradient(f, add(o, mul(th, c.d)));
                    let rgb = shade(look, look.iso_rgb, g, c.d);
                    // depth: along d from the image plane through C (o lies on it)
                    return ([rgb[0], rgb[1], rgb[2], 1.0], normalize(g), th);
                }
                tp = tt;
                vp = v;
            }
            miss
        })
        .collect();
    Reference {
        w: c.width,
        h: c.height,
        rgba: px.iter().map(|q| q.0).collect(),
        normal: px.iter().map(|q| q.1).collect(),
        depth: px.iter().map(|q| q.2).collect(),
        seconds: t.elapsed().as_secs_f64(),
    }
}

/// DVR with samples every `h`·s along each ray from the box entry (opacity corrected for that step).
pub fn dvr(c: &Contract, f: &dyn Field, h: f64, look: &Look) -> Reference {
    let t = std::time::Instant::now();
    let n = c.width * c.height;
    let ratio = (h / look.tf.unit_step()) as f32;
    let rgba: Vec<[f64; 4]> = (0..n)
        .into_par_iter()
        .map(|p| {
            let mut acc = [0.0; 4];
            let o = c.pixel_point(p % c.width, p / c.width);
            let Some((t0, t1)) = c.box_interval(o) else { return acc };
            let step = h * c.s;
            let count = ((t1 - t0) / step).floor() as usize;
            for i in 0..=count {
                let q = add(o, mul(t0 + i as f64 * step, c.d));
                let v = f.value(c.idx(q));
                let tf = look.tf.eval_f64(v);
                let a = correct_alpha(tf[3], ratio) as f64;
                if !(a > 0.0) {
                    continue;
                }
                let rgb = shade(look, [tf[0], tf[1], tf[2]], c.world_gradient(f, q), c.d);
                let w = (1.0 - acc[3]) * a;
                acc[0] += w * rgb[0];
                acc[1] += w * rgb[1];
                acc[2] += w * rgb[2];
                acc[3] += w;
                if acc[3] >= look.opaque {
                    break;
                }
            }
            acc
        })
        .collect();
    Reference {
        w: c.width,
        h: c.height,
        rgba,
        normal: Vec::new(),
        depth: Vec::new(),
        seconds: t.elapsed().as_secs_f64(),
    }
}
