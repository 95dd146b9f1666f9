//! Fuzzes the transfer-function JSON parser; a parsed function is also evaluated and tabulated, so
//! that accepted control points can never make `eval` or `lut` panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(tf) = fv::render::tf::TransferFunction::from_json_str(text) {
        for v in [f32::NEG_INFINITY, -1e30, -1.0, 0.0, 0.5, 1.0, 1e30, f32::INFINITY, f32::NAN] {
            let _ = tf.eval(v);
        }
        let _ = tf.lut(0.0, 1.0, 64);
        let _ = tf.lut(-1.0, -1.0, 2);
    }
});
