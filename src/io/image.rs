//! Image files: decode PNG/JPEG/WebP to RGBA8 (RGB gets α = 255), with the format taken from the content and the
//! size checked before the pixels are decoded.

use std::borrow::Cow;
use std::path::Path;

use crate::{Error, Result};

/// Largest decoded image accepted (pixels), so a hostile header cannot ask for gigabytes.
pub const MAX_PIXELS: usize = 64 << 20;
/// Decoded RGBA8 pixels.
#[derive(Clone, Debug)]
pub struct Rgba8 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl Rgba8 {
    /// The pixels borrowed.
    pub fn view(&self) -> RgbaView<'_> {
        RgbaView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }
}

/// RGBA8 pixels, borrowed: what the preprocessing reads (`data` holds `width × height × 4` bytes when it came
/// from [`RgbaImage::borrowed`]; a view of another length is refused where it is read).
#[derive(Clone, Copy, Debug)]
pub struct RgbaView<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u8],
}

impl<'a> From<&'a Rgba8> for RgbaView<'a> {
    fn from(img: &'a Rgba8) -> RgbaView<'a> {
        img.view()
    }
}

/// An RGBA8 image that a frame owns (a one-shot job's decoded file) or borrows (a loop's frame, a numpy array
/// read in place): no copy of the pixels either way.
#[derive(Clone, Debug)]
pub struct RgbaImage<'a> {
    pub width: usize,
    pub height: usize,
    pub data: Cow<'a, [u8]>,
}

impl<'a> RgbaImage<'a> {
    /// Borrow `data`, `width × height` RGBA pixels row-major; another length is an error.
    pub fn borrowed(width: usize, height: usize, data: &'a [u8]) -> Result<RgbaImage<'a>> {
        if width == 0
            || height == 0
            || Some(data.len()) != width.checked_mul(height).and_then(|p| p.checked_mul(4))
        {
            return Err(Error::input(format!(
                "image: {} bytes for {width}×{height} RGBA, expected width × height × 4 and a non-zero size",
                data.len()
            )));
        }
        Ok(RgbaImage {
            width,
            height,
            data: Cow::Borrowed(data),
        })
    }

    /// The pixels borrowed.
    pub fn view(&self) -> RgbaView<'_> {
        RgbaView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }
}

impl From<Rgba8> for RgbaImage<'static> {
    fn from(img: Rgba8) -> RgbaImage<'static> {
        RgbaImage {
            width: img.width,
            height: img.height,
            data: Cow::Owned(img.data),
        }
    }
}

impl<'a> From<&'a Rgba8> for RgbaImage<'a> {
    fn from(img: &'a Rgba8) -> RgbaImage<'a> {
        RgbaImage {
            width: img.width,
            height: img.height,
            data: Cow::Borrowed(&img.data),
        }
    }
}

impl<'a, 'b> From<&'a RgbaImage<'b>> for RgbaView<'a> {
    fn from(img: &'a RgbaImage<'b>) -> RgbaView<'a> {
        img.view()
    }
}

/// Read and decode an image file to RGBA8 (format from the content; RGB gets α = 255).
pub fn decode_file(path: &Path) -> Result<Rgba8> {
    let rgba = read_image_file(path, "image")?.to_rgba8();
    Ok(Rgba8 {
        width: rgba.width() as usize,
        height: rgba.height() as usize,
        data: rgba.into_raw(),
    })
}

/// The one image reader of the crate (colour images, masks, depth PNGs): the file is opened through
/// `io::input` (a regular file, at most `caps::IMAGE` bytes), must be a complete PNG, JPEG or WebP (a truncated one
/// is an error, never padded rows), at most `MAX_PIXELS`, and the memory for its pixels is reserved fallibly first.
/// `what` names the input in errors ("image", "mask image", "depth image").
pub fn read_image_file(path: &Path, what: &str) -> Result<image::DynamicImage> {
    let bytes = crate::io::input::read_input(path, what, crate::io::input::caps::IMAGE)?;
    decode_bytes(&bytes, path, what).map_err(|msg| Error::file(path, msg))
}

fn decode_bytes(
    bytes: &[u8],
    path: &Path,
    what: &str,
) -> std::result::Result<image::DynamicImage, String> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read {what}: {e}"))?;
    let fmt = reader.format();
    let fmt = match fmt {
        Some(
            f @ (image::ImageFormat::Png | image::ImageFormat::Jpeg | image::ImageFormat::WebP),
        ) => f,
        _ => {
            return Err(format!(
                "{what} is not a PNG, JPEG or WebP image (detected {fmt:?})"
            ))
        }
    };
    check_complete(bytes, fmt)?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| format!("cannot decode {what} header: {e}"))?;
    let (w, h) = (w as usize, h as usize);
    if w == 0 || h == 0 {
        return Err(format!("{what} has zero size"));
    }
    if w.saturating_mul(h) > MAX_PIXELS {
        return Err(format!(
            "{what} is {w}×{h}, over the {MAX_PIXELS}-pixel limit"
        ));
    }
    // The decoder's buffer (up to 8 bytes a pixel: 16-bit RGBA) plus one converted copy: reserved once and freed, so
    // an image too large for the memory left is an error here rather than an abort inside the decoder.
    let need = w * h * 16;
    crate::io::input::try_buffer::<u8>(need, path, what).map_err(|_| {
        format!("out of memory: decoding the {w}×{h} {what} needs about {need} bytes")
    })?;
    image::load_from_memory_with_format(bytes, fmt)
        .map_err(|e| format!("cannot decode {what} (truncated or corrupt?): {e}"))
}

/// Whether the file holds a whole image: a PNG up to its `IEND` chunk, a JPEG up to its end-of-image marker (the
/// segments walked by their lengths, the entropy-coded data scanned for the next marker), a WebP as long as its RIFF
/// header says. The decoders pad a truncated image with grey or black rows instead of failing.
pub fn check_complete(b: &[u8], fmt: image::ImageFormat) -> std::result::Result<(), String> {
    match fmt {
        image::ImageFormat::Png => {
            let mut p = 8usize;
            loop {
                if p + 8 > b.len() {
                    return Err("truncated PNG: the file ends before its IEND chunk".into());
                }
                let len = u32::from_be_bytes([b[p], b[p + 1], b[p + 2], b[p + 3]]) as usize;
                let ty = &b[p + 4..p + 8];
                let end = p + 12 + len;
                if end > b.len() {
                    return Err(format!(
                        "truncated PNG: chunk `{}` needs {len} bytes, the file ends first",
                        String::from_utf8_lossy(ty)
                    ));
                }
                if ty == b"IEND" {
                    return Ok(());
                }
                p = end;
            }
        }
        image::ImageFormat::Jpeg => {
            let trunc =
                || "truncated JPEG: the file ends before its end-of-image marker".to_string();
            let mut p = 2usize;
            loop {
                // The next marker: 0xFF (fill bytes allowed) then the code.
                while p < b.len() && b[p] != 0xFF {
                    p += 1;
                }
                while p < b.len() && b[p] == 0xFF {
                    p += 1;
                }
                let m = *b.get(p).ok_or_else(trunc)?;
                p += 1;
                match m {
                    0xD9 => return Ok(()),
                    0x01 | 0xD0..=0xD7 => continue,
                    _ => {}
                }
                if p + 2 > b.len() {
                    return Err(trunc());
                }
                let len = u16::from_be_bytes([b[p], b[p + 1]]) as usize;
                if len < 2 || p + len > b.len() {
                    return Err(trunc());
                }
                p += len;
                if m == 0xDA {
                    // Entropy-coded data runs to the next marker other than a stuffed 0xFF00 or a restart marker.
                    loop {
                        if p + 1 >= b.len() {
                            return Err(trunc());
                        }
                        if b[p] == 0xFF && b[p + 1] != 0x00 && !(0xD0..=0xD7).contains(&b[p + 1]) {
                            break;
                        }
                        p += 1;
                    }
                }
            }
        }
        image::ImageFormat::WebP => {
            if b.len() < 12 {
                return Err("truncated WebP header".into());
            }
            let size = u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize;
            if b.len() < size.saturating_add(8) {
                return Err(format!(
                    "truncated WebP: the RIFF header declares {} bytes, the file has {}",
                    size + 8,
                    b.len()
                ));
            }
            Ok(())
        }
        _ => Ok(()),
    }
}
