//! Elementwise kernels (`shaders/elementwise.wgsl`): activations, residual add with optional row broadcast, and
//! GEGLU (diffusers' `GEGLU`: the projection's output is split [value | gate], out = value · GELU(gate)).

use crate::gpu::{ShaderSpec, Stage, Tensor};
use crate::ops::matmul::Act;
use crate::{Error, Result};

pub static ELEMENTWISE: ShaderSpec = ShaderSpec {
    name: "elementwise",
    source: include_str!("../../shaders/elementwise.wgsl"),
    consts: &[("WG", 256)],
};

const WG: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    act: u32,
    bmod: u32,
    h: u32,
}

fn launch(
    st: &mut Stage,
    entry: &str,
    p: Params,
    a: &Tensor,
    b: &Tensor,
    y: &Tensor,
) -> Result<()> {
    let k = st.ctx().kernel(&ELEMENTWISE, entry, &[("WG", WG)])?;
    st.dispatch_linear(&k, &p, &[a, b, y], p.n.div_ceil(WG))
}

/// y = act(x).
pub fn activation(st: &mut Stage, x: &Tensor, act: Act) -> Result<Tensor> {
    let y = st.alloc_f32(&x.shape)?;
    let p = Params {
        n: x.numel() as u32,
        act: act as u32,
        bmod: 1,
        h: 1,
    };
    launch(st, "unary", p, x, x, &y)?;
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
    launch(st, "add", p, a, b, &y)?;
    Ok(y)
}

/// GEGLU: x [..., 2h] → [..., h] = x[..., :h] · GELU(x[..., h:]).
pub fn geglu(st: &mut Stage, x: &Tensor) -> Result<Tensor> {
    let w = x.dim_back(0);
    if !w.is_multiple_of(2) || w == 0 {
        return Err(Error::shape(
            "geglu",
            format!("last dim of {:?} must be even", x.shape),
        ));
    }
    let h = w / 2;
    let mut shape = x.shape.clone();
    *shape.last_mut().expect("non-empty shape") = h;
    let y = st.alloc_f32(&shape)?;
    let p = Params {
        n: (x.numel() / 2) as u32,
        act: 1,
        bmod: 1,
        h: h as u32,
    };
    launch(st, "geglu", p, x, x, &y)?;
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
