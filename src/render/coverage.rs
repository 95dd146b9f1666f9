//! Which intermediate pixels still need samples. Consumes the plan's warp map (image → intermediate),
//! the output size and the warp kernel's support; produces a per-pixel "finished" mask of the
//! intermediate image that the slice stage narrows each slice's rows and columns with, and that the
//! compositor updates when a pixel becomes opaque (or, with `--iso`, is hit).
//!
//! A pixel is finished from the start when no output pixel's warp filter reads it: the warp reads
//! intermediate pixel (i, j) for an output centre mapped to (u, v) iff u ∈ [i − S, i + S) and
//! v ∈ [j − S, j + S) (S = kernel support, taps floor(u) − S + 1 ..= floor(u) + S). The output centres
//! span a parallelogram P in the intermediate image, so row j needs the columns within S of the
//! u-extent of P ∩ {|v − j| ≤ S} (widened by one pixel against rounding). Skipping those pixels never
//! changes the output; finishing pixels only at opacity ≥ `OPAQUE` is the early termination that
//! NUMERICS §8 bounds.

use std::ops::Range;

pub struct Coverage {
    w: usize,
    h: usize,
    /// 1 = finished (never read by the warp, or opaque); `[v][u]`.
    pub done: Vec<u8>,
    /// Per row: every unfinished pixel lies in lo..hi (lo ≥ hi: the row is finished).
    lo: Vec<usize>,
    hi: Vec<usize>,
    open_rows: usize,
}

/// u-extent of the convex polygon `poly` clipped to v ∈ [v0, v1], or None if empty.
fn band_extent(poly: &[[f64; 2]], v0: f64, v1: f64) -> Option<[f64; 2]> {
    let clip = |pts: &[[f64; 2]], inside: &dyn Fn(f64) -> bool, vb: f64| -> Vec<[f64; 2]> {
        let mut out = Vec::with_capacity(pts.len() + 2);
        for (i, &a) in pts.iter().enumerate() {
            let b = pts[(i + 1) % pts.len()];
            let (ia, ib) = (inside(a[1]), inside(b[1]));
            if ia {
                out.push(a);
            }
            if ia != ib {
                let t = (vb - a[1]) / (b[1] - a[1]);
                out.push([a[0] + t * (b[0] - a[0]), vb]);
            }
        }
        out
    };
    let p = clip(poly, &|v| v >= v0, v0);
    let p = clip(&p, &|v| v <= v1, v1);
    if p.is_empty() {
        return None;
    }
    let lo = p.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min);
    let hi = p.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max);
    Some([lo, hi])
}

impl Coverage {
    /// `a` = intermediate_from_image (intermediate pixel units), output `out_w × out_h`, warp support `s`.
    pub fn new(w: usize, h: usize, a: [[f64; 3]; 2], out_w: usize, out_h: usize, s: usize) -> Coverage {
        let mut done = vec![1u8; w * h];
        let mut lo = vec![0usize; h];
        let mut hi = vec![0usize; h];
        let finite = a.iter().flatten().all(|v| v.is_finite());
        if out_w > 0 && out_h > 0 && finite {
            let poly = crate::plan::image::image_corners(a, out_w, out_h);
            let s = s as f64;
            for j in 0..h {
                if let Some([u0, u1]) = band_extent(&poly, j as f64 - s - 1.0, j as f64 + s + 1.0) {
                    let c0 = (u0 - s - 1.0).floor().max(0.0);
                    let c1 = (u1 + s + 1.0).ceil().min(w as f64 - 1.0);
                    if c1 >= c0 {
                        let (c0, c1) = (c0 as usize, c1 as usize + 1);
                        done[j * w + c0..j * w + c1].fill(0);
                        lo[j] = c0;
                        hi[j] = c1;
                    }
                }
            }
        }
        let open_rows = (0..h).filter(|&j| lo[j] < hi[j]).count();
        Coverage { w, h, done, lo, hi, open_rows }
    }

    /// Every pixel of a `w × h` image unfinished (the exact image: each pixel is an output pixel).
    pub fn all(w: usize, h: usize) -> Coverage {
        Coverage { w, h, done: vec![0u8; w * h], lo: vec![0; h], hi: vec![w; h], open_rows: if w > 0 { h } else { 0 } }
    }

    /// Nothing left to sample.
    pub fn finished(&self) -> bool {
        self.open_rows == 0
    }

    /// The unfinished pixels of row v within columns u0..u1: first..last+1, or None.
    pub fn window(&self, v: usize, u0: usize, u1: usize) -> Option<Range<usize>> {
        let a = u0.max(self.lo[v]);
        let b = u1.min(self.hi[v]);
        if a >= b {
            return None;
        }
        let row = &self.done[v * self.w + a..v * self.w + b];
        let first = row.iter().position(|&d| d == 0)?;
        let last = row.iter().rposition(|&d| d == 0).unwrap_or(first);
        Some(a + first..a + last + 1)
    }
    /// Marks every row (of `h` rows) outside `rows` finished: a rank of a distributed frame
    /// composites its rows only (`render::dist`).
    pub fn keep_rows(&mut self, h: usize, rows: Range<usize>) {
        let (a, b) = (rows.start.min(h), rows.end.min(h));
        self.rows_mut(0..a).fill(1);
        self.shrink(0..a);
        self.rows_mut(b..h).fill(1);
        self.shrink(b..h);
    }

    /// Mutable rows of the mask, for the compositor.
    pub fn rows_mut(&mut self, rows: Range<usize>) -> &mut [u8] {
        &mut self.done[rows.start * self.w..rows.end * self.w]
    }

    /// Re-tightens lo..hi of rows after the compositor finished pixels in them (amortised O(w·h)
    /// over a render: the bounds only move inwards).
    pub fn shrink(&mut self, rows: Range<usize>) {
        for v in rows.start..rows.end.min(self.h) {
            let (mut a, mut b) = (self.lo[v], self.hi[v]);
            if a >= b {
                continue;
            }
            let row = &self.done[v * self.w..(v + 1) * self.w];
            while a < b && row[a] != 0 {
                a += 1;
            }
            while b > a && row[b - 1] != 0 {
                b -= 1;
            }
            self.lo[v] = a;
            self.hi[v] = b;
            if a >= b {
                self.open_rows -= 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pixel some output pixel's filter reads (enumerated like the warp) is unfinished.
    #[test]
    fn keeps_every_pixel_the_warp_reads() {
        let maps = [
            [[1.0, 0.0, -0.5], [0.0, 1.0, -0.5]],
            [[0.7, -0.7, 30.0], [0.7, 0.7, -4.0]],
            [[2.5, 0.3, 10.2], [-0.4, 1.9, 20.7]],
            [[0.1, 0.0, 3.0], [0.0, 0.1, 3.0]],
        ];
        for a in maps {
            for (ow, oh) in [(1, 1), (1, 17), (23, 9), (40, 40)] {
                for s in [1usize, 2, 3] {
                    let (w, h) = (60, 50);
                    let c = Coverage::new(w, h, a, ow, oh, s);
                    let mut need = vec![false; w * h];
                    for py in 0..oh {
                        for px in 0..ow {
                            let (x, y) = (px as f64 + 0.5, py as f64 + 0.5);
                            let u = a[0][0] * x + a[0][1] * y + a[0][2];
                            let v = a[1][0] * x + a[1][1] * y + a[1][2];
                            let (fu, fv) = (u.floor() as i64 - s as i64 + 1, v.floor() as i64 - s as i64 + 1);
                            for j in fv..fv + 2 * s as i64 {
                                for i in fu..fu + 2 * s as i64 {
                                    if i >= 0 && j >= 0 && (i as usize) < w && (j as usize) < h {
                                        need[j as usize * w + i as usize] = true;
                                    }
                                }
                            }
                        }
                    }
                    let mut n_need = 0;
                    for p in 0..w * h {
                        if need[p] {
                            n_need += 1;
                            assert_eq!(c.done[p], 0, "map {a:?} out {ow}x{oh} s {s}: pixel {p} needed");
                        }
                    }
                    // and the mask is not trivially everything: at most a thin margin more
                    let kept = c.done.iter().filter(|&&d| d == 0).count();
                    assert!(kept >= n_need);
                    if a[0][0] == 0.1 {
                        assert!(kept < w * h / 2, "a minified view keeps {kept} of {}", w * h);
                    }
                }
            }
        }
    }

    #[test]
    fn window_and_shrink() {
        let mut c = Coverage::new(10, 3, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], 100, 100, 2);
        assert_eq!(c.window(1, 0, 10), Some(0..10));
        c.done[10 + 2] = 1;
        c.done[10] = 1;
        c.done[11] = 1;
        assert_eq!(c.window(1, 0, 10), Some(3..10));
        assert_eq!(c.window(1, 0, 3), None);
        for u in 3..10 {
            c.done[10 + u] = 1;
        }
        assert!(!c.finished());
        c.shrink(0..3);
        assert_eq!(c.window(1, 0, 10), None);
        c.done.fill(1);
        c.shrink(0..3);
        assert!(c.finished());
    }
}
