//! Fuzzes the `.fvs` header decoder on raw bytes, and `Fvs::open` + `verify_all` + one `read_box` on
//! the same bytes written to a file: any input must give Ok or a typed error, never a panic, an
//! abort from a huge allocation, or a fault.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = fv::store::header::decode_header(Path::new("fuzz.fvs"), data);
    let path = std::env::temp_dir().join(format!("fv-fuzz-{}.fvs", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Ok(f) = fv::store::Fvs::open(&path) {
        let _ = f.verify_all();
        let h = f.header().half_dims();
        // A small corner box: the file is valid enough to open, so reading must not panic either.
        let hi = [h[0].min(4), h[1].min(4), h[2].min(4)];
        let mut out = vec![fv::C32::new(0.0, 0.0); hi[0] * hi[1] * hi[2]];
        let _ = f.read_box([0; 3], hi, &mut out);
    }
});
