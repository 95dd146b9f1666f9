//! fv-render: renders views of a `.fvs` half-spectrum file (or an exact function) within a memory budget.
//! Thin: parses the command line ([`fv::batch::RenderArgs`]), validates it into a
//! [`fv::batch::RenderConfig`], opens and plans the batch ([`fv::batch::Batch`], failing before
//! any rendering), renders the frames in turn (whole frames per MPI rank, `fv::dist`; rank 0
//! writes) and reports.

use clap::Parser;
use fv::batch::{Batch, RenderArgs, RenderConfig};
use fv::Result;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "fv-render",
    version,
    about = "Render a .fvs volume with the Fourier-domain shear-warp (sinc resampling, derivative-theorem gradients)",
    after_help = "Examples:
  fv-render head.fvs -o head.png --tf ct-bone --azimuth 90 --elevation 10
  fv-render head.fvs -o head.exr --aov normal,depth --zoom 2 --mem 512M
  fv-render ml.fvs -o iso.png --iso 0.5 --view-dir 1,1,1 --zoom 10 --step 0.05
  fv-render --analytic marschner-lobb-ext -o truth.png --iso 0.5 --view-dir 1,1,1 --zoom 10
  fv-render head.fvs -o face.png --tf ct-skin --view anterior --zoom 0.5
  fv-render head.fvs -o spin.png --turntable 36 --contact-sheet sheet.png --tf ct-bone
  fv-render head.fvs -o shots.png --views views.json    (schema: docs/FORMATS.md)
  fv-render head.fvs -o x.png --print-plan --json"
)]
struct Cli {
    #[command(flatten)]
    args: RenderArgs,
}

fn run(comm: &fv::dist::Comm) -> Result<()> {
    let Some(cli) = fv::util::parse_cli::<Cli>()? else {
        return Ok(());
    };
    let config = RenderConfig::new(cli.args)?;
    let pool = fv::util::thread_pool(config.settings.threads)?;
    // MPI is called from this thread only; the pool renders (see `dist`).
    let batch = Batch::open(config, comm)?;
    let quiet = batch.config.quiet;
    if let Some(format) = batch.config.print_plan {
        if comm.is_root() {
            print!("{}", batch.describe(format)?);
        }
        if !batch.config.render {
            return Ok(());
        }
    }
    let mut sheet = if comm.is_root() { batch.new_sheet()? } else { None };
    let who = if comm.size() > 1 { format!("rank {}: ", comm.rank()) } else { String::new() };
    // One frame on several ranks: each renders its rows of it (fv::render::dist); rank 0 writes.
    let one_frame = batch.len() == 1 && comm.size() > 1;
    if one_frame {
        fv::batch::render_batch_frame(comm, &batch, sheet.as_mut())?;
    }
    // Whole frames per rank; rank 0 writes every output in frame order.
    fv::dist::for_each_frame(
        comm,
        if one_frame { 0 } else { batch.len() },
        &mut |i| {
            let (f, plan) = (&batch.config.frames[i], &batch.plans[i]);
            let (img, report) = pool.install(|| batch.render(i))?;
            if !quiet {
                eprintln!(
                    "fv-render: {who}{} ({}x{}), K stage {:.3}s ({} read), slices {:.3}s ({} composited, {} skipped{}), warp {:.3}s{}",
                    f.output.as_ref().map(|o| o.display().to_string()).unwrap_or_else(|| format!("frame {}", f.name)),
                    plan.width(),
                    plan.height(),
                    report.seconds_k_stage,
                    fv::util::format_bytes(report.bytes_read),
                    report.seconds_slices,
                    report.slices_composited,
                    report.slices_skipped,
                    if report.stopped_early { ", stopped early: opaque" } else { "" },
                    report.seconds_warp,
                    if report.crossings_tested > 0 {
                        format!(
                            "; empty space: {} of {} tested crossings skipped",
                            report.crossings_skipped, report.crossings_tested
                        )
                    } else {
                        String::new()
                    }
                );
            }
            Ok(img)
        },
        &fv::batch::frame_to_bytes,
        &fv::batch::frame_from_bytes,
        &mut |i, img| {
            batch.write(i, &img)?;
            match sheet.as_mut() {
                Some(s) => batch.paste(s, i, &img),
                None => Ok(()),
            }
        },
    )?;
    if let (Some(img), Some(path)) = (&sheet, &batch.config.sheet) {
        batch.write_sheet(img)?;
        if !quiet {
            eprintln!("fv-render: contact sheet {} ({}x{}, {} frames)", path.display(), img.w, img.h, batch.len());
        }
    }
    if comm.size() > 1 && !quiet && comm.is_root() {
        eprintln!(
            "fv-render: {} frames on {} ranks ({}), {} sent by rank 0",
            batch.len(),
            comm.size(),
            comm.transport_name(),
            fv::util::format_bytes(comm.bytes_sent())
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    fv::util::tune_allocator();
    fv::interrupt::install();
    let comm = match fv::dist::init("fv-render") {
        Ok(c) => c,
        Err(e) => {
            eprintln!("fv-render: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    match run(&comm) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => ExitCode::from(comm.fail("fv-render", &e)),
    }
}
