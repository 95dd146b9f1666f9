//! The Fourier theorems as pure functions (NUMERICS.md §0, §4–§6): signed frequencies, the unified
//! resampling rule as per-axis index maps, phase-ramp, derivative and window factors, FFT-friendly
//! sizes, chirp-z, and naive f64 DFTs as the test oracle. No I/O, no allocation in hot loops beyond
//! what a caller asks for.

pub mod czt;
pub mod naive;

/// Frequency window applied in fv-prep (NUMERICS.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Window {
    None,
    Hamming,
    Hann,
}

/// One term of the resampling rule along one axis: `dst[dst] += w · f(k) · src[src]`, where `k` is the
/// signed frequency in stored units and `f` the product of the per-axis factors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapEntry {
    pub src: usize,
    pub dst: usize,
    pub k: i64,
    pub w: f32,
}
