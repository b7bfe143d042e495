//! TGS's camera embedder (spec §2): Linear 25→H, SiLU, Linear H→D (`layers.0`, `layers.2`), turning a 25-number
//! condition-camera vector into the modulation condition of a DINOv2. Widths come from the weights. Host weights
//! (`CameraEmbedderWeights`, with the CPU reference) and the uploaded GPU module (`CameraEmbedder`).

use crate::gpu::{Context, Stage, Tensor};
use crate::ops::matmul::{matmul, matmul_cpu, Act};
use crate::weights::VarBuilder;
use crate::{Error, Result};

/// Host copy of the weights (PyTorch layouts).
#[derive(Clone)]
pub struct CameraEmbedderWeights {
    pub dim_in: usize,
    pub hidden: usize,
    pub dim_out: usize,
    pub w0: Vec<f32>,
    pub b0: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
}

/// Shape of a 2-D weight, with an error naming it when it is not 2-D.
pub(crate) fn shape2(vb: &VarBuilder, name: &str) -> Result<(usize, usize)> {
    let s = vb.shape(name)?;
    if s.len() != 2 {
        return Err(Error::Weight {
            file: vb.file().path().display().to_string(),
            name: vb.name(name),
            msg: format!("expected a 2-D weight, found shape {s:?}"),
        });
    }
    Ok((s[0], s[1]))
}

impl CameraEmbedderWeights {
    /// Load from `vb` (e.g. prefix `camera_embedder` or `pointcloud_generator.camera_embedder`).
    pub fn load(vb: &VarBuilder) -> Result<Self> {
        let (hidden, dim_in) = shape2(vb, "layers.0.weight")?;
        let (dim_out, _) = shape2(vb, "layers.2.weight")?;
        Ok(CameraEmbedderWeights {
            dim_in,
            hidden,
            dim_out,
            w0: vb.get_f32("layers.0.weight", &[hidden, dim_in])?,
            b0: vb.get_f32("layers.0.bias", &[hidden])?,
            w2: vb.get_f32("layers.2.weight", &[dim_out, hidden])?,
            b2: vb.get_f32("layers.2.bias", &[dim_out])?,
        })
    }

    /// CPU reference: `cam` is `[dim_in]`, the result `[dim_out]`.
    pub fn forward_cpu(&self, cam: &[f32]) -> Vec<f32> {
        let h = matmul_cpu(
            cam,
            &self.w0,
            Some(&self.b0),
            1,
            self.hidden,
            self.dim_in,
            Act::Silu,
        );
        matmul_cpu(
            &h,
            &self.w2,
            Some(&self.b2),
            1,
            self.dim_out,
            self.hidden,
            Act::None,
        )
    }

    pub fn upload(&self, ctx: &Context) -> Result<CameraEmbedder> {
        Ok(CameraEmbedder {
            dim_in: self.dim_in,
            dim_out: self.dim_out,
            w0: ctx.upload_f32(&self.w0, &[self.hidden, self.dim_in])?,
            b0: ctx.upload_f32(&self.b0, &[self.hidden])?,
            w2: ctx.upload_f32(&self.w2, &[self.dim_out, self.hidden])?,
            b2: ctx.upload_f32(&self.b2, &[self.dim_out])?,
        })
    }
}

/// The embedder on the GPU.
pub struct CameraEmbedder {
    pub dim_in: usize,
    pub dim_out: usize,
    w0: Tensor,
    b0: Tensor,
    w2: Tensor,
    b2: Tensor,
}

impl CameraEmbedder {
    /// `cam` `[1, dim_in]` → `[1, dim_out]`.
    pub fn forward(&self, st: &mut Stage, cam: &Tensor) -> Result<Tensor> {
        if cam.numel() != self.dim_in {
            return Err(Error::shape(
                "camera_embedder",
                format!("camera vector {:?}, expected {}", cam.shape, self.dim_in),
            ));
        }
        let cam = cam.reshape(&[1, self.dim_in])?;
        let h = matmul(st, &cam, &self.w0, Some(&self.b0), Act::Silu)?;
        matmul(st, &h, &self.w2, Some(&self.b2), Act::None)
    }
}
