//! fv — Fourier-domain shear-warp volume rendering (Artner 2004) for volumes larger than RAM.
//!
//! # Pipeline
//! ```text
//! fv-prep   volume::PlaneReader ──planes──▶ prep (border, pad to 2·3·5·7-smooth sizes, mean removal,
//!           pass 1: r2c(x) + c2c(y) per z-plane → scratch tiles, pass 2: c2c(z) per tile column,
//!           optional window) ──▶ store::FvsWriter (.fvs bricks + index + checksums + spatial summaries)
//!
//! fv-render store::Fvs (validated, mmapped) ──▶ plan::RenderPlan (factor: shear-warp factorization,
//!           every FFT length, memory per stage) ──▶ render::kpencil (K stage: pencils along K, Hermitian
//!           rebuild when K = x, resampling rule + ∂K factor, inverse along K) ──▶ render::slice (per slice:
//!           zoom, fractional shear as a phase ramp, ∂I ∂J, inverse 2D) ──▶ render::composite (gradient →
//!           shade → tf → front-to-back over, fixed groups) ──▶ render::warp ──▶ render::film (PNG/EXR)
//! ```
//!
//! # Conventions (shared by every module)
//! - Memory order: x fastest, then y, then z. Voxel (i,j,k) has its centre at (i·s_x, j·s_y, k·s_z).
//! - DFT sign and scale as rustfft/realfft: `X[b] = Σ x[n] e^{-2πi b n/N}`, unnormalised both ways; the
//!   renderer multiplies once by 1/(N_x N_y N_z) of the stored (padded) sizes.
//! - DC at index 0, no fftshift on disk. Every frequency-domain factor is a function of the **signed**
//!   frequency; an even-length Nyquist bin is two half-weight terms at ±N/2 (see `spectral`).
//! - The halved axis of the file is x: the file stores `H[kx = 0..=Nx/2][ky][kz]`.
//! - The stored volume is the padded one minus its mean (the mean is kept in f64 in the header).
//! - Transforms are named by the spaces they connect, read right to left (`image_from_intermediate`).

pub mod batch;
pub mod budget;
pub mod dist;
pub mod error;
pub mod factor;
pub mod guard;
pub mod interrupt;
pub mod plan;
pub mod prep;
pub mod presets;
pub mod render;
pub mod resample;
pub mod spectral;
pub mod store;
pub mod synth;
pub mod util;
pub mod view;
pub mod volume;

pub use error::{Error, Result};

/// Single-precision complex sample, the element type of every stored spectrum.
pub type C32 = num_complex::Complex<f32>;
/// Double-precision complex, used for phases and oracles.
pub type C64 = num_complex::Complex<f64>;
