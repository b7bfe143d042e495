//! Training-mode BatchNorm (`shaders/batchnorm.wgsl`) over a row-major `[rows, C]` tensor: per channel the batch
//! mean and the biased variance over all rows, y = act((x − μ)·γ/√(σ² + eps) + β). This is what PyTorch's
//! BatchNorm2d computes on [B, C, N, k] in training mode with rows = B·N·k (TGS never calls `.eval()`, spec §5.5);
//! the running statistics are neither read nor updated. eps comes from the caller. The reduction is a fixed-order
//! two-level sum (blocks of `BN_BLOCK` rows, then the blocks in order), two-pass, so results are deterministic.
//! CPU reference (`batchnorm_train_cpu`, f64 statistics) beside the host op.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::ops::matmul::Act;
use crate::params_layout;
use crate::{Error, Result};

pub static BATCHNORM: Shader<Params> = Shader::new(ShaderSpec {
    name: "batchnorm",
    source: include_str!("../../shaders/batchnorm.wgsl"),
    consts: &[("WG", WG), ("VEC4", 0)],
    floats: &[],
    params: params_layout!(Params {
        rows,
        c,
        block,
        nblocks,
        eps,
        act,
        phase,
        _p
    }),
});

const WG: u32 = 256;
/// Rows per partial sum: 65 536 rows × 256 channels (the full-size attention MLP) give 1024 blocks, i.e. 262 144
/// invocations for the partial pass and 1024 serial adds per channel in the reduce pass.
pub const BN_BLOCK: usize = 64;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    rows: u32,
    c: u32,
    block: u32,
    nblocks: u32,
    eps: f32,
    act: u32,
    phase: u32,
    _p: u32,
}

/// Which form of the partial and apply passes runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BnKernel {
    Scalar,
    /// Four channels per invocation (C a multiple of 4, x, γ, β 16-byte aligned); same bits as `Scalar`.
    Vec4,
}

impl BnKernel {
    /// Vec4 wherever it fits: a quarter of the loads (lavapipe, 65 536 × 256 apply: 0.7 s scalar, measured on a
    /// loaded 2-core machine) and 128-bit accesses on GPUs.
    pub fn auto(c: usize, x: &Tensor) -> BnKernel {
        if c.is_multiple_of(4) && x.offset.is_multiple_of(16) {
            // γ and β are whole uploaded tensors (offset 0); checked again in `batchnorm_train_with`.
            BnKernel::Vec4
        } else {
            BnKernel::Scalar
        }
    }
}

/// y = act(BN_train(x)) for `x` of shape `[..., C]` (all leading dims are rows); `gamma`, `beta` of `[C]`.
pub fn batchnorm_train(
    st: &mut Stage,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
    act: Act,
) -> Result<Tensor> {
    let kernel = BnKernel::auto(x.dim_back(0), x);
    batchnorm_train_with(st, x, gamma, beta, eps, act, kernel)
}

/// As `batchnorm_train` with an explicit kernel form (`Vec4` refuses a C that is not a multiple of 4).
pub fn batchnorm_train_with(
    st: &mut Stage,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
    act: Act,
    kernel: BnKernel,
) -> Result<Tensor> {
    let c = x.dim_back(0);
    if x.shape.is_empty() || c == 0 || gamma.numel() != c || beta.numel() != c {
        return Err(Error::shape(
            "batchnorm",
            format!(
                "x {:?} with γ {:?}, β {:?}: expected [rows, C] and [C] each",
                x.shape, gamma.shape, beta.shape
            ),
        ));
    }
    let rows = x.numel() / c;
    if rows == 0 {
        return Err(Error::shape("batchnorm", "no rows to take statistics over"));
    }
    let nblocks = rows.div_ceil(BN_BLOCK);
    let part = st.alloc_f32(&[nblocks, c])?;
    let stats = st.alloc_f32(&[3, c])?;
    let y = st.alloc_f32(&x.shape)?;
    let base = Params {
        rows: rows as u32,
        c: c as u32,
        block: BN_BLOCK as u32,
        nblocks: nblocks as u32,
        eps,
        act: act as u32,
        phase: 0,
        _p: 0,
    };
    let v = match kernel {
        BnKernel::Scalar => 1,
        BnKernel::Vec4 => {
            if !c.is_multiple_of(4)
                || [x, gamma, beta]
                    .iter()
                    .any(|t| !t.offset.is_multiple_of(16))
            {
                return Err(Error::shape(
                    "batchnorm",
                    format!(
                        "the vec4 form needs C a multiple of 4 and an aligned view (x {:?})",
                        x.shape
                    ),
                ));
            }
            4
        }
    };
    let consts = [("VEC4", (v == 4) as u32)];
    let kp = st.kernel(&BATCHNORM, "partial", &consts)?;
    let kr = st.kernel(&BATCHNORM, "reduce", &consts)?;
    let ka = st.kernel(&BATCHNORM, "apply", &consts)?;
    let t = [x, gamma, beta, &part, &stats, &y];
    for phase in 0..2 {
        let p = Params { phase, ..base };
        st.dispatch_linear(&kp, &p, &t, ((nblocks * c / v) as u32).div_ceil(WG))?;
        st.dispatch_linear(&kr, &p, &t, ((c / v) as u32).div_ceil(WG))?;
    }
    st.dispatch_linear(&ka, &base, &t, ((rows * c / v) as u32).div_ceil(WG))?;
    Ok(y)
}

/// CPU reference: statistics in f64 (two-pass), the normalisation in f64, rounded once.
pub fn batchnorm_train_cpu(
    x: &[f32],
    c: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    act: Act,
) -> Vec<f32> {
    let rows = x.len() / c;
    let mut mean = vec![0f64; c];
    for r in 0..rows {
        for (m, v) in mean.iter_mut().zip(&x[r * c..(r + 1) * c]) {
            *m += *v as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= rows as f64);
    let mut var = vec![0f64; c];
    for r in 0..rows {
        for ch in 0..c {
            let d = x[r * c + ch] as f64 - mean[ch];
            var[ch] += d * d;
        }
    }
    let a: Vec<f64> = (0..c)
        .map(|ch| gamma[ch] as f64 / (var[ch] / rows as f64 + eps as f64).sqrt())
        .collect();
    x.iter()
        .enumerate()
        .map(|(i, &v)| {
            let ch = i % c;
            act.apply(((v as f64 - mean[ch]) * a[ch] + beta[ch] as f64) as f32)
        })
        .collect()
}
