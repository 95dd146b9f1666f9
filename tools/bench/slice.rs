//! Experiments on one 2D slice (thesis §6.2.1 super-sampling, §6.2.2 shifting) and the 1D/2D parts
//! of the stability experiment. Consumes an exact function sampled on a grid; produces the slice
//! zoomed/shifted by the Fourier method (the renderer's own `spectral::slice2d::SlicePlan` on the
//! slice's 2D half-spectrum) and by separable spatial kernels (`resample::Kernel`, zeros outside),
//! and the RMS of the difference to the exact function on the output grid.

use fv::resample::Kernel;
use fv::spectral::slice2d::{SliceFields, SliceOut, SlicePlan, SliceSpec};
use fv::spectral::{window_factor, Window};
use fv::C32;
use realfft::RealFftPlanner;
use rustfft::FftPlanner;

/// A real image, row-major (`w` fast).
#[derive(Clone, Debug)]
pub struct Img {
    pub w: usize,
    pub h: usize,
    pub v: Vec<f64>,
}

impl Img {
    pub fn from_fn(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> Img {
        let mut v = Vec::with_capacity(w * h);
        for j in 0..h {
            for i in 0..w {
                v.push(f(i as f64, j as f64));
            }
        }
        Img { w, h, v }
    }
}

/// 2D half-spectrum `[slow][fast/2+1]` of a real image in the renderer's convention (unnormalised
/// forward DFT), computed in f64 and rounded to f32 like a stored spectrum. An optional window is
/// applied as fv-prep does (the product of the per-axis factors of the signed frequency).
pub fn half_spectrum(img: &Img, window: Window) -> Vec<C32> {
    let (nf, ns) = (img.w, img.h);
    let hf = nf / 2 + 1;
    let r2c = RealFftPlanner::<f64>::new().plan_fft_forward(nf);
    let mut rows = vec![num_complex::Complex64::new(0.0, 0.0); hf * ns];
    let mut inp = vec![0.0f64; nf];
    for j in 0..ns {
        inp.copy_from_slice(&img.v[j * nf..(j + 1) * nf]);
        r2c.process(&mut inp, &mut rows[j * hf..(j + 1) * hf]).expect("r2c lengths");
    }
    let fft = FftPlanner::<f64>::new().plan_fft_forward(ns);
    let mut col = vec![num_complex::Complex64::new(0.0, 0.0); ns];
    for b in 0..hf {
        for j in 0..ns {
            col[j] = rows[j * hf + b];
        }
        fft.process(&mut col);
        for j in 0..ns {
            rows[j * hf + b] = col[j];
        }
    }
    let mut out = Vec::with_capacity(rows.len());
    for s in 0..ns {
        let ks = fv::spectral::signed_freq(s, ns);
        for b in 0..hf {
            let w = window_factor(window, ks, ns) * window_factor(window, b as i64, nf);
            let z = rows[s * hf + b] * w;
            out.push(C32::new(z.re as f32, z.im as f32));
        }
    }
    out
}

/// The Fourier method: `out[r][m] = x((m − shift)/ζ, (r − shift_y)/ζ)` on an `m_w × m_h` grid
/// (ζ = m/n per axis, shifts in output pixels), via SlicePlan.
pub fn fourier(img: &Img, m_w: usize, m_h: usize, shift: [f64; 2], window: Window) -> Result<Img, String> {
    let spec = half_spectrum(img, window);
    let plan = SlicePlan::new(
        SliceSpec { n_fast: img.w, n_slow: img.h, m_fast: m_w, m_slow: m_h },
        SliceFields { d: true, ..Default::default() },
    )
    .map_err(|e| e.to_string())?;
    let mut scratch = vec![C32::new(0.0, 0.0); plan.scratch_len()];
    let mut out = SliceOut::default();
    let scale = 1.0 / (img.w * img.h) as f32;
    plan.execute(&spec, None, shift[0], shift[1], 0..m_h, scale, &mut out, &mut scratch).map_err(|e| e.to_string())?;
    Ok(Img { w: m_w, h: m_h, v: out.d.iter().map(|&x| x as f64).collect() })
}

/// The image as fv-prep stores it along both axes: `border` samples on each side (the stored
/// lengths as fv-prep chooses them) filled by `fill` (`prep::AxisFill`, x then y). Returns the
/// stored image and its offset of input sample 0.
pub fn bordered(img: &Img, fill: fv::prep::BorderFill, border: usize) -> (Img, usize) {
    use fv::prep::{plan::stored_extent, AxisFill};
    let (nw, nh) = (stored_extent(img.w, border), stored_extent(img.h, border));
    let fx = AxisFill::new(fill, img.w, border, nw);
    let fy = AxisFill::new(fill, img.h, border, nh);
    let mut v = vec![0f64; nw * nh];
    for j in 0..img.h {
        let row = &mut v[(j + border) * nw..(j + border + 1) * nw];
        row[border..border + img.w].copy_from_slice(&img.v[j * img.w..(j + 1) * img.w]);
        let mut r32: Vec<f32> = row.iter().map(|&x| x as f32).collect();
        fx.apply(&mut r32, 1);
        for (o, x) in row.iter_mut().zip(&r32) {
            *o = *x as f64;
        }
    }
    let mut v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    fy.apply(&mut v32, nw);
    (Img { w: nw, h: nh, v: v32.into_iter().map(|x| x as f64).collect() }, border)
}

/// Per-output-coordinate taps (first index, weights) of a kernel at positions `t(m)`.
fn taps(k: Kernel, n_out: usize, t: impl Fn(usize) -> f64) -> Vec<(i64, Vec<f32>)> {
    (0..n_out)
        .map(|m| {
            let mut w = vec![0f32; 2 * k.support()];
            let first = k.weights(t(m), &mut w, None);
            (first, w)
        })
        .collect()
}

/// Separable spatial interpolation at positions t_x(m), t_y(r) in input-sample units, zeros outside
/// the input (thesis §6.2.1: "samples outside of the 41 × 41 initial slices were assumed to be 0").
pub fn spatial(
    img: &Img,
    k: Kernel,
    m_w: usize,
    m_h: usize,
    tx: impl Fn(usize) -> f64,
    ty: impl Fn(usize) -> f64,
) -> Img {
    let ax = taps(k, m_w, tx);
    let ay = taps(k, m_h, ty);
    let at = |i: i64, j: i64| -> f64 {
        if i < 0 || j < 0 || i >= img.w as i64 || j >= img.h as i64 {
            0.0
        } else {
            img.v[j as usize * img.w + i as usize]
        }
    };
    // Rows first: each input row interpolated along x, then along y.
    let mut tmp = vec![0f64; img.h * m_w];
    for j in 0..img.h {
        for (m, (f, w)) in ax.iter().enumerate() {
            tmp[j * m_w + m] = w.iter().enumerate().map(|(q, &wq)| wq as f64 * at(f + q as i64, j as i64)).sum();
        }
    }
    let mut v = vec![0f64; m_w * m_h];
    for (r, (f, w)) in ay.iter().enumerate() {
        for (q, &wq) in w.iter().enumerate() {
            let j = f + q as i64;
            if j < 0 || j >= img.h as i64 || wq == 0.0 {
                continue;
            }
            let src = &tmp[j as usize * m_w..(j as usize + 1) * m_w];
            for (o, s) in v[r * m_w..(r + 1) * m_w].iter_mut().zip(src) {
                *o += wq as f64 * s;
            }
        }
    }
    Img { w: m_w, h: m_h, v }
}

/// RMS of `a − b` over the whole image after a frame of `border` samples is set to 0 (the thesis's
/// protocol), and over the interior only.
pub fn rms_framed(a: &Img, b: &Img, border: usize) -> (f64, f64) {
    let mut s = 0.0;
    let mut n_in = 0usize;
    for j in 0..a.h {
        for i in 0..a.w {
            if i < border || j < border || i + border >= a.w || j + border >= a.h {
                continue;
            }
            let d = a.v[j * a.w + i] - b.v[j * a.w + i];
            s += d * d;
            n_in += 1;
        }
    }
    let all = (s / (a.w * a.h) as f64).sqrt();
    let interior = if n_in > 0 { (s / n_in as f64).sqrt() } else { f64::NAN };
    (all, interior)
}

pub const METHODS: [&str; 6] = ["fourier", "fourier+hamming", "linear", "catmull-rom", "bspline", "cubic-4ef"];

/// Zooms `img` by the integer factor `f` with one method; output position m ↔ input t = m/f.
pub fn zoom(img: &Img, method: &str, f: usize) -> Result<Img, String> {
    let (mw, mh) = (img.w * f, img.h * f);
    match method {
        "fourier" => fourier(img, mw, mh, [0.0, 0.0], Window::None),
        "fourier+hamming" => fourier(img, mw, mh, [0.0, 0.0], Window::Hamming),
        k => {
            let k = Kernel::from_name(k).ok_or_else(|| format!("unknown method {k}"))?;
            Ok(spatial(img, k, mw, mh, |m| m as f64 / f as f64, |r| r as f64 / f as f64))
        }
    }
}

/// Shifts `img` by `a` samples on both axes: out[m] = x(m − a).
pub fn shift(img: &Img, method: &str, a: [f64; 2]) -> Result<Img, String> {
    match method {
        "fourier" => fourier(img, img.w, img.h, a, Window::None),
        "fourier+hamming" => fourier(img, img.w, img.h, a, Window::Hamming),
        k => {
            let k = Kernel::from_name(k).ok_or_else(|| format!("unknown method {k}"))?;
            Ok(spatial(img, k, img.w, img.h, |m| m as f64 - a[0], |r| r as f64 - a[1]))
        }
    }
}
