//! What rustfft/realfft alone reach on this machine for the transform lengths fv-prep and
//! fv-render use (the denominators of the "achieved fraction" figures in docs/BENCHMARKS.md).
//! Flop convention (NUMERICS §7): c2c 5·n·log2 n, r2c/c2r 2.5·n·log2 n.
//! Run: `cargo bench --bench fft_rates`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rustfft::num_complex::Complex32;
use rustfft::FftPlanner;

fn c2c(c: &mut Criterion) {
    let mut g = c.benchmark_group("c2c_forward_x64");
    // The default prep's stored lengths (border 8, lengths by cost): 1080 for 1024³, 540 for 512³;
    // the standard scene (ρ_mlext, `--print-plan`): K 96 → 1680, 4EF slices 588, exact-image grid 90.
    for n in [90usize, 96, 540, 588, 1080, 1680] {
        let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
        let mut data = vec![Complex32::new(0.5, -0.25); n * 64];
        let mut scratch = vec![Complex32::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        let flops = 5.0 * n as f64 * (n as f64).log2() * 64.0;
        g.throughput(Throughput::Elements(flops as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| fft.process_with_scratch(&mut data, &mut scratch));
        });
    }
    g.finish();
}

fn r2c(c: &mut Criterion) {
    let mut g = c.benchmark_group("r2c_x64");
    for n in [90usize, 540, 588, 1080] {
        let r2c = realfft::RealFftPlanner::<f32>::new().plan_fft_forward(n);
        let mut input = vec![0.5f32; n];
        let mut out = r2c.make_output_vec();
        let mut scratch = r2c.make_scratch_vec();
        let flops = 2.5 * n as f64 * (n as f64).log2() * 64.0;
        g.throughput(Throughput::Elements(flops as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                for _ in 0..64 {
                    r2c.process_with_scratch(&mut input, &mut out, &mut scratch).unwrap();
                }
            });
        });
    }
    g.finish();
}

criterion_group!(benches, c2c, r2c);
criterion_main!(benches);
