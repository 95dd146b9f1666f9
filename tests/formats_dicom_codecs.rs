//! DICOM transfer syntaxes on files written by other tools (pydicom's and pydicom-data's test data;
//! provenance, licences and checksums in tests/data/pydicom/PROVENANCE.md): the uncompressed
//! variants (implicit and explicit VR little endian, explicit big endian, with trailing padding),
//! RLE, JPEG-LS and JPEG 2000 lossless decode to the pixel data of the implicit-VR file, read here
//! by a minimal parser of its own; the files of references.json (Enhanced MR multi-frame in RLE,
//! JPEG-LS, JPEG 2000; WG04's lossy JPEG 2000 MR and lossless CT; 8-bit JPEG lossless and baseline
//! CT) decode to values from decoders that share no code with fv; 12-bit JPEG extended fails
//! cleanly (a known limit, docs/FORMATS.md).

use fv::volume::{open, OpenOptions, PlaneReader};
use std::path::{Path, PathBuf};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pydicom").join(name)
}

/// Every voxel of a single-file DICOM through fv's reader, with its dims.
fn read(name: &str) -> ([usize; 3], Vec<f32>) {
    let mut o = open(&file(name), &OpenOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
    let r: &mut dyn PlaneReader = o.reader.as_mut();
    let d = r.meta().dims;
    let mut all = vec![0f32; d[0] * d[1] * d[2]];
    for (z, p) in all.chunks_exact_mut(d[0] * d[1]).enumerate() {
        r.read_plane(z, p).unwrap_or_else(|e| panic!("{name} plane {z}: {e}"));
    }
    (d, all)
}

/// The 64×64 signed 16-bit pixel data of MR_small_implicit.dcm, found by its implicit-VR element
/// header (tag 7FE0,0010, length 8192) rather than by fv's reader.
fn reference_mr() -> Vec<f32> {
    let b = std::fs::read(file("MR_small_implicit.dcm")).unwrap();
    let head = [0xE0, 0x7F, 0x10, 0x00, 0x00, 0x20, 0x00, 0x00];
    let at = b.windows(8).position(|w| w == head).expect("PixelData element") + 8;
    b[at..at + 8192].chunks_exact(2).map(|c| i16::from_le_bytes([c[0], c[1]]) as f32).collect()
}

#[test]
fn uncompressed_and_rle_variants_decode_to_the_same_pixels() {
    let want = reference_mr();
    assert!(want.iter().any(|&v| v != want[0]), "the reference image is not constant");
    for name in [
        "MR_small_implicit.dcm",
        "MR_small.dcm",
        "MR_small_bigendian.dcm",
        "MR_small_expb.dcm",
        "MR_small_padded.dcm",
        "MR_small_RLE.dcm",
    ] {
        let (d, got) = read(name);
        assert_eq!(d, [64, 64, 1], "{name}");
        // MR_small has no rescale: the values are the stored ones
        let bad = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(bad, 0, "{name}: {bad} of 4096 voxels differ from the implicit-VR pixel data");
    }
}

/// A known limit (docs/FORMATS.md): 12-bit JPEG extended, which dicom-pixeldata's native JPEG
/// decoder cannot decode. The file is a secondary capture, which fv refuses anyway (CT and MR
/// only); relabelled as a CT image (the SOP class UIDs, same length: …1.1.7 → …1.1.2, its JPEG
/// stream unchanged) it opens and then fails on its first plane with a typed error naming the
/// file — not a panic, not wrong values. (pydicom's reference values for it, decoded by pylibjpeg
/// and GDCM: arr[420, 140] = 244, arr[230, 120] = 95; when a decoder reads it, assert those.)
#[test]
fn jpeg_extended_12_bit_fails_cleanly() {
    let b = std::fs::read(file("JPGExtended.dcm")).unwrap();
    let e = open(&file("JPGExtended.dcm"), &OpenOptions::default()).err().expect("a secondary capture is refused");
    assert!(e.to_string().contains("not a CT or MR image"), "{e}");
    let (sc, ct) = (b"1.2.840.10008.5.1.4.1.1.7", b"1.2.840.10008.5.1.4.1.1.2");
    let mut patched = b.clone();
    let mut n = 0;
    for i in 0..b.len() - sc.len() {
        if &b[i..i + sc.len()] == sc {
            patched[i..i + ct.len()].copy_from_slice(ct);
            n += 1;
        }
    }
    assert!(n >= 2, "the SOP class UID in the file meta and the data set");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("jpeg-extended-as-ct.dcm");
    std::fs::write(&path, &patched).unwrap();
    let mut o = open(&path, &OpenOptions::default()).expect("opens: the header is read, not the pixels");
    assert_eq!(o.reader.meta().dims, [256, 1024, 1]);
    let mut plane = vec![0f32; 256 * 1024];
    let e = o.reader.read_plane(0, &mut plane).expect_err("12-bit JPEG extended is not decoded");
    let s = e.to_string();
    assert!(s.contains("jpeg-extended-as-ct.dcm") && s.contains("cannot decode pixel data"), "{s}");
}

/// Every compressed file of references.json (provenance in PROVENANCE.md, made by
/// make_references.py) decodes to the stored values that a source sharing no code with fv gives:
/// the uncompressed twin's pixel bytes or a C decoder. Lossless and WG04's lossy JPEG 2000 must
/// match exactly (sha256 of the values as int32); the 8-bit baseline JPEG, whose IDCT rounding
/// the JPEG standard leaves to the decoder, within one grey level of libjpeg-turbo's decode.
#[test]
fn compressed_files_decode_to_their_references() {
    use sha2::{Digest, Sha256};
    let refs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(file("references.json")).unwrap()).unwrap();
    let refs = refs.as_object().unwrap();
    assert_eq!(refs.len(), 8, "references.json lists the eight files of PROVENANCE.md");
    for (name, r) in refs {
        let ts = r["transfer_syntax"].as_str().unwrap();
        if !cfg!(feature = "jpeg-ls") && (ts == "1.2.840.10008.1.2.4.80" || ts == "1.2.840.10008.1.2.4.81") {
            // built without CharLS: refused by name instead (jpeg_ls_without_its_feature_is_refused_by_name)
            let e = open(&file(name), &OpenOptions::default()).err().unwrap_or_else(|| panic!("{name} opened"));
            assert!(e.to_string().contains("jpeg-ls"), "{e}");
            println!("{name}: refused, this build has no `jpeg-ls` feature");
            continue;
        }
        let (d, got) = read(name);
        let want_dims: Vec<usize> =
            r["dims"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        assert_eq!(d.to_vec(), want_dims, "{name}");
        // back to stored values: fv applies the rescale, the references are stored values
        let (m, b) = (r["rescale"][0].as_f64().unwrap(), r["rescale"][1].as_f64().unwrap());
        let stored: Vec<i64> = got
            .iter()
            .map(|&v| {
                let s = ((v as f64 - b) / m).round();
                assert!(
                    (s * m + b - v as f64).abs() <= 1e-6 * (1.0 + (v as f64).abs()),
                    "{name}: {v} is not a rescaled integer"
                );
                s as i64
            })
            .collect();
        let (lo, hi, sum) = (*stored.iter().min().unwrap(), *stored.iter().max().unwrap(), stored.iter().sum::<i64>());
        if let Some(raw) = r["source"].as_str().unwrap().split("raw in ").nth(1) {
            let want = std::fs::read(file(raw)).unwrap();
            assert_eq!(want.len(), stored.len(), "{name}");
            let diff: Vec<i64> = stored.iter().zip(&want).map(|(&a, &w)| (a - w as i64).abs()).collect();
            let (worst, n) = (*diff.iter().max().unwrap(), diff.iter().filter(|&&e| e != 0).count());
            println!("{name}: max |fv - libjpeg-turbo| = {worst} grey level, {n} of {} pixels differ (libjpeg vs libjpeg-turbo: {} / {})",
                stored.len(), r["libjpeg_max_abs_diff"], r["libjpeg_pixels_differing"]);
            assert!(worst <= 1, "{name}: {worst} grey levels from libjpeg-turbo's decode");
        } else {
            let mut h = Sha256::new();
            for &s in &stored {
                h.update((s as i32).to_le_bytes());
            }
            let hex: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
            println!("{name}: {} voxels, stored {lo}..{hi}, sum {sum}: identical to {}", stored.len(), r["source"]);
            assert_eq!(
                (lo, hi, sum),
                (r["min"].as_i64().unwrap(), r["max"].as_i64().unwrap(), r["sum"].as_i64().unwrap()),
                "{name}: min, max, sum against {}",
                r["source"]
            );
            assert_eq!(hex, r["sha256_int32_le"].as_str().unwrap(), "{name}: values differ from {}", r["source"]);
        }
    }
}

/// MR_small in JPEG 2000 lossless (pydicom's file, openjp2) decodes like its uncompressed variants.
#[test]
fn mr_small_jpeg_2000_decodes_to_the_same_pixels() {
    let (d, got) = read("MR_small_jp2klossless.dcm");
    assert_eq!(d, [64, 64, 1]);
    let bad = got.iter().zip(&reference_mr()).filter(|(a, b)| a != b).count();
    assert_eq!(bad, 0, "{bad} of 4096 voxels differ from the implicit-VR pixel data");
}

/// MR_small in JPEG-LS lossless (pydicom's file, CharLS through the `jpeg-ls` feature) decodes
/// like its uncompressed variants. (.ci/run runs this file with `--features jpeg-ls`.)
#[cfg(feature = "jpeg-ls")]
#[test]
fn mr_small_jpeg_ls_decodes_to_the_same_pixels() {
    let want = reference_mr();
    for name in ["MR_small_jpeg_ls_lossless.dcm"] {
        let (d, got) = read(name);
        assert_eq!(d, [64, 64, 1], "{name}");
        let bad = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(bad, 0, "{name}: {bad} of 4096 voxels differ from the implicit-VR pixel data");
    }
}

/// Built without the optional `jpeg-ls` feature (the default build), JPEG-LS is refused by name,
/// saying which feature reads it.
#[cfg(not(feature = "jpeg-ls"))]
#[test]
fn jpeg_ls_without_its_feature_is_refused_by_name() {
    let name = "MR_small_jpeg_ls_lossless.dcm";
    let e = open(&file(name), &OpenOptions::default()).err().unwrap_or_else(|| panic!("{name} opened"));
    let s = e.to_string();
    for w in [name, "1.2.840.10008.1.2.4.80", "JPEG-LS", "jpeg-ls"] {
        assert!(s.contains(w), "{name}: error {s:?} does not name {w:?}");
    }
}

/// Damaged compressed streams (bytes flipped inside the pixel data, the file cut short) give a
/// typed error or some values, never a panic, for every codec: RLE, JPEG, JPEG-LS, JPEG 2000.
#[test]
fn damaged_codec_streams_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let names = [
        "emri_small_RLE.dcm",
        "emri_small_jpeg_ls_lossless.dcm",
        "emri_small_jpeg_2k_lossless.dcm",
        "MR2_J2KI.dcm",
        "693_J2KR.dcm",
        "JPGLosslessP14SV1_8b_as_CT.dcm",
        "CT_small_jpeg_baseline_8b.dcm",
    ];
    let mut r = 0x9e3779b97f4a7c15u64;
    let mut next = move || {
        r ^= r << 13;
        r ^= r >> 7;
        r ^= r << 17;
        r
    };
    let (mut errors, mut decoded) = (0, 0);
    for name in names {
        if !cfg!(feature = "jpeg-ls") && name.contains("jpeg_ls") {
            continue;
        }
        let b = std::fs::read(file(name)).unwrap();
        // the encapsulated pixel data starts after the last (7FE0,0010) tag
        let at = b.windows(4).rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00]).expect("PixelData") + 12;
        for v in 0..24 {
            let mut d = b.clone();
            if v < 20 {
                // a few bytes of the stream flipped
                for _ in 0..1 + v % 4 {
                    let i = at + (next() as usize) % (b.len() - at);
                    d[i] ^= 1 << (next() % 8);
                }
            } else {
                // cut inside the stream
                d.truncate(at + (b.len() - at) * (v - 19) / 5);
            }
            let path = dir.path().join(format!("{v}-{name}"));
            std::fs::write(&path, &d).unwrap();
            let res = std::panic::catch_unwind(|| -> Result<(), String> {
                let mut o = open(&path, &OpenOptions::default()).map_err(|e| e.to_string())?;
                let dims = o.reader.meta().dims;
                let mut plane = vec![0f32; dims[0] * dims[1]];
                for z in 0..dims[2] {
                    o.reader.read_plane(z, &mut plane).map_err(|e| e.to_string())?;
                }
                Ok(())
            });
            match res {
                Ok(Ok(())) => decoded += 1,
                Ok(Err(e)) => {
                    assert!(e.contains(&format!("{v}-{name}")), "{name} variant {v}: the error names no file: {e}");
                    errors += 1
                }
                Err(_) => panic!("{name} variant {v}: the reader panicked"),
            }
        }
    }
    println!("damaged streams: {errors} typed errors, {decoded} decoded to some values, no panic");
    assert!(errors > 0);
}
