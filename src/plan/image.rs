//! The image-stage recipes: how composited samples become the picture.
//!
//! - [`Rays`] (`--warp exact`): every pixel's own ray in stored index space, affine in the pixel
//!   position. A slice at stored K position k is evaluated where each ray crosses it — the point
//!   (o + λ·δ) with λ = (k − o_K)/δ_K — and composited straight into the final image.
//!   Orthographic: o(X, Y) is the pixel's image-plane point and δ the view direction (per unit of
//!   world length), so λ is the depth. Perspective: o is the eye and δ(X, Y) = P(X, Y) − E, so λ·|P − E|
//!   is the distance from the eye. (X, Y) = (p_x + 0.5, p_y + 0.5).
//! - [`WarpLayout`] (`--warp 4ef`): the thesis's intermediate image (the sheared, zoomed slices
//!   composited in place) and the affine map the final 2D warp reads it through.

use crate::factor::StoredGeom;
use crate::view::Camera;

/// Affine 3-vectors of the pixel position: v(X, Y) = c[0] + X·c[1] + Y·c[2] (world axis order).
pub type Affine3 = [[f64; 3]; 3];

fn at(a: &Affine3, x: f64, y: f64) -> [f64; 3] {
    std::array::from_fn(|i| a[0][i] + x * a[1][i] + y * a[2][i])
}

/// The rays of every pixel, in stored (bordered) index coordinates.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Rays {
    pub origin: Affine3,
    pub dir: Affine3,
    /// World vector P − E (perspective; its length turns λ into a distance), or d (orthographic).
    pub world_dir: Affine3,
    pub perspective: bool,
    pub width: usize,
    pub height: usize,
}

impl Rays {
    pub fn new(cam: &Camera, g: &StoredGeom) -> Rays {
        let stored = |p: glam::DVec3| g.stored_from_world(p).to_array();
        let vec_stored = |v: glam::DVec3| std::array::from_fn::<f64, 3, _>(|a| v[a] / g.spacing[a]);
        // the affine map of the pixel position from its values at (0,0), (1,0), (0,1)
        let affine = |f: &dyn Fn(f64, f64) -> [f64; 3]| -> Affine3 {
            let o = f(0.0, 0.0);
            let ex = f(1.0, 0.0);
            let ey = f(0.0, 1.0);
            [o, std::array::from_fn(|i| ex[i] - o[i]), std::array::from_fn(|i| ey[i] - o[i])]
        };
        match cam.eye {
            None => Rays {
                origin: affine(&|x, y| stored(cam.plane_point(x, y))),
                dir: affine(&|_, _| vec_stored(cam.d)),
                world_dir: affine(&|_, _| cam.d.to_array()),
                perspective: false,
                width: cam.width,
                height: cam.height,
            },
            Some(e) => Rays {
                origin: affine(&|_, _| stored(e)),
                dir: affine(&|x, y| vec_stored(cam.plane_point(x, y) - e)),
                world_dir: affine(&|x, y| (cam.plane_point(x, y) - e).to_array()),
                perspective: true,
                width: cam.width,
                height: cam.height,
            },
        }
    }

    pub fn origin_at(&self, x: f64, y: f64) -> [f64; 3] {
        at(&self.origin, x, y)
    }
    pub fn dir_at(&self, x: f64, y: f64) -> [f64; 3] {
        at(&self.dir, x, y)
    }
    pub fn world_dir_at(&self, x: f64, y: f64) -> [f64; 3] {
        at(&self.world_dir, x, y)
    }

    /// The range over the image of |δ_a| per unit world length of the ray (d_a/s_a for the unit
    /// world direction d; sampled densely along the image's border, where the extremes of this ratio
    /// of an affine function and a norm lie): (min, max, the sign of δ_a, or 0 if it changes sign).
    pub fn axis_rate_range(&self, a: usize, spacing: [f64; 3]) -> (f64, f64, i32) {
        let (w, h) = (self.width as f64, self.height as f64);
        let n = 64;
        let mut lo = f64::INFINITY;
        let mut hi = 0.0f64;
        let (mut pos, mut neg) = (false, false);
        for e in 0..4 {
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (x, y) = match e {
                    0 => (0.5 + t * (w - 1.0), 0.5),
                    1 => (0.5 + t * (w - 1.0), h - 0.5),
                    2 => (0.5, 0.5 + t * (h - 1.0)),
                    _ => (w - 0.5, 0.5 + t * (h - 1.0)),
                };
                let wd = self.world_dir_at(x, y);
                let l = (wd[0] * wd[0] + wd[1] * wd[1] + wd[2] * wd[2]).sqrt();
                let c = wd[a] / (spacing[a] * l);
                lo = lo.min(c.abs());
                hi = hi.max(c.abs());
                pos |= c > 0.0;
                neg |= c < 0.0;
            }
        }
        (
            lo,
            hi,
            if pos && neg {
                0
            } else if pos {
                1
            } else {
                -1
            },
        )
    }
}

/// The intermediate image of the 4EF warp path: the window of the sheared, zoomed volume the
/// picture needs and the map of image positions into it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WarpLayout {
    /// Window size (pixels), its pixel (0, 0) in the full intermediate image, and the full extent.
    pub size: [usize; 2],
    pub origin: [i64; 2],
    pub full: [usize; 2],
    /// intermediate (window) pixel = A · (x, y, 1) for image position (x, y).
    pub intermediate_from_image: [[f64; 3]; 2],
}

/// The centres of an `out_w × out_h` image's corner pixels (0.5 … size − 0.5) mapped by `a` into
/// intermediate pixels, in order around the image: the parallelogram the warp reads.
pub fn image_corners(a: [[f64; 3]; 2], out_w: usize, out_h: usize) -> [[f64; 2]; 4] {
    let map = |x: f64, y: f64| [a[0][0] * x + a[0][1] * y + a[0][2], a[1][0] * x + a[1][1] * y + a[1][2]];
    let (x0, x1, y0, y1) = (0.5, out_w as f64 - 0.5, 0.5, out_h as f64 - 0.5);
    [map(x0, y0), map(x1, y0), map(x1, y1), map(x0, y1)]
}

/// The part of the full intermediate image (the sheared, zoomed volume, `full` = [w, h]) that the
/// warp reads for an `out_w × out_h` image under `a` (full intermediate pixels = a·(x, y, 1)): the
/// bounding box of the output parallelogram widened by the kernel support `s` and one pixel,
/// clipped to the full image. Returns (origin, size); an empty box becomes 1×1 at the origin.
pub fn intermediate_window(
    a: [[f64; 3]; 2],
    out_w: usize,
    out_h: usize,
    full: [usize; 2],
    s: usize,
) -> ([i64; 2], [usize; 2]) {
    let corners = image_corners(a, out_w, out_h);
    let mut origin = [0i64; 2];
    let mut size = [1usize; 2];
    for t in 0..2 {
        let lo = corners.iter().map(|c| c[t]).fold(f64::INFINITY, f64::min);
        let hi = corners.iter().map(|c| c[t]).fold(f64::NEG_INFINITY, f64::max);
        if !(lo.is_finite() && hi.is_finite()) {
            size[t] = full[t];
            continue;
        }
        let m = s as f64 + 1.0;
        let a0 = (lo - m).floor().max(0.0).min(full[t] as f64);
        let a1 = ((hi + m).ceil() + 1.0).min(full[t] as f64).max(0.0);
        if a1 > a0 {
            origin[t] = a0 as i64;
            size[t] = (a1 - a0) as usize;
        }
    }
    (origin, size)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::{Projection, ViewSpec};
    use glam::DVec3;

    fn geom() -> StoredGeom {
        StoredGeom { dims_orig: [20, 17, 11], border: [1, 2, 1], dims: [24, 21, 14], spacing: [0.8, 1.0, 1.7] }
    }

    /// A ray point o + λδ, mapped back to the world, lies on the camera's ray of that pixel, and λ
    /// is the depth the contract defines.
    #[test]
    fn rays_follow_the_camera() {
        let g = geom();
        for projection in [
            Projection::Orthographic,
            Projection::Perspective { fov_deg: 40.0 },
            Projection::Eye { eye: [-30.0, 5.0, 9.0] },
        ] {
            let spec = ViewSpec {
                dir: [0.3, -0.8, 0.4],
                up: Some([0.1, 0.0, 1.0]),
                center: None,
                zoom: 1.3,
                size: Some([37, 23]),
                projection,
            };
            let cam = Camera::new(&spec, &g.volume_box()).unwrap();
            let rays = Rays::new(&cam, &g);
            for (px, py) in [(0usize, 0usize), (36, 22), (11, 7)] {
                let (x, y) = (px as f64 + 0.5, py as f64 + 0.5);
                let (o, dir) = cam.ray(x, y);
                for lam in [0.3, 2.0, 17.5] {
                    let n: [f64; 3] = std::array::from_fn(|a| rays.origin_at(x, y)[a] + lam * rays.dir_at(x, y)[a]);
                    let p = g.world_from_stored(DVec3::from_array(n));
                    // on the ray: (p − o) ∥ dir
                    let off = p - o;
                    assert!(off.cross(dir.normalize()).length() < 1e-9 * (1.0 + off.length()));
                    let depth = cam.depth(p);
                    let wd = rays.world_dir_at(x, y);
                    let len = (wd[0] * wd[0] + wd[1] * wd[1] + wd[2] * wd[2]).sqrt();
                    assert!(
                        (depth - lam * if rays.perspective { len } else { 1.0 }).abs() < 1e-9 * (1.0 + depth.abs())
                    );
                }
            }
        }
    }
}
