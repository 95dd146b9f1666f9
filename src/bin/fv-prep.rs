//! fv-prep: converts a volume into an `.fvs` half-spectrum file for fv-render. Thin: parses the
//! arguments, validates them into `volume::OpenOptions` + `PrepOptions`, plans, runs,
//! reports; `--list` prints the DICOM series (or OME-Zarr levels) of a directory instead.

use clap::Parser;
use fv::prep::{self, NonFinite, PrepOptions, PrepPlan};
use fv::spectral::Window;
use fv::volume::{self, Dtype, Format, OpenOptions, Orientation, RawOptions};
use fv::{util, Error, Result};
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  fv-prep head.nrrd -o head.fvs
  fv-prep series_dir/ -o ct.fvs --series 1.2.840.113619.2.55.3.1234 --mem 128M
  fv-prep --list dicom_dir/
  fv-prep image.ome.zarr -o img.fvs --zarr-level 1
  fv-prep ct.raw --raw-dims 512,512,300 --raw-dtype u16 --raw-spacing 0.5,0.5,1 -o ct.fvs --mem 256M
  fv-prep mri.nhdr -o mri.fvs --window hamming --border 2 --compress 3 --threads 2
  fv-prep periodic.nrrd -o p.fvs --border 0          # data that is one period already
  fv-prep ct.nrrd -o ct.fvs --border-fill zero --border 1   # the thesis's zero border
  fv-prep big.nrrd -o big.fvs --scratch /fast/tmp --print-plan";

#[derive(Parser, Debug)]
#[command(
    name = "fv-prep",
    version,
    about = "Precompute the 3D half-spectrum (.fvs) of a volume for Fourier-domain rendering, out of core",
    after_help = EXAMPLES
)]
struct Cli {
    /// Input volume: NRRD, DICOM series directory or file, NIfTI, MetaImage, TIFF, OME-Zarr, or
    /// headerless raw with --raw-dims
    input: PathBuf,
    /// Output .fvs file (written atomically)
    #[arg(short = 'o', long = "output", value_name = "OUT.fvs")]
    output: Option<PathBuf>,
    /// List the DICOM series (UID, modality, description, files, size) or OME-Zarr levels of the
    /// input directory and exit
    #[arg(long)]
    list: bool,
    /// DICOM: the SeriesInstanceUID to read from a directory holding several series
    #[arg(long, value_name = "UID")]
    series: Option<String>,
    /// OME-Zarr: multiscale level to read (0 = full resolution)
    #[arg(long, value_name = "N", default_value_t = 0)]
    zarr_level: usize,
    /// Raw input: extents X,Y,Z (x fastest)
    #[arg(long, value_name = "X,Y,Z")]
    raw_dims: Option<String>,
    /// Raw input: voxel type
    #[arg(long, value_name = "u8|u16|i16|f32|...")]
    raw_dtype: Option<String>,
    /// Raw input: voxel spacing a,b,c (default 1,1,1)
    #[arg(long, value_name = "A,B,C")]
    raw_spacing: Option<String>,
    /// Raw input: byte order
    #[arg(long, value_name = "little|big", default_value = "little")]
    raw_endian: String,
    /// Raw input: bytes to skip at the start of the file
    #[arg(long, value_name = "N", default_value_t = 0)]
    raw_header_bytes: u64,
    /// Border added on every side of every axis (voxels; default 8 with predict, 4 with the other
    /// smooth fills, 1 with zero). The stored length may be longer where that FFT length is faster
    #[arg(long, value_name = "N")]
    border: Option<usize>,
    /// What the border holds: zero (the thesis), or a C^∞ blend between the two opposite faces'
    /// continuations matching their values (blend), values and slopes (slope) or values, slopes and
    /// curvatures (curvature), so that the periodic extension has no seam; or (predict) each x and y
    /// line continued 4 samples beyond its faces by a linear predictor fitted to the line, then the
    /// slope blend (z: slope)
    #[arg(long, value_name = "zero|blend|slope|curvature|predict", default_value = fv::prep::DEFAULT_FILL.name())]
    border_fill: String,
    /// Frequency window
    #[arg(long, value_name = "none|hamming|hann", default_value = "none")]
    window: String,
    /// Peak memory budget (e.g. 256M, 2G)
    #[arg(long, value_name = "SIZE", default_value = "1G")]
    mem: String,
    /// Worker threads (0 = all cores)
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// Directory for the scratch file (default: the output's directory)
    #[arg(long, value_name = "DIR")]
    scratch: Option<PathBuf>,
    /// zstd level per tile (1..=22; 0 = off)
    #[arg(long, value_name = "LEVEL", default_value_t = 0)]
    compress: u8,
    /// What to do with NaN/Inf voxels
    #[arg(long, value_name = "error|zero", default_value = "error")]
    nonfinite: String,
    /// Print the plan (sizes, memory per pass, I/O) and exit without writing
    #[arg(long)]
    print_plan: bool,
    /// No progress bars or summary
    #[arg(short, long)]
    quiet: bool,
}

fn parse_list<T: std::str::FromStr>(flag: &str, s: &str) -> Result<[T; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(Error::usage(format!("{flag} '{s}': expected three comma-separated values")));
    }
    let mut v = Vec::with_capacity(3);
    for p in parts {
        v.push(p.parse::<T>().map_err(|_| Error::usage(format!("{flag} '{s}': '{p}' is not a valid number")))?);
    }
    let mut it = v.into_iter();
    Ok([it.next().expect("3"), it.next().expect("3"), it.next().expect("3")])
}

fn parse_dtype(s: &str) -> Result<Dtype> {
    (0..8)
        .filter_map(Dtype::from_code)
        .find(|d| d.name() == s.to_ascii_lowercase())
        .ok_or_else(|| Error::usage(format!("--raw-dtype '{s}': expected u8, i8, u16, i16, u32, i32, f32 or f64")))
}

/// Turns raw CLI arguments into validated reader and prep options.
fn config(cli: &Cli) -> Result<(RawOptions, PrepOptions)> {
    let mut raw = RawOptions::default();
    if let Some(d) = &cli.raw_dims {
        let dims = parse_list::<usize>("--raw-dims", d)?;
        if dims.contains(&0) {
            return Err(Error::usage(format!("--raw-dims '{d}': extents must be positive")));
        }
        raw.dims = Some(dims);
        let t = cli.raw_dtype.as_deref().ok_or_else(|| Error::usage("--raw-dims needs --raw-dtype"))?;
        raw.dtype = Some(parse_dtype(t)?);
    } else if cli.raw_dtype.is_some() || cli.raw_spacing.is_some() || cli.raw_header_bytes != 0 {
        return Err(Error::usage("--raw-dtype, --raw-spacing and --raw-header-bytes need --raw-dims"));
    }
    if let Some(s) = &cli.raw_spacing {
        let sp = parse_list::<f64>("--raw-spacing", s)?;
        if sp.iter().any(|&x| !(x.is_finite() && x > 0.0)) {
            return Err(Error::usage(format!("--raw-spacing '{s}': spacings must be positive")));
        }
        raw.spacing = Some(sp);
    }
    raw.big_endian = match cli.raw_endian.to_ascii_lowercase().as_str() {
        "little" => false,
        "big" => true,
        e => return Err(Error::usage(format!("--raw-endian '{e}': expected little or big"))),
    };
    raw.header_bytes = cli.raw_header_bytes;
    let window = match cli.window.to_ascii_lowercase().as_str() {
        "none" => Window::None,
        "hamming" => Window::Hamming,
        "hann" | "hanning" => Window::Hann,
        w => return Err(Error::usage(format!("--window '{w}': expected none, hamming or hann"))),
    };
    let nonfinite = match cli.nonfinite.to_ascii_lowercase().as_str() {
        "error" => NonFinite::Error,
        "zero" => NonFinite::Zero,
        n => return Err(Error::usage(format!("--nonfinite '{n}': expected error or zero"))),
    };
    if cli.compress > 22 {
        return Err(Error::usage(format!("--compress {}: zstd levels are 1..=22 (0 = off)", cli.compress)));
    }
    if let Some(d) = &cli.scratch {
        if !d.is_dir() {
            return Err(Error::usage(format!("--scratch {}: not a directory", d.display())));
        }
    }
    let fill = prep::BorderFill::from_name(&cli.border_fill).ok_or_else(|| {
        let names: Vec<&str> = prep::BorderFill::ALL.iter().map(|f| f.name()).collect();
        Error::usage(format!("--border-fill '{}': expected one of {}", cli.border_fill, names.join(", ")))
    })?;
    let opts = PrepOptions {
        border: cli.border.unwrap_or(prep::default_border(fill)),
        fill,
        window,
        compression: cli.compress,
        mem: util::parse_bytes(&cli.mem)?,
        threads: cli.threads,
        nonfinite,
        scratch_dir: cli.scratch.clone(),
        ..Default::default()
    };
    Ok((raw, opts))
}

/// `--list`: the DICOM series or OME-Zarr levels of `dir`, one per line.
fn list(dir: &std::path::Path) -> Result<()> {
    match volume::detect(dir) {
        Some(Format::OmeZarr) => {
            println!("level\tpath\tshape\tspacing_mm");
            for (i, l) in volume::zarr::list_levels(dir)?.iter().enumerate() {
                println!("{i}\t{}\t{:?}\t{:?}", l.path, l.shape, l.spacing);
            }
            Ok(())
        }
        _ if dir.is_dir() => {
            let series = volume::dicom::list_series(dir)?;
            if series.is_empty() {
                return Err(Error::invalid(dir, "no DICOM CT/MR image series in this directory"));
            }
            println!("series_uid\tmodality\tdescription\tsop_class\tfiles\tsize");
            for s in series {
                println!(
                    "{}\t{}\t{}\t{}\t{}\t{}x{}x{}",
                    s.series_uid, s.modality, s.description, s.sop_class, s.files, s.columns, s.rows, s.frames
                );
            }
            Ok(())
        }
        _ => Err(Error::usage(format!(
            "--list {}: expected a directory (a DICOM series folder or an OME-Zarr image)",
            dir.display()
        ))),
    }
}

/// One line on the file's patient frame, and the index-space view direction that shows an
/// anatomical anterior view when the frame is not the LPS identity `fv-render --view` assumes.
fn orientation_note(o: &Orientation) -> Option<String> {
    use fv::presets::{is_identity, preset_for_axes, ViewPreset};
    if !o.is_known() {
        return Some(
            "no patient orientation in the file: fv-render --view presets assume x → left, y → posterior, z → superior"
                .into(),
        );
    }
    if is_identity(&o.axes) {
        return None;
    }
    let (d, u) = preset_for_axes(ViewPreset::Anterior, &o.axes);
    // Rounded, and +0 for −0, so the suggestion can be pasted as it is.
    let f = |v: [f64; 3]| v.map(|c| format!("{}", (c * 1e6).round() / 1e6 + 0.0)).join(",");
    Some(format!(
        "the voxel axes i, j, k point along LPS ({}), ({}), ({}) ({:?}); fv-render --view assumes identity, \
         so for an anterior view use --view-dir {} --up {}",
        f(o.axes[0]),
        f(o.axes[1]),
        f(o.axes[2]),
        o.source,
        f(d),
        f(u)
    ))
}

fn run(comm: &fv::dist::Comm) -> Result<()> {
    let Some(cli) = fv::util::parse_cli::<Cli>()? else {
        return Ok(());
    };
    if cli.list {
        if cli.output.is_some() {
            return Err(Error::usage("--list prints the series of a directory; it takes no -o"));
        }
        return list(&cli.input);
    }
    let output = cli.output.clone().ok_or_else(|| {
        Error::usage("the following required argument was not provided: --output <OUT.fvs> (see --help)")
    })?;
    if cli.series.as_deref().is_some_and(|s| s.trim().is_empty()) {
        return Err(Error::usage("--series: expected a SeriesInstanceUID (fv-prep --list DIR shows them)"));
    }
    let (raw, opts) = config(&cli)?;
    let open = OpenOptions {
        raw,
        dicom_series: cli.series.as_ref().map(|s| s.trim().to_string()),
        zarr_level: cli.zarr_level,
    };
    let opened = volume::open(&cli.input, &open)?;
    // Said after a successful run, so that an error stays the only line.
    let note = orientation_note(&opened.orientation).map(|n| format!("fv-prep: {}: {n}", opened.format.name()));
    let mut reader = opened.reader;
    // Before any work: no output may replace, or land inside, a file the input consists of.
    let inputs = reader.input_files();
    fv::guard::check_output(&output, "-o", &inputs)?;
    if let Some(dir) = &cli.scratch {
        fv::guard::check_scratch_dir(dir, "--scratch", &inputs)?;
    }
    // The reader's own buffers and caches are part of the budget.
    let opts = PrepOptions { reader_bytes: reader.resident_bytes(), ..opts };
    let note = note.as_deref();
    if !comm.is_local() {
        // Several ranks (mpirun): slabs, pencils and the exchange between them; rank 0 writes.
        if cli.print_plan {
            let plan = prep::dist::DistPrepPlan::new(reader.meta(), &opts, comm.size(), comm.rank())?;
            if comm.is_root() {
                println!("{plan}");
            }
            return Ok(());
        }
        let quiet = cli.quiet || !comm.is_root();
        let report = prep::dist::run(comm, reader.as_mut(), &opts, &output, quiet)?;
        let plan = PrepPlan::new(reader.meta(), &opts)?;
        return summary(&cli, &output, &plan, &report, comm.is_root(), note);
    }
    let plan = PrepPlan::new(reader.meta(), &opts)?;
    if cli.print_plan {
        println!("{plan}");
        if let (Some(note), false) = (note, cli.quiet) {
            eprintln!("{note}");
        }
        return Ok(());
    }
    let report = prep::run(reader.as_mut(), &plan, &output, cli.quiet)?;
    summary(&cli, &output, &plan, &report, true, note)
}

/// The run's summary on stderr (and the orientation note, said after success).
fn summary(
    cli: &Cli,
    output: &std::path::Path,
    plan: &PrepPlan,
    report: &prep::PrepReport,
    root: bool,
    note: Option<&str>,
) -> Result<()> {
    if !root {
        return Ok(());
    }
    if report.nonfinite_replaced > 0 {
        eprintln!("fv-prep: warning: replaced {} non-finite voxels by 0", report.nonfinite_replaced);
    }
    if let (Some(note), false) = (note, cli.quiet) {
        eprintln!("{note}");
    }
    if !cli.quiet {
        let s = report.seconds;
        eprintln!(
            "fv-prep: wrote {} ({}, {:?} → {:?}, tiles ×{:.2} compression) in {:.2}s \
             (scan {:.2}s, x·y {:.2}s, z {:.2}s, verify {:.2}s)",
            output.display(),
            util::format_bytes(report.bytes_written),
            plan.dims_orig,
            plan.dims,
            report.compression_ratio(),
            s.iter().sum::<f64>(),
            s[0],
            s[1],
            s[2],
            s[3]
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    fv::util::tune_allocator();
    fv::interrupt::install();
    let comm = match fv::dist::init("fv-prep") {
        Ok(c) => c,
        Err(e) => {
            eprintln!("fv-prep: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    match run(&comm) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => ExitCode::from(comm.fail("fv-prep", &e)),
    }
}
