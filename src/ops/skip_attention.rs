//! The non-matmul parts of Snowflake's SkipTransformer vector attention (`shaders/skip_attention.wgsl`, spec §5.5):
//! the neighbour gathers that build the per-pair MLP inputs, and the per-channel softmax over each point's K
//! neighbours with the centre-value aggregation agg_i = Σ_j w_ij ⊙ (v_i + pe_ij). Pair rows are point-major:
//! row i·K + j is neighbour j of point i, matching `knn`'s `[n, K]` index layout. The per-pair MLPs themselves
//! run as `ops::matmul` over the n·K rows. CPU references beside each host op.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static SKIP_ATTENTION: Shader<Params> = Shader::new(ShaderSpec {
    name: "skip_attention",
    source: include_str!("../../shaders/skip_attention.wgsl"),
    consts: &[("WG", WG)],
    floats: &[],
    params: params_layout!(Params { n, kn, d, _p }),
});

const WG: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    kn: u32,
    d: u32,
    _p: u32,
}

fn knn_shape(op: &str, idx: &Tensor, n: usize) -> Result<usize> {
    if idx.shape.len() != 2 || idx.shape[0] != n || idx.shape[1] == 0 {
        return Err(Error::shape(
            op,
            format!("neighbour indices {:?}: expected [{n}, K]", idx.shape),
        ));
    }
    Ok(idx.shape[1])
}

/// pos_rel `[n·K, 4]`: row i·K + j = (x_i − x_{idx[i, j]}, 0); the zero column lets the following matmul (its
/// weight padded with a zero column) take the vec4 kernel. `pos` `[n, 3]`, `idx` `[n, K]` (u32 or i32 ≥ 0).
pub fn rel_pos(st: &mut Stage, pos: &Tensor, idx: &Tensor) -> Result<Tensor> {
    let n = pos.numel() / 3;
    if pos.dim_back(0) != 3 {
        return Err(Error::shape(
            "rel_pos",
            format!("points {:?}: expected [n, 3]", pos.shape),
        ));
    }
    let kn = knn_shape("rel_pos", idx, n)?;
    let out = st.alloc_f32(&[n * kn, 4])?;
    let p = Params {
        n: n as u32,
        kn: kn as u32,
        d: 3,
        _p: 0,
    };
    let k = st.kernel(&SKIP_ATTENTION, "rel_pos", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[pos, idx, pos, pos, pos, &out],
        ((n * kn) as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// h `[n·K, d]`: row i·K + j = (q_i − k_{idx[i, j]}) + pe_{i·K + j}. `q`, `k` `[n, d]`, `pe` `[n·K, d]`.
pub fn qk_pe(st: &mut Stage, q: &Tensor, k: &Tensor, pe: &Tensor, idx: &Tensor) -> Result<Tensor> {
    let d = q.dim_back(0);
    let n = q.numel() / d.max(1);
    let kn = knn_shape("qk_pe", idx, n)?;
    if k.numel() != n * d || pe.numel() != n * kn * d || d == 0 {
        return Err(Error::shape(
            "qk_pe",
            format!(
                "q {:?}, k {:?}, pe {:?}: expected [{n}, d], [{n}, d], [{}, d]",
                q.shape,
                k.shape,
                pe.shape,
                n * kn
            ),
        ));
    }
    let out = st.alloc_f32(&[n * kn, d])?;
    let p = Params {
        n: n as u32,
        kn: kn as u32,
        d: d as u32,
        _p: 0,
    };
    let kern = st.kernel(&SKIP_ATTENTION, "qk_pe", &[])?;
    st.dispatch_linear(
        &kern,
        &p,
        &[q, idx, q, k, pe, &out],
        ((n * kn * d) as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// agg `[n, d]`: per point and channel, w = softmax_j(logits[i·K + j]) and agg = Σ_j w_j·(v_i + pe_{i·K + j}).
/// `logits`, `pe` `[n·K, d]`, `v` `[n, d]`; `kn` = K.
pub fn softmax_agg(
    st: &mut Stage,
    logits: &Tensor,
    v: &Tensor,
    pe: &Tensor,
    kn: usize,
) -> Result<Tensor> {
    let d = v.dim_back(0);
    let n = v.numel() / d.max(1);
    if d == 0 || kn == 0 || logits.numel() != n * kn * d || pe.numel() != n * kn * d {
        return Err(Error::shape(
            "softmax_agg",
            format!(
                "logits {:?}, v {:?}, pe {:?} with K = {kn}: expected [n·K, d], [n, d], [n·K, d]",
                logits.shape, v.shape, pe.shape
            ),
        ));
    }
    let out = st.alloc_f32(&[n, d])?;
    let p = Params {
        n: n as u32,
        kn: kn as u32,
        d: d as u32,
        _p: 0,
    };
    let k = st.kernel(&SKIP_ATTENTION, "softmax_agg", &[])?;
    // The pos/idx slots are unused by this entry; v stands in for both (read-only aliases are fine).
    st.dispatch_linear(
        &k,
        &p,
        &[v, v, logits, v, pe, &out],
        ((n * d) as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// CPU reference of `rel_pos` (`[n·K, 4]`, zero last column).
pub fn rel_pos_cpu(pos: &[f32], idx: &[u32], kn: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * 4);
    for (g, &j) in idx.iter().enumerate() {
        let i = g / kn;
        for e in 0..3 {
            out.push(pos[3 * i + e] - pos[3 * j as usize + e]);
        }
        out.push(0.0);
    }
    out
}

/// CPU reference of `qk_pe`.
pub fn qk_pe_cpu(q: &[f32], k: &[f32], pe: &[f32], idx: &[u32], kn: usize, d: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(pe.len());
    for (pr, &j) in idx.iter().enumerate() {
        let i = pr / kn;
        for c in 0..d {
            out.push((q[i * d + c] - k[j as usize * d + c]) + pe[pr * d + c]);
        }
    }
    out
}

/// CPU reference of `softmax_agg`, in f64.
pub fn softmax_agg_cpu(logits: &[f32], v: &[f32], pe: &[f32], kn: usize, d: usize) -> Vec<f32> {
    let n = v.len() / d;
    let mut out = vec![0f32; n * d];
    for i in 0..n {
        for c in 0..d {
            let at = |j: usize| (i * kn + j) * d + c;
            let m = (0..kn)
                .map(|j| logits[at(j)] as f64)
                .fold(f64::MIN, f64::max);
            let s: f64 = (0..kn).map(|j| (logits[at(j)] as f64 - m).exp()).sum();
            let vi = v[i * d + c] as f64;
            out[i * d + c] = (0..kn)
                .map(|j| (logits[at(j)] as f64 - m).exp() / s * (vi + pe[at(j)] as f64))
                .sum::<f64>() as f32;
        }
    }
    out
}
