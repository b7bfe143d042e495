//! PNG output for rendered frames, written atomically (temporary file + rename, never a partial PNG).
//!
//! Quantisation follows TGS's frame saving: clip to [0, 1], ×255, truncate to u8.

use super::cpu::RenderImage;
use crate::outputs::write_atomic;
use crate::{Error, Result};
use std::path::Path;

fn quantize(v: f32) -> u8 {
    // NaN maps to 0 (`as` saturates and sends NaN to 0), so a broken pixel is visible, not a panic.
    (v.clamp(0.0, 1.0) * 255.0) as u8
}

/// The frame as 8-bit RGB (or RGBA with the alpha image when `with_alpha`).
pub fn to_8bit(img: &RenderImage, with_alpha: bool) -> Vec<u8> {
    let n = (img.width * img.height) as usize;
    let ch = if with_alpha { 4 } else { 3 };
    let mut out = Vec::with_capacity(n * ch);
    for i in 0..n {
        out.extend(img.rgb[i * 3..i * 3 + 3].iter().map(|&v| quantize(v)));
        if with_alpha {
            out.push(quantize(img.alpha[i]));
        }
    }
    out
}

/// Encodes to PNG bytes.
pub fn encode_png(img: &RenderImage, with_alpha: bool) -> Result<Vec<u8>> {
    let px = to_8bit(img, with_alpha);
    let mut bytes = Vec::new();
    let ct = if with_alpha {
        image::ExtendedColorType::Rgba8
    } else {
        image::ExtendedColorType::Rgb8
    };
    use image::ImageEncoder;
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(&px, img.width, img.height, ct)
        .map_err(|e| Error::input(format!("PNG encoding failed: {e}")))?;
    Ok(bytes)
}

/// Writes a PNG atomically.
pub fn write_png(path: impl AsRef<Path>, img: &RenderImage, with_alpha: bool) -> Result<()> {
    let path = path.as_ref();
    let bytes = encode_png(img, with_alpha).map_err(|e| Error::file(path, e.to_string()))?;
    write_atomic(path, &bytes)
}

/// The depth image as 16-bit grayscale millimetres: the mean depth of the covered part, ΣzαᵢTᵢ / (1 − T), where the
/// coverage 1 − T is at least 1e−3, and 0 (no data) elsewhere; clamped to 65535 mm.
pub fn depth_to_mm16(img: &RenderImage) -> Vec<u16> {
    img.depth
        .iter()
        .zip(&img.alpha)
        .map(|(&d, &a)| {
            if a >= 1e-3 && d.is_finite() {
                ((d / a) * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect()
}

/// Writes the depth image (see [`depth_to_mm16`]) as a 16-bit grayscale PNG, atomically.
pub fn write_depth_png(path: impl AsRef<Path>, img: &RenderImage) -> Result<()> {
    let path = path.as_ref();
    let mm = depth_to_mm16(img);
    // The encoder takes 16-bit samples in native byte order (it writes them big endian itself).
    let raw: Vec<u8> = mm.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let mut bytes = Vec::new();
    use image::ImageEncoder;
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(&raw, img.width, img.height, image::ExtendedColorType::L16)
        .map_err(|e| Error::file(path, format!("PNG encoding failed: {e}")))?;
    write_atomic(path, &bytes)
}
