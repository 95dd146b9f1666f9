//! Blinn–Phong shading with a headlight.
//!
//! Consumes a straight (not premultiplied) TF colour, a unit normal (or a raw gradient) and the unit
//! viewing direction; produces the shaded straight colour in [0, 1]. The light sits at the camera
//! (l = −view_dir) and the viewer looks along view_dir, so the half vector is h = l. Shading is
//! two-sided (|n·l|) because a density gradient points either way across a surface.
// `!(x > 0.0)` is used on purpose: it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// Blinn–Phong coefficients; the specular highlight is white.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
}

impl Default for Shading {
    fn default() -> Self {
        Shading { ambient: 0.2, diffuse: 0.7, specular: 0.3, shininess: 24.0 }
    }
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Shading {
    /// `rgb·(ambient + diffuse·|n·l|) + specular·|n·h|^shininess` with l = h = −view_dir, each channel
    /// clamped to [0, 1]. `normal` and `view_dir` must be unit vectors (same space). A non-finite
    /// normal falls back to [`Shading::ambient_only`].
    #[inline]
    pub fn shade(&self, rgb: [f32; 3], normal: [f32; 3], view_dir: [f32; 3]) -> [f32; 3] {
        // |n·l| with l = −view_dir: the sign does not matter for a two-sided light.
        let ndl = dot(normal, view_dir).abs();
        // (`min` would turn NaN into 1, so test first.)
        if !ndl.is_finite() {
            return self.ambient_only(rgb);
        }
        let ndl = ndl.min(1.0);
        let diff = self.ambient + self.diffuse * ndl;
        let spec = if self.specular != 0.0 { self.specular * self.highlight(ndl) } else { 0.0 };
        [
            (rgb[0] * diff + spec).clamp(0.0, 1.0),
            (rgb[1] * diff + spec).clamp(0.0, 1.0),
            (rgb[2] * diff + spec).clamp(0.0, 1.0),
        ]
    }

    /// `x^shininess` for x in [0, 1]: by repeated multiplication for a whole exponent up to 64 (the
    /// usual case, and cheaper than `powf` in the compositing loop; equal to 5e-6 relative).
    #[inline]
    fn highlight(&self, x: f32) -> f32 {
        let e = self.shininess;
        if (0.0..=64.0).contains(&e) && e.fract() == 0.0 {
            x.powi(e as i32)
        } else {
            x.powf(e)
        }
    }

    /// The ambient term alone, for samples whose gradient is too small to give a direction.
    #[inline]
    pub fn ambient_only(&self, rgb: [f32; 3]) -> [f32; 3] {
        [
            (rgb[0] * self.ambient).clamp(0.0, 1.0),
            (rgb[1] * self.ambient).clamp(0.0, 1.0),
            (rgb[2] * self.ambient).clamp(0.0, 1.0),
        ]
    }

    /// Shades with a raw gradient: normalised when `|g| > tau` (NUMERICS §9: a vanishing gradient
    /// would give NaN), otherwise ambient only.
    #[inline]
    pub fn shade_gradient(&self, rgb: [f32; 3], gradient: [f32; 3], view_dir: [f32; 3], tau: f32) -> [f32; 3] {
        let g2 = dot(gradient, gradient);
        let len = g2.sqrt();
        if !(len > tau) || !len.is_finite() {
            return self.ambient_only(rgb);
        }
        let inv = 1.0 / len;
        self.shade(rgb, [gradient[0] * inv, gradient[1] * inv, gradient[2] * inv], view_dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(v: [f32; 3]) -> [f32; 3] {
        let l = dot(v, v).sqrt();
        [v[0] / l, v[1] / l, v[2] / l]
    }

    #[test]
    fn headlight_values() {
        let s = Shading::default();
        let view = [0.0, 0.0, 1.0];
        let rgb = [0.5, 0.25, 1.0];
        // Facing the camera (either side): ambient + diffuse + full specular.
        for n in [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]] {
            let o = s.shade(rgb, n, view);
            assert!((o[0] - (0.5 * 0.9 + 0.3)).abs() < 1e-6);
            assert!((o[1] - (0.25 * 0.9 + 0.3)).abs() < 1e-6);
            assert_eq!(o[2], 1.0, "clamped");
        }
        // Grazing: ambient only.
        let o = s.shade(rgb, [1.0, 0.0, 0.0], view);
        assert!((o[0] - 0.1).abs() < 1e-7 && (o[1] - 0.05).abs() < 1e-7);
        assert_eq!(o, s.ambient_only(rgb));
        // At 60°: n·l = 0.5.
        let n = unit([3f32.sqrt(), 0.0, 1.0]);
        let o = s.shade([0.4, 0.4, 0.4], n, view);
        let want = 0.4 * (0.2 + 0.35) + 0.3 * 0.5f32.powf(24.0);
        assert!((o[0] - want).abs() < 1e-6, "{} vs {want}", o[0]);
        // Rotating normal and view together changes nothing.
        let v2 = unit([1.0, 2.0, -0.5]);
        let n2 = unit([0.3, -1.0, 0.7]);
        let c = dot(n2, v2);
        let o = s.shade([0.3, 0.6, 0.9], n2, v2);
        for (ch, &base) in [0.3f32, 0.6, 0.9].iter().enumerate() {
            let want = (base * (0.2 + 0.7 * c.abs()) + 0.3 * c.abs().powf(24.0)).clamp(0.0, 1.0);
            assert!((o[ch] - want).abs() < 1e-6);
        }
    }

    #[test]
    fn highlight_equals_powf() {
        for e in [0.0f32, 1.0, 2.0, 24.0, 63.0, 64.0, 2.5, 100.0, 300.0] {
            let s = Shading { shininess: e, ..Shading::default() };
            for i in 0..=1000 {
                let x = i as f32 / 1000.0;
                let (a, b) = (s.highlight(x), x.powf(e));
                assert!((a - b).abs() <= 5e-6 * b + 1e-37, "x^{e} at {x}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn gradient_fallback() {
        let s = Shading::default();
        let view = [0.0, 1.0, 0.0];
        let rgb = [0.8, 0.6, 0.4];
        assert_eq!(s.shade_gradient(rgb, [0.0; 3], view, 1e-6), s.ambient_only(rgb));
        assert_eq!(s.shade_gradient(rgb, [1e-9, 0.0, 0.0], view, 1e-6), s.ambient_only(rgb));
        assert_eq!(s.shade_gradient(rgb, [f32::NAN, 0.0, 0.0], view, 1e-6), s.ambient_only(rgb));
        assert_eq!(s.shade(rgb, [f32::NAN, 0.0, 0.0], view), s.ambient_only(rgb));
        let a = s.shade_gradient(rgb, [0.0, -250.0, 0.0], view, 1e-6);
        assert_eq!(a, s.shade(rgb, [0.0, -1.0, 0.0], view));
        assert!(a.iter().all(|v| v.is_finite()));
    }
}
