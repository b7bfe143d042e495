//! TGS's point-cloud encoder `LocalPoolPointnet` (spec §6.3, §13 item 15): per point p = [xyz; feats] →
//! `fc_pos` → ResnetBlockFC 0 → for each further block, [net; Σ_planes scatter-max pooled at the point's cell] →
//! block → `fc_c` → per-cell scatter-mean onto the xy, xz, yz planes, `[3, c_dim, R, R]`.
//! ResnetBlockFC is pre-activation: shortcut(x) + fc_1(ReLU(fc_0(ReLU(x)))), the shortcut a Linear without bias
//! (identity when absent and in == out). Widths and block count come from the weights; the plane resolution R is
//! not in them (the caller passes the triplane embedding's size). Host weights with the CPU reference
//! (`PointEncoderWeights`) and the uploaded GPU module (`PointEncoder`); the cell kernels are `ops::scatter_pool`.

use crate::gpu::{Context, Stage, Tensor};
use crate::models::camera_embedder::shape2;
use crate::ops::elementwise::activation;
use crate::ops::matmul::{matmul, matmul_add, matmul_cpu, Act};
use crate::ops::scatter_pool::{
    cell_slots_cpu, plane_cells, plane_mean, plane_mean_cpu, pool_concat, pool_concat_cpu,
};
use crate::weights::VarBuilder;
use crate::{Error, Result};

/// A Linear's weight `[out, in]` and optional bias `[out]`.
#[derive(Clone)]
pub struct LinearWeights {
    pub out_dim: usize,
    pub in_dim: usize,
    pub w: Vec<f32>,
    pub b: Option<Vec<f32>>,
}

impl LinearWeights {
    fn load(vb: &VarBuilder, name: &str, bias: bool) -> Result<Self> {
        let (out_dim, in_dim) = shape2(vb, &format!("{name}.weight"))?;
        Ok(LinearWeights {
            out_dim,
            in_dim,
            w: vb.get_f32(&format!("{name}.weight"), &[out_dim, in_dim])?,
            b: if bias {
                Some(vb.get_f32(&format!("{name}.bias"), &[out_dim])?)
            } else {
                None
            },
        })
    }

    fn cpu(&self, x: &[f32], act: Act) -> Vec<f32> {
        let m = x.len() / self.in_dim;
        matmul_cpu(
            x,
            &self.w,
            self.b.as_deref(),
            m,
            self.out_dim,
            self.in_dim,
            act,
        )
    }

    fn upload(&self, ctx: &Context) -> Result<(Tensor, Option<Tensor>)> {
        Ok((
            ctx.upload_f32(&self.w, &[self.out_dim, self.in_dim])?,
            match &self.b {
                Some(b) => Some(ctx.upload_f32(b, &[self.out_dim])?),
                None => None,
            },
        ))
    }
}

/// `ResnetBlockFC`: fc_0 [h, in], fc_1 [out, h], shortcut [out, in] without bias (None = identity).
#[derive(Clone)]
pub struct ResnetBlockWeights {
    pub fc_0: LinearWeights,
    pub fc_1: LinearWeights,
    pub shortcut: Option<LinearWeights>,
}

impl ResnetBlockWeights {
    fn load(vb: &VarBuilder) -> Result<Self> {
        let fc_0 = LinearWeights::load(vb, "fc_0", true)?;
        let fc_1 = LinearWeights::load(vb, "fc_1", true)?;
        let bad = |name: &str, msg: String| Error::Weight {
            file: vb.file().path().display().to_string(),
            name: vb.name(name),
            msg,
        };
        if fc_1.in_dim != fc_0.out_dim {
            return Err(bad(
                "fc_1.weight",
                format!(
                    "input width {} does not match fc_0's output {}",
                    fc_1.in_dim, fc_0.out_dim
                ),
            ));
        }
        let shortcut = if vb.contains("shortcut.weight") {
            let s = LinearWeights::load(vb, "shortcut", false)?;
            if (s.out_dim, s.in_dim) != (fc_1.out_dim, fc_0.in_dim) {
                return Err(bad(
                    "shortcut.weight",
                    format!(
                        "expected shape [{}, {}], found [{}, {}]",
                        fc_1.out_dim, fc_0.in_dim, s.out_dim, s.in_dim
                    ),
                ));
            }
            Some(s)
        } else if fc_0.in_dim == fc_1.out_dim {
            None
        } else {
            return Err(bad(
                "shortcut.weight",
                format!(
                    "missing, and the block maps {} to {} channels",
                    fc_0.in_dim, fc_1.out_dim
                ),
            ));
        };
        Ok(ResnetBlockWeights {
            fc_0,
            fc_1,
            shortcut,
        })
    }

    pub fn in_dim(&self) -> usize {
        self.fc_0.in_dim
    }
    pub fn out_dim(&self) -> usize {
        self.fc_1.out_dim
    }

    fn cpu(&self, x: &[f32]) -> Vec<f32> {
        let a: Vec<f32> = x.iter().map(|v| v.max(0.0)).collect();
        let h = self.fc_0.cpu(&a, Act::Relu);
        let d = self.fc_1.cpu(&h, Act::None);
        let s = match &self.shortcut {
            Some(s) => s.cpu(x, Act::None),
            None => x.to_vec(),
        };
        s.iter().zip(&d).map(|(a, b)| a + b).collect()
    }
}

/// Host copy of the encoder weights (PyTorch layouts).
#[derive(Clone)]
pub struct PointEncoderWeights {
    /// fc_pos [2·hidden, 3 + F], whole (CPU reference) …
    pub fc_pos: LinearWeights,
    pub blocks: Vec<ResnetBlockWeights>,
    pub fc_c: LinearWeights,
}

impl PointEncoderWeights {
    /// Load from `vb` at `point_encoder`; the block count is the number of `blocks.{i}` present.
    pub fn load(vb: &VarBuilder) -> Result<Self> {
        let fc_pos = LinearWeights::load(vb, "fc_pos", true)?;
        let bad = |name: String, msg: String| Error::Weight {
            file: vb.file().path().display().to_string(),
            name: vb.name(&name),
            msg,
        };
        if fc_pos.in_dim < 3 {
            return Err(bad(
                "fc_pos.weight".into(),
                format!("input width {} is under the 3 coordinates", fc_pos.in_dim),
            ));
        }
        let mut blocks: Vec<ResnetBlockWeights> = Vec::new();
        while vb.contains(&format!("blocks.{}.fc_0.weight", blocks.len())) {
            let i = blocks.len();
            let b = ResnetBlockWeights::load(&vb.pp(format!("blocks.{i}")))?;
            // Block 0 reads fc_pos's output; later blocks read [net; pooled], twice the previous output.
            let want = match blocks.last() {
                None => fc_pos.out_dim,
                Some(p) => 2 * p.out_dim(),
            };
            if b.in_dim() != want {
                return Err(bad(
                    format!("blocks.{i}.fc_0.weight"),
                    format!("input width {}, expected {want}", b.in_dim()),
                ));
            }
            blocks.push(b);
        }
        if blocks.is_empty() {
            return Err(bad("blocks.0.fc_0.weight".into(), "missing".into()));
        }
        let fc_c = LinearWeights::load(vb, "fc_c", true)?;
        let last = blocks.last().map(|b| b.out_dim()).unwrap_or(0);
        if fc_c.in_dim != last {
            return Err(bad(
                "fc_c.weight".into(),
                format!(
                    "input width {}, expected the last block's {last}",
                    fc_c.in_dim
                ),
            ));
        }
        Ok(PointEncoderWeights {
            fc_pos,
            blocks,
            fc_c,
        })
    }

    /// F: per-point feature width, xyz excluded.
    pub fn feat_dim(&self) -> usize {
        self.fc_pos.in_dim - 3
    }
    pub fn c_dim(&self) -> usize {
        self.fc_c.out_dim
    }

    /// CPU reference: points [N, 3], feats [N, F] → planes [3, c_dim, R, R] ([plane xy/xz/yz, channel, row, col]).
    pub fn forward_cpu(&self, points: &[f32], feats: &[f32], res: usize) -> Vec<f32> {
        let n = points.len() / 3;
        let f = self.feat_dim();
        assert_eq!(feats.len(), n * f, "feats must be [N, {f}]");
        let mut p = Vec::with_capacity(n * (3 + f));
        for i in 0..n {
            p.extend_from_slice(&points[3 * i..3 * i + 3]);
            p.extend_from_slice(&feats[i * f..(i + 1) * f]);
        }
        let slots = cell_slots_cpu(points, res);
        let mut net = self.fc_pos.cpu(&p, Act::None);
        net = self.blocks[0].cpu(&net);
        for b in &self.blocks[1..] {
            let c = net.len() / n;
            net = b.cpu(&pool_concat_cpu(&slots, &net, c, res));
        }
        let c = self.fc_c.cpu(&net, Act::None);
        plane_mean_cpu(&slots, &c, self.c_dim(), res)
    }

    pub fn upload(&self, ctx: &Context) -> Result<PointEncoder> {
        let (o, f) = (self.fc_pos.out_dim, self.feat_dim());
        // fc_pos split into its xyz and feature column blocks, so no [xyz; feats] concat is needed.
        let col = |lo: usize, hi: usize| -> Vec<f32> {
            (0..o)
                .flat_map(|r| self.fc_pos.w[r * (3 + f) + lo..r * (3 + f) + hi].to_vec())
                .collect()
        };
        let pos_xyz = ctx.upload_f32(&col(0, 3), &[o, 3])?;
        let pos_feat = if f > 0 {
            Some(ctx.upload_f32(&col(3, 3 + f), &[o, f])?)
        } else {
            None
        };
        let pos_b = ctx.upload_f32(self.fc_pos.b.as_deref().unwrap_or(&[]), &[o])?;
        let mut blocks = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            blocks.push(GpuBlock {
                fc_0: b.fc_0.upload(ctx)?,
                fc_1: b.fc_1.upload(ctx)?,
                shortcut: match &b.shortcut {
                    Some(s) => Some(s.upload(ctx)?.0),
                    None => None,
                },
                out_dim: b.out_dim(),
            });
        }
        Ok(PointEncoder {
            feat_dim: f,
            c_dim: self.c_dim(),
            pos_xyz,
            pos_feat,
            pos_b,
            blocks,
            fc_c: self.fc_c.upload(ctx)?,
        })
    }
}

struct GpuBlock {
    fc_0: (Tensor, Option<Tensor>),
    fc_1: (Tensor, Option<Tensor>),
    shortcut: Option<Tensor>,
    out_dim: usize,
}

impl GpuBlock {
    fn forward(&self, st: &mut Stage, x: &Tensor) -> Result<Tensor> {
        let a = activation(st, x, Act::Relu)?;
        let h = matmul(st, &a, &self.fc_0.0, self.fc_0.1.as_ref(), Act::Relu)?;
        // s + fc_1(h), the shortcut s (or x) added in fc_1's epilogue.
        let s = match &self.shortcut {
            Some(w) => Some(matmul(st, x, w, None, Act::None)?),
            None => None,
        };
        matmul_add(
            st,
            &h,
            &self.fc_1.0,
            self.fc_1.1.as_ref(),
            Act::None,
            s.as_ref().unwrap_or(x),
        )
    }
}

/// The encoder on the GPU.
pub struct PointEncoder {
    pub feat_dim: usize,
    pub c_dim: usize,
    pos_xyz: Tensor,
    pos_feat: Option<Tensor>,
    pos_b: Tensor,
    blocks: Vec<GpuBlock>,
    fc_c: (Tensor, Option<Tensor>),
}

impl PointEncoder {
    /// points \[N,3\], feats \[N,F\] → planes \[3, c_dim, R, R\] (the golden `planes_encoded` layout).
    pub fn forward(
        &self,
        st: &mut Stage,
        points: &Tensor,
        feats: &Tensor,
        res: usize,
    ) -> Result<Tensor> {
        let n = points.numel() / 3;
        if points.numel() != n * 3 || n == 0 {
            return Err(Error::shape(
                "point_encoder",
                format!("points {:?}, expected [N ≥ 1, 3]", points.shape),
            ));
        }
        if feats.numel() != n * self.feat_dim {
            return Err(Error::shape(
                "point_encoder",
                format!("feats {:?}, expected [{n}, {}]", feats.shape, self.feat_dim),
            ));
        }
        let cells = plane_cells(st, points, res)?;
        let xyz = points.reshape(&[n, 3])?;
        let mut net = match &self.pos_feat {
            Some(wf) => {
                let f = feats.reshape(&[n, self.feat_dim])?;
                let a = matmul(st, &f, wf, Some(&self.pos_b), Act::None)?;
                matmul_add(st, &xyz, &self.pos_xyz, None, Act::None, &a)?
            }
            None => matmul(st, &xyz, &self.pos_xyz, Some(&self.pos_b), Act::None)?,
        };
        net = self.blocks[0].forward(st, &net)?;
        for i in 1..self.blocks.len() {
            let c = self.blocks[i - 1].out_dim;
            let x = pool_concat(st, &cells, &net, c)?;
            net = self.blocks[i].forward(st, &x)?;
        }
        let c = matmul(st, &net, &self.fc_c.0, self.fc_c.1.as_ref(), Act::None)?;
        plane_mean(st, &cells, &c, self.c_dim)
    }
}
