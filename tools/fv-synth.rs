//! fv-synth: writes synthetic test volumes as NRRD. Consumes a kind, sizes, seed and voxel type;
//! produces a standard NRRD0004 file (raw, little endian, `space directions` + `space origin`)
//! written plane by plane through an atomic temporary file, so memory stays at one plane and an
//! error or interrupt never leaves a partial output. The values come from `fv::synth`, the same
//! functions the renderer's `--analytic` path evaluates.

use clap::{Parser, ValueEnum};
use fv::synth::{self, Field};
use fv::util::AtomicFile;
use fv::volume::Dtype;
use fv::{Error, Result};
use rayon::prelude::*;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Kind {
    /// ρ_ml on 41³, spacing 0.05, x,y,z ∈ [−1, 1] (float32).
    MarschnerLobb,
    /// ρ_ml on 41×41×80 (z ∈ [−2.95, 1]), periodic along z (float32).
    MarschnerLobbExt,
    /// Random periodic sinusoids, exactly band-limited for the given sizes (default 64³).
    Bandlimited,
    /// CT-like head phantom (needs --dims).
    Phantom,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum OutType {
    U8,
    U16,
    I16,
    F32,
}

impl OutType {
    fn dtype(self) -> Dtype {
        match self {
            OutType::U8 => Dtype::U8,
            OutType::U16 => Dtype::U16,
            OutType::I16 => Dtype::I16,
            OutType::F32 => Dtype::F32,
        }
    }
}

/// Write a synthetic volume as NRRD.
///
/// Integer types: band-limited values v ∈ [0,1] are stored as round(255v) (u8), round(65535v)
/// (u16), round(65535v) − 32768 (i16); phantom values as is (u16), minus 1024 (i16, Hounsfield
/// units) or round(v/16) (u8).
#[derive(Parser, Debug)]
#[command(
    name = "fv-synth",
    version,
    after_help = "Examples:
  fv-synth marschner-lobb -o ml.nrrd
  fv-synth bandlimited --dims 64,48,40 --seed 7 -o bl.nrrd
  fv-synth phantom --dims 256,256,200 --dtype i16 -o head.nrrd
  fv-synth bandlimited --dims 32 --dtype u8 -q -o small.nrrd"
)]
struct Cli {
    /// What to generate.
    #[arg(value_enum)]
    kind: Kind,
    /// Output NRRD file.
    #[arg(short, long, value_name = "OUT.nrrd")]
    output: PathBuf,
    /// Sizes X,Y,Z (or N for N³). Fixed for the Marschner–Lobb kinds; required for phantom.
    #[arg(long, value_name = "X,Y,Z")]
    dims: Option<String>,
    /// Seed of the random terms (bandlimited) and of the noise and jitter (phantom).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Voxel type (default: f32, phantom u16).
    #[arg(long, value_enum)]
    dtype: Option<OutType>,
    /// No progress bar.
    #[arg(short, long)]
    quiet: bool,
}

fn parse_dims(s: &str) -> Result<[usize; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let parse = |t: &str| -> Result<usize> {
        match t.parse::<usize>() {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(Error::usage(format!("--dims {s}: each size must be a positive integer, found '{t}'"))),
        }
    };
    match parts.as_slice() {
        [n] => {
            let n = parse(n)?;
            Ok([n, n, n])
        }
        [x, y, z] => Ok([parse(x)?, parse(y)?, parse(z)?]),
        _ => Err(Error::usage(format!("--dims {s}: expected X,Y,Z (or N for N³)"))),
    }
}

/// The validated configuration that alone reaches the generator.
enum Source {
    Field(Box<dyn Field>),
    Phantom(synth::Phantom),
}

struct Config {
    kind: Kind,
    source: Source,
    dims: [usize; 3],
    dtype: Dtype,
    spacing: [f64; 3],
    origin: [f64; 3],
    output: PathBuf,
    seed: u64,
    quiet: bool,
}

fn config(cli: Cli) -> Result<Config> {
    let name = cli.kind.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default();
    let dims = cli.dims.as_deref().map(parse_dims).transpose()?;
    let (source, dtype) = match cli.kind {
        Kind::MarschnerLobb | Kind::MarschnerLobbExt => {
            let field: Box<dyn Field> = if cli.kind == Kind::MarschnerLobb {
                Box::new(synth::MarschnerLobb)
            } else {
                Box::new(synth::MarschnerLobbExt)
            };
            let [x, y, z] = field.dims();
            if dims.is_some() {
                return Err(Error::usage(format!(
                    "--dims cannot be used with {name}: its size is fixed at {x}x{y}x{z}"
                )));
            }
            if cli.dtype.is_some_and(|t| t != OutType::F32) {
                return Err(Error::usage(format!(
                    "{name} is always written as f32 (it is the exact-function ground truth)"
                )));
            }
            (Source::Field(field), Dtype::F32)
        }
        Kind::Bandlimited => {
            let d = dims.unwrap_or([64, 64, 64]);
            (
                Source::Field(Box::new(synth::Bandlimited::new(d, cli.seed))),
                cli.dtype.map_or(Dtype::F32, OutType::dtype),
            )
        }
        Kind::Phantom => {
            let d = dims.ok_or_else(|| Error::usage("phantom needs --dims X,Y,Z"))?;
            (Source::Phantom(synth::Phantom::new(d, cli.seed)), cli.dtype.map_or(Dtype::U16, OutType::dtype))
        }
    };
    let (dims, spacing, origin) = match &source {
        Source::Field(f) => (f.dims(), f.spacing(), f.origin()),
        Source::Phantom(p) => (p.dims(), p.spacing(), [0.0; 3]),
    };
    // Checked sizes before any allocation; one plane must be addressable.
    fv::volume::io::volume_sizes(&cli.output, dims.map(|d| d as u64), dtype)
        .map_err(|e| Error::usage(e.to_string()))?;
    Ok(Config {
        kind: cli.kind,
        source,
        dims,
        dtype,
        spacing,
        origin,
        output: cli.output,
        seed: cli.seed,
        quiet: cli.quiet,
    })
}

fn encode(dtype: Dtype, v: f64, out: &mut Vec<u8>) {
    match dtype {
        Dtype::U8 => out.push(v as u8),
        Dtype::U16 => out.extend_from_slice(&(v as u16).to_le_bytes()),
        Dtype::I16 => out.extend_from_slice(&(v as i16).to_le_bytes()),
        Dtype::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
        // Not offered on the command line; kept total for completeness.
        Dtype::I8 => out.push(v as i8 as u8),
        Dtype::U32 => out.extend_from_slice(&(v as u32).to_le_bytes()),
        Dtype::I32 => out.extend_from_slice(&(v as i32).to_le_bytes()),
        Dtype::F64 => out.extend_from_slice(&v.to_le_bytes()),
    }
}

fn run(cli: Cli) -> Result<()> {
    fv::interrupt::install();
    let cfg = config(cli)?;
    let [nx, ny, nz] = cfg.dims;
    let kind = cfg.kind.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default();
    let comments = vec![format!(
        "written by fv-synth {}: {kind}, seed {}, {nx}x{ny}x{nz} {}",
        env!("CARGO_PKG_VERSION"),
        cfg.seed,
        cfg.dtype.name()
    )];
    let header = fv::volume::nrrd::write_header(cfg.dims, cfg.dtype, cfg.spacing, cfg.origin, &comments);
    let target = cfg.output.clone();
    let mut file = AtomicFile::create(&target)?;
    file.write_all(header.as_bytes()).map_err(|e| Error::io(&target, e))?;
    let mut plane = vec![0f32; nx * ny];
    let mut wide = if matches!(cfg.source, Source::Field(_)) && cfg.dtype != Dtype::F32 {
        vec![0f64; nx * ny]
    } else {
        Vec::new()
    };
    let mut bytes = Vec::with_capacity(nx * ny * cfg.dtype.size());
    let pb = fv::util::progress(nz as u64, "fv-synth", cfg.quiet);
    for z in 0..nz {
        fv::interrupt::check()?;
        bytes.clear();
        match &cfg.source {
            Source::Field(f) => {
                synth::sample_plane(f.as_ref(), z, &mut plane);
                if cfg.dtype == Dtype::F32 {
                    plane.iter().for_each(|&v| encode(Dtype::F32, v as f64, &mut bytes));
                } else {
                    // Quantise from f64, not from the f32 plane, so the mapping is the documented one.
                    wide.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
                        for (i, w) in row.iter_mut().enumerate() {
                            *w = synth::store_unit(f.value([i as f64, j as f64, z as f64]), cfg.dtype);
                        }
                    });
                    wide.iter().for_each(|&v| encode(cfg.dtype, v, &mut bytes));
                }
            }
            Source::Phantom(p) => {
                p.plane(z, &mut plane);
                plane.iter().for_each(|&v| encode(cfg.dtype, synth::store_phantom(v, cfg.dtype), &mut bytes));
            }
        }
        file.write_all(&bytes).map_err(|e| Error::io(&target, e))?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    // The temporary file is created private (0600); the output is an ordinary data file.
    {
        use std::os::unix::fs::PermissionsExt;
        file.file().set_permissions(std::fs::Permissions::from_mode(0o644)).map_err(|e| Error::io(&target, e))?;
    }
    file.commit()
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fv-synth: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
