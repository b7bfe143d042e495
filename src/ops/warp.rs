//! Perspective warp of an RGBA8 image through a homography (`shaders/warp.wgsl`), with the arithmetic of
//! TGS's condition resize (`models::tgs::image::resize_to_cond`, Pillow's `Image.resize` bicubic on premultiplied
//! alpha): the same filter (Keys cubic, a = −0.5), the same support widened by the downscale factor, the same
//! normalisation of the weights, so that a pure scale + translate `Homography` gives Pillow's crop + resize
//! (up to Pillow's 8-bit intermediate rounding; `tests/kernels_warp.rs` measures it).
//!
//! Pixel convention: pixel-edge coordinates in both images, pixel (row r, col c) spans [c, c+1) × [r, r+1).
//! Output pixel (i, j) samples the source at q = H(j + ½, i + ½); its taps are the source pixels whose centres
//! (c + ½, r + ½) lie within the support of q, weight k((c + ½ − q_x)/s_x)·k((r + ½ − q_y)/s_y), divided by the
//! sum of the weights (Pillow's normalisation). Source pixels outside the image are transparent black and keep
//! their weight (the padding of the condition square).
//!
//! Downsampling: the filter scale s = (s_x, s_y) is constant over the output, Pillow's max(1, in/out) per source
//! axis taken from H's Jacobian at the output's centre (`WarpPlan::new`: the row norms, |∂q_x/∂p| and |∂q_y/∂p|,
//! which are Pillow's scale when H is a scale + translate). Across a perspective crop the true local scale varies
//! with the keystone (about ±6 % over a 15° off-axis crop): the antialiasing is exact at the centre and a few
//! percent too wide or narrow at the far corners.
//!
//! Layout: the source as one u32 per pixel (RGBA8 little-endian, premultiplied), the output `[ho, wo, 4]` f32
//! premultiplied in 0..255 units before rounding; `quantize` rounds it as Pillow's `clip8` does. CPU reference
//! `warp_cpu` (f64) beside the kernel.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static WARP: Shader<Params> = Shader::new(ShaderSpec {
    name: "warp",
    source: include_str!("../../shaders/warp.wgsl"),
    consts: &[("WG", WG)],
    floats: &[("A", PILLOW_A)],
    params: params_layout!(Params {
        h0,
        h1,
        h2,
        w,
        h,
        wo,
        ho,
        fs,
        _p
    }),
});

const WG: u32 = 64;

/// Pillow's bicubic coefficient (`BICUBIC`, a = −0.5), the kernel's `A`.
pub const PILLOW_A: f32 = -0.5;

/// Pillow's bicubic filter (a = −0.5), support 2.
pub fn pillow_cubic(x: f64) -> f64 {
    const A: f64 = PILLOW_A as f64;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// A plane projective map, row-major 3×3, from destination pixel-edge coordinates to source pixel-edge
/// coordinates: q = (m·(p, 1)) / w.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography {
    pub m: [[f64; 3]; 3],
}

impl Homography {
    /// q = (s_x·p_x + t_x, s_y·p_y + t_y): a crop + resize.
    pub fn scale_translate(s: [f64; 2], t: [f64; 2]) -> Homography {
        Homography {
            m: [[s[0], 0.0, t[0]], [0.0, s[1], t[1]], [0.0, 0.0, 1.0]],
        }
    }

    /// The source point of destination point `p`; None when p maps to or behind the horizon (w ≤ 0).
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let m = &self.m;
        let x = m[0][0] * p[0] + m[0][1] * p[1] + m[0][2];
        let y = m[1][0] * p[0] + m[1][1] * p[1] + m[1][2];
        let w = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2];
        (w > 0.0 && w.is_finite()).then(|| [x / w, y / w])
    }

    /// The inverse map (source → destination), None when singular.
    pub fn inverse(&self) -> Option<Homography> {
        let m = glam::DMat3::from_cols_array_2d(&self.m).transpose();
        let d = m.determinant();
        if !(d.is_finite() && d.abs() > 1e-300) {
            return None;
        }
        // H·(p, 1) = w·(q, 1) with w > 0, so H⁻¹·(q, 1) = (p, 1)/w: the plain inverse keeps w > 0 in front.
        let r = m.inverse().transpose().to_cols_array_2d();
        Some(Homography { m: r })
    }

    /// ∂q/∂p at `p` (rows: q_x, q_y), None behind the horizon.
    pub fn jacobian(&self, p: [f64; 2]) -> Option<[[f64; 2]; 2]> {
        let m = &self.m;
        let w = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2];
        let q = self.apply(p)?;
        Some([0, 1].map(|r| [0, 1].map(|c| (m[r][c] - q[r] * m[2][c]) / w)))
    }
}

/// The output size, the homography in the kernel's f32 and the filter scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpPlan {
    pub h: Homography,
    /// Output width and height.
    pub wo: usize,
    pub ho: usize,
    /// Pillow's filter scale per source axis (≥ 1), at the output's centre.
    pub fs: [f64; 2],
}

impl WarpPlan {
    /// Plan a `wo`×`ho` warp through `h`. Errors: an empty output, a non-finite map, or an output centre at or
    /// behind the horizon.
    pub fn new(h: &Homography, wo: usize, ho: usize) -> Result<WarpPlan> {
        if wo == 0 || ho == 0 || h.m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::shape(
                "warp",
                format!(
                    "{wo}×{ho} output through {:?}: expected a finite map and a non-empty output",
                    h.m
                ),
            ));
        }
        let c = [0.5 * wo as f64, 0.5 * ho as f64];
        let j = h.jacobian(c).ok_or_else(|| {
            Error::shape(
                "warp",
                format!(
                    "homography {:?} maps the output centre behind the horizon",
                    h.m
                ),
            )
        })?;
        let fs = [0, 1].map(|r| j[r][0].hypot(j[r][1]).max(1.0));
        if fs.iter().any(|v| !v.is_finite()) {
            return Err(Error::shape(
                "warp",
                format!("homography {:?}: degenerate", h.m),
            ));
        }
        Ok(WarpPlan { h: *h, wo, ho, fs })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    h0: [f32; 4],
    h1: [f32; 4],
    h2: [f32; 4],
    w: u32,
    h: u32,
    wo: u32,
    ho: u32,
    fs: [f32; 2],
    _p: [u32; 2],
}

/// RGBA8 bytes (premultiplied) → one u32 per pixel, the kernel's source layout.
pub fn pack_rgba(rgba: &[u8]) -> Vec<u32> {
    rgba.chunks_exact(4)
        .map(|p| u32::from_le_bytes([p[0], p[1], p[2], p[3]]))
        .collect()
}

/// Warp the `w`×`h` source (`pack_rgba` layout, premultiplied) → `[ho, wo, 4]` f32, premultiplied, unrounded.
pub fn warp(st: &mut Stage, src: &Tensor, w: usize, h: usize, plan: &WarpPlan) -> Result<Tensor> {
    if w == 0 || h == 0 || src.numel() != w * h {
        return Err(Error::shape(
            "warp",
            format!(
                "source {:?}: expected {w}×{h} packed RGBA8 pixels",
                src.shape
            ),
        ));
    }
    let y = st.alloc_f32(&[plan.ho, plan.wo, 4])?;
    let row = |r: usize| {
        let m = plan.h.m[r];
        [m[0] as f32, m[1] as f32, m[2] as f32, 0.0]
    };
    let p = Params {
        h0: row(0),
        h1: row(1),
        h2: row(2),
        w: w as u32,
        h: h as u32,
        wo: plan.wo as u32,
        ho: plan.ho as u32,
        fs: plan.fs.map(|v| v as f32),
        _p: [0; 2],
    };
    let k = st.kernel(&WARP, "warp", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[src, &y],
        ((plan.wo * plan.ho) as u32).div_ceil(WG),
    )?;
    Ok(y)
}

/// 1-D taps (index, weight) around source coordinate `q` (pixel-edge) with filter scale `fs`: every pixel whose
/// centre lies within the support 2·fs, in or out of the image.
fn taps(q: f64, fs: f64) -> impl Iterator<Item = (i64, f64)> {
    let support = 2.0 * fs;
    let lo = (q - 0.5 - support).ceil() as i64;
    let hi = (q - 0.5 + support).floor() as i64;
    (lo..=hi).map(move |c| (c, pillow_cubic((c as f64 + 0.5 - q) / fs)))
}

/// CPU reference (f64): the source RGBA8 bytes (premultiplied, `w`×`h`) → `[ho, wo, 4]` premultiplied values.
pub fn warp_cpu(src: &[u8], w: usize, h: usize, plan: &WarpPlan) -> Result<Vec<f32>> {
    if w == 0 || h == 0 || src.len() != w * h * 4 {
        return Err(Error::shape(
            "warp",
            format!("source of {} bytes: expected {w}×{h} RGBA8", src.len()),
        ));
    }
    let mut out = vec![0f32; plan.wo * plan.ho * 4];
    let mut tx: Vec<(i64, f64)> = Vec::new();
    let mut ty: Vec<(i64, f64)> = Vec::new();
    for i in 0..plan.ho {
        for j in 0..plan.wo {
            let Some(q) = plan.h.apply([j as f64 + 0.5, i as f64 + 0.5]) else {
                continue;
            };
            tx.clear();
            tx.extend(taps(q[0], plan.fs[0]));
            ty.clear();
            ty.extend(taps(q[1], plan.fs[1]));
            let norm = tx.iter().map(|t| t.1).sum::<f64>() * ty.iter().map(|t| t.1).sum::<f64>();
            let mut v = [0f64; 4];
            for &(r, wy) in &ty {
                if r < 0 || r >= h as i64 {
                    continue;
                }
                for &(c, wx) in &tx {
                    if c < 0 || c >= w as i64 {
                        continue;
                    }
                    let s = &src[(r as usize * w + c as usize) * 4..][..4];
                    for k in 0..4 {
                        v[k] += wy * wx * s[k] as f64;
                    }
                }
            }
            for k in 0..4 {
                out[(i * plan.wo + j) * 4 + k] = if norm != 0.0 {
                    (v[k] / norm) as f32
                } else {
                    0.0
                };
            }
        }
    }
    Ok(out)
}

/// Round premultiplied values to RGBA8 as Pillow's `clip8` does: ⌊v + ½⌋ clamped to 0..=255.
pub fn quantize(v: &[f32]) -> Vec<u8> {
    v.iter()
        .map(|&x| (x as f64 + 0.5).floor().clamp(0.0, 255.0) as u8)
        .collect()
}
