//! The exact image's point evaluation (`spectral::points`), execution only: one field (the iso
//! density) and four fields (density, both in-plane derivatives, ∂K) at 4096 points along a pixel
//! row crossing a 49 × 49 slice (the standard scene's stored slice, grid 72 × 72 at σ 1.5, 8 taps),
//! inside the slice and across its faces (the periodic wrap), one point at a time (`eval`) and all at
//! once (`eval_many`). Per iteration: 4096 evaluations.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fv::spectral::points::{PointPlan, PointSpec};
use fv::spectral::slice2d::{SliceFields, SliceOut};
use fv::C32;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("points");
    let n = 49;
    let all = SliceFields { d: true, d_fast: true, d_slow: true, e: true };
    let plan = PointPlan::new(PointSpec { n_fast: n, n_slow: n, sigma: 1.5, width: 8 }, all).unwrap();
    let [_, ms] = plan.grid_size();
    let half: Vec<C32> =
        (0..n * (n / 2 + 1)).map(|i| C32::new(((i * 7) % 11) as f32 - 5.0, ((i * 3) % 5) as f32)).collect();
    let mut scratch = vec![C32::new(0.0, 0.0); plan.scratch_len()];
    let mut out = SliceOut::default();
    plan.grid(&half, Some(&half), &vec![true; ms], 1.0 / (n * n) as f32, &mut out, &mut scratch).unwrap();
    let pts = 4096;
    g.throughput(Throughput::Elements(pts as u64));
    for (name, a, b) in [("inside", 6.0, 42.0), ("across faces", -3.0, 51.0)] {
        let path: Vec<(f64, f64)> = (0..pts)
            .map(|p| {
                let s = p as f64 / pts as f64;
                (a + (b - a) * s, a + (b - a) * (1.0 - s) * 0.7 + 0.3 * (b - a) * s)
            })
            .collect();
        g.bench_function(format!("1 field, {name}"), |bch| {
            bch.iter(|| path.iter().map(|&(i, j)| plan.eval([&out.d], 0, i, j)[0]).sum::<f32>())
        });
        let batch: Vec<[f64; 2]> = path.iter().map(|&(i, j)| [i, j]).collect();
        let mut one = vec![[0.0f32; 1]; pts];
        g.bench_function(format!("1 field, {name}, eval_many"), |bch| {
            bch.iter(|| {
                plan.eval_many([&out.d], 0, &batch, &mut one);
                one.iter().map(|v| v[0]).sum::<f32>()
            })
        });
        let mut four = vec![[0.0f32; 4]; pts];
        g.bench_function(format!("4 fields, {name}, eval_many"), |bch| {
            bch.iter(|| {
                plan.eval_many([&out.d, &out.d_fast, &out.d_slow, &out.e], 0, &batch, &mut four);
                four.iter().map(|v| v[3]).sum::<f32>()
            })
        });
        g.bench_function(format!("4 fields, {name}"), |bch| {
            bch.iter(|| {
                path.iter()
                    .map(|&(i, j)| plan.eval([&out.d, &out.d_fast, &out.d_slow, &out.e], 0, i, j)[3])
                    .sum::<f32>()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
