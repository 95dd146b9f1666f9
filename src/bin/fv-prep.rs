//! fv-prep: converts a volume into an `.fvs` half-spectrum file for fv-render. Thin: parses the
//! arguments, validates them into `RawOptions` + `PrepOptions`, plans, runs, reports.

use clap::Parser;
use fv::prep::{self, NonFinite, PrepOptions, PrepPlan};
use fv::spectral::Window;
use fv::volume::{self, Dtype, RawOptions};
use fv::{util, Error, Result};
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  fv-prep head.nrrd -o head.fvs
  fv-prep ct.raw --raw-dims 512,512,300 --raw-dtype u16 --raw-spacing 0.5,0.5,1 -o ct.fvs --mem 256M
  fv-prep mri.nhdr -o mri.fvs --window hamming --border 2 --compress 3 --threads 2
  fv-prep big.nrrd -o big.fvs --scratch /fast/tmp --print-plan";

#[derive(Parser, Debug)]
#[command(
    name = "fv-prep",
    version,
    about = "Precompute the 3D half-spectrum (.fvs) of a volume for Fourier-domain rendering, out of core",
    after_help = EXAMPLES
)]
struct Cli {
    /// Input volume (NRRD .nrrd/.nhdr, or headerless raw with --raw-dims)
    input: PathBuf,
    /// Output .fvs file (written atomically)
    #[arg(short = 'o', long = "output", value_name = "OUT.fvs")]
    output: PathBuf,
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
    /// Zero border added on every side of every axis (voxels)
    #[arg(long, value_name = "N", default_value_t = 1)]
    border: usize,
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
        return Err(Error::usage(format!(
            "{flag} '{s}': expected three comma-separated values"
        )));
    }
    let mut v = Vec::with_capacity(3);
    for p in parts {
        v.push(
            p.parse::<T>()
                .map_err(|_| Error::usage(format!("{flag} '{s}': '{p}' is not a valid number")))?,
        );
    }
    let mut it = v.into_iter();
    Ok([
        it.next().expect("3"),
        it.next().expect("3"),
        it.next().expect("3"),
    ])
}

fn parse_dtype(s: &str) -> Result<Dtype> {
    (0..8)
        .filter_map(Dtype::from_code)
        .find(|d| d.name() == s.to_ascii_lowercase())
        .ok_or_else(|| {
            Error::usage(format!(
                "--raw-dtype '{s}': expected u8, i8, u16, i16, u32, i32, f32 or f64"
            ))
        })
}

/// Turns raw CLI arguments into validated reader and prep options.
fn config(cli: &Cli) -> Result<(RawOptions, PrepOptions)> {
    let mut raw = RawOptions::default();
    if let Some(d) = &cli.raw_dims {
        let dims = parse_list::<usize>("--raw-dims", d)?;
        if dims.contains(&0) {
            return Err(Error::usage(format!(
                "--raw-dims '{d}': extents must be positive"
            )));
        }
        raw.dims = Some(dims);
        let t = cli
            .raw_dtype
            .as_deref()
            .ok_or_else(|| Error::usage("--raw-dims needs --raw-dtype"))?;
        raw.dtype = Some(parse_dtype(t)?);
    } else if cli.raw_dtype.is_some() || cli.raw_spacing.is_some() || cli.raw_header_bytes != 0 {
        return Err(Error::usage(
            "--raw-dtype, --raw-spacing and --raw-header-bytes need --raw-dims",
        ));
    }
    if let Some(s) = &cli.raw_spacing {
        let sp = parse_list::<f64>("--raw-spacing", s)?;
        if sp.iter().any(|&x| !(x.is_finite() && x > 0.0)) {
            return Err(Error::usage(format!(
                "--raw-spacing '{s}': spacings must be positive"
            )));
        }
        raw.spacing = Some(sp);
    }
    raw.big_endian = match cli.raw_endian.to_ascii_lowercase().as_str() {
        "little" => false,
        "big" => true,
        e => {
            return Err(Error::usage(format!(
                "--raw-endian '{e}': expected little or big"
            )))
        }
    };
    raw.header_bytes = cli.raw_header_bytes;
    let window = match cli.window.to_ascii_lowercase().as_str() {
        "none" => Window::None,
        "hamming" => Window::Hamming,
        "hann" | "hanning" => Window::Hann,
        w => {
            return Err(Error::usage(format!(
                "--window '{w}': expected none, hamming or hann"
            )))
        }
    };
    let nonfinite = match cli.nonfinite.to_ascii_lowercase().as_str() {
        "error" => NonFinite::Error,
        "zero" => NonFinite::Zero,
        n => {
            return Err(Error::usage(format!(
                "--nonfinite '{n}': expected error or zero"
            )))
        }
    };
    if cli.compress > 22 {
        return Err(Error::usage(format!(
            "--compress {}: zstd levels are 1..=22 (0 = off)",
            cli.compress
        )));
    }
    if let Some(d) = &cli.scratch {
        if !d.is_dir() {
            return Err(Error::usage(format!(
                "--scratch {}: not a directory",
                d.display()
            )));
        }
    }
    let opts = PrepOptions {
        border: cli.border,
        window,
        compression: cli.compress,
        mem: util::parse_size(&cli.mem)?,
        threads: cli.threads,
        nonfinite,
        scratch_dir: cli.scratch.clone(),
        ..Default::default()
    };
    Ok((raw, opts))
}

fn run() -> Result<()> {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                return Ok(());
            }
            // clap's message spans several lines; keep its substance on one line.
            let msg = e.to_string();
            let text: Vec<&str> = msg
                .lines()
                .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
                .map(|l| l.trim().trim_start_matches("error: "))
                .filter(|l| !l.is_empty())
                .collect();
            return Err(Error::usage(format!("{} (see --help)", text.join(" "))));
        }
    };
    let (raw, opts) = config(&cli)?;
    let mut reader = volume::open(&cli.input, &raw)?;
    let plan = PrepPlan::new(reader.meta(), &opts)?;
    if cli.print_plan {
        println!("{plan}");
        return Ok(());
    }
    let report = prep::run(reader.as_mut(), &plan, &cli.output, cli.quiet)?;
    if report.nonfinite_replaced > 0 {
        eprintln!(
            "fv-prep: warning: replaced {} non-finite voxels by 0",
            report.nonfinite_replaced
        );
    }
    if !cli.quiet {
        let s = report.seconds;
        eprintln!(
            "fv-prep: wrote {} ({}, {:?} → {:?}, tiles ×{:.2} compression) in {:.2}s \
             (scan {:.2}s, x·y {:.2}s, z {:.2}s, verify {:.2}s)",
            cli.output.display(),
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
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fv-prep: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
