//! .fvs store: write/read round trips (raw and zstd), arbitrary boxes, summaries, and damaged files
//! (truncations, flipped bytes, wrong magic/version, absurd sizes) that must give errors, never panics.

use fv::spectral::Window;
use fv::store::header::{self, FvsHeader, HEADER_LEN};
use fv::store::{write_spectrum, Fvs, Summary};
use fv::volume::Dtype;
use fv::C32;
use rand::{Rng, SeedableRng};
use std::path::Path;

fn test_header(dims: [usize; 3], tile: [usize; 3], compression: u8) -> FvsHeader {
    FvsHeader {
        dims_orig: [dims[0] - 2, dims[1] - 2, dims[2] - 2],
        border: [1, 1, 1],
        dims,
        spacing: [0.5, 1.0, 2.0],
        dtype: Dtype::U16,
        value_min: -3.0,
        value_max: 1000.0,
        mean: 12.5,
        window: Window::Hamming,
        tile,
        compression,
        nonfinite_replaced: 0,
        summary_brick: [4, 4, 4],
        fill: header::BorderFill::Slope,
    }
}

fn test_summary(h: &FvsHeader, seed: u64) -> Summary {
    let mut s = Summary::new(h.dims, h.summary_brick);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for m in s.minmax.iter_mut() {
        let a: f32 = rng.gen_range(-10.0..10.0);
        let b: f32 = rng.gen_range(-10.0..10.0);
        *m = [a.min(b), a.max(b)];
    }
    s
}

/// A spectrum with structure (compressible) plus noise.
fn spectrum(h: &FvsHeader, seed: u64, smooth: bool) -> Vec<C32> {
    let hd = h.half_dims();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..hd.iter().product::<usize>())
        .map(|i| {
            if smooth && i % 7 != 0 {
                C32::new(0.0, 0.0)
            } else {
                C32::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0))
            }
        })
        .collect()
}

fn write(dir: &Path, dims: [usize; 3], tile: [usize; 3], level: u8) -> (std::path::PathBuf, FvsHeader, Vec<C32>) {
    let h = test_header(dims, tile, level);
    let s = spectrum(&h, 1, level > 0);
    let p = dir.join(format!("t{level}.fvs"));
    write_spectrum(&p, h.clone(), test_summary(&h, 2), &s).unwrap();
    (p, h, s)
}

fn expect_box(s: &[C32], hd: [usize; 3], lo: [usize; 3], hi: [usize; 3]) -> Vec<C32> {
    let mut v = Vec::new();
    for z in lo[2]..hi[2] {
        for y in lo[1]..hi[1] {
            for x in lo[0]..hi[0] {
                v.push(s[x + hd[0] * (y + hd[1] * z)]);
            }
        }
    }
    v
}

#[test]
fn round_trip_boxes_raw_and_zstd() {
    let dir = tempfile::tempdir().unwrap();
    for level in [0u8, 3] {
        for (dims, tile) in [([9, 7, 5], [2, 3, 2]), ([16, 12, 10], [4, 4, 4]), ([3, 3, 3], [32, 32, 32])] {
            let (p, h, s) = write(dir.path(), dims, tile, level);
            let f = Fvs::open(&p).unwrap();
            assert_eq!(f.header(), &h);
            assert_eq!(f.path(), p.as_path());
            assert_eq!(f.summary(), &test_summary(&h, 2));
            f.verify_all().unwrap();
            let hd = h.half_dims();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut boxes = vec![
                ([0, 0, 0], hd),
                ([0, 1, 0], [hd[0], 2.min(hd[1]), hd[2]]),
                ([0, 0, 1], [hd[0], hd[1], 2.min(hd[2])]),
                ([1, 1, 1], [1, 1, 1]), // empty
            ];
            for _ in 0..30 {
                let lo = [0, 1, 2].map(|a| rng.gen_range(0..hd[a]));
                let hi = [0, 1, 2].map(|a| rng.gen_range(lo[a]..=hd[a]));
                boxes.push((lo, hi));
            }
            for (lo, hi) in boxes {
                let want = expect_box(&s, hd, lo, hi);
                let mut got = vec![C32::new(f32::NAN, 0.0); want.len()];
                f.read_box(lo, hi, &mut got).unwrap();
                assert_eq!(got, want, "level {level} dims {dims:?} box {lo:?}..{hi:?}");
            }
            // Out-of-range boxes and wrong output lengths are errors.
            let mut out = vec![C32::new(0.0, 0.0); 1];
            assert!(f.read_box([0, 0, 0], [hd[0] + 1, 1, 1], &mut out).is_err());
            assert!(f.read_box([0, 0, 0], [1, 1, 2], &mut out).is_err());
            assert!(f.read_box([1, 0, 0], [0, 1, 1], &mut out).is_err());
        }
    }
}

#[test]
fn compression_shrinks_structured_tiles() {
    let dir = tempfile::tempdir().unwrap();
    let (p0, _, _) = write(dir.path(), [32, 32, 32], [8, 8, 8], 0);
    let h = test_header([32, 32, 32], [8, 8, 8], 3);
    let s = spectrum(&h, 1, true);
    let p3 = dir.path().join("c.fvs");
    write_spectrum(&p3, h.clone(), test_summary(&h, 2), &s).unwrap();
    let raw = std::fs::metadata(&p0).unwrap().len();
    let comp = std::fs::metadata(&p3).unwrap().len();
    assert!(comp < raw, "compressed {comp} vs raw {raw}");
    let f = Fvs::open(&p3).unwrap();
    let mut got = vec![C32::new(0.0, 0.0); s.len()];
    f.read_box([0; 3], h.half_dims(), &mut got).unwrap();
    assert_eq!(got, s);
}

#[test]
fn summary_range_in_box() {
    let h = test_header([9, 7, 5], [2, 2, 2], 0);
    let s = test_summary(&h, 2);
    assert_eq!(s.counts, [3, 2, 2]);
    assert_eq!(s.range_in_box([0, 0, 0], [0, 5, 5]), None);
    assert_eq!(s.range_in_box([12, 0, 0], [14, 5, 5]), None);
    // One brick.
    assert_eq!(s.range_in_box([5, 4, 0], [6, 5, 1]), Some(s.minmax[s.brick_index([1, 1, 0])]));
    // Whole volume = fold of all bricks.
    let all = s.minmax.iter().fold([f32::INFINITY, f32::NEG_INFINITY], |r, m| [r[0].min(m[0]), r[1].max(m[1])]);
    assert_eq!(s.range_in_box([0, 0, 0], [100, 100, 100]), Some(all));
    // A box straddling bricks x 0..=1, y 0, z 1.
    let want = [[0, 0, 1], [1, 0, 1]]
        .iter()
        .map(|&b| s.minmax[s.brick_index(b)])
        .fold([f32::INFINITY, f32::NEG_INFINITY], |r, m| [r[0].min(m[0]), r[1].max(m[1])]);
    assert_eq!(s.range_in_box([3, 0, 4], [5, 4, 5]), Some(want));
}

fn copy_with(src: &Path, dst: &Path, f: impl FnOnce(&mut Vec<u8>)) {
    let mut b = std::fs::read(src).unwrap();
    f(&mut b);
    std::fs::write(dst, b).unwrap();
}

fn fix_header_crc(b: &mut [u8]) {
    let crc = crc32fast::hash(&b[..HEADER_LEN - 4]);
    b[HEADER_LEN - 4..HEADER_LEN].copy_from_slice(&crc.to_le_bytes());
}

/// Opens and reads everything; Ok only when every step succeeds.
fn open_and_read(p: &Path) -> fv::Result<()> {
    let f = Fvs::open(p)?;
    let hd = f.header().half_dims();
    let mut out = vec![C32::new(0.0, 0.0); hd.iter().product()];
    f.read_box([0; 3], hd, &mut out)
}

#[test]
fn truncated_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    for level in [0u8, 5] {
        let (p, _, _) = write(dir.path(), [9, 7, 5], [2, 3, 2], level);
        let len = std::fs::metadata(&p).unwrap().len() as usize;
        let bad = dir.path().join("cut.fvs");
        let mut cuts: Vec<usize> = vec![0, 1, 7, 8, 12, 100, 511, 512, 513, 600, 4095, 4096, 4097, len - 1];
        cuts.extend((0..len).step_by(len / 97 + 1));
        for cut in cuts.into_iter().filter(|&c| c < len) {
            copy_with(&p, &bad, |b| b.truncate(cut));
            assert!(open_and_read(&bad).is_err(), "cut at {cut} of {len} accepted");
        }
        // Appended garbage is also caught (the header records the file length).
        copy_with(&p, &bad, |b| b.extend_from_slice(&[0u8; 100]));
        assert!(Fvs::open(&bad).is_err());
    }
}

#[test]
fn truncated_after_open_is_an_error_not_sigbus() {
    let dir = tempfile::tempdir().unwrap();
    let (p, h, _) = write(dir.path(), [16, 12, 10], [4, 4, 4], 0);
    let f = Fvs::open(&p).unwrap();
    let file = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
    file.set_len(HEADER_LEN as u64 + 10).unwrap();
    let hd = h.half_dims();
    let mut out = vec![C32::new(0.0, 0.0); hd.iter().product()];
    let e = f.read_box([0; 3], hd, &mut out).unwrap_err();
    assert!(e.to_string().contains("changed size"), "{e}");
}

#[test]
fn flipped_bytes_are_detected() {
    let dir = tempfile::tempdir().unwrap();
    for level in [0u8, 3] {
        let (p, h, _) = write(dir.path(), [9, 7, 5], [2, 3, 2], level);
        let f = Fvs::open(&p).unwrap();
        let bad = dir.path().join("flip.fvs");
        // Every header byte.
        for i in 0..HEADER_LEN {
            copy_with(&p, &bad, |b| b[i] ^= 0x5a);
            assert!(Fvs::open(&bad).is_err(), "header byte {i} flip accepted");
        }
        // Index and summary bytes.
        let index_len = h.num_tiles() * header::INDEX_ENTRY_LEN;
        let summary_len = h.summary_counts().iter().product::<usize>() * 8;
        for i in (HEADER_LEN..HEADER_LEN + index_len + summary_len).step_by(5) {
            copy_with(&p, &bad, |b| b[i] ^= 0x01);
            assert!(Fvs::open(&bad).is_err(), "index/summary byte {i} flip accepted");
        }
        // Tile bytes: open succeeds, reading the tile fails naming it.
        for t in [[0, 0, 0], [1, 2, 1], h.tile_counts().map(|c| c - 1)] {
            let e = *f.tile_entry(t).unwrap();
            for pos in [e.offset, e.offset + e.len / 2, e.offset + e.len - 1] {
                copy_with(&p, &bad, |b| b[pos as usize] ^= 0x80);
                let g = Fvs::open(&bad).unwrap();
                let (lo, hi) = h.tile_box(t);
                let n = (0..3).map(|a| hi[a] - lo[a]).product();
                let mut out = vec![C32::new(0.0, 0.0); n];
                let err = g.read_box(lo, hi, &mut out).unwrap_err().to_string();
                assert!(err.contains(&format!("tile {t:?}")) && err.contains("checksum"), "{err}");
                assert!(g.verify_all().is_err());
                // Other tiles stay readable.
                let other = if t == [0, 0, 0] { [0, 0, 1] } else { [0, 0, 0] };
                let (lo, hi) = h.tile_box(other);
                let n = (0..3).map(|a| hi[a] - lo[a]).product();
                let mut out = vec![C32::new(0.0, 0.0); n];
                g.read_box(lo, hi, &mut out).unwrap();
            }
        }
    }
}

#[test]
fn wrong_magic_version_and_absurd_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _, _) = write(dir.path(), [9, 7, 5], [2, 3, 2], 0);
    let bad = dir.path().join("bad.fvs");
    let check = |f: &dyn Fn(&mut Vec<u8>), want: &str| {
        copy_with(&p, &bad, |b| {
            f(b);
            fix_header_crc(b);
        });
        let e = Fvs::open(&bad).err().unwrap_or_else(|| panic!("accepted: {want}")).to_string();
        assert!(e.contains(want), "expected '{want}' in '{e}'");
    };
    check(&|b| b[1] = b'X', "magic");
    check(&|b| b[8..12].copy_from_slice(&3u32.to_le_bytes()), "version 3");
    check(&|b| b[8..12].copy_from_slice(&0u32.to_le_bytes()), "version 0");
    check(&|b| b[124] = 9, "border fill code 9");
    // Version 1 had byte 124 reserved: a version-1 file is zero-filled, and a non-zero byte there
    // is refused.
    check(&|b| b[8..12].copy_from_slice(&1u32.to_le_bytes()), "version 1 file with a non-zero reserved byte 124");
    check(&|b| b[12..16].copy_from_slice(&0x0403_0201u32.to_le_bytes()), "big-endian");
    // Absurd extents: dims_orig, dims, tile, summary brick, near u64::MAX and 2^40.
    for (off, v) in [(24usize, u64::MAX), (72, 1u64 << 40), (80, 0), (152, u64::MAX), (176, 0), (48, u64::MAX - 1)] {
        check(&|b: &mut Vec<u8>| b[off..off + 8].copy_from_slice(&v.to_le_bytes()), "");
    }
    // Stored dims consistent with a huge index: rejected for the index/file length, no allocation.
    check(
        &|b: &mut Vec<u8>| {
            for a in 0..3 {
                b[72 + 8 * a..80 + 8 * a].copy_from_slice(&(1u64 << 16).to_le_bytes());
            }
        },
        "",
    );
    // Index offset beyond the file.
    check(&|b| b[208..216].copy_from_slice(&(1u64 << 50).to_le_bytes()), "outside");
    // Random garbage of many lengths.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for n in [0usize, 3, 8, 511, 512, 513, 5000] {
        let g: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
        std::fs::write(&bad, &g).unwrap();
        assert!(Fvs::open(&bad).is_err());
    }
}

#[test]
fn random_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for level in [0u8, 2] {
        let (p, _, _) = write(dir.path(), [9, 7, 5], [2, 3, 2], level);
        let len = std::fs::metadata(&p).unwrap().len() as usize;
        let bad = dir.path().join("r.fvs");
        for _ in 0..300 {
            copy_with(&p, &bad, |b| {
                for _ in 0..rng.gen_range(1..4) {
                    let i = rng.gen_range(0..len);
                    b[i] = rng.gen();
                }
                if rng.gen_bool(0.3) {
                    fix_header_crc(b);
                }
            });
            let _ = open_and_read(&bad);
        }
    }
}

#[test]
fn concurrent_reads_from_threads() {
    fn assert_sync<T: Send + Sync>() {}
    assert_sync::<Fvs>();
    let dir = tempfile::tempdir().unwrap();
    for level in [0u8, 1] {
        let (p, h, s) = write(dir.path(), [16, 12, 10], [4, 4, 4], level);
        let f = Fvs::open(&p).unwrap();
        let hd = h.half_dims();
        std::thread::scope(|sc| {
            for t in 0..4usize {
                let (f, s) = (&f, &s);
                sc.spawn(move || {
                    for rep in 0..20usize {
                        let y0 = (t + rep) % hd[1];
                        let (lo, hi) = ([0, y0, 0], [hd[0], (y0 + 3).min(hd[1]), hd[2]]);
                        let want = expect_box(s, hd, lo, hi);
                        let mut got = vec![C32::new(0.0, 0.0); want.len()];
                        f.read_box(lo, hi, &mut got).unwrap();
                        assert_eq!(got, want);
                    }
                });
            }
        });
    }
}

#[test]
fn version_1_files_are_read_as_zero_filled() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _, _) = write(dir.path(), [9, 7, 5], [2, 3, 2], 0);
    let v1 = dir.path().join("v1.fvs");
    copy_with(&p, &v1, |b| {
        b[8..12].copy_from_slice(&1u32.to_le_bytes());
        b[124] = 0;
        fix_header_crc(b);
    });
    let f = Fvs::open(&v1).unwrap();
    assert_eq!(f.header().fill, header::BorderFill::Zero);
    open_and_read(&v1).unwrap();
    // What this build writes is version 2 with the fill at byte 124.
    let b = std::fs::read(&p).unwrap();
    assert_eq!(u32::from_le_bytes(b[8..12].try_into().unwrap()), header::VERSION);
    assert_eq!(header::VERSION, 2);
    assert_eq!(b[124], header::BorderFill::Slope.code());
}
