//! The user's image → TGS's 252×252 condition RGBA, the way the official `image_preprocess` does it (spec §1.1
//! steps 4–6, §1.2), keeping the crop that ties the reconstruction to the real camera.
//!
//! Steps: pick the object mask (a mask file, else the image's alpha when it has any transparency, else the whole
//! frame); crop to the mask's bounding box (w×h); paste it centred into a transparent square of side
//! `floor(max(w, h) / 0.75)` (the official placement: offset `side/2 − w/2` in integer arithmetic), with every
//! pixel outside the mask made transparent black; resize the square to 252×252 with `image::resize_to_cond`
//! (Pillow's premultiplied bicubic). The official pre-step goes through a 256×256 Lanczos PNG first; resizing the
//! square directly keeps the same edge-aligned geometry, so the crop box below is exact either way.
//!
//! `preprocess` is `cut` (the mask, its box and the square: `Cut`) then `Cut::crop_resize` (the above). The
//! perspective-correct alternative `Cut::warp` resamples the original through a homography instead (the virtual
//! camera's view, `FrameMap::homography`, with the resize's arithmetic: `ops::warp`); `pipeline::image` uses it
//! when the real intrinsics are given (`CondView`).
//!
//! Pixel convention: pixel-edge coordinates, pixel (row r, col c) spans [c, c+1) × [r, r+1) in both the original
//! image and the condition image. Condition coordinate p ∈ [0, 252) maps to original x = x0 + p·side/252 (same in
//! y), where `CropBox { x0, y0, side }` is the square's top-left corner and side in original pixels (the square may
//! extend past the image; that part is padding). A warp's homography maps condition pixel-edge coordinates to
//! original pixel-edge coordinates in the same convention, and output pixel (i, j) samples it at (j + ½, i + ½).

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use crate::io::image::RgbaView;
use crate::models::tgs::image::{
    premultiply_rgba, resize_to_cond, unpremultiply_rgba, Rgba8, COND_SIZE,
};
use crate::ops::warp::{quantize, warp_cpu, Homography, WarpPlan};
use crate::{Error, Result};

/// The official "object fills about 75 %" ratio: square side = max(w, h) / 0.75, floored.
pub const FILL_RATIO_NUM: usize = 3;
pub const FILL_RATIO_DEN: usize = 4;
/// A mask pixel (gray or alpha, 8-bit) above this is object.
pub const MASK_THRESHOLD: u8 = 127;

/// A binary object mask at the original image's resolution (row-major, `true` = object).
/// The pixels are owned (a mask file) or borrowed (a caller's array, read in place).
#[derive(Clone, Debug)]
pub struct Mask<'a> {
    pub width: usize,
    pub height: usize,
    pub object: Cow<'a, [bool]>,
    /// Where it came from, for error messages (a file path or a caller's label).
    pub name: String,
    path: Option<PathBuf>,
}

/// Which pixels were taken as the object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaskSource {
    /// A mask file or caller-supplied mask (gray or alpha > 127).
    File,
    /// The image's own alpha (it has transparency): bounding box of α > 0 as the official code, mask α > 127.
    Alpha,
    /// Opaque image without a mask: the whole frame is the object.
    WholeFrame,
}

/// The square the condition image was cut from, in ORIGINAL image pixel-edge coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropBox {
    /// Top-left corner of the square (may be negative: padding).
    pub x0: f64,
    pub y0: f64,
    /// Side of the square in original pixels (252 condition pixels span it).
    pub side: f64,
    /// Size of the original image.
    pub width: usize,
    pub height: usize,
}

impl CropBox {
    /// Original pixel-edge coordinates of condition coordinates (px, py) ∈ [0, 252)².
    pub fn cond_to_original(&self, p: [f64; 2]) -> [f64; 2] {
        let s = self.side / COND_SIZE as f64;
        [self.x0 + p[0] * s, self.y0 + p[1] * s]
    }
    /// Condition coordinates of original pixel-edge coordinates.
    pub fn original_to_cond(&self, x: [f64; 2]) -> [f64; 2] {
        let s = COND_SIZE as f64 / self.side;
        [(x[0] - self.x0) * s, (x[1] - self.y0) * s]
    }
    /// The square's centre in original pixel-edge coordinates.
    pub fn centre(&self) -> [f64; 2] {
        [self.x0 + 0.5 * self.side, self.y0 + 0.5 * self.side]
    }
    /// Every field finite, side > 0, image size > 0.
    pub fn validate(&self) -> Result<()> {
        if !(self.x0.is_finite() && self.y0.is_finite() && self.side.is_finite())
            || self.side <= 0.0
            || self.width == 0
            || self.height == 0
        {
            return Err(Error::input(format!(
                "crop box {self:?}: expected finite x0, y0, a side > 0 and a non-empty image"
            )));
        }
        Ok(())
    }
}

/// The condition image and how it relates to the original.
#[derive(Clone, Debug)]
pub struct Preprocessed {
    /// 252×252 RGBA8, row-major (what `image::cond_from_rgba` takes).
    pub cond_rgba: Vec<u8>,
    pub crop: CropBox,
    pub mask_source: MaskSource,
    /// The object mask at the original resolution (width×height of `crop`), for the depth fit.
    pub mask: Vec<bool>,
}

impl<'a> Mask<'a> {
    /// A mask from booleans (`true` = object), row-major `width`×`height`: a `Vec` is owned, a slice borrowed.
    pub fn from_bools(
        width: usize,
        height: usize,
        object: impl Into<Cow<'a, [bool]>>,
        name: &str,
    ) -> Result<Mask<'a>> {
        let object = object.into();
        if object.len() != width * height {
            return Err(Error::input(format!(
                "mask {name}: {} values for {width}×{height}, expected {}",
                object.len(),
                width * height
            )));
        }
        Ok(Mask {
            width,
            height,
            object,
            name: name.to_string(),
            path: None,
        })
    }

    /// From decoded RGBA8: alpha > 127 when the image has any transparency, else gray (luma) > 127.
    pub fn from_rgba<'i>(img: impl Into<RgbaView<'i>>, name: &str) -> Mask<'static> {
        let img: RgbaView = img.into();
        let has_alpha = img.data.chunks(4).any(|p| p[3] < 255);
        let object = img
            .data
            .chunks(4)
            .map(|p| {
                if has_alpha {
                    p[3] > MASK_THRESHOLD
                } else {
                    luma(p) > MASK_THRESHOLD
                }
            })
            .collect::<Vec<bool>>();
        Mask {
            width: img.width,
            height: img.height,
            object: object.into(),
            name: name.to_string(),
            path: None,
        }
    }

    /// Read a mask image (PNG, any bit depth; gray, gray+alpha, RGB or RGBA): alpha > 127 when it has any
    /// transparency, else gray > 127.
    pub fn from_file(path: &Path) -> Result<Mask<'static>> {
        let img = crate::io::image::read_image_file(path, "mask image")?;
        let la = img.to_luma_alpha8();
        let (w, h) = (la.width() as usize, la.height() as usize);
        if w == 0 || h == 0 {
            return Err(Error::file(path, "mask image has zero size"));
        }
        let raw = la.as_raw();
        let has_alpha = raw.chunks(2).any(|p| p[1] < 255);
        let object = raw
            .chunks(2)
            .map(|p| p[if has_alpha { 1 } else { 0 }] > MASK_THRESHOLD)
            .collect();
        Ok(Mask {
            width: w,
            height: h,
            object,
            name: path.display().to_string(),
            path: Some(path.to_path_buf()),
        })
    }

    fn err(&self, msg: String) -> Error {
        match &self.path {
            Some(p) => Error::file(p, msg),
            None => Error::input(format!("mask {}: {msg}", self.name)),
        }
    }
}

// ITU-R 601 luma as Pillow's "L" conversion (integer form), for RGB masks.
fn luma(p: &[u8]) -> u8 {
    ((p[0] as u32 * 19595 + p[1] as u32 * 38470 + p[2] as u32 * 7471 + 0x8000) >> 16) as u8
}

/// Bounding box (x, y, w, h) of the `true` pixels, or None when there are none.
fn bbox(
    width: usize,
    height: usize,
    on: impl Fn(usize) -> bool,
) -> Option<(usize, usize, usize, usize)> {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..height {
        for x in 0..width {
            if on(y * width + x) {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
            }
        }
    }
    (x0 != usize::MAX).then(|| (x0, y0, x1 - x0 + 1, y1 - y0 + 1))
}

/// A pixel box: x, y, width, height.
pub type PixelBox = (usize, usize, usize, usize);

/// The object mask step of `preprocess` alone: (the mask at full resolution, its bounding box x, y, w, h, where it
/// came from); an empty mask or a fully transparent image is an error. What `preprocess` crops to, and what the
/// up-front input checks (`pipeline::image::Frame::validate`) read the depth under.
pub fn object_mask<'i>(
    img: impl Into<RgbaView<'i>>,
    mask: Option<&Mask>,
) -> Result<(Vec<bool>, PixelBox, MaskSource)> {
    let img: RgbaView = img.into();
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 || img.data.len() != w * h * 4 {
        return Err(Error::input(format!(
            "image: {} bytes for {w}×{h} RGBA, expected {} and a non-zero size",
            img.data.len(),
            w * h * 4
        )));
    }
    let transparent = img.data.chunks(4).any(|p| p[3] < 255);
    Ok(match mask {
        Some(m) => {
            if (m.width, m.height) != (w, h) || m.object.len() != w * h {
                return Err(m.err(format!(
                    "mask is {}×{}, expected the image's size {w}×{h}",
                    m.width, m.height
                )));
            }
            let bb = bbox(w, h, |i| m.object[i]).ok_or_else(|| {
                m.err(
                    "mask is empty (no pixel above 127); expected at least one object pixel".into(),
                )
            })?;
            (m.object.to_vec(), bb, MaskSource::File)
        }
        None if transparent => {
            let bb = bbox(w, h, |i| img.data[i * 4 + 3] > 0).ok_or_else(|| {
                Error::input(
                    "image alpha: fully transparent, no object pixel; expected an object on a transparent background",
                )
            })?;
            let object = img.data.chunks(4).map(|p| p[3] > MASK_THRESHOLD).collect();
            (object, bb, MaskSource::Alpha)
        }
        None => (vec![true; w * h], (0, 0, w, h), MaskSource::WholeFrame),
    })
}

/// The crop `preprocess` makes, before any pixel is cut: the object mask, where it came from, the mask's pixel box
/// and the condition square around it.
#[derive(Clone, Debug)]
pub struct Cut {
    pub crop: CropBox,
    pub mask_source: MaskSource,
    /// The object mask at the original resolution.
    pub mask: Vec<bool>,
    bb: PixelBox,
}

/// The object mask and the crop box of `preprocess` (the square: side `floor(max(w, h) / 0.75)`, the box placed at
/// offset `side/2 − w/2` in integer arithmetic). Errors as `preprocess`.
pub fn cut<'i>(img: impl Into<RgbaView<'i>>, mask: Option<&Mask>) -> Result<Cut> {
    let img: RgbaView = img.into();
    let (object, bb, source) = object_mask(img, mask)?;
    let (bx, by, bw, bh) = bb;
    let side = bw.max(bh) * FILL_RATIO_DEN / FILL_RATIO_NUM;
    let (ox, oy) = (side / 2 - bw / 2, side / 2 - bh / 2);
    Ok(Cut {
        crop: CropBox {
            x0: bx as f64 - ox as f64,
            y0: by as f64 - oy as f64,
            side: side as f64,
            width: img.width,
            height: img.height,
        },
        mask_source: source,
        mask: object,
        bb,
    })
}

impl Cut {
    // The original pixel i is object (kept) or made transparent black; the image's own alpha is kept as is (soft
    // edges), as the official crop does.
    fn keep(&self, i: usize) -> bool {
        self.mask_source == MaskSource::Alpha || self.mask[i]
    }

    /// Today's condition image: the square cut (pixels outside the mask transparent) and resized to 252² with
    /// Pillow's premultiplied bicubic (`resize_to_cond`). `img` must be the image `cut` was made from.
    pub fn crop_resize<'i>(self, img: impl Into<RgbaView<'i>>) -> Preprocessed {
        let img: RgbaView = img.into();
        let w = img.width;
        let (bx, by, bw, bh) = self.bb;
        let side = self.crop.side as usize;
        let (ox, oy) = (
            (bx as f64 - self.crop.x0) as usize,
            (by as f64 - self.crop.y0) as usize,
        );
        let mut square = vec![0u8; side * side * 4];
        for y in 0..bh {
            for x in 0..bw {
                let src = (by + y) * w + bx + x;
                if self.keep(src) {
                    let dst = ((oy + y) * side + ox + x) * 4;
                    square[dst..dst + 4].copy_from_slice(&img.data[src * 4..src * 4 + 4]);
                }
            }
        }
        let cond_rgba = resize_to_cond(&Rgba8 {
            width: side,
            height: side,
            data: square,
        });
        self.done(cond_rgba)
    }

    /// The condition image warped through `h` (condition pixel-edge → original pixel-edge coordinates, e.g.
    /// `FrameMap::homography`, the virtual camera's view) with the resize's arithmetic (`ops::warp::warp_cpu`:
    /// premultiplied Pillow bicubic, the support widened by H's scale at the centre, rounded as Pillow rounds):
    /// pixels outside the mask and the image are transparent, as in `crop_resize`. When `h` is the crop box's scale and
    /// translation, this is `crop_resize` up to Pillow's 8-bit intermediate rounding (`tests/kernels_warp.rs`).
    pub fn warp<'i>(self, img: impl Into<RgbaView<'i>>, h: &Homography) -> Result<Preprocessed> {
        let img: RgbaView = img.into();
        let mut pre = premultiply_rgba(img.data);
        for (i, px) in pre.chunks_exact_mut(4).enumerate() {
            if !self.keep(i) {
                px.fill(0);
            }
        }
        let plan = WarpPlan::new(h, COND_SIZE, COND_SIZE)?;
        let v = warp_cpu(&pre, img.width, img.height, &plan)?;
        let cond_rgba = unpremultiply_rgba(&quantize(&v));
        Ok(self.done(cond_rgba))
    }

    /// Each image row holding pixels of the box `cut` drew (α > 0 for the image's own alpha, else the mask's):
    /// (row, first column, last column). `img` must be the image `cut` was made from.
    pub fn box_rows<'i>(&self, img: impl Into<RgbaView<'i>>) -> Vec<(usize, usize, usize)> {
        let img: RgbaView = img.into();
        let (bx, by, bw, bh) = self.bb;
        let on = |i: usize| match self.mask_source {
            MaskSource::Alpha => img.data[i * 4 + 3] > 0,
            _ => self.mask[i],
        };
        (by..by + bh)
            .filter_map(|r| {
                let row = |x: &usize| on(r * img.width + x);
                let first = (bx..bx + bw).find(row)?;
                let last = (bx..bx + bw).rev().find(row)?;
                Some((r, first, last))
            })
            .collect()
    }

    fn done(self, cond_rgba: Vec<u8>) -> Preprocessed {
        Preprocessed {
            cond_rgba,
            crop: self.crop,
            mask_source: self.mask_source,
            mask: self.mask,
        }
    }
}

/// Preprocess the user's image (and optional mask of the same size) into TGS's condition RGBA plus the crop box:
/// `cut` then `Cut::crop_resize`.
/// Errors: a mask of another size than the image, an empty mask (or a fully transparent image), a malformed image.
pub fn preprocess<'i>(img: impl Into<RgbaView<'i>>, mask: Option<&Mask>) -> Result<Preprocessed> {
    let img: RgbaView = img.into();
    Ok(cut(img, mask)?.crop_resize(img))
}
