//! TGS's Snowflake SPD++ upsampler (`SnowflakeModelSPDPP`'s `Decoder`, spec §5): the token feature reduction
//! `mlp_feat_cond` (once) and the `SPD_pp` stages, each turning N points into N·r children with a feature K_cur.
//! Host weights with the CPU reference (`SnowflakeWeights`) and the uploaded GPU engine (`Snowflake`).
//!
//! Layouts: everything is row-major and point-major — points `[N, 3]`, features `[N, C]` (a Conv1x1 over channels is
//! a matmul with its `[out, in]` weight), pair rows `[N·K, C]` with row i·K + j for neighbour j of point i, children
//! row n·r + j for tap j of parent n (spec §13 item 14). Widths, stage count and up factors come from the weight
//! shapes (`uppers.{s}.ps.weight` is `[C_ps, C_child, r]`).
//!
//! Per stage (§5.4): F1 = mlp_1(X); Q = mlp_2([F1; max_N F1; cond]); H = SkipTransformer(X, K_prev or Q, Q);
//! child = ps(mlp_ps(H)) (ConvTranspose1d, kernel = stride = r, no bias, as one matmul); K_cur =
//! MLP_Res([child; H repeated r times]); X_child = X repeated + tanh(mlp_delta(ReLU(K_cur))) / radius^s.
//! SkipTransformer (§5.5): V0 = MLP_Res([key; query]); k, q, v = 1×1 convs; kNN-16 of X (self included);
//! pe = pos_mlp(x_i − x_j) and logits = attn_mlp(q_i − k_j + pe), both with **training-mode BatchNorm** (batch
//! statistics over the N·16 pair rows, eps 1e-5); per-channel softmax over the 16 neighbours; agg = Σ w ⊙ (v_i + pe);
//! H = conv_end(agg) + V0. The stage-1 image condition is all zeros (§5.3); the caller passes `None`.

use crate::gpu::{Context, DType, Stage, Tensor};
use crate::ops::batchnorm::{batchnorm_train, batchnorm_train_cpu};
use crate::ops::elementwise::activation;
use crate::ops::knn::{knn, knn_cpu, KNN_K};
use crate::ops::matmul::{matmul, matmul_add, Act};
use crate::ops::skip_attention::{
    qk_pe, qk_pe_cpu, rel_pos, rel_pos_cpu, softmax_agg, softmax_agg_cpu,
};
use crate::ops::spd_ops::{
    child_points, child_points_cpu, colmax, colmax_cpu, pack_cpu, pack_into, PackSrc,
};
use crate::weights::VarBuilder;
use crate::{Error, Result};

/// BatchNorm eps of the SkipTransformer's pos_mlp and attn_mlp (PyTorch default; spec §13 item 8).
pub const BN_EPS: f32 = 1e-5;
/// `radius` of the upsampler config (not in the weights): offsets are tanh(·) / radius^stage.
pub const RADIUS: f32 = 1.0;

/// A 1×1 convolution (or Linear) in PyTorch's `[out, in]` layout.
#[derive(Clone, Debug)]
pub struct Conv {
    pub out: usize,
    pub inp: usize,
    pub w: Vec<f32>,
    pub b: Option<Vec<f32>>,
}

impl Conv {
    /// act(x·Wᵀ + b) over the rows of `x`: f32 products summed in f64 (as `ops::matmul::matmul_cpu`, whose result
    /// it equals up to the f64 summation order), with W transposed once so the inner loop runs along the outputs.
    fn cpu(&self, x: &[f32], act: Act) -> Vec<f32> {
        let (o, k) = (self.out, self.inp);
        let rows = x.len() / k;
        let mut wt = vec![0f64; k * o];
        for j in 0..o {
            for t in 0..k {
                wt[t * o + j] = self.w[j * k + t] as f64;
            }
        }
        let mut y = vec![0f32; rows * o];
        let mut acc = vec![0f64; o];
        for (xr, yr) in x.chunks(k).zip(y.chunks_mut(o)) {
            acc.fill(0.0);
            for (t, &xv) in xr.iter().enumerate() {
                if xv != 0.0 {
                    let xv = xv as f64;
                    for (a, &wv) in acc.iter_mut().zip(&wt[t * o..(t + 1) * o]) {
                        *a += xv * wv;
                    }
                }
            }
            for (j, (v, a)) in yr.iter_mut().zip(&acc).enumerate() {
                let b = self.b.as_ref().map_or(0.0, |b| b[j] as f64);
                *v = act.apply((a + b) as f32);
            }
        }
        y
    }

    /// The same layer reading `inp` ≥ in input columns, the extra ones weighted 0 (for zero-padded inputs).
    fn padded(&self, inp: usize) -> Conv {
        let mut w = vec![0f32; self.out * inp];
        for j in 0..self.out {
            w[j * inp..j * inp + self.inp]
                .copy_from_slice(&self.w[j * self.inp..(j + 1) * self.inp]);
        }
        Conv {
            out: self.out,
            inp,
            w,
            b: self.b.clone(),
        }
    }
    fn upload(&self, ctx: &Context) -> Result<GpuConv> {
        Ok(GpuConv {
            w: ctx.upload_f32(&self.w, &[self.out, self.inp])?,
            b: self
                .b
                .as_ref()
                .map(|b| ctx.upload_f32(b, &[self.out]))
                .transpose()?,
        })
    }
}

fn werr(vb: &VarBuilder, name: &str, msg: String) -> Error {
    Error::Weight {
        file: vb.file().path().display().to_string(),
        name: vb.name(name),
        msg,
    }
}

/// Load `{name}.weight` of shape `[out, in]`, `[out, in, 1]` or `[out, in, 1, 1]` (and `{name}.bias` `[out]` if
/// `bias`), requiring `in == inp` and, when given, `out == out_want`.
fn conv(
    vb: &VarBuilder,
    name: &str,
    inp: usize,
    out_want: Option<usize>,
    bias: bool,
) -> Result<Conv> {
    let wname = format!("{name}.weight");
    let s = vb.shape(&wname)?;
    let want = |o: usize| format!("[{o}, {inp}, 1]");
    if s.len() < 2 || s.len() > 4 || s[2..].iter().any(|&d| d != 1) {
        return Err(werr(
            vb,
            &wname,
            format!(
                "expected a 1x1 conv weight {}, found {s:?}",
                want(out_want.unwrap_or(s.first().copied().unwrap_or(0)))
            ),
        ));
    }
    let out = s[0];
    if s[1] != inp || out_want.is_some_and(|o| o != out) {
        return Err(werr(
            vb,
            &wname,
            format!("expected {}, found {s:?}", want(out_want.unwrap_or(out))),
        ));
    }
    let w = vb.get_f32(&wname, &s)?;
    let b = if bias {
        Some(vb.get_f32(&format!("{name}.bias"), &[out])?)
    } else {
        None
    };
    Ok(Conv { out, inp, w, b })
}

/// Snowflake's `MLP_Res`: conv_2(ReLU(conv_1(z))) + conv_shortcut(z), all with bias.
#[derive(Clone, Debug)]
pub struct MlpRes {
    pub c1: Conv,
    pub c2: Conv,
    pub sc: Conv,
}

impl MlpRes {
    fn load(vb: &VarBuilder, inp: usize) -> Result<MlpRes> {
        let c1 = conv(vb, "conv_1", inp, None, true)?;
        let c2 = conv(vb, "conv_2", c1.out, None, true)?;
        let sc = conv(vb, "conv_shortcut", inp, Some(c2.out), true)?;
        Ok(MlpRes { c1, c2, sc })
    }
    fn out(&self) -> usize {
        self.c2.out
    }
    fn cpu(&self, z: &[f32]) -> Vec<f32> {
        let h = self.c1.cpu(z, Act::Relu);
        let a = self.c2.cpu(&h, Act::None);
        let b = self.sc.cpu(z, Act::None);
        a.iter().zip(&b).map(|(x, y)| x + y).collect()
    }
}

/// Host weights of one `SPD_pp` stage (`uppers.{s}`).
#[derive(Clone, Debug)]
pub struct SpdWeights {
    /// Up factor r (the `ps` kernel size).
    pub r: usize,
    pub mlp_1: [Conv; 2],
    pub mlp_2: [Conv; 2],
    pub mlp_v: MlpRes,
    pub conv_key: Conv,
    pub conv_query: Conv,
    pub conv_value: Conv,
    pub pos_0: Conv,
    /// `pos_mlp.1` BatchNorm (γ, β); running statistics unused (training mode).
    pub pos_bn: (Vec<f32>, Vec<f32>),
    pub pos_3: Conv,
    pub attn_0: Conv,
    pub attn_bn: (Vec<f32>, Vec<f32>),
    pub attn_3: Conv,
    pub conv_end: Conv,
    pub mlp_ps: [Conv; 2],
    /// `ps` as a matmul weight `[r·C_child, C_ps]`: row j·C_child + o holds W[:, o, j].
    pub ps: Conv,
    /// Channels of one child (`ps` output channels).
    pub child: usize,
    pub delta_feat: MlpRes,
    pub mlp_delta: [Conv; 2],
}

fn bn(vb: &VarBuilder, name: &str, c: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    Ok((
        vb.get_f32(&format!("{name}.weight"), &[c])?,
        vb.get_f32(&format!("{name}.bias"), &[c])?,
    ))
}

impl SpdWeights {
    /// Load stage weights from `vb` at `uppers.{s}`; `cond_dim` is the image-condition width, `key_w` the width of
    /// the K_prev this stage receives (None at stage 0, where the key is Q).
    fn load(vb: &VarBuilder, cond_dim: usize, key_w: Option<usize>) -> Result<SpdWeights> {
        let m1a = conv(vb, "mlp_1.mlp.0", 3, None, true)?;
        let m1b = conv(vb, "mlp_1.mlp.2", m1a.out, None, true)?;
        let f = m1b.out;
        let m2a = conv(vb, "mlp_2.mlp.0", 2 * f + cond_dim, None, true)?;
        let m2b = conv(vb, "mlp_2.mlp.2", m2a.out, None, true)?;
        let qw = m2b.out;
        if let Some(k) = key_w {
            if k != qw {
                return Err(werr(
                    vb,
                    "mlp_2.mlp.2.weight",
                    format!("Q width {qw} differs from the previous stage's K_cur width {k}"),
                ));
            }
        }
        let st = vb.pp("skip_transformer");
        let mlp_v = MlpRes::load(&st.pp("mlp_v"), 2 * qw)?;
        let vw = mlp_v.out();
        let conv_key = conv(&st, "conv_key", qw, None, true)?;
        let d = conv_key.out;
        let conv_query = conv(&st, "conv_query", qw, Some(d), true)?;
        let conv_value = conv(&st, "conv_value", vw, Some(d), true)?;
        let pos_0 = conv(&st, "pos_mlp.0", 3, None, true)?;
        let pos_bn = bn(&st, "pos_mlp.1", pos_0.out)?;
        let pos_3 = conv(&st, "pos_mlp.3", pos_0.out, Some(d), true)?;
        let attn_0 = conv(&st, "attn_mlp.0", d, None, true)?;
        let attn_bn = bn(&st, "attn_mlp.1", attn_0.out)?;
        let attn_3 = conv(&st, "attn_mlp.3", attn_0.out, Some(d), true)?;
        let conv_end = conv(&st, "conv_end", d, Some(vw), true)?;
        let ps0 = conv(vb, "mlp_ps.mlp.0", vw, None, true)?;
        let ps1 = conv(vb, "mlp_ps.mlp.2", ps0.out, None, true)?;
        let s = vb.shape("ps.weight")?;
        if s.len() != 3 || s[0] != ps1.out || s[2] == 0 {
            return Err(werr(
                vb,
                "ps.weight",
                format!("expected [{}, C_child, r], found {s:?}", ps1.out),
            ));
        }
        let (cin, child, r) = (s[0], s[1], s[2]);
        let w = vb.get_f32("ps.weight", &s)?;
        let mut wt = vec![0f32; r * child * cin];
        for c in 0..cin {
            for o in 0..child {
                for j in 0..r {
                    wt[(j * child + o) * cin + c] = w[(c * child + o) * r + j];
                }
            }
        }
        let ps = Conv {
            out: r * child,
            inp: cin,
            w: wt,
            b: None,
        };
        let delta_feat = MlpRes::load(&vb.pp("mlp_delta_feature"), child + vw)?;
        let md0 = conv(vb, "mlp_delta.mlp.0", delta_feat.out(), None, true)?;
        let md1 = conv(vb, "mlp_delta.mlp.2", md0.out, Some(3), true)?;
        Ok(SpdWeights {
            r,
            mlp_1: [m1a, m1b],
            mlp_2: [m2a, m2b],
            mlp_v,
            conv_key,
            conv_query,
            conv_value,
            pos_0,
            pos_bn,
            pos_3,
            attn_0,
            attn_bn,
            attn_3,
            conv_end,
            mlp_ps: [ps0, ps1],
            ps,
            child,
            delta_feat,
            mlp_delta: [md0, md1],
        })
    }

    /// Width of Q (and of the key, hence of the K_prev this stage accepts).
    pub fn q_width(&self) -> usize {
        self.mlp_2[1].out
    }
    /// Width of K_cur (the `feat` output).
    pub fn k_width(&self) -> usize {
        self.delta_feat.out()
    }
}

/// Host weights of the whole upsampler decoder.
#[derive(Clone, Debug)]
pub struct SnowflakeWeights {
    /// `mlp_feat_cond.mlp.0` (then ReLU) and `mlp_feat_cond.mlp.2`.
    pub feat_cond: [Conv; 2],
    pub stages: Vec<SpdWeights>,
}

/// CPU result of one stage: children `[N·r, 3]`, K_cur `[N·r, C_k]` row-major, kNN `[N, 16]` nearest first.
#[derive(Clone, Debug)]
pub struct SpdStageCpu {
    pub points: Vec<f32>,
    pub feat: Vec<f32>,
    pub knn: Vec<u32>,
}

impl SnowflakeWeights {
    /// Load from `vb` at the decoder prefix (`pointcloud_generator.pointcloud_upsampling.decoder`).
    pub fn load(vb: &VarBuilder) -> Result<Self> {
        let s0 = vb.shape("mlp_feat_cond.mlp.0.weight")?;
        let c_in = s0.get(1).copied().unwrap_or(0);
        let fc0 = conv(vb, "mlp_feat_cond.mlp.0", c_in, None, true)?;
        let fc2 = conv(vb, "mlp_feat_cond.mlp.2", fc0.out, None, true)?;
        let cond_dim = fc2.out;
        let mut stages: Vec<SpdWeights> = Vec::new();
        while vb.contains(&format!("uppers.{}.ps.weight", stages.len())) {
            let key_w = stages.last().map(|s| s.k_width());
            let s = SpdWeights::load(&vb.pp(format!("uppers.{}", stages.len())), cond_dim, key_w)?;
            stages.push(s);
        }
        if stages.is_empty() {
            return Err(werr(
                vb,
                "uppers.0.ps.weight",
                "missing: no SPD stages found".into(),
            ));
        }
        Ok(SnowflakeWeights {
            feat_cond: [fc0, fc2],
            stages,
        })
    }

    pub fn up_factors(&self) -> Vec<usize> {
        self.stages.iter().map(|s| s.r).collect()
    }

    /// Width of the per-point image condition (and of the reduced tokens).
    pub fn cond_dim(&self) -> usize {
        self.feat_cond[1].out
    }

    /// Width of the token features `mlp_feat_cond` takes (768 at full size).
    pub fn token_dim(&self) -> usize {
        self.feat_cond[0].inp
    }

    /// CPU reference of `mlp_feat_cond`: tokens `[T, C_in]` → `[T, cond_dim]` (f64 accumulation per layer).
    pub fn feat_cond_cpu(&self, tokens: &[f32]) -> Vec<f32> {
        let h = self.feat_cond[0].cpu(tokens, Act::Relu);
        self.feat_cond[1].cpu(&h, Act::None)
    }

    /// CPU reference of stage `s`: points `[N, 3]`, cond `[N, cond_dim]` (None: zeros), K_prev `[N, C_q]` (None:
    /// the key is Q), kNN `[N, 16]` (None: `knn_cpu`). Matmuls accumulate in f64, BatchNorm statistics and the
    /// softmax are f64; every layer output is rounded to f32 as the GPU's are.
    pub fn stage_cpu(
        &self,
        s: usize,
        points: &[f32],
        cond: Option<&[f32]>,
        k_prev: Option<&[f32]>,
        knn: Option<&[u32]>,
    ) -> SpdStageCpu {
        let w = &self.stages[s];
        let n = points.len() / 3;
        let cc = self.cond_dim();
        let f1 = w.mlp_1[1].cpu(&w.mlp_1[0].cpu(points, Act::Relu), Act::None);
        let f = w.mlp_1[1].out;
        let g = colmax_cpu(&f1, f);
        let x2 = pack_cpu(
            n,
            &[(Some(&f1), f, 1), (Some(&g), f, n.max(1)), (cond, cc, 1)],
        );
        let q = w.mlp_2[1].cpu(&w.mlp_2[0].cpu(&x2, Act::Relu), Act::None);
        let qw = w.q_width();
        let key = k_prev.unwrap_or(&q);
        let z = pack_cpu(n, &[(Some(key), qw, 1), (Some(&q), qw, 1)]);
        let v0 = w.mlp_v.cpu(&z);
        let kk = w.conv_key.cpu(key, Act::None);
        let qq = w.conv_query.cpu(&q, Act::None);
        let vv = w.conv_value.cpu(&v0, Act::None);
        let idx = match knn {
            Some(i) => i.to_vec(),
            None => knn_cpu(points, points, KNN_K),
        };
        let kn = idx.len() / n.max(1);
        let d = w.conv_key.out;
        let pr = rel_pos_cpu(points, &idx, kn);
        let p0 = w.pos_0.padded(4).cpu(&pr, Act::None);
        let p1 = batchnorm_train_cpu(
            &p0,
            w.pos_0.out,
            &w.pos_bn.0,
            &w.pos_bn.1,
            BN_EPS,
            Act::Relu,
        );
        let pe = w.pos_3.cpu(&p1, Act::None);
        let h = qk_pe_cpu(&qq, &kk, &pe, &idx, kn, d);
        let a0 = w.attn_0.cpu(&h, Act::None);
        let a1 = batchnorm_train_cpu(
            &a0,
            w.attn_0.out,
            &w.attn_bn.0,
            &w.attn_bn.1,
            BN_EPS,
            Act::Relu,
        );
        let logits = w.attn_3.cpu(&a1, Act::None);
        let agg = softmax_agg_cpu(&logits, &vv, &pe, kn, d);
        let hh: Vec<f32> = w
            .conv_end
            .cpu(&agg, Act::None)
            .iter()
            .zip(&v0)
            .map(|(a, b)| a + b)
            .collect();
        let vw = w.mlp_v.out();
        let c = w.mlp_ps[1].cpu(&w.mlp_ps[0].cpu(&hh, Act::Relu), Act::None);
        let child = w.ps.cpu(&c, Act::None);
        let z2 = pack_cpu(n * w.r, &[(Some(&child), w.child, 1), (Some(&hh), vw, w.r)]);
        let kcur = w.delta_feat.cpu(&z2);
        let kr: Vec<f32> = kcur.iter().map(|v| v.max(0.0)).collect();
        let delta = w.mlp_delta[1].cpu(&w.mlp_delta[0].cpu(&kr, Act::Relu), Act::None);
        SpdStageCpu {
            points: child_points_cpu(points, &delta, w.r, RADIUS.powi(s as i32)),
            feat: kcur,
            knn: idx,
        }
    }

    pub fn upload(&self, ctx: &Context) -> Result<Snowflake> {
        let up_bn = |p: &(Vec<f32>, Vec<f32>)| -> Result<(Tensor, Tensor)> {
            Ok((
                ctx.upload_f32(&p.0, &[p.0.len()])?,
                ctx.upload_f32(&p.1, &[p.1.len()])?,
            ))
        };
        let up_res = |m: &MlpRes| -> Result<GpuMlpRes> {
            Ok(GpuMlpRes {
                c1: m.c1.upload(ctx)?,
                c2: m.c2.upload(ctx)?,
                sc: m.sc.upload(ctx)?,
            })
        };
        let stages = self
            .stages
            .iter()
            .map(|w| {
                Ok(GpuSpd {
                    r: w.r,
                    f: w.mlp_1[1].out,
                    qw: w.q_width(),
                    vw: w.mlp_v.out(),
                    kw: w.k_width(),
                    child: w.child,
                    mlp_1: [w.mlp_1[0].upload(ctx)?, w.mlp_1[1].upload(ctx)?],
                    mlp_2: [w.mlp_2[0].upload(ctx)?, w.mlp_2[1].upload(ctx)?],
                    mlp_v: up_res(&w.mlp_v)?,
                    conv_key: w.conv_key.upload(ctx)?,
                    conv_query: w.conv_query.upload(ctx)?,
                    conv_value: w.conv_value.upload(ctx)?,
                    pos_0: w.pos_0.padded(4).upload(ctx)?,
                    pos_bn: up_bn(&w.pos_bn)?,
                    pos_3: w.pos_3.upload(ctx)?,
                    attn_0: w.attn_0.upload(ctx)?,
                    attn_bn: up_bn(&w.attn_bn)?,
                    attn_3: w.attn_3.upload(ctx)?,
                    conv_end: w.conv_end.upload(ctx)?,
                    mlp_ps: [w.mlp_ps[0].upload(ctx)?, w.mlp_ps[1].upload(ctx)?],
                    ps: w.ps.upload(ctx)?,
                    delta_feat: up_res(&w.delta_feat)?,
                    mlp_delta: [w.mlp_delta[0].upload(ctx)?, w.mlp_delta[1].upload(ctx)?],
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Snowflake {
            token_dim: self.token_dim(),
            cond_dim: self.cond_dim(),
            feat_cond: [
                self.feat_cond[0].upload(ctx)?,
                self.feat_cond[1].upload(ctx)?,
            ],
            stages,
        })
    }
}

struct GpuConv {
    w: Tensor,
    b: Option<Tensor>,
}

impl GpuConv {
    fn run(&self, st: &mut Stage, x: &Tensor, act: Act) -> Result<Tensor> {
        matmul(st, x, &self.w, self.b.as_ref(), act)
    }
}

struct GpuMlpRes {
    c1: GpuConv,
    c2: GpuConv,
    sc: GpuConv,
}

impl GpuMlpRes {
    fn run(&self, st: &mut Stage, z: &Tensor) -> Result<Tensor> {
        let h = self.c1.run(st, z, Act::Relu)?;
        let a = self.c2.run(st, &h, Act::None)?;
        drop(h);
        // a + sc(z), a added in the shortcut's epilogue.
        matmul_add(st, z, &self.sc.w, self.sc.b.as_ref(), Act::None, &a)
    }
}

struct GpuSpd {
    r: usize,
    f: usize,
    qw: usize,
    vw: usize,
    kw: usize,
    child: usize,
    mlp_1: [GpuConv; 2],
    mlp_2: [GpuConv; 2],
    mlp_v: GpuMlpRes,
    conv_key: GpuConv,
    conv_query: GpuConv,
    conv_value: GpuConv,
    pos_0: GpuConv,
    pos_bn: (Tensor, Tensor),
    pos_3: GpuConv,
    attn_0: GpuConv,
    attn_bn: (Tensor, Tensor),
    attn_3: GpuConv,
    conv_end: GpuConv,
    mlp_ps: [GpuConv; 2],
    ps: GpuConv,
    delta_feat: GpuMlpRes,
    mlp_delta: [GpuConv; 2],
}

/// The uploaded upsampler.
pub struct Snowflake {
    token_dim: usize,
    cond_dim: usize,
    feat_cond: [GpuConv; 2],
    stages: Vec<GpuSpd>,
}

/// GPU result of one stage.
#[derive(Debug)]
pub struct SpdStage {
    /// Children `[N·r, 3]`, row n·r + j = child j of parent n.
    pub points: Tensor,
    /// K_cur `[N·r, C_k]` row-major (point-major; the next stage's K_prev).
    pub feat: Tensor,
    /// kNN `[N, 16]` of the input points, nearest first (u32 when computed; the injected tensor otherwise).
    pub knn: Tensor,
}

fn expect(what: &str, t: &Tensor, shape: &[usize]) -> Result<()> {
    if t.shape != shape {
        return Err(Error::shape(
            "snowflake",
            format!("{what} {:?}: expected {shape:?}", t.shape),
        ));
    }
    Ok(())
}

impl Snowflake {
    pub fn stages(&self) -> usize {
        self.stages.len()
    }

    pub fn up_factors(&self) -> Vec<usize> {
        self.stages.iter().map(|s| s.r).collect()
    }

    pub fn cond_dim(&self) -> usize {
        self.cond_dim
    }

    /// `mlp_feat_cond` on tokens `[T, C_in]` (CLS row 0 kept) → `[T, cond_dim]` token-major.
    pub fn feat_cond(&self, st: &mut Stage, tokens_pg: &Tensor) -> Result<Tensor> {
        if tokens_pg.shape.len() != 2 || tokens_pg.shape[1] != self.token_dim {
            return Err(Error::shape(
                "snowflake feat_cond",
                format!(
                    "tokens {:?}: expected [T, {}]",
                    tokens_pg.shape, self.token_dim
                ),
            ));
        }
        let h = self.feat_cond[0].run(st, tokens_pg, Act::Relu)?;
        self.feat_cond[1].run(st, &h, Act::None)
    }

    /// Stage `s` on points `[N, 3]`. cond: per-point image condition `[N, cond_dim]`, None = all zeros (stage 1,
    /// spec §5.3). k_prev: `[N, C_q]` (the previous stage's `feat`), None = the key is Q (stage 0). knn:
    /// Some(injected `[N, 16]` u32/i32) for tests, None = computed on the GPU.
    pub fn stage(
        &self,
        st: &mut Stage,
        s: usize,
        points: &Tensor,
        cond: Option<&Tensor>,
        k_prev: Option<&Tensor>,
        knn_idx: Option<&Tensor>,
    ) -> Result<SpdStage> {
        let w = self.stages.get(s).ok_or_else(|| {
            Error::shape(
                "snowflake",
                format!(
                    "stage {s} of an upsampler with {} stages",
                    self.stages.len()
                ),
            )
        })?;
        let n = points.numel() / 3;
        expect("points", points, &[n, 3])?;
        if let Some(c) = cond {
            expect("cond", c, &[n, self.cond_dim])?;
        }
        if let Some(k) = k_prev {
            expect("k_prev", k, &[n, w.qw])?;
        }
        if let Some(i) = knn_idx {
            expect("knn", i, &[n, KNN_K])?;
            if !matches!(i.dtype, DType::U32 | DType::I32) {
                return Err(Error::shape(
                    "snowflake",
                    format!("knn of {:?}: expected u32 or i32", i.dtype),
                ));
            }
        }
        let (f, cc) = (w.f, self.cond_dim);
        // Q = mlp_2([F1; max_N F1; cond]).
        let h1 = w.mlp_1[0].run(st, points, Act::Relu)?;
        let f1 = w.mlp_1[1].run(st, &h1, Act::None)?;
        drop(h1);
        let g = colmax(st, &f1)?.reshape(&[1, f])?;
        let x2 = st.alloc_f32(&[n, 2 * f + cc])?;
        pack_into(st, &x2, 0, PackSrc::Rows { t: &f1, div: 1 })?;
        pack_into(
            st,
            &x2,
            f,
            PackSrc::Rows {
                t: &g,
                div: n.max(1),
            },
        )?;
        match cond {
            Some(c) => pack_into(st, &x2, 2 * f, PackSrc::Rows { t: c, div: 1 })?,
            None => pack_into(st, &x2, 2 * f, PackSrc::Zeros(cc))?,
        }
        drop((f1, g));
        let h2 = w.mlp_2[0].run(st, &x2, Act::Relu)?;
        drop(x2);
        let q = w.mlp_2[1].run(st, &h2, Act::None)?;
        drop(h2);
        // SkipTransformer(pos = X, key = K_prev or Q, query = Q).
        let key = k_prev.unwrap_or(&q);
        let z = st.alloc_f32(&[n, 2 * w.qw])?;
        pack_into(st, &z, 0, PackSrc::Rows { t: key, div: 1 })?;
        pack_into(st, &z, w.qw, PackSrc::Rows { t: &q, div: 1 })?;
        let v0 = w.mlp_v.run(st, &z)?;
        drop(z);
        let kk = w.conv_key.run(st, key, Act::None)?;
        let qq = w.conv_query.run(st, &q, Act::None)?;
        drop(q);
        let vv = w.conv_value.run(st, &v0, Act::None)?;
        let idx = match knn_idx {
            Some(i) => i.clone(),
            None => knn(st, points, points)?,
        };
        let pr = rel_pos(st, points, &idx)?;
        let p0 = w.pos_0.run(st, &pr, Act::None)?;
        drop(pr);
        let p1 = batchnorm_train(st, &p0, &w.pos_bn.0, &w.pos_bn.1, BN_EPS, Act::Relu)?;
        drop(p0);
        let pe = w.pos_3.run(st, &p1, Act::None)?;
        drop(p1);
        let hq = qk_pe(st, &qq, &kk, &pe, &idx)?;
        drop((qq, kk));
        let a0 = w.attn_0.run(st, &hq, Act::None)?;
        drop(hq);
        let a1 = batchnorm_train(st, &a0, &w.attn_bn.0, &w.attn_bn.1, BN_EPS, Act::Relu)?;
        drop(a0);
        let logits = w.attn_3.run(st, &a1, Act::None)?;
        drop(a1);
        let agg = softmax_agg(st, &logits, &vv, &pe, KNN_K)?;
        drop((logits, vv, pe));
        let hh = matmul_add(
            st,
            &agg,
            &w.conv_end.w,
            w.conv_end.b.as_ref(),
            Act::None,
            &v0,
        )?;
        drop((agg, v0));
        // Children: ps(mlp_ps(H)) as one matmul whose row n holds children n·r .. n·r + r − 1.
        let c0 = w.mlp_ps[0].run(st, &hh, Act::Relu)?;
        let c1 = w.mlp_ps[1].run(st, &c0, Act::None)?;
        drop(c0);
        let child = w.ps.run(st, &c1, Act::None)?.reshape(&[n * w.r, w.child])?;
        drop(c1);
        let z2 = st.alloc_f32(&[n * w.r, w.child + w.vw])?;
        pack_into(st, &z2, 0, PackSrc::Rows { t: &child, div: 1 })?;
        pack_into(st, &z2, w.child, PackSrc::Rows { t: &hh, div: w.r })?;
        drop((child, hh));
        let kcur = w.delta_feat.run(st, &z2)?;
        drop(z2);
        let kr = activation(st, &kcur, Act::Relu)?;
        let d0 = w.mlp_delta[0].run(st, &kr, Act::Relu)?;
        drop(kr);
        let delta = w.mlp_delta[1].run(st, &d0, Act::None)?;
        drop(d0);
        let pts = child_points(st, points, &delta, w.r, RADIUS.powi(s as i32))?;
        debug_assert_eq!(kcur.shape, vec![n * w.r, w.kw]);
        Ok(SpdStage {
            points: pts,
            feat: kcur,
            knn: idx,
        })
    }
}

/// Widths of a random upsampler (`SnowflakeWeights::seeded`), for tests and benches without a checkpoint.
#[derive(Clone, Debug)]
pub struct SnowflakeDims {
    /// Token width into `mlp_feat_cond`, its hidden width, and the condition width.
    pub token_dim: usize,
    pub cond_hidden: usize,
    pub cond_dim: usize,
    pub up_factors: Vec<usize>,
    /// Point feature width (F1, Q, V0, H, K_cur, child channels; 128 at full size).
    pub feat: usize,
    /// Hidden widths of mlp_1 / mlp_ps / mlp_delta (64), of mlp_2 (256), the attention width d (64), the
    /// pos_mlp hidden width (64), the attn_mlp hidden width (256) and the `ps` input width (32).
    pub small: usize,
    pub mlp2_hidden: usize,
    pub attn: usize,
    pub pos_hidden: usize,
    pub attn_hidden: usize,
    pub ps_in: usize,
}

impl SnowflakeWeights {
    /// Random weights at PyTorch-default scales (uniform ±1/√fan_in; BatchNorm γ = 1 + N(0, 0.1²), β = N(0, 0.05²)).
    pub fn seeded(dims: &SnowflakeDims, rng: &mut crate::rng::Rng) -> SnowflakeWeights {
        let mut lin = |o: usize, i: usize, bias: bool| {
            let s = 1.0 / (i as f32).sqrt();
            Conv {
                out: o,
                inp: i,
                w: rng.vec_uniform(o * i, -s, s),
                b: bias.then(|| rng.vec_uniform(o, -s, s)),
            }
        };
        let d = dims;
        let f = d.feat;
        let feat_cond = [
            lin(d.cond_hidden, d.token_dim, true),
            lin(d.cond_dim, d.cond_hidden, true),
        ];
        let mut stages = Vec::new();
        for &r in &d.up_factors {
            let mut res = |i: usize| MlpRes {
                c1: lin(f, i, true),
                c2: lin(f, f, true),
                sc: lin(f, i, true),
            };
            let mlp_v = res(2 * f);
            let delta_feat = res(2 * f);
            stages.push(SpdWeights {
                r,
                mlp_1: [lin(d.small, 3, true), lin(f, d.small, true)],
                mlp_2: [
                    lin(d.mlp2_hidden, 2 * f + d.cond_dim, true),
                    lin(f, d.mlp2_hidden, true),
                ],
                mlp_v,
                conv_key: lin(d.attn, f, true),
                conv_query: lin(d.attn, f, true),
                conv_value: lin(d.attn, f, true),
                pos_0: lin(d.pos_hidden, 3, true),
                pos_bn: (Vec::new(), Vec::new()),
                pos_3: lin(d.attn, d.pos_hidden, true),
                attn_0: lin(d.attn_hidden, d.attn, true),
                attn_bn: (Vec::new(), Vec::new()),
                attn_3: lin(d.attn, d.attn_hidden, true),
                conv_end: lin(f, d.attn, true),
                mlp_ps: [lin(d.small, f, true), lin(d.ps_in, d.small, true)],
                ps: lin(r * f, d.ps_in, false),
                child: f,
                delta_feat,
                mlp_delta: [lin(d.small, f, true), lin(3, d.small, true)],
            });
        }
        for s in &mut stages {
            let mut bnr = |c: usize| {
                (
                    rng.vec_normal(c, 0.1).iter().map(|v| v + 1.0).collect(),
                    rng.vec_normal(c, 0.05),
                )
            };
            s.pos_bn = bnr(d.pos_hidden);
            s.attn_bn = bnr(d.attn_hidden);
        }
        SnowflakeWeights { feat_cond, stages }
    }
}
