//! TGS's image input (spec §1.2), from decoded RGBA (`io::image`; RGB taken as opaque): resize to 252×252 the way
//! Pillow's `Image.resize` does for RGBA (premultiply to "RGBa", separable bicubic with a = −0.5 and the support
//! widened by the downscale factor, 8-bit fixed-point coefficients, horizontal pass first, unpremultiply; an image
//! already 252×252 is used as is), composite over white keeping α as the mask, and ImageNet-normalize into the
//! CHW tensor DINOv2 takes. The float steps follow the reference bit for bit (u8/255 in f64 rounded to f32, then f32
//! arithmetic).

use crate::{Error, Result};

/// Condition image side (`cond_width` = `cond_height`), a multiple of the 14-pixel patch.
pub const COND_SIZE: usize = 252;
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The network's view of one input image.
#[derive(Clone, Debug)]
pub struct CondImage {
    pub size: usize,
    /// RGB composited over white, HWC, in [0, 1].
    pub rgb: Vec<f32>,
    /// α in [0, 1], HW (not thresholded).
    pub mask: Vec<f32>,
    /// (rgb − mean)/std, CHW: the DINOv2 input.
    pub normalized: Vec<f32>,
}

pub use crate::io::image::Rgba8;

/// Pillow `convert("RGBA").resize((252, 252))` (bicubic on premultiplied alpha); a 252×252 image is returned as is.
pub fn resize_to_cond(img: &Rgba8) -> Vec<u8> {
    if img.width == COND_SIZE && img.height == COND_SIZE {
        return img.data.clone();
    }
    let pre = premultiply_rgba(&img.data);
    let out = resize_bicubic_u8x4(&pre, img.width, img.height, COND_SIZE, COND_SIZE);
    unpremultiply_rgba(&out)
}

/// RGBA8 → Pillow's premultiplied "RGBa" (c·α/255 rounded, its MULDIV255).
pub fn premultiply_rgba(rgba: &[u8]) -> Vec<u8> {
    rgba.chunks(4).flat_map(premultiply).collect()
}

/// Pillow's "RGBa" → RGBA8 (255·c/α truncated and clipped; α ∈ {0, 255} leaves the colour as is).
pub fn unpremultiply_rgba(rgba: &[u8]) -> Vec<u8> {
    rgba.chunks(4).flat_map(unpremultiply).collect()
}

// Pillow's RGBA → RGBa: c·α/255 rounded (its MULDIV255).
fn premultiply(p: &[u8]) -> [u8; 4] {
    let a = p[3] as u32;
    let m = |c: u8| {
        let t = c as u32 * a + 128;
        (((t >> 8) + t) >> 8) as u8
    };
    [m(p[0]), m(p[1]), m(p[2]), p[3]]
}

// Pillow's RGBa → RGBA: 255·c/α truncated and clipped; α ∈ {0, 255} leaves the colour as is.
fn unpremultiply(p: &[u8]) -> [u8; 4] {
    let a = p[3] as u32;
    if a == 0 || a == 255 {
        return [p[0], p[1], p[2], p[3]];
    }
    let u = |c: u8| ((255 * c as u32) / a).min(255) as u8;
    [u(p[0]), u(p[1]), u(p[2]), p[3]]
}

// Pillow's bicubic (a = −0.5), shared with the perspective warp's reference (`ops::warp`).
use crate::ops::warp::pillow_cubic as bicubic_filter;

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc`: per output index, the first input index and its
/// fixed-point weights, all in one flat array (three allocations per axis, not two per output index).
struct Coeffs {
    /// Per output index: (first input index, start in `weights`, tap count).
    taps: Vec<(usize, usize, usize)>,
    weights: Vec<i32>,
}

impl Coeffs {
    fn iter(&self) -> impl Iterator<Item = (usize, &[i32])> {
        self.taps
            .iter()
            .map(|&(x0, at, n)| (x0, &self.weights[at..at + n]))
    }
}

fn coeffs(in_size: usize, out_size: usize) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let one = (1u32 << PRECISION_BITS) as f64;
    let mut out = Coeffs {
        taps: Vec::with_capacity(out_size),
        weights: Vec::new(),
    };
    let mut k: Vec<f64> = Vec::new();
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        let xmin = ((center - support + 0.5) as isize).max(0) as usize;
        let xmax = ((center + support + 0.5) as isize).min(in_size as isize) as usize;
        k.clear();
        k.extend((xmin..xmax).map(|x| bicubic_filter((x as f64 - center + 0.5) * ss)));
        let ww: f64 = k.iter().sum();
        if ww != 0.0 {
            k.iter_mut().for_each(|v| *v /= ww);
        }
        out.taps.push((xmin, out.weights.len(), k.len()));
        out.weights.extend(k.iter().map(|&v| {
            if v < 0.0 {
                (-0.5 + v * one) as i32
            } else {
                (0.5 + v * one) as i32
            }
        }));
    }
    out
}

fn clip8(v: i64) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Pillow's 8-bit separable resample of 4-channel pixels: horizontal pass, then vertical.
fn resize_bicubic_u8x4(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    let half = 1i64 << (PRECISION_BITS - 1);
    let mut tmp = vec![0u8; h * ow * 4];
    if ow != w {
        let cx = coeffs(w, ow);
        for y in 0..h {
            for (x, (x0, k)) in cx.iter().enumerate() {
                for c in 0..4 {
                    let mut s = half;
                    for (i, &kv) in k.iter().enumerate() {
                        s += src[(y * w + x0 + i) * 4 + c] as i64 * kv as i64;
                    }
                    tmp[(y * ow + x) * 4 + c] = clip8(s);
                }
            }
        }
    } else {
        tmp.copy_from_slice(src);
    }
    if oh == h {
        return tmp;
    }
    let cy = coeffs(h, oh);
    let mut out = vec![0u8; oh * ow * 4];
    for (y, (y0, k)) in cy.iter().enumerate() {
        for x in 0..ow {
            for c in 0..4 {
                let mut s = half;
                for (i, &kv) in k.iter().enumerate() {
                    s += tmp[((y0 + i) * ow + x) * 4 + c] as i64 * kv as i64;
                }
                out[(y * ow + x) * 4 + c] = clip8(s);
            }
        }
    }
    out
}

/// From 252×252 RGBA8 (`input_rgba_252_u8`) to the composited image, mask and normalized CHW tensor.
/// A fully transparent image has no object to reconstruct and is an error.
pub fn cond_from_rgba(rgba: &[u8], size: usize) -> Result<CondImage> {
    let n = size * size;
    if rgba.len() != n * 4 {
        return Err(Error::input(format!(
            "RGBA buffer of {} bytes for a {size}×{size} image",
            rgba.len()
        )));
    }
    if rgba.chunks(4).all(|p| p[3] == 0) {
        return Err(Error::input(
            "the image is fully transparent (no foreground): no object to reconstruct",
        ));
    }
    let f = |v: u8| (v as f64 / 255.0) as f32;
    let mut rgb = vec![0f32; n * 3];
    let mut mask = vec![0f32; n];
    let mut normalized = vec![0f32; n * 3];
    for i in 0..n {
        let a = f(rgba[i * 4 + 3]);
        mask[i] = a;
        for c in 0..3 {
            let v = f(rgba[i * 4 + c]) * a + 1.0f32 * (1.0f32 - a);
            rgb[i * 3 + c] = v;
            normalized[c * n + i] = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Ok(CondImage {
        size,
        rgb,
        mask,
        normalized,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coefficients_sum_to_one_in_fixed_point() {
        for &(i, o) in &[(256, 252), (1024, 252), (100, 252)] {
            for (_, k) in coeffs(i, o).iter() {
                let s: i64 = k.iter().map(|&v| v as i64).sum();
                assert!(
                    (s - (1 << PRECISION_BITS)).abs() <= k.len() as i64,
                    "{i}->{o}: {s}"
                );
            }
        }
    }

    #[test]
    fn premultiply_roundtrip_is_close() {
        for a in [1u8, 17, 128, 254, 255] {
            for c in [0u8, 1, 100, 200, 255] {
                let p = premultiply(&[c, c, c, a]);
                let u = unpremultiply(&p);
                assert!(
                    (u[0] as i32 - c as i32).abs() <= (255 / a as i32) + 1,
                    "c {c} a {a}: {u:?}"
                );
            }
        }
    }
}
