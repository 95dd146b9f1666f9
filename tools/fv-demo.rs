//! fv-demo: the whole job on an embedded default. Synthesises a 160³ CT-like phantom, preprocesses it
//! into a `.fvs` half-spectrum file (as `fv-prep` does), and renders two pictures of it with the
//! Fourier-domain shear-warp (as `fv-render` does): a direct volume rendering and a shaded
//! iso-surface, in `fv-demo-out/` (or the directory given as the only argument).

use fv::factor::StoredGeom;
use fv::plan::{RenderOptions, RenderPlan, Resampler, SliceEval, ZoomIn};
use fv::prep::{PrepOptions, PrepPlan};
use fv::render::{self, shade::Shading, tf::TfPoint, tf::TransferFunction, Appearance};
use fv::synth::Phantom;
use fv::view::ViewSpec;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

struct PhantomReader {
    p: Phantom,
    meta: VolumeMeta,
}

impl PlaneReader for PhantomReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        self.p.plane(z, out);
        Ok(())
    }
}

fn run() -> fv::Result<()> {
    fv::util::tune_allocator();
    fv::interrupt::install();
    let dir = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(|| PathBuf::from("fv-demo-out"));
    std::fs::create_dir_all(&dir).map_err(|e| fv::Error::io(&dir, e))?;
    let dims = [160, 160, 160];
    let p = Phantom::new(dims, 1);
    let meta = VolumeMeta { dims, spacing: p.spacing(), dtype: Dtype::U16, source: PathBuf::from("phantom") };
    let mut reader = PhantomReader { p, meta };
    let fvs_path = dir.join("phantom.fvs");
    let plan = PrepPlan::new(reader.meta(), &PrepOptions { mem: 256 << 20, ..Default::default() })?;
    eprintln!("fv-demo: preprocessing a {}x{}x{} phantom into {}", dims[0], dims[1], dims[2], fvs_path.display());
    fv::prep::run(&mut reader, &plan, &fvs_path, false)?;
    let fvs = fv::store::Fvs::open(&fvs_path)?;
    let h = fvs.header();
    let geom = StoredGeom::from(h);
    // Soft tissue faint and warm, bone translucent off-white, the thin dense rods brightest (phantom units: air 0, brain ≈1020, bone ≈2000).
    let pt = |value: f64, rgba: [f32; 4]| TfPoint { value, rgba };
    let tf = TransferFunction::new(
        vec![
            pt(0.0, [0.0, 0.0, 0.0, 0.0]),
            pt(900.0, [0.8, 0.5, 0.4, 0.0]),
            pt(1000.0, [0.9, 0.55, 0.45, 0.004]),
            pt(1100.0, [0.9, 0.6, 0.5, 0.01]),
            pt(1400.0, [0.9, 0.8, 0.7, 0.0]),
            pt(1900.0, [1.0, 0.97, 0.9, 0.05]),
            pt(2600.0, [1.0, 1.0, 1.0, 0.5]),
        ],
        1.0,
        Path::new("fv-demo"),
    )?;
    let look =
        Appearance { tf, shading: Some(Shading::default()), background: [0.02, 0.02, 0.03], iso_rgb: [0.95, 0.9, 0.8] };
    for (name, iso) in [("phantom-dvr.png", None), ("phantom-iso.png", Some(1500.0))] {
        let opts = RenderOptions {
            view: ViewSpec {
                dir: ViewSpec::dir_from_angles(-60.0, 20.0),
                up: None,
                center: None,
                zoom: 2.0,
                size: None,
                projection: fv::view::Projection::Orthographic,
            },
            step: 0.5,
            iso,
            shading: true,
            aov_normal: false,
            aov_depth: false,
            resampler: Resampler::Fourier,
            warp: fv::plan::Warp::Exact,
            zoom_in: ZoomIn::Slices,
            slice_eval: SliceEval::Auto,
            mem: 512 << 20,
            threads: fv::util::all_threads(),
            space_skip: true,
        };
        let plan = RenderPlan::new(&geom, &opts)?;
        let (img, rep) = render::render_file(&fvs, &plan, &look, &dir, false)?;
        let out = dir.join(name);
        render::write_output(&out, &img, &look, false)?;
        eprintln!(
            "fv-demo: wrote {} ({}x{}; K stage {:.2}s, slices {:.2}s, warp {:.2}s)",
            out.display(),
            plan.width(),
            plan.height(),
            rep.seconds_k_stage,
            rep.seconds_slices,
            rep.seconds_warp
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fv-demo: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
