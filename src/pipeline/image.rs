//! One image → ranked 6-DoF grasps in metres: the loop API (`Pipeline`) behind `tg-gpu grasp`.
//!
//! A frame goes: preprocess on the CPU (crop to the mask's box, pad to TGS's square, resize; the crop box is kept;
//! with the real intrinsics given, the original warped into the virtual camera the grasps are mapped through
//! instead, `CondView::Warp`, so an off-centre object keeps no keystone)
//! → upload the condition image and camera vectors → ONE submission that records the reconstruction (by default
//! only its point branch, `Record::Points`: the grasps read the dense cloud alone; the whole forward when the
//! frame keeps its Gaussians for `--png-3d`, `PipelineOptions::keep_gaussians`), maps the dense cloud into the
//! camera (or world) frame at metric scale and centres it on the GPU (`transform_points`, writing straight into
//! Contact-GraspNet's input buffer), runs Contact-GraspNet, copies the grasps, their sample indices, the network's
//! cloud and the frame's mean/scale (and the kept Gaussians) into one result buffer, and copies that buffer to the
//! host in the same submission → ONE readback → the same geometric post-processing as `grasp-cloud` on the CPU.
//!
//! Post-processed on the GPU (`PostDevice`: by default on a hardware adapter, `--gpu-scoring` anywhere; a depth
//! frame's scene and fitted offsets stay the host's), the same submission goes on, per crop, from the network's
//! rows and cloud (now device-only scratch regions, `Region::scratch`) to the scene geometry of the reconstruction
//! (`ops::cloud_geometry`, with the other crops' clouds moved into its frame as obstacles:
//! `ops::neighbour_points`), the grasp checks (`GraspScorer::record_scene`), the ranking, fallbacks, NMS and top-k
//! (`score_gpu::grasp_rank`) and each kept grasp's network row (`ops::gather_rows`); the one readback then holds
//! the ranked grasps, the mean and (when kept) the cloud: a few KiB (`Pipeline::ranked_layout`). The host's and
//! the GPU's post-processing give the same grasps (`tests/pipeline_grasp.rs`, `tests/pipeline_segments.rs`).
//!
//! `Pipeline::submit_inner` and `Pipeline::collect` are that list of steps, one method each: `prepare` →
//! `upload_inputs` → `frame_transform` (the map and scale) → `record_reconstruction` (→ `record_gaussians_copy`)
//! → `record_frame_transform` → `record_grasp_network` → `record_result_copy` → `submit_with_read_back` (the
//! `Ticket`; `record_post` before it on the GPU path) … `collect`: `network_output` (→ `frame_gaussians`) →
//! `postprocess` (or `ranked_grasps`) → the `FrameGrasps`. `run` is
//! submit + collect; a loop keeps N tickets in flight (`examples/realtime.rs --in-flight N`). The result buffer's
//! parts (grasps, sample rows, cloud, mean/scale, depth fit, the kept Gaussians) are named by one `ResultLayout`,
//! built with the buffer: its `Region`s give the copies' destinations and slice the readback.
//!
//! Per frame, from the counters (`FrameGrasps::counts`): 1 submission and 1 readback, with `--depth` too: the
//! scale and the offset along the viewing ray are fitted to the depth pixels ON THE GPU (`ops::depth_fit`,
//! recorded after the crop's reconstruction: the depth image under the crop's mask is a frame input, written
//! before the submission as the condition image is), the frame transform reads the fitted σ from the fit's buffer
//! (`transform_points_scaled`), and the fit's outcome (σ, δ, its status and statistics) rides in the one readback
//! (`ResultLayout::depth_fit`); collect raises a failed fit's error from its status and adds δ's shift to the
//! mean. Every weight is uploaded by `Pipeline::new`; after the first frame a frame creates no buffer, bind group
//! or pipeline.
//!
//! A frame with a segmentation map selecting several segments (`Pipeline::run_segments`, `tg-gpu grasp
//! --segmap`) is one crop per segment: each is preprocessed on its own box and written into its own input set
//! (`TgsInputs`: every `queue.write_buffer` lands before the whole submission, so the crops cannot share one), and
//! the ONE submission records, segment after segment, the reconstruction, the frame transform (the segment's own
//! scale), Contact-GraspNet and the copy into the segment's own part of the result buffer (a `ResultLayout` per
//! segment, 256-byte aligned); ONE readback; each segment post-processed on its own cloud with the other
//! segments' clouds as obstacles for the open hand (`neighbour_points`), and with a depth image the scene
//! around the objects as support and obstacles (`scene_points`). The intermediates
//! come from the pool and are reused from one segment to the next in command order; input sets and result space
//! grow to the largest segment count seen, so a steady loop allocates nothing. One forward per segment, not a
//! batch dimension (every TGS and Contact-GraspNet kernel takes one image or cloud; a batch would change them
//! all, and is not measured); with `--depth` each segment's fit is recorded after its own reconstruction, on its
//! own depth input (the depth under its mask), in the same one submission.

use std::time::Instant;

use crate::geometry::plausible::{
    check_depth_range, check_scale, CAMERA_DISTANCE_M, OBJECT_SIZE_M,
};
use crate::gpu::{Context, Counts, DType, PendingReadback, Shape, Stage, Tensor};
use crate::grasp::output::{CountsDoc, CropDoc, DepthFitDoc, GraspDoc, ScaleDoc};
use crate::grasp::postprocess::{postprocess_object, PostOptions, PostStats};
use crate::grasp::score_gpu::{grasp_rank, unpack_ranked, GraspScorer};
use crate::io::depth::{DepthImage, Intrinsics};
use crate::io::image::RgbaImage;
use crate::models::contact_graspnet::gpu::{CgnEngine, GpuForward};
use crate::models::contact_graspnet::{CgnOutput, CgnWeights, MAX_POINTS};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::{cond_from_rgba, CondImage, COND_SIZE};
use crate::models::tgs::model::{Record, Tgs, TgsInputs, TgsOutput, TgsPoints, TgsWeights};
use crate::ops::build_grasps::{GripperParams, GRASP_STRIDE};
use crate::ops::cloud_geometry::{cloud_geometry, SceneHeader, HEADER_LEN as SCENE_HEADER_LEN};
use crate::ops::depth_fit::{depth_fit, encode_depth, DepthFitGeometry, DepthFitOut};
use crate::ops::gather_rows::{gather_rows, IndexList};
use crate::ops::grasp_candidates::{variants_of, Variant};
use crate::ops::grasp_rank::{RANK_HEADER, RANK_STRIDE};
use crate::ops::neighbour_points::Slots;
use crate::ops::transform_points::{transform_points, transform_points_scaled, MapScale, PointMap};
use crate::outputs::OutputPlan;
use crate::pipeline::cloud::{grasp_from_kept, grasp_of_row, kept_over, Grasp, Prepared};
pub use crate::pipeline::frames::CondView;
use crate::pipeline::frames::{
    camera_to_world, default_intrinsics, depth_fit_error, depth_fit_geometry, warp_view, DepthFit,
    FrameMap, Rigid,
};
use crate::pipeline::preprocess::{cut, object_mask, CropBox, Mask, MaskSource, Preprocessed};
pub use crate::pipeline::scene::SegmentChoice;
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
    /// Also bring back the 3D Gaussians (for `--png-3d`, `view3d::Source::Gaussians`): every reconstructed frame
    /// then records the whole forward ([`Record::Whole`], whatever `record` says) and copies the Gaussians into its
    /// part of the result buffer (`ResultLayout::gaussians`), so they ride in the one readback
    /// (`FrameGrasps::gaussians`). Off by default: a grasps-only frame records and reads back nothing for them.
    pub keep_gaussians: bool,
    /// What each frame records of the reconstruction. The grasps read the dense cloud alone, so the default is
    /// [`Record::Points`] (the point branch: well under half of the whole forward's FLOPs, `bench pipeline`);
    /// [`Record::Whole`] records the whole forward to the Gaussians (the same cloud, bit for bit).
    pub record: Record,
    /// How a frame WITH intrinsics makes its condition image: [`CondView::Warp`] (the default) warps the original
    /// into the virtual camera the grasps are mapped through (`FrameMap::homography`), so an off-centre object
    /// loses the crop's keystone; [`CondView::Crop`] is the official crop + resize. A frame without intrinsics is
    /// always cropped: its camera is TGS's over the crop, for which the warp is that crop.
    pub cond_view: CondView,
    /// Where a frame's post-processing runs (`PostDevice`): on the GPU it rides in the frame's one submission and
    /// only the ranked grasps come back.
    pub post_device: PostDevice,
}

/// Where the image path's post-processing (scene geometry of the reconstruction, the grasp checks, ranking, NMS
/// and top-k) runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PostDevice {
    /// On the GPU on a hardware adapter; on the CPU on a software one, where the CPU code is faster (measured:
    /// `bench pipeline` and `bench pipeline --gpu-scoring` print both).
    #[default]
    Auto,
    /// Always on the CPU, after the readback of the network's rows and cloud.
    Cpu,
    /// Always on the GPU (`--gpu-scoring`), in the frame's submission.
    Gpu,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            post: PostOptions::default(),
            gripper: GripperParams::default(),
            keep_cloud: true,
            keep_gaussians: false,
            record: Record::Points,
            cond_view: CondView::Warp,
            post_device: PostDevice::Auto,
        }
    }
}

/// How the metric scale of a frame is known.
pub enum Scale<'a> {
    /// Fit to a depth image of the original image's size (metres), over the mask's pixels.
    Depth(DepthImage<'a>),
    /// The object's largest extent, metres.
    ObjectSize(f64),
    /// The real distance from the camera to the object's centre, metres.
    CameraDistance(f64),
    /// None known: TGS units (the condition camera at 1.9) are reported as metres, flagged as nominal.
    Nominal,
}

impl Scale<'_> {
    fn name(&self) -> &'static str {
        match self {
            Scale::Depth(_) => "depth",
            Scale::ObjectSize(_) => "object-size",
            Scale::CameraDistance(_) => "camera-distance",
            Scale::Nominal => "nominal",
        }
    }
}

/// One frame's inputs. The pixel arrays (image, mask, depth) are borrowed in a loop or from numpy (no copy per
/// frame) or owned by a one-shot job.
pub struct Frame<'a> {
    /// The camera image (RGBA: object on transparent, or RGB).
    pub image: RgbaImage<'a>,
    /// Object mask of the image's size; None: the image's alpha if it has transparency, else the whole frame.
    pub mask: Option<Mask<'a>>,
    /// The real camera's intrinsics for `image`; None: TGS's condition camera over the crop.
    pub intrinsics: Option<Intrinsics>,
    /// Camera-to-world, OpenCV axes; with it, the cloud and grasps are given in the world frame.
    pub camera_pose: Option<[[f64; 4]; 4]>,
    pub scale: Scale<'a>,
    /// An instance segmentation map of the image and the segments to grasp (exclusive with `mask`). With one
    /// segment selected the frame is [`Pipeline::run`]'s (its pixels are the object mask); with several,
    /// [`Pipeline::run_segments`] reconstructs each (one crop per segment) in the frame's one submission.
    pub segmap: Option<FrameSegmap>,
}

/// Fewest pixels a segment may have: 18² = 324, the DINOv2 patches of the condition image (252² pixels in 14-pixel
/// patches). A smaller segment has fewer source pixels than the tokens that encode its crop: a floor against
/// specks, not a promise of a good reconstruction.
pub const MIN_SEGMENT_PIXELS: usize = (COND_SIZE / 14) * (COND_SIZE / 14);

/// A frame's instance segmentation map (0 = background, k = object k), row-major, and the segments to grasp.
#[derive(Clone, Debug)]
pub struct FrameSegmap {
    pub width: usize,
    pub height: usize,
    pub ids: Vec<u32>,
    /// Which segments: every non-zero id (`All`, ascending) or these, in this order.
    pub segments: SegmentChoice,
}

impl FrameSegmap {
    /// A map with one segment selected.
    pub fn one(width: usize, height: usize, ids: Vec<u32>, segment: u32) -> FrameSegmap {
        FrameSegmap {
            width,
            height,
            ids,
            segments: SegmentChoice::Ids(vec![segment]),
        }
    }

    /// The selected segments with their pixel counts, checked: one id per pixel, every id present (an absent one
    /// or 0 is an error naming the ids present) and no segment under [`MIN_SEGMENT_PIXELS`] (saying which id and
    /// how many pixels it has).
    pub fn selected(&self) -> Result<Vec<(u32, usize)>> {
        if self.ids.len() != self.width * self.height {
            return Err(Error::input(format!(
                "segmentation map: {} ids for {}×{}",
                self.ids.len(),
                self.width,
                self.height
            )));
        }
        let present = crate::pipeline::scene::segment_ids(&self.ids);
        let listed = || {
            if present.is_empty() {
                "none".to_string()
            } else {
                present
                    .iter()
                    .map(|(id, n)| format!("{id} ({n} pixels)"))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        let chosen: Vec<(u32, usize)> = match &self.segments {
            SegmentChoice::All => {
                if present.is_empty() {
                    return Err(Error::input(
                        "segmentation map: every pixel is 0 (background); no object to grasp",
                    ));
                }
                present.clone()
            }
            SegmentChoice::Ids(ids) => {
                if ids.is_empty() {
                    return Err(Error::input("segmentation map: no segment selected"));
                }
                let mut out: Vec<(u32, usize)> = Vec::new();
                for &id in ids {
                    if out.iter().any(|&(k, _)| k == id) {
                        return Err(Error::input(format!("segment {id} is selected twice")));
                    }
                    match present.iter().find(|&&(k, _)| k == id) {
                        Some(&s) => out.push(s),
                        None => {
                            return Err(Error::input(format!(
                                "segmentation map, segment {id}: no pixel has id {id}{}; the ids present are {}",
                                if id == 0 { " (0 is the background)" } else { "" },
                                listed()
                            )))
                        }
                    }
                }
                out
            }
        };
        if let Some(&(id, n)) = chosen.iter().find(|&&(_, n)| n < MIN_SEGMENT_PIXELS) {
            return Err(Error::input(format!(
                "segmentation map: segment {id} has {n} pixels, fewer than the {MIN_SEGMENT_PIXELS} a \
                 reconstruction needs (one per DINOv2 patch of the condition image); the ids present are {}",
                listed()
            )));
        }
        Ok(chosen)
    }

    /// The object mask of segment `id`.
    pub fn mask_of(&self, id: u32) -> Result<Mask<'static>> {
        Mask::from_bools(
            self.width,
            self.height,
            self.ids.iter().map(|&i| i == id).collect::<Vec<bool>>(),
            &format!("segmentation map, segment {id}"),
        )
    }
}

impl Frame<'_> {
    /// The object masks the frame selects: one per selected segment of `segmap` (its size checked), else
    /// `mask` (exclusive with a segmap).
    fn selected_masks(&self) -> Result<Vec<Option<Mask<'_>>>> {
        match (&self.segmap, &self.mask) {
            (Some(_), Some(_)) => Err(Error::input(
                "a frame takes an object mask or a segmentation map with a segment, not both",
            )),
            (Some(sm), None) => {
                if (sm.width, sm.height) != (self.image.width, self.image.height) {
                    return Err(Error::input(format!(
                        "segmentation map is {}×{}, the image is {}×{}",
                        sm.width, sm.height, self.image.width, self.image.height
                    )));
                }
                sm.selected()?
                    .into_iter()
                    .map(|(id, _)| sm.mask_of(id).map(Some))
                    .collect()
            }
            (None, m) => Ok(vec![m.clone()]),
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
        for sel in self.selected_masks()? {
            let (mask, _, _) = object_mask(&self.image, sel.as_ref())?;
            check_frame_inputs(self, &mask, depth_name)?;
        }
        Ok(())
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
            if !mask
                .iter()
                .zip(d.metres.iter())
                .any(|(&m, &z)| m && measured(z))
            {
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

/// Every selected segment of a frame ([`Pipeline::run_segments`]), in the order selected.
pub struct SegmentsGrasps {
    pub segments: Vec<SegmentGrasps>,
    /// What the whole frame cost the GPU context (each segment's `FrameGrasps::counts` holds the same).
    pub counts: Counts,
    /// The whole frame's timings (each segment's `FrameGrasps::timings_ms` holds the same).
    pub timings_ms: Vec<(String, f64)>,
}

/// One segment's grasps: its own crop, reconstruction, scale and post-processing.
pub struct SegmentGrasps {
    pub id: u32,
    /// Pixels of the map with this id.
    pub pixels: usize,
    pub result: FrameGrasps,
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
    /// A depth frame's fit statistics (from the frame's one readback).
    pub depth_fit: Option<DepthFit>,
    pub mask_source: MaskSource,
    /// The square the condition image was cut from; for a warped frame (`CondView::Warp`) the square whose centre's
    /// ray and side define the virtual camera (`frames::warp_view`, fractional pixels).
    pub crop: CropBox,
    /// The intrinsics the frame was mapped with (the frame's own, else `default_intrinsics` over the crop): the
    /// camera the grasps project through onto the image.
    pub intrinsics: Intrinsics,
    /// The object mask at the original image's resolution (row-major, `true` = object).
    pub mask: Vec<bool>,
    /// The network's cloud in `frame` (when `keep_cloud`).
    pub cloud: Vec<f32>,
    /// The reconstruction's Gaussians and the map into `frame` (when `keep_gaussians`; None for an injected cloud,
    /// which has none).
    pub gaussians: Option<crate::pipeline::view3d::FrameGaussians>,
    /// The raw per-point network output (for `--dump`-style tools) and what grasps were built from; empty when
    /// the frame was post-processed on the GPU (only the ranked grasps came back).
    pub net: CgnOutput,
    /// The network's cloud (network frame; empty when post-processed on the GPU without `keep_cloud`), its mean
    /// and rows.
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
    world: bool,
    scale_source: &'static str,
    injected: bool,
    /// Post-processed on the GPU in the frame's submission: the readback holds the ranked grasps
    /// (`Pipeline::ranked_layout`), not the network's rows.
    on_gpu: bool,
    /// One per reconstructed crop, in result-slot order (one for a frame without a segmentation map).
    segments: Vec<SegmentTicket>,
    /// The observed scene around the objects in the output frame (flat N×3; `scene_points`): obstacles and the
    /// support for every crop's grasps. Empty without a depth image.
    scene: Vec<f32>,
}

/// What `collect` needs of one crop of a frame in flight.
struct SegmentTicket {
    /// The segment id and its pixels (None: a frame without a segmentation map).
    id: Option<(u32, usize)>,
    offset: [f64; 3],
    /// The frame transform's rotation and pre-scale translation (s·(A·p + t0)): what moves the Gaussians.
    map: PointMap,
    /// A depth frame's (valid pixels, offset direction): the fit's outcome rides in the readback.
    fit: Option<(usize, [f64; 3])>,
    pre: Preprocessed,
    intrinsics: Intrinsics,
}

/// The timing entry that holds the host's time recording the frame's one submission (part of the GPU entry).
pub const RECORD_TIMING: &str = "  of which host recording";

/// A frame's reconstruction on the GPU: the point branch or the whole forward.
// The point branch stays inline: a grasp frame's only `Recon`, built once per crop and never moved in a loop;
// boxing it would add a heap allocation to every frame.
#[allow(clippy::large_enum_variant)]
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
fn stages_for(record: Record, reconstruction: bool, post_on_gpu: bool) -> Vec<&'static str> {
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
    if post_on_gpu {
        v.extend(["scene geometry", "grasp checks", "ranking"]);
    }
    v
}

/// Words of a crop's `ranked` region: the ranked list and statistics, then each kept grasp's network row and
/// sample row (at most `top_k` grasps; every sample with `top_k` = 0).
fn ranked_words(samples: usize, top_k: usize) -> usize {
    RankedParts::new(samples, top_k).total
}

/// The parts of a crop's `ranked` region, in words from its start: `ops::grasp_rank`'s output (its list and
/// counts), the kept grasps' network rows (`GRASP_STRIDE` each) and sample rows (`ops::gather_rows`, in list
/// order), and the scene geometry's header (`ops::cloud_geometry::SceneHeader`: its status).
struct RankedParts {
    /// Rows the list holds at most.
    cap: usize,
    rank: std::ops::Range<usize>,
    rows: std::ops::Range<usize>,
    sample_rows: std::ops::Range<usize>,
    header: std::ops::Range<usize>,
    total: usize,
}

impl RankedParts {
    fn new(samples: usize, top_k: usize) -> RankedParts {
        let cap = crate::ops::grasp_rank::capacity(samples, top_k);
        let rank_end = RANK_HEADER + cap * RANK_STRIDE;
        let rows_end = rank_end + cap * GRASP_STRIDE;
        let total = rows_end + cap + SCENE_HEADER_LEN;
        RankedParts {
            cap,
            rank: 0..rank_end,
            rows: rank_end..rows_end,
            sample_rows: rows_end..rows_end + cap,
            header: rows_end + cap..total,
            total,
        }
    }
}

/// Words between the starts of two crops' parts of a buffer: a storage binding's offset must be a multiple of the
/// device's `min_storage_buffer_offset_alignment`, which WebGPU caps at 256 bytes (64 words).
const SLOT_ALIGN_WORDS: usize = 64;

/// Weights on the GPU and the buffers a frame reuses.
pub struct Pipeline {
    opts: PipelineOptions,
    cond: CondCamera,
    tgs: Tgs,
    cgn: CgnEngine,
    /// Points of the dense cloud (from the weights: coarse points × SPD up factors).
    n: usize,
    /// Where each part of one crop's result lives when the host post-processes (built once; crop k's starts at
    /// word `k · slot_words(layout)`).
    layout: ResultLayout,
    /// The same for a frame post-processed on the GPU (`PostDevice`; None when the pipeline never does).
    ranked_layout: Option<ResultLayout>,
    /// The device-only parts of each crop's result (`Region::scratch`: the network's rows for the GPU
    /// post-processing), grown as the result buffer is.
    scratch: std::cell::RefCell<Tensor>,
    /// The GPU grasp checks' pipelines and the variants each grasp is checked in (with `ranked_layout`).
    scorer: Option<(GraspScorer, Vec<Variant>)>,
    /// The frame's one readback, packed as 32-bit words: one `layout` per crop, for as many crops as the largest
    /// frame so far had (grown, never per frame).
    result: std::cell::RefCell<Tensor>,
    /// One input set (condition image, camera) per crop, as many as the largest frame so far had: the crops of one
    /// frame are recorded into one submission, and every `queue.write_buffer` lands before the whole of it.
    slots: std::cell::RefCell<Vec<TgsInputs>>,
    /// `[n, 3]` a cloud given in place of the reconstruction (`run_with_cloud`: geometry tests, known objects).
    injected: Tensor,
    /// One depth input per crop of a depth frame (`ops::depth_fit::encode_depth`: the depth under the crop's
    /// mask), made when a frame first needs it at its image size and reused after.
    depth_in: std::cell::RefCell<Vec<Tensor>>,
}

/// One crop's parts of the result buffer (read back) and of the scratch buffer (device-only).
struct Slot {
    res: Tensor,
    scratch: Tensor,
}

impl Slot {
    /// `r` over the buffer it lives in.
    fn at(&self, r: &Region) -> Tensor {
        r.view(if r.scratch { &self.scratch } else { &self.res })
    }
}

/// One part of a crop's result space: where it starts (in 32-bit words), its shape and element type, and whether
/// it lives in the scratch buffer (device-only, never read back) instead of the result buffer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Region {
    /// Offset from the start of its buffer's crop slot, in 32-bit words.
    pub word: usize,
    pub shape: Shape,
    /// A 32-bit type (`F32`, `U32`, `I32`): one word per element.
    pub dtype: DType,
    /// In the scratch buffer (the frame's post-processing reads it on the device; it is not read back).
    pub scratch: bool,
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
            shape: self.shape,
            dtype: self.dtype,
            offset: buf.offset + 4 * self.word as u64,
        }
    }

    /// The region's words in a readback of the whole buffer (none for a scratch region: it is not read back).
    pub fn words<'w>(&self, all: &'w [u32]) -> &'w [u32] {
        if self.scratch {
            return &[];
        }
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
///
/// With the post-processing on the GPU (`ResultLayout::ranked`) the network's rows, their sample rows and (unless
/// the cloud is kept) the cloud are scratch regions: the frame's geometry, scoring and ranking read them on the
/// device and only the ranked grasps come back.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ResultLayout {
    /// `[S, GRASP_STRIDE]` f32: the grasp network's per-sample rows (logit, confidence, widths, axes, pose, …).
    pub grasps: Region,
    /// `[S]` u32: the cloud row of each sample (the first sampling level).
    pub sample_rows: Region,
    /// `[n, 3]` f32: the network's input cloud (output frame, metric, centred).
    pub cloud: Region,
    /// The GPU post-processing's outcome (`RANKED` words: `ops::grasp_rank`'s list and statistics, then each
    /// kept grasp's network row and sample row); None when the host post-processes.
    pub ranked: Option<Region>,
    /// `[4]` f32: the mean the frame transform took out (x, y, z) and the scale it applied.
    pub mean_scale: Region,
    /// `[ops::depth_fit::OUT_WORDS]` f32: a depth frame's fit (σ, δ, its status and statistics:
    /// `DepthFitOut::from_words`); unused by other frames.
    pub depth_fit: Region,
    /// The Gaussians, in TGS's frame (`PipelineOptions::keep_gaussians`; None: not read back).
    pub gaussians: Option<GaussianRegions>,
    /// Words of one crop's slot in the result buffer (what is read back).
    pub total: usize,
    /// Words of one crop's slot in the scratch buffer (0 when nothing is device-only).
    pub scratch_total: usize,
}

/// Where a frame's Gaussians lie in its result buffer: one f32 region per Gaussian-decoder output, each of its
/// tensor's shape (`models::gaussian_decoder::Gaussians`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GaussianRegions {
    /// `[n, 3]` centres.
    pub xyz: Region,
    /// `[n, 1]` opacity in (0, 1).
    pub opacity: Region,
    /// `[n, 3]` scales (standard deviations).
    pub scaling: Region,
    /// `[n, 4]` quaternions (w, x, y, z).
    pub rotation: Region,
    /// `[n, K, 3]` SH coefficients, coefficient-major.
    pub shs: Region,
}

impl GaussianRegions {
    /// Every region by name, in buffer order.
    pub fn regions(&self) -> [(&'static str, &Region); 5] {
        [
            ("gaussians.xyz", &self.xyz),
            ("gaussians.opacity", &self.opacity),
            ("gaussians.scaling", &self.scaling),
            ("gaussians.rotation", &self.rotation),
            ("gaussians.shs", &self.shs),
        ]
    }
}

/// A readback sliced by `ResultLayout::slice`.
pub struct ResultWords<'w> {
    pub grasps: &'w [f32],
    pub sample_rows: &'w [u32],
    pub cloud: &'w [f32],
    pub mean_scale: &'w [f32],
    pub depth_fit: &'w [f32],
    /// xyz, opacity, scaling, rotation, shs (when the layout has them).
    pub gaussians: Option<[&'w [f32]; 5]>,
    /// The GPU post-processing's words (when the layout has them).
    pub ranked: Option<&'w [u32]>,
}

impl ResultLayout {
    /// The layout for `samples` sampled points and an `n`-point cloud.
    pub fn new(samples: usize, n: usize) -> ResultLayout {
        Self::build(samples, n, None, None)
    }

    /// [`ResultLayout::new`] with the `n` Gaussians (`sh_coeffs` SH coefficients per colour) after the rest.
    pub fn with_gaussians(samples: usize, n: usize, sh_coeffs: usize) -> ResultLayout {
        Self::build(samples, n, Some(sh_coeffs), None)
    }

    /// The layout of a frame post-processed on the GPU: `ranked` words of its outcome read back in place of the
    /// network's rows, which stay in the scratch buffer with their sample rows, and so does the cloud unless
    /// `keep_cloud`; the Gaussians (`sh_coeffs`) after the rest as in [`ResultLayout::with_gaussians`].
    pub fn ranked(
        samples: usize,
        n: usize,
        sh_coeffs: Option<usize>,
        ranked: usize,
        keep_cloud: bool,
    ) -> ResultLayout {
        Self::build(samples, n, sh_coeffs, Some((ranked, keep_cloud)))
    }

    fn build(
        samples: usize,
        n: usize,
        sh_coeffs: Option<usize>,
        ranked: Option<(usize, bool)>,
    ) -> ResultLayout {
        // Two word spaces: the result buffer's slot (read back) and the scratch buffer's (device-only). On the
        // GPU path the device binds the regions themselves (the network's rows and cloud, read by the geometry
        // and the checks), so each starts at a binding's alignment.
        let on_gpu = ranked.is_some();
        let mut next = [0usize; 2];
        let mut region = |shape: Shape, dtype: DType, scratch: bool| {
            debug_assert_eq!(dtype.size(), 4, "the result buffer packs 32-bit words");
            if on_gpu {
                next[scratch as usize] = next[scratch as usize].next_multiple_of(SLOT_ALIGN_WORDS);
            }
            let r = Region {
                word: next[scratch as usize],
                shape,
                dtype,
                scratch,
            };
            next[scratch as usize] = r.end();
            r
        };
        let keep_cloud = ranked.is_none_or(|(_, k)| k);
        let grasps = region([samples, GRASP_STRIDE].into(), DType::F32, on_gpu);
        let sample_rows = region([samples].into(), DType::U32, on_gpu);
        let cloud = region([n, 3].into(), DType::F32, !keep_cloud);
        let mean_scale = region([4].into(), DType::F32, false);
        let depth_fit = region([crate::ops::depth_fit::OUT_WORDS].into(), DType::F32, false);
        let gaussians = sh_coeffs.map(|k| GaussianRegions {
            xyz: region([n, 3].into(), DType::F32, false),
            opacity: region([n, 1].into(), DType::F32, false),
            scaling: region([n, 3].into(), DType::F32, false),
            rotation: region([n, 4].into(), DType::F32, false),
            shs: region([n, k, 3].into(), DType::F32, false),
        });
        let ranked = ranked.map(|(w, _)| region([w].into(), DType::U32, false));
        ResultLayout {
            grasps,
            sample_rows,
            cloud,
            ranked,
            mean_scale,
            depth_fit,
            gaussians,
            total: next[0],
            scratch_total: next[1],
        }
    }

    /// Every region by name, in buffer order (the result buffer's, then the scratch buffer's).
    pub fn regions(&self) -> Vec<(&'static str, &Region)> {
        let mut v = vec![
            ("grasps", &self.grasps),
            ("sample_rows", &self.sample_rows),
            ("cloud", &self.cloud),
            ("mean_scale", &self.mean_scale),
            ("depth_fit", &self.depth_fit),
        ];
        if let Some(g) = &self.gaussians {
            v.extend(g.regions());
        }
        if let Some(r) = &self.ranked {
            v.push(("ranked", r));
        }
        v.sort_by_key(|(_, r)| (r.scratch, r.word));
        v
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
            depth_fit: self.depth_fit.f32s(words),
            gaussians: self.gaussians.as_ref().map(|g| {
                [&g.xyz, &g.opacity, &g.scaling, &g.rotation, &g.shs].map(|r| r.f32s(words))
            }),
            ranked: self.ranked.as_ref().map(|r| r.words(words)),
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
    /// With a depth image: the fit recorded before the transform, whose σ the transform reads on the device.
    fit: Option<FitPlan>,
}

/// A crop's depth fit (`ops::depth_fit`): its camera, its depth input and what collect needs of it.
struct FitPlan {
    geometry: DepthFitGeometry,
    /// The depth under the crop's mask (`encode_depth`) and the mask's pixels.
    depth: Vec<f32>,
    area: usize,
    /// Valid depth pixels under the mask (for the error of a failed fit).
    valid: usize,
    /// The output-frame direction the fitted offset δ moves the cloud's mean along (per metre of δ).
    dir: [f64; 3],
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
        let layout = if opts.keep_gaussians {
            ResultLayout::with_gaussians(samples, n, w.tgs.decoder.sh_coefs())
        } else {
            ResultLayout::new(samples, n)
        };
        // The GPU checks always test the open hand: without the collision check the host post-processes.
        let on_gpu = match opts.post_device {
            PostDevice::Gpu => true,
            PostDevice::Cpu => false,
            PostDevice::Auto => !ctx.is_software(),
        } && opts.post.collision
            && opts.post.geometric.is_some();
        let ranked_layout = on_gpu.then(|| {
            ResultLayout::ranked(
                samples,
                n,
                opts.keep_gaussians.then(|| w.tgs.decoder.sh_coefs()),
                ranked_words(samples, opts.post.top_k),
                opts.keep_cloud,
            )
        });
        let scorer = match (&ranked_layout, &opts.post.geometric) {
            (Some(_), Some(go)) => Some((GraspScorer::new(ctx)?, variants_of(go))),
            _ => None,
        };
        let result = ctx.upload(&vec![0u32; layout.total], &[layout.total], DType::U32)?;
        let scratch_words = ranked_layout.as_ref().map_or(1, |l| l.scratch_total.max(1));
        let scratch = ctx.upload(&vec![0u32; scratch_words], &[scratch_words], DType::U32)?;
        let slot = tgs.new_inputs(ctx)?;
        Ok(Pipeline {
            opts,
            cond: CondCamera::default(),
            tgs,
            cgn,
            n,
            layout,
            ranked_layout,
            scratch: std::cell::RefCell::new(scratch),
            scorer,
            result: std::cell::RefCell::new(result),
            slots: std::cell::RefCell::new(vec![slot]),
            injected: ctx.upload_f32(&vec![0f32; 3 * n], &[n, 3])?,
            depth_in: std::cell::RefCell::new(Vec::new()),
        })
    }

    /// Input sets and result space for `k` crops per frame: created only when `k` exceeds every earlier frame's.
    fn reserve(&self, ctx: &Context, k: usize) -> Result<()> {
        let mut slots = self.slots.borrow_mut();
        while slots.len() < k {
            slots.push(self.tgs.new_inputs(ctx)?);
        }
        for (buf, words) in [
            (&self.result, k * self.widest_slot()),
            (&self.scratch, k * self.scratch_words()),
        ] {
            if buf.borrow().numel() < words {
                *buf.borrow_mut() = ctx.upload(&vec![0u32; words], &[words], DType::U32)?;
            }
        }
        Ok(())
    }

    /// Words from one crop's part of the result buffer to the next's in a frame of layout `lay` (its `total`,
    /// aligned for binding).
    fn slot_words(lay: &ResultLayout) -> usize {
        lay.total.next_multiple_of(SLOT_ALIGN_WORDS)
    }

    /// The layout of a frame post-processed on the GPU when `on_gpu`, else the host's.
    fn layout_for(&self, on_gpu: bool) -> &ResultLayout {
        match (&self.ranked_layout, on_gpu) {
            (Some(l), true) => l,
            _ => &self.layout,
        }
    }

    /// Result-buffer words per crop that cover either layout.
    fn widest_slot(&self) -> usize {
        let r = self.ranked_layout.as_ref().map_or(0, Self::slot_words);
        r.max(Self::slot_words(&self.layout))
    }

    /// Words from one crop's part of the scratch buffer to the next's.
    fn scratch_words(&self) -> usize {
        self.ranked_layout
            .as_ref()
            .map_or(0, |l| l.scratch_total)
            .next_multiple_of(SLOT_ALIGN_WORDS)
    }

    /// Crop `k`'s parts of the result and scratch buffers in a frame of layout `lay`.
    fn result_slot(&self, k: usize, lay: &ResultLayout) -> Slot {
        let at = |t: &Tensor, words: usize| Tensor {
            buf: t.buf.clone(),
            shape: [words].into(),
            dtype: DType::U32,
            offset: t.offset + 4 * (k * words) as u64,
        };
        Slot {
            res: at(&self.result.borrow(), Self::slot_words(lay)),
            scratch: at(&self.scratch.borrow(), self.scratch_words()),
        }
    }

    /// The uploaded reconstruction model (for benches that time it stage by stage).
    pub fn tgs(&self) -> &Tgs {
        &self.tgs
    }

    /// The number of points the grasp network sees per frame (the dense reconstruction's).
    pub fn points(&self) -> usize {
        self.n
    }

    /// Words a frame of `crops` crops (segments) without a depth image reads back: one aligned result part per
    /// crop.
    pub fn readback_words(&self, crops: usize) -> usize {
        crops * Self::slot_words(self.layout_for(true))
    }

    /// Where each part of the frame's result buffer lives when the host post-processes.
    pub fn result_layout(&self) -> &ResultLayout {
        &self.layout
    }

    /// The layout of a frame post-processed on the GPU (`PipelineOptions::post_device`; None when this
    /// pipeline's frames are post-processed on the host). A depth frame always is.
    pub fn ranked_layout(&self) -> Option<&ResultLayout> {
        self.ranked_layout.as_ref()
    }

    /// Run one frame: [`Pipeline::submit`] then [`Pipeline::collect`].
    pub fn run(&self, ctx: &Context, frame: &Frame) -> Result<FrameGrasps> {
        let t = self.submit(ctx, frame)?;
        self.collect(ctx, t)
    }

    /// Run every selected segment of a frame with a segmentation map: [`Pipeline::submit_segments`] then
    /// [`Pipeline::collect_segments`].
    pub fn run_segments(&self, ctx: &Context, frame: &Frame) -> Result<SegmentsGrasps> {
        let t = self.submit_segments(ctx, frame)?;
        self.collect_segments(ctx, t)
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
        let t = self.submit_inner(ctx, frame, Some(cloud), false)?;
        self.collect(ctx, t)
    }

    /// Preprocess, upload and submit a frame without waiting for it: the returned ticket is collected later
    /// ([`Pipeline::collect`]), so a loop can keep N frames in flight and prepare frame k+1 while the GPU runs
    /// frame k. Frames in flight share the pipeline's intermediates and result buffer safely (the queue runs
    /// submissions in order, and each frame's result is copied into its own staging buffer in its submission);
    /// each ticket holds that staging buffer, so N tickets in flight hold N (pooled: after the first N frames,
    /// none is created). With `Scale::Depth` the depth fit is recorded into the same submission (nothing waits).
    /// A frame whose segmentation map selects several segments is an error here:
    /// [`Pipeline::submit_segments`] takes it.
    pub fn submit(&self, ctx: &Context, frame: &Frame) -> Result<Ticket> {
        self.submit_inner(ctx, frame, None, false)
    }

    /// [`Pipeline::submit`] for a frame with a segmentation map, every selected segment at once: each segment is
    /// cropped (its own box), preprocessed and written into its own input set, and ONE submission records, per
    /// segment in turn, its reconstruction, its frame transform (its own scale), Contact-GraspNet and the copy
    /// into its own part of the result buffer; one readback. The intermediates are the pool's, reused from one
    /// segment to the next in command order. Input sets and result space grow to the largest segment count seen,
    /// so a steady loop allocates nothing. Collect with [`Pipeline::collect_segments`].
    pub fn submit_segments(&self, ctx: &Context, frame: &Frame) -> Result<Ticket> {
        if frame.segmap.is_none() {
            return Err(Error::input(
                "submit_segments needs a frame with a segmentation map (Frame::segmap)",
            ));
        }
        self.submit_inner(ctx, frame, None, true)
    }

    /// Wait for a submitted frame (only for its own submission, not for frames submitted after it), then
    /// post-process it on the CPU. Tickets may be collected in any order.
    pub fn collect(&self, ctx: &Context, t: Ticket) -> Result<FrameGrasps> {
        if t.segments.len() != 1 {
            return Err(Error::input(format!(
                "the ticket holds {} segments: collect it with collect_segments",
                t.segments.len()
            )));
        }
        let mut all = self.collect_all(ctx, t)?;
        Ok(all.pop().expect("one segment").1)
    }

    /// [`Pipeline::collect`] for every segment of a ticket, in the order selected (id 0 for a frame without a
    /// segmentation map, with the object mask's pixels). Each segment is post-processed on its own cloud.
    pub fn collect_segments(&self, ctx: &Context, t: Ticket) -> Result<SegmentsGrasps> {
        let all = self.collect_all(ctx, t)?;
        let counts = all.first().map(|(_, r)| r.counts).unwrap_or_default();
        let timings_ms = all
            .first()
            .map(|(_, r)| r.timings_ms.clone())
            .unwrap_or_default();
        Ok(SegmentsGrasps {
            segments: all
                .into_iter()
                .map(|(id, result)| {
                    let (id, pixels) =
                        id.unwrap_or((0, result.mask.iter().filter(|&&m| m).count()));
                    SegmentGrasps { id, pixels, result }
                })
                .collect(),
            counts,
            timings_ms,
        })
    }

    /// The readback, split per segment, checked and post-processed.
    #[allow(clippy::type_complexity)]
    fn collect_all(
        &self,
        ctx: &Context,
        t: Ticket,
    ) -> Result<Vec<(Option<(u32, usize)>, FrameGrasps)>> {
        let Ticket {
            pending,
            mut timings,
            c0,
            gpu_start,
            world,
            scale_source,
            injected,
            on_gpu,
            segments,
            scene,
        } = t;
        let lay = self.layout_for(on_gpu);
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.wait_readback(pending)?);
        timings.insert(
            1,
            (
                if on_gpu {
                    "GPU (reconstruction + grasp network + post-processing + readback)"
                } else {
                    "GPU (reconstruction + grasp network + readback)"
                }
                .to_string(),
                ms(gpu_start),
            ),
        );
        let (total, stride) = (lay.total, Self::slot_words(lay));
        if words.len() != segments.len() * stride {
            return Err(Error::Device(format!(
                "the frame's readback has {} words, {} segments of {stride}",
                words.len(),
                segments.len()
            )));
        }
        let t = Instant::now();
        let outputs = (0..segments.len())
            .map(|k| {
                self.network_output(
                    &words[k * stride..k * stride + total],
                    lay,
                    segments[k].offset,
                    segments[k].fit,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let mut out = Vec::with_capacity(segments.len());
        for (k, (seg, (net, prepared, scale, depth_fit, offset))) in
            segments.into_iter().zip(&outputs).enumerate()
        {
            // The frame's other objects are obstacles: their clouds, moved into this one's network frame (on
            // the device when post-processed there).
            let w = &words[k * stride..k * stride + total];
            let (grasps, stats, cloud) = if on_gpu {
                self.ranked_grasps(lay, w, prepared)?
            } else {
                let clouds: Vec<&Prepared> = outputs.iter().map(|o| &o.1).collect();
                let neighbours = neighbour_points(&clouds, k);
                let around: Vec<f32> = scene
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| (v as f64 - prepared.mean[i % 3]) as f32)
                    .collect();
                self.postprocess(net, prepared, &neighbours, &around)
            };
            let (net, prepared, scale) = (net.clone(), prepared.clone(), *scale);
            let gaussians = match injected {
                true => None,
                false => self.frame_gaussians(w, lay, &seg, scale, *offset)?,
            };
            out.push((
                seg.id,
                FrameGrasps {
                    grasps,
                    stats,
                    frame: if world { "world" } else { "camera" },
                    scale,
                    scale_source,
                    depth_fit: depth_fit.clone(),
                    mask_source: seg.pre.mask_source,
                    crop: seg.pre.crop,
                    intrinsics: seg.intrinsics,
                    mask: seg.pre.mask,
                    cloud,
                    gaussians,
                    net,
                    prepared,
                    timings_ms: Vec::new(),
                    counts: Counts::default(),
                    stages: stages_for(self.record(), !injected, on_gpu),
                },
            ));
        }
        let post = match on_gpu {
            true => "post-processing (on the GPU; the host unpacks the ranked grasps)",
            false => "post-processing (CPU)",
        };
        timings.push((post.to_string(), ms(t)));
        let counts = ctx.counts() - c0;
        for (_, r) in &mut out {
            r.timings_ms = timings.clone();
            r.counts = counts;
        }
        Ok(out)
    }

    /// A frame, step by step: CPU preprocessing (one crop per selected segment) → upload each crop's inputs into
    /// its own set → the frame transforms (with `--depth`, each crop's depth input uploaded too) → ONE
    /// submission recording, crop by crop, the reconstruction, the depth fit (`--depth`), the frame transform,
    /// Contact-GraspNet and the copies into the crop's part of the result buffer, with its readback requested →
    /// the ticket; `collect` then waits, post-processes on the CPU and builds the result.
    fn submit_inner(
        &self,
        ctx: &Context,
        frame: &Frame,
        injected: Option<&[f32]>,
        many: bool,
    ) -> Result<Ticket> {
        let c0 = ctx.counts();
        let mut timings = Vec::new();
        let t = Instant::now();
        let preps = self.prepare(frame)?;
        if preps.len() != 1 && (!many || injected.is_some()) {
            return Err(Error::input(format!(
                "the frame's segmentation map selects {} segments; Pipeline::run / submit take one (use \
                 run_segments / submit_segments)",
                preps.len()
            )));
        }
        // With a depth image, the scene around the objects (the table, unselected objects) is their support
        // and obstacles.
        let masks: Vec<&[bool]> = preps.iter().map(|(_, p)| p.pre.mask.as_slice()).collect();
        let scene = scene_points(frame, &masks, &preps[0].1.intrinsics)?;
        timings.push(("preprocess".to_string(), ms(t)));

        let k = preps.len();
        self.reserve(ctx, k)?;
        let gpu_start = Instant::now();
        let slots = self.slots.borrow();
        self.upload_inputs(ctx, &slots, &preps, injected)?;
        let transforms = self.frame_transforms(ctx, frame, &preps)?;
        let depth_in = self.depth_in.borrow();
        // A depth frame's scene (the table, unselected objects) and its fitted offsets are the host's: its
        // post-processing stays there.
        let on_gpu = self.ranked_layout.is_some() && !matches!(frame.scale, Scale::Depth(_));
        let lay = self.layout_for(on_gpu);
        let t_record = Instant::now();
        let mut st = ctx.stage("image → grasps");
        for (i, transform) in transforms.iter().enumerate() {
            let res = self.result_slot(i, lay);
            // This crop's reconstruction is dropped at the end of its turn, so the next crop's reuses its buffers.
            let recon;
            let cloud_tgs = match injected {
                Some(_) => &self.injected,
                None => {
                    recon = self.record_reconstruction(&mut st, &slots[i])?;
                    self.record_gaussians_copy(&mut st, &recon, &res, lay)?;
                    recon.points()
                }
            };
            let net_in = self.record_frame_transform(
                &mut st,
                cloud_tgs,
                transform,
                depth_in.get(i),
                &res,
                lay,
            )?;
            let g = self.record_grasp_network(&mut st)?;
            self.record_result_copy(&mut st, &g, &net_in, &res, lay)?;
        }
        if on_gpu {
            for i in 0..k {
                self.record_post(&mut st, lay, i, k)?;
            }
        }
        let recorded = ms(t_record);
        let pending = self.submit_with_read_back(ctx, st, k, lay)?;
        timings.push((RECORD_TIMING.to_string(), recorded));
        let world = preps[0].1.pose.is_some();
        Ok(Ticket {
            pending,
            timings,
            c0,
            gpu_start,
            world,
            scale_source: frame.scale.name(),
            injected: injected.is_some(),
            on_gpu,
            scene,
            segments: preps
                .into_iter()
                .zip(transforms)
                .map(|((id, prep), tr)| SegmentTicket {
                    id,
                    offset: tr.offset,
                    map: tr.map,
                    fit: tr.fit.map(|f| (f.valid, f.dir)),
                    pre: prep.pre,
                    intrinsics: prep.intrinsics,
                })
                .collect(),
        })
    }

    /// Step 1 (CPU): the frame's crops — one per selected segment of its segmentation map (checked: the map's
    /// size, the ids, each segment's pixels), else one for its mask — each preprocessed.
    #[allow(clippy::type_complexity)]
    fn prepare(&self, frame: &Frame) -> Result<Vec<(Option<(u32, usize)>, Prepped)>> {
        match (&frame.segmap, &frame.mask) {
            (Some(_), Some(_)) => Err(Error::input(
                "a frame takes an object mask or a segmentation map with a segment, not both",
            )),
            (Some(sm), None) => {
                if (sm.width, sm.height) != (frame.image.width, frame.image.height) {
                    return Err(Error::input(format!(
                        "segmentation map is {}×{}, the image is {}×{}",
                        sm.width, sm.height, frame.image.width, frame.image.height
                    )));
                }
                let selected = sm.selected()?;
                // Several objects must share one camera to sit in one frame: the given intrinsics, else TGS's
                // camera over the whole image (one segment keeps the camera over its own crop, as a mask does).
                let k = match (frame.intrinsics, selected.len()) {
                    (Some(k), _) => Some(k),
                    (None, 1) => None,
                    (None, _) => Some(whole_image_intrinsics(
                        frame.image.width,
                        frame.image.height,
                        &self.cond,
                    )),
                };
                selected
                    .into_iter()
                    .map(|(id, n)| {
                        let m = sm.mask_of(id)?;
                        Ok((Some((id, n)), self.prepare_one(frame, Some(&m), k)?))
                    })
                    .collect()
            }
            (None, m) => Ok(vec![(
                None,
                self.prepare_one(frame, m.as_ref(), frame.intrinsics)?,
            )]),
        }
    }

    /// One crop: crop, pad and resize the image to TGS's condition image; the map from TGS's frame to the real
    /// camera (and the world, with a pose).
    fn prepare_one(
        &self,
        frame: &Frame,
        mask: Option<&Mask>,
        intrinsics: Option<Intrinsics>,
    ) -> Result<Prepped> {
        let cut = cut(&frame.image, mask)?;
        // Every input is checked before the frame's first upload (`Frame::validate`).
        check_frame_inputs(frame, &cut.mask, "the depth image")?;
        let (k, view) = match intrinsics {
            Some(k) => (k, self.opts.cond_view),
            None => (default_intrinsics(&cut.crop, &self.cond), CondView::Crop),
        };
        // Warped, the pixels are the virtual camera's own view: the map the grasps go through is exact.
        let (pre, map) = match view {
            CondView::Crop => {
                let map = FrameMap::new(&cut.crop, &k, &self.cond)?;
                (cut.crop_resize(&frame.image), map)
            }
            CondView::Warp => {
                let map = warp_view(&cut, &frame.image, &k, &self.cond)?;
                let mut pre = cut.warp(&frame.image, &map.homography())?;
                pre.crop = map.crop;
                (pre, map)
            }
        };
        let image = cond_from_rgba(&pre.cond_rgba, COND_SIZE)?;
        let pose = frame.camera_pose.map(camera_to_world).transpose()?;
        Ok(Prepped {
            pre,
            image,
            intrinsics: k,
            map,
            pose,
        })
    }

    /// Step 2: each crop's condition image and camera into its own input set (or the injected cloud into its
    /// buffer).
    #[allow(clippy::type_complexity)]
    fn upload_inputs(
        &self,
        ctx: &Context,
        slots: &[TgsInputs],
        preps: &[(Option<(u32, usize)>, Prepped)],
        injected: Option<&[f32]>,
    ) -> Result<()> {
        match injected {
            Some(c) => ctx.write(&self.injected, c),
            None => preps.iter().zip(slots).try_for_each(|((_, p), slot)| {
                self.tgs
                    .write_inputs_into(ctx, slot, &p.image, &self.cond, self.record())
            }),
        }
    }

    /// Step 3: each crop's frame transform (map and scale). With `--depth` the scale is fitted on the device
    /// (`ops::depth_fit`, recorded after the crop's reconstruction in the frame's one submission), so the crop's
    /// depth input (the depth under its mask) is written here into its own buffer.
    #[allow(clippy::type_complexity)]
    fn frame_transforms(
        &self,
        ctx: &Context,
        frame: &Frame,
        preps: &[(Option<(u32, usize)>, Prepped)],
    ) -> Result<Vec<FrameTransform>> {
        let t = preps
            .iter()
            .map(|(_, p)| self.frame_transform(frame, p))
            .collect::<Result<Vec<_>>>()?;
        let mut inputs = self.depth_in.borrow_mut();
        for (i, plan) in t.iter().enumerate() {
            let Some(plan) = &plan.fit else { continue };
            let px = plan.depth.len();
            if inputs.len() <= i {
                inputs.push(ctx.upload_f32(&plan.depth, &[px])?);
            } else if inputs[i].numel() != px {
                inputs[i] = ctx.upload_f32(&plan.depth, &[px])?;
            } else {
                ctx.write(&inputs[i], &plan.depth)?;
            }
        }
        Ok(t)
    }

    /// One crop's frame transform, with its depth fit's plan when the scale is fitted to depth.
    fn frame_transform(&self, frame: &Frame, prep: &Prepped) -> Result<FrameTransform> {
        let map = &prep.map;
        // The map is p ↦ s·(R·p + d_eff·axis) + offset·axis (camera frame); with a pose, world = R_w·cam + t_w.
        // The kernel applies s·(A·p + t0) and centres; the constant part c only moves the mean, which it takes out
        // again, so c is added back to the mean on the host (a depth fit's offset once its outcome is read back).
        let t1 = map.axis.map(|v| v * map.distance_per_scale);
        let (scale, fit) = match &frame.scale {
            Scale::Nominal => (MapScale::Fixed(1.0), None),
            Scale::CameraDistance(d) => {
                (MapScale::Fixed((d / map.distance_per_scale) as f32), None)
            }
            Scale::ObjectSize(m) => (MapScale::FitExtent(*m as f32), None),
            Scale::Depth(depth) => {
                let (w, h) = (map.crop.width, map.crop.height);
                if (depth.width, depth.height) != (w, h) || prep.pre.mask.len() != w * h {
                    return Err(Error::input(format!(
                        "the depth image is {}×{}, the object mask {} pixels; expected the image's size {w}×{h}",
                        depth.width,
                        depth.height,
                        prep.pre.mask.len()
                    )));
                }
                let (enc, area) = encode_depth(&depth.metres, &prep.pre.mask);
                let valid = enc.iter().filter(|&&z| z > 0.0).count();
                let dir = match &prep.pose {
                    Some(p) => p.rotate(map.axis),
                    None => map.axis,
                };
                let plan = FitPlan {
                    geometry: depth_fit_geometry(map),
                    depth: enc,
                    area,
                    valid,
                    dir,
                };
                // the scale comes from the fit's buffer (`transform_points_scaled`)
                (MapScale::Fixed(1.0), Some(plan))
            }
        };
        let (a, t0, offset) = match &prep.pose {
            Some(p) => (p.rotate_mat(&map.r), p.rotate(t1), p.t),
            None => (map.r, t1, [0.0; 3]),
        };
        let map = PointMap {
            a: a.map(|row| row.map(|v| v as f32)),
            t0: t0.map(|v| v as f32),
            scale,
        };
        Ok(FrameTransform { map, offset, fit })
    }

    /// What a frame records of the reconstruction: the whole forward when its Gaussians are kept, else
    /// `PipelineOptions::record`.
    fn record(&self) -> Record {
        if self.opts.keep_gaussians {
            Record::Whole
        } else {
            self.opts.record
        }
    }

    /// Step 4 (recorded): the reconstruction, as much of it as the frame's outputs ask for (`record`).
    fn record_reconstruction(&self, st: &mut Stage, inp: &TgsInputs) -> Result<Recon> {
        Ok(match self.record() {
            Record::Points => Recon::Points(self.tgs.forward_points_from(st, inp)?),
            Record::Whole => Recon::Whole(Box::new(self.tgs.forward_from(st, inp)?)),
        })
    }

    /// Step 4b (recorded, with `keep_gaussians`): the Gaussians into the crop's part `res` of the result buffer.
    fn record_gaussians_copy(
        &self,
        st: &mut Stage,
        recon: &Recon,
        res: &Slot,
        lay: &ResultLayout,
    ) -> Result<()> {
        let (Some(l), Recon::Whole(o)) = (&lay.gaussians, recon) else {
            return Ok(());
        };
        let g = &o.gaussians;
        for (t, r) in [
            (&g.xyz, &l.xyz),
            (&g.opacity, &l.opacity),
            (&g.scaling, &l.scaling),
            (&g.rotation, &l.rotation),
            (&g.shs, &l.shs),
        ] {
            st.copy(t, &res.at(r))?;
        }
        Ok(())
    }

    /// Step 5 (recorded): with a depth image, the fit of the crop's scale and offset to it (`ops::depth_fit`;
    /// its outcome copied into the crop's part `res` of the result buffer); then TGS's cloud → the output frame at
    /// metric scale (the fit's σ read on the device, else the host's), centred, written straight into
    /// Contact-GraspNet's input buffer (returned); the mean and scale go to `res`.
    fn record_frame_transform(
        &self,
        st: &mut Stage,
        cloud_tgs: &Tensor,
        tr: &FrameTransform,
        depth_in: Option<&Tensor>,
        res: &Slot,
        lay: &ResultLayout,
    ) -> Result<Tensor> {
        let net_in = self.cgn.input_view(self.n);
        let mean_scale = res.at(&lay.mean_scale);
        match (&tr.fit, depth_in) {
            (Some(plan), Some(depth)) => {
                let fit = depth_fit(st, cloud_tgs, depth, plan.area, &plan.geometry)?;
                transform_points_scaled(st, cloud_tgs, &tr.map, &fit, &net_in, &mean_scale)?;
                st.copy(&fit, &res.at(&lay.depth_fit))?;
            }
            (Some(_), None) => {
                return Err(Error::Device(
                    "a depth frame's crop has no depth input".into(),
                ))
            }
            (None, _) => transform_points(st, cloud_tgs, &tr.map, &net_in, &mean_scale)?,
        }
        Ok(net_in)
    }

    /// Step 6 (recorded): Contact-GraspNet on its input buffer.
    fn record_grasp_network(&self, st: &mut Stage) -> Result<GpuForward> {
        self.cgn.record(st, self.n)
    }

    /// Step 7 (recorded): the parts the host needs into the result buffer (the mean and scale are already there).
    fn record_result_copy(
        &self,
        st: &mut Stage,
        g: &GpuForward,
        net_in: &Tensor,
        res: &Slot,
        l: &ResultLayout,
    ) -> Result<()> {
        st.copy(&g.grasps, &res.at(&l.grasps))?;
        st.copy(&g.idx0, &res.at(&l.sample_rows))?;
        st.copy(net_in, &res.at(&l.cloud))
    }

    /// Step 7b (recorded, post-processing on the GPU): crop `i` of `crops`' scene geometry from its network cloud
    /// (with the other crops' clouds as obstacles), the grasp checks of its network rows, the ranking, NMS and
    /// top-k, and each kept grasp's network row, into its `ranked` region.
    fn record_post(
        &self,
        st: &mut Stage,
        lay: &ResultLayout,
        i: usize,
        crops: usize,
    ) -> Result<()> {
        let (Some((scorer, variants)), Some(go), Some(ranked)) =
            (&self.scorer, &self.opts.post.geometric, &lay.ranked)
        else {
            return Err(Error::Device(
                "a frame post-processed on the GPU without its scorer".into(),
            ));
        };
        let res = self.result_slot(i, lay);
        let (grasps, rows, cloud) = (
            res.at(&lay.grasps),
            res.at(&lay.sample_rows),
            res.at(&lay.cloud),
        );
        let neighbours = if crops > 1 {
            let (clouds, stride) = if lay.cloud.scratch {
                (self.scratch.borrow().clone(), self.scratch_words())
            } else {
                (self.result.borrow().clone(), Self::slot_words(lay))
            };
            let means = self.result.borrow().clone();
            let at = |buf, stride, word| Slots { buf, stride, word };
            Some(crate::ops::neighbour_points::neighbour_points(
                st,
                at(&clouds, stride, lay.cloud.word),
                at(&means, Self::slot_words(lay), lay.mean_scale.word),
                self.n,
                crops,
                i,
            )?)
        } else {
            None
        };
        let scene = cloud_geometry(st, &cloud, neighbours.as_ref())?;
        let samples = lay.grasps.shape[0];
        let scored = scorer.record_scene(st, &scene, &grasps, samples, variants, go)?;
        let list = grasp_rank(st, &grasps, &scored, None, None, &self.opts.post, go)?;
        // The kept grasps' own network rows and sample rows ride beside the list (pooled, then copied: the
        // region's parts need not sit at a binding's alignment).
        let parts = RankedParts::new(samples, self.opts.post.top_k);
        let at = IndexList {
            count_word: 0,
            first: RANK_HEADER,
            stride: RANK_STRIDE,
        };
        let kept_rows = st.alloc(&[parts.cap, GRASP_STRIDE], DType::F32)?;
        gather_rows(st, &list.out, at, &grasps, &kept_rows)?;
        let kept_samples = st.alloc(&[parts.cap], DType::U32)?;
        gather_rows(st, &list.out, at, &rows, &kept_samples)?;
        let region = res.at(ranked);
        let part = |r: &std::ops::Range<usize>, dtype| Tensor {
            buf: region.buf.clone(),
            shape: [r.len()].into(),
            dtype,
            offset: region.offset + 4 * r.start as u64,
        };
        st.copy(&list.out, &part(&parts.rank, DType::U32))?;
        st.copy(&kept_rows, &part(&parts.rows, DType::F32))?;
        st.copy(&kept_samples, &part(&parts.sample_rows, DType::U32))?;
        st.copy(&scene.header, &part(&parts.header, DType::U32))
    }

    /// Step 8: the result buffer's copy to the host rides in the same submission; its map is requested, and
    /// `collect` waits for it (one readback).
    fn submit_with_read_back(
        &self,
        ctx: &Context,
        mut st: Stage,
        crops: usize,
        lay: &ResultLayout,
    ) -> Result<PendingReadback> {
        let r = self.result.borrow();
        let used = Tensor {
            buf: r.buf.clone(),
            shape: [crops * Self::slot_words(lay)].into(),
            dtype: DType::U32,
            offset: r.offset,
        };
        let rb = st.read_back(&used);
        let index = st.submit_indexed()?;
        Ok(ctx.start_readback(rb, index))
    }

    /// Step 9a (CPU): the readback, checked, as the network's output, the cloud it saw (with the frame's mean),
    /// the scale the frame transform applied, a depth frame's fit and the host's part of the translation (with
    /// the fit's shift along the ray).
    #[allow(clippy::type_complexity)]
    fn network_output(
        &self,
        words: &[u32],
        lay: &ResultLayout,
        offset: [f64; 3],
        fit: Option<(usize, [f64; 3])>,
    ) -> Result<(CgnOutput, Prepared, f64, Option<DepthFit>, [f64; 3])> {
        let r = lay.slice(words)?;
        // A depth frame's fit first: a failed one explains whatever followed it.
        let mut offset = offset;
        let depth = match fit {
            None => None,
            Some((valid, dir)) => {
                let out = DepthFitOut::from_words(r.depth_fit)?;
                if let Some(e) = depth_fit_error(&out, valid, "the depth image") {
                    return Err(e);
                }
                if !(out.delta.is_finite() && out.sigma.is_finite()) {
                    return Err(Error::input(
                        "the depth fit produced a non-finite scale or offset; check the depth image",
                    ));
                }
                for k in 0..3 {
                    offset[k] += dir[k] * out.delta;
                }
                Some(DepthFit::of(&out))
            }
        };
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
        Ok((net, prepared, st4[3] as f64, depth, offset))
    }

    /// Step 9a' (CPU, with `keep_gaussians`): the crop's Gaussians from its readback `words`, checked, with the
    /// similarity its frame transform applied to the cloud (x ↦ s·(A·x + t0) + offset: `scale` is the one the
    /// transform reported, `offset` the host's constant part with a depth fit's shift along the ray).
    fn frame_gaussians(
        &self,
        words: &[u32],
        lay: &ResultLayout,
        seg: &SegmentTicket,
        scale: f64,
        offset: [f64; 3],
    ) -> Result<Option<crate::pipeline::view3d::FrameGaussians>> {
        let Some([xyz, opacity, scaling, rotation, sh]) = lay.slice(words)?.gaussians else {
            return Ok(None);
        };
        if [xyz, opacity, scaling, rotation, sh]
            .iter()
            .any(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::input(
                "the Gaussian decoder produced non-finite values; check the weights",
            ));
        }
        let n = self.n;
        let sh_degree = crate::render::gaussian_ply::sh_degree_of(sh.len() / (3 * n))?;
        let rows = |v: &[f32], w: usize| -> Vec<[f32; 4]> {
            v.chunks_exact(w)
                .map(|r| std::array::from_fn(|c| r.get(c).copied().unwrap_or(0.0)))
                .collect()
        };
        let three = |v: &[f32]| rows(v, 3).into_iter().map(|r| [r[0], r[1], r[2]]).collect();
        let tgs = crate::render::Gaussians {
            means: three(xyz),
            scales: three(scaling),
            rotations: rows(rotation, 4),
            opacities: opacity.to_vec(),
            sh: sh.to_vec(),
            sh_degree,
        };
        let m = &seg.map;
        Ok(Some(crate::pipeline::view3d::FrameGaussians {
            tgs,
            rotation: m.a.map(|r| r.map(f64::from)),
            scale,
            translation: std::array::from_fn(|c| scale * m.t0[c] as f64 + offset[c]),
        }))
    }

    /// Step 9b (GPU post-processing): the crop's ranked grasps from its readback `words` (layout `lay`), moved
    /// to the output frame with `prepared`'s mean, and the cloud in the output frame (when `keep_cloud`).
    fn ranked_grasps(
        &self,
        lay: &ResultLayout,
        words: &[u32],
        prepared: &Prepared,
    ) -> Result<(Vec<Grasp>, PostStats, Vec<f32>)> {
        let r = lay.slice(words)?;
        let (Some(w), Some(region)) = (r.ranked, &lay.ranked) else {
            return Err(Error::Device(
                "a frame post-processed on the GPU read back no ranked grasps".into(),
            ));
        };
        let parts = RankedParts::new(lay.grasps.shape[0], self.opts.post.top_k);
        if w.len() != parts.total || region.len() != parts.total {
            return Err(Error::Device(format!(
                "the ranked grasps' readback has {} words, expected {}",
                w.len(),
                parts.total
            )));
        }
        // A geometry the kernels could not build is named, not scored against.
        SceneHeader::from_words(&w[parts.header.clone()])?;
        let (kept, stats) = unpack_ranked(&w[parts.rank.clone()])?;
        let rows: &[f32] = bytemuck::cast_slice(&w[parts.rows.clone()]);
        let samples = &w[parts.sample_rows.clone()];
        let grasps = kept
            .iter()
            .enumerate()
            .map(|(j, k)| {
                let row = &rows[j * GRASP_STRIDE..(j + 1) * GRASP_STRIDE];
                let input_row = samples[j] as usize;
                if input_row >= self.n || row.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Device(format!(
                        "ranked grasp {j}: sample row {input_row} of a {}-point cloud, or a non-finite \
                         network row",
                        self.n
                    )));
                }
                let g = grasp_of_row(row, k.index, input_row, prepared.mean);
                Ok(kept_over(g, k, prepared.mean))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((grasps, stats, self.output_cloud(prepared)))
    }

    /// `prepared`'s cloud in the output frame (its mean added back), when the frame keeps its cloud.
    fn output_cloud(&self, prepared: &Prepared) -> Vec<f32> {
        if !self.opts.keep_cloud {
            return Vec::new();
        }
        let mean = prepared.mean;
        prepared
            .points
            .chunks_exact(3)
            .flat_map(|p| (0..3).map(move |k| (p[k] as f64 + mean[k]) as f32))
            .collect()
    }

    /// Step 9b (CPU): the same post-processing as `grasp-cloud` (geometry checks on the network's cloud, the
    /// reconstruction as the target), with `neighbours` (the frame's other segments) as more obstacles and
    /// `scene` (a depth image's pixels of no object: `scene_points`) as the support and obstacles, both in this
    /// cloud's network frame; the grasps, best first, and the cloud in the output frame (when `keep_cloud`).
    fn postprocess(
        &self,
        net: &CgnOutput,
        prepared: &Prepared,
        neighbours: &[f32],
        scene: &[f32],
    ) -> (Vec<Grasp>, PostStats, Vec<f32>) {
        let (keep, stats) = postprocess_object(
            &net.grasps,
            &prepared.points,
            neighbours,
            scene,
            &self.opts.post,
        );
        let grasps: Vec<Grasp> = keep
            .iter()
            .map(|k| grasp_from_kept(net, prepared, k))
            .collect();
        (grasps, stats, self.output_cloud(prepared))
    }
}

/// The observed scene around a frame's objects: with a depth image (`Scale::Depth`), its valid pixels outside
/// every mask of `masks` (the selected objects', full resolution), lifted through `k` (the camera the frame was
/// mapped with) and `camera_pose` into
/// the output frame (flat N×3, metres); else none. The table, and any object not selected, as the depth sees
/// them: the support plane and obstacles for the grasps (`postprocess_object`).
pub fn scene_points(frame: &Frame, masks: &[&[bool]], k: &Intrinsics) -> Result<Vec<f32>> {
    let Scale::Depth(depth) = &frame.scale else {
        return Ok(Vec::new());
    };
    let mut free = vec![true; depth.width * depth.height];
    for m in masks {
        for (f, &m) in free.iter_mut().zip(m.iter()) {
            *f &= !m;
        }
    }
    let pose = frame
        .camera_pose
        .map(|m| std::array::from_fn::<f64, 16, _>(|i| m[i / 4][i % 4]));
    let (pts, keep) = crate::io::depth::depth_to_cloud(depth, k, Some(&free), pose.as_ref())?;
    let keep = keep.unwrap_or_default();
    Ok(pts
        .chunks_exact(3)
        .zip(keep)
        .filter(|&(_, k)| k)
        .flat_map(|(p, _)| p.iter().copied())
        .collect())
}

/// Every segment's network cloud but segment `k`'s, moved into segment `k`'s network frame (each cloud is
/// centred on its own mean: a point p of segment j is p + mean_j − mean_k there), flat N×3: the obstacles the
/// open hand at segment `k`'s grasps must clear besides its own object.
pub fn neighbour_points(clouds: &[&Prepared], k: usize) -> Vec<f32> {
    let own = clouds[k].mean;
    clouds
        .iter()
        .enumerate()
        .filter(|&(j, _)| j != k)
        .flat_map(|(_, p)| {
            let d: [f64; 3] = std::array::from_fn(|c| p.mean[c] - own[c]);
            p.points
                .chunks_exact(3)
                .flat_map(move |q| (0..3).map(move |c| (q[c] as f64 + d[c]) as f32))
        })
        .collect()
}

/// TGS's condition camera over the whole `width`×`height` image (the square around it, centred): the one camera
/// the segments of a frame share when no intrinsics are given.
pub fn whole_image_intrinsics(width: usize, height: usize, cond: &CondCamera) -> Intrinsics {
    let side = width.max(height) as f64;
    default_intrinsics(
        &CropBox {
            x0: (width as f64 - side) / 2.0,
            y0: (height as f64 - side) / 2.0,
            side,
            width,
            height,
        },
        cond,
    )
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// `tg-gpu grasp`: every input and output path, checked before any work.
#[derive(Clone, Debug, Default)]
pub struct GraspJob {
    pub image: std::path::PathBuf,
    pub mask: Option<std::path::PathBuf>,
    /// Instance segmentation map of the image's size (`io::segmap`: 0 = background, k = object k); exclusive with
    /// `mask`.
    pub segmap: Option<std::path::PathBuf>,
    /// With `segmap`: which segments (every one by default); each is cropped and reconstructed.
    pub segments: SegmentChoice,
    pub weights: std::path::PathBuf,
    pub dinov2: std::path::PathBuf,
    pub cgn: std::path::PathBuf,
    pub intrinsics: Option<Intrinsics>,
    /// How a frame with intrinsics makes its condition image (`PipelineOptions::cond_view`).
    pub cond_view: CondView,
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
    /// The reconstruction and the grippers through the splatter (`pipeline::view3d`), from the input view; with
    /// `turntable` N, N views `<stem>_<k:03>.png` beside it instead (view 0 the input view).
    pub png_3d: Option<std::path::PathBuf>,
    /// With `png_3d`: the number of views orbiting the object (1 to `view3d::MAX_TURNTABLE`).
    pub turntable: Option<usize>,
    /// With `png_3d`: what it draws (None: `view3d::Source::Gaussians`, which makes the frame record the whole
    /// forward and read its Gaussians back; `Cloud` adds no GPU work).
    pub png_3d_source: Option<crate::pipeline::view3d::Source>,
    /// Where the post-processing runs (`PipelineOptions::post_device`).
    pub post_device: PostDevice,
}

/// The files `--png-3d` writes: the path itself, or with `--turntable N` its N frames (`<stem>_<k:03>.png`).
/// Checked here, before any work: a `.png` path, and 1 to `view3d::MAX_TURNTABLE` views.
pub fn png_3d_paths(
    png_3d: Option<&std::path::Path>,
    turntable: Option<usize>,
) -> Result<Vec<std::path::PathBuf>> {
    use crate::pipeline::view3d::MAX_TURNTABLE;
    let Some(p) = png_3d else {
        return match turntable {
            Some(_) => Err(Error::input(
                "--turntable turns the --png-3d view, and no --png-3d was given",
            )),
            None => Ok(Vec::new()),
        };
    };
    if !p
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        return Err(Error::input(format!(
            "--png-3d `{}`: expected a path ending in .png",
            p.display()
        )));
    }
    match turntable {
        None => Ok(vec![p.to_path_buf()]),
        Some(0) => Err(Error::input("--turntable 0: expected at least 1 view")),
        Some(n) if n > MAX_TURNTABLE => Err(Error::input(format!(
            "--turntable {n}: expected at most {MAX_TURNTABLE} views"
        ))),
        Some(n) => Ok((0..n)
            .map(|k| crate::pipeline::reconstruct::frame_path(p, k))
            .collect()),
    }
}

/// What a job did.
pub struct GraspJobReport {
    /// One entry (id 0) without a segmentation map; else one per selected segment, in the order selected.
    pub segments: Vec<SegmentGrasps>,
    /// Whether the job had a segmentation map (the JSON is then grouped by segment).
    pub segmented: bool,
    pub written: Vec<std::path::PathBuf>,
    /// Points of each reconstruction.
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
        if self.mask.is_some() && self.segmap.is_some() {
            return Err(Error::input(
                "--mask and --segmap: give one (a mask is one object; a segmentation map selects its objects \
                 with --segment K or --segments all)",
            ));
        }
        if self.segmap.is_none() && self.segments != SegmentChoice::All {
            return Err(Error::input(
                "--segment picks a segment of --segmap, and no --segmap was given",
            ));
        }
        for p in [&self.mask, &self.segmap, &self.camera_pose, &self.depth]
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
        for p in png_3d_paths(self.png_3d.as_deref(), self.turntable)? {
            set.output("--png-3d", &p);
        }
        if self.png_3d_source.is_some() && self.png_3d.is_none() {
            return Err(Error::input(
                "--png-3d-source chooses what --png-3d draws, and no --png-3d was given",
            ));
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
        let segmap = match &self.segmap {
            Some(p) => {
                let ids = crate::io::segmap::read_segmap_of(
                    p,
                    image.width,
                    image.height,
                    &format!("the image `{}`", self.image.display()),
                )?;
                let sm = FrameSegmap {
                    width: image.width,
                    height: image.height,
                    ids,
                    segments: self.segments.clone(),
                };
                // Absent ids and too small segments are refused here, before any weight is read.
                sm.selected().map_err(|e| Error::file(p, e.to_string()))?;
                Some(sm)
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
                    .to_mut()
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
            image: image.into(),
            mask,
            intrinsics: self.intrinsics,
            camera_pose,
            scale,
            segmap,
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
    let outline: Vec<u32> = r.mask.iter().map(|&m| m as u32).collect();
    crate::grasp::draw::draw_on(
        photo_rgb(frame),
        &photo_camera(frame, r.intrinsics),
        Some(&outline),
        &[&r.grasps],
        hand,
    )
}

/// `--png` of a segmented frame: every segment's grasps (ranked within the segment) and the outlines of the
/// selected segments, each in its colour, drawn through the one camera the segments share.
pub fn segments_photo_png(
    frame: &Frame,
    r: &SegmentsGrasps,
    hand: &crate::geometry::hand::HandModel,
) -> Result<Vec<u8>> {
    let k = shared_intrinsics(r)?;
    let first = &r.segments[0];
    let outline: Vec<u32> = match &frame.segmap {
        Some(sm) => sm
            .ids
            .iter()
            .map(|&i| {
                if r.segments.iter().any(|s| s.id == i) {
                    i
                } else {
                    0
                }
            })
            .collect(),
        None => first.result.mask.iter().map(|&m| m as u32).collect(),
    };
    let groups: Vec<&[Grasp]> = r
        .segments
        .iter()
        .map(|s| s.result.grasps.as_slice())
        .collect();
    crate::grasp::draw::draw_on(
        photo_rgb(frame),
        &photo_camera(frame, k),
        Some(&outline),
        &groups,
        hand,
    )
}

/// `--png-3d`: every segment's (or the one object's) reconstruction with its grippers, through the camera the
/// frame was mapped with (`view3d::views`: the input view, or `turntable` views about the up axis): its Gaussians
/// where the result has them (`PipelineOptions::keep_gaussians`), else its cloud as splats. CPU only, from the
/// frame's one readback; the result needs its clouds (`PipelineOptions::keep_cloud`), which frame the views.
pub fn pictures_3d(
    frame: &Frame,
    r: &SegmentsGrasps,
    segmented: bool,
    hand: &crate::geometry::hand::HandModel,
    turntable: Option<usize>,
) -> Result<Vec<Vec<u8>>> {
    use crate::pipeline::view3d::{render_views, Object3d};
    let views = views_3d(frame, r, hand, turntable)?;
    let objects: Vec<Object3d> = r
        .segments
        .iter()
        .map(|s| Object3d {
            segment: segmented.then_some(s.id),
            cloud: &s.result.cloud,
            grasps: &s.result.grasps,
            gaussians: s.result.gaussians.as_ref(),
        })
        .collect();
    render_views(&objects, &views, hand)
}

/// The `--png-3d` views of a frame's result (`view3d::views` through the camera the segments share, about the
/// clouds' centroid); what a test projects through to find the grippers.
pub fn views_3d(
    frame: &Frame,
    r: &SegmentsGrasps,
    hand: &crate::geometry::hand::HandModel,
    turntable: Option<usize>,
) -> Result<Vec<crate::pipeline::view3d::View3d>> {
    use crate::pipeline::view3d::{centroid, scene_radius, up_axis, views, Object3d};
    let k = shared_intrinsics(r)?;
    let objects: Vec<Object3d> = r
        .segments
        .iter()
        .map(|s| Object3d {
            segment: None,
            cloud: &s.result.cloud,
            grasps: &s.result.grasps,
            gaussians: None,
        })
        .collect();
    let centre = centroid(&objects)?;
    views(
        &photo_camera(frame, k),
        frame.image.width,
        frame.image.height,
        centre,
        scene_radius(&objects, centre, hand),
        up_axis(frame.camera_pose.is_some()),
        turntable,
    )
}

/// The one camera (intrinsics) every segment of `r` was mapped with: the camera their pictures are drawn through.
fn shared_intrinsics(r: &SegmentsGrasps) -> Result<Intrinsics> {
    let first = r
        .segments
        .first()
        .ok_or_else(|| Error::input("no segment to draw"))?;
    let k = first.result.intrinsics;
    if r.segments.iter().any(|s| s.result.intrinsics != k) {
        return Err(Error::input(
            "the segments were mapped with different intrinsics; they cannot be drawn through one camera",
        ));
    }
    Ok(k)
}

/// The input photo, alpha composited over white.
fn photo_rgb(frame: &Frame) -> image::RgbImage {
    let img = &frame.image;
    image::RgbImage::from_fn(img.width as u32, img.height as u32, |u, v| {
        let i = 4 * (v as usize * img.width + u as usize);
        let a = img.data[i + 3] as u32;
        image::Rgb(
            [0, 1, 2].map(|k| ((img.data[i + k] as u32 * a + 255 * (255 - a) + 127) / 255) as u8),
        )
    })
}

fn photo_camera(frame: &Frame, intrinsics: Intrinsics) -> crate::grasp::draw::Pinhole {
    crate::grasp::draw::Pinhole {
        intrinsics,
        cam_to_world: frame
            .camera_pose
            .map(|m| std::array::from_fn(|i| m[i / 4][i % 4])),
    }
}

/// Run `tg-gpu grasp`: plan the outputs, read the inputs (a segmentation map checked: its size, ids and segment
/// sizes), load and upload the weights, one frame (every selected segment in its one submission), write.
pub fn run_job(ctx: &Context, job: &GraspJob) -> Result<GraspJobReport> {
    job.plan()?;
    let frame = job.frame()?;
    run_job_frame(ctx, job, frame)
}

/// [`run_job`] with the frame already read by [`GraspJob::frame`] (a caller that checks every input before it
/// opens a GPU context).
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
            // `--png-3d` frames its views on the cloud that rides in the readback anyway; only its Gaussians
            // (the default source) add GPU work: the whole forward and their copy into the readback.
            keep_cloud: job.cloud.is_some() || job.png_3d.is_some(),
            keep_gaussians: job.png_3d.is_some()
                && job.png_3d_source.unwrap_or_default()
                    == crate::pipeline::view3d::Source::Gaussians,
            cond_view: job.cond_view,
            post_device: job.post_device,
            ..Default::default()
        },
    )?;
    let setup = ms(t);
    let segmented = frame.segmap.is_some();
    let mut all = if segmented {
        pipe.run_segments(ctx, &frame)?
    } else {
        let r = pipe.run(ctx, &frame)?;
        let pixels = r.mask.iter().filter(|&&m| m).count();
        SegmentsGrasps {
            counts: r.counts,
            timings_ms: r.timings_ms.clone(),
            segments: vec![SegmentGrasps {
                id: 0,
                pixels,
                result: r,
            }],
        }
    };
    all.timings_ms
        .insert(0, ("load + upload weights".to_string(), setup));
    for s in &mut all.segments {
        s.result.timings_ms = all.timings_ms.clone();
    }
    let n_points = pipe.points();
    let frame_doc = match all.segments[0].result.frame {
        "world" => "world frame through --camera-pose (camera-to-world, OpenCV axes), metres",
        _ => "camera frame of the input image (OpenCV axes: x right, y down, z forward), metres",
    };
    let source = job.image.display().to_string();
    let results: Vec<crate::pipeline::cloud::GraspResult> = all
        .segments
        .iter()
        .map(|s| grasp_result(job, &source, &s.result))
        .collect();
    let counts_doc = CountsDoc {
        buffers_created: all.counts.buffers,
        readbacks: all.counts.readbacks,
        submissions: all.counts.submissions,
    };
    let scale_doc = |r: &FrameGrasps| ScaleDoc {
        depth_fit: r.depth_fit.as_ref().map(|f| DepthFitDoc {
            evaluations: f.evaluations,
            inliers: f.inliers,
            observed: f.observed,
            offset_fitted: f.offset_fitted,
            offset_m: f.offset_m,
            rms_m: f.rms_m,
            threshold_m: f.threshold_m,
            visible: f.visible,
        }),
        metres_per_tgs_unit: r.scale,
        nominal: r.scale_source == "nominal",
        source: r.scale_source,
    };
    let crop_doc = |r: &FrameGrasps| CropDoc {
        side: r.crop.side,
        x0: r.crop.x0,
        y0: r.crop.y0,
    };
    if segmented {
        let scene = crate::pipeline::scene::SceneResult {
            segments: all
                .segments
                .iter()
                .zip(results)
                .map(|(s, result)| crate::pipeline::scene::SegmentResult {
                    id: s.id,
                    n_points: s.pixels,
                    result,
                })
                .collect(),
            region: crate::pipeline::cloud::Region::Local,
            forwards: all.segments.len(),
            shared_timings_ms: all.timings_ms.clone(),
        };
        let segmap_source = job
            .segmap
            .as_deref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        let mut doc =
            crate::grasp::output::SceneDoc::new(&scene, &segmap_source, &all.timings_ms, false);
        doc.frame = all.segments[0].result.frame;
        doc.frame_doc = Some(frame_doc);
        doc.region = "crop";
        doc.counts = Some(counts_doc);
        for (d, s) in doc.segments.iter_mut().zip(&all.segments) {
            d.scale = Some(scale_doc(&s.result));
            d.crop = Some(crop_doc(&s.result));
        }
        set.put(&job.out, doc.to_json(&job.out)?)?;
        if let Some(p) = &job.npy {
            set.put(p, crate::grasp::output::scene_npy_bytes(&scene)?)?;
        }
        if let Some(p) = &job.png {
            set.put(p, segments_photo_png(&frame, &all, &job.gripper.hand)?)?;
        }
    } else {
        let r = &all.segments[0].result;
        let result = &results[0];
        let mut doc = GraspDoc::new(result);
        doc.frame = r.frame;
        doc.frame_doc = Some(frame_doc);
        doc.scale = Some(scale_doc(r));
        doc.mask_source = Some(format!("{:?}", r.mask_source));
        doc.crop = Some(crop_doc(r));
        doc.counts = Some(counts_doc);
        set.put(&job.out, doc.to_json(&job.out)?)?;
        if let Some(p) = &job.npy {
            set.put(p, crate::grasp::output::graspnet_npy_bytes(result)?)?;
        }
        if let Some(p) = &job.png {
            set.put(p, photo_png(&frame, r, &job.gripper.hand)?)?;
        }
    }
    let paths_3d = png_3d_paths(job.png_3d.as_deref(), job.turntable)?;
    if !paths_3d.is_empty() {
        let pictures = pictures_3d(&frame, &all, segmented, &job.gripper.hand, job.turntable)?;
        for (p, bytes) in paths_3d.iter().zip(pictures) {
            set.put(p, bytes)?;
        }
    }
    if let Some(p) = &job.cloud {
        // Every segment's cloud in one PLY (they share the output frame), with a `segment` property when
        // segmented.
        let clouds: Vec<(u32, &[f32])> = all
            .segments
            .iter()
            .map(|s| (s.id, s.result.cloud.as_slice()))
            .collect();
        let n: usize = clouds.iter().map(|(_, c)| c.len() / 3).sum();
        let mut el = crate::io::ply::PlyElement::new("vertex", n);
        for (c, name) in ["x", "y", "z"].iter().enumerate() {
            let v: Vec<f32> = clouds
                .iter()
                .flat_map(|(_, cl)| cl.chunks_exact(3).map(move |p| p[c]))
                .collect();
            el.push(crate::io::ply::PlyProperty::scalar_f32(name, &v))?;
        }
        if segmented {
            let v: Vec<f32> = clouds
                .iter()
                .flat_map(|(id, cl)| std::iter::repeat_n(*id as f32, cl.len() / 3))
                .collect();
            el.push(crate::io::ply::PlyProperty::scalar_f32("segment", &v))?;
        }
        let ply = crate::io::ply::Ply {
            format: crate::io::ply::PlyFormat::BinaryLittleEndian,
            comments: vec![format!(
                "tg-gpu grasp: reconstructed cloud, {} frame, metres",
                all.segments[0].result.frame
            )],
            elements: vec![el],
        };
        set.put(p, ply.to_bytes()?)?;
    }
    let written = set.commit()?;
    Ok(GraspJobReport {
        segments: all.segments,
        segmented,
        written,
        n_points,
    })
}

/// A frame's (or one segment's) grasps as the cloud path's result, for the shared documents and exports.
fn grasp_result(
    job: &GraspJob,
    source: &str,
    r: &FrameGrasps,
) -> crate::pipeline::cloud::GraspResult {
    crate::pipeline::cloud::GraspResult {
        scene_source: source.to_string(),
        n_input: r.prepared.rows.len(),
        prepared: r.prepared.clone(),
        net: r.net.clone(),
        sample_mask: None,
        grasps: r.grasps.clone(),
        stats: r.stats.clone(),
        timings_ms: r.timings_ms.clone(),
        world_offset: None,
        gripper: job.post.geometric.is_some().then(|| job.gripper.clone()),
        fallback_enabled: job.post.fallback && job.post.geometric.is_some(),
    }
}
