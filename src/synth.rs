//! Synthetic volumes and their exact functions. Consumes a kind, sizes and a seed; produces voxel
//! values (and exact gradients) at any fractional index. `fv-synth` samples these at integer indices
//! to write test volumes, and the renderer's `--analytic` path evaluates the same functions along
//! its rays, so both sides share one definition.
//!
//! - [`marschner_lobb`] / [`marschner_lobb_gradient`]: ρ_ml of NUMERICS.md §1 (f_M = 6, α = 0.25).
//! - [`MarschnerLobb`] (41³) and [`MarschnerLobbExt`] (41×41×80, the same function on z ∈ [−2.95, 1]).
//! - [`Bandlimited`]: a few random periodic sinusoids, exactly band-limited for the stored sizes.
//! - [`Phantom`]: a CT-like head (nested ellipsoids, thin rods and plates, hashed noise), integer
//!   valued in a u16 HU-like range, generated plane by plane independently.

use crate::volume::Dtype;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Marschner–Lobb frequency f_M.
pub const ML_FM: f64 = 6.0;
/// Marschner–Lobb modulation α.
pub const ML_ALPHA: f64 = 0.25;

/// Normalised sinc, sin(πt)/(πt), with sinc(0) = 1.
pub fn sinc(t: f64) -> f64 {
    if t == 0.0 {
        1.0
    } else {
        let a = PI * t;
        a.sin() / a
    }
}

/// ρ_ml(x, y, z) = (1 − sin(πz/2) + α(1 + ρ_r(√(x²+y²)))) / (2(1+α)), ρ_r(r) = cos(2π f_M cos(πr/2)).
pub fn marschner_lobb(p: [f64; 3]) -> f64 {
    let [x, y, z] = p;
    let r = (x * x + y * y).sqrt();
    let rho_r = (2.0 * PI * ML_FM * (PI * r / 2.0).cos()).cos();
    (1.0 - (PI * z / 2.0).sin() + ML_ALPHA * (1.0 + rho_r)) / (2.0 * (1.0 + ML_ALPHA))
}

/// Exact world-space gradient of [`marschner_lobb`]. ∂/∂x = x·C(r), ∂/∂y = y·C(r) with
/// C(r) = α/(2(1+α)) π² f_M sin(2π f_M cos(πr/2)) · sin(πr/2)/r, and sin(πr/2)/r written as
/// (π/2)·sinc(r/2) so that r = 0 is finite; ∂/∂z = −π cos(πz/2) / (4(1+α)).
pub fn marschner_lobb_gradient(p: [f64; 3]) -> [f64; 3] {
    let [x, y, z] = p;
    let r = (x * x + y * y).sqrt();
    let c = ML_ALPHA / (2.0 * (1.0 + ML_ALPHA))
        * PI
        * PI
        * ML_FM
        * (2.0 * PI * ML_FM * (PI * r / 2.0).cos()).sin()
        * (PI / 2.0)
        * sinc(r / 2.0);
    [x * c, y * c, -PI * (PI * z / 2.0).cos() / (4.0 * (1.0 + ML_ALPHA))]
}

/// A scalar field sampled on a voxel grid. `idx` is the fractional voxel index (voxel centres at
/// integers, x fastest); `gradient` is ∂/∂(index) per axis, i.e. the world gradient × spacing.
pub trait Field: Sync {
    fn dims(&self) -> [usize; 3];
    fn spacing(&self) -> [f64; 3];
    fn value(&self, idx: [f64; 3]) -> f64;
    fn gradient(&self, idx: [f64; 3]) -> [f64; 3];
    /// World position of voxel (0, 0, 0) (written as the NRRD `space origin`).
    fn origin(&self) -> [f64; 3] {
        [0.0; 3]
    }
}

/// Samples `field` at the integer voxels of plane `z` into `out` (length dims[0]·dims[1]), as f32.
pub fn sample_plane(field: &dyn Field, z: usize, out: &mut [f32]) {
    let [nx, ny, _] = field.dims();
    assert_eq!(out.len(), nx * ny, "sample_plane: buffer does not hold one plane");
    if nx == 0 {
        return;
    }
    out.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        for (i, o) in row.iter_mut().enumerate() {
            *o = field.value([i as f64, j as f64, z as f64]) as f32;
        }
    });
}

/// ρ_ml on 41³: voxel (i,j,k) ↔ (x,y,z) = (−1 + i/20, −1 + j/20, −1 + k/20), spacing 0.05.
#[derive(Clone, Copy, Debug, Default)]
pub struct MarschnerLobb;

impl MarschnerLobb {
    pub const DIMS: [usize; 3] = [41, 41, 41];
    /// World position of fractional index `idx`. Written as (i − 20)/20 so grid points are exact
    /// quotients.
    pub fn world(idx: [f64; 3]) -> [f64; 3] {
        [(idx[0] - 20.0) / 20.0, (idx[1] - 20.0) / 20.0, (idx[2] - 20.0) / 20.0]
    }
}

impl Field for MarschnerLobb {
    fn dims(&self) -> [usize; 3] {
        Self::DIMS
    }
    fn spacing(&self) -> [f64; 3] {
        [0.05; 3]
    }
    fn value(&self, idx: [f64; 3]) -> f64 {
        marschner_lobb(Self::world(idx))
    }
    fn gradient(&self, idx: [f64; 3]) -> [f64; 3] {
        let g = marschner_lobb_gradient(Self::world(idx));
        [g[0] * 0.05, g[1] * 0.05, g[2] * 0.05]
    }
    fn origin(&self) -> [f64; 3] {
        [-1.0; 3]
    }
}

/// ρ_mlext on 41×41×80: voxel k ↔ z = −2.95 + k/20 (k = 39 ↔ z = −1, k = 79 ↔ z = +1). Because
/// ρ_ml(x, y, −2−z) = ρ_ml(x, y, z), this is the mirrored extension of NUMERICS.md §1 and ρ_ml itself.
#[derive(Clone, Copy, Debug, Default)]
pub struct MarschnerLobbExt;

impl MarschnerLobbExt {
    pub const DIMS: [usize; 3] = [41, 41, 80];
    pub fn world(idx: [f64; 3]) -> [f64; 3] {
        [(idx[0] - 20.0) / 20.0, (idx[1] - 20.0) / 20.0, (idx[2] - 59.0) / 20.0]
    }
}

impl Field for MarschnerLobbExt {
    fn dims(&self) -> [usize; 3] {
        Self::DIMS
    }
    fn spacing(&self) -> [f64; 3] {
        [0.05; 3]
    }
    fn value(&self, idx: [f64; 3]) -> f64 {
        marschner_lobb(Self::world(idx))
    }
    fn gradient(&self, idx: [f64; 3]) -> [f64; 3] {
        let g = marschner_lobb_gradient(Self::world(idx));
        [g[0] * 0.05, g[1] * 0.05, g[2] * 0.05]
    }
    fn origin(&self) -> [f64; 3] {
        [-1.0, -1.0, -2.95]
    }
}

/// One sinusoid a·cos(2π Σ k_a idx_a / N_a + φ).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sinusoid {
    pub amplitude: f64,
    /// Integer frequency per axis, |k_a| < N_a/2 strictly.
    pub k: [i64; 3],
    pub phase: f64,
}

/// 0.5 + Σ a_t cos(2π k_t·idx/N + φ_t): periodic with period N_a on each axis and exactly
/// band-limited (no Nyquist term, so even sizes are exact too), values in [0.05, 0.95].
#[derive(Clone, Debug)]
pub struct Bandlimited {
    dims: [usize; 3],
    terms: Vec<Sinusoid>,
    /// 2π k_a / N_a per term.
    omega: Vec<[f64; 3]>,
}

impl Bandlimited {
    /// Offset of the sum.
    pub const MEAN: f64 = 0.5;
    /// Σ |a_t|: the values stay in MEAN ± this.
    pub const AMPLITUDE: f64 = 0.45;

    /// Deterministic from `seed` (ChaCha8). Sizes of 1 or 2 allow only k = 0 on that axis.
    pub fn new(dims: [usize; 3], seed: u64) -> Bandlimited {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n_terms = rng.gen_range(6..=12);
        let kmax: Vec<i64> = dims.iter().map(|&n| (n.saturating_sub(1) / 2) as i64).collect();
        let mut terms = Vec::with_capacity(n_terms);
        for _ in 0..n_terms {
            let k = [0, 1, 2].map(|a| rng.gen_range(-kmax[a]..=kmax[a]));
            terms.push(Sinusoid { amplitude: rng.gen_range(0.3..1.0), k, phase: rng.gen_range(0.0..2.0 * PI) });
        }
        let sum: f64 = terms.iter().map(|t| t.amplitude).sum();
        for t in &mut terms {
            t.amplitude *= Self::AMPLITUDE / sum;
        }
        Self::from_terms(dims, terms)
    }

    /// A field from explicit terms (every |k_a| must be < N_a/2 for the band-limit to hold).
    pub fn from_terms(dims: [usize; 3], terms: Vec<Sinusoid>) -> Bandlimited {
        let omega = terms
            .iter()
            .map(|t| [0, 1, 2].map(|a| if dims[a] == 0 { 0.0 } else { 2.0 * PI * t.k[a] as f64 / dims[a] as f64 }))
            .collect();
        Bandlimited { dims, terms, omega }
    }

    pub fn terms(&self) -> &[Sinusoid] {
        &self.terms
    }
}

impl Field for Bandlimited {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn spacing(&self) -> [f64; 3] {
        [1.0; 3]
    }
    fn value(&self, idx: [f64; 3]) -> f64 {
        let mut v = Self::MEAN;
        for (t, w) in self.terms.iter().zip(&self.omega) {
            v += t.amplitude * (w[0] * idx[0] + w[1] * idx[1] + w[2] * idx[2] + t.phase).cos();
        }
        v
    }
    fn gradient(&self, idx: [f64; 3]) -> [f64; 3] {
        let mut g = [0.0; 3];
        for (t, w) in self.terms.iter().zip(&self.omega) {
            let s = -t.amplitude * (w[0] * idx[0] + w[1] * idx[1] + w[2] * idx[2] + t.phase).sin();
            for a in 0..3 {
                g[a] += s * w[a];
            }
        }
        g
    }
}

/// An ellipsoid (rotated by `phi` about z) in normalised coordinates [−1, 1]³, optionally clipped
/// to `lo ≤ p[axis] ≤ hi`, adding `value` inside. Rods and plates are ellipsoids with one very long
/// axis, clipped.
#[derive(Clone, Copy, Debug)]
struct Blob {
    c: [f64; 3],
    semi: [f64; 3],
    phi: f64,
    clip: Option<(usize, f64, f64)>,
    value: f64,
}

/// "Infinite" semi-axis of rods and plates (the clip bounds them).
const LONG: f64 = 1.0e3;

impl Blob {
    fn ellipsoid(c: [f64; 3], semi: [f64; 3], phi_deg: f64, value: f64) -> Blob {
        Blob { c, semi, phi: phi_deg.to_radians(), clip: None, value }
    }

    /// Partial-volume coverage of the voxel centred at `p` (normalised units; `h` = voxel size per
    /// axis in the same units), from the signed distance estimate (q − 1)/|∇q| in voxels: a smooth
    /// edge about two voxels wide, like a scanner's point spread.
    fn coverage(&self, p: [f64; 3], h: [f64; 3]) -> f64 {
        let mut cov = 1.0;
        if let Some((a, lo, hi)) = self.clip {
            cov *= edge((p[a] - lo) / h[a]) * edge((hi - p[a]) / h[a]);
            if cov == 0.0 {
                return 0.0;
            }
        }
        let (s, c) = self.phi.sin_cos();
        let d = [p[0] - self.c[0], p[1] - self.c[1], p[2] - self.c[2]];
        let r = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        let q: f64 = (0..3).map(|a| (r[a] / self.semi[a]).powi(2)).sum();
        // ∂q/∂r_a = 2 r_a / s_a²; back to p by the rotation's transpose; to voxels by h.
        let g =
            [2.0 * r[0] / self.semi[0].powi(2), 2.0 * r[1] / self.semi[1].powi(2), 2.0 * r[2] / self.semi[2].powi(2)];
        let gp = [c * g[0] - s * g[1], s * g[0] + c * g[1], g[2]];
        let gv = ((gp[0] * h[0]).powi(2) + (gp[1] * h[1]).powi(2) + (gp[2] * h[2]).powi(2)).sqrt();
        let dist = if gv > 0.0 { (q - 1.0) / gv } else { f64::NEG_INFINITY };
        cov * edge(-dist)
    }

    /// The x-interval (in normalised units) of the row (·, y, z) inside the blob, before clipping
    /// by index. The blob is convex, so it is one interval.
    fn row_interval(&self, y: f64, z: f64, grow: f64) -> Option<(f64, f64)> {
        let semi = self.semi.map(|a| a + grow);
        let (s, c) = self.phi.sin_cos();
        let (py, pz) = (y - self.c[1], z - self.c[2]);
        let (i1, i2) = (1.0 / (semi[0] * semi[0]), 1.0 / (semi[1] * semi[1]));
        // q1 = c t + s py, q2 = −s t + c py, t = x − cx.
        let a = c * c * i1 + s * s * i2;
        let b = 2.0 * py * s * c * (i1 - i2);
        let cc = py * py * (s * s * i1 + c * c * i2) + (pz / semi[2]).powi(2) - 1.0;
        let disc = b * b - 4.0 * a * cc;
        if disc < 0.0 {
            return None;
        }
        let r = disc.sqrt();
        let (mut lo, mut hi) = (self.c[0] + (-b - r) / (2.0 * a), self.c[0] + (-b + r) / (2.0 * a));
        if let Some((axis, l, h)) = self.clip {
            match axis {
                0 => {
                    lo = lo.max(l - grow);
                    hi = hi.min(h + grow);
                }
                1 if y < l - grow || y > h + grow => return None,
                2 if z < l - grow || z > h + grow => return None,
                _ => {}
            }
        }
        (lo <= hi).then_some((lo, hi))
    }
}

/// A CT-like head phantom: a 3D Shepp–Logan-style skull shell (≈2000), brain (≈1020), ventricles
/// (≈980), small lesions, thin high-contrast rods and plates, and mild noise hashed from the voxel
/// index and seed (any plane can be generated alone). Edges are smooth partial-volume ramps about two
/// voxels wide (as a scanner's point spread blurs them), so surfaces are not voxel staircases. Values are
/// integers in [0, 65535]: air 0.
/// Voxel i on an axis of N sits at normalised u = (2i + 1)/N − 1.
#[derive(Clone, Debug)]
pub struct Phantom {
    dims: [usize; 3],
    seed: u64,
    blobs: Vec<Blob>,
}

impl Phantom {
    /// Peak-to-peak amplitude of the noise inside the head.
    pub const NOISE: f64 = 24.0;

    pub fn new(dims: [usize; 3], seed: u64) -> Phantom {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x05ee_d0fa_cade);
        let mut jit = |s: f64| rng.gen_range(-s..=s);
        // Thin structures stay at least ~1.2 voxels thick so that they exist at every size.
        let nmin = dims.iter().copied().filter(|&n| n > 0).min().unwrap_or(1) as f64;
        let thin = |r: f64| r.max(1.2 * 2.0 / nmin);
        let mut b = vec![
            // Skull: outer ellipsoid minus the inner one leaves a bone shell of ~2000.
            Blob::ellipsoid([0.0, 0.0, 0.0], [0.69, 0.92, 0.90], 0.0, 2000.0),
            Blob::ellipsoid([0.0, -0.0184, 0.0], [0.6624, 0.874, 0.88], 0.0, -980.0),
            // Ventricles.
            Blob::ellipsoid([-0.22, 0.0, -0.25], [0.41, 0.16, 0.21], 108.0, -40.0),
            Blob::ellipsoid([0.22, 0.0, -0.25], [0.31, 0.11, 0.22], 72.0, -40.0),
            // Soft-tissue features and small lesions (positions jittered by the seed).
            Blob::ellipsoid([0.0, 0.35, -0.25], [0.21, 0.25, 0.35], 0.0, 30.0),
            Blob::ellipsoid([jit(0.02), 0.1 + jit(0.02), -0.25], [0.046, 0.046, 0.046], 0.0, 40.0),
            Blob::ellipsoid([-0.08 + jit(0.01), -0.65, -0.25], [0.046, 0.023, 0.02], 0.0, 60.0),
            Blob::ellipsoid([0.06 + jit(0.01), -0.65, -0.25], [0.046, 0.023, 0.02], 90.0, 60.0),
            Blob::ellipsoid([0.06, -0.105, 0.625 + jit(0.02)], [0.056, 0.04, 0.1], 90.0, 50.0),
            Blob::ellipsoid([0.0, 0.1, 0.625 + jit(0.02)], [0.056, 0.056, 0.1], 0.0, -50.0),
        ];
        let (rx, ry) = (0.3 + jit(0.03), -0.3 + jit(0.03));
        // A vertical wire (rod along z), a horizontal one tilted in the xy plane, a thin plate
        // normal to z and one normal to x.
        b.push(Blob {
            c: [rx, ry, 0.0],
            semi: [thin(0.006), thin(0.006), LONG],
            phi: 0.0,
            clip: Some((2, -0.6, 0.6)),
            value: 1500.0,
        });
        b.push(Blob {
            c: [0.0, 0.5 + jit(0.03), 0.2],
            semi: [LONG, thin(0.004), thin(0.004)],
            phi: 20f64.to_radians(),
            clip: Some((0, -0.4, 0.4)),
            value: 800.0,
        });
        let pz = -0.55 + jit(0.02);
        b.push(Blob {
            c: [0.0, 0.1, pz],
            semi: [0.3, 0.25, LONG],
            phi: 0.0,
            clip: Some((2, pz - thin(0.005), pz + thin(0.005))),
            value: 600.0,
        });
        b.push(Blob {
            c: [0.0, 0.0, 0.1],
            semi: [LONG, 0.2, 0.3],
            phi: 0.0,
            clip: Some((0, -0.45 - thin(0.004), -0.45 + thin(0.004))),
            value: 1000.0,
        });
        Phantom { dims, seed, blobs: b }
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    pub fn spacing(&self) -> [f64; 3] {
        [1.0; 3]
    }

    fn norm(i: usize, n: usize) -> f64 {
        (2 * i + 1) as f64 / n as f64 - 1.0
    }

    /// Noise in [−NOISE/2, NOISE/2) from a hash of (i, j, k, seed): no state, any order.
    fn noise(&self, i: usize, j: usize, k: usize) -> f64 {
        let h = mix(mix(mix(self.seed ^ 0x9e37_79b9_7f4a_7c15 ^ i as u64) ^ j as u64) ^ k as u64);
        ((h >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * Self::NOISE
    }

    fn finish(&self, base: f64, i: usize, j: usize, k: usize) -> f32 {
        // Noise only inside the head, so air stays exactly 0.
        let v = if base > 0.0 { base + self.noise(i, j, k) } else { base };
        v.round().clamp(0.0, 65535.0) as f32
    }

    /// The value of voxel `idx` (direct inside tests; [`Phantom::plane`] must agree exactly).
    pub fn value(&self, idx: [usize; 3]) -> f32 {
        let p = [0, 1, 2].map(|a| Self::norm(idx[a], self.dims[a]));
        let h = self.voxel_size();
        // Same terms in the same order as `plane` (which skips the zero ones: adding 0 is exact).
        let mut base = 0.0f64;
        for b in &self.blobs {
            let c = b.coverage(p, h);
            if c > 0.0 {
                base += b.value * c;
            }
        }
        self.finish(base, idx[0], idx[1], idx[2])
    }

    /// Fills `out` (length dims[0]·dims[1]) with plane `z`, rows in parallel. Each blob adds its value
    /// over the row's index interval, found by solving the quadric and then snapped to the exact
    /// inside test at both ends so the result equals [`Phantom::value`].
    ///
    /// Panics if `out` does not hold one plane or `z` is out of range.
    pub fn plane(&self, z: usize, out: &mut [f32]) {
        let [nx, ny, nz] = self.dims;
        assert!(z < nz && out.len() == nx * ny, "Phantom::plane: bad plane {z} or buffer length {}", out.len());
        if nx == 0 {
            return;
        }
        let zn = Self::norm(z, nz);
        let h = self.voxel_size();
        // Voxels farther than EDGE_HALF_WIDTH outside get no coverage; a margin of twice that on
        // the row intervals is ample for the distance estimate.
        let grow = 2.0 * EDGE_HALF_WIDTH * h.iter().cloned().fold(0.0, f64::max);
        out.par_chunks_mut(nx).enumerate().for_each_init(
            || vec![0f64; nx],
            |acc, (j, row)| {
                acc.iter_mut().for_each(|a| *a = 0.0);
                let yn = Self::norm(j, ny);
                for b in &self.blobs {
                    let Some((lo, hi)) = b.row_interval(yn, zn, grow) else {
                        continue;
                    };
                    // u = (2i+1)/N − 1  ⇔  i = ((u + 1)N − 1)/2.
                    let to_i = |u: f64| ((u + 1.0) * nx as f64 - 1.0) / 2.0;
                    let (fl, fh) = (to_i(lo).floor() - 1.0, to_i(hi).ceil() + 1.0);
                    if fh < 0.0 || fl > (nx - 1) as f64 {
                        continue;
                    }
                    let i0 = fl.max(0.0) as usize;
                    let i1 = fh.min((nx - 1) as f64) as usize;
                    for (i, a) in acc.iter_mut().enumerate().take(i1 + 1).skip(i0) {
                        let c = b.coverage([Self::norm(i, nx), yn, zn], h);
                        if c > 0.0 {
                            *a += b.value * c;
                        }
                    }
                }
                for (i, (o, &base)) in row.iter_mut().zip(acc.iter()).enumerate() {
                    *o = self.finish(base, i, j, z);
                }
            },
        );
    }

    /// One voxel in normalised units, per axis.
    fn voxel_size(&self) -> [f64; 3] {
        self.dims.map(|n| 2.0 / n.max(1) as f64)
    }
}

/// Edge profile of the phantom at signed distance `t` voxels inside a surface: 0 below −1.5, 1
/// above 1.5, a C² smootherstep between (a scanner-like blur; exact zeros keep row intervals exact).
fn edge(t: f64) -> f64 {
    let x = ((t + EDGE_HALF_WIDTH) / (2.0 * EDGE_HALF_WIDTH)).clamp(0.0, 1.0);
    x * x * x * (x * (6.0 * x - 15.0) + 10.0)
}

/// Half-width of the phantom's edge profile, voxels.
const EDGE_HALF_WIDTH: f64 = 1.5;

/// SplitMix64 finaliser.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// How `fv-synth` stores a value `v` ∈ [0, 1] of a field in `dtype`: f32/f64 as is; u8 and u16 as
/// round(v·max); i16 as round(v·65535) − 32768; 32-bit and 8-bit signed types likewise over their
/// full range. The result is the stored number (what a reader returns).
pub fn store_unit(v: f64, dtype: Dtype) -> f64 {
    let v = v.clamp(0.0, 1.0);
    match dtype {
        Dtype::F32 => v as f32 as f64,
        Dtype::F64 => v,
        Dtype::U8 => (v * 255.0).round(),
        Dtype::I8 => (v * 255.0).round() - 128.0,
        Dtype::U16 => (v * 65535.0).round(),
        Dtype::I16 => (v * 65535.0).round() - 32768.0,
        Dtype::U32 => (v * 4294967295.0).round(),
        Dtype::I32 => (v * 4294967295.0).round() - 2147483648.0,
    }
}

/// How `fv-synth` stores a phantom value `v` (an integer in [0, 65535]) in `dtype`: u16, u32, i32,
/// f32 and f64 as is; i16 as v − 1024 (true Hounsfield units, air −1024), clamped; u8 as
/// round(v/16) and i8 as round(v/16) − 128, clamped.
pub fn store_phantom(v: f32, dtype: Dtype) -> f64 {
    let v = v as f64;
    match dtype {
        Dtype::U16 | Dtype::U32 | Dtype::I32 | Dtype::F32 | Dtype::F64 => v,
        Dtype::I16 => (v - 1024.0).clamp(-32768.0, 32767.0),
        Dtype::U8 => (v / 16.0).round().min(255.0),
        Dtype::I8 => ((v / 16.0).round() - 128.0).min(127.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn central_diff(f: &dyn Field, idx: [f64; 3], h: f64) -> [f64; 3] {
        [0, 1, 2].map(|a| {
            let (mut p, mut m) = (idx, idx);
            p[a] += h;
            m[a] -= h;
            (f.value(p) - f.value(m)) / (2.0 * h)
        })
    }

    #[test]
    fn ml_values_from_definition() {
        // Closed-form points: r = 0 ⇒ ρ_r = cos(2π·6) = 1; z = 0 ⇒ sin = 0: (1 + 0.25·2)/2.5 = 0.6.
        assert!((marschner_lobb([0.0, 0.0, 0.0]) - 0.6).abs() < 1e-15);
        // z = 1 ⇒ 1 − 1; r = 1 ⇒ ρ_r = cos(0) = 1: (0 + 0.5)/2.5 = 0.2.
        assert!((marschner_lobb([1.0, 0.0, 1.0]) - 0.2).abs() < 1e-15);
        // z = −1 ⇒ 2; r = 2/3 ⇒ cos(π/3) = 1/2, ρ_r = cos(6π) = 1: (2 + 0.5)/2.5 = 1.
        assert!((marschner_lobb([2.0 / 3.0, 0.0, -1.0]) - 1.0).abs() < 1e-14);
        // Grid range from NUMERICS.md: [5.0e-5, 1.0].
        let ml = MarschnerLobb;
        let (mut mn, mut mx) = (f64::MAX, f64::MIN);
        for k in 0..41 {
            for j in 0..41 {
                for i in 0..41 {
                    let v = ml.value([i as f64, j as f64, k as f64]);
                    mn = mn.min(v);
                    mx = mx.max(v);
                }
            }
        }
        assert!((mn - 5.0e-5).abs() < 5e-7 && (mx - 1.0).abs() < 1e-12, "{mn} {mx}");
        assert_eq!(MarschnerLobb::world([0.0, 20.0, 40.0]), [-1.0, 0.0, 1.0]);
    }

    #[test]
    fn ml_gradient_matches_differences_and_is_finite_at_axis() {
        let ml = MarschnerLobb;
        let g0 = ml.gradient([20.0, 20.0, 7.0]);
        assert!(g0.iter().all(|v| v.is_finite()));
        assert_eq!((g0[0], g0[1]), (0.0, 0.0));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let idx = [rng.gen_range(0.0..40.0), rng.gen_range(0.0..40.0), rng.gen_range(0.0..40.0)];
            let g = ml.gradient(idx);
            let d = central_diff(&ml, idx, 1e-4);
            for a in 0..3 {
                assert!((g[a] - d[a]).abs() < 1e-6, "{idx:?} axis {a}: {} vs {}", g[a], d[a]);
            }
        }
        // Near r = 0 the sinc form agrees with the plain quotient.
        let p = [1e-9, 2e-9, 0.3];
        let r = p[0] * p[0] + p[1] * p[1];
        let g = marschner_lobb_gradient(p);
        let plain = ML_ALPHA / (2.0 * (1.0 + ML_ALPHA))
            * PI
            * PI
            * ML_FM
            * (2.0 * PI * ML_FM * (PI * r.sqrt() / 2.0).cos()).sin()
            * (PI * r.sqrt() / 2.0).sin()
            / r.sqrt();
        assert!((g[0] - p[0] * plain).abs() <= 1e-12 * (p[0] * plain).abs().max(1e-30));
    }

    #[test]
    fn ml_ext_is_the_mirror_of_ml() {
        let (ml, ext) = (MarschnerLobb, MarschnerLobbExt);
        for j in [0usize, 7, 20, 40] {
            for i in [0usize, 3, 20, 33] {
                for k in 0..80usize {
                    // ext[k] = ml[39 − k] for k ≤ 38, ml[k − 39] for k ≥ 39.
                    let n = if k <= 38 { 39 - k } else { k - 39 };
                    let e = ext.value([i as f64, j as f64, k as f64]);
                    let m = ml.value([i as f64, j as f64, n as f64]);
                    assert!((e - m).abs() < 1e-15, "{i} {j} {k}");
                    if k >= 39 {
                        assert_eq!(e, m);
                    }
                }
            }
        }
        assert_eq!(MarschnerLobbExt::world([0.0, 0.0, 39.0])[2], -1.0);
        assert_eq!(MarschnerLobbExt::world([0.0, 0.0, 79.0])[2], 1.0);
        let idx = [3.3, 17.1, 12.7];
        let (g, d) = (ext.gradient(idx), central_diff(&ext, idx, 1e-4));
        for a in 0..3 {
            assert!((g[a] - d[a]).abs() < 1e-6);
        }
    }

    /// Naive DFT along one axis of samples: every bin with |k| ≥ N/2 (incl. Nyquist) must vanish.
    #[test]
    fn bandlimited_spectrum_has_no_bins_at_or_above_half() {
        for &n in &[1usize, 2, 3, 4, 5, 7, 8, 11] {
            let dims = [n, n.max(2) + 1, 3];
            let f = Bandlimited::new(dims, 42 + n as u64);
            for t in f.terms() {
                for a in 0..3 {
                    assert!(2 * t.k[a].unsigned_abs() < dims[a] as u64, "{dims:?} {t:?}");
                }
            }
            // 1D DFT along x for fixed (j, k).
            for (j, k) in [(0usize, 0usize), (1, 2)] {
                let xs: Vec<f64> = (0..n).map(|i| f.value([i as f64, j as f64, k as f64])).collect();
                let mean: f64 = xs.iter().sum::<f64>() / n as f64;
                for b in 0..n {
                    let kk = if 2 * b < n { b as i64 } else { b as i64 - n as i64 };
                    if 2 * kk.unsigned_abs() >= n as u64 {
                        let (mut re, mut im) = (0.0, 0.0);
                        for (i, &x) in xs.iter().enumerate() {
                            let ang = -2.0 * PI * (b * i) as f64 / n as f64;
                            re += (x - mean) * ang.cos();
                            im += (x - mean) * ang.sin();
                        }
                        assert!(re.hypot(im) < 1e-12 * n as f64, "n={n} bin {b}: {re} {im}");
                    }
                }
            }
            // Periodic with period N on every axis.
            let p = [0.37, 1.2, 2.9];
            for a in 0..3 {
                let mut q = p;
                q[a] += dims[a] as f64;
                assert!((f.value(p) - f.value(q)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn bandlimited_range_gradient_determinism() {
        let f = Bandlimited::new([16, 9, 12], 7);
        assert!((6..=12).contains(&f.terms().len()));
        let s: f64 = f.terms().iter().map(|t| t.amplitude).sum();
        assert!((s - Bandlimited::AMPLITUDE).abs() < 1e-12);
        let g = Bandlimited::new([16, 9, 12], 7);
        assert_eq!(f.terms(), g.terms());
        assert_ne!(f.terms(), Bandlimited::new([16, 9, 12], 8).terms());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let idx = [rng.gen_range(-5.0..20.0), rng.gen_range(0.0..9.0), rng.gen_range(0.0..12.0)];
            let v = f.value(idx);
            assert!((0.05 - 1e-12..=0.95 + 1e-12).contains(&v));
            let (g, d) = (f.gradient(idx), central_diff(&f, idx, 1e-5));
            for a in 0..3 {
                assert!((g[a] - d[a]).abs() < 1e-8, "{} {}", g[a], d[a]);
            }
        }
        // Explicit terms: 0.5 + 0.25 cos(2π·1·x/4) at x = 1 is 0.5, its derivative −0.25·2π/4.
        let e = Bandlimited::from_terms([4, 1, 1], vec![Sinusoid { amplitude: 0.25, k: [1, 0, 0], phase: 0.0 }]);
        assert!((e.value([0.0, 0.0, 0.0]) - 0.75).abs() < 1e-15);
        assert!((e.value([1.0, 0.0, 0.0]) - 0.5).abs() < 1e-15);
        assert!((e.gradient([1.0, 0.0, 0.0])[0] + 0.25 * 2.0 * PI / 4.0).abs() < 1e-15);
    }

    #[test]
    fn phantom_plane_equals_pointwise_and_is_ct_like() {
        for dims in [[1usize, 1, 1], [2, 3, 2], [17, 13, 11], [40, 48, 36]] {
            let ph = Phantom::new(dims, 5);
            let mut plane = vec![0f32; dims[0] * dims[1]];
            for z in 0..dims[2] {
                ph.plane(z, &mut plane);
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        assert_eq!(plane[j * dims[0] + i], ph.value([i, j, z]), "{dims:?} {i} {j} {z}");
                    }
                }
            }
        }
        let dims = [64, 64, 64];
        let ph = Phantom::new(dims, 1);
        let mut plane = vec![0f32; 64 * 64];
        ph.plane(32, &mut plane);
        let c = plane[32 * 64 + 32];
        assert!((990.0..1090.0).contains(&c), "centre {c}");
        assert_eq!(plane[0], 0.0, "air corner");
        assert!(plane.iter().any(|&v| v >= 1980.0), "bone shell");
        assert!(plane.iter().all(|&v| v == v.round() && (0.0..=65535.0).contains(&v)));
        // Deterministic, and the seed matters.
        let mut again = vec![0f32; 64 * 64];
        Phantom::new(dims, 1).plane(32, &mut again);
        assert_eq!(plane, again);
        Phantom::new(dims, 2).plane(32, &mut again);
        assert_ne!(plane, again);
    }

    #[test]
    fn thin_structures_exist_at_small_and_large_sizes() {
        // The vertical rod (value 1500 on top of brain) must appear in the middle plane.
        for n in [32usize, 256] {
            let ph = Phantom::new([n, n, 8], 0);
            let mut plane = vec![0f32; n * n];
            ph.plane(4, &mut plane);
            assert!(plane.iter().any(|&v| v > 2300.0), "n={n}");
        }
    }

    #[test]
    fn storage_mappings() {
        assert_eq!(store_unit(1.0, Dtype::U8), 255.0);
        assert_eq!(store_unit(0.5, Dtype::U16), 32768.0);
        assert_eq!(store_unit(0.0, Dtype::I16), -32768.0);
        assert_eq!(store_unit(1.0, Dtype::I16), 32767.0);
        assert_eq!(store_phantom(0.0, Dtype::I16), -1024.0);
        assert_eq!(store_phantom(2000.0, Dtype::U8), 125.0);
        assert_eq!(store_phantom(65535.0, Dtype::U8), 255.0);
    }
}
