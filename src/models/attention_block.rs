//! The transformer sublayers every network here records, written once: DINOv2's blocks and Transformer1D's
//! (the point generator's backbone and the triplane transformer) both go through [`AttentionBlock`] and
//! [`FeedForward`]. The per-model differences are parameters: projection biases (DINOv2 has them on q/k/v,
//! Transformer1D does not), adaLN modulation of the LayerNorm (DINOv2's camera modulation), self- or
//! cross-attention, GELU or GEGLU. LayerScale (DINOv2) is folded into the output projection at upload, so it has no
//! parameter here.

use crate::gpu::{Stage, Tensor};
use crate::ops::attention::{attention_into, AttnInput, AttnKernel};
use crate::ops::elementwise::geglu;
use crate::ops::layernorm::{layernorm, Affine};
use crate::ops::matmul::{matmul, matmul_add, Act};
use crate::Result;

/// A linear layer on the GPU: `W` `[out, in]`, optional bias `[out]`.
#[derive(Clone, Copy)]
pub struct Linear<'a> {
    pub w: &'a Tensor,
    pub b: Option<&'a Tensor>,
}

impl<'a> Linear<'a> {
    pub fn new(w: &'a Tensor, b: Option<&'a Tensor>) -> Linear<'a> {
        Linear { w, b }
    }
    fn run(&self, st: &mut Stage, x: &Tensor, act: Act) -> Result<Tensor> {
        matmul(st, x, self.w, self.b, act)
    }
    /// `r + linear(x)`, the residual added in the matmul's epilogue.
    fn run_add(&self, st: &mut Stage, x: &Tensor, r: &Tensor) -> Result<Tensor> {
        matmul_add(st, x, self.w, self.b, Act::None, r)
    }
}

/// The pre-norm of a sublayer: LayerNorm with its affine and, for adaLN, a modulation `[1, 2·width]` (shift, scale).
#[derive(Clone, Copy)]
pub struct PreNorm<'a> {
    pub affine: Affine<'a>,
    pub modulation: Option<&'a Tensor>,
    pub eps: f32,
}

impl PreNorm<'_> {
    fn run(&self, st: &mut Stage, x: &Tensor) -> Result<Tensor> {
        layernorm(st, x, self.eps, Some(self.affine), self.modulation)
    }
}

/// Where queries, keys and values come from.
#[derive(Clone, Copy)]
pub enum Projection<'a> {
    /// Self-attention: one fused projection `[3·inner, width]` of the normalised tokens (q, k, v side by side).
    Qkv(Linear<'a>),
    /// Cross-attention: queries from the normalised tokens, keys and values from one fused projection
    /// `[2·inner, context width]` of `context` `[m, context width]` (not normalised).
    Cross {
        q: Linear<'a>,
        kv: Linear<'a>,
        context: &'a Tensor,
    },
}

/// `x + out(attention(project(norm(x))))`: one attention sublayer.
#[derive(Clone, Copy)]
pub struct AttentionBlock<'a> {
    pub norm: PreNorm<'a>,
    pub proj: Projection<'a>,
    pub out: Linear<'a>,
    /// Attention width (`heads · HEAD_DIM`).
    pub inner: usize,
    pub heads: usize,
    pub scale: f32,
}

impl AttentionBlock<'_> {
    /// Record the sublayer on tokens `x` `[n, width]`; returns the new tokens `[n, width]`.
    pub fn record(&self, st: &mut Stage, x: &Tensor) -> Result<Tensor> {
        let i = self.inner;
        let n = x.numel() / x.dim_back(0).max(1);
        let a = self.norm.run(st, x)?;
        let att = match self.proj {
            Projection::Qkv(qkv) => {
                let qkv = qkv.run(st, &a, Act::None)?;
                drop(a);
                let att = st.alloc_f32(&[n, i])?;
                let view = |j: usize| AttnInput {
                    t: &qkv,
                    rows: n,
                    ld: 3 * i,
                    offset: j * i,
                };
                let kernel = AttnKernel::auto(st.ctx(), &view(0), &view(1), &view(2));
                let (q, k, v) = (view(0), view(1), view(2));
                attention_into(st, q, k, v, self.heads, self.scale, &att, kernel)?;
                att
            }
            Projection::Cross { q, kv, context } => {
                let q = q.run(st, &a, Act::None)?;
                drop(a);
                let kv = kv.run(st, context, Act::None)?;
                let m = context.numel() / context.dim_back(0).max(1);
                let att = st.alloc_f32(&[n, i])?;
                let view = |j: usize| AttnInput {
                    t: &kv,
                    rows: m,
                    ld: 2 * i,
                    offset: j * i,
                };
                let qv = AttnInput::whole(&q);
                let kernel = AttnKernel::auto(st.ctx(), &qv, &view(0), &view(1));
                let (k, v) = (view(0), view(1));
                attention_into(st, qv, k, v, self.heads, self.scale, &att, kernel)?;
                att
            }
        };
        self.out.run_add(st, &att, x)
    }
}

/// The MLP's hidden activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FfnAct {
    /// GELU (erf), fused into the first matmul.
    Gelu,
    /// GEGLU: the first layer is twice as wide; its second half, through GELU, gates the first.
    Geglu,
}

/// `x + fc2(act(fc1(norm(x))))`: one feed-forward sublayer.
#[derive(Clone, Copy)]
pub struct FeedForward<'a> {
    pub norm: PreNorm<'a>,
    pub fc1: Linear<'a>,
    pub act: FfnAct,
    pub fc2: Linear<'a>,
}

impl FeedForward<'_> {
    /// Record the sublayer on tokens `x` `[n, width]`.
    pub fn record(&self, st: &mut Stage, x: &Tensor) -> Result<Tensor> {
        let a = self.norm.run(st, x)?;
        let h = match self.act {
            FfnAct::Gelu => self.fc1.run(st, &a, Act::Gelu)?,
            FfnAct::Geglu => {
                let p = self.fc1.run(st, &a, Act::None)?;
                geglu(st, &p)?
            }
        };
        drop(a);
        self.fc2.run_add(st, &h, x)
    }
}
