//! The whole TGS forward for one image (spec §0–§9), recorded into one stage with no readback: the coarse stage
//! (camera embedders, both DINOv2s, point generator) → SPD++ stage 0 (image condition from projecting the coarse
//! points into the reduced T_pg token map with the OpenCV pose) → SPD++ stage 1 (zero condition, spec §5.3) →
//! projection of the dense points into the feature image → LocalPoolPointnet → triplane transformer + upsampler →
//! Gaussian decoder. Every width, depth and count comes from the weights; the loader checks that the stages agree
//! with each other before anything is uploaded.

use crate::gpu::{Context, Stage, Tensor};
use crate::models::gaussian_decoder::{GaussianDecoder, GaussianDecoderWeights, Gaussians};
use crate::models::point_encoder::{PointEncoder, PointEncoderWeights};
use crate::models::snowflake::{Snowflake, SnowflakeWeights};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::coarse::{Coarse, CoarseInputs, CoarseWeights};
use crate::models::tgs::image::CondImage;
use crate::models::tgs::image_feature::{image_planes, ProjectionCamera};
use crate::models::triplane::{Triplane, TriplaneWeights};
use crate::ops::point_raster::point_raster;
use crate::ops::project_features::{project_features, IMAGE_PLANES};
use crate::weights::{SafeTensors, VarBuilder};
use crate::{Error, Result};

/// Prefix of the SPD++ decoder in the checkpoint.
pub const SPD_PREFIX: &str = "pointcloud_generator.pointcloud_upsampling.decoder";

/// Host weights of the whole model.
pub struct TgsWeights {
    pub coarse: CoarseWeights,
    pub spd: SnowflakeWeights,
    pub encoder: PointEncoderWeights,
    pub triplane: TriplaneWeights,
    pub decoder: GaussianDecoderWeights,
}

fn mismatch(file: &SafeTensors, name: &str, msg: String) -> Error {
    Error::Weight {
        file: file.path().display().to_string(),
        name: name.into(),
        msg,
    }
}

impl TgsWeights {
    /// `tgs`: the converted checkpoint; `dinov2_pg`: `facebook/dinov2-base` (HF names). A missing tensor is an
    /// error naming it and its stage.
    pub fn load(tgs: &SafeTensors, dinov2_pg: &SafeTensors) -> Result<TgsWeights> {
        let t = VarBuilder::new(tgs);
        let stage = |what: &'static str| {
            move |e: Error| match e {
                Error::Weight { file, name, msg } => Error::Weight {
                    file,
                    name,
                    msg: format!("{msg} (stage: {what})"),
                },
                other => other,
            }
        };
        // Which file is which, before any stage blames the other one for a tensor it lacks.
        for (file, name, what) in [
            (
                tgs,
                "pointcloud_generator.tokenizer.pcl_embeddings.weight",
                "a TGS checkpoint (`--weights`)",
            ),
            (
                dinov2_pg,
                "embeddings.patch_embeddings.projection.weight",
                "facebook/dinov2-base weights (`--dinov2`)",
            ),
        ] {
            if !file.contains(name) {
                return Err(mismatch(
                    file,
                    name,
                    format!(
                        "missing: this file is not {what} ({} tensors, e.g. `{}`)",
                        file.len(),
                        file.names().next().unwrap_or("none")
                    ),
                ));
            }
        }
        let coarse = CoarseWeights::load(tgs, dinov2_pg).map_err(stage("coarse points"))?;
        let Some(main) = coarse.dino_main.as_ref() else {
            return Err(mismatch(
                tgs,
                "image_tokenizer.model.embeddings.cls_token",
                "the main DINOv2 tokenizer is missing: this is not a full TGS checkpoint (stage: image tokenizer)"
                    .into(),
            ));
        };
        let spd = SnowflakeWeights::load(&t.pp(SPD_PREFIX)).map_err(stage("SPD++ upsampler"))?;
        let encoder =
            PointEncoderWeights::load(&t.pp("point_encoder")).map_err(stage("point encoder"))?;
        let triplane = TriplaneWeights::load(&t).map_err(stage("triplane transformer"))?;
        let decoder =
            GaussianDecoderWeights::load(&t.pp("renderer")).map_err(stage("Gaussian decoder"))?;
        // The stages must agree with each other (a mixed-up or truncated checkpoint fails here, not mid-forward).
        let c_main = main.cfg.hidden;
        let feat = IMAGE_PLANES + c_main;
        if encoder.feat_dim() != feat {
            return Err(mismatch(
                tgs,
                "point_encoder.fc_pos.weight",
                format!(
                    "encoder takes {} features per point, the feature image has {feat} (3 rgb + {c_main} DINOv2 + mask + dist)",
                    encoder.feat_dim()
                ),
            ));
        }
        if decoder.feat_dim() != feat {
            return Err(mismatch(
                tgs,
                "renderer.mlp_net.layers.0.weight",
                format!(
                    "decoder takes {} projected features per point, the feature image has {feat}",
                    decoder.feat_dim()
                ),
            ));
        }
        if triplane.channels() != encoder.c_dim() {
            return Err(mismatch(
                tgs,
                "tokenizer.embeddings",
                format!(
                    "triplane has {} channels, the point encoder writes {}",
                    triplane.channels(),
                    encoder.c_dim()
                ),
            ));
        }
        Ok(TgsWeights {
            coarse,
            spd,
            encoder,
            triplane,
            decoder,
        })
    }

    /// Points of the dense cloud: the coarse points times every SPD++ up factor.
    pub fn dense_points(&self) -> usize {
        self.coarse.pg.points * self.spd.up_factors().iter().product::<usize>()
    }

    /// Upload every weight once, for `size`×`size` condition images.
    pub fn upload(&self, ctx: &Context, size: usize) -> Result<Tgs> {
        Ok(Tgs {
            size,
            plane_res: self.triplane.res(),
            coarse: self.coarse.upload(ctx, size)?,
            spd: self.spd.upload(ctx)?,
            encoder: self.encoder.upload(ctx)?,
            triplane: self.triplane.upload(ctx)?,
            decoder: self.decoder.upload(ctx)?,
            inputs: TgsInputs::new(ctx, size)?,
        })
    }
}

/// One image's persistent inputs: the coarse stage's (condition image, camera vectors), the five feature planes
/// and the projection camera. [`Tgs`] keeps one set for [`Tgs::write_inputs`] / [`Tgs::forward`]; recording
/// several images into one submission needs one set per image ([`Tgs::new_inputs`], [`Tgs::write_inputs_into`],
/// [`Tgs::forward_points_from`]), because every `queue.write_buffer` lands before the whole submission.
pub struct TgsInputs {
    coarse: CoarseInputs,
    /// `[5, S, S]` rgb, mask, distance transform of the image.
    planes_in: Tensor,
    camera: std::cell::Cell<ProjectionCamera>,
}

impl TgsInputs {
    fn new(ctx: &Context, size: usize) -> Result<TgsInputs> {
        Ok(TgsInputs {
            coarse: CoarseInputs::new(ctx, size)?,
            planes_in: ctx.upload_f32(
                &vec![0f32; IMAGE_PLANES * size * size],
                &[IMAGE_PLANES, size, size],
            )?,
            camera: std::cell::Cell::new(ProjectionCamera::from_cond(&CondCamera {
                size,
                ..CondCamera::default()
            })),
        })
    }
}

/// The uploaded model and its persistent per-image inputs.
pub struct Tgs {
    pub size: usize,
    plane_res: usize,
    coarse: Coarse,
    spd: Snowflake,
    encoder: PointEncoder,
    triplane: Triplane,
    decoder: GaussianDecoder,
    /// The set the single-image methods write and read.
    inputs: TgsInputs,
}

/// What one forward records: the grasps read the dense cloud alone, which depends on the point branch only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Record {
    /// The point branch: the point generator's camera embedder and DINOv2, the point generator and SPD++ (the
    /// dense cloud). No main tokenizer, projection, point encoder, triplane or Gaussian decoder is recorded, and
    /// the feature planes (with their CPU distance transform) are not computed.
    Points,
    /// The whole forward to the 3D Gaussians.
    Whole,
}

/// The point branch's outputs, on the GPU.
pub struct TgsPoints {
    /// `[P0, 3]` coarse points.
    pub points_coarse: Tensor,
    /// SPD++ outputs, `[P0·r0, 3]`, `[P0·r0·r1, 3]`, ….
    pub points_up: Vec<Tensor>,
    /// kNN indices per SPD++ stage, `[N_s, 16]`, rows ascending by distance.
    pub knn: Vec<Tensor>,
    /// `[S·S]` i32 winners of the stage-0 projection and `[P0]` source pixels.
    pub spd0_pix_to_point: Tensor,
    pub spd0_src_pixel: Tensor,
}

impl TgsPoints {
    /// The dense point cloud (`[N, 3]`).
    pub fn points(&self) -> &Tensor {
        self.points_up.last().unwrap_or(&self.points_coarse)
    }
}

/// Every stage output of one forward, on the GPU (download what is needed).
pub struct TgsOutput {
    /// `[P0, 3]` coarse points.
    pub points_coarse: Tensor,
    /// SPD++ outputs, `[P0·r0, 3]`, `[P0·r0·r1, 3]`, ….
    pub points_up: Vec<Tensor>,
    /// kNN indices per SPD++ stage, `[N_s, 16]`, rows ascending by distance.
    pub knn: Vec<Tensor>,
    /// `[S·S]` i32 winners of the stage-0 projection and `[P0]` source pixels.
    pub spd0_pix_to_point: Tensor,
    pub spd0_src_pixel: Tensor,
    /// `[S·S]` winners of the main projection and `[N]` source pixels.
    pub main_pix_to_point: Tensor,
    pub proj_src_pixel: Tensor,
    /// `[N, 3 + C + 2]` projected features.
    pub proj_feats: Tensor,
    /// `[3, C, R, R]`
    pub planes_encoded: Tensor,
    /// `[3, C, R, R]`
    pub triplane_backbone_out: Tensor,
    /// `[3, 80, 2R, 2R]`
    pub triplane_up: Tensor,
    pub gaussians: Gaussians,
}

impl TgsOutput {
    /// The dense point cloud the Gaussians sit on (`[N, 3]`).
    pub fn points(&self) -> &Tensor {
        self.points_up.last().unwrap_or(&self.points_coarse)
    }
}

impl Tgs {
    /// Queue one image and its camera for the next whole forward (the only host → GPU traffic of a frame).
    pub fn write_inputs(
        &self,
        ctx: &Context,
        image: &CondImage,
        camera: &CondCamera,
    ) -> Result<()> {
        self.write_inputs_for(ctx, image, camera, Record::Whole)
    }

    /// Queue what a forward of kind `record` reads: for [`Record::Points`] the image and the point generator's
    /// camera vector, without the five feature planes (and so without their distance transform).
    pub fn write_inputs_for(
        &self,
        ctx: &Context,
        image: &CondImage,
        camera: &CondCamera,
        record: Record,
    ) -> Result<()> {
        self.write_inputs_into(ctx, &self.inputs, image, camera, record)
    }

    /// A fresh input set for this model (zeroed; several images recorded into one submission need one each).
    pub fn new_inputs(&self, ctx: &Context) -> Result<TgsInputs> {
        TgsInputs::new(ctx, self.size)
    }

    /// [`Tgs::write_inputs_for`] into the set `inp`.
    pub fn write_inputs_into(
        &self,
        ctx: &Context,
        inp: &TgsInputs,
        image: &CondImage,
        camera: &CondCamera,
        record: Record,
    ) -> Result<()> {
        if image.size != self.size {
            return Err(Error::input(format!(
                "image is {}×{}, the model was set up for {}",
                image.size, image.size, self.size
            )));
        }
        if !image.mask.iter().any(|&a| a > 0.5) {
            return Err(Error::input(
                "the image has no foreground: every pixel's alpha is ≤ 0.5 (TGS needs the object on a transparent \
                 background, or an RGB image taken as opaque)",
            ));
        }
        let whole = record == Record::Whole;
        self.coarse
            .write_inputs_into(ctx, &inp.coarse, image, camera, whole)?;
        if whole {
            ctx.write(&inp.planes_in, &image_planes(image))?;
        }
        inp.camera.set(ProjectionCamera::from_cond(camera));
        Ok(())
    }

    /// Record the whole forward from the last written inputs into `st`.
    pub fn forward(&self, st: &mut Stage) -> Result<TgsOutput> {
        self.forward_steps(&mut Steps::One(st), &self.inputs)
    }

    /// [`Tgs::forward`] reading the set `inp` (written by [`Tgs::write_inputs_into`]).
    pub fn forward_from(&self, st: &mut Stage, inp: &TgsInputs) -> Result<TgsOutput> {
        self.forward_steps(&mut Steps::One(st), inp)
    }

    /// [`Tgs::forward_points`] reading the set `inp`.
    pub fn forward_points_from(&self, st: &mut Stage, inp: &TgsInputs) -> Result<TgsPoints> {
        Ok(self.points_steps(&mut Steps::One(st), inp, false)?.0)
    }

    /// Record the point branch alone from the last written inputs into `st`: the same dispatches, in the same
    /// order, as the whole forward's first part, so the dense cloud is bit for bit the one [`Tgs::forward`] gives.
    pub fn forward_points(&self, st: &mut Stage) -> Result<TgsPoints> {
        Ok(self
            .points_steps(&mut Steps::One(st), &self.inputs, false)?
            .0)
    }

    /// The forward with each stage submitted on its own and waited for: the per-stage wall times of `tg-gpu bench
    /// reconstruct` (the product path is [`Tgs::forward`], one submission).
    pub fn forward_timed(&self, ctx: &Context) -> Result<(TgsOutput, Vec<(&'static str, f64)>)> {
        let mut steps = Steps::Split(ctx, Vec::new());
        let out = self.forward_steps(&mut steps, &self.inputs)?;
        match steps {
            Steps::Split(_, times) => Ok((out, times)),
            Steps::One(_) => unreachable!("constructed as Split"),
        }
    }

    /// The point branch; with `main`, the main tokenizer's tokens too (recorded inside the coarse step, where the
    /// whole forward has always recorded them).
    fn points_steps(
        &self,
        steps: &mut Steps,
        inp: &TgsInputs,
        main: bool,
    ) -> Result<(TgsPoints, Option<Tensor>, usize)> {
        let size = self.size;
        let cam = inp.camera.get();
        let name = if main {
            "coarse (DINOv2 ×2 + point generator)"
        } else {
            "coarse (point-generator DINOv2 + point generator)"
        };
        let coarse = steps.step(name, |st| self.coarse.forward_from(st, &inp.coarse, main))?;
        let grid = ((coarse.tokens_pg.shape[0] - 1) as f64).sqrt().round() as usize;

        // SPD++: stage 0 is conditioned on the reduced T_pg tokens at each coarse point's pixel; later stages see the
        // all-zero condition the official code's double c2w flip produces (spec §5.3).
        let (spd0_pix_to_point, spd0_src_pixel, cond0) = steps.step("spd++ condition", |st| {
            let feat_cond = self.spd.feat_cond(st, &coarse.tokens_pg)?;
            let (pix, src) = point_raster(st, &coarse.points, &cam.raster(), size)?;
            let cond = project_features(st, &src, &feat_cond, grid, size, None)?;
            Ok((pix, src, cond))
        })?;
        let mut points = coarse.points.clone();
        let mut k_prev: Option<Tensor> = None;
        let mut points_up = Vec::new();
        let mut knn = Vec::new();
        for s in 0..self.spd.stages() {
            let cond = (s == 0).then_some(&cond0);
            let out = steps.step(SPD_STAGE_NAMES[s.min(SPD_STAGE_NAMES.len() - 1)], |st| {
                self.spd.stage(st, s, &points, cond, k_prev.as_ref(), None)
            })?;
            points = out.points.clone();
            k_prev = Some(out.feat);
            points_up.push(out.points);
            knn.push(out.knn);
        }
        let pts = TgsPoints {
            points_coarse: coarse.points,
            points_up,
            knn,
            spd0_pix_to_point,
            spd0_src_pixel,
        };
        Ok((pts, coarse.tokens_main, grid))
    }

    fn forward_steps(&self, steps: &mut Steps, inp: &TgsInputs) -> Result<TgsOutput> {
        let size = self.size;
        let cam = inp.camera.get();
        let (pts, tokens_main, grid) = self.points_steps(steps, inp, true)?;
        let tokens_main = tokens_main
            .ok_or_else(|| Error::input("the checkpoint has no main image tokenizer"))?;
        let points = pts.points().clone();

        let (main_pix_to_point, proj_src_pixel, proj_feats) = steps.step("projection", |st| {
            let (pix, src) = point_raster(st, &points, &cam.raster(), size)?;
            let f = project_features(st, &src, &tokens_main, grid, size, Some(&inp.planes_in))?;
            Ok((pix, src, f))
        })?;
        let planes_encoded = steps.step("point encoder", |st| {
            self.encoder
                .forward(st, &points, &proj_feats, self.plane_res)
        })?;
        let tri = steps.step("triplane transformer + upsampler", |st| {
            self.triplane.forward(st, &planes_encoded, &tokens_main)
        })?;
        let gaussians = steps.step("gaussian decoder", |st| {
            self.decoder.forward(st, &tri.up, &points, &proj_feats)
        })?;
        Ok(TgsOutput {
            points_coarse: pts.points_coarse,
            points_up: pts.points_up,
            knn: pts.knn,
            spd0_pix_to_point: pts.spd0_pix_to_point,
            spd0_src_pixel: pts.spd0_src_pixel,
            main_pix_to_point,
            proj_src_pixel,
            proj_feats,
            planes_encoded,
            triplane_backbone_out: tri.backbone,
            triplane_up: tri.up,
            gaussians,
        })
    }

    /// Write the inputs, record and submit one forward; nothing is read back.
    pub fn run(&self, ctx: &Context, image: &CondImage, camera: &CondCamera) -> Result<TgsOutput> {
        self.write_inputs(ctx, image, camera)?;
        ctx.run("tgs", |st| self.forward(st))
    }
}

const SPD_STAGE_NAMES: [&str; 3] = ["spd++ stage 0", "spd++ stage 1", "spd++ stage 2+"];

/// Where the forward's stages are recorded: all into one stage, or each submitted and timed on its own.
enum Steps<'s, 'a> {
    One(&'s mut Stage<'a>),
    Split(&'a Context, Vec<(&'static str, f64)>),
}

impl Steps<'_, '_> {
    fn step<T>(
        &mut self,
        name: &'static str,
        f: impl FnOnce(&mut Stage) -> Result<T>,
    ) -> Result<T> {
        match self {
            Steps::One(st) => f(st),
            Steps::Split(ctx, times) => {
                let t = std::time::Instant::now();
                let v = ctx.run(name, f)?;
                ctx.wait()?;
                times.push((name, t.elapsed().as_secs_f64() * 1e3));
                Ok(v)
            }
        }
    }
}
