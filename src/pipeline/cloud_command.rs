//! The `tg-gpu grasp-cloud` command as a library function (the flags are parsed in the binary): Contact-GraspNet
//! on a cloud, depth image or cgn-pytorch scene (with a segmentation map or per-point labels: every segment, through
//! `pipeline::scene`); prints the best grasps and the per-stage timings, writes JSON (+ optional graspnetAPI `.npy`,
//! raw `--dump`, PNG: on the depth image itself for a depth-image input). Every path is checked
//! before any work (`outputs::OutputPlan`); each output is staged as a synced temp file as it is produced, and all
//! are renamed into place only when every one was staged. Each file is replaced atomically; the set is not (a
//! rename failing midway leaves the earlier files in place).

use std::cell::RefCell;
use std::path::PathBuf;
use std::time::Instant;

use crate::geometry::hand::{Gripper, HandModel};
use crate::gpu::Context;
use crate::grasp::draw::{render_depth_png, render_png, DepthCanvas, View};
use crate::grasp::output::{dump_bytes, graspnet_npy_bytes, json_bytes, scene_npy_bytes, SceneDoc};
use crate::grasp::postprocess::PostOptions;
use crate::grasp::score_gpu::GraspScorer;
use crate::io::depth::Intrinsics;
use crate::io::gripper::resolve_gripper;
use crate::models::contact_graspnet::gpu::CgnEngine;
use crate::models::contact_graspnet::CgnWeights;
use crate::ops::build_grasps::GripperParams;
use crate::outputs::OutputPlan;
use crate::paths::{resolve, CGN_WEIGHTS};
use crate::pipeline::cloud::{
    load, run, Backend, Grasp, GraspResult, InputOptions, Loaded, LoadedDepth, Region, Scene,
};
use crate::pipeline::scene::{run_segments, select_segments, SceneResult, SegmentChoice};
use crate::weights::SafeTensors;
use crate::{Error, Result};

/// Everything `grasp-cloud` needs: inputs, post-processing, outputs (the CLI flags of the same names).
#[derive(Debug, Clone)]
pub struct GraspCloudOptions {
    /// Input: `.npy` N×3 cloud, PLY (ascii or binary), cgn-pytorch scene `.npz`, or a depth image (`.png` 16-bit mm / `.npy` metres) with
    /// --intrinsics.
    pub input: PathBuf,
    /// Per-point target mask `.npy` (bool or integer, length N).
    pub mask: Option<PathBuf>,
    /// PLY input: name of a vertex scalar property holding the target mask (non-zero = target).
    pub mask_property: Option<String>,
    /// Depth images: pinhole intrinsics `fx,fy,cx,cy` (pixels; a negative first value is accepted).
    pub intrinsics: Option<Intrinsics>,
    /// Depth images: target mask image (non-zero = target), same size.
    pub mask_image: Option<PathBuf>,
    /// Depth images: camera-to-world 4×4 `.npy` (OpenCV camera axes); the checkpoint expects a z-up world frame.
    pub camera_pose: Option<PathBuf>,
    /// Depth images: instance segmentation map, same size (0 = background, k = object k; `io::segmap`).
    pub segmap: Option<PathBuf>,
    /// Clouds: per-point instance labels `.npy` (N integer ids, 0 = background).
    pub labels: Option<PathBuf>,
    /// With `segmap` / `labels`: which segments (default all); the grasps come back grouped by segment.
    pub segments: SegmentChoice,
    /// Keep the best N grasps (0 = all); per segment with a segmentation map.
    pub top_k: usize,
    /// Confidence threshold in [0, 1]: only grasps whose network confidence is strictly above it come back
    /// (unless `fallback`).
    pub threshold: f32,
    pub no_threshold: bool,
    /// Fill the list up to top-k with grasps below the threshold or, when none passed the geometric checks, with
    /// the network's unchecked grasps, each flagged in the JSON (`PostOptions::fallback`).
    pub fallback: bool,
    /// The gripper: a built-in name (`geometry::hand::BUILTIN_GRIPPERS`) or a JSON gripper file
    /// (`io::gripper::resolve_gripper`).
    pub gripper: String,
    /// Keep grasps whose contact lies off the target mask.
    pub no_mask_filter: bool,
    /// Skip the check of the open hand against the scene, on every path (`PostOptions::collision`).
    pub no_collision: bool,
    /// Skip grasp NMS.
    pub no_nms: bool,
    /// NMS translation radius (m) and rotation angle (degrees).
    pub nms_dist: f32,
    pub nms_angle: f32,
    /// Run the network on the whole cloud instead of the local region around the target mask (`Region`).
    pub whole_cloud: bool,
    /// Fix the subsampling seed (0) for clouds larger than 20000 points, and leave the wall-clock timings out of the
    /// JSON: the same input then gives byte-identical files on the same adapter.
    pub deterministic: bool,
    /// Explicit subsampling seed (default: a hash of the input points, so one input gives one answer).
    pub seed: Option<u64>,
    /// JSON output.
    pub out: PathBuf,
    /// graspnetAPI 17-column `.npy` output; with --segmap / --labels one array of every segment's grasps (segments
    /// in order, each best first) with the segment id in graspnetAPI's object-id column.
    pub npy: Option<PathBuf>,
    /// Raw per-point outputs as safetensors (with --segmap / --labels: of one segment, --segment K).
    pub dump: Option<PathBuf>,
    /// PNG of the grasps: for a depth image, drawn on it through the intrinsics (segment or mask outlines, grippers
    /// coloured by rank); for a cloud, an orthographic view of the cloud with the grippers.
    pub png: Option<PathBuf>,
    /// Weights (safetensors converted from the cgn-pytorch checkpoint).
    pub weights: Option<PathBuf>,
    /// Run the CPU reference instead of the GPU.
    pub cpu: bool,
    /// Run the geometric grasp checks on the GPU even on a software adapter (where the CPU is faster); implies
    /// `gpu_kernels`.
    pub gpu_scoring: bool,
    /// Run the network's WGSL kernels even on a software adapter, where the CPU reference is faster
    /// ([`software_adapter_runs_network_on_cpu`]).
    pub gpu_kernels: bool,
}

impl GraspCloudOptions {
    /// The post-processing options for the gripper `gripper` (`resolve_gripper(&self.gripper)`).
    pub fn post_options_for(&self, gripper: &Gripper) -> Result<PostOptions> {
        let mut post = self.post_options()?;
        if let Some(go) = &mut post.geometric {
            go.hand = gripper.hand;
        }
        Ok(post)
    }

    /// The post-processing options with the default hand (the Panda); `post_options_for` sets the gripper's.
    pub fn post_options(&self) -> Result<PostOptions> {
        if !(self.threshold.is_finite() && (0.0..=1.0).contains(&self.threshold)) {
            return Err(Error::input(format!(
                "--threshold {}: a confidence threshold in [0, 1] (grasps need confidence > threshold)",
                self.threshold
            )));
        }
        if !(self.nms_dist.is_finite() && self.nms_dist >= 0.0) {
            return Err(Error::input(format!(
                "--nms-dist {}: a finite distance ≥ 0 in metres",
                self.nms_dist
            )));
        }
        if !(self.nms_angle.is_finite() && (0.0..=180.0).contains(&self.nms_angle)) {
            return Err(Error::input(format!(
                "--nms-angle {}: an angle in [0, 180] degrees",
                self.nms_angle
            )));
        }
        Ok(PostOptions {
            threshold: (!self.no_threshold).then_some(self.threshold),
            mask_filter: !self.no_mask_filter,
            collision: !self.no_collision,
            nms: !self.no_nms,
            nms_dist: self.nms_dist,
            nms_angle_deg: self.nms_angle,
            top_k: self.top_k,
            fallback: self.fallback,
            ..PostOptions::default()
        })
    }
}

impl GraspCloudOptions {
    /// Every input and output of the command, to be checked before any work (`OutputPlan::check`).
    pub fn output_plan(&self) -> OutputPlan {
        let mut plan = OutputPlan::new();
        plan.input(&self.input)
            .input(resolve(self.weights.as_deref(), CGN_WEIGHTS));
        for p in [
            &self.mask,
            &self.mask_image,
            &self.camera_pose,
            &self.segmap,
            &self.labels,
        ]
        .into_iter()
        .flatten()
        {
            plan.input(p);
        }
        plan.output("--out", &self.out);
        for (opt, p) in [
            ("--npy", &self.npy),
            ("--dump", &self.dump),
            ("--png", &self.png),
        ] {
            if let Some(p) = p {
                plan.output(opt, p);
            }
        }
        plan
    }
}

pub fn run_grasp_cloud(adapter: Option<&str>, a: &GraspCloudOptions) -> Result<()> {
    // The gripper file is read and validated before anything else, with the flags.
    let gripper = resolve_gripper(&a.gripper)?;
    let post = a.post_options_for(&gripper)?;
    let mut plan = a.output_plan();
    let label_file = a.segmap.as_ref().or(a.labels.as_ref());
    if label_file.is_none() && a.segments != SegmentChoice::All {
        return Err(Error::input(
            "--segment picks a segment of --segmap (depth image) or --labels (cloud); neither is given",
        ));
    }
    plan.check()?;
    let t0 = Instant::now();
    let Loaded {
        scene,
        labels,
        depth,
    } = load(
        &a.input,
        &InputOptions {
            mask: a.mask.clone(),
            mask_property: a.mask_property.clone(),
            intrinsics: a.intrinsics,
            mask_image: a.mask_image.clone(),
            camera_pose: a.camera_pose.clone(),
            segmap: a.segmap.clone(),
            labels: a.labels.clone(),
        },
    )?;
    // Every segment is checked before the weights load or any network runs.
    let selected = match (&labels, label_file) {
        (Some(l), Some(f)) => {
            let sel = select_segments(
                l,
                scene.points.len() / 3,
                &a.segments,
                &f.display().to_string(),
            )?;
            if a.dump.is_some() && sel.len() != 1 {
                return Err(Error::input(format!(
                    "--dump writes one network run's raw outputs; with {} segments pick one with --segment K",
                    sel.len()
                )));
            }
            Some(sel)
        }
        _ => None,
    };
    let t_load = t0.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let weights = CgnWeights::from_safetensors(&SafeTensors::open(resolve(
        a.weights.as_deref(),
        CGN_WEIGHTS,
    ))?)?;
    let t_weights = t.elapsed().as_secs_f64() * 1e3;
    let seed = if a.deterministic { Some(0) } else { a.seed };
    println!(
        "gripper: {} (opening {} m, contact line {} m from the base)",
        gripper.name, gripper.hand.max_opening, gripper.hand.tcp_depth
    );
    let net_gripper = GripperParams::of_hand(&gripper.hand);
    let ctx;
    let engine;
    let scorer;
    let mut setup = vec![
        ("load input".to_string(), t_load),
        ("load + fold weights".to_string(), t_weights),
    ];
    // The adapter is opened once unless `--cpu`; `auto` then runs the network where this machine runs it faster
    // (the CPU reference on a software adapter) unless the kernels are forced.
    let t_gpu = Instant::now();
    let opened = if a.cpu {
        None
    } else {
        Some(Context::open(adapter)?)
    };
    let forced = a.gpu_kernels || a.gpu_scoring;
    let auto_cpu = opened
        .as_ref()
        .filter(|c| !forced && software_adapter_runs_network_on_cpu(c))
        .map(|c| c.describe());
    let backend = match (opened, &auto_cpu) {
        (None, _) | (Some(_), Some(_)) => {
            match &auto_cpu {
                Some(name) => println!(
                    "backend: CPU reference (auto: {name} is a software adapter, where the CPU reference runs this \
                     network about 3× faster than its kernels, `tg-gpu bench grasp`; --gpu-kernels runs the WGSL path)"
                ),
                None => println!("backend: CPU reference"),
            }
            Backend::Cpu {
                weights: &weights,
                gripper: net_gripper,
            }
        }
        (Some(c), None) => {
            let t = t_gpu;
            ctx = c;
            engine = CgnEngine::new(&ctx, &weights, net_gripper)?;
            scorer = RefCell::new(GraspScorer::new(&ctx)?);
            setup.push((
                "GPU init + weight upload".to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            println!("backend: GPU, {}", ctx.describe());
            // On a software adapter the scoring kernels are several times slower than the same checks on the CPU
            // (`bench grasp`: 3.5 s against 0.7 s on llvmpipe), so they run there only on a GPU.
            // The scoring kernels always test the open hand: `--no-collision` runs the checks on the CPU.
            let gpu_scoring = (!ctx.is_software() || a.gpu_scoring) && !a.no_collision;
            if ctx.is_software() {
                println!("  (software adapter, kernels forced: the network runs far slower than on a GPU or the CPU reference)");
            }
            println!(
                "  grasp checks: {}",
                if gpu_scoring {
                    "GPU, in the network's submission"
                } else if a.no_collision {
                    "CPU, after the network, without the open-hand collision test (--no-collision)"
                } else {
                    "CPU, after the network (software adapter; --gpu-scoring to force the kernels)"
                }
            );
            Backend::Gpu {
                ctx: &ctx,
                engine: &engine,
                scorer: gpu_scoring.then_some(&scorer),
            }
        }
    };
    let region = if a.whole_cloud {
        Region::Full
    } else {
        Region::Local
    };
    if let (Some(labels), Some(selected)) = (&labels, &selected) {
        let choice = SegmentChoice::Ids(selected.iter().map(|&(id, _)| id).collect());
        let mut sr = run_segments(&scene, labels, &choice, &backend, seed, region, &post)?;
        for s in &mut sr.segments {
            if s.result.gripper.is_some() {
                s.result.gripper = Some(gripper.clone());
            }
        }
        // The setup's timings lead the shared ones.
        let mut shared = setup;
        shared.append(&mut sr.shared_timings_ms);
        sr.shared_timings_ms = shared;
        return scene_outputs(a, plan, &scene, labels, sr, depth.as_ref(), &gripper.hand);
    }
    let mut r = run(&scene, &backend, seed, region, &post)?;
    if r.gripper.is_some() {
        r.gripper = Some(gripper.clone());
    }
    let mut timings = setup;
    timings.append(&mut r.timings_ms);
    let t = Instant::now();
    if let Some(p) = &a.npy {
        plan.put(p, graspnet_npy_bytes(&r)?)?;
    }
    if let Some(p) = &a.dump {
        plan.put(p, dump_bytes(&r)?)?;
    }
    if let Some(p) = &a.png {
        plan.put(
            p,
            picture(
                &scene,
                scene.mask.as_deref(),
                depth.as_ref(),
                &[&r.grasps],
                &gripper.hand,
            )?,
        )?;
    }
    timings.push((
        "render outputs".to_string(),
        t.elapsed().as_secs_f64() * 1e3,
    ));
    r.timings_ms = timings;
    let printed_timings = r.timings_ms.clone();
    if a.deterministic {
        r.timings_ms.clear();
    }
    plan.put(&a.out, json_bytes(&r, &a.out)?)?;
    let written = plan.commit()?;

    print_summary(&r, post.geometric.is_some(), &printed_timings);
    for p in &written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// `--png`: on a depth-image input the grasps drawn on the depth image through its intrinsics, with the outlines
/// of the segmentation map (or the mask image) and each group's grasps coloured by rank within the group; on a
/// cloud the orthographic view of the cloud (`mask` highlighted) with every group's grasps.
fn picture(
    scene: &Scene,
    mask: Option<&[bool]>,
    depth: Option<&LoadedDepth>,
    groups: &[&[Grasp]],
    hand: &HandModel,
) -> Result<Vec<u8>> {
    match depth {
        Some(d) => render_depth_png(
            &DepthCanvas {
                width: d.image.width,
                height: d.image.height,
                metres: &d.image.metres,
                intrinsics: d.intrinsics,
                cam_to_world: d.cam_to_world,
            },
            d.pixel_ids.as_deref(),
            groups,
            hand,
        ),
        None => {
            let all: Vec<Grasp> = groups.iter().flat_map(|g| g.iter().cloned()).collect();
            render_png(
                &scene.points,
                mask,
                &all,
                &View {
                    hand: *hand,
                    ..View::default()
                },
            )
        }
    }
}

/// The printed summary of one run (or one segment): counts after each step, timings, the best grasps.
fn print_summary(r: &GraspResult, geometric: bool, timings: &[(String, f64)]) {
    let st = &r.stats;
    let counts = if geometric {
        // The geometric path checks every grasp on the mask, then keeps those above the threshold.
        format!(
            "above threshold {} (on the mask {}); passed the geometric checks {} ({} above threshold) → NMS {} → kept {} ({} fallback{})",
            st.after_threshold,
            st.after_mask,
            st.geometric_ok,
            st.after_collision,
            st.after_nms,
            st.kept,
            st.fallback,
            if r.fallback_enabled { "" } else { ", --no-fallback" },
        )
    } else {
        format!(
            "threshold {} → mask {} → collision-free {} → NMS {} → kept {}",
            st.after_threshold, st.after_mask, st.after_collision, st.after_nms, st.kept
        )
    };
    println!(
        "{}: {} points → {} network points, {} sampled; {counts}",
        r.scene_source,
        r.n_input,
        r.prepared.points.len() / 3,
        st.candidates,
    );
    println!("timings:");
    for (k, v) in timings {
        println!("  {k:<42} {v:>10.1} ms");
    }
    println!("best grasps (input frame, metres):");
    println!("  rank  score   opening  contact                        approach");
    for (i, g) in r.grasps.iter().enumerate().take(10) {
        println!(
            "  {:>4}  {:.3}  {:.4}   [{:+.4}, {:+.4}, {:+.4}]   [{:+.3}, {:+.3}, {:+.3}]",
            i,
            g.score,
            g.signed_width.abs(),
            g.contact[0],
            g.contact[1],
            g.contact[2],
            g.approach[0],
            g.approach[1],
            g.approach[2]
        );
    }
    if r.stats.fallback > 0 {
        println!(
            "  ({} of these are fallbacks, flagged in the JSON: {}; --no-fallback returns only passing grasps)",
            r.stats.fallback,
            if r.stats.none_collision_free {
                "no grasp passed the geometric checks, these are the network's unchecked grasps"
            } else {
                "they passed the checks with a confidence not above the threshold"
            }
        );
    }
    if r.grasps.is_empty() {
        // Name the filter that removed the last candidates.
        let st = &r.stats;
        let hint = if st.candidates == 0 {
            "the network produced no finite grasp"
        } else if st.none_collision_free {
            "no grasp passed the geometric checks with this gripper; --fallback returns the network's unchecked grasps"
        } else if st.none_above_threshold {
            "no checked grasp has a confidence above the threshold; try a lower --threshold, or --fallback"
        } else {
            "none passed the filters"
        };
        println!("  ({hint})");
    }
}

/// The outputs of a labelled scene: the grasps grouped by segment (`SceneDoc`), one graspnetAPI array with the
/// segment id column, the drawing of every segment's grasps, and `--dump` of the one selected segment.
fn scene_outputs(
    a: &GraspCloudOptions,
    mut plan: OutputPlan,
    scene: &Scene,
    labels: &[u32],
    mut r: SceneResult,
    depth: Option<&LoadedDepth>,
    hand: &HandModel,
) -> Result<()> {
    let labels_source = a
        .segmap
        .as_ref()
        .or(a.labels.as_ref())
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let labels_source = labels_source.as_str();
    let mut timings = std::mem::take(&mut r.shared_timings_ms);
    let t = Instant::now();
    if let Some(p) = &a.npy {
        plan.put(p, scene_npy_bytes(&r)?)?;
    }
    if let (Some(p), [one]) = (&a.dump, r.segments.as_slice()) {
        plan.put(p, dump_bytes(&one.result)?)?;
    }
    if let Some(p) = &a.png {
        let ids: Vec<u32> = r.segments.iter().map(|s| s.id).collect();
        let mask: Vec<bool> = labels.iter().map(|l| ids.contains(l)).collect();
        let groups: Vec<&[Grasp]> = r
            .segments
            .iter()
            .map(|s| s.result.grasps.as_slice())
            .collect();
        plan.put(p, picture(scene, Some(&mask), depth, &groups, hand)?)?;
    }
    timings.push((
        "render outputs".to_string(),
        t.elapsed().as_secs_f64() * 1e3,
    ));
    let doc_timings: &[(String, f64)] = if a.deterministic { &[] } else { &timings };
    plan.put(
        &a.out,
        SceneDoc::new(&r, labels_source, doc_timings, !a.deterministic).to_json(&a.out)?,
    )?;
    let written = plan.commit()?;
    println!(
        "{}: {} segments of {labels_source}, {} network forward{} ({})",
        scene.source,
        r.segments.len(),
        r.forwards,
        if r.forwards == 1 { "" } else { "s" },
        match r.region {
            Region::Local => "each segment's local region",
            Region::Full => "the whole cloud, grasps filtered per segment",
        }
    );
    println!("shared timings:");
    for (k, v) in &timings {
        println!("  {k:<42} {v:>10.1} ms");
    }
    let geometric = a.post_options()?.geometric.is_some();
    for s in &r.segments {
        println!("segment {} ({} points):", s.id, s.n_points);
        print_summary(&s.result, geometric, &s.result.timings_ms);
    }
    for p in &written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// Where `grasp-cloud`'s `auto` runs Contact-GraspNet on an adapter: on a software adapter the CPU reference, on
/// anything else the WGSL kernels. The rule is measured, in one run of `tg-gpu bench grasp` on llvmpipe (2 cores):
/// the forward on 20000 points took 2.95 s through the kernels against 1.1 s for the single-thread CPU reference,
/// and the geometric checks 3.5 s against 0.7 s (the checks already ran on the CPU there). A hardware GPU runs the
/// kernels orders of magnitude faster than either.
pub fn software_adapter_runs_network_on_cpu(ctx: &Context) -> bool {
    ctx.is_software()
}
