//! End-to-end use of the "look" modules: TF → opacity correction → shading → front-to-back over →
//! warp → EXR/PNG, checked against closed forms.

use fv::render::film::{read_exr, write_exr, write_png, Planes};
use fv::render::shade::Shading;
use fv::render::tf::{correct_alpha, TransferFunction};
use fv::render::warp::warp;
use fv::resample::Kernel;

/// Front-to-back "over" of `n` identical samples (NUMERICS §8).
fn composite(rgb: [f32; 3], alpha: f32, n: usize) -> [f32; 4] {
    let mut o = [0f32; 4];
    for _ in 0..n {
        let t = 1.0 - o[3];
        for c in 0..3 {
            o[c] += t * alpha * rgb[c];
        }
        o[3] += t * alpha;
    }
    o
}

#[test]
fn slab_opacity_is_independent_of_the_step_and_survives_warp_and_exr() {
    let tf = TransferFunction::from_json_str(
        r#"{"points":[{"value":0,"rgba":[0,0,0,0]},{"value":100,"rgba":[0.8,0.4,0.2,0.3]}]}"#,
    )
    .unwrap();
    let thickness = 4.0f32; // voxels
    let shading = Shading::default();
    let view = [0.0, 0.0, 1.0];
    // Image columns hold slabs of densities 0, 25, 50, 75, 100; rows are identical.
    let (w, h) = (5usize, 3usize);
    let mut results = Vec::new();
    for step in [1.0f32, 0.5, 0.25] {
        let n = (thickness / step).round() as usize;
        let mut img = Planes::new(w, h, &["R", "G", "B", "A"]).unwrap();
        for x in 0..w {
            let rgba = tf.eval(25.0 * x as f32);
            let a = correct_alpha(rgba[3], step / tf.unit_step() as f32);
            let rgb = shading.shade([rgba[0], rgba[1], rgba[2]], [0.0, 0.0, -1.0], view);
            let o = composite(rgb, a, n);
            // Closed form: A = 1 − (1 − α)^T, C = rgb·A for any step.
            let want_a = 1.0 - (1.0 - rgba[3] as f64).powf(thickness as f64);
            assert!((o[3] as f64 - want_a).abs() < 1e-5, "step {step} x {x}: {} vs {want_a}", o[3]);
            for c in 0..3 {
                assert!((o[c] as f64 - rgb[c] as f64 * want_a).abs() < 1e-5);
            }
            for y in 0..h {
                for c in 0..4 {
                    img.ch[c][y * w + x] = o[c];
                }
            }
        }
        results.push(img);
    }

    // The identity warp (pixel centres onto intermediate centres) keeps the image bit for bit.
    let img = &results[0];
    let same = warp(img, [[1.0, 0.0, -0.5], [0.0, 1.0, -0.5]], w, h, Kernel::Cubic4ef);
    assert_eq!(&same, img);
    // A 2× magnification along x keeps A in [0, 1] and premultiplied colour ≤ A.
    let big = warp(img, [[0.5, 0.0, -0.25], [0.0, 1.0, -0.5]], 2 * w, h, Kernel::CatmullRom);
    for p in 0..big.w * big.h {
        let a = big.ch[3][p];
        assert!((0.0..=1.0).contains(&a));
        for c in 0..3 {
            assert!(big.ch[c][p] >= 0.0 && big.ch[c][p] <= a);
        }
    }

    let d = tempfile::tempdir().unwrap();
    let exr = d.path().join("slab.exr");
    write_exr(&exr, &big).unwrap();
    assert_eq!(read_exr(&exr).unwrap(), big);
    let png = d.path().join("slab.png");
    write_png(&png, &big, [0.0, 0.0, 0.0], true).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 0);
}
