//! K-stage pencil transform (resampling rule N_K → K′ with the ∂K factor, two inverse FFTs of K′),
//! execution only: maps, plans and buffers built outside the loop. Sizes: the standard scene
//! (84 → 1458) and a 512³ volume at step 1 on an oblique view (512 → 675).
use criterion::{criterion_group, criterion_main, Criterion};
use fv::spectral::pencil_transform;
use fv::spectral::{axis_map_full, deriv_factor};
use fv::C32;
use rustfft::FftPlanner;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("kpencil");
    g.sample_size(10);
    for (n, kp) in [(84usize, 1458usize), (512, 675), (512, 1024)] {
        let map = axis_map_full(n, kp);
        let dfac: Vec<C32> = map
            .iter()
            .map(|e| {
                let f = deriv_factor(e.k, n);
                C32::new(f.re as f32, f.im as f32)
            })
            .collect();
        let ifft = FftPlanner::<f32>::new().plan_fft_inverse(kp);
        let pencil: Vec<C32> = (0..n).map(|i| C32::new((i % 5) as f32, (i % 3) as f32)).collect();
        let mut dens = vec![C32::new(0.0, 0.0); kp];
        let mut der = vec![C32::new(0.0, 0.0); kp];
        let mut s = vec![C32::new(0.0, 0.0); ifft.get_inplace_scratch_len()];
        g.bench_function(format!("{n}->{kp} density+dK"), |b| {
            b.iter(|| pencil_transform(&map, &dfac, &pencil, &mut dens, Some(&mut der), &*ifft, &mut s))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
