//! An independent exact ray caster for the tests: it shares no code with fv's camera, plan or
//! pipeline. Each pixel's ray is built from the documented camera contract (README "Camera"), and
//! the exact function (a `Field`) is evaluated along that ray:
//! - [`iso_hit`]: the first crossing of an iso value by fine marching plus bisection, with the exact
//!   normal and the depth the contract defines;
//! - [`dvr_on_planes`]: direct volume rendering with the exact function sampled where the ray crosses
//!   given planes (fv's own slice positions, so that only the evaluation inside each slice, the
//!   geometry and the compositing are compared, not the choice of samples);
//! - [`dvr_quadrature`]: the same emission–absorption model with fine samples along the ray (a
//!   reference that does not depend on fv's slice positions at all).
//!
//! Only the transfer function's piecewise-linear definition (`TransferFunction::eval_f64`), the
//! opacity correction formula and the Blinn–Phong formula are taken from fv: they are the
//! definitions being matched, not the things under test.
#![allow(dead_code)]

use fv::render::shade::Shading;
use fv::render::tf::{correct_alpha, TransferFunction};
use fv::synth::Field;

pub type V3 = [f64; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn mul(s: f64, a: V3) -> V3 {
    [s * a[0], s * a[1], s * a[2]]
}
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: V3) -> V3 {
    mul(1.0 / norm(a), a)
}

/// How rays leave the camera.
#[derive(Clone, Copy, Debug)]
pub enum Projection {
    Orthographic,
    /// Vertical field of view in degrees: eye E = C − D·d with D = (H·s/(2Z)) / tan(FOV/2).
    Perspective {
        fov_deg: f64,
    },
    /// The eye placed at a world point: d = normalize(C − E), D = |C − E|.
    Eye {
        eye: V3,
    },
}

/// The camera contract, written from the README: voxel (i,j,k) at (i·s_x, j·s_y, k·s_z); C the
/// centre of the box of voxel centres unless given; r = normalize(d × up), u = r × d; pixel
/// (px, py) at P = C + ((px + 0.5 − W/2)/Z)·s·r + ((H/2 − py − 0.5)/Z)·s·u, s the smallest spacing.
#[derive(Clone, Debug)]
pub struct Contract {
    pub dims: [usize; 3],
    pub spacing: V3,
    pub dir: V3,
    pub up: Option<V3>,
    pub center: Option<V3>,
    pub zoom: f64,
    pub width: usize,
    pub height: usize,
    pub projection: Projection,
}

/// One pixel's ray: origin (the eye, or the pixel's point on the image plane for orthographic
/// views), unit direction, and the depth of a ray point (`t` below is the distance along the ray).
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: V3,
    pub d: V3,
    /// Orthographic: depth = t + t_plane, the signed distance along d from the image plane through C.
    /// Perspective: depth = t (distance from the eye).
    pub t_plane: f64,
}

impl Contract {
    pub fn s(&self) -> f64 {
        self.spacing.iter().cloned().fold(f64::INFINITY, f64::min)
    }
    pub fn center(&self) -> V3 {
        self.center.unwrap_or(std::array::from_fn(|a| 0.5 * (self.dims[a] as f64 - 1.0) * self.spacing[a]))
    }
    /// (d, r, u) of the contract. For `Eye`, d points from the eye to C.
    pub fn basis(&self) -> (V3, V3, V3) {
        let d = match self.projection {
            Projection::Eye { eye } => normalize(sub(self.center(), eye)),
            _ => normalize(self.dir),
        };
        let up = self.up.unwrap_or_else(|| {
            if norm(cross(d, [0.0, 0.0, 1.0])) < 1e-9 {
                [0.0, 1.0, 0.0]
            } else {
                [0.0, 0.0, 1.0]
            }
        });
        let r = normalize(cross(d, normalize(up)));
        let u = cross(r, d);
        (d, r, u)
    }
    pub fn pixel_point(&self, px: f64, py: f64) -> V3 {
        let (_, r, u) = self.basis();
        let s = self.s();
        let c = self.center();
        let a = (px + 0.5 - self.width as f64 / 2.0) / self.zoom * s;
        let b = (self.height as f64 / 2.0 - py - 0.5) / self.zoom * s;
        add(c, add(mul(a, r), mul(b, u)))
    }
    pub fn eye(&self) -> Option<V3> {
        let (d, _, _) = self.basis();
        match self.projection {
            Projection::Orthographic => None,
            Projection::Perspective { fov_deg } => {
                let dist = (self.height as f64 * self.s() / (2.0 * self.zoom)) / (0.5 * fov_deg.to_radians()).tan();
                Some(sub(self.center(), mul(dist, d)))
            }
            Projection::Eye { eye } => Some(eye),
        }
    }
    pub fn ray(&self, px: usize, py: usize) -> Ray {
        let p = self.pixel_point(px as f64, py as f64);
        let (d, _, _) = self.basis();
        match self.eye() {
            None => Ray { o: p, d, t_plane: dot(sub(p, self.center()), d) },
            Some(e) => Ray { o: e, d: normalize(sub(p, e)), t_plane: 0.0 },
        }
    }
    /// The parameter interval of `ray` inside the box spanned by the voxel centres (t ≥ 0 for an eye).
    pub fn box_interval(&self, ray: &Ray) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        if self.eye().is_some() {
            t0 = 0.0;
        }
        for a in 0..3 {
            let hi = (self.dims[a] as f64 - 1.0) * self.spacing[a];
            if ray.d[a].abs() < 1e-300 {
                if ray.o[a] < 0.0 || ray.o[a] > hi {
                    return None;
                }
                continue;
            }
            let (p, q) = ((0.0 - ray.o[a]) / ray.d[a], (hi - ray.o[a]) / ray.d[a]);
            t0 = t0.max(p.min(q));
            t1 = t1.min(p.max(q));
        }
        (t1 >= t0).then_some((t0, t1))
    }
    fn idx(&self, p: V3) -> V3 {
        std::array::from_fn(|a| p[a] / self.spacing[a])
    }
    /// The exact gradient in world units at a world point.
    pub fn world_gradient(&self, f: &dyn Field, p: V3) -> V3 {
        let g = f.gradient(self.idx(p));
        std::array::from_fn(|a| g[a] / self.spacing[a])
    }
}

/// The first crossing of `iso` along a pixel's ray inside the box.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Depth as the contract defines it (orthographic: along d from the image plane through C;
    /// perspective: distance from the eye).
    pub depth: f64,
    /// Distance along the ray from the box entry, and to the box exit.
    pub from_entry: f64,
    pub to_exit: f64,
    /// Unit exact normal (world gradient direction) at the crossing.
    pub normal: V3,
    pub point: V3,
    /// Distance along the ray to the next crossing (None: none before the box exit). A ray that
    /// crosses twice within a sampling step grazes the surface: no sampler with that step sees it.
    pub next: Option<f64>,
}

/// Marches `ray` with steps of `h`·s from the box entry and bisects the first sign change of
/// f − iso (60 halvings). None when the ray misses the box or never crosses.
pub fn iso_hit(c: &Contract, f: &dyn Field, px: usize, py: usize, iso: f64, h: f64) -> Option<Hit> {
    let ray = c.ray(px, py);
    let (t0, t1) = c.box_interval(&ray)?;
    let val = |t: f64| f.value(c.idx(add(ray.o, mul(t, ray.d)))) - iso;
    let step = h * c.s();
    let mut tp = t0;
    let mut vp = val(t0);
    let mut t = t0;
    while t < t1 {
        t = (t + step).min(t1);
        let v = val(t);
        if (vp < 0.0) != (v < 0.0) || v == 0.0 {
            let (mut a, mut b) = (tp, t);
            for _ in 0..60 {
                let m = 0.5 * (a + b);
                if (val(m) < 0.0) == (vp < 0.0) {
                    a = m
                } else {
                    b = m
                }
            }
            let th = 0.5 * (a + b);
            let p = add(ray.o, mul(th, ray.d));
            let g = c.world_gradient(f, p);
            // the next sign change after this one
            let mut next = None;
            let (mut tq, mut vq) = (t, v);
            while tq < t1 {
                let tn = (tq + step).min(t1);
                let vn = val(tn);
                if (vq < 0.0) != (vn < 0.0) {
                    next = Some(tn - th);
                    break;
                }
                tq = tn;
                vq = vn;
            }
            return Some(Hit {
                depth: th + ray.t_plane,
                from_entry: th - t0,
                to_exit: t1 - th,
                normal: normalize(g),
                point: p,
                next,
            });
        }
        tp = t;
        vp = v;
    }
    None
}

/// What a DVR reference composites: the TF (exact, its piecewise-linear definition), the data
/// range the renderer's TF table spans, optional shading, and the opacity unit step.
pub struct Look<'a> {
    pub tf: &'a TransferFunction,
    pub shading: Option<Shading>,
    /// Accumulated opacity at which a ray stops (fv's early termination), e.g. 1 − 1/510.
    pub opaque: f64,
}

fn shade_sample(look: &Look, rgba: [f32; 4], grad: V3, view: V3, floor: f64) -> [f64; 3] {
    let rgb = [rgba[0], rgba[1], rgba[2]];
    let out = match look.shading {
        None => rgb,
        Some(s) => {
            let l = norm(grad);
            if l > floor && l.is_finite() {
                let n = mul(1.0 / l, grad);
                s.shade(rgb, n.map(|v| v as f32), view.map(|v| v as f32))
            } else {
                s.ambient_only(rgb)
            }
        }
    };
    out.map(|v| v as f64)
}

/// Front-to-back "over" of one straight-colour sample with opacity `a` into premultiplied `acc`.
fn over(acc: &mut [f64; 4], rgb: [f64; 3], a: f64) {
    let w = (1.0 - acc[3]) * a;
    acc[0] += w * rgb[0];
    acc[1] += w * rgb[1];
    acc[2] += w * rgb[2];
    acc[3] += w;
}

/// DVR of the exact function sampled where the pixel's ray crosses the planes idx_K = p for each
/// `planes` position p (original voxel-index units along axis `k_axis`; any order: sorted front to
/// back along the ray here). Only crossings inside the box of voxel centres contribute. The
/// opacity of each sample is corrected for the world distance between consecutive crossings of
/// this ray (`unit_step` in units of the smallest spacing).
pub fn dvr_on_planes(
    c: &Contract,
    f: &dyn Field,
    px: usize,
    py: usize,
    k_axis: usize,
    planes: &[f64],
    look: &Look,
) -> [f64; 4] {
    let ray = c.ray(px, py);
    let mut acc = [0.0; 4];
    let Some((t0, t1)) = c.box_interval(&ray) else { return acc };
    let dk = ray.d[k_axis] / c.spacing[k_axis];
    if dk.abs() < 1e-300 {
        return acc;
    }
    let spacing_t = (planes.len() > 1).then(|| ((planes[1] - planes[0]) / dk).abs());
    let mut ts: Vec<f64> = planes.iter().map(|&p| (p * c.spacing[k_axis] - ray.o[k_axis]) / ray.d[k_axis]).collect();
    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let ratio = spacing_t.unwrap_or(1.0) / (c.s() * look.tf.unit_step());
    let (d, _, _) = c.basis();
    for t in ts {
        if t < t0 - 1e-9 || t > t1 + 1e-9 {
            continue;
        }
        let p = add(ray.o, mul(t, ray.d));
        let idx = c.idx(p);
        if (0..3).any(|a| idx[a] < -1e-9 || idx[a] > c.dims[a] as f64 - 1.0 + 1e-9) {
            continue;
        }
        let v = f.value(idx);
        let rgba = look.tf.eval_f64(v);
        let a = correct_alpha(rgba[3], ratio as f32) as f64;
        if !(a > 0.0) {
            continue;
        }
        let view = if c.eye().is_some() { ray.d } else { d };
        let rgb = shade_sample(look, rgba, c.world_gradient(f, p), view, 0.0);
        over(&mut acc, rgb, a);
        if acc[3] >= look.opaque {
            break;
        }
    }
    acc
}

/// DVR of the exact function with samples every `h`·s along the ray from the box entry (opacity
/// corrected for that step): a reference that knows nothing of fv's slice positions.
pub fn dvr_quadrature(c: &Contract, f: &dyn Field, px: usize, py: usize, h: f64, look: &Look) -> [f64; 4] {
    let ray = c.ray(px, py);
    let mut acc = [0.0; 4];
    let Some((t0, t1)) = c.box_interval(&ray) else { return acc };
    let step = h * c.s();
    let ratio = h / look.tf.unit_step();
    let (d, _, _) = c.basis();
    let n = ((t1 - t0) / step).floor() as usize;
    for i in 0..=n {
        let p = add(ray.o, mul(t0 + i as f64 * step, ray.d));
        let v = f.value(c.idx(p));
        let rgba = look.tf.eval_f64(v);
        let a = correct_alpha(rgba[3], ratio as f32) as f64;
        if !(a > 0.0) {
            continue;
        }
        let view = if c.eye().is_some() { ray.d } else { d };
        let rgb = shade_sample(look, rgba, c.world_gradient(f, p), view, 0.0);
        over(&mut acc, rgb, a);
        if acc[3] >= look.opaque {
            break;
        }
    }
    acc
}

/// Angle in degrees between two unit vectors (a flipped normal counts as 180°).
pub fn angle_deg(a: V3, b: V3) -> f64 {
    dot(a, b).clamp(-1.0, 1.0).acos().to_degrees()
}
