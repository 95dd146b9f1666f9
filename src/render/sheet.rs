//! Contact sheets: the frames of a batch tiled into one picture, beside the film they are written
//! with. Consumes the frame sizes (for the layout) and the rendered frames (premultiplied RGBA
//! [`Planes`]); produces the sheet image, which `film::write_png` writes. The sheet is held in
//! memory while the frames render, so its bytes are taken from the budget first
//! ([`SheetLayout::frames_budget`]).

use crate::render::film::Planes;
use crate::{Error, Result};

/// Grid of a contact sheet: `cols` × `rows` cells of the largest frame size, row-major.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SheetLayout {
    pub cols: usize,
    pub rows: usize,
    pub cell_w: usize,
    pub cell_h: usize,
    pub width: usize,
    pub height: usize,
}

/// Gap between cells and around the sheet, pixels.
pub const SHEET_GAP: usize = 2;

impl SheetLayout {
    /// A near-square grid (cols = ⌈√n⌉) for frames of the given sizes.
    pub fn new(sizes: &[[usize; 2]]) -> Result<SheetLayout> {
        let n = sizes.len();
        if n == 0 {
            return Err(Error::usage("contact sheet: no frames"));
        }
        let mut cols = 1;
        while cols * cols < n {
            cols += 1;
        }
        let rows = n.div_ceil(cols);
        let cell_w = sizes.iter().map(|s| s[0]).max().unwrap_or(1);
        let cell_h = sizes.iter().map(|s| s[1]).max().unwrap_or(1);
        let side = |cells: usize, cell: usize| {
            cells
                .checked_mul(cell.checked_add(SHEET_GAP)?)?
                .checked_add(SHEET_GAP)
                .filter(|&v| v <= crate::view::MAX_IMAGE_SIDE)
        };
        match (side(cols, cell_w), side(rows, cell_h)) {
            (Some(width), Some(height)) => Ok(SheetLayout { cols, rows, cell_w, cell_h, width, height }),
            _ => Err(Error::usage(format!(
                "contact sheet of {cols}×{rows} cells of {cell_w}×{cell_h} exceeds {} pixels a side",
                crate::view::MAX_IMAGE_SIDE
            ))),
        }
    }

    /// Bytes of the RGBA f32 sheet image.
    pub fn bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * 16
    }

    /// The budget left for the frames when the sheet stays in memory throughout: the sheet may
    /// take less than half of `mem`, the frames are planned with the rest.
    pub fn frames_budget(&self, mem: u64) -> Result<u64> {
        if self.bytes() >= mem / 2 {
            return Err(Error::budget("contact sheet", self.bytes().saturating_mul(2), mem));
        }
        Ok(mem - self.bytes())
    }

    /// Top-left pixel of frame `i` (centred in its cell when smaller than the cell).
    pub fn origin(&self, i: usize, size: [usize; 2]) -> [usize; 2] {
        let (c, r) = (i % self.cols, i / self.cols);
        [
            SHEET_GAP + c * (self.cell_w + SHEET_GAP) + (self.cell_w - size[0].min(self.cell_w)) / 2,
            SHEET_GAP + r * (self.cell_h + SHEET_GAP) + (self.cell_h - size[1].min(self.cell_h)) / 2,
        ]
    }

    /// An empty (transparent) RGBA sheet.
    pub fn new_image(&self) -> Result<Planes> {
        Planes::new(self.width, self.height, &["R", "G", "B", "A"])
    }

    /// Copies the R, G, B, A channels of frame `i` into its cell (premultiplied, as rendered).
    pub fn paste(&self, sheet: &mut Planes, i: usize, frame: &Planes) -> Result<()> {
        if i >= self.cols * self.rows || frame.w > self.cell_w || frame.h > self.cell_h {
            return Err(Error::usage(format!(
                "contact sheet: frame {i} ({}×{}) does not fit its cell",
                frame.w, frame.h
            )));
        }
        if sheet.w != self.width || sheet.h != self.height {
            return Err(Error::usage("contact sheet: image size does not match its layout"));
        }
        let [x0, y0] = self.origin(i, [frame.w, frame.h]);
        for name in ["R", "G", "B", "A"] {
            let src =
                frame.channel(name).ok_or_else(|| Error::usage(format!("contact sheet: frame {i} has no {name}")))?;
            let ci = sheet.names.iter().position(|n| n == name).expect("sheet has RGBA");
            let dst = &mut sheet.ch[ci];
            for y in 0..frame.h {
                let d = (y0 + y) * self.width + x0;
                dst[d..d + frame.w].copy_from_slice(&src[y * frame.w..(y + 1) * frame.w]);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sheet_layout_and_paste() {
        let l = SheetLayout::new(&[[3, 2]; 5]).unwrap();
        assert_eq!((l.cols, l.rows, l.cell_w, l.cell_h), (3, 2, 3, 2));
        assert_eq!((l.width, l.height), (3 * 5 + 2, 2 * 4 + 2));
        let one = SheetLayout::new(&[[4, 4]]).unwrap();
        assert_eq!((one.cols, one.rows, one.width), (1, 1, 8));
        assert!(SheetLayout::new(&[]).is_err());
        assert!(SheetLayout::new(&[[30_000, 2]; 2]).is_err());
        // Paste frame 4 (column 1, row 1); a smaller frame is centred.
        let mut sheet = l.new_image().unwrap();
        let mut f = Planes::new(3, 2, &["R", "G", "B", "A"]).unwrap();
        for (c, ch) in f.ch.iter_mut().enumerate() {
            for (i, v) in ch.iter_mut().enumerate() {
                *v = (c * 10 + i) as f32;
            }
        }
        l.paste(&mut sheet, 4, &f).unwrap();
        let a = sheet.channel("A").unwrap();
        let r = sheet.channel("R").unwrap();
        let x0 = SHEET_GAP + (3 + SHEET_GAP);
        let y0 = SHEET_GAP + (2 + SHEET_GAP);
        assert_eq!(r[y0 * l.width + x0], 0.0);
        assert_eq!(r[(y0 + 1) * l.width + x0 + 2], 5.0);
        assert_eq!(a[(y0 + 1) * l.width + x0 + 2], 35.0);
        let nonzero = sheet.ch.iter().flatten().filter(|v| **v != 0.0).count();
        assert_eq!(nonzero, 4 * 6 - 1); // every pasted value but R[0] = 0
        let small = Planes::new(1, 1, &["R", "G", "B", "A"]).unwrap();
        assert_eq!(l.origin(0, [1, 1]), [SHEET_GAP + 1, SHEET_GAP]);
        l.paste(&mut sheet, 0, &small).unwrap();
        assert!(l.paste(&mut sheet, 6, &small).is_err());
        let big = Planes::new(4, 2, &["R", "G", "B", "A"]).unwrap();
        assert!(l.paste(&mut sheet, 0, &big).is_err());
    }

    #[test]
    fn the_sheet_takes_less_than_half_the_budget() {
        let l = SheetLayout::new(&[[100, 100]; 4]).unwrap();
        assert_eq!(l.bytes(), 206 * 206 * 16);
        assert_eq!(l.frames_budget(1 << 30).unwrap(), (1 << 30) - l.bytes());
        let e = l.frames_budget(2 * l.bytes()).unwrap_err();
        assert_eq!(e.exit_code(), 5, "{e}");
        assert!(e.to_string().contains("contact sheet"), "{e}");
        assert!(l.frames_budget(2 * l.bytes() + 2).is_ok());
    }
}
