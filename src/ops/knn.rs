//! k-nearest neighbours as Snowflake's `query_knn` (spec §5.5 item 3, fixture README §4): for each query point the
//! `KNN_K` nearest source points, the point itself included, nearest first (the first K of an ascending argsort;
//! equal distances keep the lower index). Distances use the official float32 expression
//! d = (−2·(x·y) + |x|²) + |y|², not Σ(x−y)²: near-ties then resolve as in torch (with exact distances one row of
//! the fixture's stage 1 picks another set). The dot product is a fused chain fma(x₂,y₂, fma(x₁,y₁, x₀·y₀)) (the
//! K = 3 sgemm), the squared norms separate products and adds ((v₀² + v₁²) + v₂²), as torch's `sum(v**2)`; on the
//! fixture this and the unfused forms pick identical sets and orders.
//! GPU kernel `shaders/knn.wgsl` (register top-K, sources streamed in tiles); CPU reference `knn_cpu`.

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

/// Neighbours per point in the SkipTransformer (`n_knn = 16`, an architectural constant not in the weights).
pub const KNN_K: usize = 16;

pub static KNN: Shader<Params> = Shader::new(ShaderSpec {
    name: "knn",
    source: include_str!("../../shaders/knn.wgsl"),
    consts: &[("WG", 64), ("K", KNN_K as u32)],
    floats: &[],
    params: params_layout!(Params { n, m, _a, _b }),
});

/// Invocations per workgroup (= sources per tile).
const WG: u32 = 64;

/// The squared distance exactly as the kernel evaluates it (see the module doc).
#[inline]
pub fn knn_dist(x: &[f32], y: &[f32]) -> f32 {
    let dot = x[2].mul_add(y[2], x[1].mul_add(y[1], x[0] * y[0]));
    let sq = |v: &[f32]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    (-2.0 * dot + sq(x)) + sq(y)
}

/// CPU reference: `[m, k]` source indices per query, nearest first, ties to the lower index.
pub fn knn_cpu(src: &[f32], qry: &[f32], k: usize) -> Vec<u32> {
    let n = src.len() / 3;
    let m = qry.len() / 3;
    assert!(k <= n, "knn_cpu: {k} neighbours of {n} sources");
    let mut out = Vec::with_capacity(m * k);
    let mut d: Vec<(f32, u32)> = Vec::with_capacity(n);
    for i in 0..m {
        let q = &qry[3 * i..3 * i + 3];
        d.clear();
        d.extend((0..n).map(|j| (knn_dist(q, &src[3 * j..3 * j + 3]), j as u32)));
        let key = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        d.select_nth_unstable_by(k - 1, key);
        d[..k].sort_unstable_by(key);
        out.extend(d[..k].iter().map(|v| v.1));
    }
    out
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    m: u32,
    _a: u32,
    _b: u32,
}

/// GPU kNN: sources `[n, 3]`, queries `[m, 3]` → `[m, KNN_K]` u32 indices, nearest first.
pub fn knn(st: &mut Stage, src: &Tensor, qry: &Tensor) -> Result<Tensor> {
    if src.dim_back(0) != 3 || qry.dim_back(0) != 3 {
        return Err(Error::shape(
            "knn",
            format!(
                "sources {:?} / queries {:?}: expected [n, 3] / [m, 3]",
                src.shape, qry.shape
            ),
        ));
    }
    let n = src.numel() / 3;
    let m = qry.numel() / 3;
    if n < KNN_K {
        return Err(Error::shape(
            "knn",
            format!("{n} sources, need at least {KNN_K}"),
        ));
    }
    let out = st.alloc(&[m, KNN_K], DType::U32)?;
    if m == 0 {
        return Ok(out);
    }
    let k = st.kernel(&KNN, "knn", &[])?;
    let p = Params {
        n: n as u32,
        m: m as u32,
        _a: 0,
        _b: 0,
    };
    st.dispatch_linear(&k, &p, &[src, qry, &out], (m as u32).div_ceil(WG))?;
    Ok(out)
}
