//! `--analytic NAME`: the exact functions of `synth` as render inputs (the ground truth of the
//! quality benchmarks), looked up by name.

use crate::synth::{Bandlimited, Field, MarschnerLobb, MarschnerLobbExt};
use crate::{Error, Result};

/// `marschner-lobb`, `marschner-lobb-ext`, or `bandlimited:X,Y,Z:SEED`.
pub fn by_name(name: &str) -> Result<Box<dyn Field>> {
    match name {
        "marschner-lobb" => Ok(Box::new(MarschnerLobb)),
        "marschner-lobb-ext" => Ok(Box::new(MarschnerLobbExt)),
        n if n.starts_with("bandlimited:") => {
            let parts: Vec<&str> = n.split(':').collect();
            let bad = || Error::usage(format!("--analytic {n}: expected bandlimited:X,Y,Z:SEED"));
            if parts.len() != 3 {
                return Err(bad());
            }
            let d: Vec<usize> = parts[1]
                .split(',')
                .map(|t| t.trim().parse::<usize>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| bad())?;
            if d.len() != 3 || d.iter().any(|&v| v == 0 || v > 1 << 14) {
                return Err(bad());
            }
            let seed: u64 = parts[2].trim().parse().map_err(|_| bad())?;
            Ok(Box::new(Bandlimited::new([d[0], d[1], d[2]], seed)))
        }
        _ => Err(Error::usage(format!(
            "--analytic {name}: expected marschner-lobb, marschner-lobb-ext or bandlimited:X,Y,Z:SEED"
        ))),
    }
}

/// Min and max of the field over its voxel grid (what fv-prep would record as the value range).
pub fn value_range(field: &dyn Field) -> [f64; 2] {
    let d = field.dims();
    let mut r = [f64::INFINITY, f64::NEG_INFINITY];
    for k in 0..d[2] {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let v = field.value([i as f64, j as f64, k as f64]);
                r[0] = r[0].min(v);
                r[1] = r[1].max(v);
            }
        }
    }
    r
}
