//! One image → ranked 6-DoF grasps in metres: the loop API (`Pipeline`) behind `tg-gpu grasp`.
//!
//! A frame goes: preprocess on the CPU (crop to the mask's box, pad to TGS's square, resize; the crop box is kept)
//! → upload the condition image and camera vectors → ONE submission that records the whole TGS forward, maps the
//! dense cloud into the camera (or world) frame at metric scale and centres it on the GPU (`transform_points`,
//! writing straight into Contact-GraspNet's input buffer), runs Contact-GraspNet, and copies the grasps, their
//! sample indices, the network's cloud and the frame's mean/scale into one result buffer, and copies that buffer
//! to the host in the same submission → ONE readback → the same geometric post-processing as `grasp-cloud` on
//! the CPU.
//!
//! With `--depth` the scale and the offset along the viewing ray are fitted to the depth pixels, which needs the
//! reconstructed cloud on the host first: that frame mode costs a second submission and readback, said in the
//! counters. Every weight is uploaded by `Pipeline::new`; after the first frame a frame creates no buffer, bind
//! group or pipeline (`Context::counts`).

use std::time::Instant;

use crate::gpu::{Context, Counts, DType, Tensor};
use crate::grasp::postprocess::{postprocess_cloud, PostOptions, PostStats};
use crate::io::depth::{DepthImage, Intrinsics};
use crate::models::contact_graspnet::gpu::CgnEngine;
use crate::models::contact_graspnet::{CgnOutput, CgnWeights, MAX_POINTS};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::{cond_from_rgba, Rgba8, COND_SIZE};
use crate::models::tgs::model::{Tgs, TgsWeights};
use crate::ops::build_grasps::{GripperParams, GRASP_STRIDE};
use crate::ops::transform_points::{transform_points, MapScale, PointMap};
use crate::pipeline::cloud::{grasp_from_kept, Grasp, Prepared};
use crate::pipeline::frames::{
    camera_to_world, default_intrinsics, fit_scale, FrameMap, ScaleSource,
};
use crate::pipeline::preprocess::{preprocess, CropBox, Mask, MaskSource};
use crate::{Error, Result};

/// Every weight the pipeline needs, on the host.
pub struct PipelineWeights {
    pub tgs: TgsWeights,
    pub cgn: CgnWeights,
}

/// Settings fixed for the life of a pipeline.
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    pub post: PostOptions,
    pub gripper: GripperParams,
    /// Also read back the cloud in the output frame (for `--cloud` / drawing); it rides in the one readback.
    pub keep_cloud: bool,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            post: PostOptions::default(),
            gripper: GripperParams::default(),
            keep_cloud: true,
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

/// One frame's inputs.
pub struct Frame {
    /// The camera image (RGBA: object on transparent, or RGB).
    pub image: Rgba8,
    /// Object mask of the image's size; None: the image's alpha if it has transparency, else the whole frame.
    pub mask: Option<Mask>,
    /// The real camera's intrinsics for `image`; None: TGS's condition camera over the crop.
    pub intrinsics: Option<Intrinsics>,
    /// Camera-to-world, OpenCV axes; with it, the cloud and grasps are given in the world frame.
    pub camera_pose: Option<[[f64; 4]; 4]>,
    pub scale: Scale,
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
    /// The network's cloud in `frame` (when `keep_cloud`).
    pub cloud: Vec<f32>,
    /// The raw per-point network output (for `--dump`-style tools) and what grasps were built from.
    pub net: CgnOutput,
    pub prepared: Prepared,
    pub timings_ms: Vec<(String, f64)>,
    /// What the frame cost the GPU context.
    pub counts: Counts,
}

/// Weights on the GPU and the buffers a frame reuses.
pub struct Pipeline {
    opts: PipelineOptions,
    cond: CondCamera,
    tgs: Tgs,
    cgn: CgnEngine,
    /// Points of the dense cloud (from the weights: coarse points × SPD up factors).
    n: usize,
    /// The frame's one readback: grasps `[S, GRASP_STRIDE]` f32, sample rows `[S]` u32, cloud `[n, 3]`,
    /// (mean, scale) `[4]`, packed as 32-bit words.
    result: Tensor,
    samples: usize,
    /// `[n, 3]` a cloud given in place of the reconstruction (`run_with_cloud`: geometry tests, known objects).
    injected: Tensor,
}

/// Word offsets of the result buffer's parts.
struct Layout {
    grasps: usize,
    idx: usize,
    cloud: usize,
    stats: usize,
    total: usize,
}

fn layout(samples: usize, n: usize) -> Layout {
    let grasps = 0;
    let idx = grasps + samples * GRASP_STRIDE;
    let cloud = idx + samples;
    let stats = cloud + 3 * n;
    Layout {
        grasps,
        idx,
        cloud,
        stats,
        total: stats + 4,
    }
}

fn view(t: &Tensor, word: usize, shape: &[usize], dtype: DType) -> Tensor {
    Tensor {
        buf: t.buf.clone(),
        shape: shape.to_vec(),
        dtype,
        offset: t.offset + 4 * word as u64,
    }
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
        let l = layout(samples, n);
        let result = ctx.upload(&vec![0u32; l.total], &[l.total], DType::U32)?;
        Ok(Pipeline {
            opts,
            cond: CondCamera::default(),
            tgs,
            cgn,
            n,
            result,
            samples,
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

    /// Run one frame.
    pub fn run(&self, ctx: &Context, frame: &Frame) -> Result<FrameGrasps> {
        self.run_inner(ctx, frame, None)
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
        self.run_inner(ctx, frame, Some(cloud))
    }

    fn run_inner(
        &self,
        ctx: &Context,
        frame: &Frame,
        injected: Option<&[f32]>,
    ) -> Result<FrameGrasps> {
        let c0 = ctx.counts();
        let mut timings = Vec::new();
        let t = Instant::now();
        let pre = preprocess(&frame.image, frame.mask.as_ref())?;
        let image = cond_from_rgba(&pre.cond_rgba, COND_SIZE)?;
        let k = match frame.intrinsics {
            Some(k) => k,
            None => default_intrinsics(&pre.crop, &self.cond),
        };
        let map = FrameMap::new(&pre.crop, &k, &self.cond)?;
        let pose = frame.camera_pose.map(camera_to_world).transpose()?;
        timings.push(("preprocess".to_string(), ms(t)));

        let t = Instant::now();
        match injected {
            Some(c) => ctx.write(&self.injected, c)?,
            None => self.tgs.write_inputs(ctx, &image, &self.cond)?,
        }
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
                // The fit needs the cloud: the reconstruction gets its own submission and readback, and its output
                // feeds the grasp stage below (it is not recomputed).
                let cloud = match injected {
                    Some(c) => c.to_vec(),
                    None => {
                        let out = ctx.run("tgs (for the depth fit)", |st| self.tgs.forward(st))?;
                        let cloud = ctx.download_f32(out.points())?;
                        early = Some(out);
                        cloud
                    }
                };
                let fit = fit_scale(
                    &map,
                    &cloud,
                    &ScaleSource::Depth {
                        depth,
                        mask: &pre.mask,
                    },
                )?;
                (MapScale::Fixed(fit.map.scale as f32), fit.map.offset)
            }
        };
        let c_cam = map.axis.map(|v| v * offset_m);
        let (a, t0, offset) = match &pose {
            Some(p) => (
                mat_mul(&p.r, &map.r),
                mat_vec(&p.r, t1),
                add3(mat_vec(&p.r, c_cam), p.t),
            ),
            None => (map.r, t1, c_cam),
        };
        let pm = PointMap {
            a: a.map(|row| row.map(|v| v as f32)),
            t0: t0.map(|v| v as f32),
            scale,
        };
        let l = layout(self.samples, self.n);
        let mut st = ctx.stage("image → grasps");
        let recon = match (injected, early) {
            (Some(_), _) => None,
            (None, Some(out)) => Some(out),
            (None, None) => Some(self.tgs.forward(&mut st)?),
        };
        let cloud_tgs = recon.as_ref().map(|o| o.points()).unwrap_or(&self.injected);
        let net_in = self.cgn.input_view(self.n);
        let stats = view(&self.result, l.stats, &[4], DType::F32);
        transform_points(&mut st, cloud_tgs, &pm, &net_in, &stats)?;
        let g = self.cgn.record(&mut st, self.n)?;
        st.copy(
            &g.grasps,
            &view(&self.result, l.grasps, &g.grasps.shape, DType::F32),
        )?;
        st.copy(
            &g.idx0,
            &view(&self.result, l.idx, &g.idx0.shape, g.idx0.dtype),
        )?;
        st.copy(
            &net_in,
            &view(&self.result, l.cloud, &[self.n, 3], DType::F32),
        )?;
        let rb = st.read_back(&self.result);
        st.submit()?;
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb)?);
        timings.push((
            "GPU (reconstruction + grasp network + readback)".to_string(),
            ms(t),
        ));

        let t = Instant::now();
        let f = |a: usize, b: usize| -> Vec<f32> { bytemuck::cast_slice(&words[a..b]).to_vec() };
        let grasps = f(l.grasps, l.idx);
        let fps_idx0: Vec<u32> = words[l.idx..l.cloud].to_vec();
        let cloud = f(l.cloud, l.stats);
        let st4 = f(l.stats, l.total);
        if let Some(bad) = fps_idx0.iter().find(|&&i| i as usize >= self.n) {
            return Err(Error::Device(format!(
                "the grasp network returned sample row {bad} for a {}-point cloud",
                self.n
            )));
        }
        if grasps
            .iter()
            .chain(&cloud)
            .chain(&st4)
            .any(|v| !v.is_finite())
        {
            return Err(Error::input(
                "the reconstruction or the grasp network produced non-finite values; check the weights",
            ));
        }
        let mean = [
            st4[0] as f64 + offset[0],
            st4[1] as f64 + offset[1],
            st4[2] as f64 + offset[2],
        ];
        let scale_used = st4[3] as f64;
        let net = CgnOutput {
            fps_idx0,
            grasps,
            ..Default::default()
        };
        let prepared = Prepared {
            points: cloud,
            rows: (0..self.n).collect(),
            mean,
            mask: None,
            seed: None,
        };
        // The same post-processing as `grasp-cloud` (geometry checks on the network's cloud: the reconstruction is
        // the whole object, so there is no mask and no table to fit).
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
            .map(|k| grasp_from_kept(&net, &prepared, k))
            .collect();
        let cloud = if self.opts.keep_cloud {
            prepared
                .points
                .chunks_exact(3)
                .flat_map(|p| (0..3).map(move |k| (p[k] as f64 + mean[k]) as f32))
                .collect()
        } else {
            Vec::new()
        };
        timings.push(("post-processing".to_string(), ms(t)));
        Ok(FrameGrasps {
            grasps,
            stats,
            frame: if pose.is_some() { "world" } else { "camera" },
            scale: scale_used,
            scale_source: frame.scale.name(),
            mask_source: pre.mask_source,
            crop: pre.crop,
            cloud,
            net,
            prepared,
            timings_ms: timings,
            counts: ctx.counts() - c0,
        })
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn add3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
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
    pub post: PostOptions,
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
    pub fn plan(&self) -> Result<crate::pipeline::outputs::OutputSet> {
        use std::path::Path;
        let mut inputs: Vec<&Path> = vec![&self.image, &self.weights, &self.dinov2, &self.cgn];
        inputs.extend(self.mask.as_deref());
        inputs.extend(self.camera_pose.as_deref());
        inputs.extend(self.depth.as_deref());
        let mut set = crate::pipeline::outputs::OutputSet::new(&inputs);
        set.add("--out", &self.out);
        for (opt, p) in [
            ("--png", &self.png),
            ("--npy", &self.npy),
            ("--cloud", &self.cloud),
        ] {
            if let Some(p) = p {
                set.add(opt, p);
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
        for (v, what) in [
            (self.object_size, "--object-size"),
            (self.camera_distance, "--camera-distance"),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0 && v < 1e3) {
                    return Err(Error::input(format!(
                        "{what} {v}: expected metres in (0, 1000)"
                    )));
                }
            }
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

    /// Read the inputs into a frame (before any weights are touched).
    pub fn frame(&self) -> Result<Frame> {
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
                let a = crate::io::npy::read_npy_capped(
                    p,
                    "camera pose",
                    crate::io::input::caps::POSE,
                )?;
                if a.shape != [4, 4] {
                    return Err(Error::file(
                        p,
                        format!("camera pose must be a 4×4 array, found {:?}", a.shape),
                    ));
                }
                let v = a.to_f64();
                let mut m = [[0f64; 4]; 4];
                for r in 0..4 {
                    m[r].copy_from_slice(&v[4 * r..4 * r + 4]);
                }
                camera_to_world(m).map_err(|e| Error::file(p, e.to_string()))?;
                Some(m)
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
            Scale::Depth(depth)
        } else if let Some(m) = self.object_size {
            Scale::ObjectSize(m)
        } else if let Some(d) = self.camera_distance {
            Scale::CameraDistance(d)
        } else {
            Scale::Nominal
        };
        Ok(Frame {
            image,
            mask,
            intrinsics: self.intrinsics,
            camera_pose,
            scale,
        })
    }
}

/// Run `tg-gpu grasp`: plan the outputs, read the inputs, load and upload the weights, one frame, write.
pub fn run_job(ctx: &Context, job: &GraspJob) -> Result<GraspJobReport> {
    use crate::pipeline::reconstruct::open_weights;
    let mut set = job.plan()?;
    let t = Instant::now();
    let frame = job.frame()?;
    let tgs = open_weights(&job.weights, "TGS")?;
    let dino = open_weights(&job.dinov2, "DINOv2 (point generator)")?;
    let weights = PipelineWeights {
        tgs: TgsWeights::load(&tgs, &dino)?,
        cgn: CgnWeights::from_safetensors(&crate::weights::SafeTensors::open(&job.cgn)?)?,
    };
    let pipe = Pipeline::new(
        ctx,
        &weights,
        PipelineOptions {
            post: job.post.clone(),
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
    };
    let mut json: serde_json::Value =
        serde_json::from_slice(&crate::grasp::output::json_bytes(&result)?).unwrap_or_default();
    if let Some(o) = json.as_object_mut() {
        let frame_doc = match r.frame {
            "world" => "world frame through --camera-pose (camera-to-world, OpenCV axes), metres",
            _ => {
                "camera frame of the input image (OpenCV axes: x right, y down, z forward), metres"
            }
        };
        o.insert("frame".into(), serde_json::json!(r.frame));
        o.insert("frame_doc".into(), serde_json::json!(frame_doc));
        o.insert(
            "scale".into(),
            serde_json::json!({
                "source": r.scale_source,
                "metres_per_tgs_unit": r.scale,
                "nominal": r.scale_source == "nominal",
            }),
        );
        o.insert(
            "mask_source".into(),
            serde_json::json!(format!("{:?}", r.mask_source)),
        );
        o.insert(
            "crop".into(),
            serde_json::json!({"x0": r.crop.x0, "y0": r.crop.y0, "side": r.crop.side}),
        );
        o.insert(
            "counts".into(),
            serde_json::json!({
                "submissions": r.counts.submissions,
                "readbacks": r.counts.readbacks,
                "buffers_created": r.counts.buffers,
            }),
        );
    }
    set.put(
        &job.out,
        serde_json::to_vec_pretty(&json).unwrap_or_default(),
    )?;
    if let Some(p) = &job.npy {
        set.put(p, crate::grasp::output::graspnet_npy_bytes(&result)?)?;
    }
    if let Some(p) = &job.png {
        set.put(
            p,
            crate::grasp::draw::render_png(
                &r.cloud,
                None,
                &r.grasps,
                &crate::grasp::draw::View::default(),
            )?,
        )?;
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
