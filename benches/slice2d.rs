//! Per-slice transform throughput (execution only: plan, spectra and buffers built outside the loop).
//! Sizes: the thesis's standard scene (45 stored → 448 padded, the plan's choice, and 450, the
//! nearest smooth length, for the FFT-length effect), and generic zooms.
use criterion::{criterion_group, criterion_main, Criterion};
use fv::spectral::slice2d::{SliceFields, SliceOut, SlicePlan, SliceSpec};
use fv::C32;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("slice2d");
    g.sample_size(10);
    let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
    let dens = SliceFields { d: true, ..Default::default() };
    for (n, m, fields, name) in [
        (45usize, 448usize, all, "all fields"),
        (45, 450, all, "all fields"),
        (45, 448, dens, "density"),
        (128, 256, all, "all fields"),
        (256, 512, all, "all fields"),
        (512, 512, dens, "density"),
    ] {
        let spec = SliceSpec { n_fast: n, n_slow: n, m_fast: m, m_slow: m };
        let plan = SlicePlan::new(spec, fields).unwrap();
        let d: Vec<C32> = (0..plan.spec_len()).map(|i| C32::new((i % 7) as f32, (i % 3) as f32)).collect();
        let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
        let mut out = SliceOut::default();
        g.bench_function(format!("{n}->{m} {name}"), |b| {
            b.iter(|| plan.execute(&d, Some(&d), 0.3, -0.2, 0..m, 1.0, &mut out, &mut s).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
