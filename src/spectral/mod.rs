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

/// Signed frequency of bin `b` of an axis of length `n`: `b` if 2b < n, `b − n` if 2b > n, and `n/2`
/// for the even-length Nyquist bin (callers that need the ±n/2 split use [`axis_map_full`]).
pub fn signed_freq(b: usize, n: usize) -> i64 {
    if 2 * b <= n {
        b as i64
    } else {
        b as i64 - n as i64
    }
}

/// The window factor W(k) = a + (1−a)·cos(2πk/N) (a = 0.5 Hann, 0.54 Hamming; 1 for none), a real even
/// function of the signed frequency k (NUMERICS.md §6). W(0) = 1, W(±N/2) = 2a − 1.
pub fn window_factor(w: Window, k: i64, n: usize) -> f64 {
    let a = match w {
        Window::None => return 1.0,
        Window::Hann => 0.5,
        Window::Hamming => 0.54,
    };
    a + (1.0 - a) * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()
}

/// True when `n` has no prime factor above 7.
pub fn is_smooth(mut n: usize) -> bool {
    if n == 0 {
        return false;
    }
    for p in [2, 3, 5, 7] {
        while n % p == 0 {
            n /= p;
        }
    }
    n == 1
}

/// The smallest 2,3,5,7-smooth length ≥ n (n ≥ 1).
pub fn next_smooth(n: usize) -> usize {
    let mut m = n.max(1);
    while !is_smooth(m) {
        m += 1;
    }
    m
}
