//! Shared helpers for the render integration tests: an in-memory volume, prep into a temp dir.
#![allow(dead_code)]

use fv::prep::{PrepOptions, PrepPlan};
use fv::synth::Field;
use std::path::Path;

pub use fv::volume::mem::MemVolume;

pub fn sample(field: &dyn Field) -> MemVolume {
    MemVolume::from_field(field)
}

pub fn prep(vol: &mut MemVolume, border: usize, out: &Path) {
    let opts = PrepOptions { border, ..Default::default() };
    let plan = PrepPlan::new(&vol.meta, &opts).expect("prep plan");
    fv::prep::run(vol, &plan, out, true).expect("prep run");
}

pub mod raycast;
