//! Elementwise kernels (`shaders/elementwise.wgsl`): activations, residual add with optional row broadcast, and
//! GEGLU (diffusers' `GEGLU`: the projection's output is split [value | gate], out = value · GELU(gate)).
//! Two kernels, picked by `EwKernel::auto`: the vec4 form (`shaders/elementwise_blocked.wgsl`, V vec4 per
//! invocation) wherever the sizes are multiples of 4, and the scalar form (`shaders/elementwise.wgsl`) otherwise.

use crate::gpu::{Context, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::matmul::Act;
use crate::params_layout;
use crate::{Error, Result};

pub static ELEMENTWISE: Shader<Params> = Shader::new(ShaderSpec {
    name: "elementwise",
    source: include_str!("../../shaders/elementwise.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(Params { n, act, bmod, h }),
});

pub static ELEMENTWISE_BLOCKED: Shader<Params> = Shader::new(ShaderSpec {
    name: "elementwise_blocked",
    source: include_str!("../../shaders/elementwise_blocked.wgsl"),
    consts: &[("WG", 64), ("V", 4)],
    floats: &[],
    params: params_layout!(Params { n, act, bmod, h }),
});

const WG: u32 = 256;

/// Which elementwise kernel runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EwKernel {
    /// One f32 per invocation.
    Scalar,
    /// `per_invocation` vec4 per invocation (sizes must be multiples of 4).
    Vec4 { per_invocation: u32 },
}

impl EwKernel {
    /// The vec4 form where the sizes allow it (`vec4_ok`): 4 vec4 per invocation on software adapters, where every
    /// invocation is a SIMD lane whose loads are gathers (llvmpipe, loaded machine, process CPU time for add 16M:
    /// scalar 410 ms, vec4×1 180, vec4×4 180, vec4×8 188); one on GPUs (plain 128-bit accesses, a quarter of the
    /// threads). Not measured on a GPU.
    pub fn auto(ctx: &Context, vec4_ok: bool) -> EwKernel {
        match (vec4_ok, ctx.software_forms()) {
            (false, _) => EwKernel::Scalar,
            (true, true) => EwKernel::Vec4 { per_invocation: 4 },
            (true, false) => EwKernel::Vec4 { per_invocation: 1 },
        }
    }

    pub fn describe(&self) -> String {
        match self {
            EwKernel::Scalar => "scalar".into(),
            EwKernel::Vec4 { per_invocation } => format!("vec4x{per_invocation}"),
        }
    }
}

/// Vec4 kernels need whole vec4 everywhere: element counts and the tensors' byte offsets.
fn vec4_fits(counts: &[usize], tensors: &[&Tensor]) -> bool {
    counts.iter().all(|c| c.is_multiple_of(4)) && tensors.iter().all(|t| t.offset % 16 == 0)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    act: u32,
    bmod: u32,
    h: u32,
}

/// Dispatch `entry` with `p` in elements; the vec4 kernel gets the counts in vec4 (`fits` says they divide).
#[allow(clippy::too_many_arguments)]
fn launch(
    st: &mut Stage,
    op: &str,
    entry: &str,
    mut p: Params,
    a: &Tensor,
    b: &Tensor,
    y: &Tensor,
    kernel: EwKernel,
    fits: bool,
) -> Result<()> {
    match kernel {
        EwKernel::Scalar => {
            let k = st.kernel(&ELEMENTWISE, entry, &[("WG", WG)])?;
            st.dispatch_linear(&k, &p, &[a, b, y], p.n.div_ceil(WG))
        }
        EwKernel::Vec4 { per_invocation: v } => {
            if !fits || v == 0 {
                return Err(Error::shape(
                    op,
                    format!(
                        "{} kernel needs sizes and offsets in whole vec4 (input {:?})",
                        kernel.describe(),
                        a.shape
                    ),
                ));
            }
            p.n /= 4;
            p.bmod /= 4;
            p.h /= 4;
            let wg = ELEMENTWISE_BLOCKED.consts[0].1;
            let k = st.kernel(&ELEMENTWISE_BLOCKED, entry, &[("WG", wg), ("V", v)])?;
            st.dispatch_linear(&k, &p, &[a, b, y], p.n.div_ceil(wg * v))
        }
    }
}

/// y = act(x).
pub fn activation(st: &mut Stage, x: &Tensor, act: Act) -> Result<Tensor> {
    let kernel = EwKernel::auto(st.ctx(), vec4_fits(&[x.numel()], &[x]));
    activation_with(st, x, act, kernel)
}

/// As `activation` with an explicit kernel (the vec4 one refuses sizes it cannot run).
pub fn activation_with(st: &mut Stage, x: &Tensor, act: Act, kernel: EwKernel) -> Result<Tensor> {
    let y = st.alloc_f32(&x.shape)?;
    let p = Params {
        n: x.numel() as u32,
        act: act as u32,
        bmod: 1,
        h: 1,
    };
    let fits = vec4_fits(&[x.numel()], &[x, &y]);
    launch(st, "activation", "unary", p, x, x, &y, kernel, fits)?;
    Ok(y)
}

pub fn gelu(st: &mut Stage, x: &Tensor) -> Result<Tensor> {
    activation(st, x, Act::Gelu)
}

/// y = a + b, where b has a's shape or is one row broadcast over a's rows (b.numel() divides a's last dims).
pub fn add(st: &mut Stage, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    add_act(st, a, b, Act::None)
}

/// y = act(a + b) (b same shape, or broadcast as in `add`).
pub fn add_act(st: &mut Stage, a: &Tensor, b: &Tensor, act: Act) -> Result<Tensor> {
    let kernel = EwKernel::auto(st.ctx(), vec4_fits(&[a.numel(), b.numel()], &[a, b]));
    add_act_with(st, a, b, act, kernel)
}

/// As `add_act` with an explicit kernel.
pub fn add_act_with(
    st: &mut Stage,
    a: &Tensor,
    b: &Tensor,
    act: Act,
    kernel: EwKernel,
) -> Result<Tensor> {
    let n = a.numel();
    if b.numel() == 0 || !n.is_multiple_of(b.numel()) {
        return Err(Error::shape(
            "add",
            format!("cannot broadcast {:?} onto {:?}", b.shape, a.shape),
        ));
    }
    let y = st.alloc_f32(&a.shape)?;
    let p = Params {
        n: n as u32,
        act: act as u32,
        bmod: b.numel() as u32,
        h: 1,
    };
    let fits = vec4_fits(&[n, b.numel()], &[a, b, &y]);
    launch(st, "add", "add", p, a, b, &y, kernel, fits)?;
    Ok(y)
}

/// GEGLU: x [..., 2h] → [..., h] = x[..., :h] · GELU(x[..., h:]).
pub fn geglu(st: &mut Stage, x: &Tensor) -> Result<Tensor> {
    let h = x.dim_back(0) / 2;
    let kernel = EwKernel::auto(st.ctx(), vec4_fits(&[h], &[x]));
    geglu_with(st, x, kernel)
}

/// As `geglu` with an explicit kernel.
pub fn geglu_with(st: &mut Stage, x: &Tensor, kernel: EwKernel) -> Result<Tensor> {
    let w = x.dim_back(0);
    if !w.is_multiple_of(2) || w == 0 {
        return Err(Error::shape(
            "geglu",
            format!("last dim of {:?} must be even", x.shape),
        ));
    }
    let h = w / 2;
    let mut shape = x.shape;
    *shape.last_mut().expect("non-empty shape") = h;
    let y = st.alloc_f32(&shape)?;
    let p = Params {
        n: (x.numel() / 2) as u32,
        act: 1,
        bmod: 1,
        h: h as u32,
    };
    let fits = vec4_fits(&[h], &[x, &y]);
    launch(st, "geglu", "geglu", p, x, x, &y, kernel, fits)?;
    Ok(y)
}

/// CPU reference of `add_act`.
pub fn add_act_cpu(a: &[f32], b: &[f32], act: Act) -> Vec<f32> {
    a.iter()
        .enumerate()
        .map(|(i, v)| act.apply(v + b[i % b.len()]))
        .collect()
}

/// CPU reference of `geglu`.
pub fn geglu_cpu(x: &[f32], h: usize) -> Vec<f32> {
    let rows = x.len() / (2 * h);
    let mut y = vec![0f32; rows * h];
    for r in 0..rows {
        for c in 0..h {
            y[r * h + c] = x[r * 2 * h + c] * Act::Gelu.apply(x[r * 2 * h + h + c]);
        }
    }
    y
}
