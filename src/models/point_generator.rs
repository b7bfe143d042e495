//! TGS's point-cloud generator (`SimplePointGenerator`, spec §4): 2048 learned point tokens → `Transformer1D`
//! (GroupNorm(32, eps 1e-6) → proj_in → blocks of [self-attention, cross-attention to the DINOv2 tokens, GEGLU
//! feed-forward], each pre-LN with eps 1e-5 and a residual → proj_out, plus the global residual around it all) →
//! `point_layer` Linear → 2048×3 coarse points. `Transformer1D` is generic (the triplane stack, §7, uses the same
//! class); widths, depth, heads (inner/64) and the cross-attention width come from the weights' shapes. q/k/v have
//! no bias; out-projections do. Host weights with the CPU reference (`*Weights`) and uploaded GPU modules.

use crate::gpu::{Context, Stage, Tensor};
use crate::models::attention_block::{
    AttentionBlock, FeedForward, FfnAct, Linear, PreNorm, Projection,
};
use crate::models::camera_embedder::shape2;
use crate::ops::attention::{attention_cpu, HEAD_DIM};
use crate::ops::elementwise::geglu_cpu;
use crate::ops::layernorm::{groupnorm, groupnorm_cpu, layernorm_cpu, Affine};
use crate::ops::matmul::{matmul, matmul_add, matmul_cpu, Act};
use crate::weights::VarBuilder;
use crate::{Error, Result};

pub const LN_EPS: f32 = 1e-5;
pub const GN_EPS: f32 = 1e-6;
pub const GN_GROUPS: usize = 32;
const SCALE: f32 = 0.125; // 1/√64

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transformer1DConfig {
    pub channels: usize,
    pub inner: usize,
    pub heads: usize,
    pub layers: usize,
    pub cross_dim: usize,
    /// GEGLU hidden width (the first feed-forward Linear outputs twice this).
    pub ff: usize,
}

#[derive(Clone)]
pub struct BlockWeights {
    pub norm1: (Vec<f32>, Vec<f32>),
    pub q1: Vec<f32>,
    pub k1: Vec<f32>,
    pub v1: Vec<f32>,
    pub out1: (Vec<f32>, Vec<f32>),
    pub norm2: (Vec<f32>, Vec<f32>),
    pub q2: Vec<f32>,
    pub k2: Vec<f32>,
    pub v2: Vec<f32>,
    pub out2: (Vec<f32>, Vec<f32>),
    pub norm3: (Vec<f32>, Vec<f32>),
    pub ff0: (Vec<f32>, Vec<f32>),
    pub ff2: (Vec<f32>, Vec<f32>),
}

#[derive(Clone)]
pub struct Transformer1DWeights {
    pub cfg: Transformer1DConfig,
    pub norm: (Vec<f32>, Vec<f32>),
    pub proj_in: (Vec<f32>, Vec<f32>),
    pub blocks: Vec<BlockWeights>,
    pub proj_out: (Vec<f32>, Vec<f32>),
}

fn wb(vb: &VarBuilder, name: &str, o: usize, i: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        vb.get_f32(&format!("{name}.weight"), &[o, i])?,
        vb.get_f32(&format!("{name}.bias"), &[o])?,
    ))
}

fn norm(vb: &VarBuilder, name: &str, n: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        vb.get_f32(&format!("{name}.weight"), &[n])?,
        vb.get_f32(&format!("{name}.bias"), &[n])?,
    ))
}

impl Transformer1DWeights {
    /// Load from `vb` (e.g. prefix `pointcloud_generator.backbone`).
    pub fn load(vb: &VarBuilder) -> Result<Self> {
        let (inner, channels) = shape2(vb, "proj_in.weight")?;
        let mut layers = 0;
        while vb.contains(&format!("transformer_blocks.{layers}.norm1.weight")) {
            layers += 1;
        }
        if layers == 0 {
            return Err(Error::Weight {
                file: vb.file().path().display().to_string(),
                name: vb.name("transformer_blocks.0.norm1.weight"),
                msg: "missing: no transformer blocks found".into(),
            });
        }
        if inner % HEAD_DIM != 0 || channels % GN_GROUPS != 0 {
            return Err(Error::Weight {
                file: vb.file().path().display().to_string(),
                name: vb.name("proj_in.weight"),
                msg: format!("[{inner}, {channels}]: inner must be a multiple of {HEAD_DIM}, channels of {GN_GROUPS}"),
            });
        }
        let (_, cross_dim) = shape2(vb, "transformer_blocks.0.attn2.to_k.weight")?;
        let (ff2x, _) = shape2(vb, "transformer_blocks.0.ff.net.0.proj.weight")?;
        let ff = ff2x / 2;
        let cfg = Transformer1DConfig {
            channels,
            inner,
            heads: inner / HEAD_DIM,
            layers,
            cross_dim,
            ff,
        };
        let blocks = (0..layers)
            .map(|i| {
                let b = vb.pp(format!("transformer_blocks.{i}"));
                Ok(BlockWeights {
                    norm1: norm(&b, "norm1", inner)?,
                    q1: b.get_f32("attn1.to_q.weight", &[inner, inner])?,
                    k1: b.get_f32("attn1.to_k.weight", &[inner, inner])?,
                    v1: b.get_f32("attn1.to_v.weight", &[inner, inner])?,
                    out1: wb(&b, "attn1.to_out.0", inner, inner)?,
                    norm2: norm(&b, "norm2", inner)?,
                    q2: b.get_f32("attn2.to_q.weight", &[inner, inner])?,
                    k2: b.get_f32("attn2.to_k.weight", &[inner, cross_dim])?,
                    v2: b.get_f32("attn2.to_v.weight", &[inner, cross_dim])?,
                    out2: wb(&b, "attn2.to_out.0", inner, inner)?,
                    norm3: norm(&b, "norm3", inner)?,
                    ff0: wb(&b, "ff.net.0.proj", 2 * ff, inner)?,
                    ff2: wb(&b, "ff.net.2", inner, ff)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Transformer1DWeights {
            cfg,
            norm: norm(vb, "norm", channels)?,
            proj_in: wb(vb, "proj_in", inner, channels)?,
            blocks,
            proj_out: wb(vb, "proj_out", channels, inner)?,
        })
    }

    /// CPU reference: tokens `x0` `[n, channels]`, context `[m, cross_dim]` → `[n, channels]`.
    pub fn forward_cpu(&self, x0: &[f32], ctx: &[f32]) -> Vec<f32> {
        let c = self.cfg;
        let (n, m, i) = (x0.len() / c.channels, ctx.len() / c.cross_dim, c.inner);
        let h = groupnorm_cpu(
            x0,
            n,
            c.channels,
            GN_GROUPS,
            GN_EPS,
            Some((&self.norm.0, &self.norm.1)),
        );
        let mut h = matmul_cpu(
            &h,
            &self.proj_in.0,
            Some(&self.proj_in.1),
            n,
            i,
            c.channels,
            Act::None,
        );
        let addv =
            |a: &[f32], b: &[f32]| -> Vec<f32> { a.iter().zip(b).map(|(x, y)| x + y).collect() };
        for b in &self.blocks {
            let a = layernorm_cpu(&h, i, LN_EPS, Some((&b.norm1.0, &b.norm1.1)), None);
            let q = matmul_cpu(&a, &b.q1, None, n, i, i, Act::None);
            let k = matmul_cpu(&a, &b.k1, None, n, i, i, Act::None);
            let v = matmul_cpu(&a, &b.v1, None, n, i, i, Act::None);
            let att = attention_cpu(&q, &k, &v, n, n, c.heads, SCALE);
            h = addv(
                &h,
                &matmul_cpu(&att, &b.out1.0, Some(&b.out1.1), n, i, i, Act::None),
            );
            let a = layernorm_cpu(&h, i, LN_EPS, Some((&b.norm2.0, &b.norm2.1)), None);
            let q = matmul_cpu(&a, &b.q2, None, n, i, i, Act::None);
            let k = matmul_cpu(ctx, &b.k2, None, m, i, c.cross_dim, Act::None);
            let v = matmul_cpu(ctx, &b.v2, None, m, i, c.cross_dim, Act::None);
            let att = attention_cpu(&q, &k, &v, n, m, c.heads, SCALE);
            h = addv(
                &h,
                &matmul_cpu(&att, &b.out2.0, Some(&b.out2.1), n, i, i, Act::None),
            );
            let a = layernorm_cpu(&h, i, LN_EPS, Some((&b.norm3.0, &b.norm3.1)), None);
            let p = matmul_cpu(&a, &b.ff0.0, Some(&b.ff0.1), n, 2 * c.ff, i, Act::None);
            let g = geglu_cpu(&p, c.ff);
            h = addv(
                &h,
                &matmul_cpu(&g, &b.ff2.0, Some(&b.ff2.1), n, i, c.ff, Act::None),
            );
        }
        let out = matmul_cpu(
            &h,
            &self.proj_out.0,
            Some(&self.proj_out.1),
            n,
            c.channels,
            i,
            Act::None,
        );
        addv(&out, x0)
    }

    pub fn upload(&self, ctx: &Context) -> Result<Transformer1D> {
        let c = self.cfg;
        let i = c.inner;
        let up = |v: &[f32], s: &[usize]| ctx.upload_f32(v, s);
        let cat = |parts: &[&Vec<f32>]| -> Vec<f32> {
            parts.iter().flat_map(|v| v.iter().copied()).collect()
        };
        let blocks = self
            .blocks
            .iter()
            .map(|b| {
                Ok(GpuBlock {
                    norm1: (up(&b.norm1.0, &[i])?, up(&b.norm1.1, &[i])?),
                    qkv1: up(&cat(&[&b.q1, &b.k1, &b.v1]), &[3 * i, i])?,
                    out1: (up(&b.out1.0, &[i, i])?, up(&b.out1.1, &[i])?),
                    norm2: (up(&b.norm2.0, &[i])?, up(&b.norm2.1, &[i])?),
                    q2: up(&b.q2, &[i, i])?,
                    kv2: up(&cat(&[&b.k2, &b.v2]), &[2 * i, c.cross_dim])?,
                    out2: (up(&b.out2.0, &[i, i])?, up(&b.out2.1, &[i])?),
                    norm3: (up(&b.norm3.0, &[i])?, up(&b.norm3.1, &[i])?),
                    ff0: (up(&b.ff0.0, &[2 * c.ff, i])?, up(&b.ff0.1, &[2 * c.ff])?),
                    ff2: (up(&b.ff2.0, &[i, c.ff])?, up(&b.ff2.1, &[i])?),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Transformer1D {
            cfg: c,
            norm: (
                up(&self.norm.0, &[c.channels])?,
                up(&self.norm.1, &[c.channels])?,
            ),
            proj_in: (
                up(&self.proj_in.0, &[i, c.channels])?,
                up(&self.proj_in.1, &[i])?,
            ),
            blocks,
            proj_out: (
                up(&self.proj_out.0, &[c.channels, i])?,
                up(&self.proj_out.1, &[c.channels])?,
            ),
        })
    }
}

struct GpuBlock {
    norm1: (Tensor, Tensor),
    qkv1: Tensor,
    out1: (Tensor, Tensor),
    norm2: (Tensor, Tensor),
    q2: Tensor,
    kv2: Tensor,
    out2: (Tensor, Tensor),
    norm3: (Tensor, Tensor),
    ff0: (Tensor, Tensor),
    ff2: (Tensor, Tensor),
}

pub struct Transformer1D {
    pub cfg: Transformer1DConfig,
    norm: (Tensor, Tensor),
    proj_in: (Tensor, Tensor),
    blocks: Vec<GpuBlock>,
    proj_out: (Tensor, Tensor),
}

/// Transformer1D's LayerNorms: affine, no modulation.
fn pre_norm(p: &(Tensor, Tensor)) -> PreNorm<'_> {
    PreNorm {
        affine: Affine {
            weight: &p.0,
            bias: &p.1,
        },
        modulation: None,
        eps: LN_EPS,
    }
}

fn linear(p: &(Tensor, Tensor)) -> Linear<'_> {
    Linear::new(&p.0, Some(&p.1))
}

fn aff(p: &(Tensor, Tensor)) -> Option<Affine<'_>> {
    Some(Affine {
        weight: &p.0,
        bias: &p.1,
    })
}

impl Transformer1D {
    /// Tokens `x0` `[n, channels]`, context `[m, cross_dim]` → `[n, channels]`.
    pub fn forward(&self, st: &mut Stage, x0: &Tensor, ctx: &Tensor) -> Result<Tensor> {
        let c = self.cfg;
        let i = c.inner;
        if x0.dim_back(0) != c.channels || ctx.dim_back(0) != c.cross_dim {
            return Err(Error::shape(
                "transformer1d",
                format!(
                    "tokens {:?} / context {:?}: expected [n, {}] / [m, {}]",
                    x0.shape, ctx.shape, c.channels, c.cross_dim
                ),
            ));
        }
        let n = x0.numel() / c.channels;
        let x0 = x0.reshape(&[1, n, c.channels])?;
        let h = groupnorm(st, &x0, GN_GROUPS, GN_EPS, aff(&self.norm))?;
        let mut h = matmul(
            st,
            &h.reshape(&[n, c.channels])?,
            &self.proj_in.0,
            Some(&self.proj_in.1),
            Act::None,
        )?;
        for b in &self.blocks {
            let attn = |norm, proj, out| AttentionBlock {
                norm,
                proj,
                out,
                inner: i,
                heads: c.heads,
                scale: SCALE,
            };
            let qkv = Projection::Qkv(Linear::new(&b.qkv1, None));
            h = attn(pre_norm(&b.norm1), qkv, linear(&b.out1)).record(st, &h)?;
            let cross = Projection::Cross {
                q: Linear::new(&b.q2, None),
                kv: Linear::new(&b.kv2, None),
                context: ctx,
            };
            h = attn(pre_norm(&b.norm2), cross, linear(&b.out2)).record(st, &h)?;
            h = FeedForward {
                norm: pre_norm(&b.norm3),
                fc1: linear(&b.ff0),
                act: FfnAct::Geglu,
                fc2: linear(&b.ff2),
            }
            .record(st, &h)?;
        }
        let x0 = x0.reshape(&[n, c.channels])?;
        matmul_add(
            st,
            &h,
            &self.proj_out.0,
            Some(&self.proj_out.1),
            Act::None,
            &x0,
        )
    }
}

/// Host weights of the whole point generator.
#[derive(Clone)]
pub struct PointGeneratorWeights {
    /// `[points, channels]` learned point tokens (`tokenizer.pcl_embeddings.weight`).
    pub tokens: Vec<f32>,
    pub points: usize,
    pub backbone: Transformer1DWeights,
    /// `post_processor.point_layer`: `[3, channels]`, `[3]`.
    pub point_layer: (Vec<f32>, Vec<f32>),
}

impl PointGeneratorWeights {
    /// Load from `vb` with prefix `pointcloud_generator`.
    pub fn load(vb: &VarBuilder) -> Result<Self> {
        let backbone = Transformer1DWeights::load(&vb.pp("backbone"))?;
        let c = backbone.cfg.channels;
        let (points, tc) = shape2(vb, "tokenizer.pcl_embeddings.weight")?;
        let tokens = vb
            .get_f32("tokenizer.pcl_embeddings.weight", &[points, c])
            .map_err(|e| {
                if tc != c {
                    Error::Weight {
                        file: vb.file().path().display().to_string(),
                        name: vb.name("tokenizer.pcl_embeddings.weight"),
                        msg: format!("width {tc} does not match the backbone's {c} channels"),
                    }
                } else {
                    e
                }
            })?;
        let point_layer = wb(vb, "post_processor.point_layer", 3, c)?;
        Ok(PointGeneratorWeights {
            tokens,
            points,
            backbone,
            point_layer,
        })
    }

    /// CPU reference: DINOv2 tokens `[m, cross_dim]` → points `[points, 3]`.
    pub fn forward_cpu(&self, image_tokens: &[f32]) -> Vec<f32> {
        let h = self.backbone.forward_cpu(&self.tokens, image_tokens);
        let c = self.backbone.cfg.channels;
        matmul_cpu(
            &h,
            &self.point_layer.0,
            Some(&self.point_layer.1),
            self.points,
            3,
            c,
            Act::None,
        )
    }

    pub fn upload(&self, ctx: &Context) -> Result<PointGenerator> {
        let c = self.backbone.cfg.channels;
        Ok(PointGenerator {
            tokens: ctx.upload_f32(&self.tokens, &[self.points, c])?,
            backbone: self.backbone.upload(ctx)?,
            point_w: ctx.upload_f32(&self.point_layer.0, &[3, c])?,
            point_b: ctx.upload_f32(&self.point_layer.1, &[3])?,
        })
    }
}

pub struct PointGenerator {
    tokens: Tensor,
    pub backbone: Transformer1D,
    point_w: Tensor,
    point_b: Tensor,
}

impl PointGenerator {
    /// The learned point tokens `[points, channels]` (the Transformer1D input).
    pub fn tokens_tensor(&self) -> Tensor {
        self.tokens.clone()
    }

    /// DINOv2 tokens `[m, cross_dim]` → coarse points `[points, 3]`.
    pub fn forward(&self, st: &mut Stage, image_tokens: &Tensor) -> Result<Tensor> {
        let h = self.backbone.forward(st, &self.tokens, image_tokens)?;
        matmul(st, &h, &self.point_w, Some(&self.point_b), Act::None)
    }
}

impl BlockWeights {
    /// Random block at the fixture's scales (PyTorch-default linears, q/k ×2, norms near 1).
    pub fn seeded(cfg: &Transformer1DConfig, rng: &mut crate::rng::Rng) -> BlockWeights {
        use crate::models::dinov2::{seeded_linear as lin, seeded_norm};
        let (i, x, f) = (cfg.inner, cfg.cross_dim, cfg.ff);
        let x2 = |v: Vec<f32>| v.into_iter().map(|a| 2.0 * a).collect::<Vec<_>>();
        let nrm = |rng: &mut crate::rng::Rng| (seeded_norm(rng, i), rng.vec_normal(i, 0.05));
        BlockWeights {
            norm1: nrm(rng),
            q1: x2(lin(rng, i, i)),
            k1: x2(lin(rng, i, i)),
            v1: lin(rng, i, i),
            out1: (lin(rng, i, i), rng.vec_normal(i, 0.05)),
            norm2: nrm(rng),
            q2: x2(lin(rng, i, i)),
            k2: x2(lin(rng, i, x)),
            v2: lin(rng, i, x),
            out2: (lin(rng, i, i), rng.vec_normal(i, 0.05)),
            norm3: nrm(rng),
            ff0: (lin(rng, 2 * f, i), rng.vec_normal(2 * f, 0.05)),
            ff2: (lin(rng, i, f), rng.vec_normal(i, 0.05)),
        }
    }
}

impl PointGeneratorWeights {
    /// A random point generator of `points` tokens and backbone `cfg` (benches, tests without a checkpoint).
    pub fn seeded(
        points: usize,
        cfg: Transformer1DConfig,
        rng: &mut crate::rng::Rng,
    ) -> PointGeneratorWeights {
        use crate::models::dinov2::{seeded_linear as lin, seeded_norm};
        let c = cfg.channels;
        let backbone = Transformer1DWeights {
            cfg,
            norm: (seeded_norm(rng, c), rng.vec_normal(c, 0.05)),
            proj_in: (lin(rng, cfg.inner, c), rng.vec_normal(cfg.inner, 0.05)),
            blocks: (0..cfg.layers)
                .map(|_| BlockWeights::seeded(&cfg, rng))
                .collect(),
            proj_out: (lin(rng, c, cfg.inner), rng.vec_normal(c, 0.05)),
        };
        PointGeneratorWeights {
            tokens: rng.vec_normal(points * c, 1.0),
            points,
            backbone,
            point_layer: (lin(rng, 3, c), rng.vec_normal(3, 0.05)),
        }
    }
}
