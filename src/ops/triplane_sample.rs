//! Triplane kernels (`shaders/triplane_sample.wgsl`, TGS spec §7, §9.1):
//! - `triplane_sample`: TGS's `query_triplane`, a bilinear `grid_sample` (align_corners=False, zero padding) of
//!   the three planes `[3, C, H, W]` (xy, xz, yz) at each point's normalised coordinates, giving `[N, 3·C]`
//!   features in the order [xy, xz, yz];
//! - `planes_to_tokens` / `tokens_to_planes`: the tokenizer's flatten (planes + learned embedding → tokens
//!   `[3·H·W, C]`, token t = plane·H·W + row·W + col) and its inverse.
//!
//! CPU references beside the host ops, with the same f32 arithmetic as the kernel (and torch's CPU kernel).

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static TRIPLANE_SAMPLE: Shader<Params> = Shader::new(ShaderSpec {
    name: "triplane_sample",
    source: include_str!("../../shaders/triplane_sample.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(Params {
        n,
        c,
        h,
        w,
        radius,
        _a,
        _b,
        _c
    }),
});

const WG: u32 = 256;

/// The three planes, in TGS's order.
pub const PLANES: usize = 3;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    c: u32,
    h: u32,
    w: u32,
    radius: f32,
    _a: u32,
    _b: u32,
    _c: u32,
}

fn plane_dims(op: &str, t: &Tensor) -> Result<(usize, usize, usize)> {
    if t.shape.len() != 4 || t.shape[0] != PLANES {
        return Err(Error::shape(
            op,
            format!("triplane {:?}: expected [3, C, H, W]", t.shape),
        ));
    }
    Ok((t.shape[1], t.shape[2], t.shape[3]))
}

/// Bilinear samples of `planes` `[3, C, H, W]` at `points` `[N, 3]` inside the box ±`radius` → `[N, 3·C]`.
pub fn triplane_sample(
    st: &mut Stage,
    planes: &Tensor,
    points: &Tensor,
    radius: f32,
) -> Result<Tensor> {
    let (c, h, w) = plane_dims("triplane_sample", planes)?;
    if points.dim_back(0) != 3 || points.numel() == 0 {
        return Err(Error::shape(
            "triplane_sample",
            format!("points {:?}: expected [N, 3]", points.shape),
        ));
    }
    let n = points.numel() / 3;
    let out = st.alloc_f32(&[n, PLANES * c])?;
    let p = Params {
        n: n as u32,
        c: c as u32,
        h: h as u32,
        w: w as u32,
        radius,
        _a: 0,
        _b: 0,
        _c: 0,
    };
    let k = st.kernel(&TRIPLANE_SAMPLE, "sample", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[planes, points, &out],
        (out.numel() as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// CPU reference of `triplane_sample` (planes `[3, c, h, w]`, points `[n, 3]`).
pub fn triplane_sample_cpu(
    planes: &[f32],
    c: usize,
    h: usize,
    w: usize,
    points: &[f32],
    radius: f32,
) -> Vec<f32> {
    let n = points.len() / 3;
    let mut out = vec![0f32; n * PLANES * c];
    let span = 2.0 * radius;
    let tap = |base: usize, x: i64, y: i64| -> f32 {
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            0.0
        } else {
            planes[base + y as usize * w + x as usize]
        }
    };
    for i in 0..n {
        let g: Vec<f32> = (0..3)
            .map(|a| ((points[3 * i + a] + radius) / span) * 2.0 - 1.0)
            .collect();
        for (plane, (ax, ay)) in [(0, 1), (0, 2), (1, 2)].into_iter().enumerate() {
            let ux = (g[ax] + 1.0) * (w as f32 / 2.0) - 0.5;
            let uy = (g[ay] + 1.0) * (h as f32 / 2.0) - 0.5;
            let (fx, fy) = (ux.floor(), uy.floor());
            let (we, ws) = (ux - fx, uy - fy);
            let (ww, wn) = (1.0 - we, 1.0 - ws);
            let (x0, y0) = (fx as i64, fy as i64);
            for ch in 0..c {
                let base = (plane * c + ch) * h * w;
                let mut acc = tap(base, x0, y0) * (wn * ww);
                acc += tap(base, x0 + 1, y0) * (wn * we);
                acc += tap(base, x0, y0 + 1) * (ws * ww);
                acc += tap(base, x0 + 1, y0 + 1) * (ws * we);
                out[(i * PLANES + plane) * c + ch] = acc;
            }
        }
    }
    out
}

/// Planes `[3, C, H, W]` + learned embedding (same shape) → tokens `[3·H·W, C]`.
pub fn planes_to_tokens(st: &mut Stage, planes: &Tensor, embedding: &Tensor) -> Result<Tensor> {
    let (c, h, w) = plane_dims("planes_to_tokens", planes)?;
    if embedding.shape != planes.shape {
        return Err(Error::shape(
            "planes_to_tokens",
            format!(
                "embedding {:?} does not match planes {:?}",
                embedding.shape, planes.shape
            ),
        ));
    }
    let out = st.alloc_f32(&[PLANES * h * w, c])?;
    layout_dispatch(st, "to_tokens", planes, embedding, &out, c, h, w)?;
    Ok(out)
}

/// Tokens `[3·h·w, c]` → planes `[3, c, h, w]`.
pub fn tokens_to_planes(st: &mut Stage, tokens: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let hw = PLANES * h * w;
    if hw == 0
        || !tokens.numel().is_multiple_of(hw)
        || tokens.shape.len() != 2
        || tokens.shape[0] != hw
    {
        return Err(Error::shape(
            "tokens_to_planes",
            format!("tokens {:?}: expected [{hw}, C]", tokens.shape),
        ));
    }
    let c = tokens.shape[1];
    let out = st.alloc_f32(&[PLANES, c, h, w])?;
    layout_dispatch(st, "to_planes", tokens, tokens, &out, c, h, w)?;
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn layout_dispatch(
    st: &mut Stage,
    entry: &str,
    src: &Tensor,
    aux: &Tensor,
    out: &Tensor,
    c: usize,
    h: usize,
    w: usize,
) -> Result<()> {
    let p = Params {
        n: PLANES as u32,
        c: c as u32,
        h: h as u32,
        w: w as u32,
        radius: 0.0,
        _a: 0,
        _b: 0,
        _c: 0,
    };
    let k = st.kernel(&TRIPLANE_SAMPLE, entry, &[])?;
    st.dispatch_linear(&k, &p, &[src, aux, out], (out.numel() as u32).div_ceil(WG))
}

/// CPU reference of `planes_to_tokens` (without the embedding: pass it pre-added, or zeros).
pub fn planes_to_tokens_cpu(planes: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let hw = h * w;
    let mut out = vec![0f32; planes.len()];
    for b in 0..PLANES {
        for ch in 0..c {
            for pix in 0..hw {
                out[(b * hw + pix) * c + ch] = planes[(b * c + ch) * hw + pix];
            }
        }
    }
    out
}

/// CPU reference of `tokens_to_planes`.
pub fn tokens_to_planes_cpu(tokens: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let hw = h * w;
    let mut out = vec![0f32; tokens.len()];
    for b in 0..PLANES {
        for ch in 0..c {
            for pix in 0..hw {
                out[(b * c + ch) * hw + pix] = tokens[(b * hw + pix) * c + ch];
            }
        }
    }
    out
}
