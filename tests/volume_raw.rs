//! Headerless raw reader: every dtype and byte order, header offsets, and refusal of bad input.

use fv::volume::{Dtype, PlaneReader, RawOptions, RawReader};
use fv::Error;
use std::path::Path;

/// The reader `fv::volume::open` gives for `path` (raw when `raw.dims` is set).
fn open(path: &std::path::Path, raw: &RawOptions) -> fv::Result<Box<dyn PlaneReader>> {
    let opts = fv::volume::OpenOptions { raw: raw.clone(), ..Default::default() };
    fv::volume::open(path, &opts).map(|o| o.reader)
}

fn opts(dims: [usize; 3], dtype: Dtype) -> RawOptions {
    RawOptions { dims: Some(dims), dtype: Some(dtype), ..Default::default() }
}

/// Value of voxel n in the test pattern, representable in every dtype (|v| < 128).
fn pattern(n: usize) -> f64 {
    ((n * 37) % 251) as f64 / 2.0 - 60.0
}

fn encode(dtype: Dtype, big: bool, v: f64) -> Vec<u8> {
    macro_rules! e {
        ($x:expr) => {
            if big {
                $x.to_be_bytes().to_vec()
            } else {
                $x.to_le_bytes().to_vec()
            }
        };
    }
    let iv = v.floor();
    match dtype {
        Dtype::U8 => vec![(iv + 60.0) as u8],
        Dtype::I8 => vec![iv as i8 as u8],
        Dtype::U16 => e!((iv + 60.0) as u16 * 200),
        Dtype::I16 => e!(iv as i16 * 200),
        Dtype::U32 => e!((iv + 60.0) as u32 * 30_000_000),
        Dtype::I32 => e!(iv as i32 * 10_000_000),
        Dtype::F32 => e!(v as f32),
        Dtype::F64 => e!(v),
    }
}

fn expected(dtype: Dtype, v: f64) -> f32 {
    let iv = v.floor();
    match dtype {
        Dtype::U8 => (iv + 60.0) as f32,
        Dtype::I8 => iv as f32,
        Dtype::U16 => ((iv + 60.0) * 200.0) as f32,
        Dtype::I16 => (iv * 200.0) as f32,
        Dtype::U32 => ((iv + 60.0) * 30_000_000.0) as f32,
        Dtype::I32 => (iv * 10_000_000.0) as f32,
        Dtype::F32 => v as f32,
        Dtype::F64 => v as f32,
    }
}

const ALL: [Dtype; 8] = [Dtype::U8, Dtype::I8, Dtype::U16, Dtype::I16, Dtype::U32, Dtype::I32, Dtype::F32, Dtype::F64];

#[test]
fn every_dtype_and_endian_any_plane_order() {
    let dir = tempfile::tempdir().unwrap();
    let dims = [5, 3, 4];
    for dtype in ALL {
        for big in [false, true] {
            for header in [0u64, 7] {
                let p = dir.path().join(format!("v-{}-{big}-{header}.raw", dtype.name()));
                let mut bytes = vec![0xAAu8; header as usize];
                for n in 0..60 {
                    bytes.extend(encode(dtype, big, pattern(n)));
                }
                std::fs::write(&p, &bytes).unwrap();
                let o = RawOptions {
                    big_endian: big,
                    header_bytes: header,
                    spacing: Some([0.5, 1.0, 2.5]),
                    ..opts(dims, dtype)
                };
                let mut r = open(&p, &o).unwrap();
                assert_eq!(r.meta().dims, dims);
                assert_eq!(r.meta().dtype, dtype);
                assert_eq!(r.meta().spacing, [0.5, 1.0, 2.5]);
                let mut plane = vec![0f32; 15];
                for z in [3usize, 0, 2, 1, 3] {
                    r.read_plane(z, &mut plane).unwrap();
                    for (i, &v) in plane.iter().enumerate() {
                        assert_eq!(v, expected(dtype, pattern(z * 15 + i)), "{dtype:?} big={big} z={z} i={i}");
                    }
                }
            }
        }
    }
}

#[test]
fn default_spacing_is_one() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.raw");
    std::fs::write(&p, [1u8, 2, 3, 4]).unwrap();
    let r = RawReader::open(&p, &opts([2, 2, 1], Dtype::U8)).unwrap();
    assert_eq!(r.meta().spacing, [1.0, 1.0, 1.0]);
}

#[test]
fn wrong_length_names_expected_and_found() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("short.raw");
    std::fs::write(&p, vec![0u8; 1_000_000]).unwrap();
    let e = RawReader::open(&p, &opts([512, 512, 256], Dtype::U16)).err().unwrap();
    let msg = e.to_string();
    assert!(matches!(e, Error::Invalid { .. }), "{msg}");
    assert!(msg.contains("expected 134217728 bytes of u16 data after the header, found 1000000"), "{msg}");
    // One byte too long is as wrong as too short.
    std::fs::write(&p, vec![0u8; 9]).unwrap();
    let e = RawReader::open(&p, &opts([2, 2, 2], Dtype::U8)).err().unwrap();
    assert!(e.to_string().contains("expected 8 bytes of u8 data after the header, found 9"), "{e}");
    // Header longer than the file.
    let o = RawOptions { header_bytes: 100, ..opts([1, 1, 1], Dtype::U8) };
    let e = RawReader::open(&p, &o).err().unwrap();
    assert!(e.to_string().contains("shorter than the 100-byte header"), "{e}");
}

#[test]
fn bad_dims_and_options_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.raw");
    std::fs::write(&p, [0u8; 8]).unwrap();
    assert!(matches!(RawReader::open(&p, &opts([0, 2, 2], Dtype::U8)), Err(Error::Invalid { .. })));
    let huge = 1usize << 40;
    let e = RawReader::open(&p, &opts([huge, huge, huge], Dtype::U16)).err().unwrap();
    assert!(e.to_string().contains("overflows"), "{e}");
    let e = RawReader::open(&p, &RawOptions { dims: Some([2, 2, 2]), ..Default::default() }).err().unwrap();
    assert!(matches!(e, Error::Usage(_)), "{e}");
    for s in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let o = RawOptions { spacing: Some([1.0, s, 1.0]), ..opts([2, 2, 2], Dtype::U8) };
        assert!(matches!(RawReader::open(&p, &o), Err(Error::Invalid { .. })), "spacing {s}");
    }
    // Plane requests out of range or with a wrong buffer are errors, not panics.
    let mut r = RawReader::open(&p, &opts([2, 2, 2], Dtype::U8)).unwrap();
    let mut buf = vec![0f32; 4];
    assert!(r.read_plane(2, &mut buf).is_err());
    assert!(r.read_plane(0, &mut buf[..3]).is_err());
    assert!(r.read_plane(1, &mut buf).is_ok());
}

#[test]
fn directory_fifo_and_missing_file_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let e = RawReader::open(dir.path(), &opts([1, 1, 1], Dtype::U8)).err().unwrap();
    assert!(e.to_string().contains("is a directory"), "{e}");
    let fifo = dir.path().join("pipe");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    // Must not block waiting for a writer.
    let e = RawReader::open(&fifo, &opts([1, 1, 1], Dtype::U8)).err().unwrap();
    assert!(e.to_string().contains("FIFO"), "{e}");
    let e = open(&fifo, &RawOptions::default()).err().unwrap();
    assert!(e.to_string().contains("FIFO"), "{e}");
    let e = RawReader::open(Path::new("/nonexistent/fv.raw"), &opts([1, 1, 1], Dtype::U8)).err().unwrap();
    assert!(matches!(e, Error::Io { .. }), "{e}");
}

#[test]
fn ct_head_raw_matches_expected() {
    // `FV_DATA`, else `../shared/data` beside the repository (CI lays it there); missing = fail.
    let d = match std::env::var("FV_DATA") {
        Ok(d) => std::path::PathBuf::from(d),
        Err(_) => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    };
    let p = d.join("ct-head/ct-head.raw");
    assert!(p.is_file(), "shared data not found: {} (set FV_DATA to the shared/data folder)", p.display());
    let o = RawOptions { spacing: Some([0.9570312, 0.9570312, 1.5]), ..opts([256, 256, 108], Dtype::I16) };
    let mut r = open(&p, &o).unwrap();
    let mut plane = vec![0f32; 256 * 256];
    let (mut mn, mut mx, mut sum) = (f32::MAX, f32::MIN, 0f64);
    for z in 0..108 {
        r.read_plane(z, &mut plane).unwrap();
        for &v in &plane {
            mn = mn.min(v);
            mx = mx.max(v);
            sum += v as f64;
        }
    }
    assert_eq!((mn, mx, sum), (-1024.0, 2986.0, -4147325847.0));
}
