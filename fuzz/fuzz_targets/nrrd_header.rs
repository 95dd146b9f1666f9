//! Fuzzes the NRRD header parser (`volume::nrrd::parse_header`, which reads a file) and the reader
//! built on it: bytes are written to a file; parsing, opening and reading the first plane (when it is
//! small) must give Ok or a typed error, never a panic or an allocation from an unchecked size.
#![no_main]

use fv::volume::PlaneReader;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("fv-fuzz-{}.nrrd", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let _ = fv::volume::nrrd::parse_header(&path);
    if let Ok(mut r) = fv::volume::NrrdReader::open(&path) {
        let d = r.meta().dims;
        if d[0].saturating_mul(d[1]) <= 1 << 16 {
            let mut plane = vec![0f32; d[0] * d[1]];
            let _ = r.read_plane(0, &mut plane);
            let _ = r.read_plane(d[2] - 1, &mut plane);
        }
    }
});
