//! One image → ranked 6-DoF grasps in metres: the loop API (`Pipeline`) behind `tg-gpu grasp`.
//!
//! A frame goes: preprocess on the CPU (crop to the mask's box, pad to TGS's square, resize; the crop box is kept)
//! → upload the condition image and camera vectors → ONE submission that records the reconstruction (by default
//! only its point branch, `Record::Points`: the grasps read the dense cloud alone), maps the dense cloud into the
//! camera (or world) frame at metric scale and centres it on the GPU (`transform_points`, writing straight into
//! Contact-GraspNet's input buffer), runs Contact-GraspNet, copies the grasps, their sample indices, the network's
//! cloud and the frame's mean/scale into one result buffer, and copies that buffer to the host in the same
//! submission → ONE readback → the same geometric post-processing as `grasp-cloud` on the CPU.
//!
//! `Pipeline::submit_inner` and `Pipeline::collect` are that list of steps, one method each: `prepare` →
//! `upload_inputs` → `frame_transform` (the map and scale) → `record_reconstruction` → `record_frame_transform` →
//! `record_grasp_network` → `record_result_copy` → `submit_with_read_back` (the `Ticket`) … `collect`:
//! `network_output` → `postprocess` → the `FrameGrasps`. `run` is submit + collect; a loop keeps N tickets in
//! flight (`examples/realtime.rs --in-flight N`). The
//! result buffer's parts (grasps, sample rows, cloud, mean/scale) are named by one `ResultLayout`, built with the
//! buffer: its `Region`s give the copies' destinations and slice the readback.
//!
//! Per frame, from the counters (`FrameGrasps::counts`): 1 submission and 1 readback. With `--depth` the scale and
//! the offset along the viewing ray are fitted to the depth pixels (a robust search in f64 on the CPU), which
//! needs the reconstructed cloud on the host first: the reconstruction is submitted on its own with its cloud's
//! readback, the rest of the frame in a second submission, so a depth frame is 2 submissions and 2 readbacks.
//! Every weight is uploaded by `Pipeline::new`; after the first frame a frame creates no buffer, bind group or
//! pipeline.

use std::borrow::Cow;
use std::time::Instant;

use crate::geometry::plausible::{
    check_depth_range, check_scale, CAMERA_DISTANCE_M, OBJECT_SIZE_M,
};
use crate::gpu::{Context, Counts, DType, PendingReadback, Stage, Tensor};
use crate::grasp::output::{CountsDoc, CropDoc, GraspDoc, ScaleDoc};
use crate::grasp::postprocess::{postprocess_cloud, PostOptions, PostStats};
use crate::io::depth::{DepthImage, Intrinsics};
use crate::models::contact_graspnet::gpu::{CgnEngine, GpuForward};
use crate::models::contact_graspnet::{CgnOutput, CgnWeights, MAX_POINTS};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::{cond_from_rgba, CondImage, Rgba8, COND_SIZE};
use crate::models::tgs::model::{Record, Tgs, TgsOutput, TgsPoints, TgsWeights};
use crate::ops::build_grasps::{GripperParams, GRASP_STRIDE};
use crate::ops::transform_points::{transform_points, MapScale, PointMap};
use crate::outputs::OutputPlan;
use crate::pipeline::cloud::{grasp_from_kept, Grasp, Prepared};
use crate::pipeline::frames::{
    camera_to_world, default_intrinsics, fit_scale, FrameMap, Rigid, ScaleSource,
};
use crate::pipeline::preprocess::{
    object_mask, preprocess, CropBox, Mask, MaskSource, Preprocessed,
};
use crate::{Error, Result};

/// Every weight the pipeline needs, on the host.
pub struct PipelineWeights {
    pub tgs: TgsWeights,
    pub cgn: CgnWeights,
}

/// Settings fixed for the life of a pipeline.
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    /// Post-processing; its `geometric` hand should be the one `gripper` was made of
    /// (`GripperParams::of_hand`), as `run_job` sets both from one `Gripper`.
    pub post: PostOptions,
    /// The network's grasp construction (TCP depth, width limit) for the hand.
    pub gripper: GripperParams,
    /// Also read back the cloud in the output frame (for `--cloud`); it rides in the one readback.
    pub keep_cloud: bool,
    /// What each frame records of the reconstruction. The grasps read the dense cloud alone, so the default is
    /// [`Record::Points`] (the point branch: well under half of the whole forward's FLOPs, `bench pipeline`);
    /// [`Record::Whole`] records the whole forward to the Gaussians (the same cloud, bit for bit).
    pub record: Record,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            post: PostOptions::default(),
            gripper: GripperParams::default(),
            keep_cloud: true,
            record: Record::Points,
        }
    }
}

/// How the metric scale of a frame is known.
pub enum Scale {
    /// Fit to a depth image of the original image's size (metres), over the mask's pixels.
    Depth(DepthImage),
    /// The object's largest extent, metres.
    ObjectSize(f64),
    /// The real distance from the camera to the object's centre, metres.
    CameraDistance(f64),
    /// None known: TGS units (the condition camera at 1.9) are reported as metres, flagged as nominal.
    Nominal,
}

impl Scale {
    fn name(&self) -> &'static str {
        match self {
            Scale::Depth(_) => "depth",
            Scale::ObjectSize(_) => "object-size",
            Scale::CameraDistance(_) => "camera-distance",
            Scale::Nominal => "nominal",
        }
    }
}

/// One frame's inputs. The image is borrowed in a loop (`Cow::Borrowed`: no copy per frame) or owned by a
/// one-shot job.
pub struct Frame<'a> {
    /// The camera image (RGBA: object on transparent, or RGB).
    pub image: Cow<'a, Rgba8>,
    /// Object mask of the image's size; None: the image's alpha if it has transparency, else the whole frame.
    pub mask: Option<Mask>,
    /// The real camera's intrinsics for `image`; None: TGS's condition camera over the crop.
    pub intrinsics: Option<Intrinsics>,
    /// Camera-to-world, OpenCV axes; with it, the cloud and grasps are given in the world frame.
    pub camera_pose: Option<[[f64; 4]; 4]>,
    pub scale: Scale,
    /// An instance segmentation map of the image and the one segment to grasp: its pixels are the object mask
    /// (exclusive with `mask`). One segment per frame: reconstructing every segment of a frame is not done yet.
    pub segmap: Option<FrameSegmap>,
}

/// A frame's instance segmentation map (0 = background, k = object k), row-major, and the segment to grasp.
#[derive(Clone, Debug)]
pub struct FrameSegmap {
    pub width: usize,
    pub height: usize,
    pub ids: Vec<u32>,
    pub segment: u32,
}

impl FrameSegmap {
    /// The object mask of `segment`: an error naming the ids present when it is absent (or 0, the background).
    pub fn mask(&self) -> Result<Mask> {
        let name = format!("segmentation map, segment {}", self.segment);
        if self.ids.len() != self.width * self.height {
            return Err(Error::input(format!(
                "{name}: {} ids for {}×{}",
                self.ids.len(),
                self.width,
                self.height
            )));
        }
        if self.segment == 0 || !self.ids.contains(&self.segment) {
            let present: Vec<String> = crate::pipeline::scene::segment_ids(&self.ids)
                .iter()
                .map(|(id, n)| format!("{id} ({n} pixels)"))
                .collect();
            return Err(Error::input(format!(
                "{name}: no pixel has id {}{}; the ids present are {}",
                self.segment,
                if self.segment == 0 {
                    " (0 is the background)"
                } else {
                    ""
                },
                if present.is_empty() {
                    "none".to_string()
                } else {
                    present.join(", ")
                }
            )));
        }
        Mask::from_bools(
            self.width,
            self.height,
            self.ids.iter().map(|&i| i == self.segment).collect(),
            &name,
        )
    }
}

impl Frame<'_> {
    /// The object mask the frame selects: the segment of `segmap`, else `mask` (exclusive).
    fn selected_mask(&self) -> Result<Option<Mask>> {
        match (&self.segmap, &self.mask) {
            (Some(_), Some(_)) => Err(Error::input(
                "a frame takes an object mask or a segmentation map with a segment, not both",
            )),
            (Some(sm), None) => Some(sm.mask()).transpose(),
            _ => Ok(None),
        }
    }

    /// Every input of the frame checked, on the CPU, before any GPU work or weight is needed: the object mask
    /// (or segment, or alpha) selects pixels, the camera pose is rigid, and the scale is one a gripper can act
    /// on (`geometry::plausible`: an object size or camera distance in range; a depth image of the image's
    /// size whose measured depths a sensor can give, with at least one under the object mask). `Pipeline::run`
    /// runs these checks itself; `tg-gpu grasp` calls this before it opens the weights.
    pub fn validate(&self) -> Result<()> {
        self.validate_named("the depth image")
    }

    /// `validate`, calling the depth image `depth_name` in errors (its file, for the command line).
    pub fn validate_named(&self, depth_name: &str) -> Result<()> {
        let sel = self.selected_mask()?;
        let (mask, _, _) = object_mask(&self.image, sel.as_ref().or(self.mask.as_ref()))?;
        check_frame_inputs(self, &mask, depth_name)
    }
}

/// The checks of `Frame::validate` given the frame's object mask (full resolution).
fn check_frame_inputs(frame: &Frame, mask: &[bool], depth_name: &str) -> Result<()> {
    if let Some(p) = frame.camera_pose {
        let r = camera_to_world(p)?;
        // As `grasp-cloud` requires of its poses: every output coordinate stays within the network's range.
        let lim = crate::pipeline::cloud::MAX_COORD_M as f64;
        if r.t.iter().any(|v| v.abs() > lim) {
            return Err(Error::input(format!(
                "camera pose: translation {:?} beyond ±{lim} m; expected a camera within the scene, in metres",
                r.t
            )));
        }
    }
    match &frame.scale {
        Scale::ObjectSize(m) => check_scale(
            "object size",
            *m,
            OBJECT_SIZE_M,
            "the object's largest extent",
        )?,
        Scale::CameraDistance(d) => check_scale(
            "camera distance",
            *d,
            CAMERA_DISTANCE_M,
            "the camera–object distance",
        )?,
        Scale::Depth(d) => {
            let (w, h) = (frame.image.width, frame.image.height);
            if (d.width, d.height) != (w, h) || d.metres.len() != w * h {
                return Err(Error::input(format!(
                    "{depth_name} is {}×{} ({} values), expected the image's size {w}×{h}",
                    d.width,
                    d.height,
                    d.metres.len()
                )));
            }
            check_depth_range(&d.metres, d.width).map_err(|e| match e {
                Error::Input(m) => Error::input(format!("{depth_name}: {m}")),
                e => e,
            })?;
            let measured = |z: f32| z.is_finite() && z > 0.0;
            if !mask.iter().zip(&d.metres).any(|(&m, &z)| m && measured(z)) {
                return Err(Error::input(format!(
                    "{depth_name}: no valid depth pixel (finite, > 0) under the object mask ({} object pixels); \
                     expected the depth to cover the object",
                    mask.iter().filter(|&&m| m).count()
                )));
            }
        }
        Scale::Nominal => {}
    }
    Ok(())
}

/// What a frame produced.
pub struct FrameGrasps {
    /// Best first, in `frame` (metres).
    pub grasps: Vec<Grasp>,
    pub stats: PostStats,
    /// "camera" (OpenCV axes of the real camera) or "world" (through the given pose).
    pub frame: &'static str,
    /// metres per TGS unit, and where it came from.
    pub scale: f64,
    pub scale_source: &'static str,
    pub mask_source: MaskSource,
    pub crop: CropBox,
    /// The intrinsics the frame was mapped with (the frame's own, else `default_intrinsics` over the crop): the
    /// camera the grasps project through onto the image.
    pub intrinsics: Intrinsics,
    /// The object mask at the original image's resolution (row-major, `true` = object).
    pub mask: Vec<bool>,
    /// The network's cloud in `frame` (when `keep_cloud`).
    pub cloud: Vec<f32>,
    /// The raw per-point network output (for `--dump`-style tools) and what grasps were built from.
    pub net: CgnOutput,
    pub prepared: Prepared,
    pub timings_ms: Vec<(String, f64)>,
    /// What the frame cost the GPU context.
    pub counts: Counts,
    /// The stages the frame's submission recorded, in order.
    pub stages: Vec<&'static str>,
}

/// A frame in flight: submitted by [`Pipeline::submit`], turned into grasps by [`Pipeline::collect`]. Dropping
/// one uncollected is safe (its staging buffer is freed instead of pooled).
pub struct Ticket {
    pending: PendingReadback,
    timings: Vec<(String, f64)>,
    c0: Counts,
    gpu_start: Instant,
    offset: [f64; 3],
    pre: Preprocessed,
    intrinsics: Intrinsics,
    world: bool,
    scale_source: &'static str,
    injected: bool,
}

/// The timing entry that holds the host's time recording the frame's one submission (part of the GPU entry).
pub const RECORD_TIMING: &str = "  of which host recording";

/// A frame's reconstruction on the GPU: the point branch or the whole forward.
enum Recon {
    Points(TgsPoints),
    Whole(Box<TgsOutput>),
}

impl Recon {
    fn points(&self) -> &Tensor {
        match self {
            Recon::Points(p) => p.points(),
            Recon::Whole(o) => o.points(),
        }
    }
}

/// The stages a frame records for `record` (with `reconstruction` false when the cloud is injected).
fn stages_for(record: Record, reconstruction: bool) -> Vec<&'static str> {
    let mut v = Vec::new();
    if reconstruction {
        v.extend([
            "point-generator DINOv2",
            "point generator",
            "SPD++ condition",
            "SPD++ stages",
        ]);
        if record == Record::Whole {
            v.extend([
                "main DINOv2",
                "projection",
                "point encoder",
                "triplane transformer",
                "Gaussian decoder",
            ]);
        }
    }
    v.extend(["frame transform", "Contact-GraspNet", "result copy"]);
    v
}

/// Weights on the GPU and the buffers a frame reuses.
pub struct Pipeline {
    opts: PipelineOptions,
    cond: CondCamera,
    tgs: Tgs,
    cgn: CgnEngine,
    /// Points of the dense cloud (from the weights: coarse points × SPD up factors).
    n: usize,
    /// Where each part of `result` lives (built once, with `result`).
    layout: ResultLayout,
    /// The frame's one readback, packed as 32-bit words (`layout`).
    result: Tensor,
    /// `[n, 3]` a cloud given in place of the reconstruction (`run_with_cloud`: geometry tests, known objects).
    injected: Tensor,
}

/// One part of the frame's result buffer: where it starts (in 32-bit words), its shape and element type.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Region {
    /// Offset from the buffer's start, in 32-bit words.
    pub word: usize,
    pub shape: Vec<usize>,
    /// A 32-bit type (`F32`, `U32`, `I32`): one word per element.
    pub dtype: DType,
}

impl Region {
    /// Words (= elements) the region spans.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The word just past the region.
    pub fn end(&self) -> usize {
        self.word + self.len()
    }

    /// The region as a tensor over `buf` (the result buffer): a copy's destination.
    pub fn view(&self, buf: &Tensor) -> Tensor {
        Tensor {
            buf: buf.buf.clone(),
            shape: self.shape.clone(),
            dtype: self.dtype,
            offset: buf.offset + 4 * self.word as u64,
        }
    }

    /// The region's words in a readback of the whole buffer.
    pub fn words<'w>(&self, all: &'w [u32]) -> &'w [u32] {
        &all[self.word..self.end()]
    }

    /// The region's words read as f32 (its dtype must be `F32`).
    pub fn f32s<'w>(&self, all: &'w [u32]) -> &'w [f32] {
        debug_assert_eq!(self.dtype, DType::F32);
        bytemuck::cast_slice(self.words(all))
    }
}

/// The layout of the result buffer a frame reads back in one go: each part the host needs, packed one after the
/// other. Built in one place (`ResultLayout::new`, when the pipeline is made) and used both to record the copies
/// into the buffer (`Region::view`) and to slice the readback (`ResultLayout::slice`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ResultLayout {
    /// `[S, GRASP_STRIDE]` f32: the grasp network's per-sample rows (logit, confidence, widths, axes, pose, …).
    pub grasps: Region,
    /// `[S]` u32: the cloud row of each sample (the first sampling level).
    pub sample_rows: Region,
    /// `[n, 3]` f32: the network's input cloud (output frame, metric, centred).
    pub cloud: Region,
    /// `[4]` f32: the mean the frame transform took out (x, y, z) and the scale it applied.
    pub mean_scale: Region,
    /// Words in the whole buffer.
    pub total: usize,
}

/// A readback sliced by `ResultLayout::slice`.
pub struct ResultWords<'w> {
    pub grasps: &'w [f32],
    pub sample_rows: &'w [u32],
    pub cloud: &'w [f32],
    pub mean_scale: &'w [f32],
}

impl ResultLayout {
    /// The layout for `samples` sampled points and an `n`-point cloud.
    pub fn new(samples: usize, n: usize) -> ResultLayout {
        let mut next = 0;
        let mut region = |shape: Vec<usize>, dtype: DType| {
            debug_assert_eq!(dtype.size(), 4, "the result buffer packs 32-bit words");
            let r = Region {
                word: next,
                shape,
                dtype,
            };
            next = r.end();
            r
        };
        let grasps = region(vec![samples, GRASP_STRIDE], DType::F32);
        let sample_rows = region(vec![samples], DType::U32);
        let cloud = region(vec![n, 3], DType::F32);
        let mean_scale = region(vec![4], DType::F32);
        ResultLayout {
            grasps,
            sample_rows,
            cloud,
            mean_scale,
            total: next,
        }
    }

    /// Every region by name, in buffer order.
    pub fn regions(&self) -> [(&'static str, &Region); 4] {
        [
            ("grasps", &self.grasps),
            ("sample_rows", &self.sample_rows),
            ("cloud", &self.cloud),
            ("mean_scale", &self.mean_scale),
        ]
    }

    /// Slice a readback of the whole buffer into its parts.
    pub fn slice<'w>(&self, words: &'w [u32]) -> Result<ResultWords<'w>> {
        if words.len() != self.total {
            return Err(Error::Device(format!(
                "the frame's readback has {} words, its layout {}",
                words.len(),
                self.total
            )));
        }
        Ok(ResultWords {
            grasps: self.grasps.f32s(words),
            sample_rows: self.sample_rows.words(words),
            cloud: self.cloud.f32s(words),
            mean_scale: self.mean_scale.f32s(words),
        })
    }
}

/// A frame after the CPU preprocessing: what the GPU takes and how TGS's frame maps to the output frame.
struct Prepped {
    pre: Preprocessed,
    image: CondImage,
    /// The intrinsics `map` was built with.
    intrinsics: Intrinsics,
    map: FrameMap,
    pose: Option<Rigid>,
}

/// How the frame transform maps TGS's cloud to the output frame (the kernel's part) and what the host adds to
/// the mean it reports.
struct FrameTransform {
    map: PointMap,
    /// Added to the kernel's mean on the host (the map's constant part, which centring takes out).
    offset: [f64; 3],
}

impl Pipeline {
    /// Upload every weight once.
    pub fn new(ctx: &Context, w: &PipelineWeights, opts: PipelineOptions) -> Result<Pipeline> {
        let tgs = w.tgs.upload(ctx, COND_SIZE)?;
        let cgn = CgnEngine::new(ctx, &w.cgn, opts.gripper)?;
        let n = w.tgs.dense_points();
        if !(2048..=MAX_POINTS).contains(&n) {
            return Err(Error::input(format!(
                "the reconstruction has {n} points; Contact-GraspNet takes 2048 to {MAX_POINTS}"
            )));
        }
        let samples = crate::models::contact_graspnet::level_sizes(n)[0];
        let layout = ResultLayout::new(samples, n);
        let result = ctx.upload(&vec![0u32; layout.total], &[layout.total], DType::U32)?;
        Ok(Pipeline {
            opts,
            cond: CondCamera::default(),
            tgs,
            cgn,
            n,
            layout,
            result,
            injected: ctx.upload_f32(&vec![0f32; 3 * n], &[n, 3])?,
        })
    }

    /// The uploaded reconstruction model (for benches that time it stage by stage).
    pub fn tgs(&self) -> &Tgs {
        &self.tgs
    }

    /// The number of points the grasp network sees per frame (the dense reconstruction's).
    pub fn points(&self) -> usize {
        self.n
    }

    /// Where each part of the frame's result buffer lives.
    pub fn result_layout(&self) -> &ResultLayout {
        &self.layout
    }

    /// Run one frame: [`Pipeline::submit`] then [`Pipeline::collect`].
    pub fn run(&self, ctx: &Context, frame: &Frame) -> Result<FrameGrasps> {
        let t = self.submit(ctx, frame)?;
        self.collect(ctx, t)
    }

    /// Run one frame with `cloud` (`[n, 3]` in TGS's object frame) in place of the reconstruction: everything
    /// after it — frames, scale, the grasp network, post-processing — is the same path.
    pub fn run_with_cloud(
        &self,
        ctx: &Context,
        frame: &Frame,
        cloud: &[f32],
    ) -> Result<FrameGrasps> {
        if cloud.len() != 3 * self.n {
            return Err(Error::input(format!(
                "injected cloud has {} values, the pipeline takes {} points × 3",
                cloud.len(),
                self.n
            )));
        }
        let t = self.submit_inner(ctx, frame, Some(cloud))?;
        self.collect(ctx, t)
    }

    /// Preprocess, upload and submit a frame without waiting for it: the returned ticket is collected later
    /// ([`Pipeline::collect`]), so a loop can keep N frames in flight and prepare frame k+1 while the GPU runs
    /// frame k. Frames in flight share the pipeline's intermediates and result buffer safely (the queue runs
    /// submissions in order, and each frame's result is copied into its own staging buffer in its submission);
    /// each ticket holds that staging buffer, so N tickets in flight hold N (pooled: after the first N frames,
    /// none is created). With `Scale::Depth` the depth fit needs the reconstruction on the host first, so
    /// `submit` waits for that part.
    pub fn submit(&self, ctx: &Context, frame: &Frame) -> Result<Ticket> {
        self.submit_inner(ctx, frame, None)
    }

    /// Wait for a submitted frame (only for its own submission, not for frames submitted after it), then
    /// post-process it on the CPU. Tickets may be collected in any order.
    pub fn collect(&self, ctx: &Context, t: Ticket) -> Result<FrameGrasps> {
        let Ticket {
            pending,
            mut timings,
            c0,
            gpu_start,
            offset,
            pre,
            intrinsics,
            world,
            scale_source,
            injected,
        } = t;
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.wait_readback(pending)?);
        timings.insert(
            1,
            (
                "GPU (reconstruction + grasp network + readback)".to_string(),
                ms(gpu_start),
            ),
        );
        let t = Instant::now();
        let (net, prepared, scale) = self.network_output(&words, offset)?;
        let (grasps, stats, cloud) = self.postprocess(&net, &prepared);
        timings.push(("post-processing".to_string(), ms(t)));
        Ok(FrameGrasps {
            grasps,
            stats,
            frame: if world { "world" } else { "camera" },
            scale,
            scale_source,
            mask_source: pre.mask_source,
            crop: pre.crop,
            intrinsics,
            mask: pre.mask,
            cloud,
            net,
            prepared,
            timings_ms: timings,
            counts: ctx.counts() - c0,
            stages: stages_for(self.opts.record, !injected),
        })
    }

    /// A frame, step by step: CPU preprocessing → upload the inputs → the frame transform (its scale may need the
    /// reconstruction first: `--depth`) → ONE submission recording the reconstruction, the frame transform,
    /// Contact-GraspNet and the copies into the result buffer, with its readback requested → the ticket;
    /// `collect` then waits, post-processes on the CPU and builds the result.
    fn submit_inner(
        &self,
        ctx: &Context,
        frame: &Frame,
        injected: Option<&[f32]>,
    ) -> Result<Ticket> {
        let c0 = ctx.counts();
        let mut timings = Vec::new();
        let t = Instant::now();
        let prep = self.prepare(frame)?;
        timings.push(("preprocess".to_string(), ms(t)));

        let gpu_start = Instant::now();
        self.upload_inputs(ctx, &prep, injected)?;
        let (transform, early) = self.frame_transform(ctx, frame, &prep, injected)?;
        let t_record = Instant::now();
        let mut st = ctx.stage("image → grasps");
        let recon = match (injected, early) {
            (Some(_), _) => None,
            (None, Some(out)) => Some(out),
            (None, None) => Some(self.record_reconstruction(&mut st)?),
        };
        let cloud_tgs = recon.as_ref().map(|o| o.points()).unwrap_or(&self.injected);
        let net_in = self.record_frame_transform(&mut st, cloud_tgs, &transform.map)?;
        let g = self.record_grasp_network(&mut st)?;
        self.record_result_copy(&mut st, &g, &net_in)?;
        let recorded = ms(t_record);
        let pending = self.submit_with_read_back(ctx, st)?;
        timings.push((RECORD_TIMING.to_string(), recorded));
        Ok(Ticket {
            pending,
            timings,
            c0,
            gpu_start,
            offset: transform.offset,
            world: prep.pose.is_some(),
            pre: prep.pre,
            intrinsics: prep.intrinsics,
            scale_source: frame.scale.name(),
            injected: injected.is_some(),
        })
    }

    /// Step 1 (CPU): crop, pad and resize the image to TGS's condition image; the map from TGS's frame to the
    /// real camera (and the world, with a pose).
    fn prepare(&self, frame: &Frame) -> Result<Prepped> {
        let seg_mask = frame.selected_mask()?;
        let pre = preprocess(&frame.image, seg_mask.as_ref().or(frame.mask.as_ref()))?;
        // Every input is checked before the frame's first upload (`Frame::validate`).
        check_frame_inputs(frame, &pre.mask, "the depth image")?;
        let image = cond_from_rgba(&pre.cond_rgba, COND_SIZE)?;
        let k = match frame.intrinsics {
            Some(k) => k,
            None => default_intrinsics(&pre.crop, &self.cond),
        };
        let map = FrameMap::new(&pre.crop, &k, &self.cond)?;
        let pose = frame.camera_pose.map(camera_to_world).transpose()?;
        Ok(Prepped {
            pre,
            image,
            intrinsics: k,
            map,
            pose,
        })
    }

    /// Step 2: the condition image and camera (or the injected cloud) into their GPU buffers.
    fn upload_inputs(&self, ctx: &Context, prep: &Prepped, injected: Option<&[f32]>) -> Result<()> {
        match injected {
            Some(c) => ctx.write(&self.injected, c),
            None => self
                .tgs
                .write_inputs_for(ctx, &prep.image, &self.cond, self.opts.record),
        }
    }

    /// Step 3: the frame transform's map and scale. With `--depth` the scale is fitted to the reconstructed
    /// cloud, so the reconstruction runs first in its own submission and readback; its output is returned to feed
    /// the grasp stage (it is not recomputed).
    fn frame_transform(
        &self,
        ctx: &Context,
        frame: &Frame,
        prep: &Prepped,
        injected: Option<&[f32]>,
    ) -> Result<(FrameTransform, Option<Recon>)> {
        let map = &prep.map;
        // The map is p ↦ s·(R·p + d_eff·axis) + offset·axis (camera frame); with a pose, world = R_w·cam + t_w.
        // The kernel applies s·(A·p + t0) and centres; the constant part c only moves the mean, which it takes out
        // again, so c is added back to the mean on the host.
        let t1 = map.axis.map(|v| v * map.distance_per_scale);
        let mut early = None;
        let (scale, offset_m) = match &frame.scale {
            Scale::Nominal => (MapScale::Fixed(1.0), 0.0),
            Scale::CameraDistance(d) => (MapScale::Fixed((d / map.distance_per_scale) as f32), 0.0),
            Scale::ObjectSize(m) => (MapScale::FitExtent(*m as f32), 0.0),
            Scale::Depth(depth) => {
                let cloud = match injected {
                    Some(c) => c.to_vec(),
                    None => {
                        // The cloud's copy to the host rides in the reconstruction's own submission.
                        let mut st = ctx.stage("tgs (for the depth fit)");
                        let out = self.record_reconstruction(&mut st)?;
                        let rb = st.read_back(out.points());
                        st.submit()?;
                        let cloud: Vec<f32> =
                            bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb)?);
                        early = Some(out);
                        cloud
                    }
                };
                let fit = fit_scale(
                    map,
                    &cloud,
                    &ScaleSource::Depth {
                        depth,
                        mask: &prep.pre.mask,
                    },
                )?;
                (MapScale::Fixed(fit.map.scale as f32), fit.map.offset)
            }
        };
        let c_cam = map.axis.map(|v| v * offset_m);
        let (a, t0, offset) = match &prep.pose {
            Some(p) => (p.rotate_mat(&map.r), p.rotate(t1), p.apply(c_cam)),
            None => (map.r, t1, c_cam),
        };
        let map = PointMap {
            a: a.map(|row| row.map(|v| v as f32)),
            t0: t0.map(|v| v as f32),
            scale,
        };
        Ok((FrameTransform { map, offset }, early))
    }

    /// Step 4 (recorded): the reconstruction, as much of it as `PipelineOptions::record` asks for.
    fn record_reconstruction(&self, st: &mut Stage) -> Result<Recon> {
        Ok(match self.opts.record {
            Record::Points => Recon::Points(self.tgs.forward_points(st)?),
            Record::Whole => Recon::Whole(Box::new(self.tgs.forward(st)?)),
        })
    }

    /// Step 5 (recorded): TGS's cloud → the output frame at metric scale, centred, written straight into
    /// Contact-GraspNet's input buffer (returned); the mean and scale go to the result buffer.
    fn record_frame_transform(
        &self,
        st: &mut Stage,
        cloud_tgs: &Tensor,
        map: &PointMap,
    ) -> Result<Tensor> {
        let net_in = self.cgn.input_view(self.n);
        let mean_scale = self.layout.mean_scale.view(&self.result);
        transform_points(st, cloud_tgs, map, &net_in, &mean_scale)?;
        Ok(net_in)
    }

    /// Step 6 (recorded): Contact-GraspNet on its input buffer.
    fn record_grasp_network(&self, st: &mut Stage) -> Result<GpuForward> {
        self.cgn.record(st, self.n)
    }

    /// Step 7 (recorded): the parts the host needs into the result buffer (the mean and scale are already there).
    fn record_result_copy(&self, st: &mut Stage, g: &GpuForward, net_in: &Tensor) -> Result<()> {
        let l = &self.layout;
        st.copy(&g.grasps, &l.grasps.view(&self.result))?;
        st.copy(&g.idx0, &l.sample_rows.view(&self.result))?;
        st.copy(net_in, &l.cloud.view(&self.result))
    }

    /// Step 8: the result buffer's copy to the host rides in the same submission; its map is requested, and
    /// `collect` waits for it (one readback).
    fn submit_with_read_back(&self, ctx: &Context, mut st: Stage) -> Result<PendingReadback> {
        let rb = st.read_back(&self.result);
        let index = st.submit_indexed()?;
        Ok(ctx.start_readback(rb, index))
    }

    /// Step 9a (CPU): the readback, checked, as the network's output, the cloud it saw (with the frame's mean)
    /// and the scale the frame transform applied.
    fn network_output(
        &self,
        words: &[u32],
        offset: [f64; 3],
    ) -> Result<(CgnOutput, Prepared, f64)> {
        let r = self.layout.slice(words)?;
        if let Some(bad) = r.sample_rows.iter().find(|&&i| i as usize >= self.n) {
            return Err(Error::Device(format!(
                "the grasp network returned sample row {bad} for a {}-point cloud",
                self.n
            )));
        }
        if r.grasps
            .iter()
            .chain(r.cloud)
            .chain(r.mean_scale)
            .any(|v| !v.is_finite())
        {
            return Err(Error::input(
                "the reconstruction or the grasp network produced non-finite values; check the weights",
            ));
        }
        let st4 = r.mean_scale;
        let mean = [
            st4[0] as f64 + offset[0],
            st4[1] as f64 + offset[1],
            st4[2] as f64 + offset[2],
        ];
        let net = CgnOutput {
            fps_idx0: r.sample_rows.to_vec(),
            grasps: r.grasps.to_vec(),
            ..Default::default()
        };
        let prepared = Prepared {
            points: r.cloud.to_vec(),
            rows: (0..self.n).collect(),
            mean,
            mask: None,
            seed: None,
        };
        Ok((net, prepared, st4[3] as f64))
    }

    /// Step 9b (CPU): the same post-processing as `grasp-cloud` (geometry checks on the network's cloud: the
    /// reconstruction is the whole object, so there is no mask and no table to fit); the grasps, best first, and
    /// the cloud in the output frame (when `keep_cloud`).
    fn postprocess(
        &self,
        net: &CgnOutput,
        prepared: &Prepared,
    ) -> (Vec<Grasp>, PostStats, Vec<f32>) {
        let (keep, stats) = postprocess_cloud(
            &net.grasps,
            None,
            &prepared.points,
            &prepared.points,
            None,
            [0.0; 3],
            &self.opts.post,
        );
        let grasps: Vec<Grasp> = keep
            .iter()
            .map(|k| grasp_from_kept(net, prepared, k))
            .collect();
        let mean = prepared.mean;
        let cloud = if self.opts.keep_cloud {
            prepared
                .points
                .chunks_exact(3)
                .flat_map(|p| (0..3).map(move |k| (p[k] as f64 + mean[k]) as f32))
                .collect()
        } else {
            Vec::new()
        };
        (grasps, stats, cloud)
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// `tg-gpu grasp`: every input and output path, checked before any work.
#[derive(Clone, Debug, Default)]
pub struct GraspJob {
    pub image: std::path::PathBuf,
    pub mask: Option<std::path::PathBuf>,
    pub weights: std::path::PathBuf,
    pub dinov2: std::path::PathBuf,
    pub cgn: std::path::PathBuf,
    pub intrinsics: Option<Intrinsics>,
    pub camera_pose: Option<std::path::PathBuf>,
    pub depth: Option<std::path::PathBuf>,
    /// Multiplies the depth values as read (16-bit PNG and integer `.npy` are millimetres, float `.npy` metres).
    pub depth_scale: f64,
    pub object_size: Option<f64>,
    /// The real camera–object distance, metres.
    pub camera_distance: Option<f64>,
    /// Post-processing; its hand is replaced by `gripper`'s.
    pub post: PostOptions,
    /// The gripper the grasps are built (network), checked, drawn and exported for.
    pub gripper: crate::geometry::hand::Gripper,
    pub out: std::path::PathBuf,
    pub png: Option<std::path::PathBuf>,
    pub npy: Option<std::path::PathBuf>,
    pub cloud: Option<std::path::PathBuf>,
}

/// What a job did.
pub struct GraspJobReport {
    pub result: FrameGrasps,
    pub written: Vec<std::path::PathBuf>,
    pub n_points: usize,
}

impl GraspJob {
    /// The outputs, checked (folders exist, no duplicates, none is an input).
    pub fn plan(&self) -> Result<OutputPlan> {
        let mut set = OutputPlan::new();
        set.input(&self.image)
            .input(&self.weights)
            .input(&self.dinov2)
            .input(&self.cgn);
        for p in [&self.mask, &self.camera_pose, &self.depth]
            .into_iter()
            .flatten()
        {
            set.input(p);
        }
        set.output("--out", &self.out);
        for (opt, p) in [
            ("--png", &self.png),
            ("--npy", &self.npy),
            ("--cloud", &self.cloud),
        ] {
            if let Some(p) = p {
                set.output(opt, p);
            }
        }
        let scales = [
            self.depth.is_some(),
            self.object_size.is_some(),
            self.camera_distance.is_some(),
        ];
        if scales.iter().filter(|&&b| b).count() > 1 {
            return Err(Error::input(
                "give at most one of --depth, --object-size, --camera-distance (each sets the metric scale)",
            ));
        }
        if let Some(v) = self.object_size {
            check_scale(
                "--object-size",
                v,
                OBJECT_SIZE_M,
                "the object's largest extent",
            )?;
        }
        if let Some(v) = self.camera_distance {
            check_scale(
                "--camera-distance",
                v,
                CAMERA_DISTANCE_M,
                "the camera–object distance",
            )?;
        }
        if !(self.depth_scale.is_finite() && self.depth_scale > 0.0) {
            return Err(Error::input(format!(
                "--depth-scale {}: expected a positive number",
                self.depth_scale
            )));
        }
        set.check()?;
        Ok(set)
    }

    /// Read the inputs into a frame and check every one of them (`Frame::validate`): before any weight is
    /// opened or any GPU work, so a bad input is refused at once.
    pub fn frame(&self) -> Result<Frame<'static>> {
        let image = crate::io::image::decode_file(&self.image)?;
        let mask = match &self.mask {
            Some(m) => {
                let m = Mask::from_file(m)?;
                if m.width != image.width || m.height != image.height {
                    return Err(Error::file(
                        self.mask.as_deref().unwrap_or(std::path::Path::new("")),
                        format!(
                            "mask is {}×{}, the image `{}` is {}×{}",
                            m.width,
                            m.height,
                            self.image.display(),
                            image.width,
                            image.height
                        ),
                    ));
                }
                Some(m)
            }
            None => None,
        };
        if let Some(k) = &self.intrinsics {
            crate::pipeline::frames::check_intrinsics(k, image.width, image.height).map_err(
                |e| Error::input(format!("--intrinsics for `{}`: {e}", self.image.display())),
            )?;
        }
        let camera_pose = match &self.camera_pose {
            Some(p) => {
                let m = crate::io::pose::read_camera_pose(p)?;
                crate::pipeline::cloud::check_pose_translation(&m, p)?;
                Some(crate::io::pose::to_rows(&m))
            }
            None => None,
        };
        let scale = if let Some(d) = &self.depth {
            let mut depth = crate::io::depth::read_depth(d)?;
            if depth.width != image.width || depth.height != image.height {
                return Err(Error::file(
                    d,
                    format!(
                        "depth image is {}×{}, the image `{}` is {}×{}",
                        depth.width,
                        depth.height,
                        self.image.display(),
                        image.width,
                        image.height
                    ),
                ));
            }
            if self.depth_scale != 1.0 {
                depth
                    .metres
                    .iter_mut()
                    .for_each(|v| *v = (*v as f64 * self.depth_scale) as f32);
            }
            check_depth_range(&depth.metres, depth.width).map_err(|e| {
                let m = match e {
                    Error::Input(m) => m,
                    e => e.to_string(),
                };
                if self.depth_scale != 1.0 {
                    Error::file(d, format!("{m} (after --depth-scale {})", self.depth_scale))
                } else {
                    Error::file(d, m)
                }
            })?;
            Scale::Depth(depth)
        } else if let Some(m) = self.object_size {
            Scale::ObjectSize(m)
        } else if let Some(d) = self.camera_distance {
            Scale::CameraDistance(d)
        } else {
            Scale::Nominal
        };
        let frame = Frame {
            image: Cow::Owned(image),
            mask,
            intrinsics: self.intrinsics,
            camera_pose,
            scale,
            segmap: None,
        };
        let depth_name = self
            .depth
            .as_ref()
            .map(|d| d.display().to_string())
            .unwrap_or_default();
        frame.validate_named(&depth_name)?;
        Ok(frame)
    }
}

/// `--png`: the grasps drawn on the input photo (alpha composited over white) through the intrinsics the frame
/// was mapped with (and the inverse of `--camera-pose` for world-frame grasps), with the object mask's outline:
/// CPU only, from the frame's one readback.
pub fn photo_png(
    frame: &Frame,
    r: &FrameGrasps,
    hand: &crate::geometry::hand::HandModel,
) -> Result<Vec<u8>> {
    let img = &frame.image;
    let photo = image::RgbImage::from_fn(img.width as u32, img.height as u32, |u, v| {
        let i = 4 * (v as usize * img.width + u as usize);
        let a = img.data[i + 3] as u32;
        image::Rgb(
            [0, 1, 2].map(|k| ((img.data[i + k] as u32 * a + 255 * (255 - a) + 127) / 255) as u8),
        )
    });
    let outline: Vec<u32> = r.mask.iter().map(|&m| m as u32).collect();
    let camera = crate::grasp::draw::Pinhole {
        intrinsics: r.intrinsics,
        cam_to_world: frame
            .camera_pose
            .map(|m| std::array::from_fn(|i| m[i / 4][i % 4])),
    };
    crate::grasp::draw::draw_on(photo, &camera, Some(&outline), &[&r.grasps], hand)
}

/// Run `tg-gpu grasp`: plan the outputs, read and check the inputs, load and upload the weights, one frame, write.
pub fn run_job(ctx: &Context, job: &GraspJob) -> Result<GraspJobReport> {
    job.plan()?;
    let frame = job.frame()?;
    run_job_frame(ctx, job, frame)
}

/// `run_job` on a frame already read and checked by `job.frame()` (the command line reads it before it opens
/// the GPU adapter).
pub fn run_job_frame(ctx: &Context, job: &GraspJob, frame: Frame) -> Result<GraspJobReport> {
    use crate::pipeline::reconstruct::open_weights;
    let mut set = job.plan()?;
    let t = Instant::now();
    let tgs = open_weights(&job.weights, "TGS")?;
    let dino = open_weights(&job.dinov2, "DINOv2 (point generator)")?;
    let weights = PipelineWeights {
        tgs: TgsWeights::load(&tgs, &dino)?,
        cgn: CgnWeights::from_safetensors(&crate::weights::SafeTensors::open(&job.cgn)?)?,
    };
    let mut post = job.post.clone();
    if let Some(go) = &mut post.geometric {
        go.hand = job.gripper.hand;
    }
    let pipe = Pipeline::new(
        ctx,
        &weights,
        PipelineOptions {
            post,
            gripper: GripperParams::of_hand(&job.gripper.hand),
            ..Default::default()
        },
    )?;
    let setup = ms(t);
    let mut r = pipe.run(ctx, &frame)?;
    r.timings_ms
        .insert(0, ("load + upload weights".to_string(), setup));
    let n_points = r.prepared.points.len() / 3;
    let result = crate::pipeline::cloud::GraspResult {
        scene_source: job.image.display().to_string(),
        n_input: n_points,
        prepared: r.prepared.clone(),
        net: r.net.clone(),
        sample_mask: None,
        grasps: r.grasps.clone(),
        stats: r.stats.clone(),
        timings_ms: r.timings_ms.clone(),
        world_offset: None,
        gripper: job.post.geometric.is_some().then(|| job.gripper.clone()),
        fallback_enabled: job.post.fallback && job.post.geometric.is_some(),
    };
    let mut doc = GraspDoc::new(&result);
    doc.frame = r.frame;
    doc.frame_doc = Some(match r.frame {
        "world" => "world frame through --camera-pose (camera-to-world, OpenCV axes), metres",
        _ => "camera frame of the input image (OpenCV axes: x right, y down, z forward), metres",
    });
    doc.scale = Some(ScaleDoc {
        metres_per_tgs_unit: r.scale,
        nominal: r.scale_source == "nominal",
        source: r.scale_source,
    });
    doc.mask_source = Some(format!("{:?}", r.mask_source));
    doc.crop = Some(CropDoc {
        side: r.crop.side,
        x0: r.crop.x0,
        y0: r.crop.y0,
    });
    doc.counts = Some(CountsDoc {
        buffers_created: r.counts.buffers,
        readbacks: r.counts.readbacks,
        submissions: r.counts.submissions,
    });
    set.put(&job.out, doc.to_json(&job.out)?)?;
    if let Some(p) = &job.npy {
        set.put(p, crate::grasp::output::graspnet_npy_bytes(&result)?)?;
    }
    if let Some(p) = &job.png {
        set.put(p, photo_png(&frame, &r, &job.gripper.hand)?)?;
    }
    if let Some(p) = &job.cloud {
        let n = r.cloud.len() / 3;
        let mut el = crate::io::ply::PlyElement::new("vertex", n);
        for (c, name) in ["x", "y", "z"].iter().enumerate() {
            let v: Vec<f32> = (0..n).map(|i| r.cloud[3 * i + c]).collect();
            el.push(crate::io::ply::PlyProperty::scalar_f32(name, &v))?;
        }
        let ply = crate::io::ply::Ply {
            format: crate::io::ply::PlyFormat::BinaryLittleEndian,
            comments: vec![format!(
                "tg-gpu grasp: reconstructed cloud, {} frame, metres",
                r.frame
            )],
            elements: vec![el],
        };
        set.put(p, ply.to_bytes()?)?;
    }
    let written = set.commit()?;
    Ok(GraspJobReport {
        result: r,
        written,
        n_points,
    })
}
