//! Output formats, all rendered to bytes first and written atomically (temp + rename), so a failed run leaves no
//! partial file:
//! * JSON (`GraspDoc`, serialised once): per grasp the 4×4 pose, widths, score, contact point, approach and
//!   baseline (input frame, metres) and its `fallback` flag (null, "below_threshold" or "unchecked"); the gripper
//!   used (`gripper`: name, hand boxes and numbers, finger depth) and the number of fallbacks returned;
//! * graspnetAPI's 17-column `GraspGroup` array as `.npy` (f64): score, width, height, depth, rotation (3×3
//!   row-major), translation, object id. graspnetAPI's gripper frame has x = approach, y = closing axis, so
//!   R_gn = [a | b | a×b], the translation is the point between the contacts (contact + w_c/2·b), width = |w_c|,
//!   height = the gripper's finger width (2 × `finger.half_width`), depth = how far the fingertips reach past the
//!   contact line (`finger.z1 − tcp_depth`), both from the run's hand (graspnetAPI's defaults 0.02 / 0.02 on the
//!   network-only path, which has no gripper), object id −1 (unknown);
//! * a labelled scene (`--segmap` / `--labels`): `SceneDoc`, the grasps grouped by segment id, and one graspnetAPI
//!   array with the segment id in the object-id column (`scene_npy_bytes`);
//! * `--dump` safetensors: the raw per-point outputs (sampled input rows, points, logits, confidences, approach,
//!   baseline, signed and ReLU'd widths, the 4×4 poses and the 8 head outputs).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::geometry::hand::{Gripper, HandModel};
use crate::grasp::postprocess::PostStats;
use crate::io::npy::npy_bytes;
use crate::ops::build_grasps::GRASP_STRIDE;
use crate::pipeline::cloud::{Grasp, GraspResult, Region};
use crate::pipeline::scene::SceneResult;
use crate::weights::pth::{safetensors_bytes, PtDType, PthTensor};
use crate::{Error, Result};

// The JSON documents. Their keys are declared in alphabetical order and every f32 is written widened to f64
// (0.1f32 as 0.10000000149011612): the files were first produced through serde_json's `Value` (a sorted map that
// holds floats as f64), and they keep that exact text.

/// What `frame` says in a `grasp-cloud` document.
pub const CLOUD_FRAME: &str = "input frame of the cloud, metres; pose = [[R, t], [0, 0, 0, 1]], R columns = baseline, approach×baseline, approach; origin at the gripper base, contact at gripper.hand.tcp_depth along the approach (0.1034 m for the Panda)";

/// The JSON document of `grasp-cloud` and `grasp`. The image path (`grasp`) sets the optional keys and its own
/// `frame`; the cloud path leaves them out.
#[derive(Serialize, Debug, Clone)]
pub struct GraspDoc<'a> {
    /// Image path: what the frame cost the GPU context.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counts: Option<CountsDoc>,
    /// Image path: the square crop of the input image TGS saw.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop: Option<CropDoc>,
    /// Returned grasps that are fallbacks (their `fallback` is set).
    pub fallback: usize,
    pub frame: &'a str,
    /// Image path: `frame` in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_doc: Option<&'a str>,
    /// The gripper the grasps were built and checked for (null on the network-only path).
    pub gripper: Option<GripperDoc<'a>>,
    pub grasps: Vec<GraspEntry>,
    /// Image path: where the object mask came from (`File`, `Alpha`, `WholeFrame`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mask_source: Option<String>,
    pub mean_subtracted: [f64; 3],
    pub n_input_points: usize,
    pub n_network_points: usize,
    pub post: PostDoc,
    /// Image path: the metric scale and where it came from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<ScaleDoc<'a>>,
    pub scene_world_offset: Option<[f64; 3]>,
    pub source: &'a str,
    pub subsample_seed: Option<u64>,
    /// Stage → milliseconds (a repeated stage keeps its last time).
    pub timings_ms: BTreeMap<&'a str, f64>,
}

/// One grasp, best first (`rank` 0).
#[derive(Serialize, Debug, Clone)]
pub struct GraspEntry {
    pub approach: [f64; 3],
    pub baseline: [f64; 3],
    pub confidence: f64,
    pub contact: [f64; 3],
    /// null: passed the checks and the threshold; "below_threshold" / "unchecked": a fallback (`--fallback`).
    pub fallback: Option<&'static str>,
    pub input_row: usize,
    pub logit: f64,
    pub opening: f64,
    pub pose: [[f64; 4]; 4],
    pub rank: usize,
    pub sample_index: usize,
    pub score: f64,
    pub signed_width: f64,
    pub width: f64,
}

/// How many grasps each post-processing step left (`PostStats`).
#[derive(Serialize, Debug, Clone)]
pub struct PostDoc {
    pub after_collision: usize,
    pub after_mask: usize,
    pub after_nms: usize,
    pub after_threshold: usize,
    pub candidates: usize,
    /// Whether failed grasps may come back flagged (`--fallback`).
    pub fallback_enabled: bool,
    pub geometric_ok: usize,
    pub kept: usize,
    pub none_above_threshold: bool,
    pub none_collision_free: bool,
}

impl PostDoc {
    pub fn new(st: &PostStats, fallback_enabled: bool) -> PostDoc {
        PostDoc {
            after_collision: st.after_collision,
            after_mask: st.after_mask,
            after_nms: st.after_nms,
            after_threshold: st.after_threshold,
            candidates: st.candidates,
            fallback_enabled,
            geometric_ok: st.geometric_ok,
            kept: st.kept,
            none_above_threshold: st.none_above_threshold,
            none_collision_free: st.none_collision_free,
        }
    }
}

/// The gripper of a run: its name, its hand as data (the same fields as a gripper file) and the finger depth.
#[derive(Serialize, Debug, Clone)]
pub struct GripperDoc<'a> {
    /// Finger length along the approach, palm to tip (`HandModel::finger_depth`).
    pub finger_depth: f32,
    pub hand: &'a HandModel,
    pub name: &'a str,
}

impl<'a> GripperDoc<'a> {
    pub fn new(g: &'a Gripper) -> GripperDoc<'a> {
        GripperDoc {
            finger_depth: g.hand.finger_depth(),
            hand: &g.hand,
            name: &g.name,
        }
    }
}

/// A frame's GPU cost.
#[derive(Serialize, Debug, Clone)]
pub struct CountsDoc {
    pub buffers_created: usize,
    pub readbacks: usize,
    pub submissions: usize,
}

/// The crop square in the input image's pixels (for a frame warped into its virtual camera, the square that
/// camera stands for: `pipeline::image::FrameGrasps::crop`).
#[derive(Serialize, Debug, Clone)]
pub struct CropDoc {
    pub side: f64,
    pub x0: f64,
    pub y0: f64,
}

/// The metric scale of an image-path frame.
#[derive(Serialize, Debug, Clone)]
pub struct ScaleDoc<'a> {
    /// A depth frame's fit (`pipeline::frames::DepthFit`); absent for the other sources.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_fit: Option<DepthFitDoc>,
    pub metres_per_tgs_unit: f64,
    pub nominal: bool,
    pub source: &'a str,
}

/// What a depth frame's scale fit found (`pipeline::frames::DepthFit`).
#[derive(Serialize, Debug, Clone)]
pub struct DepthFitDoc {
    /// Candidate offsets evaluated.
    pub evaluations: usize,
    /// Observations kept by the final inlier threshold.
    pub inliers: usize,
    /// Visible points that fell on a valid masked depth pixel.
    pub observed: usize,
    /// False when the depth's relief was too small to separate the offset from the scale (offset 0).
    pub offset_fitted: bool,
    /// The fitted shift along the crop centre's ray, metres.
    pub offset_m: f64,
    /// RMS depth residual of the inliers, metres.
    pub rms_m: f64,
    /// The final inlier threshold, metres.
    pub threshold_m: f64,
    /// Reconstruction points judged visible from the camera.
    pub visible: usize,
}

fn wide3(v: [f32; 3]) -> [f64; 3] {
    v.map(|x| x as f64)
}

impl GraspEntry {
    pub fn new(rank: usize, g: &Grasp) -> GraspEntry {
        GraspEntry {
            approach: wide3(g.approach),
            baseline: wide3(g.baseline),
            confidence: g.confidence as f64,
            contact: g.contact,
            fallback: g.fallback.map(|f| f.as_str()),
            input_row: g.input_row,
            logit: g.logit as f64,
            opening: g.signed_width.abs() as f64,
            pose: g.pose,
            rank,
            sample_index: g.sample,
            score: g.score as f64,
            signed_width: g.signed_width as f64,
            width: g.width as f64,
        }
    }
}

impl<'a> GraspDoc<'a> {
    /// The `grasp-cloud` document of a run (the image path's keys unset).
    pub fn new(r: &'a GraspResult) -> GraspDoc<'a> {
        let st = &r.stats;
        GraspDoc {
            counts: None,
            crop: None,
            fallback: fallbacks(&r.grasps),
            frame: CLOUD_FRAME,
            frame_doc: None,
            gripper: r.gripper.as_ref().map(GripperDoc::new),
            grasps: r
                .grasps
                .iter()
                .enumerate()
                .map(|(i, g)| GraspEntry::new(i, g))
                .collect(),
            mask_source: None,
            mean_subtracted: r.prepared.mean,
            n_input_points: r.n_input,
            n_network_points: r.prepared.rows.len(),
            post: PostDoc::new(st, r.fallback_enabled),
            scale: None,
            scene_world_offset: r.world_offset,
            source: &r.scene_source,
            subsample_seed: r.prepared.seed,
            timings_ms: r.timings_ms.iter().map(|(k, v)| (k.as_str(), *v)).collect(),
        }
    }

    /// The document as pretty-printed JSON; an error names `out`, the file it is for.
    pub fn to_json(&self, out: &Path) -> Result<Vec<u8>> {
        serde_json::to_vec_pretty(self)
            .map_err(|e| Error::file(out, format!("cannot serialise the grasps as JSON: {e}")))
    }
}

/// How many of `grasps` are fallbacks (their `fallback` is set).
fn fallbacks(grasps: &[Grasp]) -> usize {
    grasps.iter().filter(|g| g.fallback.is_some()).count()
}

/// The `grasp-cloud` JSON of a run, for the file `out`.
pub fn json_bytes(r: &GraspResult, out: &Path) -> Result<Vec<u8>> {
    GraspDoc::new(r).to_json(out)
}

/// graspnetAPI 17 columns per grasp, object id −1 (unknown); height and depth from the run's hand.
pub fn graspnet_rows(r: &GraspResult) -> Vec<f64> {
    graspnet_rows_of(&r.grasps, r.gripper.as_ref(), -1.0)
}

/// graspnetAPI 17 columns per grasp of `grasps`, with `object_id` in the last column; height and depth from
/// `gripper`'s hand (graspnetAPI's defaults 0.02 / 0.02 without one).
pub fn graspnet_rows_of(grasps: &[Grasp], gripper: Option<&Gripper>, object_id: f64) -> Vec<f64> {
    let (height, depth) = gripper.map_or((0.02, 0.02), |g| {
        let h = &g.hand;
        (
            2.0 * h.finger.half_width as f64,
            (h.finger.z1 - h.tcp_depth) as f64,
        )
    });
    let mut out = Vec::with_capacity(17 * grasps.len());
    for g in grasps {
        let a = g.approach.map(|v| v as f64);
        let b = g.baseline.map(|v| v as f64);
        let c = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let half = g.signed_width as f64 / 2.0;
        let t = [
            g.contact[0] + half * b[0],
            g.contact[1] + half * b[1],
            g.contact[2] + half * b[2],
        ];
        out.extend([g.score as f64, g.signed_width.abs() as f64, height, depth]);
        for row in 0..3 {
            out.extend([a[row], b[row], c[row]]);
        }
        out.extend(t);
        out.push(object_id);
    }
    out
}

pub fn graspnet_npy_bytes(r: &GraspResult) -> Result<Vec<u8>> {
    let rows = graspnet_rows(r);
    npy_bytes(
        PtDType::F64,
        &[r.grasps.len(), 17],
        bytemuck::cast_slice(&rows),
    )
}

/// A labelled scene's graspnetAPI array: one `[n, 17]` array of every segment's grasps, segments in the order of
/// the result (ascending id by default), each ranked best first, with the segment id in graspnetAPI's object-id
/// column (the 17th).
pub fn scene_npy_bytes(r: &SceneResult) -> Result<Vec<u8>> {
    let mut rows = Vec::new();
    let mut n = 0;
    for s in &r.segments {
        rows.extend(graspnet_rows_of(
            &s.result.grasps,
            s.result.gripper.as_ref(),
            s.id as f64,
        ));
        n += s.result.grasps.len();
    }
    npy_bytes(PtDType::F64, &[n, 17], bytemuck::cast_slice(&rows))
}

/// The `grasp-cloud` JSON of a labelled scene (`--segmap` / `--labels`): the grasps grouped by segment.
#[derive(Serialize, Debug, Clone)]
pub struct SceneDoc<'a> {
    /// Image path: what the whole frame (every segment) cost the GPU context.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counts: Option<CountsDoc>,
    /// Returned grasps that are fallbacks, over all segments.
    pub fallback: usize,
    pub frame: &'a str,
    /// Image path: `frame` in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_doc: Option<&'a str>,
    /// The gripper the grasps were built and checked for (the same for every segment).
    pub gripper: Option<GripperDoc<'a>>,
    /// The segmentation map or label file.
    pub labels_source: &'a str,
    pub n_input_points: usize,
    pub n_segments: usize,
    /// How many times the network ran (one per segment with local regions, once for the whole cloud; on the image
    /// path one reconstruction and one forward per segment).
    pub network_forwards: usize,
    /// `local`: each segment's own local region; `whole cloud`: one forward, grasps filtered per segment; `crop`
    /// (image path): each segment cropped and reconstructed on its own.
    pub region: &'a str,
    pub scene_world_offset: Option<[f64; 3]>,
    /// One entry per segment, in the order run (ascending id by default).
    pub segments: Vec<SegmentDoc<'a>>,
    pub source: &'a str,
    /// Stage → milliseconds for the work shared by the segments (setup, loading, a shared network forward).
    pub timings_ms: BTreeMap<&'a str, f64>,
}

/// One segment of a `SceneDoc`.
#[derive(Serialize, Debug, Clone)]
pub struct SegmentDoc<'a> {
    /// Image path: the square crop of the input image this segment's reconstruction saw.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop: Option<CropDoc>,
    /// This segment's returned grasps that are fallbacks.
    pub fallback: usize,
    pub grasps: Vec<GraspEntry>,
    pub id: u32,
    pub mean_subtracted: [f64; 3],
    /// Grasps listed (after NMS and top-k).
    pub n_grasps: usize,
    pub n_network_points: usize,
    /// Input points with this id (image path: pixels of the segmentation map).
    pub n_points: usize,
    /// The counts after each step and the fallback flags (`none_above_threshold`, `none_collision_free`).
    pub post: PostDoc,
    /// Image path: this segment's metric scale and where it came from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<ScaleDoc<'a>>,
    pub subsample_seed: Option<u64>,
    pub timings_ms: BTreeMap<&'a str, f64>,
}

impl<'a> SceneDoc<'a> {
    /// `timings`: the shared stages (empty to leave every timing out, `--deterministic`); `per_segment` keeps
    /// each segment's own stages.
    pub fn new(
        r: &'a SceneResult,
        labels_source: &'a str,
        timings: &'a [(String, f64)],
        per_segment: bool,
    ) -> SceneDoc<'a> {
        let first = r.segments.first().map(|s| &s.result);
        SceneDoc {
            counts: None,
            fallback: r.segments.iter().map(|s| fallbacks(&s.result.grasps)).sum(),
            frame: CLOUD_FRAME,
            frame_doc: None,
            gripper: first.and_then(|f| f.gripper.as_ref()).map(GripperDoc::new),
            labels_source,
            n_input_points: first.map_or(0, |f| f.n_input),
            n_segments: r.segments.len(),
            network_forwards: r.forwards,
            region: match r.region {
                Region::Local => "local",
                Region::Full => "whole cloud",
            },
            scene_world_offset: first.and_then(|f| f.world_offset),
            segments: r
                .segments
                .iter()
                .map(|s| {
                    let g = &s.result;
                    SegmentDoc {
                        crop: None,
                        fallback: fallbacks(&g.grasps),
                        grasps: g
                            .grasps
                            .iter()
                            .enumerate()
                            .map(|(i, g)| GraspEntry::new(i, g))
                            .collect(),
                        id: s.id,
                        mean_subtracted: g.prepared.mean,
                        n_grasps: g.grasps.len(),
                        n_network_points: g.prepared.rows.len(),
                        n_points: s.n_points,
                        post: PostDoc::new(&g.stats, g.fallback_enabled),
                        scale: None,
                        subsample_seed: g.prepared.seed,
                        timings_ms: if per_segment {
                            g.timings_ms.iter().map(|(k, v)| (k.as_str(), *v)).collect()
                        } else {
                            BTreeMap::new()
                        },
                    }
                })
                .collect(),
            source: first.map_or("", |f| f.scene_source.as_str()),
            timings_ms: timings.iter().map(|(k, v)| (k.as_str(), *v)).collect(),
        }
    }

    pub fn to_json(&self, out: &Path) -> Result<Vec<u8>> {
        serde_json::to_vec_pretty(self)
            .map_err(|e| Error::file(out, format!("cannot serialise the grasps as JSON: {e}")))
    }
}

fn f32t(name: &str, shape: &[usize], v: &[f32]) -> PthTensor {
    PthTensor {
        name: name.into(),
        dtype: PtDType::F32,
        shape: shape.to_vec(),
        data: bytemuck::cast_slice(v).to_vec(),
    }
}

/// The per-point raw outputs (input frame for points and poses).
pub fn dump_bytes(r: &GraspResult) -> Result<Vec<u8>> {
    let net = &r.net;
    let n = net.n();
    let m = r.prepared.mean;
    let col = |off: usize, w: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|i| net.grasps[i * GRASP_STRIDE + off..i * GRASP_STRIDE + off + w].to_vec())
            .collect()
    };
    let rows: Vec<i64> = net
        .fps_idx0
        .iter()
        .map(|&i| r.prepared.rows[i as usize] as i64)
        .collect();
    let pts: Vec<f32> = (0..n * 3)
        .map(|k| (net.pos1[k] as f64 + m[k % 3]) as f32)
        .collect();
    let mut poses = col(16, 16);
    for i in 0..n {
        for rr in 0..3 {
            let v = &mut poses[i * 16 + 4 * rr + 3];
            *v = (*v as f64 + m[rr]) as f32;
        }
    }
    let ts = vec![
        PthTensor {
            name: "sampled_input_rows".into(),
            dtype: PtDType::I64,
            shape: vec![n],
            data: bytemuck::cast_slice(&rows).to_vec(),
        },
        f32t("points", &[n, 3], &pts),
        f32t("logit", &[n], &col(0, 1)),
        f32t("conf", &[n], &col(1, 1)),
        f32t("width_signed", &[n], &col(2, 1)),
        f32t("width", &[n], &col(3, 1)),
        f32t("baseline", &[n, 3], &col(4, 3)),
        f32t("approach", &[n, 3], &col(7, 3)),
        f32t("grasps", &[n, 4, 4], &poses),
        f32t("heads", &[n, 8], &net.heads),
    ];
    let meta = [
        ("source", r.scene_source.clone()),
        ("mean_subtracted", format!("{:?}", r.prepared.mean)),
        ("frame", "input frame, metres".to_string()),
    ];
    safetensors_bytes(&ts, &meta)
}
