//! The final 2D warp of the intermediate (sheared, composited) image into the output image.
//!
//! Consumes the intermediate [`Planes`] and the affine map `intermediate_from_image` (2×3, intermediate
//! pixel units, intermediate pixel centres at integer (u, v)); produces the output [`Planes`] with the
//! same channels, each reconstructed with a separable high-order kernel (Kernel::Cubic4ef, 6×6 taps,
//! by default — thesis §4.4.6, NUMERICS §2). Samples outside the intermediate image are 0.
//!
//! Negative lobes can push premultiplied colour outside its valid range, so afterwards A is clamped to
//! [0, 1] and R, G, B to [0, A] (to [0, 1] if there is no A). Other channels (N.X, N.Y, N.Z, Z) are
//! left as filtered. Every output pixel is computed independently in a fixed order, so the result is
//! bit-identical for any thread count.

use super::film::Planes;
use crate::resample::Kernel;
use rayon::prelude::*;

/// Largest number of taps of any kernel (S = 3).
const MAX_TAPS: usize = 6;

/// For each output pixel centre (px + 0.5, py + 0.5), the intermediate-image position
/// (u, v) = A · (px + 0.5, py + 0.5, 1) with A = `intermediate_from_image`; every channel is
/// reconstructed there with the separable `kernel`; samples outside the source are 0.
///
/// Panics if `src` is malformed (channel length ≠ w·h) or `out_w·out_h` overflows; both are caller
/// bugs (the plan validates sizes). A non-finite map gives a zero image.
pub fn warp(
    src: &Planes,
    intermediate_from_image: [[f64; 3]; 2],
    out_w: usize,
    out_h: usize,
    kernel: Kernel,
) -> Planes {
    let nch = src.ch.len();
    let n_src = src.w.checked_mul(src.h).expect("warp: source size overflows");
    assert_eq!(src.names.len(), nch, "warp: channel names and buffers differ");
    assert!(src.ch.iter().all(|c| c.len() == n_src), "warp: a source channel is not w·h long");
    let n_out = out_w.checked_mul(out_h).expect("warp: output size overflows");

    let idx = |n: &str| src.names.iter().position(|s| s == n);
    let alpha = idx("A");
    let colours: Vec<usize> = ["R", "G", "B"].iter().filter_map(|n| idx(n)).collect();

    let mut ch = vec![vec![0f32; n_out]; nch];
    // One entry per output row holding that row of every channel, so rayon can hand out rows.
    let mut rows: Vec<Vec<&mut [f32]>> = (0..out_h).map(|_| Vec::with_capacity(nch)).collect();
    if out_w > 0 {
        for plane in ch.iter_mut() {
            for (r, line) in rows.iter_mut().zip(plane.chunks_mut(out_w)) {
                r.push(line);
            }
        }
    }
    let m = intermediate_from_image;
    let s = kernel.support();
    let taps = 2 * s;
    let (sw, sh) = (src.w as i64, src.h as i64);
    if out_w > 0 && n_src > 0 {
        rows.into_par_iter().enumerate().for_each(|(py, mut row)| {
            let mut wu = [0f32; MAX_TAPS];
            let mut wv = [0f32; MAX_TAPS];
            let mut acc = vec![0f32; nch];
            let yc = py as f64 + 0.5;
            for px in 0..out_w {
                let xc = px as f64 + 0.5;
                let u = m[0][0] * xc + m[0][1] * yc + m[0][2];
                let v = m[1][0] * xc + m[1][1] * yc + m[1][2];
                // Entirely outside (or non-finite): every tap is 0 or out of the image.
                if !(u > -(s as f64) && u < (src.w - 1 + s) as f64 && v > -(s as f64) && v < (src.h - 1 + s) as f64) {
                    continue;
                }
                let fu = kernel.weights(u, &mut wu, None);
                let fv = kernel.weights(v, &mut wv, None);
                // Tap ranges clipped to the image (u, v are bounded here, so no overflow).
                let i0 = (-fu).clamp(0, taps as i64) as usize;
                let i1 = (sw - fu).clamp(0, taps as i64) as usize;
                let j0 = (-fv).clamp(0, taps as i64) as usize;
                let j1 = (sh - fv).clamp(0, taps as i64) as usize;
                acc.fill(0.0);
                for j in j0..j1 {
                    let base = (fv + j as i64) as usize * src.w + (fu + i0 as i64) as usize;
                    let wj = wv[j];
                    for (c, a) in acc.iter_mut().enumerate() {
                        let line = &src.ch[c][base..base + (i1 - i0)];
                        let mut h = 0f32;
                        for (x, w) in line.iter().zip(&wu[i0..i1]) {
                            h += x * w;
                        }
                        *a += wj * h;
                    }
                }
                // Negative lobes: keep premultiplied colour valid.
                let amax = match alpha {
                    Some(ai) => {
                        acc[ai] = acc[ai].clamp(0.0, 1.0);
                        acc[ai]
                    }
                    None => 1.0,
                };
                for &ci in &colours {
                    acc[ci] = acc[ci].clamp(0.0, amax);
                }
                for (line, &a) in row.iter_mut().zip(&acc) {
                    line[px] = a;
                }
            }
        });
    }
    Planes { w: out_w, h: out_h, names: src.names.clone(), ch }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const IDENTITY: [[f64; 3]; 2] = [[1.0, 0.0, -0.5], [0.0, 1.0, -0.5]];
    const INTERPOLATING: [Kernel; 3] = [Kernel::Linear, Kernel::CatmullRom, Kernel::Cubic4ef];

    /// Random valid premultiplied RGBA plus unclamped N.X and Z.
    fn random_image(w: usize, h: usize, seed: u64) -> Planes {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut p = Planes::new(w, h, &["R", "G", "B", "A", "N.X", "Z"]).unwrap();
        for i in 0..w * h {
            let a: f32 = rng.gen();
            p.ch[3][i] = a;
            for c in 0..3 {
                p.ch[c][i] = a * rng.gen::<f32>();
            }
            p.ch[4][i] = rng.gen_range(-1.0..1.0);
            p.ch[5][i] = rng.gen_range(-100.0..100.0);
        }
        p
    }

    /// A single unclamped channel "Z" holding f(u, v) at the pixel centres.
    fn function_image(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Planes {
        let mut p = Planes::new(w, h, &["Z"]).unwrap();
        for y in 0..h {
            for x in 0..w {
                p.ch[0][y * w + x] = f(x as f64, y as f64) as f32;
            }
        }
        p
    }

    /// Direct 2D sum over every source sample, in f64: the reference.
    fn reference(src: &Planes, c: usize, u: f64, v: f64, k: Kernel) -> f64 {
        let mut s = 0.0;
        for y in 0..src.h {
            let ky = k.eval(v - y as f64);
            if ky == 0.0 {
                continue;
            }
            for x in 0..src.w {
                s += src.ch[c][y * src.w + x] as f64 * k.eval(u - x as f64) * ky;
            }
        }
        s
    }

    fn map_pos(m: &[[f64; 3]; 2], px: usize, py: usize) -> (f64, f64) {
        let (x, y) = (px as f64 + 0.5, py as f64 + 0.5);
        (m[0][0] * x + m[0][1] * y + m[0][2], m[1][0] * x + m[1][1] * y + m[1][2])
    }

    fn rot_scale(angle: f64, scale: f64, tu: f64, tv: f64) -> [[f64; 3]; 2] {
        let (s, c) = angle.sin_cos();
        [[scale * c, -scale * s, tu], [scale * s, scale * c, tv]]
    }

    #[test]
    fn identity_reproduces_source_exactly() {
        for (w, h) in [(1, 1), (2, 3), (7, 5), (16, 9)] {
            let src = random_image(w, h, (w * 31 + h) as u64);
            for k in INTERPOLATING {
                let out = warp(&src, IDENTITY, w, h, k);
                assert_eq!(out, src, "{k} {w}×{h}");
            }
        }
    }

    #[test]
    fn integer_translations() {
        let (w, h) = (9, 7);
        let src = random_image(w, h, 5);
        for k in INTERPOLATING {
            for (tx, ty) in [(1i64, 0i64), (0, -2), (3, 4), (-5, 1), (20, 0)] {
                let m = [[1.0, 0.0, -0.5 + tx as f64], [0.0, 1.0, -0.5 + ty as f64]];
                let (ow, oh) = (w + 2, h + 1);
                let out = warp(&src, m, ow, oh, k);
                for py in 0..oh {
                    for px in 0..ow {
                        let (sx, sy) = (px as i64 + tx, py as i64 + ty);
                        for c in 0..src.ch.len() {
                            let want = if (0..w as i64).contains(&sx) && (0..h as i64).contains(&sy) {
                                src.ch[c][sy as usize * w + sx as usize]
                            } else {
                                0.0
                            };
                            assert_eq!(out.ch[c][py * ow + px], want, "{k} t=({tx},{ty}) px=({px},{py}) c={c}");
                        }
                    }
                }
            }
        }
    }

    /// Checks interior output pixels (all taps inside the source) against `f` at the mapped position.
    fn check_polynomial(k: Kernel, f: &dyn Fn(f64, f64) -> f64, tol: f64) {
        let (w, h) = (24, 20);
        let src = function_image(w, h, f);
        let m = rot_scale(0.43, 0.8, 3.3, -2.1);
        let (ow, oh) = (26, 26);
        let out = warp(&src, m, ow, oh, k);
        let s = k.support() as f64;
        let mut checked = 0;
        for py in 0..oh {
            for px in 0..ow {
                let (u, v) = map_pos(&m, px, py);
                if u < s - 1.0 || v < s - 1.0 || u > w as f64 - s || v > h as f64 - s {
                    continue;
                }
                let got = out.ch[0][py * ow + px] as f64;
                let want = f(u, v);
                assert!((got - want).abs() <= tol, "{k} at ({u:.3},{v:.3}): {got} vs {want}");
                checked += 1;
            }
        }
        assert!(checked > 100, "only {checked} interior pixels");
    }

    #[test]
    fn linear_ramp_exact_for_every_kernel() {
        let f = |u: f64, v: f64| 3.0 + 2.5 * u - 1.75 * v;
        for k in Kernel::ALL {
            check_polynomial(k, &f, 1e-4);
        }
    }

    #[test]
    fn quadratic_exact_for_catmull_rom_and_4ef() {
        let f = |u: f64, v: f64| 0.1 * u * u - 0.05 * u * v + 0.08 * v * v - 0.3 * u + 2.0;
        for k in [Kernel::CatmullRom, Kernel::Cubic4ef] {
            check_polynomial(k, &f, 1e-4);
        }
        // ... and not for linear (so the check above can fail).
        let (w, h) = (24, 20);
        let src = function_image(w, h, f);
        let m = rot_scale(0.43, 0.8, 3.3, -2.1);
        let out = warp(&src, m, 26, 26, Kernel::Linear);
        let worst = (0..26 * 26)
            .filter_map(|p| {
                let (u, v) = map_pos(&m, p % 26, p / 26);
                (u > 1.0 && v > 1.0 && u < 22.0 && v < 18.0).then(|| (out.ch[0][p] as f64 - f(u, v)).abs())
            })
            .fold(0.0, f64::max);
        assert!(worst > 1e-3, "linear reproduced a quadratic? {worst}");
        // A cubic is exact for 4EF only.
        let cubic = |u: f64, v: f64| 1e-3 * u * u * u - 2e-3 * v * v * v + 1e-3 * u * u * v;
        check_polynomial(Kernel::Cubic4ef, &cubic, 1e-4);
    }

    #[test]
    fn matches_direct_sum_including_borders() {
        let (w, h) = (11, 8);
        let src = random_image(w, h, 77);
        let m = [[0.37, 0.21, -2.0], [-0.18, 0.45, -1.3]];
        let (ow, oh) = (40, 30);
        for k in Kernel::ALL {
            let out = warp(&src, m, ow, oh, k);
            for py in 0..oh {
                for px in 0..ow {
                    let (u, v) = map_pos(&m, px, py);
                    let mut want: Vec<f64> = (0..src.ch.len()).map(|c| reference(&src, c, u, v, k)).collect();
                    want[3] = want[3].clamp(0.0, 1.0);
                    for c in 0..3 {
                        want[c] = want[c].clamp(0.0, want[3]);
                    }
                    for c in 0..src.ch.len() {
                        let got = out.ch[c][py * ow + px] as f64;
                        let scale = if c == 5 { 100.0 } else { 1.0 };
                        assert!((got - want[c]).abs() <= 2e-6 * scale, "{k} ({px},{py}) c={c}: {got} vs {}", want[c]);
                    }
                }
            }
        }
    }

    #[test]
    fn clamps_colour_but_not_normals_or_depth() {
        // A hard edge in every channel rings under 4EF's negative lobes.
        let (w, h) = (12, 4);
        let mut src = Planes::new(w, h, &["R", "G", "B", "A", "N.X", "Z"]).unwrap();
        for y in 0..h {
            for x in 0..w {
                let on = if x >= 6 { 1.0 } else { 0.0 };
                for c in 0..6 {
                    src.ch[c][y * w + x] = on;
                }
            }
        }
        let m = [[0.25, 0.0, 0.0], [0.0, 1.0, -0.5]];
        let out = warp(&src, m, 4 * w, h, Kernel::Cubic4ef);
        let (mut nmin, mut nmax) = (0f32, 0f32);
        for p in 0..out.w * out.h {
            let a = out.ch[3][p];
            assert!((0.0..=1.0).contains(&a));
            for c in 0..3 {
                assert!(out.ch[c][p] >= 0.0 && out.ch[c][p] <= a, "colour ≤ A");
            }
            nmin = nmin.min(out.ch[4][p]);
            nmax = nmax.max(out.ch[4][p]);
            assert_eq!(out.ch[4][p], out.ch[5][p]);
        }
        assert!(nmin < -1e-3 && nmax > 1.0 + 1e-3, "N.X keeps its ringing: [{nmin}, {nmax}]");
        // Without an A channel, colours are clamped to [0, 1].
        let mut rgb = Planes::new(w, 1, &["R"]).unwrap();
        for x in 6..w {
            rgb.ch[0][x] = 1.0;
        }
        let o = warp(&rgb, [[0.25, 0.0, 0.0], [0.0, 1.0, -0.5]], 4 * w, 1, Kernel::Cubic4ef);
        assert!(o.ch[0].iter().all(|&v| (0.0..=1.0).contains(&v)));
    }

    #[test]
    fn outside_and_degenerate_maps_give_zeros() {
        let src = random_image(5, 5, 1);
        let far = [[1.0, 0.0, 1e6], [0.0, 1.0, 0.0]];
        let out = warp(&src, far, 4, 4, Kernel::Cubic4ef);
        assert!(out.ch.iter().all(|c| c.iter().all(|&v| v == 0.0)));
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(warp(&src, nan, 3, 3, Kernel::Linear).ch.iter().all(|c| c.iter().all(|&v| v == 0.0)));
        let huge = [[1e300, 0.0, 0.0], [0.0, -1e300, 0.0]];
        let _ = warp(&src, huge, 3, 3, Kernel::CatmullRom);
        let empty = warp(&src, IDENTITY, 0, 7, Kernel::Linear);
        assert_eq!((empty.w, empty.h, empty.ch[0].len()), (0, 7, 0));
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let src = random_image(33, 21, 9);
        let m = rot_scale(1.1, 0.6, 10.0, -4.0);
        let one = crate::util::thread_pool(1).unwrap().install(|| warp(&src, m, 47, 39, Kernel::Cubic4ef));
        let two = crate::util::thread_pool(2).unwrap().install(|| warp(&src, m, 47, 39, Kernel::Cubic4ef));
        let three = crate::util::thread_pool(3).unwrap().install(|| warp(&src, m, 47, 39, Kernel::Cubic4ef));
        let bits = |p: &Planes| p.ch.iter().flatten().map(|v| v.to_bits()).collect::<Vec<u32>>();
        assert_eq!(bits(&one), bits(&two));
        assert_eq!(bits(&one), bits(&three));
        assert!(one.ch[3].iter().any(|&a| a > 0.0), "non-trivial output");
    }
}
