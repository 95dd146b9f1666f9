//! The camera (the contract tests and users rely on). Consumes the view options and the volume's
//! geometry; produces a [`Camera`] that maps image pixels to world-space rays.
//!
//! Contract: voxel (i,j,k) of the original volume has its centre at world point (i·s_x, j·s_y, k·s_z);
//! C is the centre of the box spanned by the voxel centres (or `--center`); right r = normalize(d × up),
//! true up u = r × d; pixel (p_x, p_y), p_y = 0 the top row, has the image-plane point
//! P = C + ((p_x + 0.5 − W/2)/Z)·s·r + ((H/2 − p_y − 0.5)/Z)·s·u, with Z the zoom (pixels per voxel)
//! and s the smallest spacing.
//! - Orthographic: the ray through P along d; depth = signed distance along d from the plane through C.
//! - Perspective (`--perspective FOV`, the vertical field of view): the eye E = C − D·d with
//!   D = (H·s/(2Z)) / tan(FOV/2), so that the image plane through C spans the field of view; the ray
//!   of a pixel starts at E with direction normalize(P − E); depth = distance from E along the ray.
//!   `--eye X,Y,Z` places the eye instead: d = normalize(C − E), D = |C − E|, and the field of view
//!   follows from D, the zoom and the image size.
//! Only the box spanned by the voxel centres contributes (and, in perspective, only what lies in
//! front of the eye).

use crate::{Error, Result};
use glam::DVec3;

/// Original (un-padded) extents and spacing of a volume: all the camera needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeBox {
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
}

impl VolumeBox {
    /// Centre of the box spanned by the voxel centres.
    pub fn center(&self) -> DVec3 {
        DVec3::from_array(std::array::from_fn(|a| 0.5 * (self.dims[a] as f64 - 1.0) * self.spacing[a]))
    }
    pub fn corners(&self) -> [DVec3; 8] {
        std::array::from_fn(|c| {
            DVec3::from_array(std::array::from_fn(|a| {
                if c >> a & 1 == 1 {
                    (self.dims[a] as f64 - 1.0) * self.spacing[a]
                } else {
                    0.0
                }
            }))
        })
    }
    pub fn min_spacing(&self) -> f64 {
        self.spacing.iter().cloned().fold(f64::INFINITY, f64::min)
    }
}

/// How rays leave the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    Orthographic,
    /// Vertical field of view in degrees (0 < FOV < 180); the eye sits behind C along −d.
    Perspective {
        fov_deg: f64,
    },
    /// The eye at a world point; the view direction is from the eye to C (`dir` is ignored).
    Eye {
        eye: [f64; 3],
    },
}

/// What the user asked for (already parsed).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewSpec {
    /// Direction the camera looks along (any non-zero length), object/world space.
    pub dir: [f64; 3],
    /// Up hint; None = +z, or +y when the view is parallel to z.
    pub up: Option<[f64; 3]>,
    /// Look-at point in world units; None = the box centre.
    pub center: Option<[f64; 3]>,
    /// Pixels per voxel of the smallest spacing.
    pub zoom: f64,
    /// Image size; None = the smallest image holding the whole box (in perspective: the same
    /// size as the orthographic view, i.e. the box's section through C fits).
    pub size: Option<[usize; 2]>,
    pub projection: Projection,
}

impl ViewSpec {
    /// The camera direction for `--azimuth/--elevation`: the camera sits at (cos e·cos a, cos e·sin a, sin e)
    /// from the centre and looks back at it.
    pub fn dir_from_angles(azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
        let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        [-(e.cos() * a.cos()), -(e.cos() * a.sin()), -e.sin()]
    }
}

/// The documented default up vector for a view direction: +z, or +y when the view is parallel to z.
pub fn default_up(dir: [f64; 3]) -> [f64; 3] {
    let d = DVec3::from_array(dir).normalize_or_zero();
    if d.cross(DVec3::Z).length() < 1e-9 {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Unit viewing direction d.
    pub d: DVec3,
    /// Unit right vector r = normalize(d × up).
    pub r: DVec3,
    /// Unit true up u = r × d.
    pub u: DVec3,
    /// Look-at point C.
    pub c: DVec3,
    /// Pixels per voxel.
    pub zoom: f64,
    /// Smallest spacing s.
    pub s: f64,
    pub width: usize,
    pub height: usize,
    /// The eye, for a perspective camera.
    pub eye: Option<DVec3>,
}

/// Largest image side we accept (keeps every pixel count far from overflow).
pub const MAX_IMAGE_SIDE: usize = 1 << 15;

impl Camera {
    pub fn new(spec: &ViewSpec, vol: &VolumeBox) -> Result<Camera> {
        let c = match spec.center {
            Some(c) => {
                let c = DVec3::from_array(c);
                if !c.is_finite() {
                    return Err(Error::usage("--center must be finite"));
                }
                c
            }
            None => vol.center(),
        };
        let d = match spec.projection {
            Projection::Eye { eye } => {
                let e = DVec3::from_array(eye);
                if !e.is_finite() {
                    return Err(Error::usage(format!("--eye {eye:?} must be finite")));
                }
                let v = c - e;
                if !(v.length() > 1e-9 * (1.0 + c.length())) {
                    return Err(Error::usage("--eye must differ from the look-at point (--center)"));
                }
                v
            }
            _ => DVec3::from_array(spec.dir),
        };
        if !d.is_finite() || d.length() < 1e-12 {
            return Err(Error::usage(format!("--view-dir {:?} must be a finite non-zero vector", spec.dir)));
        }
        let d = d.normalize();
        if let Projection::Perspective { fov_deg } = spec.projection {
            if !(fov_deg.is_finite() && fov_deg > 0.0 && fov_deg < 180.0) {
                return Err(Error::usage(format!(
                    "--perspective {fov_deg} must be a field of view in (0, 180) degrees"
                )));
            }
        }
        if !(spec.zoom.is_finite() && spec.zoom > 0.0) {
            return Err(Error::usage(format!("--zoom {} must be a positive number", spec.zoom)));
        }
        let up = match spec.up {
            Some(u) => {
                let u = DVec3::from_array(u);
                if !u.is_finite() || u.length() < 1e-12 {
                    return Err(Error::usage(format!("--up {:?} must be a finite non-zero vector", spec.up)));
                }
                u.normalize()
            }
            None => DVec3::from_array(default_up(d.to_array())),
        };
        let rc = d.cross(up);
        if rc.length() < 1e-9 {
            return Err(Error::usage("--up is parallel to the view direction; choose another --up"));
        }
        let r = rc.normalize();
        let u = r.cross(d);
        let s = vol.min_spacing();
        let (width, height) = match spec.size {
            Some([w, h]) => (w, h),
            None => {
                // Smallest image whose pixel centres cover every projected box corner.
                let (mut ar, mut au) = (0.0f64, 0.0f64);
                for p in vol.corners() {
                    ar = ar.max((p - c).dot(r).abs());
                    au = au.max((p - c).dot(u).abs());
                }
                // In f64 first: a huge --zoom must be refused, not wrap round to a 1-pixel image.
                let side = |a: f64| -> Result<usize> {
                    let n = (2.0 * a * spec.zoom / s).ceil() + 2.0;
                    if !(n <= MAX_IMAGE_SIDE as f64) {
                        return Err(Error::usage(format!(
                            "--zoom {} (and --center) make a default image of {n:.3e} pixels per side (at most {MAX_IMAGE_SIDE}); lower --zoom or give --size",
                            spec.zoom
                        )));
                    }
                    Ok(n as usize)
                };
                (side(ar)?, side(au)?)
            }
        };
        if width == 0 || height == 0 {
            return Err(Error::usage(format!("image size {width}x{height} is empty")));
        }
        if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
            return Err(Error::usage(format!(
                "image size {width}x{height} exceeds {MAX_IMAGE_SIDE} pixels per side; lower --zoom or give --size"
            )));
        }
        let eye = match spec.projection {
            Projection::Orthographic => None,
            Projection::Perspective { fov_deg } => {
                let dist = (height as f64 * s / (2.0 * spec.zoom)) / (0.5 * fov_deg.to_radians()).tan();
                Some(c - dist * d)
            }
            Projection::Eye { eye } => Some(DVec3::from_array(eye)),
        };
        Ok(Camera { d, r, u, c, zoom: spec.zoom, s, width, height, eye })
    }

    /// The ray of image position (x, y) (pixel centres at p + 0.5): its origin (the image-plane point
    /// for orthographic views, the eye in perspective) and its unnormalised direction (d, or P − E).
    pub fn ray(&self, x: f64, y: f64) -> (DVec3, DVec3) {
        let p = self.plane_point(x, y);
        match self.eye {
            None => (p, self.d),
            Some(e) => (e, p - e),
        }
    }

    /// The vertical field of view in degrees of a perspective camera.
    pub fn fov_deg(&self) -> Option<f64> {
        self.eye.map(|e| {
            let dist = (self.c - e).dot(self.d);
            2.0 * ((self.height as f64 * self.s / (2.0 * self.zoom)) / dist).atan().to_degrees()
        })
    }

    /// World point on the image plane through C for the image position (x, y) in pixel units, where
    /// pixel (p_x, p_y) has its centre at (p_x + 0.5, p_y + 0.5).
    pub fn plane_point(&self, x: f64, y: f64) -> DVec3 {
        self.c
            + ((x - self.width as f64 / 2.0) / self.zoom) * self.s * self.r
            + ((self.height as f64 / 2.0 - y) / self.zoom) * self.s * self.u
    }

    /// Depth of a world point: orthographic, the signed distance along d from the image plane
    /// through C; perspective, the distance from the eye.
    pub fn depth(&self, p: DVec3) -> f64 {
        match self.eye {
            None => (p - self.c).dot(self.d),
            Some(e) => (p - e).length(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    fn vol() -> VolumeBox {
        VolumeBox { dims: [41, 41, 80], spacing: [1.0, 1.0, 1.0] }
    }
    #[test]
    fn basis_is_right_handed_and_orthonormal() {
        for dir in [[1.0, 1.0, 1.0], [0.0, 0.0, -1.0], [0.3, -2.0, 0.1], [0.0, 0.0, 1.0]] {
            let spec =
                ViewSpec { dir, up: None, center: None, zoom: 1.0, size: None, projection: Projection::Orthographic };
            let c = Camera::new(&spec, &vol()).unwrap();
            assert!((c.r.dot(c.u)).abs() < 1e-12 && (c.r.dot(c.d)).abs() < 1e-12);
            assert!((c.r.cross(c.u) - (-c.d)).length() < 1e-12, "r × u = −d (camera looks along d)");
        }
    }
    #[test]
    fn centre_pixel_ray_passes_through_c() {
        let spec = ViewSpec {
            dir: [0.0, 1.0, 0.0],
            up: None,
            center: None,
            zoom: 2.0,
            size: Some([10, 6]),
            projection: Projection::Orthographic,
        };
        let c = Camera::new(&spec, &vol()).unwrap();
        assert!((c.plane_point(5.0, 3.0) - c.c).length() < 1e-12);
        // one pixel right moves s/Z along r; y grows downwards
        assert!((c.plane_point(6.0, 3.0) - c.c - 0.5 * c.r).length() < 1e-12);
        assert!((c.plane_point(5.0, 4.0) - c.c + 0.5 * c.u).length() < 1e-12);
        // looking along +y with up +z: r = y × z = +x
        assert!((c.r - DVec3::X).length() < 1e-12);
    }
    #[test]
    fn default_size_holds_box() {
        let spec = ViewSpec {
            dir: [1.0, 0.0, 0.0],
            up: None,
            center: None,
            zoom: 1.0,
            size: None,
            projection: Projection::Orthographic,
        };
        let c = Camera::new(&spec, &vol()).unwrap();
        // box 40 (y) × 79 (z) voxels: pixel centres must reach ±20, ±39.5
        assert!(c.width as f64 >= 41.0 && c.height as f64 >= 80.0);
        assert!(c.width <= 44 && c.height <= 83);
    }
    #[test]
    fn bad_options() {
        let mut spec = ViewSpec {
            dir: [0.0, 0.0, 0.0],
            up: None,
            center: None,
            zoom: 1.0,
            size: None,
            projection: Projection::Orthographic,
        };
        assert!(Camera::new(&spec, &vol()).is_err());
        spec.dir = [1.0, 0.0, 0.0];
        spec.zoom = 0.0;
        assert!(Camera::new(&spec, &vol()).is_err());
        spec.zoom = 1.0;
        spec.up = Some([2.0, 0.0, 0.0]);
        assert!(Camera::new(&spec, &vol()).is_err());
        spec.up = None;
        spec.size = Some([0, 5]);
        assert!(Camera::new(&spec, &vol()).is_err());
    }
    #[test]
    fn huge_zoom_without_size_is_refused() {
        // Regression: `ceil() as usize + 2` saturated and wrapped round to a 1-pixel image.
        for zoom in [1e25, 1e300, f64::MAX, 900.0] {
            let spec = ViewSpec {
                dir: [1.0, 0.3, 0.2],
                up: None,
                center: None,
                zoom,
                size: None,
                projection: Projection::Orthographic,
            };
            let e = Camera::new(&spec, &vol()).unwrap_err().to_string();
            assert!(e.contains("--zoom") && e.contains("--size"), "{e}");
        }
        // The largest accepted default size is at most MAX_IMAGE_SIDE and holds the box.
        let spec = ViewSpec {
            dir: [1.0, 0.0, 0.0],
            up: None,
            center: None,
            zoom: 400.0,
            size: None,
            projection: Projection::Orthographic,
        };
        let c = Camera::new(&spec, &vol()).unwrap();
        assert!(c.height <= MAX_IMAGE_SIDE && c.height as f64 >= 79.0 * 400.0, "{}", c.height);
        // A far-away --center makes the same overflow.
        let spec = ViewSpec {
            dir: [0.0, 1.0, 0.0],
            up: None,
            center: Some([1e300, 0.0, 0.0]),
            zoom: 1.0,
            size: None,
            projection: Projection::Orthographic,
        };
        assert!(Camera::new(&spec, &vol()).is_err());
    }
    #[test]
    fn angles() {
        let d = ViewSpec::dir_from_angles(0.0, 0.0);
        assert!((DVec3::from_array(d) - DVec3::new(-1.0, 0.0, 0.0)).length() < 1e-12);
        let d = ViewSpec::dir_from_angles(90.0, 0.0);
        assert!((DVec3::from_array(d) - DVec3::new(0.0, -1.0, 0.0)).length() < 1e-12);
    }
}
