//! The fixed 512-byte `.fvs` header and the 24-byte tile index entries (docs/FORMAT.md): encoding,
//! decoding and validation with checked arithmetic. Consumes raw bytes, produces a validated
//! [`FvsHeader`] whose derived sizes (half dims, tile counts, summary counts) can be trusted.

use crate::spectral::Window;
use crate::volume::Dtype;
use crate::{Error, Result};
use std::path::Path;

/// File magic: PNG-style, catches text-mode and 7-bit transfers.
pub const MAGIC: [u8; 8] = *b"\x89FVS\r\n\x1a\n";
/// Version 2 added the border fill (byte 124); version 1 files (always zero-filled) are read as such.
pub const VERSION: u32 = 2;
/// The oldest version this build reads.
pub const OLDEST_VERSION: u32 = 1;
/// Written little-endian; a big-endian writer would produce 04 03 02 01 on disk.
pub const ENDIAN_MARKER: u32 = 0x0102_0304;
pub const HEADER_LEN: usize = 512;
pub const INDEX_ENTRY_LEN: usize = 24;
/// Tiles start at multiples of this (mmap-friendly, one page on x86-64).
pub const ALIGN: u64 = 4096;
/// Largest accepted extent per axis (2^24 voxels): keeps every derived product far from overflow.
pub const MAX_EXTENT: usize = 1 << 24;
/// Largest accepted tile or summary brick extent.
pub const MAX_TILE: usize = 1 << 12;
/// Largest accepted number of complex samples in one tile (256 MiB of complex64).
pub const MAX_TILE_ELEMS: usize = 1 << 25;

/// Everything the renderer needs to know about a stored half-spectrum.
#[derive(Clone, Debug, PartialEq)]
pub struct FvsHeader {
    /// Extents of the input volume.
    pub dims_orig: [usize; 3],
    /// Offset of input voxel (0,0,0) inside the stored (padded) volume, per axis: the zero border on
    /// the low side. The high side holds at least as many zeros (more when padded to a smooth size).
    pub border: [usize; 3],
    /// Stored (padded, smooth) extents N.
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub dtype: Dtype,
    /// Range of the input voxels (original units, after any non-finite replacement).
    pub value_min: f64,
    pub value_max: f64,
    /// Mean of the padded volume (f64); the stored spectrum is that of (padded − mean).
    pub mean: f64,
    pub window: Window,
    /// Tile (brick) extents in half-spectrum coordinates [kx, ky, kz].
    pub tile: [usize; 3],
    /// zstd level, 0 = uncompressed.
    pub compression: u8,
    /// Number of non-finite input voxels replaced by 0 (`--nonfinite zero`).
    pub nonfinite_replaced: u64,
    /// Summary brick extents (spatial, stored voxel coordinates).
    pub summary_brick: [usize; 3],
    /// What the border between the input and its periodic copy holds (prep::fill).
    pub fill: BorderFill,
}

/// What fv-prep stores in the border (docs/FORMAT.md, `prep::fill`): zeros (the thesis), or a blend
/// of the two opposite faces' polynomial continuations matching their values (`Blend`), values and
/// slopes (`Slope`) or values, slopes and curvatures (`Curvature`); or (`Predict`) each x and y
/// line continued beyond its faces by a linear predictor fitted to the line, then closed by the
/// `Slope` blend (z: the `Slope` blend).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum BorderFill {
    Zero,
    Blend,
    Slope,
    Curvature,
    Predict,
}

impl BorderFill {
    pub const ALL: [BorderFill; 5] =
        [BorderFill::Zero, BorderFill::Blend, BorderFill::Slope, BorderFill::Curvature, BorderFill::Predict];

    /// The name on the command line and in `--print-plan`.
    pub const fn name(self) -> &'static str {
        match self {
            BorderFill::Zero => "zero",
            BorderFill::Blend => "blend",
            BorderFill::Slope => "slope",
            BorderFill::Curvature => "curvature",
            BorderFill::Predict => "predict",
        }
    }

    pub fn from_name(s: &str) -> Option<BorderFill> {
        BorderFill::ALL.into_iter().find(|f| f.name() == s.to_ascii_lowercase())
    }

    /// Samples per face that the fill's polynomial blend continues (0 for zeros; `Predict` closes
    /// with the `Slope` blend).
    pub fn taps(self) -> usize {
        match self {
            BorderFill::Zero => 0,
            BorderFill::Blend => 1,
            BorderFill::Slope | BorderFill::Predict => 2,
            BorderFill::Curvature => 3,
        }
    }

    pub fn code(self) -> u8 {
        match self {
            BorderFill::Zero => 0,
            BorderFill::Blend => 1,
            BorderFill::Slope => 2,
            BorderFill::Curvature => 3,
            BorderFill::Predict => 4,
        }
    }

    pub fn from_code(c: u8) -> Option<BorderFill> {
        BorderFill::ALL.into_iter().find(|f| f.code() == c)
    }
}

impl FvsHeader {
    /// `[Nx/2+1, Ny, Nz]`: the stored half-spectrum extents.
    pub fn half_dims(&self) -> [usize; 3] {
        [self.dims[0] / 2 + 1, self.dims[1], self.dims[2]]
    }
    /// Number of tiles along each half-spectrum axis.
    pub fn tile_counts(&self) -> [usize; 3] {
        let h = self.half_dims();
        [0, 1, 2].map(|a| h[a].div_ceil(self.tile[a]))
    }
    pub fn num_tiles(&self) -> usize {
        let c = self.tile_counts();
        c[0] * c[1] * c[2]
    }
    /// Summary bricks along each spatial axis.
    pub fn summary_counts(&self) -> [usize; 3] {
        [0, 1, 2].map(|a| self.dims[a].div_ceil(self.summary_brick[a]))
    }
    /// File-order index of tile (tx, ty, tz): z-columns contiguous, columns x fastest then y.
    pub fn tile_index(&self, t: [usize; 3]) -> usize {
        let c = self.tile_counts();
        (t[0] + c[0] * t[1]) * c[2] + t[2]
    }
    /// Inverse of [`tile_index`](Self::tile_index).
    pub fn tile_coords(&self, i: usize) -> [usize; 3] {
        let c = self.tile_counts();
        let col = i / c[2];
        [col % c[0], col / c[0], i % c[2]]
    }
    /// Half-spectrum box [lo, hi) covered by tile t (partial at the high edges).
    pub fn tile_box(&self, t: [usize; 3]) -> ([usize; 3], [usize; 3]) {
        let h = self.half_dims();
        let lo = [0, 1, 2].map(|a| t[a] * self.tile[a]);
        let hi = [0, 1, 2].map(|a| (lo[a] + self.tile[a]).min(h[a]));
        (lo, hi)
    }
    /// Uncompressed byte length of tile t.
    pub fn tile_raw_len(&self, t: [usize; 3]) -> usize {
        let (lo, hi) = self.tile_box(t);
        (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]) * 8
    }

    /// Checks every field a reader relies on; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |what: String| Err(Error::invalid(path, what));
        for a in 0..3 {
            if self.dims_orig[a] == 0 || self.dims_orig[a] > MAX_EXTENT {
                return bad(format!("original extent {} on axis {a} out of range 1..={MAX_EXTENT}", self.dims_orig[a]));
            }
            if self.dims[a] == 0 || self.dims[a] > MAX_EXTENT {
                return bad(format!("stored extent {} on axis {a} out of range 1..={MAX_EXTENT}", self.dims[a]));
            }
            if self.border[a] > MAX_EXTENT || self.border[a] + self.dims_orig[a] > self.dims[a] {
                return bad(format!(
                    "axis {a}: border {} + original extent {} exceeds stored extent {}",
                    self.border[a], self.dims_orig[a], self.dims[a]
                ));
            }
            if self.tile[a] == 0 || self.tile[a] > MAX_TILE {
                return bad(format!("tile extent {} on axis {a} out of range 1..={MAX_TILE}", self.tile[a]));
            }
            if self.summary_brick[a] == 0 || self.summary_brick[a] > MAX_TILE {
                return bad(format!("summary brick extent {} on axis {a} out of range", self.summary_brick[a]));
            }
            if !(self.spacing[a].is_finite() && self.spacing[a] > 0.0) {
                return bad(format!("spacing {} on axis {a} is not a positive finite number", self.spacing[a]));
            }
        }
        if self.tile.iter().product::<usize>() > MAX_TILE_ELEMS {
            return bad(format!("tile {:?} holds more than {MAX_TILE_ELEMS} samples", self.tile));
        }
        // With extents ≤ 2^24 the voxel count fits in 72 bits at most, so check it explicitly.
        let n = self.dims.iter().try_fold(1u64, |acc, &d| acc.checked_mul(d as u64));
        match n {
            Some(n) if n <= (1u64 << 48) => {}
            _ => return bad(format!("stored dims {:?} are absurdly large", self.dims)),
        }
        if !(self.mean.is_finite() && self.value_min.is_finite() && self.value_max.is_finite()) {
            return bad("mean or value range is not finite".into());
        }
        if self.value_min > self.value_max {
            return bad(format!("value range [{}, {}] is reversed", self.value_min, self.value_max));
        }
        if self.compression > 22 {
            return bad(format!("zstd level {} out of range 0..=22", self.compression));
        }
        Ok(())
    }
}

/// Where the index and summary live, plus the file length the writer produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Layout {
    pub index_offset: u64,
    pub index_len: u64,
    pub index_crc: u32,
    pub summary_offset: u64,
    pub summary_len: u64,
    pub summary_crc: u32,
    pub data_offset: u64,
    pub file_len: u64,
}

/// One tile of the index: byte offset (aligned), stored length, CRC32 of the stored bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct TileEntry {
    pub offset: u64,
    pub len: u64,
    pub crc: u32,
}

pub fn window_code(w: Window) -> u8 {
    match w {
        Window::None => 0,
        Window::Hamming => 1,
        Window::Hann => 2,
    }
}

pub fn window_from_code(c: u8) -> Option<Window> {
    match c {
        0 => Some(Window::None),
        1 => Some(Window::Hamming),
        2 => Some(Window::Hann),
        _ => None,
    }
}

struct Put<'a>(&'a mut [u8], usize);
impl Put<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.0[self.1..self.1 + b.len()].copy_from_slice(b);
        self.1 += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }
    fn dims(&mut self, d: [usize; 3]) {
        d.iter().for_each(|&x| self.u64(x as u64));
    }
}

struct Get<'a>(&'a [u8], usize);
impl Get<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.0[self.1..self.1 + N]);
        self.1 += N;
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    /// u64 extents; values beyond usize or MAX_EXTENT·16 are mapped to usize::MAX so that
    /// validation rejects them instead of truncating.
    fn dims(&mut self) -> [usize; 3] {
        [0; 3].map(|_| {
            let v = self.u64();
            usize::try_from(v).unwrap_or(usize::MAX)
        })
    }
}

/// Encodes the header; the CRC of bytes 0..508 goes into bytes 508..512.
pub fn encode_header(h: &FvsHeader, l: &Layout) -> [u8; HEADER_LEN] {
    let mut buf = [0u8; HEADER_LEN];
    let mut p = Put(&mut buf, 0);
    p.bytes(&MAGIC);
    p.u32(VERSION);
    p.u32(ENDIAN_MARKER);
    p.u32(HEADER_LEN as u32);
    p.u32(0); // flags, reserved
    p.dims(h.dims_orig); // 24
    p.dims(h.border); // 48
    p.dims(h.dims); // 72
    h.spacing.iter().for_each(|&s| p.f64(s)); // 96
    p.u8(h.dtype.code()); // 120
    p.u8(window_code(h.window));
    p.u8(h.compression);
    p.u8(1); // sample type: 1 = complex64 little-endian (re, im)
    p.u8(h.fill.code()); // 124 (version 2; reserved 0 = zero fill in version 1)
    p.bytes(&[0; 3]); // 125: reserved
    p.f64(h.value_min); // 128
    p.f64(h.value_max);
    p.f64(h.mean);
    p.dims(h.tile); // 152
    p.dims(h.summary_brick); // 176
    p.u64(h.nonfinite_replaced); // 200
    p.u64(l.index_offset); // 208
    p.u64(l.index_len);
    p.u64(l.summary_offset); // 224
    p.u64(l.summary_len);
    p.u64(l.data_offset); // 240
    p.u64(l.file_len);
    p.u32(l.index_crc); // 256
    p.u32(l.summary_crc);
    debug_assert_eq!(p.1, 264);
    let crc = crc32fast::hash(&buf[..HEADER_LEN - 4]);
    buf[HEADER_LEN - 4..].copy_from_slice(&crc.to_le_bytes());
    buf
}

/// Decodes and validates the header (magic, version, endianness, CRC, every field).
pub fn decode_header(path: &Path, buf: &[u8]) -> Result<(FvsHeader, Layout)> {
    let bad = |what: String| Error::invalid(path, what);
    if buf.len() < HEADER_LEN {
        return Err(bad(format!("file is {} bytes, shorter than the {HEADER_LEN}-byte .fvs header", buf.len())));
    }
    let buf = &buf[..HEADER_LEN];
    if buf[..8] != MAGIC {
        return Err(bad("not an .fvs file (bad magic)".into()));
    }
    let mut g = Get(buf, 8);
    let version = g.u32();
    let marker = g.u32();
    if marker == ENDIAN_MARKER.swap_bytes() {
        return Err(Error::unsupported(path, "big-endian .fvs file"));
    }
    if marker != ENDIAN_MARKER {
        return Err(bad(format!("bad endianness marker {marker:#010x}")));
    }
    if !(OLDEST_VERSION..=VERSION).contains(&version) {
        return Err(Error::unsupported(
            path,
            format!(".fvs version {version} (this build reads versions {OLDEST_VERSION} to {VERSION}; re-run fv-prep)"),
        ));
    }
    let stored = u32::from_le_bytes(buf[HEADER_LEN - 4..].try_into().expect("4 bytes"));
    let crc = crc32fast::hash(&buf[..HEADER_LEN - 4]);
    if stored != crc {
        return Err(bad(format!("header checksum mismatch (stored {stored:#010x}, computed {crc:#010x})")));
    }
    let header_len = g.u32();
    if header_len as usize != HEADER_LEN {
        return Err(bad(format!("header length {header_len}, expected {HEADER_LEN}")));
    }
    let _flags = g.u32();
    let dims_orig = g.dims();
    let border = g.dims();
    let dims = g.dims();
    let spacing = [g.f64(), g.f64(), g.f64()];
    let dtype_code = g.u8();
    let window_c = g.u8();
    let compression = g.u8();
    let sample = g.u8();
    let fill_c = g.u8();
    let _ = g.take::<3>();
    // Version 1 had the whole u32 at 124 reserved (0): its files are zero-filled.
    if version == 1 && fill_c != 0 {
        return Err(bad(format!("version 1 file with a non-zero reserved byte 124 ({fill_c})")));
    }
    let fill = BorderFill::from_code(fill_c).ok_or_else(|| bad(format!("unknown border fill code {fill_c}")))?;
    let dtype = Dtype::from_code(dtype_code).ok_or_else(|| bad(format!("unknown input dtype code {dtype_code}")))?;
    let window = window_from_code(window_c).ok_or_else(|| bad(format!("unknown window code {window_c}")))?;
    if sample != 1 {
        return Err(Error::unsupported(path, format!("sample type {sample} (only 1 = complex64)")));
    }
    let value_min = g.f64();
    let value_max = g.f64();
    let mean = g.f64();
    let tile = g.dims();
    let summary_brick = g.dims();
    let nonfinite_replaced = g.u64();
    let l = Layout {
        index_offset: g.u64(),
        index_len: g.u64(),
        summary_offset: g.u64(),
        summary_len: g.u64(),
        data_offset: g.u64(),
        file_len: g.u64(),
        index_crc: g.u32(),
        summary_crc: g.u32(),
    };
    let h = FvsHeader {
        dims_orig,
        border,
        dims,
        spacing,
        dtype,
        value_min,
        value_max,
        mean,
        window,
        tile,
        compression,
        nonfinite_replaced,
        summary_brick,
        fill,
    };
    h.validate(path)?;
    Ok((h, l))
}

pub fn encode_index(entries: &[TileEntry]) -> Vec<u8> {
    let mut out = vec![0u8; entries.len() * INDEX_ENTRY_LEN];
    for (e, chunk) in entries.iter().zip(out.chunks_exact_mut(INDEX_ENTRY_LEN)) {
        chunk[0..8].copy_from_slice(&e.offset.to_le_bytes());
        chunk[8..16].copy_from_slice(&e.len.to_le_bytes());
        chunk[16..20].copy_from_slice(&e.crc.to_le_bytes());
    }
    out
}

pub fn decode_index(buf: &[u8]) -> Vec<TileEntry> {
    buf.chunks_exact(INDEX_ENTRY_LEN)
        .map(|c| TileEntry {
            offset: u64::from_le_bytes(c[0..8].try_into().expect("8")),
            len: u64::from_le_bytes(c[8..16].try_into().expect("8")),
            crc: u32::from_le_bytes(c[16..20].try_into().expect("4")),
        })
        .collect()
}

pub fn align_up(x: u64) -> Option<u64> {
    x.checked_add(ALIGN - 1).map(|v| v / ALIGN * ALIGN)
}
