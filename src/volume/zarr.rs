//! OME-Zarr reader. Consumes an NGFF multiscale image directory: NGFF 0.4 on Zarr v2 (`.zattrs`
//! `multiscales`, array `.zarray`, chunk files), or NGFF 0.5 on Zarr v3 (`zarr.json`, `bytes`
//! codec plus an optional zstd/gzip codec, no sharding); produces z-planes of f32 from one
//! level (0 = full resolution). Codecs: none, zstd, gzip, zlib; blosc and filters are refused
//! with an error naming them. Memory: one row of chunks along z (chunk_z × y × x) is decoded and
//! kept while planes of it are read; when that row would exceed [`SLAB_BUDGET`] each plane
//! decodes its chunks afresh instead.

use super::io::{check_dims, check_plane_request, convert_samples, Rescale};
use super::meta::{Dtype, PlaneReader, VolumeMeta};
use crate::{Error, Result};
use serde_json::Value;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Largest chunk row (bytes) kept decoded between plane requests.
pub const SLAB_BUDGET: u64 = 256 << 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Codec {
    None,
    Zstd,
    Gzip,
    Zlib,
}

/// Description of one multiscale level.
#[derive(Clone, Debug)]
pub struct ZarrLevel {
    /// Path of the level's array relative to the image directory.
    pub path: String,
    /// Array shape in the file's axis order (slowest first).
    pub shape: Vec<u64>,
    /// Spacing along x, y, z (mm).
    pub spacing: [f64; 3],
}

struct ArrayMeta {
    dir: PathBuf,
    shape: Vec<u64>,
    chunks: Vec<u64>,
    dtype: Dtype,
    big_endian: bool,
    codec: Codec,
    fill: f64,
    /// v2 "." or "/" separator, or v3 chunk key prefix/separator.
    v3: bool,
    sep: String,
}

fn jerr(path: &Path, what: impl Into<String>) -> Error {
    Error::invalid(path, what)
}

fn read_json(path: &Path) -> Result<Value> {
    let s = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&s).map_err(|e| jerr(path, format!("bad JSON: {e}")))
}

fn unit_to_mm(u: Option<&str>) -> f64 {
    match u.unwrap_or("") {
        "meter" => 1000.0,
        "centimeter" => 10.0,
        "millimeter" => 1.0,
        "micrometer" => 1e-3,
        "nanometer" => 1e-6,
        "angstrom" => 1e-7,
        "inch" => 25.4,
        "foot" => 304.8,
        _ => 1.0,
    }
}

fn parse_dtype(path: &Path, s: &str) -> Result<(Dtype, bool)> {
    let (be, t) = match s.as_bytes().first() {
        Some(b'<') | Some(b'|') => (false, &s[1..]),
        Some(b'>') => (true, &s[1..]),
        _ => (false, s),
    };
    let dt = match t {
        "u1" | "uint8" => Dtype::U8,
        "i1" | "int8" => Dtype::I8,
        "u2" | "uint16" => Dtype::U16,
        "i2" | "int16" => Dtype::I16,
        "u4" | "uint32" => Dtype::U32,
        "i4" | "int32" => Dtype::I32,
        "f4" | "float32" => Dtype::F32,
        "f8" | "float64" => Dtype::F64,
        _ => return Err(Error::unsupported(path, format!("Zarr dtype {s:?}"))),
    };
    Ok((dt, be))
}

fn u64_list(path: &Path, v: Option<&Value>, what: &str) -> Result<Vec<u64>> {
    v.and_then(|v| v.as_array())
        .ok_or_else(|| jerr(path, format!("missing {what}")))?
        .iter()
        .map(|x| x.as_u64().ok_or_else(|| jerr(path, format!("{what}: {x} is not a size"))))
        .collect()
}

fn fill_value(v: Option<&Value>) -> f64 {
    match v {
        Some(Value::Number(n)) => n.as_f64().unwrap_or(0.0),
        Some(Value::String(s)) if s == "NaN" => f64::NAN,
        Some(Value::String(s)) if s == "Infinity" => f64::INFINITY,
        Some(Value::String(s)) if s == "-Infinity" => f64::NEG_INFINITY,
        _ => 0.0,
    }
}

fn v2_codec(path: &Path, c: &Value) -> Result<Codec> {
    if c.is_null() {
        return Ok(Codec::None);
    }
    match c.get("id").and_then(|i| i.as_str()) {
        Some("zstd") => Ok(Codec::Zstd),
        Some("gzip") => Ok(Codec::Gzip),
        Some("zlib") => Ok(Codec::Zlib),
        Some(other) => {
            Err(Error::unsupported(path, format!("Zarr compressor {other:?} (supported: none, zstd, gzip, zlib)")))
        }
        None => Err(jerr(path, "Zarr compressor without an id")),
    }
}

fn load_array(dir: &Path) -> Result<ArrayMeta> {
    let zarray = dir.join(".zarray");
    if zarray.is_file() {
        let j = read_json(&zarray)?;
        let p = zarray.as_path();
        if j.get("zarr_format").and_then(|v| v.as_u64()) != Some(2) {
            return Err(jerr(p, "zarr_format is not 2"));
        }
        let shape = u64_list(p, j.get("shape"), "shape")?;
        let chunks = u64_list(p, j.get("chunks"), "chunks")?;
        let ds = j.get("dtype").and_then(|v| v.as_str()).ok_or_else(|| jerr(p, "missing dtype"))?;
        let (dtype, big_endian) = parse_dtype(p, ds)?;
        if let Some(o) = j.get("order").and_then(|v| v.as_str()) {
            if o != "C" {
                return Err(Error::unsupported(p, format!("Zarr order {o:?} (only C)")));
            }
        }
        match j.get("filters") {
            None | Some(Value::Null) => {}
            Some(Value::Array(a)) if a.is_empty() => {}
            Some(f) => return Err(Error::unsupported(p, format!("Zarr filters {f}"))),
        }
        let codec = v2_codec(p, j.get("compressor").unwrap_or(&Value::Null))?;
        let sep = j.get("dimension_separator").and_then(|v| v.as_str()).unwrap_or(".").to_string();
        return Ok(ArrayMeta {
            dir: dir.to_path_buf(),
            shape,
            chunks,
            dtype,
            big_endian,
            codec,
            fill: fill_value(j.get("fill_value")),
            v3: false,
            sep,
        });
    }
    let zj = dir.join("zarr.json");
    if zj.is_file() {
        let j = read_json(&zj)?;
        let p = zj.as_path();
        if j.get("node_type").and_then(|v| v.as_str()) != Some("array") {
            return Err(jerr(p, "node_type is not \"array\""));
        }
        let shape = u64_list(p, j.get("shape"), "shape")?;
        let grid = j.get("chunk_grid").ok_or_else(|| jerr(p, "missing chunk_grid"))?;
        if grid.get("name").and_then(|v| v.as_str()) != Some("regular") {
            return Err(Error::unsupported(p, format!("Zarr chunk_grid {grid}")));
        }
        let chunks = u64_list(p, grid.get("configuration").and_then(|c| c.get("chunk_shape")), "chunk_shape")?;
        let ds = j.get("data_type").and_then(|v| v.as_str()).ok_or_else(|| jerr(p, "missing data_type"))?;
        let (dtype, _) = parse_dtype(p, ds)?;
        let mut big_endian = false;
        let mut codec = Codec::None;
        let codecs = j.get("codecs").and_then(|v| v.as_array()).ok_or_else(|| jerr(p, "missing codecs"))?;
        for (i, c) in codecs.iter().enumerate() {
            let name = c.get("name").and_then(|v| v.as_str()).unwrap_or("");
            let conf = c.get("configuration");
            match (i, name) {
                (0, "bytes") => {
                    big_endian = conf.and_then(|c| c.get("endian")).and_then(|v| v.as_str()) == Some("big");
                }
                (1, "zstd") if codecs.len() == 2 => codec = Codec::Zstd,
                (1, "gzip") if codecs.len() == 2 => codec = Codec::Gzip,
                _ => {
                    return Err(Error::unsupported(
                        p,
                        format!(
                            "Zarr v3 codec chain {} (supported: bytes, optionally followed by zstd or gzip)",
                            codecs
                                .iter()
                                .map(|c| c.get("name").and_then(|v| v.as_str()).unwrap_or("?"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ))
                }
            }
        }
        let cke = j.get("chunk_key_encoding");
        let kind = cke.and_then(|c| c.get("name")).and_then(|v| v.as_str()).unwrap_or("default");
        let sepc = cke.and_then(|c| c.get("configuration")).and_then(|c| c.get("separator")).and_then(|v| v.as_str());
        let (v3, sep) = match kind {
            "default" => (true, sepc.unwrap_or("/").to_string()),
            "v2" => (false, sepc.unwrap_or(".").to_string()),
            k => return Err(Error::unsupported(p, format!("Zarr chunk_key_encoding {k:?}"))),
        };
        return Ok(ArrayMeta {
            dir: dir.to_path_buf(),
            shape,
            chunks,
            dtype,
            big_endian,
            codec,
            fill: fill_value(j.get("fill_value")),
            v3,
            sep,
        });
    }
    Err(Error::invalid(dir, "no .zarray or zarr.json: not a Zarr array"))
}

/// Reads the multiscales metadata of an OME-Zarr image directory: the levels and which of the
/// array's axes are x, y, z.
fn multiscales(dir: &Path) -> Result<(Vec<ZarrLevel>, Vec<String>, PathBuf)> {
    let (attrs_path, ms) = {
        let za = dir.join(".zattrs");
        let zj = dir.join("zarr.json");
        if za.is_file() {
            let j = read_json(&za)?;
            (za, j.get("multiscales").cloned())
        } else if zj.is_file() {
            let j = read_json(&zj)?;
            let a = j.get("attributes");
            let ms = a
                .and_then(|a| a.get("ome"))
                .and_then(|o| o.get("multiscales"))
                .or(a.and_then(|a| a.get("multiscales")));
            (zj, ms.cloned())
        } else {
            return Err(Error::invalid(dir, "no .zattrs or zarr.json: not an OME-Zarr image"));
        }
    };
    let p = attrs_path.as_path();
    let ms = ms.ok_or_else(|| jerr(p, "no \"multiscales\" attribute (not an OME-Zarr image)"))?;
    let m0 = ms.as_array().and_then(|a| a.first()).ok_or_else(|| jerr(p, "\"multiscales\" is empty"))?;
    let axes: Vec<(String, Option<String>)> = match m0.get("axes") {
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| match x {
                Value::String(s) => Ok((s.clone(), None)),
                Value::Object(o) => Ok((
                    o.get("name").and_then(|v| v.as_str()).unwrap_or("").to_string(),
                    o.get("unit").and_then(|v| v.as_str()).map(str::to_string),
                )),
                _ => Err(jerr(p, format!("bad axis {x}"))),
            })
            .collect::<Result<_>>()?,
        _ => vec![("z".into(), None), ("y".into(), None), ("x".into(), None)],
    };
    let names: Vec<String> = axes.iter().map(|a| a.0.clone()).collect();
    let n = names.len();
    let tail: Vec<&str> = names.iter().rev().take(3).map(|s| s.as_str()).collect();
    let spatial = match (n, tail.as_slice()) {
        (_, ["x", "y", "z", ..]) => 3,
        (_, ["x", "y", ..]) => 2,
        _ => return Err(Error::unsupported(p, format!("OME-Zarr axes {names:?} (the last axes must be z, y, x)"))),
    };
    let global_scale: Option<Vec<f64>> = m0
        .get("coordinateTransformations")
        .and_then(|t| t.as_array())
        .and_then(|t| t.iter().find(|x| x.get("type").and_then(|v| v.as_str()) == Some("scale")))
        .and_then(|x| x.get("scale"))
        .and_then(|s| s.as_array())
        .map(|s| s.iter().map(|v| v.as_f64().unwrap_or(1.0)).collect());
    let ds = m0.get("datasets").and_then(|d| d.as_array()).ok_or_else(|| jerr(p, "multiscales without datasets"))?;
    let mut levels = Vec::new();
    for d in ds {
        let path = d.get("path").and_then(|v| v.as_str()).ok_or_else(|| jerr(p, "dataset without path"))?.to_string();
        if path.contains("..") || path.starts_with('/') {
            return Err(jerr(p, format!("dataset path {path:?} leaves the image directory")));
        }
        let scale: Vec<f64> = d
            .get("coordinateTransformations")
            .and_then(|t| t.as_array())
            .and_then(|t| t.iter().find(|x| x.get("type").and_then(|v| v.as_str()) == Some("scale")))
            .and_then(|x| x.get("scale"))
            .and_then(|s| s.as_array())
            .map(|s| s.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect())
            .unwrap_or_else(|| vec![1.0; n]);
        if scale.len() != n {
            return Err(jerr(p, format!("dataset {path}: scale has {} values for {n} axes", scale.len())));
        }
        let mut spacing = [1.0f64; 3];
        for a in 0..spatial {
            let ax = n - 1 - a;
            let g = global_scale.as_ref().and_then(|g| g.get(ax)).copied().unwrap_or(1.0);
            let s = scale[ax] * g * unit_to_mm(axes[ax].1.as_deref());
            if !(s.is_finite() && s > 0.0) {
                return Err(jerr(p, format!("dataset {path}: scale of axis {} is {}", names[ax], scale[ax])));
            }
            spacing[a] = s;
        }
        levels.push(ZarrLevel { path, shape: Vec::new(), spacing });
    }
    if levels.is_empty() {
        return Err(jerr(p, "multiscales has no datasets"));
    }
    Ok((levels, names, attrs_path))
}

/// Lists the levels of an OME-Zarr image (with their array shapes).
pub fn list_levels(dir: &Path) -> Result<Vec<ZarrLevel>> {
    let (mut levels, _, _) = multiscales(dir)?;
    for l in levels.iter_mut() {
        l.shape = load_array(&dir.join(&l.path))?.shape;
    }
    Ok(levels)
}

/// OME-Zarr plane reader.
pub struct ZarrReader {
    meta: VolumeMeta,
    arr: ArrayMeta,
    /// Number of leading non-spatial axes (all of size 1).
    lead: usize,
    /// Chunk sizes along x, y, z (z = 1 for 2-D images).
    cx: usize,
    cy: usize,
    cz: usize,
    /// Chunk counts along x, y.
    ncx: usize,
    ncy: usize,
    chunk_bytes: usize,
    /// Decoded chunk row: (cz index, chunks in y-major order; None = missing, use fill).
    slab: Option<(usize, Vec<Option<Vec<u8>>>)>,
    cache: bool,
}

impl ZarrReader {
    /// Opens level `level` (0 = full resolution) of the OME-Zarr image at `dir`.
    pub fn open(dir: &Path, level: usize) -> Result<ZarrReader> {
        let (levels, names, attrs) = multiscales(dir)?;
        let lv = levels.get(level).ok_or_else(|| {
            Error::usage(format!(
                "{}: OME-Zarr level {level} requested, the image has {} level(s)",
                dir.display(),
                levels.len()
            ))
        })?;
        let arr = load_array(&dir.join(&lv.path))?;
        let apath = arr.dir.clone();
        let n = names.len();
        if arr.shape.len() != n || arr.chunks.len() != n {
            return Err(Error::invalid(
                &apath,
                format!(
                    "array has {} dimensions ({} chunk sizes), {} declares {n} axes",
                    arr.shape.len(),
                    arr.chunks.len(),
                    attrs.display()
                ),
            ));
        }
        let spatial = if names.len() >= 3 && names[n - 3] == "z" { 3 } else { 2 };
        let lead = n - spatial;
        for a in 0..lead {
            if arr.shape[a] != 1 {
                return Err(Error::unsupported(
                    &apath,
                    format!("axis {} has size {} (only one channel/time point is read)", names[a], arr.shape[a]),
                ));
            }
        }
        if arr.chunks.iter().any(|&c| c == 0) {
            return Err(Error::invalid(&apath, format!("zero chunk size in {:?}", arr.chunks)));
        }
        let (nz, cz) = if spatial == 3 { (arr.shape[n - 3], arr.chunks[n - 3]) } else { (1, 1) };
        let (ny, cy) = (arr.shape[n - 2], arr.chunks[n - 2]);
        let (nx, cx) = (arr.shape[n - 1], arr.chunks[n - 1]);
        let dims = check_dims(&apath, [nx, ny, nz], arr.dtype)?.dims;
        let chunk_bytes = crate::util::checked_product(&apath, "chunk size", &[cx, cy, cz, arr.dtype.size() as u64])?;
        if chunk_bytes > 1 << 32 {
            return Err(Error::invalid(&apath, format!("chunk {cx}×{cy}×{cz} is implausibly large")));
        }
        let (ncx, ncy) = (nx.div_ceil(cx), ny.div_ceil(cy));
        let slab_bytes = crate::util::checked_product(&apath, "chunk row", &[ncx, ncy, chunk_bytes])?;
        let meta = VolumeMeta { dims, spacing: lv.spacing, dtype: arr.dtype, source: dir.to_path_buf() };
        Ok(ZarrReader {
            meta,
            lead,
            cx: cx as usize,
            cy: cy as usize,
            cz: cz as usize,
            ncx: ncx as usize,
            ncy: ncy as usize,
            chunk_bytes: chunk_bytes as usize,
            slab: None,
            cache: slab_bytes <= SLAB_BUDGET,
            arr,
        })
    }

    fn chunk_path(&self, kz: usize, ky: usize, kx: usize) -> PathBuf {
        let spatial = self.arr.shape.len() - self.lead;
        let mut idx: Vec<String> = vec!["0".into(); self.lead];
        if spatial == 3 {
            idx.push(kz.to_string());
        }
        idx.push(ky.to_string());
        idx.push(kx.to_string());
        let key = idx.join(&self.arr.sep);
        if self.arr.v3 {
            self.arr.dir.join(format!("c{}{key}", self.arr.sep))
        } else {
            self.arr.dir.join(key)
        }
    }

    /// Decodes one chunk; `None` when its file is absent (all fill value).
    fn decode_chunk(&self, kz: usize, ky: usize, kx: usize) -> Result<Option<Vec<u8>>> {
        let p = self.chunk_path(kz, ky, kx);
        let f = match std::fs::File::open(&p) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::io(&p, e)),
        };
        let r = std::io::BufReader::new(f);
        let limit = self.chunk_bytes as u64 + 1;
        let mut out = Vec::with_capacity(self.chunk_bytes);
        let res = match self.arr.codec {
            Codec::None => r.take(limit).read_to_end(&mut out),
            Codec::Zstd => {
                zstd::stream::read::Decoder::with_buffer(r).and_then(|d| d.take(limit).read_to_end(&mut out))
            }
            Codec::Gzip => flate2::read::MultiGzDecoder::new(r).take(limit).read_to_end(&mut out),
            Codec::Zlib => flate2::read::ZlibDecoder::new(r).take(limit).read_to_end(&mut out),
        };
        res.map_err(|e| Error::invalid(&p, format!("corrupt {:?} chunk: {e}", self.arr.codec)))?;
        if out.len() != self.chunk_bytes {
            return Err(Error::invalid(
                &p,
                format!(
                    "chunk decodes to {} bytes, expected {} ({}×{}×{}×{})",
                    out.len(),
                    self.chunk_bytes,
                    self.cx,
                    self.cy,
                    self.cz,
                    self.arr.dtype.size()
                ),
            ));
        }
        Ok(Some(out))
    }
}

impl PlaneReader for ZarrReader {
    fn meta(&self) -> &VolumeMeta {
        &self.meta
    }
    fn input_files(&self) -> crate::guard::InputFiles {
        let mut f = crate::guard::InputFiles::default();
        f.add_dir(&self.meta.source, "the input OME-Zarr store");
        // The level's array may be a symlink leading out of the store.
        f.add_dir(&self.arr.dir, "the OME-Zarr array of the input");
        f
    }
    /// The cached chunk row, or one chunk decoded per plane (plus its compressed bytes).
    fn resident_bytes(&self) -> u64 {
        let chunk = self.chunk_bytes as u64;
        let row = if self.cache { (self.ncx * self.ncy) as u64 * chunk } else { 0 };
        row + 2 * chunk + (1 << 16)
    }
    fn read_plane(&mut self, z: usize, out: &mut [f32]) -> Result<()> {
        check_plane_request(&self.meta, z, out)?;
        let kz = z / self.cz;
        let zin = z % self.cz;
        let (nx, ny) = (self.meta.dims[0], self.meta.dims[1]);
        let es = self.arr.dtype.size();
        let slab_ok = matches!(&self.slab, Some((k, _)) if *k == kz);
        if !slab_ok {
            self.slab = None;
        }
        let fill = self.arr.fill;
        for ky in 0..self.ncy {
            for kx in 0..self.ncx {
                let fresh;
                let chunk: Option<&Vec<u8>> = if self.cache {
                    if self.slab.is_none() {
                        let mut v = Vec::with_capacity(self.ncx * self.ncy);
                        for jy in 0..self.ncy {
                            for jx in 0..self.ncx {
                                v.push(self.decode_chunk(kz, jy, jx)?);
                            }
                        }
                        self.slab = Some((kz, v));
                    }
                    self.slab.as_ref().unwrap().1[ky * self.ncx + kx].as_ref()
                } else {
                    fresh = self.decode_chunk(kz, ky, kx)?;
                    fresh.as_ref()
                };
                let x0 = kx * self.cx;
                let y0 = ky * self.cy;
                let w = self.cx.min(nx - x0);
                let h = self.cy.min(ny - y0);
                for yy in 0..h {
                    let o = (y0 + yy) * nx + x0;
                    let dst = &mut out[o..o + w];
                    match chunk {
                        Some(c) => {
                            let s = ((zin * self.cy + yy) * self.cx) * es;
                            convert_samples(&c[s..s + w * es], self.arr.dtype, self.arr.big_endian, Rescale::NONE, dst);
                        }
                        None => dst.fill(fill as f32),
                    }
                }
            }
        }
        Ok(())
    }
}
