//! Projected point features (spec §6.1, §5.2; fixture README §7): each point gathers the feature of its source
//! pixel (`point_raster`'s `src_pixel`) from an S×S feature image that is evaluated on the fly, never stored: the
//! g×g patch tokens [1 + g², C] (token-major, CLS row 0 skipped) bilinearly upsampled to S×S with torch's
//! `align_corners=False` arithmetic, optionally framed by an image [5, S, S] of (rgb, mask, dist) planes as
//! [rgb (3), tokens (C), mask, dist]. Points with src pixel −1 get all-zero rows (TGS's zero-initialised output).

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static PROJECT_FEATURES: Shader<FeatParams> = Shader::new(ShaderSpec {
    name: "project_features",
    source: include_str!("../../shaders/project_features.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(FeatParams {
        n,
        c,
        grid,
        size,
        width,
        image,
        scale,
        _p0
    }),
});

/// Planes of the optional image: rgb (3), mask, dist.
pub const IMAGE_PLANES: usize = 5;

/// One axis of torch's bilinear `align_corners=False` resize from `grid` to `size` at output index `o`:
/// (i0, i1, λ0, λ1), in torch's f32 order.
pub fn bilinear_taps(o: usize, grid: usize, size: usize) -> (usize, usize, f32, f32) {
    let scale = grid as f32 / size as f32;
    let src = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
    let i0 = (src.floor() as usize).min(grid - 1);
    let w1 = (src - i0 as f32).clamp(0.0, 1.0);
    let i1 = i0 + usize::from(i0 < grid - 1);
    (i0, i1, 1.0 - w1, w1)
}

/// Token channel `ch` of the upsampled image at pixel `k` (row-major).
fn token_at(tokens: &[f32], c: usize, grid: usize, size: usize, k: usize, ch: usize) -> f32 {
    let (y0, y1, wy0, wy1) = bilinear_taps(k / size, grid, size);
    let (x0, x1, wx0, wx1) = bilinear_taps(k % size, grid, size);
    let t = |y: usize, x: usize| tokens[(1 + y * grid + x) * c + ch];
    let top = t(y0, x0) * wx0 + t(y0, x1) * wx1;
    let bot = t(y1, x0) * wx0 + t(y1, x1) * wx1;
    top * wy0 + bot * wy1
}

/// CPU reference: [N, C] without `image`, [N, 3 + C + 2] with it.
pub fn project_features_cpu(
    src_pixel: &[i32],
    tokens: &[f32],
    c: usize,
    grid: usize,
    size: usize,
    image: Option<&[f32]>,
) -> Vec<f32> {
    let extra = if image.is_some() { IMAGE_PLANES } else { 0 };
    let w = c + extra;
    let plane = size * size;
    let mut out = vec![0f32; src_pixel.len() * w];
    for (row, &sp) in out.chunks_exact_mut(w).zip(src_pixel) {
        if sp < 0 {
            continue;
        }
        let k = sp as usize;
        let feat = match image {
            Some(im) => {
                for ch in 0..3 {
                    row[ch] = im[ch * plane + k];
                }
                row[3 + c] = im[3 * plane + k];
                row[4 + c] = im[4 * plane + k];
                &mut row[3..3 + c]
            }
            None => &mut row[..],
        };
        for (ch, v) in feat.iter_mut().enumerate() {
            *v = token_at(tokens, c, grid, size, k, ch);
        }
    }
    out
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FeatParams {
    n: u32,
    c: u32,
    grid: u32,
    size: u32,
    width: u32,
    image: u32,
    scale: f32,
    _p0: u32,
}

/// GPU gather: `src_pixel` \[N\] i32, `tokens` \[1 + grid², C\] f32, optional `image` \[5, size, size\] f32 →
/// [N, C] or [N, 3 + C + 2] f32.
pub fn project_features(
    st: &mut Stage,
    src_pixel: &Tensor,
    tokens: &Tensor,
    grid: usize,
    size: usize,
    image: Option<&Tensor>,
) -> Result<Tensor> {
    let op = "project_features";
    if src_pixel.dtype != DType::I32 || src_pixel.shape.len() != 1 {
        return Err(Error::shape(
            op,
            format!(
                "src_pixel {:?} {:?}, expected [N] i32",
                src_pixel.shape, src_pixel.dtype
            ),
        ));
    }
    if grid == 0 || size == 0 {
        return Err(Error::shape(op, format!("grid {grid}, size {size}")));
    }
    if tokens.shape.len() != 2 || tokens.shape[0] != 1 + grid * grid || tokens.dtype != DType::F32 {
        return Err(Error::shape(
            op,
            format!(
                "tokens {:?}, expected [{} (CLS + {grid}²), C] f32",
                tokens.shape,
                1 + grid * grid
            ),
        ));
    }
    if let Some(im) = image {
        if im.shape != [IMAGE_PLANES, size, size] || im.dtype != DType::F32 {
            return Err(Error::shape(
                op,
                format!(
                    "image {:?}, expected [{IMAGE_PLANES}, {size}, {size}] f32",
                    im.shape
                ),
            ));
        }
    }
    let n = src_pixel.shape[0];
    let c = tokens.shape[1];
    let width = c + if image.is_some() { IMAGE_PLANES } else { 0 };
    let total = n * width;
    if total >= u32::MAX as usize {
        return Err(Error::shape(op, format!("{n}×{width} outputs")));
    }
    let k = st.kernel(&PROJECT_FEATURES, "project_features", &[])?;
    let out = st.alloc(&[n, width], DType::F32)?;
    let p = FeatParams {
        n: n as u32,
        c: c as u32,
        grid: grid as u32,
        size: size as u32,
        width: width as u32,
        image: image.is_some() as u32,
        scale: grid as f32 / size as f32,
        _p0: 0,
    };
    // Without an image the slot is bound to the tokens, never read.
    let im = image.unwrap_or(tokens);
    st.dispatch_linear(
        &k,
        &p,
        &[src_pixel, tokens, im, &out],
        (total as u32).div_ceil(256),
    )?;
    Ok(out)
}
