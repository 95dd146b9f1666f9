//! Compositing throughput for one slice of the standard scene (448² fields with gradients into the
//! 1185² intermediate image), execution only: plan, fields, image and coverage built outside the
//! loop. Iso mode with a density that never crosses (the steady state of most samples) and DVR with
//! shading at low opacity (each iteration starts from a fresh image).
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
use fv::render::composite::{Compositor, GridSamples};
use fv::render::coverage::Coverage;
use fv::render::shade::Shading;
use fv::render::slice::placement;
use fv::render::tf::TransferFunction;
use fv::view::ViewSpec;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("composite");
    g.sample_size(10);
    let geom = StoredGeom::like_prep([41, 41, 80], [1.0; 3], 1);
    for iso in [Some(0.5), None] {
        let opts = RenderOptions {
            view: ViewSpec {
                dir: [1.0, 1.0, 1.0],
                up: None,
                center: None,
                zoom: 10.0,
                size: None,
                projection: fv::view::Projection::Orthographic,
            },
            step: 0.1,
            iso,
            shading: true,
            aov_normal: false,
            aov_depth: false,
            resampler: Resampler::Fourier,
            warp: fv::plan::Warp::Cubic4ef,
            zoom_in: ZoomIn::Slices,
            slice_eval: SliceEval::Auto,
            mem: 1 << 30,
            threads: fv::util::all_threads(),
            space_skip: true,
        };
        let plan = RenderPlan::new(&geom, &opts).unwrap();
        let tf = TransferFunction::preset("grey", 0.0, 1.0).unwrap();
        let lut = tf.lut(-0.5, 1.5, 4096).unwrap();
        let comp = Compositor::new(&plan, lut, Some(Shading::default()), 0.0, 1.0, [1.0; 3], 1.0);
        let lay = plan.warp_layout().unwrap();
        let [w, h] = lay.size;
        let m_i = plan.zoomed().unwrap().m[0];
        let img0 = comp.new_image(w, h);
        let cov0 = Coverage::new(w, h, lay.intermediate_from_image, plan.width(), plan.height(), 3);
        let p = placement(&plan, (plan.samples().first() + plan.samples().end()) / 2);
        let n = p.rows.end * m_i;
        // iso: always below 0.5 (no crossing); DVR: low densities → low opacity, never saturating
        let d: Vec<f32> = (0..n).map(|i| 0.02 + 0.01 * ((i % 13) as f32 / 13.0)).collect();
        let gi: Vec<f32> = (0..n).map(|i| ((i % 7) as f32 - 3.0) * 0.1).collect();
        let f = GridSamples {
            d: &d,
            d_i: &gi,
            d_j: &gi,
            d_k: &d,
            stride: m_i,
            col0: 0,
            row0: 0,
            rows: p.rows.end,
            off: p.off,
            cols: p.cols.clone(),
            k: p.k,
        };
        let name = if iso.is_some() { "iso, no crossing" } else { "dvr, shaded" };
        g.bench_function(format!("{}x{} slice, {name}", p.cols.len(), p.rows.len()), |b| {
            // a fresh image and mask per iteration (untimed setup), so every iteration does the same work
            b.iter_batched_ref(
                || (img0.clone(), cov0.done.clone()),
                |(img, done)| comp.composite(img, done, w, &f),
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
