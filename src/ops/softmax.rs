//! Numerically stable softmax over the last dim, with its CPU reference. Kernels as for LayerNorm
//! (`layernorm::RowKernel`): the workgroup tree (`shaders/softmax.wgsl`) anywhere, one subgroup per row with vec4
//! loads (`shaders/softmax_blocked.wgsl`) on software adapters with subgroups for widths that are multiples of 4.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::ops::layernorm::{aligned16, row_workgroup, RowKernel};
use crate::params_layout;
use crate::{Error, Result};

pub static SOFTMAX: Shader<Params> = Shader::new(ShaderSpec {
    name: "softmax",
    source: include_str!("../../shaders/softmax.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(Params { rows, dim, _p }),
});

pub static SOFTMAX_BLOCKED: Shader<Params> = Shader::new(ShaderSpec {
    name: "softmax_blocked",
    source: include_str!("../../shaders/softmax_blocked.wgsl"),
    consts: &[("WG", 8)],
    floats: &[],
    params: params_layout!(Params { rows, dim, _p }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    rows: u32,
    dim: u32,
    _p: [u32; 2],
}

/// Softmax of x over its last dim into a new pooled tensor.
pub fn softmax(st: &mut Stage, x: &Tensor) -> Result<Tensor> {
    let kernel = RowKernel::auto(st.ctx(), vec4_ok(x), row_workgroup(st.ctx()));
    softmax_with(st, x, kernel)
}

fn vec4_ok(x: &Tensor) -> bool {
    x.dim_back(0).is_multiple_of(4) && aligned16(&[x])
}

/// As `softmax` with the tree kernel of an explicit workgroup size (a power of two).
pub fn softmax_wg(st: &mut Stage, x: &Tensor, wg: u32) -> Result<Tensor> {
    softmax_with(st, x, RowKernel::Tree { wg })
}

/// As `softmax` with an explicit kernel (refused where it cannot run).
pub fn softmax_with(st: &mut Stage, x: &Tensor, kernel: RowKernel) -> Result<Tensor> {
    kernel.check(st.ctx(), "softmax", vec4_ok(x))?;
    let dim = x.dim_back(0);
    if x.shape.is_empty() || dim == 0 {
        return Err(Error::shape(
            "softmax",
            format!("input {:?} has no last dim", x.shape),
        ));
    }
    let rows = x.numel() / dim;
    let y = st.alloc_f32(&x.shape)?;
    let (spec, wg) = kernel.spec(&SOFTMAX, &SOFTMAX_BLOCKED);
    let k = st.kernel(spec, "softmax", &[("WG", wg)])?;
    st.dispatch_linear(
        &k,
        &Params {
            rows: rows as u32,
            dim: dim as u32,
            _p: [0; 2],
        },
        &[x, &y],
        rows as u32,
    )?;
    Ok(y)
}

/// CPU reference (f64 sums).
pub fn softmax_cpu(x: &[f32], dim: usize) -> Vec<f32> {
    let mut y = vec![0f32; x.len()];
    for (xr, yr) in x.chunks(dim).zip(y.chunks_mut(dim)) {
        let mx = xr.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        let s: f64 = xr.iter().map(|&v| (v as f64 - mx).exp()).sum();
        for (o, &v) in yr.iter_mut().zip(xr) {
            *o = ((v as f64 - mx).exp() / s) as f32;
        }
    }
    y
}
