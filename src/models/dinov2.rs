//! DINOv2 (ViT/14) with TGS's camera modulation (spec §3): patch embedding (14×14 conv), CLS token, position
//! embedding resized with PyTorch bicubic by scale factor ((n + 0.1)/grid, §3.2), pre-norm blocks whose two
//! LayerNorms are followed by y·(1 + scale) + shift from `modulations.{2i, 2i+1}` (m = W·SiLU(c) + b, §3.3),
//! LayerScale, and the final LayerNorm. The configuration (width, depth, heads = width/64, MLP width, position grid)
//! is read from the weights' shapes. One implementation serves both tokenizers: backbone names are Hugging Face
//! `Dinov2Model`'s under any prefix; modulations are read as `<mods>.{k}.linear2.*`, or as the checkpoint's alias
//! `encoder.layer.{i}.norm{1,2}_modulation.linear2.*` inside the backbone.
//!
//! `Dinov2Weights` holds the host weights and the CPU reference; `Dinov2` is the uploaded GPU module (q/k/v fused
//! into one projection, LayerScale folded into the output projections: λ⊙(xWᵀ + b) = x(λ⊙W)ᵀ + λ⊙b).

use crate::gpu::{Context, DType, Stage, Tensor};
use crate::models::attention_block::{
    AttentionBlock, FeedForward, FfnAct, Linear, PreNorm, Projection,
};
use crate::ops::attention::{attention_cpu, HEAD_DIM};
use crate::ops::conv::{conv2d, conv2d_cpu};
use crate::ops::elementwise::{activation, add};
use crate::ops::layernorm::{layernorm, layernorm_cpu, Affine};
use crate::ops::matmul::{matmul, matmul_cpu, Act};
use crate::ops::resample::{resample_cpu, Filter, Size};
use crate::weights::VarBuilder;
use crate::{Error, Result};

pub const PATCH: usize = 14;
pub const LN_EPS: f32 = 1e-6;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dinov2Config {
    pub hidden: usize,
    pub layers: usize,
    pub heads: usize,
    pub mlp: usize,
    /// Side of the stored position-embedding grid (37 for dinov2-base).
    pub pos_grid: usize,
    /// Width of the modulation condition (the camera embedding).
    pub cond_dim: usize,
}

/// One block's host weights (PyTorch layouts).
#[derive(Clone)]
pub struct LayerWeights {
    pub norm1_w: Vec<f32>,
    pub norm1_b: Vec<f32>,
    pub q_w: Vec<f32>,
    pub q_b: Vec<f32>,
    pub k_w: Vec<f32>,
    pub k_b: Vec<f32>,
    pub v_w: Vec<f32>,
    pub v_b: Vec<f32>,
    pub o_w: Vec<f32>,
    pub o_b: Vec<f32>,
    pub ls1: Vec<f32>,
    pub norm2_w: Vec<f32>,
    pub norm2_b: Vec<f32>,
    pub fc1_w: Vec<f32>,
    pub fc1_b: Vec<f32>,
    pub fc2_w: Vec<f32>,
    pub fc2_b: Vec<f32>,
    pub ls2: Vec<f32>,
    /// Modulation after norm1 / norm2: weight `[2·hidden, cond]`, bias `[2·hidden]`.
    pub mod1_w: Vec<f32>,
    pub mod1_b: Vec<f32>,
    pub mod2_w: Vec<f32>,
    pub mod2_b: Vec<f32>,
}

#[derive(Clone)]
pub struct Dinov2Weights {
    pub cfg: Dinov2Config,
    pub patch_w: Vec<f32>,
    pub patch_b: Vec<f32>,
    pub cls: Vec<f32>,
    /// `[1 + grid², hidden]`, CLS first.
    pub pos: Vec<f32>,
    pub layers: Vec<LayerWeights>,
    pub ln_w: Vec<f32>,
    pub ln_b: Vec<f32>,
}

fn werr(vb: &VarBuilder, name: &str, msg: String) -> Error {
    Error::Weight {
        file: vb.file().path().display().to_string(),
        name: vb.name(name),
        msg,
    }
}

impl Dinov2Config {
    /// Read the configuration from the backbone's shapes and the modulation weights.
    pub fn from_weights(backbone: &VarBuilder, mods: &ModulationSource) -> Result<Dinov2Config> {
        let cls = backbone.shape("embeddings.cls_token")?;
        let hidden = *cls.last().unwrap_or(&0);
        if cls.iter().product::<usize>() != hidden || hidden == 0 || hidden % HEAD_DIM != 0 {
            return Err(werr(
                backbone,
                "embeddings.cls_token",
                format!("shape {cls:?}: expected [1, 1, D] with D a multiple of {HEAD_DIM}"),
            ));
        }
        let mut layers = 0;
        while backbone.contains(&format!("encoder.layer.{layers}.norm1.weight")) {
            layers += 1;
        }
        if layers == 0 {
            return Err(werr(
                backbone,
                "encoder.layer.0.norm1.weight",
                "missing: no encoder layers found".into(),
            ));
        }
        let fc1 = backbone.shape("encoder.layer.0.mlp.fc1.weight")?;
        let mlp = fc1[0];
        let pos = backbone.shape("embeddings.position_embeddings")?;
        let n = pos.iter().product::<usize>() / hidden;
        let g = ((n.saturating_sub(1)) as f64).sqrt().round() as usize;
        if g * g + 1 != n || *pos.last().unwrap_or(&0) != hidden {
            return Err(werr(
                backbone,
                "embeddings.position_embeddings",
                format!("shape {pos:?}: expected [1, 1 + g², {hidden}]"),
            ));
        }
        let (mvb, mname) = mods.locate(backbone, 0, 1)?;
        let ms = mvb.shape(&mname)?;
        if ms.len() != 2 || ms[0] != 2 * hidden {
            return Err(werr(
                &mvb,
                &mname,
                format!("shape {ms:?}: expected [{}, cond]", 2 * hidden),
            ));
        }
        Ok(Dinov2Config {
            hidden,
            layers,
            heads: hidden / HEAD_DIM,
            mlp,
            pos_grid: g,
            cond_dim: ms[1],
        })
    }

    /// Tokens for a square image of side `size` (multiple of 14): 1 + (size/14)².
    pub fn tokens(&self, size: usize) -> usize {
        1 + (size / PATCH) * (size / PATCH)
    }
}

/// Where the modulation layers live.
#[derive(Clone)]
pub struct ModulationSource<'a> {
    /// `…modulations` (layer i's norm1 is `{2i}`, norm2 `{2i+1}`); `None` → only the in-backbone alias names.
    pub mods: Option<VarBuilder<'a>>,
}

impl<'a> ModulationSource<'a> {
    /// (builder, name) of the weight of layer `layer`'s norm `which` (1 or 2), accepting either checkpoint name.
    fn locate(
        &self,
        backbone: &VarBuilder<'a>,
        layer: usize,
        which: usize,
    ) -> Result<(VarBuilder<'a>, String)> {
        if let Some(m) = &self.mods {
            let n = format!("{}.linear2.weight", 2 * layer + which - 1);
            if m.contains(&n) {
                return Ok((m.clone(), n));
            }
        }
        let alias = format!("encoder.layer.{layer}.norm{which}_modulation.linear2.weight");
        if backbone.contains(&alias) {
            return Ok((backbone.clone(), alias));
        }
        let primary = match &self.mods {
            Some(m) => m.name(&format!("{}.linear2.weight", 2 * layer + which - 1)),
            None => "(no modulations prefix)".into(),
        };
        Err(werr(
            backbone,
            &alias,
            format!(
                "missing (and so is `{primary}`): camera modulation of layer {layer} norm{which}"
            ),
        ))
    }

    fn load(
        &self,
        backbone: &VarBuilder<'a>,
        layer: usize,
        which: usize,
        rows: usize,
        cond: usize,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let (vb, wname) = self.locate(backbone, layer, which)?;
        let bname = wname.replace(".weight", ".bias");
        Ok((
            vb.get_f32(&wname, &[rows, cond])?,
            vb.get_f32(&bname, &[rows])?,
        ))
    }
}

fn silu(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| Act::Silu.apply(x)).collect()
}

impl Dinov2Weights {
    /// Load a backbone (HF `Dinov2Model` names under `backbone`'s prefix) and its modulations.
    pub fn load(backbone: &VarBuilder, mods: &ModulationSource) -> Result<Dinov2Weights> {
        let cfg = Dinov2Config::from_weights(backbone, mods)?;
        let (d, m, c) = (cfg.hidden, cfg.mlp, cfg.cond_dim);
        let g = |n: &str, s: &[usize]| backbone.get_f32(n, s);
        let mut layers = Vec::with_capacity(cfg.layers);
        for i in 0..cfg.layers {
            let l = backbone.pp(format!("encoder.layer.{i}"));
            let a = l.pp("attention.attention");
            let (mod1_w, mod1_b) = mods.load(backbone, i, 1, 2 * d, c)?;
            let (mod2_w, mod2_b) = mods.load(backbone, i, 2, 2 * d, c)?;
            layers.push(LayerWeights {
                norm1_w: l.get_f32("norm1.weight", &[d])?,
                norm1_b: l.get_f32("norm1.bias", &[d])?,
                q_w: a.get_f32("query.weight", &[d, d])?,
                q_b: a.get_f32("query.bias", &[d])?,
                k_w: a.get_f32("key.weight", &[d, d])?,
                k_b: a.get_f32("key.bias", &[d])?,
                v_w: a.get_f32("value.weight", &[d, d])?,
                v_b: a.get_f32("value.bias", &[d])?,
                o_w: l.get_f32("attention.output.dense.weight", &[d, d])?,
                o_b: l.get_f32("attention.output.dense.bias", &[d])?,
                ls1: l.get_f32("layer_scale1.lambda1", &[d])?,
                norm2_w: l.get_f32("norm2.weight", &[d])?,
                norm2_b: l.get_f32("norm2.bias", &[d])?,
                fc1_w: l.get_f32("mlp.fc1.weight", &[m, d])?,
                fc1_b: l.get_f32("mlp.fc1.bias", &[m])?,
                fc2_w: l.get_f32("mlp.fc2.weight", &[d, m])?,
                fc2_b: l.get_f32("mlp.fc2.bias", &[d])?,
                ls2: l.get_f32("layer_scale2.lambda1", &[d])?,
                mod1_w,
                mod1_b,
                mod2_w,
                mod2_b,
            });
        }
        let np = 1 + cfg.pos_grid * cfg.pos_grid;
        Ok(Dinov2Weights {
            cfg,
            patch_w: g(
                "embeddings.patch_embeddings.projection.weight",
                &[d, 3, PATCH, PATCH],
            )?,
            patch_b: g("embeddings.patch_embeddings.projection.bias", &[d])?,
            cls: g("embeddings.cls_token", &[1, 1, d])?,
            pos: g("embeddings.position_embeddings", &[1, np, d])?,
            layers,
            ln_w: g("layernorm.weight", &[d])?,
            ln_b: g("layernorm.bias", &[d])?,
        })
    }

    /// HF's `interpolate_pos_encoding` for a `size`×`size` image: `[tokens, hidden]`, CLS first. The grid is
    /// resized by PyTorch bicubic with scale factor (n + 0.1)/grid (n = size/14), which maps source coordinates with
    /// grid/(n + 0.1), not grid/n (spec §3.2). Unchanged when the grid already has n×n entries.
    pub fn pos_embed_interp(&self, size: usize) -> Result<Vec<f32>> {
        let (d, gs) = (self.cfg.hidden, self.cfg.pos_grid);
        let n = size / PATCH;
        if n == 0 || !size.is_multiple_of(PATCH) {
            return Err(Error::shape(
                "dinov2",
                format!("image side {size} is not a positive multiple of {PATCH}"),
            ));
        }
        if n == gs {
            return Ok(self.pos.clone());
        }
        let mut planes = vec![0f32; d * gs * gs];
        for p in 0..gs * gs {
            for c in 0..d {
                planes[c * gs * gs + p] = self.pos[(1 + p) * d + c];
            }
        }
        let f = (n as f64 + 0.1) / gs as f64;
        let (r, ho, wo) = resample_cpu(&planes, gs, gs, Size::Factor(f, f), Filter::Bicubic)?;
        if ho != n || wo != n {
            return Err(Error::shape(
                "dinov2",
                format!("position grid {gs} resized to {ho}×{wo}, expected {n}×{n}"),
            ));
        }
        let mut out = vec![0f32; (1 + n * n) * d];
        out[..d].copy_from_slice(&self.pos[..d]);
        for p in 0..n * n {
            for c in 0..d {
                out[(1 + p) * d + c] = r[c * n * n + p];
            }
        }
        Ok(out)
    }

    /// The 2·layers modulation vectors `[2·hidden]` (scale then shift) for condition `cond` (CPU).
    pub fn modulations_cpu(&self, cond: &[f32]) -> Vec<Vec<f32>> {
        let (d, c) = (self.cfg.hidden, self.cfg.cond_dim);
        let s = silu(cond);
        self.layers
            .iter()
            .flat_map(|l| {
                [
                    matmul_cpu(&s, &l.mod1_w, Some(&l.mod1_b), 1, 2 * d, c, Act::None),
                    matmul_cpu(&s, &l.mod2_w, Some(&l.mod2_b), 1, 2 * d, c, Act::None),
                ]
            })
            .collect()
    }

    /// CPU reference of one block on tokens `x` `[n, hidden]` with its two modulation vectors.
    pub fn block_cpu(&self, i: usize, x: &[f32], mod1: &[f32], mod2: &[f32]) -> Vec<f32> {
        let l = &self.layers[i];
        let (d, m) = (self.cfg.hidden, self.cfg.mlp);
        let n = x.len() / d;
        let a = layernorm_cpu(x, d, LN_EPS, Some((&l.norm1_w, &l.norm1_b)), Some(mod1));
        let q = matmul_cpu(&a, &l.q_w, Some(&l.q_b), n, d, d, Act::None);
        let k = matmul_cpu(&a, &l.k_w, Some(&l.k_b), n, d, d, Act::None);
        let v = matmul_cpu(&a, &l.v_w, Some(&l.v_b), n, d, d, Act::None);
        let att = attention_cpu(
            &q,
            &k,
            &v,
            n,
            n,
            self.cfg.heads,
            1.0 / (HEAD_DIM as f32).sqrt(),
        );
        let o = matmul_cpu(&att, &l.o_w, Some(&l.o_b), n, d, d, Act::None);
        let x1: Vec<f32> = x
            .iter()
            .zip(&o)
            .enumerate()
            .map(|(j, (xv, ov))| xv + l.ls1[j % d] * ov)
            .collect();
        let b = layernorm_cpu(&x1, d, LN_EPS, Some((&l.norm2_w, &l.norm2_b)), Some(mod2));
        let h = matmul_cpu(&b, &l.fc1_w, Some(&l.fc1_b), n, m, d, Act::Gelu);
        let o2 = matmul_cpu(&h, &l.fc2_w, Some(&l.fc2_b), n, d, m, Act::None);
        x1.iter()
            .zip(&o2)
            .enumerate()
            .map(|(j, (xv, ov))| xv + l.ls2[j % d] * ov)
            .collect()
    }

    /// CPU reference of the whole tokenizer: `image` CHW `[3, size, size]` (normalized), `cond` `[cond_dim]` →
    /// `[tokens, hidden]` after the final LayerNorm.
    pub fn forward_cpu(&self, image: &[f32], size: usize, cond: &[f32]) -> Result<Vec<f32>> {
        let d = self.cfg.hidden;
        if image.len() != 3 * size * size || cond.len() != self.cfg.cond_dim {
            return Err(Error::shape(
                "dinov2",
                format!(
                    "image of {} values for side {size}, cond {}",
                    image.len(),
                    cond.len()
                ),
            ));
        }
        let pos = self.pos_embed_interp(size)?;
        let patches = conv2d_cpu(
            image,
            1,
            3,
            size,
            size,
            &self.patch_w,
            d,
            PATCH,
            PATCH,
            Some(&self.patch_b),
            PATCH,
            0,
        );
        let mut x = Vec::with_capacity(pos.len());
        x.extend(self.cls.iter().zip(&pos[..d]).map(|(a, b)| a + b));
        x.extend(patches.iter().zip(&pos[d..]).map(|(a, b)| a + b));
        let mods = self.modulations_cpu(cond);
        for i in 0..self.cfg.layers {
            x = self.block_cpu(i, &x, &mods[2 * i], &mods[2 * i + 1]);
        }
        Ok(layernorm_cpu(
            &x,
            d,
            LN_EPS,
            Some((&self.ln_w, &self.ln_b)),
            None,
        ))
    }

    /// Upload for `size`×`size` images (the position embedding is resized here, once).
    pub fn upload(&self, ctx: &Context, size: usize) -> Result<Dinov2> {
        let (d, m, c) = (self.cfg.hidden, self.cfg.mlp, self.cfg.cond_dim);
        let pos = self.pos_embed_interp(size)?;
        let cls_row: Vec<f32> = self.cls.iter().zip(&pos[..d]).map(|(a, b)| a + b).collect();
        let ntok = pos.len() / d;
        let up = |v: &[f32], s: &[usize]| ctx.upload_f32(v, s);
        let scale_rows = |w: &[f32], b: &[f32], ls: &[f32], cols: usize| -> (Vec<f32>, Vec<f32>) {
            let w2 = w
                .iter()
                .enumerate()
                .map(|(j, v)| v * ls[j / cols])
                .collect();
            let b2 = b.iter().zip(ls).map(|(v, l)| v * l).collect();
            (w2, b2)
        };
        let mut layers = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let qkv_w: Vec<f32> = [&l.q_w, &l.k_w, &l.v_w]
                .iter()
                .flat_map(|v| v.iter().copied())
                .collect();
            let qkv_b: Vec<f32> = [&l.q_b, &l.k_b, &l.v_b]
                .iter()
                .flat_map(|v| v.iter().copied())
                .collect();
            let (o_w, o_b) = scale_rows(&l.o_w, &l.o_b, &l.ls1, d);
            let (fc2_w, fc2_b) = scale_rows(&l.fc2_w, &l.fc2_b, &l.ls2, m);
            layers.push(GpuLayer {
                norm1_w: up(&l.norm1_w, &[d])?,
                norm1_b: up(&l.norm1_b, &[d])?,
                qkv_w: up(&qkv_w, &[3 * d, d])?,
                qkv_b: up(&qkv_b, &[3 * d])?,
                o_w: up(&o_w, &[d, d])?,
                o_b: up(&o_b, &[d])?,
                norm2_w: up(&l.norm2_w, &[d])?,
                norm2_b: up(&l.norm2_b, &[d])?,
                fc1_w: up(&l.fc1_w, &[m, d])?,
                fc1_b: up(&l.fc1_b, &[m])?,
                fc2_w: up(&fc2_w, &[d, m])?,
                fc2_b: up(&fc2_b, &[d])?,
                mod1_w: up(&l.mod1_w, &[2 * d, c])?,
                mod1_b: up(&l.mod1_b, &[2 * d])?,
                mod2_w: up(&l.mod2_w, &[2 * d, c])?,
                mod2_b: up(&l.mod2_b, &[2 * d])?,
            });
        }
        Ok(Dinov2 {
            cfg: self.cfg,
            size,
            patch_w: up(&self.patch_w, &[d, 3, PATCH, PATCH])?,
            patch_b: up(&self.patch_b, &[d])?,
            cls_row: up(&cls_row, &[1, d])?,
            pos_patch: up(&pos[d..], &[ntok - 1, d])?,
            layers,
            ln_w: up(&self.ln_w, &[d])?,
            ln_b: up(&self.ln_b, &[d])?,
        })
    }
}

struct GpuLayer {
    norm1_w: Tensor,
    norm1_b: Tensor,
    qkv_w: Tensor,
    qkv_b: Tensor,
    o_w: Tensor,
    o_b: Tensor,
    norm2_w: Tensor,
    norm2_b: Tensor,
    fc1_w: Tensor,
    fc1_b: Tensor,
    fc2_w: Tensor,
    fc2_b: Tensor,
    mod1_w: Tensor,
    mod1_b: Tensor,
    mod2_w: Tensor,
    mod2_b: Tensor,
}

/// The tokenizer on the GPU, for one image size.
pub struct Dinov2 {
    pub cfg: Dinov2Config,
    pub size: usize,
    patch_w: Tensor,
    patch_b: Tensor,
    cls_row: Tensor,
    pos_patch: Tensor,
    layers: Vec<GpuLayer>,
    ln_w: Tensor,
    ln_b: Tensor,
}

/// A view of rows `[row0, row0 + rows)` of a contiguous `[_, width]` tensor, for copies.
fn rows_view(t: &Tensor, row0: usize, rows: usize, width: usize) -> Tensor {
    Tensor {
        buf: t.buf.clone(),
        shape: [rows, width].into(),
        dtype: DType::F32,
        offset: t.offset + (row0 * width * 4) as u64,
    }
}

impl Dinov2 {
    /// The modulation vectors `[1, 2·hidden]` of layer `i` (norm1, norm2) for condition `cond` `[1, cond_dim]`.
    pub fn modulations(&self, st: &mut Stage, cond: &Tensor) -> Result<Vec<(Tensor, Tensor)>> {
        if cond.numel() != self.cfg.cond_dim {
            return Err(Error::shape(
                "dinov2",
                format!(
                    "condition {:?}, expected {} values",
                    cond.shape, self.cfg.cond_dim
                ),
            ));
        }
        let s = activation(st, &cond.reshape(&[1, self.cfg.cond_dim])?, Act::Silu)?;
        self.layers
            .iter()
            .map(|l| {
                Ok((
                    matmul(st, &s, &l.mod1_w, Some(&l.mod1_b), Act::None)?,
                    matmul(st, &s, &l.mod2_w, Some(&l.mod2_b), Act::None)?,
                ))
            })
            .collect()
    }

    /// One block on tokens `x` `[n, hidden]`.
    pub fn block(
        &self,
        st: &mut Stage,
        i: usize,
        x: &Tensor,
        mod1: &Tensor,
        mod2: &Tensor,
    ) -> Result<Tensor> {
        let l = self
            .layers
            .get(i)
            .ok_or_else(|| Error::shape("dinov2", format!("no layer {i}")))?;
        let norm = |w, b, m| PreNorm {
            affine: Affine { weight: w, bias: b },
            modulation: Some(m),
            eps: LN_EPS,
        };
        let x1 = AttentionBlock {
            norm: norm(&l.norm1_w, &l.norm1_b, mod1),
            proj: Projection::Qkv(Linear::new(&l.qkv_w, Some(&l.qkv_b))),
            out: Linear::new(&l.o_w, Some(&l.o_b)),
            inner: self.cfg.hidden,
            heads: self.cfg.heads,
            scale: 1.0 / (HEAD_DIM as f32).sqrt(),
        }
        .record(st, x)?;
        FeedForward {
            norm: norm(&l.norm2_w, &l.norm2_b, mod2),
            fc1: Linear::new(&l.fc1_w, Some(&l.fc1_b)),
            act: FfnAct::Gelu,
            fc2: Linear::new(&l.fc2_w, Some(&l.fc2_b)),
        }
        .record(st, &x1)
    }

    /// `image` `[1, 3, size, size]` (normalized), `cond` `[1, cond_dim]` → tokens `[1 + (size/14)², hidden]`.
    pub fn forward(&self, st: &mut Stage, image: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let d = self.cfg.hidden;
        if image.numel() != 3 * self.size * self.size {
            return Err(Error::shape(
                "dinov2",
                format!(
                    "image {:?}, expected [1, 3, {s}, {s}]",
                    image.shape,
                    s = self.size
                ),
            ));
        }
        let image = image.reshape(&[1, 3, self.size, self.size])?;
        let mods = self.modulations(st, cond)?;
        let patches = conv2d(st, &image, &self.patch_w, Some(&self.patch_b), PATCH, 0)?;
        let np = patches.numel() / d;
        let patches = add(st, &patches.reshape(&[np, d])?, &self.pos_patch)?;
        let mut x = st.alloc_f32(&[np + 1, d])?;
        st.copy(&self.cls_row, &rows_view(&x, 0, 1, d))?;
        st.copy(&patches, &rows_view(&x, 1, np, d))?;
        drop(patches);
        for (i, (m1, m2)) in mods.iter().enumerate() {
            x = self.block(st, i, &x, m1, m2)?;
        }
        layernorm(
            st,
            &x,
            LN_EPS,
            Some(Affine {
                weight: &self.ln_w,
                bias: &self.ln_b,
            }),
            None,
        )
    }
}

/// Linear weight `[o, i]` uniform in ±1/√i (PyTorch's default init range).
pub(crate) fn seeded_linear(rng: &mut crate::rng::Rng, o: usize, i: usize) -> Vec<f32> {
    let s = 1.0 / (i as f32).sqrt();
    rng.vec_uniform(o * i, -s, s)
}

/// Norm weight 1 + N(0, 0.1²).
pub(crate) fn seeded_norm(rng: &mut crate::rng::Rng, n: usize) -> Vec<f32> {
    rng.vec_normal(n, 0.1).iter().map(|v| v + 1.0).collect()
}

impl LayerWeights {
    /// Random weights at the fixture's scales (README §6: PyTorch-default linears with q/k ×2, norms near 1,
    /// LayerScale U(0.5, 1.5), modulation N(0, 0.1²)), for benches and tests without a checkpoint.
    pub fn seeded(cfg: &Dinov2Config, rng: &mut crate::rng::Rng) -> LayerWeights {
        let (d, m, c) = (cfg.hidden, cfg.mlp, cfg.cond_dim);
        let x2 = |v: Vec<f32>| v.into_iter().map(|x| 2.0 * x).collect::<Vec<_>>();
        LayerWeights {
            norm1_w: seeded_norm(rng, d),
            norm1_b: rng.vec_normal(d, 0.05),
            q_w: x2(seeded_linear(rng, d, d)),
            q_b: rng.vec_normal(d, 0.05),
            k_w: x2(seeded_linear(rng, d, d)),
            k_b: rng.vec_normal(d, 0.05),
            v_w: seeded_linear(rng, d, d),
            v_b: rng.vec_normal(d, 0.05),
            o_w: seeded_linear(rng, d, d),
            o_b: rng.vec_normal(d, 0.05),
            ls1: rng.vec_uniform(d, 0.5, 1.5),
            norm2_w: seeded_norm(rng, d),
            norm2_b: rng.vec_normal(d, 0.05),
            fc1_w: seeded_linear(rng, m, d),
            fc1_b: rng.vec_normal(m, 0.05),
            fc2_w: seeded_linear(rng, d, m),
            fc2_b: rng.vec_normal(d, 0.05),
            ls2: rng.vec_uniform(d, 0.5, 1.5),
            mod1_w: rng.vec_normal(2 * d * c, 0.1),
            mod1_b: rng.vec_normal(2 * d, 0.1),
            mod2_w: rng.vec_normal(2 * d * c, 0.1),
            mod2_b: rng.vec_normal(2 * d, 0.1),
        }
    }
}

impl Dinov2Weights {
    /// A whole random tokenizer of configuration `cfg` (see `LayerWeights::seeded`).
    pub fn seeded(cfg: Dinov2Config, rng: &mut crate::rng::Rng) -> Dinov2Weights {
        let d = cfg.hidden;
        Dinov2Weights {
            cfg,
            patch_w: seeded_linear(rng, d, 3 * PATCH * PATCH),
            patch_b: rng.vec_normal(d, 0.05),
            cls: rng.vec_normal(d, 0.5),
            pos: rng.vec_normal((1 + cfg.pos_grid * cfg.pos_grid) * d, 0.5),
            layers: (0..cfg.layers)
                .map(|_| LayerWeights::seeded(&cfg, rng))
                .collect(),
            ln_w: seeded_norm(rng, d),
            ln_b: rng.vec_normal(d, 0.05),
        }
    }
}
