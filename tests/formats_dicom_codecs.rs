//! DICOM transfer syntaxes on files written by another tool (pydicom's test data, provenance and
//! checksums in tests/data/pydicom/PROVENANCE.md): the uncompressed variants (implicit and explicit
//! VR little endian, explicit big endian, with trailing padding) and RLE lossless decode to the
//! pixel data of the implicit-VR file, read here by a minimal parser of its own; 12-bit JPEG
//! extended fails cleanly (a known limit); JPEG-LS and JPEG 2000 are refused by name
//! (docs/FORMATS.md). No CT or MR file in 8-bit JPEG written by another tool is at hand: that
//! decoding is not tested on output values here.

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

#[test]
fn jpeg_ls_and_jpeg_2000_are_refused_by_name() {
    for (name, uid, words) in [
        ("MR_small_jpeg_ls_lossless.dcm", "1.2.840.10008.1.2.4.80", "JPEG-LS"),
        ("MR_small_jp2klossless.dcm", "1.2.840.10008.1.2.4.90", "JPEG 2000"),
    ] {
        let e = open(&file(name), &OpenOptions::default()).err().unwrap_or_else(|| panic!("{name} opened"));
        let s = e.to_string();
        for w in [name, uid, words] {
            assert!(s.contains(w), "{name}: error {s:?} does not name {w:?}");
        }
    }
}
