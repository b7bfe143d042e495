//! Reconstruction part 1 for one image, recorded as one stage with no readback until the points come out:
//! condition camera vectors → both camera embedders → the point generator's DINOv2 (HF `dinov2-base` backbone,
//! modulations from the TGS checkpoint) and, when the checkpoint has it, the main DINOv2 (`image_tokenizer.*`) →
//! the point generator → 2048×3 coarse points (spec §0–§4). Weights are uploaded once; the per-image inputs are
//! written into persistent tensors, so repeated runs allocate nothing.

use crate::gpu::{Context, Stage, Tensor};
use crate::models::camera_embedder::{CameraEmbedder, CameraEmbedderWeights};
use crate::models::dinov2::{Dinov2, Dinov2Weights, ModulationSource};
use crate::models::point_generator::{PointGenerator, PointGeneratorWeights};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::CondImage;
use crate::weights::{SafeTensors, VarBuilder};
use crate::{Error, Result};

/// Host weights of everything up to the coarse points.
pub struct CoarseWeights {
    pub cam_pg: CameraEmbedderWeights,
    pub cam_main: Option<CameraEmbedderWeights>,
    pub dino_pg: Dinov2Weights,
    pub dino_main: Option<Dinov2Weights>,
    pub pg: PointGeneratorWeights,
}

impl CoarseWeights {
    /// `tgs`: the converted TGS checkpoint (its `state_dict` names); `dinov2_pg`: `facebook/dinov2-base` (HF names).
    /// The main tokenizer is loaded when the checkpoint holds `image_tokenizer.model.*`.
    pub fn load(tgs: &SafeTensors, dinov2_pg: &SafeTensors) -> Result<CoarseWeights> {
        let t = VarBuilder::new(tgs);
        let pg_mods = ModulationSource {
            mods: Some(t.pp("pointcloud_generator.image_tokenizer.modulations")),
        };
        let dino_pg = Dinov2Weights::load(&VarBuilder::new(dinov2_pg), &pg_mods)?;
        let main_bb = t.pp("image_tokenizer.model");
        let (dino_main, cam_main) = if main_bb.contains("embeddings.cls_token") {
            let mods = ModulationSource {
                mods: Some(t.pp("image_tokenizer.modulations")),
            };
            (
                Some(Dinov2Weights::load(&main_bb, &mods)?),
                Some(CameraEmbedderWeights::load(&t.pp("camera_embedder"))?),
            )
        } else {
            (None, None)
        };
        let cam_pg = CameraEmbedderWeights::load(&t.pp("pointcloud_generator.camera_embedder"))?;
        let pg = PointGeneratorWeights::load(&t.pp("pointcloud_generator"))?;
        if cam_pg.dim_out != dino_pg.cfg.cond_dim || dino_pg.cfg.hidden != pg.backbone.cfg.cross_dim
        {
            return Err(Error::Weight {
                file: tgs.path().display().to_string(),
                name: "pointcloud_generator.*".into(),
                msg: format!(
                    "widths disagree: camera embedding {}, DINOv2 condition {} and width {}, point cross-attention {}",
                    cam_pg.dim_out, dino_pg.cfg.cond_dim, dino_pg.cfg.hidden, pg.backbone.cfg.cross_dim
                ),
            });
        }
        Ok(CoarseWeights {
            cam_pg,
            cam_main,
            dino_pg,
            dino_main,
            pg,
        })
    }

    /// Upload for `size`×`size` condition images.
    pub fn upload(&self, ctx: &Context, size: usize) -> Result<Coarse> {
        let main = match (&self.dino_main, &self.cam_main) {
            (Some(d), Some(c)) => Some((c.upload(ctx)?, d.upload(ctx, size)?)),
            _ => None,
        };
        Ok(Coarse {
            size,
            cam_pg: self.cam_pg.upload(ctx)?,
            dino_pg: self.dino_pg.upload(ctx, size)?,
            main,
            pg: self.pg.upload(ctx)?,
            inputs: CoarseInputs::new(ctx, size)?,
        })
    }
}

/// One image's persistent inputs (the condition image and both camera vectors). A model keeps one set; a caller
/// that records several images into one submission gives each its own set (`queue.write_buffer` lands before the
/// whole submission, so one set would leave every forward reading the last image).
pub struct CoarseInputs {
    size: usize,
    image_in: Tensor,
    cam_pg_in: Tensor,
    cam_main_in: Tensor,
}

impl CoarseInputs {
    /// A zeroed set for `size`×`size` condition images.
    pub fn new(ctx: &Context, size: usize) -> Result<CoarseInputs> {
        Ok(CoarseInputs {
            size,
            image_in: ctx.upload_f32(&vec![0f32; 3 * size * size], &[1, 3, size, size])?,
            cam_pg_in: ctx.upload_f32(&[0f32; 25], &[1, 25])?,
            cam_main_in: ctx.upload_f32(&[0f32; 25], &[1, 25])?,
        })
    }
}

/// The uploaded networks and their persistent inputs.
pub struct Coarse {
    pub size: usize,
    cam_pg: CameraEmbedder,
    dino_pg: Dinov2,
    main: Option<(CameraEmbedder, Dinov2)>,
    pg: PointGenerator,
    /// The set [`Coarse::write_inputs`] and [`Coarse::forward`] use.
    inputs: CoarseInputs,
}

/// GPU results of one run (download what is needed).
pub struct CoarseOutput {
    /// `[2048, 3]`
    pub points: Tensor,
    /// `[325, hidden]` tokens of the point generator's DINOv2 (T_pg).
    pub tokens_pg: Tensor,
    /// `[325, hidden]` main tokens (T_main), when the checkpoint has the main tokenizer.
    pub tokens_main: Option<Tensor>,
}

impl Coarse {
    /// Record and submit one image; nothing is read back.
    pub fn run(
        &self,
        ctx: &Context,
        image: &CondImage,
        camera: &CondCamera,
    ) -> Result<CoarseOutput> {
        self.write_inputs(ctx, image, camera)?;
        ctx.run("tgs coarse", |st| self.forward(st))
    }

    /// Queue the per-image inputs (image, both camera vectors) for the next submission.
    pub fn write_inputs(
        &self,
        ctx: &Context,
        image: &CondImage,
        camera: &CondCamera,
    ) -> Result<()> {
        self.write_inputs_for(ctx, image, camera, true)
    }

    /// [`Coarse::write_inputs`], with the main tokenizer's camera vector only when `main` (a frame that records
    /// only the point branch never reads it).
    pub fn write_inputs_for(
        &self,
        ctx: &Context,
        image: &CondImage,
        camera: &CondCamera,
        main: bool,
    ) -> Result<()> {
        self.write_inputs_into(ctx, &self.inputs, image, camera, main)
    }

    /// [`Coarse::write_inputs_for`] into the set `inp`.
    pub fn write_inputs_into(
        &self,
        ctx: &Context,
        inp: &CoarseInputs,
        image: &CondImage,
        camera: &CondCamera,
        main: bool,
    ) -> Result<()> {
        if image.size != self.size || camera.size != self.size || inp.size != self.size {
            return Err(Error::input(format!(
                "image {}×{} / camera for {} px, the networks were set up for {}",
                image.size, image.size, camera.size, self.size
            )));
        }
        ctx.write(&inp.image_in, &image.normalized)?;
        ctx.write(&inp.cam_pg_in, &camera.vec_pg())?;
        if main {
            ctx.write(&inp.cam_main_in, &camera.vec_main())?;
        }
        Ok(())
    }

    /// Record the coarse stage from the inputs last written by [`Coarse::write_inputs`].
    pub fn forward(&self, st: &mut Stage) -> Result<CoarseOutput> {
        self.forward_for(st, true)
    }

    /// [`Coarse::forward`]; the main tokenizer (camera embedder + DINOv2) is recorded only when `main`: the coarse
    /// points depend on the point generator's tokens alone.
    pub fn forward_for(&self, st: &mut Stage, main: bool) -> Result<CoarseOutput> {
        self.forward_from(st, &self.inputs, main)
    }

    /// [`Coarse::forward_for`] reading the set `inp`.
    pub fn forward_from(
        &self,
        st: &mut Stage,
        inp: &CoarseInputs,
        main: bool,
    ) -> Result<CoarseOutput> {
        let c_pg = self.cam_pg.forward(st, &inp.cam_pg_in)?;
        let tokens_pg = self.dino_pg.forward(st, &inp.image_in, &c_pg)?;
        let tokens_main = match self.main.as_ref().filter(|_| main) {
            Some((cam, dino)) => {
                let c = cam.forward(st, &inp.cam_main_in)?;
                Some(dino.forward(st, &inp.image_in, &c)?)
            }
            None => None,
        };
        let points = self.pg.forward(st, &tokens_pg)?;
        Ok(CoarseOutput {
            points,
            tokens_pg,
            tokens_main,
        })
    }
}
