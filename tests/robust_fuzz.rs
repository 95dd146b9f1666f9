//! A stable, bounded fuzz loop (issue 6) for the parsers the cargo-fuzz targets in `fuzz/` cover:
//! the `.fvs` header/index (`Fvs::open` + `verify_all` + `read_box`), the NRRD header and reader,
//! and the transfer-function JSON. Fixed-seed ChaCha mutations of valid inputs (byte flips, field
//! overwrites with boundary values — with the header CRC recomputed half of the time so that the
//! field checks behind it are reached —, truncation, splices). Every input must give Ok or a typed
//! error; a panic reports the iteration and saves the input under target/robust-fuzz-crash-*.

use fv::store::header::HEADER_LEN;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};

const INTERESTING: [u64; 12] = [0, 1, 2, 7, 8, 4095, 4096, 1 << 24, (1 << 24) + 1, 1 << 32, u64::MAX / 2, u64::MAX];

/// Runs `f(input)`, turning a panic into a test failure that names the iteration and keeps the input.
fn guarded(what: &str, i: usize, input: &[u8], f: impl FnOnce()) {
    if std::panic::catch_unwind(AssertUnwindSafe(f)).is_err() {
        let p = format!("{}/robust-fuzz-crash-{what}-{i}", env!("CARGO_TARGET_TMPDIR"));
        let _ = std::fs::write(&p, input);
        panic!("{what}: iteration {i} panicked; input saved to {p}");
    }
}

fn mutate_bytes(rng: &mut ChaCha8Rng, b: &mut Vec<u8>, hot: std::ops::Range<usize>) {
    for _ in 0..rng.gen_range(1..=4) {
        match rng.gen_range(0..6) {
            // Bit flips, mostly in the hot region (header, index).
            0 | 1 if !b.is_empty() => {
                let at = if rng.gen_bool(0.8) && hot.end <= b.len() && !hot.is_empty() {
                    rng.gen_range(hot.clone())
                } else {
                    rng.gen_range(0..b.len())
                };
                b[at] ^= 1 << rng.gen_range(0..8);
            }
            // A little-endian u64 with a boundary value at an 8-aligned place of the hot region.
            2 if hot.end >= 8 && b.len() >= hot.end => {
                let at = rng.gen_range(hot.start / 8..hot.end / 8) * 8;
                let v = INTERESTING[rng.gen_range(0..INTERESTING.len())];
                b[at..at + 8].copy_from_slice(&v.to_le_bytes());
            }
            3 if !b.is_empty() => {
                let n = rng.gen_range(0..b.len());
                b.truncate(n);
            }
            4 if !b.is_empty() => {
                let at = rng.gen_range(0..b.len());
                let n = rng.gen_range(1..=16);
                b.splice(at..at, std::iter::repeat(rng.gen::<u8>()).take(n));
            }
            _ if !b.is_empty() => {
                let at = rng.gen_range(0..b.len());
                let end = (at + rng.gen_range(1..=32)).min(b.len());
                b.drain(at..end);
            }
            _ => b.push(rng.gen()),
        }
    }
}

struct Mem(VolumeMeta, Vec<f32>);
impl PlaneReader for Mem {
    fn meta(&self) -> &VolumeMeta {
        &self.0
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        let n = out.len();
        out.copy_from_slice(&self.1[z * n..(z + 1) * n]);
        Ok(())
    }
}

fn small_fvs(dir: &Path, compression: u8) -> Vec<u8> {
    let dims = [6, 5, 4];
    let data: Vec<f32> = (0..120).map(|i| ((i * 37) % 11) as f32).collect();
    let mut v = Mem(VolumeMeta { dims, spacing: [1.0, 0.5, 2.0], dtype: Dtype::U8, source: "mem".into() }, data);
    let opts = fv::prep::PrepOptions { tile: Some([4, 4, 4]), compression, threads: 1, ..Default::default() };
    let plan = fv::prep::PrepPlan::new(&v.0, &opts).unwrap();
    let p = dir.join("seed.fvs");
    fv::prep::run(&mut v, &plan, &p, true).unwrap();
    std::fs::read(p).unwrap()
}

#[test]
fn fuzz_fvs_open_and_read() {
    let d = tempfile::tempdir().unwrap();
    let seeds = [small_fvs(d.path(), 0), small_fvs(d.path(), 3)];
    let (_, l) = fv::store::header::decode_header(Path::new("s"), &seeds[0]).unwrap();
    let hot_end = (l.summary_offset + l.summary_len) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(0x6_f0f5);
    let path = d.path().join("m.fvs");
    let (mut opened, mut refused) = (0, 0);
    for i in 0..3000 {
        let mut b = seeds[i % 2].clone();
        mutate_bytes(&mut rng, &mut b, 0..hot_end);
        if b.len() >= HEADER_LEN && rng.gen_bool(0.5) {
            let crc = crc32fast::hash(&b[..HEADER_LEN - 4]);
            b[HEADER_LEN - 4..HEADER_LEN].copy_from_slice(&crc.to_le_bytes());
        }
        std::fs::write(&path, &b).unwrap();
        guarded("fvs", i, &b, || {
            let _ = fv::store::header::decode_header(&path, &b);
            match fv::store::Fvs::open(&path) {
                Ok(f) => {
                    opened += 1;
                    let _ = f.verify_all();
                    let h = f.header().half_dims();
                    let mut out = vec![fv::C32::new(0.0, 0.0); h[0] * h[1] * h[2]];
                    let _ = f.read_box([0; 3], h, &mut out);
                }
                Err(e) => {
                    assert!(matches!(e.exit_code(), 3 | 4), "{e}");
                    refused += 1;
                }
            }
        });
    }
    println!("fvs: {opened} opened, {refused} refused");
    assert!(refused > 1000, "the mutations reach the checks");
}

#[test]
fn fuzz_nrrd_header_and_reader() {
    let d = tempfile::tempdir().unwrap();
    let dims = [5, 4, 3];
    let mut seed =
        fv::volume::nrrd::write_header(dims, Dtype::U16, [0.5, 1.0, 2.0], [1.0, -2.0, 3.0], &[]).into_bytes();
    let head_len = seed.len();
    seed.extend((0..60u16).flat_map(|v| (v * 1000).to_le_bytes()));
    let lines: &[&str] = &[
        "sizes: 0 4 3",
        "sizes: 18446744073709551615 2 2",
        "sizes: 4294967296 4294967296 1",
        "sizes: 5 4",
        "sizes: 1 5 4 3",
        "dimension: 4",
        "dimension: 99999999999999999999",
        "type: double",
        "type: block",
        "encoding: gzip",
        "encoding: bzip2",
        "encoding: ascii",
        "data file: LIST",
        "data file: /dev/zero",
        "data file: /proc/self/mem",
        "data file: missing.raw",
        "data file: x%03d.raw 0 99999999999 1",
        "byte skip: -1",
        "byte skip: 9223372036854775807",
        "line skip: 18446744073709551615",
        "space directions: (nan,0,0) (0,1,0) (0,0,1)",
        "space directions: (0,0,0) (0,0,0) (0,0,0)",
        "spacings: inf -1 0",
        "space origin: (1e308,1e308,1e308)",
        "endian: middle",
        "kinds: RGB-color domain domain domain",
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(0x4e_5252);
    let path = d.path().join("m.nrrd");
    let mut ok = 0;
    for i in 0..3000 {
        let mut b = seed.clone();
        if rng.gen_bool(0.5) {
            // Insert or substitute a header line with a hostile value.
            let text = String::from_utf8_lossy(&b[..head_len]).into_owned();
            let mut ls: Vec<String> = text.lines().map(String::from).collect();
            let at = rng.gen_range(1..ls.len().saturating_sub(1).max(2));
            let l = lines[rng.gen_range(0..lines.len())].to_string();
            if rng.gen_bool(0.5) {
                ls[at] = l;
            } else {
                ls.insert(at, l);
            }
            let mut nb = (ls.join("\n") + "\n").into_bytes();
            nb.extend_from_slice(&b[head_len..]);
            b = nb;
        }
        if rng.gen_bool(0.6) {
            mutate_bytes(&mut rng, &mut b, 0..head_len);
        }
        std::fs::write(&path, &b).unwrap();
        guarded("nrrd", i, &b, || {
            let _ = fv::volume::nrrd::parse_header(&path);
            if let Ok(mut r) = fv::volume::NrrdReader::open(&path) {
                let m = r.meta().dims;
                if m[0].saturating_mul(m[1]) <= 1 << 16 {
                    ok += 1;
                    let mut plane = vec![0f32; m[0] * m[1]];
                    let _ = r.read_plane(0, &mut plane);
                    let _ = r.read_plane(m[2] - 1, &mut plane);
                    assert!(r.read_plane(m[2], &mut plane).is_err(), "plane past the end");
                }
            }
        });
    }
    println!("nrrd: {ok} opened");
    assert!(ok > 100, "some mutants stay readable");
}

#[test]
fn fuzz_transfer_function_json() {
    let base = fv::render::tf::TransferFunction::preset("ct-bone", -1000.0, 2000.0).unwrap().to_json();
    let tokens: &[&str] =
        &["1e308", "-1e308", "1e999", "NaN", "-0", "0", "null", "[]", "{}", "\"x\"", "[1,2,3,4,5]", "true", "-1", "2"];
    let mut rng = ChaCha8Rng::seed_from_u64(0x7f_1503);
    let mut accepted = 0;
    for i in 0..4000 {
        let mut s = base.clone().into_bytes();
        if rng.gen_bool(0.6) {
            // Replace a number (a run of digits, '.', '-', 'e') by a hostile token.
            let text = String::from_utf8_lossy(&s).into_owned();
            let starts: Vec<usize> = text
                .char_indices()
                .filter(|&(k, c)| {
                    (c.is_ascii_digit() || c == '-') && (k == 0 || !text.as_bytes()[k - 1].is_ascii_alphanumeric())
                })
                .map(|(k, _)| k)
                .collect();
            if !starts.is_empty() {
                let a = starts[rng.gen_range(0..starts.len())];
                let e = a + text[a..].find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c))).unwrap_or(0);
                let t = tokens[rng.gen_range(0..tokens.len())];
                s = format!("{}{}{}", &text[..a], t, &text[e.max(a)..]).into_bytes();
            }
        }
        if rng.gen_bool(0.4) {
            let hot = 0..s.len().min(64);
            mutate_bytes(&mut rng, &mut s, hot);
        }
        let text = String::from_utf8_lossy(&s).into_owned();
        guarded("tf", i, text.as_bytes(), || {
            if let Ok(tf) = fv::render::tf::TransferFunction::from_json_str(&text) {
                accepted += 1;
                for v in [f32::NEG_INFINITY, -1e30, -1.0, 0.0, 0.5, 1e30, f32::INFINITY, f32::NAN] {
                    let c = tf.eval(v);
                    if !v.is_nan() {
                        assert!(c.iter().all(|x| x.is_finite()), "eval({v}) = {c:?} for {text}");
                    }
                }
                let _ = tf.lut(0.0, 1.0, 64);
                let _ = tf.lut(-1.0, -1.0, 2);
                let _ = fv::render::tf::TransferFunction::from_json_str(&tf.to_json()).expect("round trip");
            }
        });
    }
    println!("tf: {accepted} accepted");
    assert!(accepted > 100);
}

/// `volume::open` on a mutant, then every plane read (volumes up to 2^24 voxels): None when it is
/// refused, else whether every plane read. A plane past the end must be an error.
fn open_and_read(path: &Path) -> Option<bool> {
    let mut o = fv::volume::open(path, &fv::volume::OpenOptions::default()).ok()?;
    let m = o.reader.meta().dims;
    if m[0].saturating_mul(m[1]).saturating_mul(m[2]) > 1 << 24 {
        return Some(false);
    }
    let mut plane = vec![0f32; m[0] * m[1]];
    let all = (0..m[2]).fold(true, |all, z| o.reader.read_plane(z, &mut plane).is_ok() && all);
    assert!(o.reader.read_plane(m[2], &mut plane).is_err(), "plane past the end");
    Some(all)
}

/// The other readers through `volume::open`, on mutants of small valid files: DICOM (other tools'
/// files in six transfer syntaxes: explicit VR, RLE, JPEG-LS, JPEG 2000, JPEG baseline and lossless
/// — header and pixel data alike), TIFF (uncompressed, LZW, Deflate, PackBits pages written by the
/// tiff crate), MetaImage. Every mutant opens and reads to values or gives a typed error; none
/// panics (a panic inside a codec would end the process of a user's fv-prep).
#[test]
fn fuzz_dicom_tiff_metaimage_readers() {
    use fv::volume::{open, OpenOptions};
    use tiff::encoder::{colortype::GrayI16, compression, TiffEncoder};
    let d = tempfile::tempdir().unwrap();
    let mut seeds: Vec<(String, Vec<u8>)> = Vec::new();
    let pyd = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pydicom");
    for name in [
        "MR_small.dcm",
        "emri_small_RLE.dcm",
        "emri_small_jpeg_ls_lossless.dcm",
        "emri_small_jpeg_2k_lossless.dcm",
        "CT_small_jpeg_baseline_8b.dcm",
        "JPGLosslessP14SV1_8b_as_CT.dcm",
    ] {
        if !cfg!(feature = "jpeg-ls") && name.contains("jpeg_ls") {
            continue;
        }
        seeds.push((format!("m-{name}"), std::fs::read(pyd.join(name)).unwrap()));
    }
    let (w, h) = (12u32, 9u32);
    let pages: Vec<Vec<i16>> = (0..3).map(|p| (0..w * h).map(|i| (i as i16 * 37 - 900) * (p + 1)).collect()).collect();
    for c in 0..4 {
        let mut buf = std::io::Cursor::new(Vec::new());
        {
            let mut enc = TiffEncoder::new(&mut buf).unwrap();
            for p in &pages {
                match c {
                    0 => enc.write_image::<GrayI16>(w, h, p),
                    1 => enc.write_image_with_compression::<GrayI16, _>(w, h, compression::Lzw, p),
                    2 => enc.write_image_with_compression::<GrayI16, _>(w, h, compression::Deflate::default(), p),
                    _ => enc.write_image_with_compression::<GrayI16, _>(w, h, compression::Packbits, p),
                }
                .unwrap();
            }
        }
        seeds.push((format!("m{c}.tif"), buf.into_inner()));
    }
    let mut mha =
        b"ObjectType = Image\nNDims = 3\nDimSize = 6 5 4\nElementType = MET_SHORT\nElementSpacing = 1 1 2\nElementDataFile = LOCAL\n"
            .to_vec();
    mha.extend((0..120i16).flat_map(|v| (v * 50).to_le_bytes()));
    seeds.push(("m.mha".into(), mha));
    let mut rng = ChaCha8Rng::seed_from_u64(0xd1c0);
    let (mut opened, mut read, mut errors) = (0, 0, 0);
    for (name, seed) in &seeds {
        // first valid
        let path = d.path().join(name);
        std::fs::write(&path, seed).unwrap();
        assert!(open(&path, &OpenOptions::default()).is_ok(), "{name} seed does not open");
        for i in 0..300 {
            let mut b = seed.clone();
            // hot: the first 1 kB (headers, IFDs, the DICOM meta group and data set)
            let hot = 0..seed.len().min(1024);
            let region = if rng.gen_bool(0.5) { hot } else { 0..seed.len() };
            mutate_bytes(&mut rng, &mut b, region);
            std::fs::write(&path, &b).unwrap();
            guarded(name, i, &b, || match open_and_read(&path) {
                None => errors += 1,
                Some(whole) => {
                    opened += 1;
                    read += whole as usize;
                }
            });
        }
    }
    println!("dicom/tiff/metaimage mutants: {opened} opened ({read} read whole), {errors} refused, no panic");
    assert!(opened > 100 && errors > 100);
}

/// NIfTI-1 (plain and gzip) and OME-Zarr v2 (zstd and zlib chunks) through `volume::open`, on
/// mutants of small valid inputs: the header, the gzip stream, `.zattrs`, `.zarray` or a chunk.
/// Every mutant gives values or a typed error; none panics.
#[test]
fn fuzz_nifti_and_ome_zarr_readers() {
    use fv::volume::{open, OpenOptions};
    use std::io::Write;
    let d = tempfile::tempdir().unwrap();
    let (nx, ny, nz) = (6usize, 5usize, 4usize);
    let voxels: Vec<i16> = (0..nx * ny * nz).map(|i| (i as i16) * 53 - 700).collect();
    let data: Vec<u8> = voxels.iter().flat_map(|v| v.to_le_bytes()).collect();
    // NIfTI-1: 348-byte header, 4 extension bytes, data at 352
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, v) in [3i16, nx as i16, ny as i16, nz as i16, 1, 1, 1, 1].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    h[70..72].copy_from_slice(&4i16.to_le_bytes()); // DT_INT16
    h[72..74].copy_from_slice(&16i16.to_le_bytes());
    for (i, v) in [1f32, 0.8, 0.9, 2.0].iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&v.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&1f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    let nii = [h, data.clone()].concat();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&nii).unwrap();
    let niigz = gz.finish().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x41f7);
    let (mut opened, mut errors) = (0, 0);
    let mut try_open = |path: &Path, what: &str, i: usize, input: &[u8]| {
        guarded(what, i, input, || match open_and_read(path) {
            None => errors += 1,
            Some(_) => opened += 1,
        })
    };
    for (name, seed) in [("m.nii", &nii), ("m.nii.gz", &niigz)] {
        let path = d.path().join(name);
        std::fs::write(&path, seed).unwrap();
        assert!(open(&path, &OpenOptions::default()).is_ok(), "{name} seed does not open");
        for i in 0..300 {
            let mut b = seed.clone();
            let region = if rng.gen_bool(0.6) { 0..seed.len().min(352) } else { 0..seed.len() };
            mutate_bytes(&mut rng, &mut b, region);
            std::fs::write(&path, &b).unwrap();
            try_open(&path, name, i, &b);
        }
    }
    // OME-Zarr v2: chunks of 2 z-planes, '/' separator
    for (comp, json) in [("zstd", r#"{"id": "zstd", "level": 3}"#), ("zlib", r#"{"id": "zlib", "level": 1}"#)] {
        let store = d.path().join(format!("m-{comp}.ome.zarr"));
        let files: Vec<(PathBuf, Vec<u8>)> = {
            let mut f = vec![
                (store.join(".zgroup"), br#"{"zarr_format": 2}"#.to_vec()),
                (
                    store.join(".zattrs"),
                    br#"{"multiscales": [{"version": "0.4", "axes": [{"name": "z", "type": "space"}, {"name": "y", "type": "space"}, {"name": "x", "type": "space"}], "datasets": [{"path": "0", "coordinateTransformations": [{"type": "scale", "scale": [2.0, 0.9, 0.8]}]}]}]}"#.to_vec(),
                ),
                (
                    store.join("0/.zarray"),
                    format!(
                        r#"{{"shape": [{nz}, {ny}, {nx}], "chunks": [2, {ny}, {nx}], "dtype": "<i2", "fill_value": 0, "order": "C", "filters": null, "dimension_separator": "/", "compressor": {json}, "zarr_format": 2}}"#
                    )
                    .into_bytes(),
                ),
            ];
            let plane = nx * ny * 2;
            for c in 0..nz / 2 {
                let raw = &data[c * 2 * plane..(c + 1) * 2 * plane];
                let bytes = if comp == "zstd" {
                    zstd::encode_all(raw, 3).unwrap()
                } else {
                    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
                    z.write_all(raw).unwrap();
                    z.finish().unwrap()
                };
                f.push((store.join(format!("0/{c}/0/0")), bytes));
            }
            f
        };
        for (p, b) in &files {
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b).unwrap();
        }
        let mut o = open(&store, &OpenOptions::default()).unwrap_or_else(|e| panic!("{comp} seed: {e}"));
        let mut plane = vec![0f32; nx * ny];
        o.reader.read_plane(3, &mut plane).unwrap();
        assert_eq!(plane[0], voxels[3 * nx * ny] as f32, "{comp} seed reads its values");
        for i in 0..300 {
            let (p, seed) = &files[rng.gen_range(1..files.len())];
            let mut b = seed.clone();
            mutate_bytes(&mut rng, &mut b, 0..seed.len());
            std::fs::write(p, &b).unwrap();
            try_open(&store, comp, i, &b);
            std::fs::write(p, seed).unwrap();
        }
    }
    println!("nifti/ome-zarr mutants: {opened} opened, {errors} refused, no panic");
    assert!(opened > 100 && errors > 100);
}

/// A DICOM series (the real CT head's 108 files, `../shared/data`): one file at a time mutated in
/// its header (positions, orientation, spacing, sizes, UIDs live there) or cut, then the whole
/// directory opened and read through `volume::open`. Ok or a typed error; never a panic.
#[test]
fn fuzz_dicom_series() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/ct-head/dicom");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&src)
        .unwrap_or_else(|e| panic!("{}: {e} (the real-data tests need ../shared/data)", src.display()))
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    let d = tempfile::tempdir().unwrap();
    let files: Vec<(PathBuf, Vec<u8>)> = names
        .iter()
        .map(|p| {
            let to = d.path().join(p.file_name().unwrap());
            let b = std::fs::read(p).unwrap();
            std::fs::write(&to, &b).unwrap();
            (to, b)
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5e71e5);
    let (mut opened, mut errors) = (0, 0);
    for i in 0..300 {
        let (path, seed) = &files[rng.gen_range(0..files.len())];
        let mut b = seed.clone();
        // the data set's header: everything before the pixel data
        let head = b.windows(4).rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00]).unwrap_or(b.len());
        mutate_bytes(&mut rng, &mut b, 128..head);
        std::fs::write(path, &b).unwrap();
        guarded("dicom-series", i, &b, || match open_and_read(d.path()) {
            None => errors += 1,
            Some(_) => opened += 1,
        });
        std::fs::write(path, seed).unwrap();
    }
    println!("dicom series mutants: {opened} opened, {errors} refused, no panic");
    assert!(opened > 10 && errors > 10);
}
