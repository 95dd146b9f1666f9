//! Images and output files.
//!
//! Consumes the warped [`Planes`] (float channels, premultiplied linear RGBA plus optional normal and
//! depth channels); produces PNG (composited over a background, sRGB-encoded, 8 or 16 bit RGB) or
//! OpenEXR (every channel as linear f32, lossless ZIP) files, both written atomically (encode into
//! memory, then `util::write_atomic`: an error or interrupt never leaves a partial file).

use crate::util::write_atomic;
use crate::{Error, Result};
use std::path::Path;

/// Planar float channels of an image, row-major, row 0 at the top.
///
/// Convention: channels "R", "G", "B", "A" (linear, premultiplied by A) first, then optional
/// "N.X", "N.Y", "N.Z" (normal) and "Z" (depth).
#[derive(Clone, Debug, PartialEq)]
pub struct Planes {
    pub w: usize,
    pub h: usize,
    pub names: Vec<String>,
    pub ch: Vec<Vec<f32>>,
}

/// Canonical channel order; other names follow, alphabetically.
const ORDER: [&str; 8] = ["R", "G", "B", "A", "N.X", "N.Y", "N.Z", "Z"];

fn rank(name: &str) -> usize {
    ORDER.iter().position(|&n| n == name).unwrap_or(ORDER.len())
}

impl Planes {
    /// A zero image with the named channels. Errors if `w·h` overflows or the names repeat.
    pub fn new(w: usize, h: usize, names: &[&str]) -> Result<Planes> {
        let n = w.checked_mul(h).ok_or_else(|| Error::usage(format!("image size {w}×{h} overflows")))?;
        let p =
            Planes { w, h, names: names.iter().map(|s| s.to_string()).collect(), ch: vec![Vec::new(); names.len()] };
        p.check_names(Path::new("image"))?;
        Ok(Planes { ch: vec![vec![0.0; n]; names.len()], ..p })
    }

    /// Index of the channel called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    pub fn channel(&self, name: &str) -> Option<&[f32]> {
        self.index(name).map(|i| self.ch[i].as_slice())
    }

    pub fn channel_mut(&mut self, name: &str) -> Option<&mut [f32]> {
        self.index(name).map(move |i| self.ch[i].as_mut_slice())
    }

    fn check_names(&self, path: &Path) -> Result<()> {
        for (i, n) in self.names.iter().enumerate() {
            if n.is_empty() || self.names[..i].contains(n) {
                return Err(Error::invalid(path, format!("image channel name '{n}' is empty or repeated")));
            }
        }
        Ok(())
    }

    /// Checks the shape: one buffer of w·h samples per name, unique names, nonzero size.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let n = self
            .w
            .checked_mul(self.h)
            .ok_or_else(|| Error::invalid(path, format!("image size {}×{} overflows", self.w, self.h)))?;
        if n == 0 {
            return Err(Error::invalid(path, format!("image size {}×{} is empty", self.w, self.h)));
        }
        if self.names.len() != self.ch.len() {
            return Err(Error::invalid(
                path,
                format!("image has {} channel names but {} channels", self.names.len(), self.ch.len()),
            ));
        }
        for (name, c) in self.names.iter().zip(&self.ch) {
            if c.len() != n {
                return Err(Error::invalid(
                    path,
                    format!("image channel '{name}' has {} samples, expected {}×{} = {n}", c.len(), self.w, self.h),
                ));
            }
        }
        self.check_names(path)
    }
}

/// The sRGB transfer curve (IEC 61966-2-1), linear [0, 1] → encoded [0, 1]; input clamped, NaN → 0.
pub fn srgb_encode(linear: f64) -> f64 {
    let c = if linear > 0.0 { linear.min(1.0) } else { 0.0 };
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Composites premultiplied RGBA over an opaque `background` (linear RGB), `C + (1 − A)·bg`, then
/// sRGB-encodes with the exact curve and writes an RGB PNG without alpha: 8 bit, or 16 bit (big-endian
/// samples, as PNG requires) if `sixteen_bit`. Quantisation rounds to nearest. A missing "A" channel
/// means opaque. The file is written atomically.
pub fn write_png(path: &Path, img: &Planes, background: [f32; 3], sixteen_bit: bool) -> Result<()> {
    img.validate(path)?;
    if background.iter().any(|v| !v.is_finite()) {
        return Err(Error::usage(format!("background colour {background:?} is not finite")));
    }
    let (w32, h32) = match (u32::try_from(img.w), u32::try_from(img.h)) {
        (Ok(w), Ok(h)) if w < 1 << 31 && h < 1 << 31 => (w, h),
        _ => return Err(Error::invalid(path, format!("image {}×{} is too large for PNG", img.w, img.h))),
    };
    let rgb: Vec<&[f32]> = ["R", "G", "B"]
        .iter()
        .map(|n| img.channel(n).ok_or_else(|| Error::invalid(path, format!("image has no '{n}' channel for PNG"))))
        .collect::<Result<_>>()?;
    let alpha = img.channel("A");
    let n = img.w * img.h;
    let bytes_per = if sixteen_bit { 2 } else { 1 };
    let len = crate::util::checked_product(path, "PNG buffer", &[n as u64, 3, bytes_per])?;
    let mut data = Vec::with_capacity(len as usize);
    for i in 0..n {
        let a = alpha.map_or(1.0, |a| a[i].clamp(0.0, 1.0)) as f64;
        for c in 0..3 {
            let lin = rgb[c][i] as f64 + (1.0 - a) * background[c] as f64;
            let e = srgb_encode(lin);
            if sixteen_bit {
                data.extend_from_slice(&((e * 65535.0).round() as u16).to_be_bytes());
            } else {
                data.push((e * 255.0).round() as u8);
            }
        }
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w32, h32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(if sixteen_bit { png::BitDepth::Sixteen } else { png::BitDepth::Eight });
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        let mut wr = enc.write_header().map_err(|e| Error::invalid(path, format!("PNG encoding: {e}")))?;
        wr.write_image_data(&data).map_err(|e| Error::invalid(path, format!("PNG encoding: {e}")))?;
        wr.finish().map_err(|e| Error::invalid(path, format!("PNG encoding: {e}")))?;
    }
    write_atomic(path, &out)
}

fn exr_error(path: &Path, e: exr::error::Error) -> Error {
    match e {
        exr::error::Error::Io(io) => Error::io(path, io),
        exr::error::Error::NotSupported(what) => Error::unsupported(path, format!("OpenEXR: {what}")),
        other => Error::invalid(path, format!("OpenEXR: {other}")),
    }
}

/// Writes every channel under its name as linear f32 (premultiplied RGBA as stored, plus N.X, N.Y,
/// N.Z, Z, ...), lossless ZIP compression, scan lines top to bottom. Written atomically.
pub fn write_exr(path: &Path, img: &Planes) -> Result<()> {
    use exr::prelude::*;
    img.validate(path)?;
    if i32::try_from(img.w).is_err() || i32::try_from(img.h).is_err() {
        return Err(crate::Error::invalid(path, format!("image {}×{} is too large for OpenEXR", img.w, img.h)));
    }
    let mut list = SmallVec::<[AnyChannel<FlatSamples>; 4]>::new();
    for (name, c) in img.names.iter().zip(&img.ch) {
        let text = Text::new_or_none(name)
            .ok_or_else(|| crate::Error::invalid(path, format!("channel name '{name}' is not valid in OpenEXR")))?;
        list.push(AnyChannel::new(text, FlatSamples::F32(c.clone())));
    }
    let encoding =
        Encoding { compression: Compression::ZIP16, blocks: Blocks::ScanLines, line_order: LineOrder::Increasing };
    let layer = Layer::new((img.w, img.h), LayerAttributes::default(), encoding, AnyChannels::sort(list));
    let image = Image::from_layer(layer);
    let mut buf = std::io::Cursor::new(Vec::new());
    image.write().to_buffered(&mut buf).map_err(|e| exr_error(path, e))?;
    write_atomic(path, &buf.into_inner())
}

/// Reads the first valid layer of an OpenEXR file, every channel converted to f32, ordered R, G, B,
/// A, N.X, N.Y, N.Z, Z and then the others alphabetically.
pub fn read_exr(path: &Path) -> Result<Planes> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| exr_error(path, e))?;
    let layer = image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let mut chans: Vec<(String, Vec<f32>)> = layer
        .channel_data
        .list
        .into_iter()
        .map(|c| (c.name.to_string(), c.sample_data.values_as_f32().collect()))
        .collect();
    chans.sort_by(|a, b| (rank(&a.0), &a.0).cmp(&(rank(&b.0), &b.0)));
    let (names, ch) = chans.into_iter().unzip();
    let p = Planes { w, h, names, ch };
    p.validate(path)?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_image(w: usize, h: usize, extra: bool) -> Planes {
        let names: &[&str] =
            if extra { &["R", "G", "B", "A", "N.X", "N.Y", "N.Z", "Z"] } else { &["R", "G", "B", "A"] };
        let mut p = Planes::new(w, h, names).unwrap();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let a = ((x * 7 + y * 3) % 11) as f32 / 10.0;
                let a = a.min(1.0);
                p.ch[3][i] = a;
                p.ch[0][i] = a * (x as f32 / w as f32);
                p.ch[1][i] = a * (y as f32 / h as f32);
                p.ch[2][i] = a * 0.5;
                if extra {
                    p.ch[4][i] = -0.25 + x as f32 * 1e-3;
                    p.ch[5][i] = 1.0 / 3.0;
                    p.ch[6][i] = -(y as f32);
                    p.ch[7][i] = 1e20 * (i as f32 + 1.0);
                }
            }
        }
        p
    }

    #[test]
    fn srgb_curve() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-15);
        assert_eq!(srgb_encode(0.002), 12.92 * 0.002);
        assert!((srgb_encode(0.5) - 0.735_356_983_052_449_1).abs() < 1e-12);
        // Continuous at the break point (to the standard's 4 digits).
        let b = 0.003_130_8;
        assert!((12.92 * b - (1.055 * f64::powf(b, 1.0 / 2.4) - 0.055)).abs() < 1e-7);
        assert_eq!(srgb_encode(-1.0), 0.0);
        assert_eq!(srgb_encode(f64::NAN), 0.0);
        assert_eq!(srgb_encode(7.0), srgb_encode(1.0));
    }

    #[test]
    fn exr_round_trip_is_exact() {
        let d = tempfile::tempdir().unwrap();
        for (w, h, extra) in [(1, 1, false), (2, 3, true), (17, 5, true), (64, 33, false)] {
            let img = test_image(w, h, extra);
            let p = d.path().join(format!("t{w}x{h}.exr"));
            write_exr(&p, &img).unwrap();
            let back = read_exr(&p).unwrap();
            assert_eq!(back, img, "{w}×{h}");
        }
        // Channels in any order come back in the canonical order, values intact.
        let mut img = Planes::new(3, 2, &["Z", "A", "custom", "R", "G", "B"]).unwrap();
        for (k, c) in img.ch.iter_mut().enumerate() {
            for (i, v) in c.iter_mut().enumerate() {
                *v = (k * 10 + i) as f32;
            }
        }
        let p = d.path().join("order.exr");
        write_exr(&p, &img).unwrap();
        let back = read_exr(&p).unwrap();
        assert_eq!(back.names, ["R", "G", "B", "A", "Z", "custom"]);
        for n in &img.names {
            assert_eq!(back.channel(n), img.channel(n), "{n}");
        }
    }

    #[test]
    fn png_round_trip_matches_srgb_formula() {
        let d = tempfile::tempdir().unwrap();
        let bg = [0.1f32, 0.2, 0.9];
        for sixteen in [false, true] {
            for (w, h) in [(1, 1), (5, 3), (31, 7)] {
                let img = test_image(w, h, true);
                let p = d.path().join(format!("t{w}x{h}_{sixteen}.png"));
                write_png(&p, &img, bg, sixteen).unwrap();
                let dec = png::Decoder::new(std::fs::File::open(&p).unwrap());
                let mut r = dec.read_info().unwrap();
                let mut buf = vec![0; r.output_buffer_size()];
                let info = r.next_frame(&mut buf).unwrap();
                assert_eq!((info.width as usize, info.height as usize), (w, h));
                assert_eq!(info.color_type, png::ColorType::Rgb);
                let max = if sixteen { 65535.0 } else { 255.0 };
                for i in 0..w * h {
                    let a = img.ch[3][i] as f64;
                    for c in 0..3 {
                        let lin = img.ch[c][i] as f64 + (1.0 - a) * bg[c] as f64;
                        let want = srgb_encode(lin) * max;
                        let got = if sixteen {
                            u16::from_be_bytes([buf[(i * 3 + c) * 2], buf[(i * 3 + c) * 2 + 1]]) as f64
                        } else {
                            buf[i * 3 + c] as f64
                        };
                        assert!((got - want).abs() <= 0.5 + 1e-6, "px {i} ch {c}: {got} vs {want}");
                    }
                }
            }
        }
        // Opaque white and transparent black over the background.
        let mut img = Planes::new(2, 1, &["R", "G", "B", "A"]).unwrap();
        for c in 0..4 {
            img.ch[c][0] = 1.0;
        }
        let p = d.path().join("bw.png");
        write_png(&p, &img, [0.0, 0.0, 1.0], false).unwrap();
        let mut r = png::Decoder::new(std::fs::File::open(&p).unwrap()).read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        r.next_frame(&mut buf).unwrap();
        assert_eq!(&buf[..6], &[255, 255, 255, 0, 0, 255]);
    }

    #[test]
    fn failures_leave_no_file() {
        let d = tempfile::tempdir().unwrap();
        let img = test_image(4, 4, false);
        // A missing directory, and a "directory" that is a regular file.
        let missing = d.path().join("no/such/dir/out.png");
        assert!(matches!(write_png(&missing, &img, [0.0; 3], false), Err(Error::Io { .. })));
        assert!(matches!(write_exr(&missing.with_extension("exr"), &img), Err(Error::Io { .. })));
        let file = d.path().join("plain");
        std::fs::write(&file, b"x").unwrap();
        assert!(matches!(write_png(&file.join("out.png"), &img, [0.0; 3], true), Err(Error::Io { .. })));
        assert!(matches!(write_exr(&file.join("out.exr"), &img), Err(Error::Io { .. })));
        // A malformed image is rejected before anything is written.
        let mut bad = img.clone();
        bad.ch[1].pop();
        let out = d.path().join("bad.png");
        assert!(matches!(write_png(&out, &bad, [0.0; 3], false), Err(Error::Invalid { .. })));
        assert!(matches!(write_exr(&out.with_extension("exr"), &bad), Err(Error::Invalid { .. })));
        let mut no_b = Planes::new(2, 2, &["R", "G", "A"]).unwrap();
        no_b.ch[0][0] = 1.0;
        assert!(matches!(write_png(&out, &no_b, [0.0; 3], false), Err(Error::Invalid { .. })));
        assert!(write_png(&out, &img, [f32::NAN, 0.0, 0.0], false).is_err());
        assert!(Planes::new(usize::MAX, 2, &["R"]).is_err());
        assert!(Planes::new(2, 2, &["R", "R"]).is_err());
        assert!(Planes::new(0, 2, &["R"]).unwrap().validate(&out).is_err());
        // Only the plain file remains: no temporary or partial outputs.
        let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("plain")]);
        // An existing target survives a failed write.
        let keep = d.path().join("keep.exr");
        std::fs::write(&keep, b"old").unwrap();
        assert!(write_exr(&keep, &bad).is_err());
        assert_eq!(std::fs::read(&keep).unwrap(), b"old");
    }

    #[test]
    fn damaged_exr_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.exr");
        write_exr(&p, &test_image(8, 8, true)).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        for cut in [0, 4, 20, bytes.len() / 2, bytes.len() - 1] {
            let q = d.path().join(format!("cut{cut}.exr"));
            std::fs::write(&q, &bytes[..cut]).unwrap();
            assert!(read_exr(&q).is_err(), "truncated at {cut}");
        }
        assert!(matches!(read_exr(&d.path().join("none.exr")), Err(Error::Io { .. })));
    }
}
