//! The shear-warp factorization (thesis §4.3, orthographic), in the index space of the stored
//! (bordered, padded) volume. Consumes a [`Camera`] and the stored geometry; produces the principal
//! axis K, the permutation to (I, J, K), the shear and translation, the stacking order, and the affine
//! map from image pixels to the (unzoomed) intermediate image. Pure: no I/O.
//!
//! Derivation (as VolPack's `FactorAffineView`, written directly from the camera contract): the ray
//! direction in stored index space is δ = (d_x/s_x, d_y/s_y, d_z/s_z). K = argmax |δ_a|. A stored
//! point n = (n_I, n_J, n_K) projects along δ onto the plane n_K = b_K at
//! u = (n_I − b_I) + s_i (n_K − b_K) + t_i with s_i = −δ_I/δ_K (likewise v), and t_i ≥ 0 moves the
//! origin to the corner of the intermediate image. Every point of one ray has the same (u, v).

use crate::view::Camera;
use glam::DVec3;

/// Sizes and spacing of the stored volume: original extents, border offset, padded (FFT) sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredGeom {
    pub dims_orig: [usize; 3],
    /// Stored index of original voxel 0 on each axis.
    pub border: [usize; 3],
    /// Stored (padded) sizes N.
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
}

/// The stored geometry a `.fvs` header records.
impl From<&crate::store::FvsHeader> for StoredGeom {
    fn from(h: &crate::store::FvsHeader) -> StoredGeom {
        StoredGeom { dims_orig: h.dims_orig, border: h.border, dims: h.dims, spacing: h.spacing }
    }
}

impl StoredGeom {
    /// The geometry fv-prep gives a volume of `dims` with `border` (`prep::plan::stored_extent`: a
    /// border on both sides, each axis padded to ≥ 3 and to an FFT-friendly length); used for
    /// `--analytic` so that the exact function is sampled where a render of the prepared file samples.
    pub fn like_prep(dims: [usize; 3], spacing: [f64; 3], border: usize) -> StoredGeom {
        StoredGeom {
            dims_orig: dims,
            border: [border; 3],
            dims: dims.map(|n| crate::prep::plan::stored_extent(n, border)),
            spacing,
        }
    }
    pub fn volume_box(&self) -> crate::view::VolumeBox {
        crate::view::VolumeBox { dims: self.dims_orig, spacing: self.spacing }
    }
    /// Stored index coordinates of a world point.
    pub fn stored_from_world(&self, p: DVec3) -> DVec3 {
        DVec3::from_array(std::array::from_fn(|a| p[a] / self.spacing[a] + self.border[a] as f64))
    }
    pub fn world_from_stored(&self, n: DVec3) -> DVec3 {
        DVec3::from_array(std::array::from_fn(|a| (n[a] - self.border[a] as f64) * self.spacing[a]))
    }
}

/// Relative tolerance under which two axes tie for the principal axis.
pub const TIE_TOLERANCE: f64 = 1e-9;

/// The principal axis: argmax |δ_a|; ties (within [`TIE_TOLERANCE`]) go to z, then y, then x, so
/// that the thesis's view (1,1,1) on an isotropic volume uses K = z.
pub fn principal_axis(delta: DVec3) -> usize {
    let m = delta.abs().max_element();
    (0..3).rev().find(|&a| delta[a].abs() >= m * (1.0 - TIE_TOLERANCE)).unwrap_or(2)
}

/// The permutation (I, J, K) for each principal axis. The fast (halved) axis of every K-stage slice is
/// I: x for K = z and K = y (the file's halved axis), y for K = x (rebuilt by Hermitian symmetry).
pub fn permutation(k_axis: usize) -> [usize; 3] {
    match k_axis {
        0 => [1, 2, 0],
        1 => [0, 2, 1],
        _ => [0, 1, 2],
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Factorization {
    /// World axis of I, J, K.
    pub perm: [usize; 3],
    /// Ray direction in stored index space, world axis order.
    pub delta: DVec3,
    /// Shear coefficients (s_i, s_j) = (−δ_I/δ_K, −δ_J/δ_K); |s| ≤ 1 on isotropic volumes.
    pub shear: [f64; 2],
    /// Translations (t_i, t_j) ≥ 0 that put the intermediate image's origin at its corner.
    pub trans: [f64; 2],
    /// Front-to-back order is increasing stored k (δ_K > 0).
    pub k_increasing: bool,
}

impl Factorization {
    pub fn new(cam: &Camera, g: &StoredGeom) -> Factorization {
        let delta = DVec3::from_array(std::array::from_fn(|a| cam.d[a] / g.spacing[a]));
        let k = principal_axis(delta);
        let perm = permutation(k);
        let dk = delta[perm[2]];
        let shear = [-delta[perm[0]] / dk, -delta[perm[1]] / dk];
        let kmax = g.dims_orig[perm[2]] as f64 - 1.0;
        let trans = [(-shear[0] * kmax).max(0.0), (-shear[1] * kmax).max(0.0)];
        Factorization { perm, delta, shear, trans, k_increasing: dk > 0.0 }
    }

    /// A perspective view's slicing, from each axis a's (cosine of the image's flattest ray with a,
    /// sign of d_a over the image or 0 if it changes) and the centre ray's world direction: K is the
    /// axis whose flattest ray is steepest, so that every ray crosses the slices at a bounded step;
    /// all rays must go the same way along K. Returns it with that cosine (−∞ when the rays go both
    /// ways along every axis); the caller decides whether it is steep enough. The shear is not used
    /// (the exact image evaluates each ray itself).
    pub fn for_rays(axis_cos: [(f64, i32); 3], centre_dir: [f64; 3], g: &StoredGeom) -> (Factorization, f64) {
        let mut best = (f64::NEG_INFINITY, 2usize, 0i32);
        for a in (0..3).rev() {
            let (cos, sign) = axis_cos[a];
            if sign != 0 && cos > best.0 * (1.0 + TIE_TOLERANCE) {
                best = (cos, a, sign);
            }
        }
        let (cos, k, sign) = best;
        let delta = DVec3::from_array(std::array::from_fn(|a| centre_dir[a] / g.spacing[a]));
        (Factorization { perm: permutation(k), delta, shear: [0.0; 2], trans: [0.0; 2], k_increasing: sign > 0 }, cos)
    }

    pub fn k_axis(&self) -> usize {
        self.perm[2]
    }

    /// Offset c(k) with u = n_I + c_i(k), v = n_J + c_j(k) for the slice at stored coordinate n_K = k.
    pub fn slice_offset(&self, g: &StoredGeom, k: f64) -> [f64; 2] {
        let bk = g.border[self.perm[2]] as f64;
        [
            self.shear[0] * (k - bk) + self.trans[0] - g.border[self.perm[0]] as f64,
            self.shear[1] * (k - bk) + self.trans[1] - g.border[self.perm[1]] as f64,
        ]
    }

    /// Unzoomed intermediate coordinates (u, v) of a stored point (world axis order).
    pub fn uv_from_stored(&self, g: &StoredGeom, n: DVec3) -> [f64; 2] {
        let c = self.slice_offset(g, n[self.perm[2]]);
        [n[self.perm[0]] + c[0], n[self.perm[1]] + c[1]]
    }

    /// Stored point (world axis order) on the ray of intermediate (u, v) at stored k.
    pub fn stored_from_uvk(&self, g: &StoredGeom, uv: [f64; 2], k: f64) -> DVec3 {
        let c = self.slice_offset(g, k);
        let mut n = DVec3::ZERO;
        n[self.perm[0]] = uv[0] - c[0];
        n[self.perm[1]] = uv[1] - c[1];
        n[self.perm[2]] = k;
        n
    }

    /// Largest (u, v) of any original voxel centre: the intermediate image spans [0, extent].
    pub fn extent(&self, g: &StoredGeom) -> [f64; 2] {
        let kmax = g.dims_orig[self.perm[2]] as f64 - 1.0;
        [
            g.dims_orig[self.perm[0]] as f64 - 1.0 + self.shear[0].abs() * kmax,
            g.dims_orig[self.perm[1]] as f64 - 1.0 + self.shear[1].abs() * kmax,
        ]
    }

    /// Affine map image → unzoomed intermediate: (u, v) = A · (x, y, 1), where (x, y) are image
    /// positions in pixel units (pixel centres at p + 0.5).
    pub fn intermediate_from_image(&self, cam: &Camera, g: &StoredGeom) -> [[f64; 3]; 2] {
        let at = |x: f64, y: f64| self.uv_from_stored(g, g.stored_from_world(cam.plane_point(x, y)));
        let o = at(0.0, 0.0);
        let ex = at(1.0, 0.0);
        let ey = at(0.0, 1.0);
        [[ex[0] - o[0], ey[0] - o[0], o[0]], [ex[1] - o[1], ey[1] - o[1], o[1]]]
    }

    /// World distance along the ray between two slices one stored k apart.
    pub fn world_step_per_k(&self, g: &StoredGeom, cam: &Camera) -> f64 {
        g.spacing[self.perm[2]] / cam.d[self.perm[2]].abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::{Camera, ViewSpec};

    fn geom(aniso: bool) -> StoredGeom {
        StoredGeom {
            dims_orig: [41, 37, 80],
            border: [1, 2, 1],
            dims: [45, 42, 84],
            spacing: if aniso { [0.9, 1.3, 2.0] } else { [1.0; 3] },
        }
    }

    #[test]
    fn tie_break_prefers_z() {
        assert_eq!(principal_axis(DVec3::new(1.0, 1.0, 1.0)), 2);
        assert_eq!(principal_axis(DVec3::new(1.0, -1.0, 0.5)), 1);
        assert_eq!(principal_axis(DVec3::new(-1.0, 0.99, 0.5)), 0);
    }

    /// The factorization must reproduce the camera: a point on the ray of image position (x, y), moved
    /// any distance along d, lands on the same (u, v) = A·(x, y, 1).
    #[test]
    fn reproduces_camera_rays() {
        let dirs = [
            [1.0, 1.0, 1.0],
            [-0.3, 0.8, -0.2],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [-1.0, 0.1, 0.0],
            [0.2, -1.0, 0.4],
            [0.7, 0.7, 0.1],
        ];
        for aniso in [false, true] {
            let g = geom(aniso);
            for dir in dirs {
                let spec = ViewSpec {
                    dir,
                    up: None,
                    center: None,
                    zoom: 1.7,
                    size: None,
                    projection: crate::view::Projection::Orthographic,
                };
                let cam = Camera::new(&spec, &g.volume_box()).unwrap();
                let f = Factorization::new(&cam, &g);
                let a = f.intermediate_from_image(&cam, &g);
                for (x, y) in [(3.5, 7.25), (0.0, 0.0), (40.0, 12.0)] {
                    let uv = [a[0][0] * x + a[0][1] * y + a[0][2], a[1][0] * x + a[1][1] * y + a[1][2]];
                    for t in [-30.0, 0.0, 11.0] {
                        let p = cam.plane_point(x, y) + t * cam.d;
                        let got = f.uv_from_stored(&g, g.stored_from_world(p));
                        assert!((got[0] - uv[0]).abs() < 1e-9 && (got[1] - uv[1]).abs() < 1e-9);
                    }
                    // and stored_from_uvk inverts it
                    let n = f.stored_from_uvk(&g, uv, 5.5);
                    let back = f.uv_from_stored(&g, n);
                    assert!((back[0] - uv[0]).abs() < 1e-9 && (back[1] - uv[1]).abs() < 1e-9);
                }
                // every original voxel centre lands inside [0, extent]
                let e = f.extent(&g);
                for c in g.volume_box().corners() {
                    let uv = f.uv_from_stored(&g, g.stored_from_world(c));
                    assert!(uv[0] > -1e-9 && uv[0] < e[0] + 1e-9 && uv[1] > -1e-9 && uv[1] < e[1] + 1e-9);
                }
                // δ_K > 0 ⇔ increasing k is front to back: depth grows with k along a ray
                let n0 = f.stored_from_uvk(&g, [3.0, 4.0], 10.0);
                let n1 = f.stored_from_uvk(&g, [3.0, 4.0], 11.0);
                let dz = cam.depth(g.world_from_stored(n1)) - cam.depth(g.world_from_stored(n0));
                assert_eq!(dz > 0.0, f.k_increasing);
                assert!(f.shear[0].abs() <= 1.0 + 1e-12 || aniso);
            }
        }
    }
}
