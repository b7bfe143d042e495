//! Fused multi-head scaled dot-product attention, flash-attention style: online softmax over key chunks, so memory
//! stays O(N·d) up to 4096 queries × 4096 keys and beyond. Self- and cross-attention take q `[Nq, heads·D]` and
//! k, v `[Nk, heads·D]` (separate tensors, or strided views of one fused buffer through `AttnInput`). Two kernels,
//! chosen per adapter by `AttnKernel::auto`:
//! - `shaders/attention.wgsl`, keys staged through workgroup memory, one query per invocation, for GPUs
//!   (tile sizes `AttnTiles`);
//! - `shaders/attention_blocked.wgsl`, several queries per invocation in named registers, k and v read straight
//!   from the buffers as vec4, for software adapters, where every load is a gather (`AttnBlock`).
//!
//! CPU reference beside them.

use crate::gpu::{Context, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static ATTENTION: Shader<Params> = Shader::new(ShaderSpec {
    name: "attention",
    source: include_str!("../../shaders/attention.wgsl"),
    consts: &[("BQ", 64), ("BK", 32), ("D", 64)],
    floats: &[],
    params: params_layout!(Params {
        nq,
        nk,
        heads,
        scale,
        ldq,
        ldk,
        ldv,
        ldo,
        qoff,
        koff,
        voff,
        ooff
    }),
});

pub static ATTENTION_BLOCKED: Shader<Params> = Shader::new(ShaderSpec {
    name: "attention_blocked",
    source: include_str!("../../shaders/attention_blocked.wgsl"),
    consts: &[
        ("RQ", 12),
        ("DL", (HEAD_DIM / 8) as u32),
        ("SPLIT_LOG2", 1),
        ("LANES", BLOCKED_LANES),
    ],
    floats: &[],
    params: params_layout!(Params {
        nq,
        nk,
        heads,
        scale,
        ldq,
        ldk,
        ldv,
        ldo,
        qoff,
        koff,
        voff,
        ooff
    }),
});

/// Workgroup size of the blocked kernel: one 256-bit SIMD vector of f32 on lavapipe.
pub const BLOCKED_LANES: u32 = 8;

/// Head dim of every attention in TGS / DINOv2.
pub const HEAD_DIM: usize = 64;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    nq: u32,
    nk: u32,
    heads: u32,
    scale: f32,
    ldq: u32,
    ldk: u32,
    ldv: u32,
    ldo: u32,
    qoff: u32,
    koff: u32,
    voff: u32,
    ooff: u32,
}

/// Queries per workgroup and keys per tile.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttnTiles {
    pub bq: u32,
    pub bk: u32,
}

impl Default for AttnTiles {
    fn default() -> Self {
        AttnTiles { bq: 64, bk: 32 }
    }
}

/// Register block of the software-adapter kernel: `lanes` adjacent invocations (1 or 2) own `rq` queries
/// together, each holding q and the accumulator for its `64 / lanes` columns in named registers; with 2 lanes the
/// partial scores are summed with one subgroup shuffle per query and key (needs subgroups of at least 2).
///
/// Measured on lavapipe (llvmpipe, 2 cores, 2048 × 2048 × 8 heads, CPU-time based so that load from other jobs
/// cancels): rq 8 / 1 lane 8.2 GFLOP/s, rq 12 / 2 lanes 9.0, rq 16 / 2 lanes 9.9 but ≈ 10 s to compile; chunking
/// keys (one rescale per 4 or 8 keys) was slower than one key at a time with the rescale skipped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttnBlock {
    pub rq: u32,
    pub lanes: u32,
}

impl AttnBlock {
    /// 12 queries per lane pair where the adapter has subgroups (12 × 8 unrolled vec4 columns, ≈ 4 s to compile on
    /// the loaded 2-core lavapipe machine, cached on disk afterwards), else 8 per lane (8 × 16, 5–8 s there).
    pub fn for_ctx(ctx: &Context) -> AttnBlock {
        if ctx.has_subgroups() && ctx.info.subgroup_min_size >= 2 {
            AttnBlock { rq: 12, lanes: 2 }
        } else {
            AttnBlock { rq: 8, lanes: 1 }
        }
    }

    /// Queries per workgroup.
    pub fn queries_per_group(&self) -> u32 {
        BLOCKED_LANES / self.lanes * self.rq
    }
}

/// Largest unrolled body (`rq` × vec4 columns per lane) accepted: lavapipe's compile time grows with it (measured
/// on the loaded 2-core machine: 12 × 8 ≈ 4 s, 8 × 16 5–8 s, 16 × 8 ≈ 10 s, 12 × 16 ≈ 16 s).
pub const BLOCKED_MAX_UNROLL: u32 = 128;

/// Which attention kernel a call runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttnKernel {
    Tiled(AttnTiles),
    Blocked(AttnBlock),
}

impl From<AttnTiles> for AttnKernel {
    fn from(t: AttnTiles) -> Self {
        AttnKernel::Tiled(t)
    }
}

impl From<AttnBlock> for AttnKernel {
    fn from(b: AttnBlock) -> Self {
        AttnKernel::Blocked(b)
    }
}

impl AttnKernel {
    /// The kernel `attention` runs on `ctx` for these operands: register-blocked on software adapters when every
    /// operand can be read as vec4 (`AttnInput::vec4_ok`), tiled otherwise.
    pub fn auto(ctx: &Context, q: &AttnInput, k: &AttnInput, v: &AttnInput) -> AttnKernel {
        if ctx.software_forms() && [q, k, v].iter().all(|a| a.vec4_ok()) {
            AttnKernel::Blocked(AttnBlock::for_ctx(ctx))
        } else {
            AttnKernel::Tiled(AttnTiles::default())
        }
    }

    pub fn describe(&self) -> String {
        match self {
            AttnKernel::Tiled(t) => format!("tiled {}x{}", t.bq, t.bk),
            AttnKernel::Blocked(b) => format!("blocked {}q/{}lane", b.rq, b.lanes),
        }
    }
}

/// A sequence operand: rows of `t` with row stride `ld` elements, starting at element `offset` (so q, k and v can be
/// column blocks of one fused `[N, 3·heads·D]` projection).
#[derive(Clone, Copy)]
pub struct AttnInput<'a> {
    pub t: &'a Tensor,
    pub rows: usize,
    pub ld: usize,
    pub offset: usize,
}

impl<'a> AttnInput<'a> {
    /// The whole tensor `[rows, width]`.
    pub fn whole(t: &'a Tensor) -> AttnInput<'a> {
        AttnInput {
            t,
            rows: t.numel() / t.dim_back(0).max(1),
            ld: t.dim_back(0),
            offset: 0,
        }
    }

    /// Whether the view can be read as vec4 rows: row stride and offset multiples of 4 elements, tensor 16-byte
    /// aligned in its buffer.
    pub fn vec4_ok(&self) -> bool {
        self.ld.is_multiple_of(4)
            && self.offset.is_multiple_of(4)
            && self.t.offset.is_multiple_of(16)
    }
}

/// out `[Nq, heads·64]` = MHA(q, k, v) with scale 1/√64.
pub fn attention(
    st: &mut Stage,
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
) -> Result<Tensor> {
    let nq = q.numel() / q.dim_back(0).max(1);
    let out = st.alloc_f32(&[nq, heads * HEAD_DIM])?;
    let (q, k, v) = (
        AttnInput::whole(q),
        AttnInput::whole(k),
        AttnInput::whole(v),
    );
    let kernel = AttnKernel::auto(st.ctx(), &q, &k, &v);
    attention_into(
        st,
        q,
        k,
        v,
        heads,
        1.0 / (HEAD_DIM as f32).sqrt(),
        &out,
        kernel,
    )?;
    Ok(out)
}

fn check(op: &str, a: &AttnInput, width: usize) -> Result<()> {
    let need = a.offset + a.rows.saturating_sub(1) * a.ld + width;
    if a.ld < width || a.rows == 0 || (a.rows > 0 && need > a.t.numel()) {
        return Err(Error::shape(
            "attention",
            format!(
                "{op}: {} rows of {width} (stride {}, offset {}) do not fit in {:?}",
                a.rows, a.ld, a.offset, a.t.shape
            ),
        ));
    }
    Ok(())
}

/// General form: explicit views, scale and kernel (`AttnTiles`, `AttnBlock`, or `AttnKernel::auto`); writes `out`
/// (`[Nq, heads·64]`, contiguous).
#[allow(clippy::too_many_arguments)]
pub fn attention_into(
    st: &mut Stage,
    q: AttnInput,
    k: AttnInput,
    v: AttnInput,
    heads: usize,
    scale: f32,
    out: &Tensor,
    kernel: impl Into<AttnKernel>,
) -> Result<()> {
    let width = heads * HEAD_DIM;
    check("q", &q, width)?;
    check("k", &k, width)?;
    check("v", &v, width)?;
    if k.rows != v.rows {
        return Err(Error::shape(
            "attention",
            format!("k has {} rows, v {}", k.rows, v.rows),
        ));
    }
    if out.numel() != q.rows * width {
        return Err(Error::shape(
            "attention",
            format!("output {:?} for {} queries × {width}", out.shape, q.rows),
        ));
    }
    if heads == 0 || heads > crate::gpu::MAX_GROUPS_PER_DIM as usize {
        return Err(Error::shape("attention", format!("{heads} heads")));
    }
    let p = Params {
        nq: q.rows as u32,
        nk: k.rows as u32,
        heads: heads as u32,
        scale,
        ldq: q.ld as u32,
        ldk: k.ld as u32,
        ldv: v.ld as u32,
        ldo: width as u32,
        qoff: q.offset as u32,
        koff: k.offset as u32,
        voff: v.offset as u32,
        ooff: 0,
    };
    let t = [q.t, k.t, v.t, out];
    match kernel.into() {
        AttnKernel::Tiled(tiles) => {
            if tiles.bq == 0 || tiles.bk == 0 {
                return Err(Error::shape("attention", format!("tiles {tiles:?}")));
            }
            let kern = st.kernel(
                &ATTENTION,
                "attention",
                &[("BQ", tiles.bq), ("BK", tiles.bk), ("D", HEAD_DIM as u32)],
            )?;
            let gx = p.nq.div_ceil(tiles.bq);
            st.dispatch(&kern, &p, &t, [gx, p.heads, 1])
        }
        AttnKernel::Blocked(b) => {
            let ctx = st.ctx();
            let split_log2 = match b.lanes {
                1 => 0,
                2 if ctx.has_subgroups() && ctx.info.subgroup_min_size >= 2 => 1,
                _ => {
                    return Err(Error::shape(
                        "attention",
                        format!(
                            "register block {b:?}: lanes must be 1, or 2 on an adapter with subgroups of at least 2"
                        ),
                    ))
                }
            };
            let dl = (HEAD_DIM / 4) as u32 >> split_log2;
            if b.rq == 0 || b.rq * dl > BLOCKED_MAX_UNROLL {
                return Err(Error::shape(
                    "attention",
                    format!("register block {b:?}: need 1 ≤ rq·{dl} ≤ {BLOCKED_MAX_UNROLL}"),
                ));
            }
            if let Some((name, a)) = [("q", &q), ("k", &k), ("v", &v)]
                .into_iter()
                .find(|(_, a)| !a.vec4_ok())
            {
                return Err(Error::shape(
                    "attention",
                    format!(
                        "the blocked kernel reads vec4 rows: {name} has stride {} and offset {} (need multiples of \
                         4) at byte {} of its buffer (use the tiled kernel)",
                        a.ld, a.offset, a.t.offset
                    ),
                ));
            }
            let kern = st.kernel(
                &ATTENTION_BLOCKED,
                "main",
                &[("RQ", b.rq), ("DL", dl), ("SPLIT_LOG2", split_log2)],
            )?;
            let gx = p.nq.div_ceil(b.queries_per_group());
            st.dispatch(&kern, &p, &t, [gx, p.heads, 1])
        }
    }
}

/// CPU reference on contiguous q `[nq, heads·64]`, k/v `[nk, heads·64]` (f64 scores and sums).
pub fn attention_cpu(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    nq: usize,
    nk: usize,
    heads: usize,
    scale: f32,
) -> Vec<f32> {
    let w = heads * HEAD_DIM;
    let mut out = vec![0f32; nq * w];
    let mut s = vec![0f64; nk];
    for h in 0..heads {
        for i in 0..nq {
            let qr = &q[i * w + h * HEAD_DIM..][..HEAD_DIM];
            let mut mx = f64::NEG_INFINITY;
            for (j, sj) in s.iter_mut().enumerate() {
                let kr = &k[j * w + h * HEAD_DIM..][..HEAD_DIM];
                *sj = qr
                    .iter()
                    .zip(kr)
                    .map(|(&a, &b)| a as f64 * b as f64)
                    .sum::<f64>()
                    * scale as f64;
                mx = mx.max(*sj);
            }
            let mut l = 0.0;
            let mut acc = [0f64; HEAD_DIM];
            for (j, &sj) in s.iter().enumerate() {
                let pj = (sj - mx).exp();
                l += pj;
                let vr = &v[j * w + h * HEAD_DIM..][..HEAD_DIM];
                for d in 0..HEAD_DIM {
                    acc[d] += pj * vr[d] as f64;
                }
            }
            for d in 0..HEAD_DIM {
                out[i * w + h * HEAD_DIM + d] = (acc[d] / l) as f32;
            }
        }
    }
    out
}
