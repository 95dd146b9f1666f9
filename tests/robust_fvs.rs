//! Damaged `.fvs` files (issue 6): truncation at many cut points, every header byte flipped, flipped
//! index / summary / tile bytes (the tile is named in the error), wrong magic / version / endianness
//! with a valid header CRC, absurd header fields, and a file truncated (or rewritten) after it was
//! opened — through the library and through the real `fv-render`. Nothing may panic, allocate from
//! an unvalidated size, return wrong data or die of SIGBUS.

use fv::store::header::{self, Layout, HEADER_LEN};
use fv::store::{Fvs, FvsHeader};
use fv::synth::Field;
use fv::volume::{Dtype, PlaneReader, VolumeMeta};
use fv::C32;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::Command;

const RENDER: &str = env!("CARGO_BIN_EXE_fv-render");

struct Mem {
    meta: VolumeMeta,
    data: Vec<f32>,
}

impl PlaneReader for Mem {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> fv::Result<()> {
        let n = out.len();
        out.copy_from_slice(&self.data[z * n..(z + 1) * n]);
        Ok(())
    }
}

/// A 12×11×10 band-limited volume in 4³ tiles (dozens of tiles), raw or zstd level 3.
fn make_fvs(dir: &Path, compression: u8) -> PathBuf {
    let field = fv::synth::Bandlimited::new([12, 11, 10], 5);
    let d = field.dims();
    let mut data = vec![0f32; d[0] * d[1] * d[2]];
    for z in 0..d[2] {
        fv::synth::sample_plane(&field, z, &mut data[z * d[0] * d[1]..(z + 1) * d[0] * d[1]]);
    }
    let mut vol =
        Mem { meta: VolumeMeta { dims: d, spacing: [1.0; 3], dtype: Dtype::F32, source: "memory".into() }, data };
    let opts = fv::prep::PrepOptions { tile: Some([4, 4, 4]), compression, threads: 1, ..Default::default() };
    let plan = fv::prep::PrepPlan::new(&vol.meta, &opts).unwrap();
    let out = dir.join(format!("v{compression}.fvs"));
    fv::prep::run(&mut vol, &plan, &out, true).unwrap();
    out
}

fn read_all(f: &Fvs) -> fv::Result<Vec<C32>> {
    let h = f.header().half_dims();
    let mut out = vec![C32::new(0.0, 0.0); h[0] * h[1] * h[2]];
    f.read_box([0; 3], h, &mut out)?;
    Ok(out)
}

fn layout_of(bytes: &[u8]) -> (FvsHeader, Layout) {
    header::decode_header(Path::new("x"), bytes).unwrap()
}

fn open_err(p: &Path) -> fv::Error {
    match Fvs::open(p) {
        Ok(_) => panic!("{} opened although damaged", p.display()),
        Err(e) => e,
    }
}

/// fv-render on a damaged file: exit 3, one line naming the file and containing `needle`.
fn render_rejects(p: &Path, needle: &str) {
    let png = p.with_extension("png");
    let o = Command::new(RENDER).arg(p).arg("-o").arg(&png).arg("-q").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{}: {err}", p.display());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("fv-render: ") && err.contains(p.to_str().unwrap()), "{err}");
    assert!(err.contains(needle), "{err:?} should contain {needle:?}");
    assert!(!png.exists());
}

#[test]
fn truncated_at_many_cut_points() {
    let d = tempfile::tempdir().unwrap();
    for comp in [0, 3] {
        let src = make_fvs(d.path(), comp);
        let bytes = std::fs::read(&src).unwrap();
        let (_, l) = layout_of(&bytes);
        let f = Fvs::open(&src).unwrap();
        let c = f.header().tile_counts();
        let mut cuts = vec![0, 1, 7, 8, 12, 100, 508, 511, 512, 513];
        cuts.extend([l.index_offset + 1, l.index_offset + l.index_len / 2, l.summary_offset, l.summary_offset + 3]);
        cuts.extend([l.data_offset - 1, l.data_offset, l.data_offset + 1]);
        for tz in 0..c[2] {
            let e = *f.tile_entry([0, 0, tz]).unwrap();
            cuts.extend([e.offset, e.offset + e.len / 2, e.offset + e.len - 1, e.offset + e.len]);
        }
        cuts.push(bytes.len() as u64 - 1);
        drop(f);
        let cut = d.path().join("cut.fvs");
        for &n in &cuts {
            assert!(n < bytes.len() as u64);
            std::fs::write(&cut, &bytes[..n as usize]).unwrap();
            let e = open_err(&cut);
            assert_eq!(e.exit_code(), 3, "cut at {n}: {e}");
            assert!(e.to_string().contains("cut.fvs"), "{e}");
        }
        // Appended bytes are refused too (the header records the length).
        let mut longer = bytes.clone();
        longer.push(0);
        std::fs::write(&cut, &longer).unwrap();
        assert!(open_err(&cut).to_string().contains("truncated or appended"));
        for n in [100, 512, bytes.len() - 1] {
            std::fs::write(&cut, &bytes[..n]).unwrap();
            render_rejects(&cut, "bytes");
        }
    }
}

#[test]
fn every_flipped_header_byte_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let src = make_fvs(d.path(), 0);
    let bytes = std::fs::read(&src).unwrap();
    let bad = d.path().join("flip.fvs");
    for i in 0..HEADER_LEN {
        for bit in [0x01u8, 0x80] {
            let mut b = bytes.clone();
            b[i] ^= bit;
            std::fs::write(&bad, &b).unwrap();
            let e = open_err(&bad);
            assert_eq!(e.exit_code(), 3, "byte {i}: {e}");
        }
    }
    let mut b = bytes.clone();
    b[300] ^= 4; // a reserved byte: only the CRC notices
    std::fs::write(&bad, &b).unwrap();
    assert!(open_err(&bad).to_string().contains("header checksum mismatch"));
    render_rejects(&bad, "header checksum mismatch");
}

#[test]
fn flipped_index_and_summary_bytes() {
    let d = tempfile::tempdir().unwrap();
    let src = make_fvs(d.path(), 0);
    let bytes = std::fs::read(&src).unwrap();
    let (_, l) = layout_of(&bytes);
    let bad = d.path().join("flip.fvs");
    for i in l.index_offset..l.index_offset + l.index_len {
        let mut b = bytes.clone();
        b[i as usize] ^= 0x10;
        std::fs::write(&bad, &b).unwrap();
        let e = open_err(&bad);
        assert!(e.to_string().contains("index checksum mismatch"), "byte {i}: {e}");
    }
    for i in l.summary_offset..l.summary_offset + l.summary_len {
        let mut b = bytes.clone();
        b[i as usize] ^= 0x10;
        std::fs::write(&bad, &b).unwrap();
        let e = open_err(&bad);
        assert!(e.to_string().contains("summary checksum mismatch"), "byte {i}: {e}");
    }
    render_rejects(&bad, "summary checksum mismatch");
}

#[test]
fn flipped_tile_bytes_name_the_tile() {
    let d = tempfile::tempdir().unwrap();
    for comp in [0, 3] {
        let src = make_fvs(d.path(), comp);
        let bytes = std::fs::read(&src).unwrap();
        let f = Fvs::open(&src).unwrap();
        let good = read_all(&f).unwrap();
        let n = f.header().num_tiles();
        let h = f.header().clone();
        drop(f);
        let bad = d.path().join(format!("tile{comp}.fvs"));
        for i in [0, 1, n / 2, n - 1] {
            let t = h.tile_coords(i);
            let e = *Fvs::open(&src).unwrap().tile_entry(t).unwrap();
            for at in [0, e.len / 2, e.len - 1] {
                let mut b = bytes.clone();
                b[(e.offset + at) as usize] ^= 0x40;
                std::fs::write(&bad, &b).unwrap();
                // The index is intact, so open succeeds (it does not read tiles) ...
                let f = Fvs::open(&bad).unwrap();
                let want = format!("tile {t:?} (#{i}): checksum mismatch");
                let e1 = f.verify_all().unwrap_err();
                assert!(e1.to_string().contains(&want), "{e1} should contain {want}");
                assert_eq!(e1.exit_code(), 3);
                let e2 = read_all(&f).unwrap_err();
                assert!(e2.to_string().contains(&want), "{e2}");
                // ... and a box that does not touch the tile still reads the right values.
                let (tlo, _) = h.tile_box(t);
                if tlo[2] >= 4 {
                    let hd = h.half_dims();
                    let mut part = vec![C32::new(0.0, 0.0); hd[0] * hd[1] * 4];
                    f.read_box([0, 0, 0], [hd[0], hd[1], 4], &mut part).unwrap();
                    assert_eq!(part[..], good[..part.len()]);
                }
            }
        }
        render_rejects(&bad, "checksum mismatch");
    }
}

/// Rewrites the header of `bytes` with `edit` applied to its first 508 bytes and a fresh CRC.
fn patched(bytes: &[u8], edit: impl Fn(&mut [u8])) -> Vec<u8> {
    let mut b = bytes.to_vec();
    edit(&mut b[..HEADER_LEN]);
    let crc = crc32fast::hash(&b[..HEADER_LEN - 4]);
    b[HEADER_LEN - 4..HEADER_LEN].copy_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn wrong_magic_version_endianness_with_a_valid_crc() {
    let d = tempfile::tempdir().unwrap();
    let src = make_fvs(d.path(), 0);
    let bytes = std::fs::read(&src).unwrap();
    let bad = d.path().join("h.fvs");
    let cases: Vec<(Vec<u8>, &str, u8)> = vec![
        (patched(&bytes, |h| h[1] = b'X'), "bad magic", 3),
        (patched(&bytes, |h| h[8..12].copy_from_slice(&3u32.to_le_bytes())), ".fvs version 3", 3),
        (patched(&bytes, |h| h[12..16].copy_from_slice(&0x0102_0304u32.to_be_bytes())), "big-endian", 3),
        (patched(&bytes, |h| h[12..16].copy_from_slice(&7u32.to_le_bytes())), "endianness marker", 3),
        (patched(&bytes, |h| h[16..20].copy_from_slice(&1024u32.to_le_bytes())), "header length", 3),
        (patched(&bytes, |h| h[120] = 99), "dtype code", 3),
        (patched(&bytes, |h| h[121] = 9), "window code", 3),
        (patched(&bytes, |h| h[123] = 2), "sample type", 3),
    ];
    for (b, needle, code) in cases {
        std::fs::write(&bad, &b).unwrap();
        let e = open_err(&bad);
        assert!(e.to_string().contains(needle), "{e} should contain {needle}");
        assert_eq!(e.exit_code(), code);
    }
    // A PNG or a text file is not an .fvs.
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\n".repeat(100)).unwrap();
    render_rejects(&bad, "bad magic");
}

#[test]
fn absurd_header_fields_are_refused_before_use() {
    let d = tempfile::tempdir().unwrap();
    let src = make_fvs(d.path(), 0);
    let bytes = std::fs::read(&src).unwrap();
    let (h0, l0) = layout_of(&bytes);
    let bad = d.path().join("a.fvs");
    let mut headers: Vec<(FvsHeader, Layout)> = Vec::new();
    let mut push = |f: &dyn Fn(&mut FvsHeader, &mut Layout)| {
        let (mut h, mut l) = (h0.clone(), l0);
        f(&mut h, &mut l);
        headers.push((h, l));
    };
    push(&|h, _| h.dims = [1 << 40, 1 << 40, 1 << 40]);
    push(&|h, _| h.dims = [1 << 24, 1 << 24, 1 << 24]);
    push(&|h, _| h.dims_orig = [0, 5, 5]);
    push(&|h, _| h.border = [usize::MAX, 0, 0]);
    push(&|h, _| h.tile = [0, 4, 4]);
    push(&|h, _| h.tile = [4096, 4096, 4096]);
    push(&|h, _| h.summary_brick = [0, 1, 1]);
    push(&|h, _| h.spacing = [f64::NAN, 1.0, 1.0]);
    push(&|h, _| h.spacing = [-1.0, 1.0, 1.0]);
    push(&|h, _| h.mean = f64::INFINITY);
    push(&|h, _| (h.value_min, h.value_max) = (2.0, 1.0));
    push(&|h, _| h.compression = 200);
    push(&|_, l| l.file_len = u64::MAX);
    push(&|_, l| l.index_len = u64::MAX - 7);
    push(&|_, l| l.index_offset = u64::MAX - 10);
    push(&|_, l| l.summary_offset = u64::MAX);
    push(&|_, l| l.summary_len += 8);
    push(&|_, l| l.data_offset = l.data_offset + 1);
    push(&|_, l| l.data_offset = 0);
    push(&|_, l| l.index_offset = 0);
    for (i, (h, l)) in headers.iter().enumerate() {
        let mut b = bytes.clone();
        // Bypasses validation on purpose: encode_header writes whatever it is given.
        b[..HEADER_LEN].copy_from_slice(&header::encode_header(h, l));
        std::fs::write(&bad, &b).unwrap();
        let e = open_err(&bad);
        assert_eq!(e.exit_code(), 3, "case {i}: {e}");
    }
    // A tile entry pointing outside the file, with a re-computed index CRC.
    let mut b = bytes.clone();
    let io = l0.index_offset as usize;
    b[io..io + 8].copy_from_slice(&(1u64 << 62).to_le_bytes());
    let crc = crc32fast::hash(&b[io..io + l0.index_len as usize]);
    let mut l = l0;
    l.index_crc = crc;
    b[..HEADER_LEN].copy_from_slice(&header::encode_header(&h0, &l));
    std::fs::write(&bad, &b).unwrap();
    let e = open_err(&bad);
    assert!(e.to_string().contains("tile [0, 0, 0] (#0)"), "{e}");
}

#[test]
fn truncated_or_rewritten_after_open_is_an_error() {
    let d = tempfile::tempdir().unwrap();
    for comp in [0, 3] {
        let src = make_fvs(d.path(), comp);
        let bytes = std::fs::read(&src).unwrap();
        let f = Fvs::open(&src).unwrap();
        let good = read_all(&f).unwrap();
        // Truncated between open and read: the length check fires.
        let file = std::fs::OpenOptions::new().write(true).open(&src).unwrap();
        file.set_len(bytes.len() as u64 / 2).unwrap();
        let e = read_all(&f).unwrap_err();
        assert!(e.to_string().contains("changed size"), "{e}");
        assert!(f.verify_all().is_err());
        // Same length again but the tail zeroed: the tile CRCs fire (a map would have shown zeros).
        file.set_len(bytes.len() as u64).unwrap();
        let e = read_all(&f).unwrap_err();
        assert!(e.to_string().contains("checksum mismatch"), "{e}");
        // Restored: reads succeed again with the original values.
        std::fs::write(&src, &bytes).unwrap();
        assert_eq!(read_all(&f).unwrap(), good);
    }
}

#[test]
fn truncation_racing_reads_never_faults_or_lies() {
    // One thread truncates and restores the file while others read it: every read either fails with
    // a typed error or returns exactly the original values (with an mmap this could die of SIGBUS).
    let d = tempfile::tempdir().unwrap();
    let src = make_fvs(d.path(), 0);
    let bytes = std::fs::read(&src).unwrap();
    let f = Fvs::open(&src).unwrap();
    let good = read_all(&f).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (mut oks, mut errs) = (0, 0);
    std::thread::scope(|s| {
        s.spawn(|| {
            let w = std::fs::OpenOptions::new().write(true).open(&src).unwrap();
            for _ in 0..300 {
                w.set_len(bytes.len() as u64 / 3).unwrap();
                std::thread::yield_now();
                use std::os::unix::fs::FileExt;
                w.write_all_at(&bytes, 0).unwrap();
                std::thread::yield_now();
            }
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
        });
        while !stop.load(std::sync::atomic::Ordering::SeqCst) {
            match read_all(&f) {
                Ok(v) => {
                    assert!(v == good, "a read returned different data");
                    oks += 1;
                }
                Err(e) => {
                    assert_eq!(e.exit_code(), 3, "{e}");
                    errs += 1;
                }
            }
        }
    });
    println!("racing reads: {oks} ok, {errs} refused");
}

#[test]
fn render_of_a_file_truncated_while_running_fails_cleanly() {
    // The real binary: truncate the .fvs while fv-render works on it. It must finish normally (when
    // it was done before the truncation) or exit 3, never die of a signal (SIGBUS).
    let d = tempfile::tempdir().unwrap();
    let synth = env!("CARGO_BIN_EXE_fv-synth");
    let prep = env!("CARGO_BIN_EXE_fv-prep");
    let nrrd = d.path().join("p.nrrd");
    let fvs = d.path().join("p.fvs");
    assert!(Command::new(synth)
        .args(["phantom", "--dims", "96,96,96", "-q", "-o"])
        .arg(&nrrd)
        .status()
        .unwrap()
        .success());
    assert!(Command::new(prep).arg(&nrrd).arg("-o").arg(&fvs).arg("-q").status().unwrap().success());
    let bytes = std::fs::read(&fvs).unwrap();
    let mut refused = 0;
    for attempt in 0..6 {
        std::fs::write(&fvs, &bytes).unwrap();
        let png = d.path().join("p.png");
        let child = Command::new(RENDER)
            .arg(&fvs)
            .arg("-o")
            .arg(&png)
            .args(["-q", "--threads", "1", "--mem", "64M", "--scratch"])
            .arg(d.path())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Wait a little longer each attempt so some truncations land inside the K stage.
        std::thread::sleep(std::time::Duration::from_millis(20 * attempt));
        std::fs::OpenOptions::new().write(true).open(&fvs).unwrap().set_len(bytes.len() as u64 / 2).unwrap();
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.signal(), None, "fv-render died of a signal: {err}");
        match out.status.code() {
            Some(0) => {}
            Some(3) => {
                refused += 1;
                assert_eq!(err.lines().count(), 1, "{err}");
                assert!(err.contains("p.fvs"), "{err}");
                assert!(!png.exists(), "no output after an error");
            }
            c => panic!("unexpected exit {c:?}: {err}"),
        }
        let _ = std::fs::remove_file(&png);
    }
    println!("{refused} of 6 renders saw the truncation");
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left.len(), 2, "scratch or temporary files left: {left:?}");
}
