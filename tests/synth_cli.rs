//! fv-synth end to end: run the real binary, read its NRRD back with `volume::open`, and compare
//! every voxel with the `synth` functions (exactly, in f32 or the documented integer mapping).

use fv::synth::{self, Field};
use fv::volume::nrrd::parse_header;
use fv::volume::{Dtype, PlaneReader, RawOptions};
use std::path::Path;
use std::process::{Command, Output};

/// The reader `fv::volume::open` gives for `path` (raw when `raw.dims` is set).
fn open(path: &std::path::Path, raw: &RawOptions) -> fv::Result<Box<dyn PlaneReader>> {
    let opts = fv::volume::OpenOptions { raw: raw.clone(), ..Default::default() };
    fv::volume::open(path, &opts).map(|o| o.reader)
}

fn synth_cmd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fv-synth")).args(args).output().expect("run fv-synth")
}

fn ok(args: &[&str]) {
    let o = synth_cmd(args);
    assert!(o.status.success(), "fv-synth {args:?}: {}", String::from_utf8_lossy(&o.stderr));
}

fn read_all(path: &Path) -> (Box<dyn PlaneReader>, Vec<f32>) {
    let mut r = open(path, &RawOptions::default()).unwrap();
    let [nx, ny, nz] = r.meta().dims;
    let mut v = vec![0f32; nx * ny * nz];
    for z in 0..nz {
        r.read_plane(z, &mut v[z * nx * ny..(z + 1) * nx * ny]).unwrap();
    }
    (r, v)
}

fn check_field(path: &Path, f: &dyn Field, dtype: Dtype, map: impl Fn(f64) -> f64) {
    let (r, v) = read_all(path);
    let m = r.meta();
    assert_eq!(m.dims, f.dims());
    assert_eq!(m.dtype, dtype);
    for a in 0..3 {
        assert!((m.spacing[a] - f.spacing()[a]).abs() < 1e-15, "{:?}", m.spacing);
    }
    let [nx, ny, nz] = m.dims;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let want = map(f.value([i as f64, j as f64, k as f64])) as f32;
                assert_eq!(v[(k * ny + j) * nx + i], want, "{} ({i},{j},{k})", path.display());
            }
        }
    }
}

#[test]
fn marschner_lobb_kinds_round_trip_exactly() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("ml.nrrd");
    ok(&["marschner-lobb", "-o", p.to_str().unwrap(), "-q"]);
    check_field(&p, &synth::MarschnerLobb, Dtype::F32, |v| v);
    let h = parse_header(&p).unwrap();
    assert_eq!(h.space_origin, Some([-1.0, -1.0, -1.0]));
    assert_eq!(h.space_directions.unwrap()[1], [0.0, 0.05, 0.0]);

    let p = d.path().join("ext.nrrd");
    ok(&["marschner-lobb-ext", "-o", p.to_str().unwrap(), "--dtype", "f32", "-q"]);
    check_field(&p, &synth::MarschnerLobbExt, Dtype::F32, |v| v);
    assert_eq!(parse_header(&p).unwrap().space_origin, Some([-1.0, -1.0, -2.95]));
    // The file is exactly header + 41·41·80 floats.
    let len = std::fs::metadata(&p).unwrap().len();
    let h = parse_header(&p).unwrap();
    assert_eq!(len - h.data_start, 41 * 41 * 80 * 4);
}

#[test]
fn bandlimited_odd_even_and_integer_types() {
    let d = tempfile::tempdir().unwrap();
    for (dims, seed) in [([5usize, 4, 6], 3u64), ([1, 2, 7], 9), ([8, 8, 8], 0)] {
        let p = d.path().join("bl.nrrd");
        let ds = format!("{},{},{}", dims[0], dims[1], dims[2]);
        let ss = seed.to_string();
        ok(&["bandlimited", "-o", p.to_str().unwrap(), "--dims", &ds, "--seed", &ss, "-q"]);
        let f = synth::Bandlimited::new(dims, seed);
        check_field(&p, &f, Dtype::F32, |v| v);
        for (name, dt) in [("u8", Dtype::U8), ("u16", Dtype::U16), ("i16", Dtype::I16)] {
            ok(&["bandlimited", "-o", p.to_str().unwrap(), "--dims", &ds, "--seed", &ss, "--dtype", name, "-q"]);
            check_field(&p, &f, dt, |v| synth::store_unit(v, dt));
        }
    }
    // Default size is 64³, and a single N means N³.
    let p = d.path().join("n.nrrd");
    ok(&["bandlimited", "-o", p.to_str().unwrap(), "--dims", "3", "-q"]);
    assert_eq!(open(&p, &RawOptions::default()).unwrap().meta().dims, [3, 3, 3]);
}

#[test]
fn phantom_round_trips_in_every_type() {
    let d = tempfile::tempdir().unwrap();
    let dims = [20usize, 17, 12];
    let ph = synth::Phantom::new(dims, 4);
    for (name, dt) in
        [(None, Dtype::U16), (Some("i16"), Dtype::I16), (Some("f32"), Dtype::F32), (Some("u8"), Dtype::U8)]
    {
        let p = d.path().join("ph.nrrd");
        let mut args = vec!["phantom", "-o", p.to_str().unwrap(), "--dims", "20,17,12", "--seed", "4", "-q"];
        if let Some(n) = name {
            args.extend(["--dtype", n]);
        }
        ok(&args);
        let (r, v) = read_all(&p);
        assert_eq!((r.meta().dims, r.meta().dtype), (dims, dt));
        for k in 0..12 {
            for j in 0..17 {
                for i in 0..20 {
                    let want = synth::store_phantom(ph.value([i, j, k]), dt) as f32;
                    assert_eq!(v[(k * 17 + j) * 20 + i], want, "{dt:?} ({i},{j},{k})");
                }
            }
        }
    }
}

fn fails(args: &[&str], code: i32, needle: &str) {
    let o = synth_cmd(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "fv-synth {args:?}: {err}");
    assert!(err.contains(needle), "fv-synth {args:?}: wanted '{needle}' in: {err}");
}

#[test]
fn bad_arguments_fail_cleanly_and_leave_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("x.nrrd");
    let o = out.to_str().unwrap();
    fails(&["marschner-lobb", "-o", o, "--dims", "4,4,4"], 2, "fv-synth: --dims cannot be used with marschner-lobb");
    fails(
        &["marschner-lobb-ext", "-o", o, "--dtype", "u16"],
        2,
        "fv-synth: marschner-lobb-ext is always written as f32",
    );
    fails(&["phantom", "-o", o], 2, "fv-synth: phantom needs --dims");
    fails(&["phantom", "-o", o, "--dims", "4,0,4"], 2, "positive integer");
    fails(&["phantom", "-o", o, "--dims", "4,4"], 2, "expected X,Y,Z");
    fails(&["bandlimited", "-o", o, "--dims", "4294967296,4294967296,4294967296"], 2, "overflows");
    fails(&["spheres", "-o", o], 2, "invalid value");
    fails(&["bandlimited", "-o", o, "--dtype", "f64"], 2, "invalid value");
    fails(&["bandlimited", "-o", d.path().to_str().unwrap(), "--dims", "2"], 3, "fv-synth: ");
    fails(&["bandlimited", "-o", "/nonexistent-dir/x.nrrd", "--dims", "2"], 4, "fv-synth: ");
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0, "no output or temporary file may remain");
}
