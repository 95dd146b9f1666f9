//! Compositing. Consumes, per resampled slice in front-to-back order, the samples of the slice
//! (density, and the stored-index derivatives ∂I, ∂J, ∂K when gradients are needed) at the pixels
//! of the image being composited (the intermediate image of the 4EF path: a slice's zoomed grid
//! placed at an offset, [`Compositor::composite`]; the final image of the exact path: one sample
//! per pixel ray, `render::pixels`); produces premultiplied RGBA plus iso state and AOV
//! accumulators. Gradient → shading → transfer function → front-to-back "over" with the opacity
//! corrected for the true step (NUMERICS §8).
//!
//! Determinism: every pixel is composited front to back in plan order and stops when its
//! accumulated opacity reaches [`OPAQUE`] (DVR) or at its first crossing (iso), whatever pixels
//! the slice stage evaluated; so each pixel sees the same operations in the same order whatever
//! the thread count or the number of processes.

use crate::plan::RenderPlan;
use crate::render::shade::Shading;
use crate::render::tf::Lut;
use glam::Vec3;
use rayon::prelude::*;

/// Accumulated opacity above which a pixel is finished: what the rest of the ray could still add
/// is below 1/4096 (a sixteenth of an 8-bit step; NUMERICS §8 bounds the change by 1 − OPAQUE).
pub const OPAQUE: f32 = 1.0 - 1.0 / 4096.0;

/// The fields of one slice on its zoomed grid (4EF path): `[row][stride]` arrays for rows
/// `row0..row0+rows` of the padded slice grid, element `r·stride + (mf − col0)` for slice column mf.
pub struct GridSamples<'a> {
    pub d: &'a [f32],
    /// ∂/∂I, ∂/∂J, ∂/∂K per stored sample (empty without gradients).
    pub d_i: &'a [f32],
    pub d_j: &'a [f32],
    pub d_k: &'a [f32],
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
    /// The orthographic view direction (perspective rays bring their own).
    pub view_dir: Vec3,
    pub iso: Option<f32>,
    pub iso_rgb: [f32; 3],
    pub need_gradient: bool,
    pub aov_normal: bool,
    pub aov_depth: bool,
    /// |∇f| (world units) below which a sample is unshaded (ambient only).
    pub grad_floor: f32,
    /// 4EF path: depth = dc[0] + dc[1]·u_pix + dc[2]·v_pix + dc[3]·k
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
        let comp = plan.comp();
        // The TF's opacities are per `unit_step` voxels of the smallest spacing (docs/TF.md).
        let step_ratio = comp.step_ratio / unit_step;
        let g = plan.geom();
        let mut nch = 4;
        let ch_iso = nch;
        if comp.iso.is_some() {
            nch += comp.iso_state;
        }
        let ch_normal = nch;
        if comp.aov_normal {
            nch += 3;
        }
        let ch_depth = nch;
        if comp.aov_depth {
            nch += 1;
        }
        debug_assert_eq!(nch, comp.channels());
        // 4EF path: depth is affine in (u_pix, v_pix, k) of the intermediate window.
        let depth_coef = match (plan.warp_layout(), plan.zoomed()) {
            (Some(w), Some(z)) => {
                let o = w.origin;
                let depth_at = |u: f64, v: f64, k: f64| {
                    let (u, v) = (u + o[0] as f64, v + o[1] as f64);
                    let n = plan.fac().stored_from_uvk(g, [u / z.zeta[0], v / z.zeta[1]], k);
                    plan.cam().depth(g.world_from_stored(n))
                };
                let d0 = depth_at(0.0, 0.0, 0.0);
                [d0, depth_at(1.0, 0.0, 0.0) - d0, depth_at(0.0, 1.0, 0.0) - d0, depth_at(0.0, 0.0, 1.0) - d0]
            }
            _ => [0.0; 4],
        };
        let smin = plan.cam().s as f32;
        // NUMERICS §9: a gradient below 1e-6 of the data range per voxel (plus an f32 floor) is noise.
        let grad_floor = ((1e-6 * data_range + 10.0 * f32::EPSILON as f64 * (mean.abs() + data_range)) as f32) / smin;
        let d = plan.cam().d;
        let k = plan.samples();
        Compositor {
            // Opacity per unit step → per true step, once per table entry instead of per sample.
            lut: lut.corrected(step_ratio as f32),
            shading,
            mean: mean as f32,
            perm: plan.perm(),
            inv_spacing: std::array::from_fn(|a| (1.0 / g.spacing[a]) as f32),
            view_dir: Vec3::new(d.x as f32, d.y as f32, d.z as f32),
            iso: comp.iso.map(|v| v as f32),
            iso_rgb,
            need_gradient: comp.need_gradient,
            aov_normal: comp.aov_normal,
            aov_depth: comp.aov_depth,
            grad_floor,
            depth_coef,
            k_step: if comp.k_increasing { 1.0 } else { -1.0 } * k.n_k() as f64 / k.k_pad() as f64,
            nch,
            ch_iso,
            ch_normal,
            ch_depth,
        }
    }

    /// A fresh accumulator image: interleaved channels, `nch` per pixel.
    pub fn new_image(&self, w: usize, h: usize) -> Vec<f32> {
        let mut img = vec![0.0f32; w * h * self.nch];
        self.reset(&mut img);
        img
    }

    /// Resets accumulator pixels to "nothing composited" (transparent; no previous iso sample).
    pub fn reset(&self, px: &mut [f32]) {
        px.fill(0.0);
        if self.iso.is_some() {
            for p in px.chunks_exact_mut(self.nch) {
                p[self.ch_iso] = f32::NAN;
            }
        }
    }

    /// Slice-index gradient (per stored sample along I, J, K) → world gradient.
    #[inline]
    pub fn world_gradient(&self, graw: [f32; 3]) -> Vec3 {
        let mut g = [0.0f32; 3];
        g[self.perm[0]] = graw[0] * self.inv_spacing[self.perm[0]];
        g[self.perm[1]] = graw[1] * self.inv_spacing[self.perm[1]];
        g[self.perm[2]] = graw[2] * self.inv_spacing[self.perm[2]];
        Vec3::from_array(g)
    }

    #[inline(always)]
    fn normal_of(&self, g: Vec3) -> Option<Vec3> {
        let l = g.length();
        if l > self.grad_floor && l.is_finite() {
            Some(g / l)
        } else {
            None
        }
    }

    // (inline: a call returns the colour through memory, and the blend's wider load of it then
    // waits for the store to retire)
    #[inline(always)]
    fn shade(&self, rgb: [f32; 3], grad: Option<Vec3>, view: Vec3) -> [f32; 3] {
        match (&self.shading, grad.and_then(|g| self.normal_of(g))) {
            (Some(s), Some(n)) => s.shade(rgb, n.to_array(), view.to_array()),
            (Some(s), None) => s.ambient_only(rgb),
            (None, _) => rgb,
        }
    }

    /// One DVR sample into `px`: the density `val` (mean included), the world gradient, the
    /// sample's depth, the ray's direction and, for rays whose step differs from the plan's
    /// (perspective), the ratio of their step to the plan's (the opacity is corrected by
    /// α′ = 1 − (1 − α_plan)^ratio). Nothing changes where the TF is transparent.
    #[inline]
    pub fn dvr(&self, px: &mut [f32], val: f32, grad: Option<Vec3>, depth: f32, view: Vec3, ratio: Option<f32>) {
        let rgba = self.lut.lookup(val);
        let a = match ratio {
            None => rgba[3],
            Some(r) => self.lut.rescaled_alpha(rgba[3], r),
        };
        if !(a > 0.0) {
            return;
        }
        let rgb = self.shade([rgba[0], rgba[1], rgba[2]], grad, view);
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
            px[self.ch_depth] += w * depth;
        }
    }

    /// The fraction t ∈ [0, 1] of the way from the previous sample `prev` to `val` where the ray
    /// crosses the iso value, or None (no previous sample, or no crossing).
    #[inline]
    pub fn iso_crossing(&self, prev: f32, val: f32, iso: f32) -> Option<f32> {
        let crossed = !prev.is_nan() && ((prev < iso) != (val < iso) || val == iso);
        crossed.then(|| if val != prev { ((iso - prev) / (val - prev)).clamp(0.0, 1.0) } else { 1.0 })
    }

    /// Shades an iso hit into `px` (opaque): the surface colour lit with the world gradient `g`.
    #[inline]
    pub fn iso_shade(&self, px: &mut [f32], g: Option<Vec3>, depth: f32, view: Vec3) {
        let rgb = self.shade(self.iso_rgb, g, view);
        px[0] = rgb[0];
        px[1] = rgb[1];
        px[2] = rgb[2];
        px[3] = 1.0;
        if self.aov_normal {
            let n = g.and_then(|g| self.normal_of(g)).unwrap_or(Vec3::ZERO);
            px[self.ch_normal..self.ch_normal + 3].copy_from_slice(&n.to_array());
        }
        if self.aov_depth {
            px[self.ch_depth] = depth;
        }
    }

    /// Whether a pixel of the accumulators is finished (opaque, or an iso hit).
    #[inline]
    pub fn finished(&self, px: &[f32]) -> bool {
        px[3] >= OPAQUE
    }

    fn depth_4ef(&self, u: usize, v: usize, k: f64) -> f32 {
        let c = &self.depth_coef;
        (c[0] + c[1] * u as f64 + c[2] * v as f64 + c[3] * k) as f32
    }

    /// Composites one slice's zoomed grid (4EF path) into the image `img` of width `w` (the
    /// accumulators). `done` marks pixels finished
    /// before the group (`[v][u]`, 1 = finished or never read by the warp): they are not sampled;
    /// pixels that become opaque in `img` take no more samples.
    pub fn composite(&self, img: &mut [f32], done: &[u8], w: usize, f: &GridSamples) {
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
        if u_lo >= u_hi {
            return;
        }
        let img_rows = img[v0 * w * nch..v1 * w * nch].par_chunks_mut(w * nch);
        let done_rows = done[v0 * w..v1 * w].par_chunks(w);
        img_rows.zip(done_rows).enumerate().for_each(|(dv, (row, drow))| {
            let v = v0 + dv;
            let ms = (v as i64 - f.off[1]) as usize;
            let r = ms - f.row0;
            // slice index of intermediate column u_lo; every per-row slice below is u_lo..u_hi
            let s0 = r * f.stride + (u_lo as i64 - f.off[0]) as usize - f.col0;
            let s1 = s0 + (u_hi - u_lo);
            let drow = &drow[u_lo..u_hi];
            let px_row = &mut row[u_lo * nch..u_hi * nch];
            let d = &f.d[s0..s1];
            let view = self.view_dir;
            for (q, (px, &done)) in px_row.chunks_exact_mut(nch).zip(drow).enumerate() {
                if done != 0 || px[3] >= OPAQUE {
                    continue;
                }
                let val = d[q] + self.mean;
                let graw = if self.need_gradient { [f.d_i[s0 + q], f.d_j[s0 + q], f.d_k[s0 + q]] } else { [0.0; 3] };
                match self.iso {
                    Some(iso) => {
                        let ci = self.ch_iso;
                        match self.iso_crossing(px[ci], val, iso) {
                            None => {
                                px[ci] = val;
                                if self.need_gradient {
                                    px[ci + 1..ci + 4].copy_from_slice(&graw);
                                }
                            }
                            Some(t) => {
                                // the gradient kept in slice index units, interpolated linearly to
                                // the root, turned into world units only at the hit
                                let g = self.need_gradient.then(|| {
                                    let lerp = |c: usize| px[ci + 1 + c] + (graw[c] - px[ci + 1 + c]) * t;
                                    self.world_gradient([lerp(0), lerp(1), lerp(2)])
                                });
                                // the previous sample lies one slice step back along the traversal
                                let depth = self.depth_4ef(u_lo + q, v, f.k - (1.0 - t) as f64 * self.k_step);
                                self.iso_shade(px, g, depth, view);
                            }
                        }
                    }
                    None => {
                        let g = self.need_gradient.then(|| self.world_gradient(graw));
                        let depth = if self.aov_depth { self.depth_4ef(u_lo + q, v, f.k) } else { 0.0 };
                        self.dvr(px, val, g, depth, view, None);
                    }
                }
            }
        });
    }
}
