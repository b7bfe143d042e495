//! Set-abstraction branch: grouping with relative offsets, the shared MLP (Linear → ReLU, BN folded) per edge, and a
//! channel-wise max over the centre's edges (capped ball set ∪ the self-loop source, see `ball_query`), followed by
//! the last BatchNorm as a per-channel affine chosen so that it is exact in front of the max: channels with a
//! negative BN scale take the affine of the **minimum** (max(s·h + t) = s·min(h) + t for s < 0).
//!
//! Message of edge j → i: [x_j (C_in source features), p_j − c_i (3)]. The first Linear is factorised for levels
//! with features: u_j = W_x·x_j + W_p·p_j once per source (`source_linear_cpu`), so an edge needs u_j − W_p·c_i + b.

/// A Linear layer with its weight stored transposed, `wt[k * out + o]` = W[o, k] (coalesced over output channels).
#[derive(Clone, Debug)]
pub struct Dense {
    pub inp: usize,
    pub out: usize,
    pub wt: Vec<f32>,
    pub b: Vec<f32>,
}

impl Dense {
    /// Build from PyTorch's [out, in] layout (f64 on the load path, rounded once to f32 here).
    pub fn from_out_in(w: &[f64], b: &[f64], out: usize, inp: usize) -> Dense {
        let mut wt = vec![0f32; out * inp];
        for o in 0..out {
            for k in 0..inp {
                wt[k * out + o] = w[o * inp + k] as f32;
            }
        }
        Dense {
            inp,
            out,
            wt,
            b: b.iter().map(|&v| v as f32).collect(),
        }
    }

    /// y = b + Σ_k W\[:, k\]·x\[k\], summed in k order (the GPU kernels use the same order).
    #[inline]
    pub fn apply(&self, x: &[f32], y: &mut [f32]) {
        y.copy_from_slice(&self.b);
        self.accumulate(x, y);
    }

    /// y += Σ_k W\[:, k\]·x\[k\] (no bias).
    #[inline]
    pub fn accumulate(&self, x: &[f32], y: &mut [f32]) {
        for (k, &xk) in x.iter().enumerate() {
            if xk == 0.0 {
                continue; // post-ReLU sparsity; adding 0·w changes nothing for finite weights
            }
            let w = &self.wt[k * self.out..(k + 1) * self.out];
            for (yo, &wo) in y.iter_mut().zip(w) {
                *yo += wo * xk;
            }
        }
    }
}

/// One SA branch after BN folding.
#[derive(Clone, Debug)]
pub struct SaBranch {
    pub radius: f32,
    /// Feature channels of the sources (0 at level 0).
    pub c_in: usize,
    /// First Linear, inputs [features (c_in), relative xyz (3)].
    pub first: Dense,
    /// Later Linears with the preceding BN folded in (W·diag(s), b + W·t).
    pub rest: Vec<Dense>,
    /// Last BN as an affine, applied after the max/min.
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl SaBranch {
    pub fn out(&self) -> usize {
        self.scale.len()
    }
}

/// u_j = W_x·x_j + W_p·p_j (no bias) for every source — the per-source half of the factorised first Linear.
pub fn source_linear_cpu(br: &SaBranch, src_pos: &[f32], src_feat: &[f32]) -> Vec<f32> {
    let n = src_pos.len() / 3;
    let o = br.first.out;
    let mut u = vec![0f32; n * o];
    let mut x = vec![0f32; br.c_in + 3];
    for j in 0..n {
        x[..br.c_in].copy_from_slice(&src_feat[j * br.c_in..(j + 1) * br.c_in]);
        x[br.c_in..].copy_from_slice(&src_pos[3 * j..3 * j + 3]);
        br.first.accumulate(&x, &mut u[j * o..(j + 1) * o]);
    }
    u
}

/// W_p·c_i (no bias) for every centre.
pub fn centre_linear_cpu(br: &SaBranch, centres: &[f32]) -> Vec<f32> {
    let m = centres.len() / 3;
    let o = br.first.out;
    let mut v = vec![0f32; m * o];
    for i in 0..m {
        let y = &mut v[i * o..(i + 1) * o];
        for d in 0..3 {
            let xk = centres[3 * i + d];
            let w = &br.first.wt[(br.c_in + d) * o..(br.c_in + d + 1) * o];
            for (yo, &wo) in y.iter_mut().zip(w) {
                *yo += wo * xk;
            }
        }
    }
    v
}

/// CPU reference for one branch. `idx`/`cnt` come from `ball_query` (cap per row); the self-loop is added here.
/// Returns m × out features.
#[allow(clippy::too_many_arguments)]
pub fn sa_branch_cpu(
    br: &SaBranch,
    src_pos: &[f32],
    src_feat: &[f32],
    centres: &[f32],
    idx: &[u32],
    cnt: &[u32],
    cap: usize,
) -> Vec<f32> {
    let m = centres.len() / 3;
    let out = br.out();
    let (u, v) = if br.c_in > 0 {
        (
            source_linear_cpu(br, src_pos, src_feat),
            centre_linear_cpu(br, centres),
        )
    } else {
        (Vec::new(), Vec::new())
    };
    let widest = br
        .rest
        .iter()
        .map(|d| d.out)
        .chain([br.first.out])
        .max()
        .unwrap_or(0);
    let mut a = vec![0f32; widest];
    let mut bbuf = vec![0f32; widest];
    let mut edges = Vec::with_capacity(cap + 1);
    let mut res = vec![0f32; m * out];
    let o0 = br.first.out;
    for i in 0..m {
        crate::ops::ball_query::edges_with_self_loop(idx, cnt, cap, i, &mut edges);
        let mut mx = vec![f32::NEG_INFINITY; out];
        let mut mn = vec![f32::INFINITY; out];
        let c = &centres[3 * i..3 * i + 3];
        for &j in &edges {
            let j = j as usize;
            let h = &mut a[..o0];
            if br.c_in > 0 {
                for o in 0..o0 {
                    h[o] = (u[j * o0 + o] - v[i * o0 + o]) + br.first.b[o];
                }
            } else {
                let rel = [
                    src_pos[3 * j] - c[0],
                    src_pos[3 * j + 1] - c[1],
                    src_pos[3 * j + 2] - c[2],
                ];
                br.first.apply(&rel, h);
            }
            h.iter_mut().for_each(|x| *x = x.max(0.0));
            let mut cur_w = o0;
            let (mut x, mut y) = (&mut a, &mut bbuf);
            for d in &br.rest {
                d.apply(&x[..cur_w], &mut y[..d.out]);
                y[..d.out].iter_mut().for_each(|v| *v = v.max(0.0));
                cur_w = d.out;
                std::mem::swap(&mut x, &mut y);
            }
            for o in 0..out {
                mx[o] = mx[o].max(x[o]);
                mn[o] = mn[o].min(x[o]);
            }
        }
        for o in 0..out {
            let s = br.scale[o];
            let h = if s < 0.0 { mn[o] } else { mx[o] };
            res[i * out + o] = s * h + br.shift[o];
        }
    }
    res
}

use crate::gpu::{Context, DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::grasp_heads::{out_in_padded, pad4};
use crate::params_layout;
use crate::{Error, Result};

/// Threads per workgroup; each thread owns up to two final-layer channels, so branches may be ≤ 2·WG wide.
const WG: u32 = 128;
/// Edges per chunk held in workgroup memory.
const EC: u32 = 8;
/// Widest hidden layer the workgroup buffers hold.
pub const HMAX: usize = 128;
/// Largest neighbour cap + 1 (self-loop) the edge list holds.
const ECAP: u32 = 72;

pub static SA_MLP: Shader<SaParams> = Shader::new(ShaderSpec {
    name: "sa_mlp",
    source: include_str!("../../shaders/sa_mlp.wgsl"),
    consts: &[
        ("WG", WG),
        ("EC", EC),
        ("HMAX", HMAX as u32),
        ("ECAP", ECAP),
    ],
    floats: &[],
    params: params_layout!(SaParams {
        m,
        cap,
        level0,
        branch,
        o0,
        o1,
        o2,
        ystride,
        w0,
        b0,
        w1,
        b1,
        w2,
        b2,
        sc,
        sh,
        col,
        _a,
        _b,
        _c
    }),
});

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SaParams {
    m: u32,
    cap: u32,
    level0: u32,
    branch: u32,
    o0: u32,
    o1: u32,
    o2: u32,
    ystride: u32,
    w0: u32,
    b0: u32,
    w1: u32,
    b1: u32,
    w2: u32,
    b2: u32,
    sc: u32,
    sh: u32,
    col: u32,
    _a: u32,
    _b: u32,
    _c: u32,
}

/// One branch's folded weights packed in one GPU buffer: [W0ᵀ, b0, W1ᵀ, b1, W2ᵀ, b2, scale, shift].
pub struct SaBranchGpu {
    pub wts: Tensor,
    pub c_in: usize,
    pub o: [usize; 3],
    /// offsets of W0ᵀ, b0, W1ᵀ, b1, W2ᵀ, b2, scale, shift
    pub off: [usize; 8],
}

impl SaBranchGpu {
    pub fn upload(ctx: &Context, br: &SaBranch) -> Result<SaBranchGpu> {
        if br.rest.len() != 2 {
            return Err(Error::shape(
                "sa_mlp",
                format!(
                    "branch has {} layers, the kernel takes 3",
                    br.rest.len() + 1
                ),
            ));
        }
        let o = [br.first.out, br.rest[0].out, br.rest[1].out];
        if o[0] > HMAX || o[1] > HMAX || o[2] > 2 * WG as usize {
            return Err(Error::shape(
                "sa_mlp",
                format!(
                    "layer widths {o:?} exceed the kernel's {HMAX}/{HMAX}/{}",
                    2 * WG
                ),
            ));
        }
        let mut blob = Vec::new();
        let mut off = [0usize; 8];
        let parts: [&[f32]; 8] = [
            &br.first.wt,
            &br.first.b,
            &br.rest[0].wt,
            &br.rest[0].b,
            &br.rest[1].wt,
            &br.rest[1].b,
            &br.scale,
            &br.shift,
        ];
        for (i, p) in parts.iter().enumerate() {
            off[i] = blob.len();
            blob.extend_from_slice(p);
        }
        let wts = ctx.upload(&blob, &[blob.len()], DType::F32)?;
        Ok(SaBranchGpu {
            wts,
            c_in: br.c_in,
            o,
            off,
        })
    }
}

/// GPU branch: writes m × o2 features into `y` (m × ystride) at column `col`. `nbr`/`cnt` come from `ball_query3`
/// (`branch` selects the radius); `uv` = (u, v) from the factorised first Linear for levels with features.
#[allow(clippy::too_many_arguments)]
pub fn sa_branch(
    st: &mut Stage,
    br: &SaBranchGpu,
    branch: usize,
    src: &Tensor,
    centres: &Tensor,
    nbr: &Tensor,
    cnt: &Tensor,
    uv: Option<(&Tensor, &Tensor)>,
    y: &Tensor,
    col: usize,
) -> Result<()> {
    let m = centres.numel() / 3;
    let cap = nbr.numel() / (3 * m);
    if cap + 1 > ECAP as usize {
        return Err(Error::shape(
            "sa_mlp",
            format!("cap {cap} over the kernel's {}", ECAP - 1),
        ));
    }
    let ystride = y.numel() / m;
    if col + br.o[2] > ystride || (uv.is_none() != (br.c_in == 0)) {
        return Err(Error::shape(
            "sa_mlp",
            format!(
                "output {:?} col {col} / u,v given for c_in {}",
                y.shape, br.c_in
            ),
        ));
    }
    let k = st.kernel(&SA_MLP, "sa_mlp", &[])?;
    let u32s = |v: usize| v as u32;
    let p = SaParams {
        m: u32s(m),
        cap: u32s(cap),
        level0: (br.c_in == 0) as u32,
        branch: u32s(branch),
        o0: u32s(br.o[0]),
        o1: u32s(br.o[1]),
        o2: u32s(br.o[2]),
        ystride: u32s(ystride),
        w0: u32s(br.off[0]),
        b0: u32s(br.off[1]),
        w1: u32s(br.off[2]),
        b1: u32s(br.off[3]),
        w2: u32s(br.off[4]),
        b2: u32s(br.off[5]),
        sc: u32s(br.off[6]),
        sh: u32s(br.off[7]),
        col: u32s(col),
        ..Default::default()
    };
    let (u, v) = uv.unwrap_or((src, src));
    st.dispatch_linear(
        &k,
        &p,
        &[src, centres, nbr, cnt, u, v, &br.wts, y],
        m as u32,
    )
}

// ---- GEMM path: grouping kernels (shaders/sa_mlp_gemm.wgsl) + the engine's tiled matmul for the per-edge layers ----

pub static SA_MLP_GEMM: Shader<GroupParams> = Shader::new(ShaderSpec {
    name: "sa_mlp_gemm",
    source: include_str!("../../shaders/sa_mlp_gemm.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(GroupParams {
        m,
        ne,
        branch,
        c,
        b0,
        sc,
        sh,
        col,
        ystride,
        w0,
        _b,
        _c
    }),
});

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GroupParams {
    m: u32,
    ne: u32,
    branch: u32,
    c: u32,
    b0: u32,
    sc: u32,
    sh: u32,
    col: u32,
    ystride: u32,
    w0: u32,
    _b: u32,
    _c: u32,
}

/// [out, in]-layout copies of a branch's layers for the matmul (`ops::matmul` takes PyTorch's layout).
pub struct SaBranchMatmul {
    pub w: [Tensor; 3],
    pub b: [Tensor; 3],
    /// W_p = the first layer's xyz columns [o0, 3], for v = W_p·c_i (levels with features).
    pub wp: Option<Tensor>,
}

impl SaBranchMatmul {
    pub fn upload(ctx: &Context, br: &SaBranch) -> Result<SaBranchMatmul> {
        let ls = [&br.first, &br.rest[0], &br.rest[1]];
        let up = |d: &Dense| -> Result<(Tensor, Tensor)> {
            Ok((
                ctx.upload(&out_in_padded(d, d.inp), &[d.out, d.inp], DType::F32)?,
                ctx.upload(&d.b, &[d.out], DType::F32)?,
            ))
        };
        // The first layer's matmul (levels with features) takes [x_j, p_j] zero-padded to a multiple of 4.
        let inp0 = pad4(ls[0].inp);
        let w0 = ctx.upload(&out_in_padded(ls[0], inp0), &[ls[0].out, inp0], DType::F32)?;
        let b0 = ctx.upload(&ls[0].b, &[ls[0].out], DType::F32)?;
        let (w1, b1) = up(ls[1])?;
        let (w2, b2) = up(ls[2])?;
        let wp = if br.c_in > 0 {
            let full = out_in_padded(&br.first, br.first.inp);
            let k = br.c_in + 3;
            let v: Vec<f32> = (0..br.first.out)
                .flat_map(|o| full[o * k + br.c_in..o * k + k].to_vec())
                .collect();
            Some(ctx.upload(&v, &[br.first.out, 3], DType::F32)?)
        } else {
            None
        };
        Ok(SaBranchMatmul {
            w: [w0, w1, w2],
            b: [b0, b1, b2],
            wp,
        })
    }
}

/// GEMM-path branch: rows for all m·(cap+1) edges, three matmuls (Linear → ReLU, BN folded), then max/min + affine
/// into `y` at column `col`. Same results as `sa_branch` up to the matmul's summation order.
#[allow(clippy::too_many_arguments)]
pub fn sa_branch_gemm(
    st: &mut Stage,
    br: &SaBranchGpu,
    mm: &SaBranchMatmul,
    branch: usize,
    src: &Tensor,
    centres: &Tensor,
    edges: &Tensor,
    uv: Option<(&Tensor, &Tensor)>,
    y: &Tensor,
    col: usize,
) -> Result<()> {
    use crate::ops::matmul::{matmul, Act};
    let m = centres.numel() / 3;
    let ne = edges.numel() / (3 * m);
    let rows = m * ne;
    let ystride = y.numel() / m;
    // The grouping kernels move vec4 channel groups.
    if br.o.iter().any(|o| o % 4 != 0) || !col.is_multiple_of(4) || !ystride.is_multiple_of(4) {
        return Err(Error::shape(
            "sa_mlp_gemm",
            format!(
                "layer widths {:?}, output column {col} and row stride {ystride} must be multiples of 4",
                br.o
            ),
        ));
    }
    if col + br.o[2] > ystride || (uv.is_none() != (br.c_in == 0)) {
        return Err(Error::shape(
            "sa_mlp_gemm",
            format!(
                "output {:?} col {col} / u,v given for c_in {}",
                y.shape, br.c_in
            ),
        ));
    }
    let base = GroupParams {
        m: m as u32,
        ne: ne as u32,
        branch: branch as u32,
        ystride: ystride as u32,
        ..Default::default()
    };
    let h0 = match uv {
        None => {
            let k = st.kernel(&SA_MLP_GEMM, "edge_l0", &[])?;
            let h = st.alloc(&[rows, br.o[0]], DType::F32)?;
            let p = GroupParams {
                c: br.o[0] as u32,
                b0: br.off[1] as u32,
                w0: br.off[0] as u32,
                ..base
            };
            let tensors = [src, centres, edges, src, src, &br.wts, src, &h];
            let groups = ((rows * br.o[0] / 4) as u32).div_ceil(256);
            st.dispatch_linear(&k, &p, &tensors, groups)?;
            h
        }
        Some((u, v)) => {
            let k = st.kernel(&SA_MLP_GEMM, "edge_uv", &[])?;
            let h = st.alloc(&[rows, br.o[0]], DType::F32)?;
            let p = GroupParams {
                c: br.o[0] as u32,
                b0: br.off[1] as u32,
                ..base
            };
            st.dispatch_linear(
                &k,
                &p,
                &[src, centres, edges, u, v, &br.wts, src, &h],
                ((rows * br.o[0] / 4) as u32).div_ceil(256),
            )?;
            h
        }
    };
    let h1 = matmul(st, &h0, &mm.w[1], Some(&mm.b[1]), Act::Relu)?;
    drop(h0);
    let h2 = matmul(st, &h1, &mm.w[2], Some(&mm.b[2]), Act::Relu)?;
    drop(h1);
    let k = st.kernel(&SA_MLP_GEMM, "edge_max", &[])?;
    let p = GroupParams {
        c: br.o[2] as u32,
        sc: br.off[6] as u32,
        sh: br.off[7] as u32,
        col: col as u32,
        ..base
    };
    st.dispatch_linear(
        &k,
        &p,
        &[src, centres, edges, src, src, &br.wts, &h2, y],
        ((m * br.o[2] / 4) as u32).div_ceil(256),
    )
}
