//! A volume held in memory (x fastest), as a [`PlaneReader`]: for tests, benchmarks and tools
//! that synthesise small volumes and prepare them without a file.

use super::meta::{Dtype, PlaneReader, VolumeMeta};
use crate::synth::Field;
use crate::{Error, Result};
use std::path::PathBuf;

pub struct MemVolume {
    pub meta: VolumeMeta,
    pub data: Vec<f32>,
}

impl MemVolume {
    /// Samples `field` at its integer voxels, as f32 (what fv-synth writes).
    pub fn from_field(field: &dyn Field) -> MemVolume {
        let d = field.dims();
        let mut data = Vec::with_capacity(d[0] * d[1] * d[2]);
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    data.push(field.value([i as f64, j as f64, k as f64]) as f32);
                }
            }
        }
        MemVolume {
            meta: VolumeMeta { dims: d, spacing: field.spacing(), dtype: Dtype::F32, source: PathBuf::from("memory") },
            data,
        }
    }
}

impl PlaneReader for MemVolume {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        let n = self.meta.dims[0] * self.meta.dims[1];
        if z >= self.meta.dims[2] || out.len() != n || self.data.len() < (z + 1) * n {
            return Err(Error::usage(format!("MemVolume: bad plane {z} or buffer of {} for {n}", out.len())));
        }
        out.copy_from_slice(&self.data[z * n..(z + 1) * n]);
        Ok(())
    }
}
