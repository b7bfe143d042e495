//! 3-NN inverse-squared-distance interpolation (torch_geometric `knn_interpolate`, k = 3): for each target y, the
//! three nearest sources by f32 squared distance (`fps::d2`; ties → lower index), w_k = 1 / max(d²_k, 1e-16), and
//! f(y) = Σ_k w_k·f(x_k) / Σ_k w_k, terms summed nearest first.

use crate::ops::fps::d2;

/// CPU reference for the search: (indices m×3, weights m×3), nearest first.
pub fn three_nn_cpu(src: &[f32], tgt: &[f32]) -> (Vec<u32>, Vec<f32>) {
    let n = src.len() / 3;
    let m = tgt.len() / 3;
    assert!(n >= 3, "three_nn needs at least 3 sources");
    let mut idx = vec![0u32; m * 3];
    let mut w = vec![0f32; m * 3];
    for i in 0..m {
        let t = &tgt[3 * i..3 * i + 3];
        // Valid indices from the start: with overflowing (inf) or NaN distances nothing ever compares below inf,
        // and a sentinel index would then be used to gather (the panic of issue 13). Callers refuse such clouds.
        let mut best = [
            (f32::INFINITY, 0u32),
            (f32::INFINITY, 1),
            (f32::INFINITY, 2),
        ];
        for j in 0..n {
            let d = d2(&src[3 * j..3 * j + 3], t);
            // strict < keeps the lower index on ties
            if d < best[2].0 {
                if d < best[1].0 {
                    best[2] = best[1];
                    if d < best[0].0 {
                        best[1] = best[0];
                        best[0] = (d, j as u32);
                    } else {
                        best[1] = (d, j as u32);
                    }
                } else {
                    best[2] = (d, j as u32);
                }
            }
        }
        for k in 0..3 {
            idx[i * 3 + k] = best[k].1;
            w[i * 3 + k] = 1.0 / best[k].0.max(1e-16);
        }
    }
    (idx, w)
}

/// CPU reference for the interpolation of `c`-channel source features.
pub fn interpolate_cpu(src_feat: &[f32], c: usize, idx: &[u32], w: &[f32]) -> Vec<f32> {
    let m = idx.len() / 3;
    let mut out = vec![0f32; m * c];
    for i in 0..m {
        let ws = w[i * 3] + w[i * 3 + 1] + w[i * 3 + 2];
        for ch in 0..c {
            let mut acc = 0f32;
            for k in 0..3 {
                acc += src_feat[idx[i * 3 + k] as usize * c + ch] * w[i * 3 + k];
            }
            out[i * c + ch] = acc / ws;
        }
    }
    out
}

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static THREE_NN: Shader<NnParams> = Shader::new(ShaderSpec {
    name: "three_nn",
    source: include_str!("../../shaders/three_nn.wgsl"),
    consts: &[("WG", 64)],
    floats: &[],
    params: params_layout!(NnParams { n, m, c, _pad }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct NnParams {
    n: u32,
    m: u32,
    c: u32,
    _pad: u32,
}

/// GPU 3-NN search: (indices [m, 3] u32, weights [m, 3] f32).
pub fn three_nn(st: &mut Stage, src: &Tensor, tgt: &Tensor) -> Result<(Tensor, Tensor)> {
    let n = src.numel() / 3;
    let m = tgt.numel() / 3;
    if n < 3 {
        return Err(Error::shape(
            "three_nn",
            format!("{n} sources, need at least 3"),
        ));
    }
    let k = st.kernel(&THREE_NN, "three_nn", &[])?;
    let idx = st.alloc(&[m, 3], DType::U32)?;
    let w = st.alloc(&[m, 3], DType::F32)?;
    // The module's feat/out slots are unused by this entry point; bind a small scratch for `out`.
    let scratch = st.alloc(&[1], DType::F32)?;
    let p = NnParams {
        n: n as u32,
        m: m as u32,
        c: 0,
        _pad: 0,
    };
    st.dispatch_linear(
        &k,
        &p,
        &[src, tgt, &idx, &w, src, &scratch],
        (m as u32).div_ceil(64),
    )?;
    Ok((idx, w))
}

/// GPU interpolation of `feat` (n × c) onto the targets of `three_nn`.
pub fn interpolate(
    st: &mut Stage,
    idx: &Tensor,
    w: &Tensor,
    feat: &Tensor,
    c: usize,
) -> Result<Tensor> {
    let m = idx.numel() / 3;
    let n = feat.numel() / c.max(1);
    if feat.numel() != n * c {
        return Err(Error::shape(
            "interpolate",
            format!("features {:?} are not rows of {c}", feat.shape),
        ));
    }
    let k = st.kernel(&THREE_NN, "interp", &[])?;
    let out = st.alloc(&[m, c], DType::F32)?;
    let p = NnParams {
        n: n as u32,
        m: m as u32,
        c: c as u32,
        _pad: 0,
    };
    st.dispatch_linear(
        &k,
        &p,
        &[feat, feat, idx, w, feat, &out],
        ((m * c) as u32).div_ceil(64),
    )?;
    Ok(out)
}
