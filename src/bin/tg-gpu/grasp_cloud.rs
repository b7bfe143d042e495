//! `tg-gpu grasp-cloud` flags; the command itself is `tg_gpu::pipeline::cloud_command::run_grasp_cloud`.

use std::path::PathBuf;
use tg_gpu::io::depth::Intrinsics;

use tg_gpu::grasp::postprocess::DEFAULT_FALLBACK;
use tg_gpu::pipeline::cloud_command::GraspCloudOptions;
use tg_gpu::pipeline::scene::SegmentChoice;

/// `--fallback`'s help, with the default read from `DEFAULT_FALLBACK` so that flipping it keeps the text true.
const FALLBACK_HELP: &str = if DEFAULT_FALLBACK {
    "Return grasps that failed: after every passing grasp, fill the list up to --top-k with checked grasps below \
     the threshold or, when none passed the geometric checks, with the network's unchecked grasps; each is flagged \
     in the JSON (\"fallback\": \"below_threshold\" / \"unchecked\") and counted (top-level \"fallback\"). On by default"
} else {
    "Return grasps that failed: after every passing grasp, fill the list up to --top-k with checked grasps below \
     the threshold or, when none passed the geometric checks, with the network's unchecked grasps; each is flagged \
     in the JSON (\"fallback\": \"below_threshold\" / \"unchecked\") and counted (top-level \"fallback\"). Off by default"
};

/// `--gripper` and `--fallback` / `--no-fallback`, shared by `grasp-cloud` and `grasp`.
#[derive(clap::Args, Debug, Clone)]
pub struct GripperArgs {
    /// The parallel-jaw gripper the grasps are built, checked, drawn and exported for: `panda`, `robotiq-2f85`,
    /// or a JSON gripper file (see grippers/README.md). The network was trained for a Panda: for another hand
    /// its grasps are rebuilt with that hand's contact-line depth and re-checked with its boxes and opening.
    #[arg(long, default_value = "panda")]
    pub gripper: String,
    #[arg(long, overrides_with = "no_fallback", help = FALLBACK_HELP)]
    pub fallback: bool,
    /// Return only grasps that passed the geometric checks with a confidence above the threshold (the list may
    /// be empty).
    #[arg(long, overrides_with = "fallback")]
    pub no_fallback: bool,
}

impl GripperArgs {
    /// `--fallback` / `--no-fallback`, the last one given winning; neither: `DEFAULT_FALLBACK`.
    pub fn fallback(&self) -> bool {
        match (self.fallback, self.no_fallback) {
            (true, _) => true,
            (_, true) => false,
            _ => DEFAULT_FALLBACK,
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("labelled").args(["segmap", "labels"])))]
pub struct GraspCloudArgs {
    /// Input: `.npy` N×3 cloud, PLY (ascii or binary), cgn-pytorch scene `.npz`, or a depth image (`.png` 16-bit mm / `.npy` metres) with
    /// --intrinsics.
    pub input: PathBuf,
    /// Per-point target mask `.npy` (bool or integer, length N).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// PLY input: name of a vertex scalar property holding the target mask (non-zero = target).
    #[arg(long)]
    pub mask_property: Option<String>,
    /// Depth images: pinhole intrinsics `fx,fy,cx,cy` (pixels; a negative first value is accepted).
    #[arg(long, allow_hyphen_values = true)]
    pub intrinsics: Option<Intrinsics>,
    /// Depth images: target mask image (non-zero = target), same size.
    #[arg(long)]
    pub mask_image: Option<PathBuf>,
    /// Depth images: camera-to-world 4×4 `.npy` (OpenCV camera axes); the checkpoint expects a z-up world frame.
    #[arg(long)]
    pub camera_pose: Option<PathBuf>,
    /// Depth images: instance segmentation map of the same size, a single-channel 8/16-bit PNG or an H×W `.npy` of
    /// integer ids (0 = background, k = object k; bool is 0/1; a float `.npy` only with integral values). Each
    /// segment gets its own grasps, checked against the whole scene; the JSON groups them by segment id and
    /// `--npy` writes one array with the segment id in graspnetAPI's object-id column.
    #[arg(long, conflicts_with_all = ["mask", "mask_image", "mask_property", "labels"])]
    pub segmap: Option<PathBuf>,
    /// Clouds: per-point instance labels `.npy` (N integer ids, 0 = background), as --segmap for a depth image.
    #[arg(long, conflicts_with_all = ["mask", "mask_image", "mask_property"])]
    pub labels: Option<PathBuf>,
    /// With --segmap / --labels: grasp only segment K (repeat for several).
    #[arg(
        long = "segment",
        value_name = "K",
        conflicts_with = "segments",
        requires = "labelled"
    )]
    pub segment: Vec<u32>,
    /// With --segmap / --labels: which segments; `all` (the default) grasps every non-zero id.
    #[arg(long, value_parser = ["all"], requires = "labelled")]
    pub segments: Option<String>,
    /// Keep the best N grasps (0 = all); per segment with --segmap / --labels.
    #[arg(long, default_value_t = 10)]
    pub top_k: usize,
    /// Confidence threshold in [0, 1]: only grasps that pass the geometric checks with a network confidence
    /// strictly above it come back (unless --fallback fills the list).
    #[arg(
        long,
        default_value_t = 0.5,
        conflicts_with = "no_threshold",
        allow_hyphen_values = true
    )]
    pub threshold: f32,
    /// No confidence threshold: every grasp that passes the checks may come back.
    #[arg(long)]
    pub no_threshold: bool,
    #[command(flatten)]
    pub gripper: GripperArgs,
    /// Keep grasps whose contact lies off the target mask.
    #[arg(long)]
    pub no_mask_filter: bool,
    /// Skip the check of the open hand against the cloud and the support plane, on every path (the geometric
    /// checks then run on the CPU: the GPU scorer always tests the hand). The grasps may collide.
    #[arg(long)]
    pub no_collision: bool,
    /// Skip grasp NMS.
    #[arg(long)]
    pub no_nms: bool,
    /// NMS translation radius (m) and rotation angle (degrees).
    #[arg(long, default_value_t = tg_gpu::grasp::postprocess::DEFAULT_NMS_DIST)]
    pub nms_dist: f32,
    #[arg(long, default_value_t = tg_gpu::grasp::postprocess::DEFAULT_NMS_ANGLE_DEG)]
    pub nms_angle: f32,
    /// Run the network on the whole cloud (cgn-pytorch's inference) instead of Contact-GraspNet's local region
    /// around the target mask. With --segmap / --labels: one forward for the whole scene, each segment keeping the
    /// grasps sampled on it (Contact-GraspNet's local_regions=False, filter_grasps=True), instead of one forward
    /// per segment's local region.
    #[arg(long)]
    pub whole_cloud: bool,
    /// Fix the subsampling seed (0) for clouds larger than 20000 points, and leave the wall-clock timings out of the
    /// JSON: the same input then gives byte-identical files on the same adapter.
    #[arg(long)]
    pub deterministic: bool,
    /// Explicit subsampling seed (default: a hash of the input points, so one input gives one answer).
    #[arg(long)]
    pub seed: Option<u64>,
    /// JSON output.
    #[arg(long)]
    pub out: PathBuf,
    /// graspnetAPI 17-column `.npy` output; with --segmap / --labels one array of every segment's grasps (segments
    /// in order, each best first) with the segment id in graspnetAPI's object-id column.
    #[arg(long)]
    pub npy: Option<PathBuf>,
    /// Raw per-point outputs as safetensors (with --segmap / --labels: of one segment, --segment K).
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// PNG of the grasps: for a depth image, drawn on it through the intrinsics (segment or mask outlines, grippers
    /// coloured by rank); for a cloud, an orthographic view of the cloud with the grippers.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Weights (safetensors converted from the cgn-pytorch checkpoint).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Run the CPU reference instead of the GPU.
    #[arg(long)]
    pub cpu: bool,
    /// Run the geometric grasp checks on the GPU even on a software adapter (where the CPU is faster); implies
    /// --gpu-kernels.
    #[arg(long, conflicts_with = "cpu")]
    pub gpu_scoring: bool,
    /// Run the network's WGSL kernels even on a software adapter (by default a software adapter runs the CPU
    /// reference, which is about 3× faster there).
    #[arg(long, conflicts_with = "cpu")]
    pub gpu_kernels: bool,
}

impl GraspCloudArgs {
    /// The library's options: the same fields, parsed.
    pub fn into_options(self) -> GraspCloudOptions {
        GraspCloudOptions {
            input: self.input,
            mask: self.mask,
            mask_property: self.mask_property,
            intrinsics: self.intrinsics,
            mask_image: self.mask_image,
            camera_pose: self.camera_pose,
            segmap: self.segmap,
            labels: self.labels,
            segments: if self.segment.is_empty() {
                SegmentChoice::All
            } else {
                SegmentChoice::Ids(self.segment)
            },
            top_k: self.top_k,
            threshold: self.threshold,
            no_threshold: self.no_threshold,
            fallback: self.gripper.fallback(),
            gripper: self.gripper.gripper,
            no_mask_filter: self.no_mask_filter,
            no_collision: self.no_collision,
            no_nms: self.no_nms,
            nms_dist: self.nms_dist,
            nms_angle: self.nms_angle,
            whole_cloud: self.whole_cloud,
            deterministic: self.deterministic,
            seed: self.seed,
            out: self.out,
            npy: self.npy,
            dump: self.dump,
            png: self.png,
            weights: self.weights,
            cpu: self.cpu,
            gpu_scoring: self.gpu_scoring,
            gpu_kernels: self.gpu_kernels,
        }
    }
}
