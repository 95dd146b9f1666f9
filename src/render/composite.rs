//! Compositing. Consumes, per resampled slice in front-to-back order, the real fields on the slice's
//! padded pixel grid (density, and the stored-index derivatives ∂I, ∂J, ∂K when gradients are needed)
//! with their placement in the intermediate image; produces the intermediate image: premultiplied
//! RGBA plus iso state and AOV accumulators. Gradient → shading → transfer function → front-to-back
//! "over" with the opacity corrected for the true step (NUMERICS §8). Each pixel sees the slices in plan
//! order whatever the thread count, so the result is bit-identical for any `--threads`.
//! Next stage: `render::warp`.

use crate::plan::RenderPlan;
use crate::render::shade::Shading;
use crate::render::tf::Lut;
use glam::Vec3;
use rayon::prelude::*;

/// Accumulated opacity above which a pixel is finished (half an 8-bit LSB, NUMERICS §8).
pub const OPAQUE: f32 = 1.0 - 1.0 / 510.0;

/// The fields of one slice, as the slice sources produce them: `[row][stride]` arrays for rows
/// `row0..row0+rows` of the padded slice grid, element `r·stride + (mf − col0)` for slice column mf.
pub struct SliceFields<'a> {
    pub d: &'a [f32],
    pub gi: &'a [f32],
    pub gj: &'a [f32],
    pub gk: &'a [f32],
    pub stride: usize,
    pub col0: usize,
    pub row0: usize,
    pub rows: usize,
    /// Slice pixel (mf, ms) lands on intermediate pixel (mf + off[0], ms + off[1]).
    pub off: [i64; 2],
    /// Slice columns whose position lies inside the original extent.
    pub cols: std::ops::Range<usize>,
    /// Stored K position of the slice.
    pub k: f64,
}

/// Everything per view that compositing needs, derived once from the plan.
pub struct Compositor {
    pub lut: Lut,
    pub shading: Option<Shading>,
    /// Added to every density (the mean removed in fv-prep).
    pub mean: f32,
    /// World gradient = (gI·gx_scale[0], …) scattered into world axes perm.
    pub perm: [usize; 3],
    pub inv_spacing: [f32; 3],
    pub view_dir: Vec3,
    pub step_ratio: f32,
    pub iso: Option<f32>,
    pub iso_rgb: [f32; 3],
    pub need_gradient: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    /// |∇f| (world units) below which a sample is unshaded (ambient only).
    pub grad_floor: f32,
    /// depth = dc[0] + dc[1]·u_pix + dc[2]·v_pix + dc[3]·k
    pub depth_coef: [f64; 4],
    /// Signed stored-k distance between consecutive slices in traversal order.
    pub k_step: f64,
    pub nch: usize,
    /// Channel offsets.
    pub ch_iso: usize,
    pub ch_normal: usize,
    pub ch_depth: usize,
}

impl Compositor {
    pub fn new(
        plan: &RenderPlan,
        lut: Lut,
        shading: Option<Shading>,
        mean: f64,
        data_range: f64,
        iso_rgb: [f32; 3],
        unit_step: f64,
    ) -> Compositor {
        // The TF's opacities are per `unit_step` voxels of the smallest spacing (docs/TF.md).
        let step_ratio = plan.step_ratio / unit_step;
        let g = &plan.geom;
        let mut nch = 4;
        let ch_iso = nch;
        if plan.iso.is_some() {
            nch += 1 + if plan.need_gradient { 3 } else { 0 };
        }
        let ch_normal = nch;
        if plan.aov_normal {
            nch += 3;
        }
        let ch_depth = nch;
        if plan.aov_depth {
            nch += 1;
        }
        debug_assert_eq!(nch, plan.intermediate_channels());
        // depth is affine in (u_pix, v_pix, k): evaluate at 4 points (u_pix, v_pix in the window,
        // whose pixel 0 is inter_origin of the full intermediate image).
        let o = plan.inter_origin;
        let depth_at = |u: f64, v: f64, k: f64| {
            let (u, v) = (u + o[0] as f64, v + o[1] as f64);
            let n = plan.fac.stored_from_uvk(g, [u / plan.zeta[0], v / plan.zeta[1]], k);
            plan.cam.depth(g.world_from_stored(n))
        };
        let d0 = depth_at(0.0, 0.0, 0.0);
        let depth_coef = [d0, depth_at(1.0, 0.0, 0.0) - d0, depth_at(0.0, 1.0, 0.0) - d0, depth_at(0.0, 0.0, 1.0) - d0];
        let smin = plan.cam.s as f32;
        // NUMERICS §9: a gradient below 1e-6 of the data range per voxel (plus an f32 floor) is noise.
        let grad_floor = ((1e-6 * data_range + 10.0 * f32::EPSILON as f64 * (mean.abs() + data_range)) as f32) / smin;
        Compositor {
            // Opacity per unit step → per true step, once per table entry instead of per sample.
            lut: lut.corrected(step_ratio as f32),
            shading,
            mean: mean as f32,
            perm: plan.perm,
            inv_spacing: std::array::from_fn(|a| (1.0 / g.spacing[a]) as f32),
            view_dir: Vec3::new(plan.cam.d.x as f32, plan.cam.d.y as f32, plan.cam.d.z as f32),
            step_ratio: step_ratio as f32,
            iso: plan.iso.map(|v| v as f32),
            iso_rgb,
            need_gradient: plan.need_gradient,
            aov_normal: plan.aov_normal,
            aov_depth: plan.aov_depth,
            grad_floor,
            depth_coef,
            k_step: if plan.front_to_back_increasing_k { 1.0 } else { -1.0 } * plan.n_k as f64 / plan.k_pad as f64,
            nch,
            ch_iso,
            ch_normal,
            ch_depth,
        }
    }

    /// A fresh intermediate image: interleaved channels, `nch` per pixel.
    pub fn new_image(&self, w: usize, h: usize) -> Vec<f32> {
        let mut img = vec![0.0f32; w * h * self.nch];
        if self.iso.is_some() {
            for px in img.chunks_exact_mut(self.nch) {
                px[self.ch_iso] = f32::NAN; // no previous sample yet
            }
        }
        img
    }

    fn world_gradient(&self, gi: f32, gj: f32, gk: f32) -> Vec3 {
        let mut g = [0.0f32; 3];
        g[self.perm[0]] = gi * self.inv_spacing[self.perm[0]];
        g[self.perm[1]] = gj * self.inv_spacing[self.perm[1]];
        g[self.perm[2]] = gk * self.inv_spacing[self.perm[2]];
        Vec3::from_array(g)
    }

    /// Composites one slice into the intermediate image `img` of width `w`. `done` is the
    /// [`Coverage`](super::coverage::Coverage) mask of the same rows as `img` (`[v][u]`, 1 =
    /// finished): finished pixels are not sampled, and pixels that become opaque are marked.
    pub fn composite(&self, img: &mut [f32], done: &mut [u8], w: usize, f: &SliceFields) {
        let nch = self.nch;
        let h = img.len() / (w * nch);
        debug_assert_eq!(done.len(), w * h);
        // intermediate rows touched: v = ms + off[1] for ms in row0..row0+rows
        let v0 = (f.row0 as i64 + f.off[1]).max(0) as usize;
        let v1 = ((f.row0 + f.rows) as i64 + f.off[1]).clamp(0, h as i64) as usize;
        if v0 >= v1 {
            return;
        }
        let u_lo = (f.cols.start as i64 + f.off[0]).max(0) as usize;
        let u_hi = ((f.cols.end as i64) + f.off[0]).clamp(0, w as i64) as usize;
        let img_rows = img[v0 * w * nch..v1 * w * nch].par_chunks_mut(w * nch);
        let done_rows = done[v0 * w..v1 * w].par_chunks_mut(w);
        img_rows.zip(done_rows).enumerate().for_each(|(dv, (row, drow))| {
            let v = v0 + dv;
            let ms = (v as i64 - f.off[1]) as usize;
            let r = ms - f.row0;
            // slice index of intermediate column u_lo; every per-row slice below is u_lo..u_hi
            let s0 = r * f.stride + (u_lo as i64 - f.off[0]) as usize - f.col0;
            let s1 = s0 + (u_hi - u_lo);
            let drow = &mut drow[u_lo..u_hi];
            let px_row = &mut row[u_lo * nch..u_hi * nch];
            let d = &f.d[s0..s1];
            match self.iso {
                Some(iso) if self.need_gradient => {
                    let (gi, gj, gk) = (&f.gi[s0..s1], &f.gj[s0..s1], &f.gk[s0..s1]);
                    for (q, (px, done)) in px_row.chunks_exact_mut(nch).zip(drow.iter_mut()).enumerate() {
                        if *done != 0 {
                            continue;
                        }
                        let val = d[q] + self.mean;
                        if self.iso_step(px, val, [gi[q], gj[q], gk[q]], iso, u_lo + q, v, f.k) {
                            *done = 1;
                        }
                    }
                }
                Some(iso) => {
                    for (q, (px, done)) in px_row.chunks_exact_mut(nch).zip(drow.iter_mut()).enumerate() {
                        if *done != 0 {
                            continue;
                        }
                        let val = d[q] + self.mean;
                        if self.iso_step(px, val, [0.0; 3], iso, u_lo + q, v, f.k) {
                            *done = 1;
                        }
                    }
                }
                None => {
                    for (q, (px, done)) in px_row.chunks_exact_mut(nch).zip(drow.iter_mut()).enumerate() {
                        if *done != 0 {
                            continue;
                        }
                        let val = d[q] + self.mean;
                        let grad = if self.need_gradient {
                            Some(self.world_gradient(f.gi[s0 + q], f.gj[s0 + q], f.gk[s0 + q]))
                        } else {
                            None
                        };
                        self.dvr_sample(px, val, grad, u_lo + q, v, f.k);
                        if px[3] >= OPAQUE {
                            *done = 1;
                        }
                    }
                }
            }
        });
    }

    fn normal_of(&self, g: Vec3) -> Option<Vec3> {
        let l = g.length();
        if l > self.grad_floor && l.is_finite() {
            Some(g / l)
        } else {
            None
        }
    }

    fn shade(&self, rgb: [f32; 3], grad: Option<Vec3>) -> [f32; 3] {
        match (&self.shading, grad.and_then(|g| self.normal_of(g))) {
            (Some(s), Some(n)) => s.shade(rgb, n.to_array(), self.view_dir.to_array()),
            (Some(s), None) => s.ambient_only(rgb),
            (None, _) => rgb,
        }
    }

    fn depth(&self, u: usize, v: usize, k: f64) -> f32 {
        let c = &self.depth_coef;
        (c[0] + c[1] * u as f64 + c[2] * v as f64 + c[3] * k) as f32
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn dvr_sample(&self, px: &mut [f32], val: f32, grad: Option<Vec3>, u: usize, v: usize, k: f64) {
        let rgba = self.lut.lookup(val);
        let a = rgba[3];
        if !(a > 0.0) {
            return;
        }
        let rgb = self.shade([rgba[0], rgba[1], rgba[2]], grad);
        let w = (1.0 - px[3]) * a;
        px[0] += w * rgb[0];
        px[1] += w * rgb[1];
        px[2] += w * rgb[2];
        px[3] += w;
        if self.aov_normal {
            if let Some(n) = grad.and_then(|g| self.normal_of(g)) {
                px[self.ch_normal] += w * n.x;
                px[self.ch_normal + 1] += w * n.y;
                px[self.ch_normal + 2] += w * n.z;
            }
        }
        if self.aov_depth {
            px[self.ch_depth] += w * self.depth(u, v, k);
        }
    }

    /// One iso-mode sample: records (val, raw slice gradient) as the ray's previous sample, or, at
    /// the first crossing, shades the surface there; returns true when the pixel is finished. The
    /// gradient is kept in slice (I, J, K) index units and turned into world units only at the hit
    /// (the map is linear, so interpolating first is the same surface normal).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn iso_step(&self, px: &mut [f32], val: f32, graw: [f32; 3], iso: f32, u: usize, v: usize, k: f64) -> bool {
        let ci = self.ch_iso;
        let prev = px[ci];
        let crossed = !prev.is_nan() && ((prev < iso) != (val < iso) || val == iso);
        if !crossed {
            px[ci] = val;
            if self.need_gradient {
                px[ci + 1] = graw[0];
                px[ci + 2] = graw[1];
                px[ci + 3] = graw[2];
            }
            return false;
        }
        self.iso_hit(px, prev, val, graw, iso, u, v, k);
        true
    }

    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn iso_hit(&self, px: &mut [f32], prev: f32, val: f32, graw: [f32; 3], iso: f32, u: usize, v: usize, k: f64) {
        let ci = self.ch_iso;
        // Root between the two bracketing samples, by linear interpolation of the density.
        let t = if val != prev { ((iso - prev) / (val - prev)).clamp(0.0, 1.0) } else { 1.0 };
        let g = if self.need_gradient {
            let lerp = |c: usize| px[ci + 1 + c] + (graw[c] - px[ci + 1 + c]) * t;
            Some(self.world_gradient(lerp(0), lerp(1), lerp(2)))
        } else {
            None
        };
        let rgb = self.shade(self.iso_rgb, g);
        px[0] = rgb[0];
        px[1] = rgb[1];
        px[2] = rgb[2];
        px[3] = 1.0;
        if self.aov_normal {
            let n = g.and_then(|g| self.normal_of(g)).unwrap_or(Vec3::ZERO);
            px[self.ch_normal..self.ch_normal + 3].copy_from_slice(&n.to_array());
        }
        if self.aov_depth {
            // The previous sample lies one slice step back along the traversal.
            px[self.ch_depth] = self.depth(u, v, k - (1.0 - t) as f64 * self.k_step);
        }
    }
}
