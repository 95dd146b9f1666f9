//! Shared helpers for the render integration tests: an in-memory volume, prep into a temp dir.
#![allow(dead_code)]

use fv::prep::{PrepOptions, PrepPlan};
use fv::synth::Field;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use std::path::{Path, PathBuf};

pub struct MemVolume {
    pub meta: VolumeMeta,
    pub data: Vec<f32>,
}

impl PlaneReader for MemVolume {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        let n = self.meta.dims[0] * self.meta.dims[1];
        out.copy_from_slice(&self.data[z * n..(z + 1) * n]);
        Ok(())
    }
}

pub fn sample(field: &dyn Field) -> MemVolume {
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

pub fn prep(vol: &mut MemVolume, border: usize, out: &Path) {
    let opts = PrepOptions { border, ..Default::default() };
    let plan = PrepPlan::new(&vol.meta, &opts).expect("prep plan");
    fv::prep::run(vol, &plan, out, true).expect("prep run");
}
