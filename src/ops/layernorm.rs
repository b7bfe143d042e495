//! LayerNorm over the last dim (`shaders/layernorm.wgsl`) with eps, optional affine weight/bias and an optional
//! per-sample modulation — TGS's adaptive LayerNorm (spec §3.3): y = (LN(x)·w + b)·(1 + scale) + shift, where the
//! modulation tensor is the `Modulation` module's raw output `[samples, 2·dim]` (scale first, shift second) and each
//! sample covers `rows / samples` consecutive rows. Also GroupNorm over channels-last tokens `[B, N, C]` (PyTorch's
//! GroupNorm on the channel-first transpose: groups of C/G consecutive channels, statistics over N·C/G values).
//! Two kernels per op, picked by `RowKernel::auto`: the workgroup tree reduction (`shaders/layernorm.wgsl`, any
//! adapter, any width) and, on software adapters with subgroups, one subgroup per row reading vec4
//! (`shaders/layernorm_blocked.wgsl`; widths that are multiples of 4). CPU references (f64 statistics) beside the
//! host ops.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static LAYERNORM: Shader<Params> = Shader::new(ShaderSpec {
    name: "layernorm",
    source: include_str!("../../shaders/layernorm.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(Params {
        rows,
        dim,
        eps,
        flags,
        rows_per_sample,
        groups,
        _p
    }),
});

pub static LAYERNORM_BLOCKED: Shader<Params> = Shader::new(ShaderSpec {
    name: "layernorm_blocked",
    source: include_str!("../../shaders/layernorm_blocked.wgsl"),
    consts: &[("WG", 8)],
    floats: &[],
    params: params_layout!(Params {
        rows,
        dim,
        eps,
        flags,
        rows_per_sample,
        groups,
        _p
    }),
});

const WG: u32 = 256;

/// Which row-reduction kernel runs (LayerNorm, GroupNorm, softmax).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKernel {
    /// `wg` invocations per row, reduced through workgroup memory (a power of two).
    Tree { wg: u32 },
    /// One subgroup of exactly `wg` lanes per row, vec4 loads, subgroup reductions.
    Subgroup { wg: u32 },
}

impl RowKernel {
    /// The subgroup width a `Subgroup` kernel can rely on: the adapter's, when it has subgroups of one fixed
    /// power-of-two size (lavapipe: 8).
    pub fn subgroup_width(ctx: &crate::gpu::Context) -> Option<u32> {
        let (lo, hi) = (ctx.info.subgroup_min_size, ctx.info.subgroup_max_size);
        (ctx.has_subgroups() && lo == hi && lo.is_power_of_two() && lo <= 128).then_some(lo)
    }

    /// Subgroup rows on software adapters where the width is a multiple of 4 (`vec4_ok`): there every barrier of
    /// the tree is a coroutine switch per SIMD vector. Elsewhere the tree with `tree_wg` invocations per row.
    pub fn auto(ctx: &crate::gpu::Context, vec4_ok: bool, tree_wg: u32) -> RowKernel {
        match Self::subgroup_width(ctx) {
            Some(wg) if ctx.software_forms() && vec4_ok => RowKernel::Subgroup { wg },
            _ => RowKernel::Tree { wg: tree_wg },
        }
    }

    pub fn describe(&self) -> String {
        match self {
            RowKernel::Tree { wg } => format!("tree/{wg}"),
            RowKernel::Subgroup { wg } => format!("subgroup/{wg}"),
        }
    }

    /// Refuse what this kernel cannot run: a tree size that is not a power of two, a subgroup width the adapter
    /// does not guarantee, or (subgroup) a width `vec4_ok` says is not whole vec4.
    pub fn check(&self, ctx: &crate::gpu::Context, op: &str, vec4_ok: bool) -> Result<()> {
        let ok = match *self {
            RowKernel::Tree { wg } => wg.is_power_of_two(),
            RowKernel::Subgroup { wg } => vec4_ok && Self::subgroup_width(ctx) == Some(wg),
        };
        if ok {
            Ok(())
        } else {
            Err(Error::shape(
                op,
                format!(
                    "{} kernel cannot run here (tree sizes are powers of two; subgroup kernels need the \
                     adapter's fixed subgroup width and rows in whole vec4)",
                    self.describe()
                ),
            ))
        }
    }

    /// The shader and its WG constant for this kernel.
    pub(crate) fn spec<P>(
        &self,
        tree: &'static Shader<P>,
        blocked: &'static Shader<P>,
    ) -> (&'static Shader<P>, u32) {
        match *self {
            RowKernel::Tree { wg } => (tree, wg),
            RowKernel::Subgroup { wg } => (blocked, wg),
        }
    }
}

/// Tensors bound as vec4 must start on 16-byte boundaries.
pub(crate) fn aligned16(ts: &[&Tensor]) -> bool {
    ts.iter().all(|t| t.offset % 16 == 0)
}

/// Workgroup size for one-row-per-workgroup reductions on this adapter: 256 on GPUs; 64 on software adapters, which
/// run a workgroup as SIMD-8 chunks and pay for every barrier in every chunk (the 70 001-row test runs ~3× faster).
pub fn row_workgroup(ctx: &crate::gpu::Context) -> u32 {
    if ctx.software_forms() {
        64
    } else {
        WG
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    rows: u32,
    dim: u32,
    eps: f32,
    flags: u32,
    rows_per_sample: u32,
    groups: u32,
    _p: [u32; 2],
}

/// Affine parameters of a norm: weight and bias, each `[dim]`.
#[derive(Clone, Copy)]
pub struct Affine<'a> {
    pub weight: &'a Tensor,
    pub bias: &'a Tensor,
}

fn check_affine(op: &str, aff: Option<Affine>, dim: usize) -> Result<()> {
    if let Some(a) = aff {
        if a.weight.numel() != dim || a.bias.numel() != dim {
            return Err(Error::shape(
                op,
                format!(
                    "affine weight {:?} / bias {:?}: expected {dim} each",
                    a.weight.shape, a.bias.shape
                ),
            ));
        }
    }
    Ok(())
}

/// y = LN(x) over the last dim, then the affine (if any), then the modulation (if any: `[samples, 2·dim]`, with
/// `samples` dividing the row count).
pub fn layernorm(
    st: &mut Stage,
    x: &Tensor,
    eps: f32,
    affine: Option<Affine>,
    modulation: Option<&Tensor>,
) -> Result<Tensor> {
    let y = st.alloc_f32(&x.shape)?;
    layernorm_into(st, x, eps, affine, modulation, &y)?;
    Ok(y)
}

/// As `layernorm`, into an existing tensor of x's size.
pub fn layernorm_into(
    st: &mut Stage,
    x: &Tensor,
    eps: f32,
    affine: Option<Affine>,
    modulation: Option<&Tensor>,
    y: &Tensor,
) -> Result<()> {
    let ok = ln_vec4_ok(x, affine, modulation, y);
    let kernel = RowKernel::auto(st.ctx(), ok, row_workgroup(st.ctx()));
    layernorm_into_with(st, x, eps, affine, modulation, y, kernel)
}

fn ln_vec4_ok(x: &Tensor, affine: Option<Affine>, modulation: Option<&Tensor>, y: &Tensor) -> bool {
    // (checked per dispatch: no list built)
    x.dim_back(0).is_multiple_of(4)
        && aligned16(&[x, y])
        && affine.is_none_or(|a| aligned16(&[a.weight, a.bias]))
        && modulation.is_none_or(|m| aligned16(&[m]))
}

/// As `layernorm_into` with the tree kernel of an explicit workgroup size (a power of two).
pub fn layernorm_into_wg(
    st: &mut Stage,
    x: &Tensor,
    eps: f32,
    affine: Option<Affine>,
    modulation: Option<&Tensor>,
    y: &Tensor,
    wg: u32,
) -> Result<()> {
    layernorm_into_with(st, x, eps, affine, modulation, y, RowKernel::Tree { wg })
}

/// As `layernorm_into` with an explicit kernel (refused where it cannot run).
pub fn layernorm_into_with(
    st: &mut Stage,
    x: &Tensor,
    eps: f32,
    affine: Option<Affine>,
    modulation: Option<&Tensor>,
    y: &Tensor,
    kernel: RowKernel,
) -> Result<()> {
    kernel.check(st.ctx(), "layernorm", ln_vec4_ok(x, affine, modulation, y))?;
    let dim = x.dim_back(0);
    if x.shape.is_empty() || dim == 0 {
        return Err(Error::shape(
            "layernorm",
            format!("input {:?} has no last dim", x.shape),
        ));
    }
    if y.numel() != x.numel() {
        return Err(Error::shape(
            "layernorm",
            format!("output {:?} for input {:?}", y.shape, x.shape),
        ));
    }
    let rows = x.numel() / dim;
    check_affine("layernorm", affine, dim)?;
    let mut rows_per_sample = rows.max(1);
    if let Some(m) = modulation {
        let samples = m.numel() / (2 * dim);
        if !m.numel().is_multiple_of(2 * dim) || samples == 0 || !rows.is_multiple_of(samples) {
            return Err(Error::shape(
                "layernorm",
                format!(
                    "modulation {:?} must be [samples, 2·{dim}] with samples dividing the {rows} rows of {:?}",
                    m.shape, x.shape
                ),
            ));
        }
        rows_per_sample = rows / samples;
    }
    let p = Params {
        rows: rows as u32,
        dim: dim as u32,
        eps,
        flags: affine.is_some() as u32 | (modulation.is_some() as u32) << 1,
        rows_per_sample: rows_per_sample as u32,
        groups: 1,
        _p: [0; 2],
    };
    let (spec, wg) = kernel.spec(&LAYERNORM, &LAYERNORM_BLOCKED);
    let k = st.kernel(spec, "layernorm", &[("WG", wg)])?;
    let (w, b) = affine.map(|a| (a.weight, a.bias)).unwrap_or((x, x));
    st.dispatch_linear(&k, &p, &[x, w, b, modulation.unwrap_or(x), y], rows as u32)
}

/// GroupNorm of channels-last tokens x `[B, N, C]` (or `[N, C]`, B = 1) with `groups` groups of C/groups
/// consecutive channels.
pub fn groupnorm(
    st: &mut Stage,
    x: &Tensor,
    groups: usize,
    eps: f32,
    affine: Option<Affine>,
) -> Result<Tensor> {
    let ok = gn_vec4_ok(x, groups, affine);
    groupnorm_with(
        st,
        x,
        groups,
        eps,
        affine,
        RowKernel::auto(st.ctx(), ok, WG),
    )
}

/// The subgroup GroupNorm reads whole vec4 of one group: C / groups must be a multiple of 4.
fn gn_vec4_ok(x: &Tensor, groups: usize, affine: Option<Affine>) -> bool {
    groups > 0
        && (x.dim_back(0) / groups).is_multiple_of(4)
        && aligned16(&[x])
        && affine.is_none_or(|a| aligned16(&[a.weight, a.bias]))
}

/// As `groupnorm` with an explicit kernel (refused where it cannot run).
pub fn groupnorm_with(
    st: &mut Stage,
    x: &Tensor,
    groups: usize,
    eps: f32,
    affine: Option<Affine>,
    kernel: RowKernel,
) -> Result<Tensor> {
    let c = x.dim_back(0);
    let n = x.dim_back(1);
    if x.shape.len() < 2 || groups == 0 || !c.is_multiple_of(groups) || x.numel() == 0 {
        return Err(Error::shape(
            "groupnorm",
            format!(
                "input {:?} must be [B, N, C] with C divisible by {groups} groups",
                x.shape
            ),
        ));
    }
    check_affine("groupnorm", affine, c)?;
    kernel.check(st.ctx(), "groupnorm", gn_vec4_ok(x, groups, affine))?;
    let samples = x.numel() / (n * c);
    let y = st.alloc_f32(&x.shape)?;
    let p = Params {
        rows: samples as u32,
        dim: c as u32,
        eps,
        flags: affine.is_some() as u32,
        rows_per_sample: n as u32,
        groups: groups as u32,
        _p: [0; 2],
    };
    let (spec, wg) = kernel.spec(&LAYERNORM, &LAYERNORM_BLOCKED);
    let k = st.kernel(spec, "groupnorm", &[("WG", wg)])?;
    let (w, b) = affine.map(|a| (a.weight, a.bias)).unwrap_or((x, x));
    st.dispatch_linear(&k, &p, &[x, w, b, x, &y], (samples * groups) as u32)?;
    Ok(y)
}

/// CPU reference of `layernorm`: `affine` = (weight, bias), `modulation` = `[samples, 2·dim]`.
pub fn layernorm_cpu(
    x: &[f32],
    dim: usize,
    eps: f32,
    affine: Option<(&[f32], &[f32])>,
    modulation: Option<&[f32]>,
) -> Vec<f32> {
    let rows = x.len() / dim;
    let rps = modulation
        .map(|m| rows / (m.len() / (2 * dim)))
        .unwrap_or(rows.max(1));
    let mut y = vec![0f32; x.len()];
    for r in 0..rows {
        let xr = &x[r * dim..(r + 1) * dim];
        let mean = xr.iter().map(|&v| v as f64).sum::<f64>() / dim as f64;
        let var = xr.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / dim as f64;
        let rstd = 1.0 / (var + eps as f64).sqrt();
        for i in 0..dim {
            let mut v = (xr[i] as f64 - mean) * rstd;
            if let Some((w, b)) = affine {
                v = v * w[i] as f64 + b[i] as f64;
            }
            if let Some(m) = modulation {
                let mr = &m[(r / rps) * 2 * dim..];
                v = v * (1.0 + mr[i] as f64) + mr[dim + i] as f64;
            }
            y[r * dim + i] = v as f32;
        }
    }
    y
}

/// CPU reference of `groupnorm` on channels-last `[B, n, c]`.
pub fn groupnorm_cpu(
    x: &[f32],
    n: usize,
    c: usize,
    groups: usize,
    eps: f32,
    affine: Option<(&[f32], &[f32])>,
) -> Vec<f32> {
    let cg = c / groups;
    let mut y = vec![0f32; x.len()];
    for s in 0..x.len() / (n * c) {
        let xs = &x[s * n * c..(s + 1) * n * c];
        for g in 0..groups {
            let vals =
                || (0..n).flat_map(move |t| (0..cg).map(move |j| xs[t * c + g * cg + j] as f64));
            let cnt = (n * cg) as f64;
            let mean = vals().sum::<f64>() / cnt;
            let var = vals().map(|v| (v - mean).powi(2)).sum::<f64>() / cnt;
            let rstd = 1.0 / (var + eps as f64).sqrt();
            for t in 0..n {
                for j in 0..cg {
                    let ch = g * cg + j;
                    let mut v = (xs[t * c + ch] as f64 - mean) * rstd;
                    if let Some((w, b)) = affine {
                        v = v * w[ch] as f64 + b[ch] as f64;
                    }
                    y[s * n * c + t * c + ch] = v as f32;
                }
            }
        }
    }
    y
}
