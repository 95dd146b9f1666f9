//! NRRD reader: the real CT head (detached raw and gzip) against expected.json, every header
//! feature we claim, and malformed headers that must give errors (never panics).

use fv::volume::nrrd::{parse_header, write_header, NrrdReader};
use fv::volume::{Dtype, PlaneReader, RawOptions};
use fv::Error;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The reader `fv::volume::open` gives for `path` (raw when `raw.dims` is set).
fn open(path: &std::path::Path, raw: &RawOptions) -> fv::Result<Box<dyn PlaneReader>> {
    let opts = fv::volume::OpenOptions { raw: raw.clone(), ..Default::default() };
    fv::volume::open(path, &opts).map(|o| o.reader)
}

/// The CT head of `shared/data`: `FV_DATA`, else `../shared/data` beside the repository (CI lays it
/// there). Missing data fail the test: a silent skip would pass without reading a byte.
fn data_dir() -> PathBuf {
    let d = match std::env::var("FV_DATA") {
        Ok(d) => PathBuf::from(d),
        Err(_) => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    };
    let d = d.join("ct-head");
    assert!(
        d.join("expected.json").is_file(),
        "shared data not found at {} (set FV_DATA to the shared/data folder)",
        d.display()
    );
    d
}

fn expected() -> (PathBuf, serde_json::Value) {
    let d = data_dir();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("expected.json")).unwrap()).unwrap();
    (d, v)
}

/// SHA-256 of all voxels as int16 LE, x fastest, read plane by plane in increasing z.
fn voxel_sha(r: &mut dyn PlaneReader) -> String {
    let [nx, ny, nz] = r.meta().dims;
    let mut plane = vec![0f32; nx * ny];
    let mut h = Sha256::new();
    for z in 0..nz {
        r.read_plane(z, &mut plane).unwrap();
        let mut bytes = Vec::with_capacity(plane.len() * 2);
        for &v in &plane {
            assert_eq!(v, v.round());
            bytes.extend_from_slice(&(v as i16).to_le_bytes());
        }
        h.update(&bytes);
    }
    format!("{:x}", h.finalize())
}

fn check_ct(file: &str) {
    let (d, exp) = expected();
    let mut r = open(&d.join(file), &RawOptions::default()).unwrap();
    assert_eq!(r.meta().dims, [256, 256, 108]);
    assert_eq!(r.meta().dtype, Dtype::I16);
    let tol = exp["spacing_tolerance_relative"].as_f64().unwrap();
    for a in 0..3 {
        let want = exp["spacing"][a].as_f64().unwrap();
        assert!((r.meta().spacing[a] - want).abs() <= tol * want, "{file} axis {a}: {:?}", r.meta().spacing);
    }
    assert_eq!(voxel_sha(r.as_mut()), exp["voxels_sha256"].as_str().unwrap(), "{file}");
    // Out-of-order planes (a backwards request reopens a gzip stream) against slice_sha256.
    let mut plane = vec![0f32; 256 * 256];
    for z in [107usize, 3, 50, 2, 2, 106] {
        r.read_plane(z, &mut plane).unwrap();
        let bytes: Vec<u8> = plane.iter().flat_map(|&v| (v as i16).to_le_bytes()).collect();
        let got = format!("{:x}", Sha256::digest(&bytes));
        assert_eq!(got, exp["slice_sha256"][z].as_str().unwrap(), "{file} z={z}");
    }
}

#[test]
fn ct_head_detached_raw() {
    check_ct("ct-head.nhdr");
}

#[test]
fn ct_head_gzip() {
    check_ct("ct-head.nrrd");
    let d = data_dir();
    let h = parse_header(&d.join("ct-head.nrrd")).unwrap();
    let dirs = h.space_directions.unwrap();
    assert_eq!(dirs[0], [0.9570312, 0.0, 0.0]);
    assert_eq!(dirs[2], [0.0, 0.0, 1.5]);
    assert_eq!(h.space_origin, Some([0.0, 0.0, 0.0]));
}

/// Test volume: 3x2x4 values n·3 − 20 for voxel n.
fn vals() -> Vec<i16> {
    (0..24).map(|n| n as i16 * 3 - 20).collect()
}

fn bytes_i16(big: bool) -> Vec<u8> {
    vals().iter().flat_map(|v| if big { v.to_be_bytes() } else { v.to_le_bytes() }).collect()
}

fn gz(data: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

fn read_all(r: &mut dyn PlaneReader) -> Vec<f32> {
    let [nx, ny, nz] = r.meta().dims;
    let mut out = vec![0f32; nx * ny * nz];
    for z in 0..nz {
        r.read_plane(z, &mut out[z * nx * ny..(z + 1) * nx * ny]).unwrap();
    }
    out
}

fn want() -> Vec<f32> {
    vals().iter().map(|&v| v as f32).collect()
}

const H: &str = "type: short\ndimension: 3\nsizes: 3 2 4\n";

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn attached_raw_gzip_endian_and_versions() {
    let dir = tempfile::tempdir().unwrap();
    for v in 1..=5 {
        for big in [false, true] {
            let endian = if big { "big" } else { "little" };
            let mut f = format!("NRRD000{v}\n# comment\n{H}endian: {endian}\nencoding: raw\nspacings: 0.5 -2 3\n\n")
                .into_bytes();
            f.extend(bytes_i16(big));
            let p = write(dir.path(), "a.nrrd", &f);
            let mut r = open(&p, &RawOptions::default()).unwrap();
            assert_eq!(r.meta().spacing, [0.5, 2.0, 3.0]);
            assert_eq!(read_all(r.as_mut()), want());
            let mut f = format!("NRRD000{v}\n{H}endian: {endian}\nencoding: gz\n\n").into_bytes();
            f.extend(gz(&bytes_i16(big)));
            let p = write(dir.path(), "g.nrrd", &f);
            let mut r = open(&p, &RawOptions::default()).unwrap();
            assert_eq!(r.meta().spacing, [1.0, 1.0, 1.0]);
            assert_eq!(read_all(r.as_mut()), want());
        }
    }
}

#[test]
fn detached_skips_and_directions() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("d");
    std::fs::create_dir(&sub).unwrap();
    // Line skip then byte skip on a detached raw file, with relative path and CRLF header lines.
    let mut data = b"first line\nsecond\n1234".to_vec();
    data.extend(bytes_i16(false));
    write(&sub, "vol.bin", &data);
    let hdr = format!(
        "NRRD0005\r\n{H}endian: little\r\nencoding: raw\r\ndata file: d/vol.bin\r\nline skip: 2\r\nbyte skip: 4\r\nspace dimension: 3\r\nspace directions: (0,2,0) (3, 4, 0) (0,0,-0.5)\r\nkey:=value: ignored\r\n"
    );
    let p = write(dir.path(), "v.nhdr", hdr.as_bytes());
    let mut r = NrrdReader::open(&p).unwrap();
    assert_eq!(r.meta().spacing, [2.0, 5.0, 0.5]);
    assert_eq!(r.meta().source, p);
    assert_eq!(read_all(&mut r), want());

    // byte skip -1: data are the last bytes of the file.
    let mut data = vec![7u8; 13];
    data.extend(bytes_i16(true));
    write(&sub, "tail.bin", &data);
    let hdr = format!("NRRD0004\n{H}endian: big\nencoding: raw\ndatafile: d/tail.bin\nbyte skip: -1\n");
    let p = write(dir.path(), "t.nhdr", hdr.as_bytes());
    assert_eq!(read_all(open(&p, &RawOptions::default()).unwrap().as_mut()), want());

    // Gzip with byte skip applied to the decompressed stream, read backwards.
    let mut inner = vec![9u8; 5];
    inner.extend(bytes_i16(false));
    write(&sub, "z.gz", &gz(&inner));
    let hdr = format!("NRRD0004\n{H}endian: little\nencoding: gzip\ndata file: d/z.gz\nbyte skip: 5\n");
    let p = write(dir.path(), "z.nhdr", hdr.as_bytes());
    let mut r = open(&p, &RawOptions::default()).unwrap();
    let mut plane = vec![0f32; 6];
    let w = want();
    for z in [3usize, 1, 0, 2, 2, 3] {
        r.read_plane(z, &mut plane).unwrap();
        assert_eq!(plane, w[z * 6..(z + 1) * 6], "z={z}");
    }

    // 4D with a leading size-1 axis.
    let mut f = b"NRRD0004\ntype: int16\ndimension: 4\nsizes: 1 3 2 4\nspace dimension: 3\nspace directions: none (1,0,0) (0,1,0) (0,0,2)\nendian: little\nencoding: raw\n\n".to_vec();
    f.extend(bytes_i16(false));
    let p = write(dir.path(), "4d.nrrd", &f);
    let mut r = open(&p, &RawOptions::default()).unwrap();
    assert_eq!((r.meta().dims, r.meta().spacing), ([3, 2, 4], [1.0, 1.0, 2.0]));
    assert_eq!(read_all(r.as_mut()), want());
}

#[test]
fn type_spellings() {
    let dir = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], Dtype)] = &[
        (&["signed char", "int8", "int8_t"], Dtype::I8),
        (&["uchar", "unsigned char", "uint8", "uint8_t"], Dtype::U8),
        (&["short", "short int", "signed short", "signed short int", "int16", "int16_t"], Dtype::I16),
        (&["ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"], Dtype::U16),
        (&["int", "signed int", "int32", "int32_t"], Dtype::I32),
        (&["uint", "unsigned int", "uint32", "uint32_t"], Dtype::U32),
        (&["float"], Dtype::F32),
        (&["double"], Dtype::F64),
    ];
    for (names, dt) in cases {
        for name in *names {
            let mut f = format!("NRRD0004\ntype: {name}\ndimension: 3\nsizes: 1 1 2\nendian: big\nencoding: raw\n\n")
                .into_bytes();
            f.extend(vec![0u8; 2 * dt.size()]);
            let p = write(dir.path(), "t.nrrd", &f);
            assert_eq!(parse_header(&p).unwrap().dtype, *dt, "{name}");
            assert!(open(&p, &RawOptions::default()).is_ok(), "{name}");
        }
    }
}

fn err_of(dir: &Path, content: &[u8]) -> Error {
    let p = write(dir, "bad.nrrd", content);
    match open(&p, &RawOptions::default()) {
        Ok(mut r) => {
            // Some damage only shows when the data are read.
            let [nx, ny, nz] = r.meta().dims;
            let mut buf = vec![0f32; nx * ny];
            for z in 0..nz {
                if let Err(e) = r.read_plane(z, &mut buf) {
                    return e;
                }
            }
            panic!("accepted: {}", String::from_utf8_lossy(content))
        }
        Err(e) => e,
    }
}

#[test]
fn malformed_headers_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = bytes_i16(false);
    let with = |h: &str, data: &[u8]| {
        let mut f = h.as_bytes().to_vec();
        f.extend_from_slice(data);
        f
    };
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (with("NRRD0004\ntype: short\ndimension: 3\nendian: little\nencoding: raw\n\n", &data), "no 'sizes'"),
        (with("NRRD0004\ntype: short\ndimension: 2\nsizes: 6 4\nendian: little\nencoding: raw\n\n", &data), "dimension 2"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 3 2\nendian: little\nencoding: raw\n\n", &data), "expected 3 sizes"),
        (with("NRRD0004\ntype: quaternion\ndimension: 3\nsizes: 3 2 4\nendian: little\nencoding: raw\n\n", &data), "unknown NRRD type"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\n\n"), &data[..40]), "expected 48 bytes of i16 data after the header, found 40"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\n\n"), &[data.clone(), vec![0]].concat()), "found 49"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: gzip\n\n"), &gz(&data)[..30]), "truncated"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: gzip\n\n"), &gz(&data[..40])), "expected 48"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: gzip\n\n"), &data), "gzip magic"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 10000 10000 100\nendian: little\nencoding: gzip\n\n", &gz(&data)), "can hold"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 100000 100000 100\nendian: little\nencoding: gzip\n\n", &gz(&data)), "implausibly large"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 1099511627776 1099511627776 1099511627776\nendian: little\nencoding: raw\n\n", &data), "overflows"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 3 0 4\nendian: little\nencoding: raw\n\n", &data), "positive"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 3 -2 4\nendian: little\nencoding: raw\n\n", &data), "sizes"),
        (with("NRRD0004\ntype: short\ndimension: 3\nsizes: 3 2 99999999999999999999999\nendian: little\nencoding: raw\n\n", &data), "sizes"),
        (with(&format!("NRRD0004\n{H}encoding: raw\n\n"), &data), "no 'endian'"),
        (with(&format!("NRRD0004\n{H}endian: little\n\n"), &data), "no 'encoding'"),
        (with(&format!("NRRD0004\n{H}endian: middle\nencoding: raw\n\n"), &data), "endian"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nspacings: 1 0 1\n\n"), &data), "spacing"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nspacings: 1 1\n\n"), &data), "spacings"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nspace directions: (1,0,0) (0,1,0)\n\n"), &data), "space directions"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nspace directions: (1,0,0) (0,1 (0,0,1)\n\n"), &data), "space directions"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nbyte skip: -5\n\n"), &data), "byte skip"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nline skip: 9\n\n"), &data), "line skip"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\ntype: short\n\n"), &data), "twice"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\n"), &[]), "no voxel data"),
        (with("NRRD0004\ntype: short\ndimension: 4\nsizes: 2 3 2 2\nendian: little\nencoding: raw\n\n", &data), "4D"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\ndata file: missing.raw\n"), &[]), "missing.raw"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\nthis line has no colon\n\n"), &data), "expected 'field: value'"),
        (with("NRRD0009\n", &data), "version 9"),
        (with("NRRD000\n", &data), "magic"),
        (with(&format!("NRRD0004\n{H}endian: little\nencoding: raw\n\n"), &[]), "found 0"),
        (vec![0xff, 0xfe, 0, 1], "unrecognised"),
    ];
    for (content, needle) in cases {
        let e = err_of(d, &content);
        assert!(
            e.to_string().contains(needle),
            "wanted '{needle}', got '{e}' for\n{}",
            String::from_utf8_lossy(&content)
        );
        assert!(!matches!(e, Error::Usage(_)), "{e}");
    }
}

#[test]
fn unsupported_features_name_themselves() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases: &[(&str, &str)] = &[
        ("encoding: ascii\n", "encoding 'ascii'"),
        ("encoding: bzip2\n", "encoding 'bzip2'"),
        ("encoding: hex\n", "encoding 'hex'"),
        ("encoding: raw\ndata file: LIST\n", "LIST"),
        ("encoding: raw\ndata file: slice%03d.raw 0 3 1\n", "multi-file"),
    ];
    for (tail, needle) in cases {
        let h = format!("NRRD0004\n{H}endian: little\n{tail}\n");
        let e = err_of(d, h.as_bytes());
        assert!(matches!(e, Error::Unsupported { .. }), "{e}");
        assert!(e.to_string().contains(needle), "{needle}: {e}");
    }
    let e = err_of(
        d,
        b"NRRD0004\ntype: int64\ndimension: 3\nsizes: 1 1 1\nendian: little\nencoding: raw\n\n\0\0\0\0\0\0\0\0",
    );
    assert!(matches!(e, Error::Unsupported { .. }), "{e}");
    // A directory and an unknown file list the supported formats.
    let e = open(d, &RawOptions::default()).err().unwrap();
    assert!(matches!(e, Error::Unsupported { .. }) && e.to_string().contains("NRRD"), "{e}");
    let p = write(d, "x.png", b"\x89PNG\r\n\x1a\n....");
    let e = open(&p, &RawOptions::default()).err().unwrap();
    assert!(
        matches!(e, Error::Unsupported { .. }) && e.to_string().contains("NRRD") && e.to_string().contains("raw"),
        "{e}"
    );
}

#[test]
fn damaged_headers_never_panic() {
    // Every prefix and single-byte corruption of a valid file must give Ok or Err, never a panic.
    let dir = tempfile::tempdir().unwrap();
    let mut good =
        format!("NRRD0004\n{H}endian: little\nencoding: gzip\nspace directions: (1,0,0) (0,1,0) (0,0,1)\n\n")
            .into_bytes();
    good.extend(gz(&bytes_i16(false)));
    let p = dir.path().join("f.nrrd");
    let mut buf = vec![0f32; 6];
    let mut try_file = |bytes: &[u8]| {
        // Unlink first: truncating a file in place makes ext4 flush it (auto_da_alloc), ~5 ms each.
        let _ = std::fs::remove_file(&p);
        std::fs::write(&p, bytes).unwrap();
        if let Ok(mut r) = open(&p, &RawOptions::default()) {
            if r.meta().dims == [3, 2, 4] {
                for z in 0..4 {
                    let _ = r.read_plane(z, &mut buf);
                }
            }
        }
    };
    for n in 0..good.len() {
        try_file(&good[..n]);
    }
    for i in 0..good.len() {
        for b in [0u8, b'\n', b'9', 0xff] {
            let mut bad = good.clone();
            bad[i] = b;
            try_file(&bad);
        }
    }
}

#[test]
fn written_header_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut f = write_header([3, 2, 4], Dtype::I16, [0.05, 0.5, 2.0], [-1.0, -1.0, -2.95], &["made by a test".into()])
        .into_bytes();
    f.extend(bytes_i16(false));
    let p = write(dir.path(), "w.nrrd", &f);
    let h = parse_header(&p).unwrap();
    assert_eq!(h.spacing, [0.05, 0.5, 2.0]);
    assert_eq!(h.space_origin, Some([-1.0, -1.0, -2.95]));
    assert_eq!(read_all(open(&p, &RawOptions::default()).unwrap().as_mut()), want());
}

#[test]
fn gzip_planes_larger_than_the_decode_chunk() {
    // 600x500 f32 planes are 1.2 MB, more than the 1 MiB decode chunk; values encode (i, j, z).
    let dir = tempfile::tempdir().unwrap();
    let (nx, ny, nz) = (600usize, 500usize, 3usize);
    let val = |i: usize, j: usize, z: usize| (i + 1000 * j) as f32 + 0.25 * z as f32;
    let mut raw = Vec::with_capacity(nx * ny * nz * 4);
    for z in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                raw.extend_from_slice(&val(i, j, z).to_be_bytes());
            }
        }
    }
    let mut f = format!("NRRD0004\ntype: float\ndimension: 3\nsizes: {nx} {ny} {nz}\nendian: big\nencoding: gzip\n\n")
        .into_bytes();
    f.extend(gz(&raw));
    let p = write(dir.path(), "big.nrrd", &f);
    let mut r = open(&p, &RawOptions::default()).unwrap();
    let mut plane = vec![0f32; nx * ny];
    for z in [2usize, 0, 1] {
        r.read_plane(z, &mut plane).unwrap();
        for j in (0..ny).step_by(37) {
            for i in 0..nx {
                assert_eq!(plane[j * nx + i], val(i, j, z), "({i},{j},{z})");
            }
        }
        assert_eq!(plane[nx * ny - 1], val(nx - 1, ny - 1, z));
    }
}
