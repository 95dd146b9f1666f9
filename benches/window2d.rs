//! Windowed slice evaluation (chirp-z) against zero padding, per slice (execution only). The case of
//! issue #3: a 256² picture into a 512³ volume (stored 525 with its border) at zoom 8 — an
//! oblique view's slice window is about 322 × 359 — against the same picture at zoom 1 (zero
//! padding of the 525² slice, only the window's rows inverted along fast) and zoom 8 by zero
//! padding (4200² slices, the window's rows only).
use criterion::{criterion_group, criterion_main, Criterion};
use fv::spectral::slice2d::{SliceFields, SliceOut, SlicePlan, SliceSpec};
use fv::spectral::window2d::{WindowPlan, WindowSpec};
use fv::C32;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("window2d");
    g.sample_size(10);
    let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
    let dens = SliceFields { d: true, ..Default::default() };
    let n = 525usize;
    let (wc, wr) = (322usize, 359usize);
    for (fields, name) in [(all, "all fields"), (dens, "density")] {
        let wp = WindowPlan::new(
            WindowSpec { n_fast: n, n_slow: n, zeta_fast: 8.0, zeta_slow: 8.0, max_cols: wc, max_rows: wr },
            fields,
        )
        .unwrap();
        let d: Vec<C32> = (0..wp.spec_len()).map(|i| C32::new((i % 7) as f32, (i % 3) as f32)).collect();
        let mut s = vec![C32::new(0.0, 0.0); wp.scratch_len()];
        let mut out = SliceOut::default();
        let (r0, c0) = (2000usize, 1900usize);
        g.bench_function(format!("chirp-z {n}² zoom 8, window {wc}x{wr}, {name}"), |b| {
            b.iter(|| {
                wp.execute(&d, Some(&d), 0.3, -0.2, r0..r0 + wr, c0..c0 + wc, None, 1.0, &mut out, &mut s).unwrap()
            })
        });
        for m in [n, 8 * n] {
            let plan = SlicePlan::new(SliceSpec { n_fast: n, n_slow: n, m_fast: m, m_slow: m }, fields).unwrap();
            let mut s = vec![C32::new(0.0, 0.0); plan.scratch_len()];
            let rows = if m == n { 100..100 + wr.min(n - 100) } else { r0..r0 + wr };
            let zoom = m / n;
            g.bench_function(format!("zero-pad {n}² zoom {zoom}, {} rows, {name}", rows.len()), |b| {
                b.iter(|| plan.execute(&d, Some(&d), 0.3, -0.2, rows.clone(), 1.0, &mut out, &mut s).unwrap())
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
