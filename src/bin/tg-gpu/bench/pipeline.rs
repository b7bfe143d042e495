//! `tg-gpu bench pipeline`: image → grasps frames through the loop API on seeded full-size TGS weights (or given
//! files) and the bundled Contact-GraspNet: the TGS forward per stage (GFLOP/s against each stage's FLOPs, counted
//! from the weight shapes), p50/p99 frame latency over N frames, the adapter's own matmul rate in the same run, and
//! what a steady-state frame costs the GPU context. With `--segments N` the timed frame is an image of N objects
//! with a segmentation map (`Pipeline::run_segments`: every segment reconstructed in the frame's one submission),
//! interleaved with frames of one object of the same image (`FrameSegmap::one`) for the ratio.

use std::path::Path;
use std::time::Instant;

use crate::bench::tgs::{bench_image, reconstruction_flops, stage_flops};
use crate::bench::Row;
use tg_gpu::gpu::{Context, Counts};
use tg_gpu::models::contact_graspnet::CgnWeights;
use tg_gpu::models::tgs::model::{Record, TgsWeights};
use tg_gpu::pipeline::image::{
    Frame, Pipeline, PipelineOptions, PipelineWeights, PostDevice, Scale, RECORD_TIMING,
};
use tg_gpu::weights::SafeTensors;
use tg_gpu::{Error, Result};

/// What `bench pipeline` measured.
pub struct PipelineBench {
    pub rows: Vec<Row>,
    pub latencies_ms: Vec<f64>,
    /// A steady-state frame's counts (the last one).
    pub per_frame: Counts,
    pub weight_bytes: usize,
    /// Host allocations of the last steady-state frame (`None` where no counting allocator is installed).
    pub host_allocations: Option<usize>,
    /// Host milliseconds recording the last frame's submission.
    pub record_ms: f64,
    /// The stages the frame recorded.
    pub stages: Vec<&'static str>,
    /// GFLOP of one frame (the recorded reconstruction + Contact-GraspNet) and of the whole reconstruction alone.
    pub gflop_frame: f64,
    pub gflop_whole_reconstruction: f64,
    /// The same frames with `IN_FLIGHT` in flight.
    pub in_flight: InFlight,
    /// With `--segments N`: the one-object frames timed beside the N-object ones.
    pub segments: Option<SegmentsBench>,
}

/// Frames kept in flight by the bench: submit frame k+1 before collecting frame k.
pub const IN_FLIGHT: usize = 2;

/// Frames run with several in flight: submit → grasps latency per frame, and frames per second over the run.
pub struct InFlight {
    pub depth: usize,
    pub latencies_ms: Vec<f64>,
    pub frames_per_s: f64,
}

/// (p50, p99) of `v` (NaN when empty).
pub fn p50_p99(v: &[f64]) -> (f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99))
}

/// `frames` frames with `depth` in flight.
fn run_in_flight(
    ctx: &Context,
    pipe: &Pipeline,
    frame: &Frame,
    frames: usize,
    depth: usize,
) -> Result<InFlight> {
    let mut latencies_ms = Vec::with_capacity(frames);
    let mut out = std::collections::VecDeque::with_capacity(depth);
    let t_all = Instant::now();
    for i in 0..frames + depth {
        if i < frames {
            out.push_back((Instant::now(), pipe.submit(ctx, frame)?));
        }
        if out.len() < depth && i < frames {
            continue;
        }
        let Some((t, ticket)) = out.pop_front() else {
            break;
        };
        pipe.collect(ctx, ticket)?;
        latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(InFlight {
        depth,
        frames_per_s: frames as f64 / t_all.elapsed().as_secs_f64(),
        latencies_ms,
    })
}

/// `--segments N`: the single-object baseline, interleaved with the N-object frames.
pub struct SegmentsBench {
    pub n: usize,
    /// Latencies of one-object frames of the same image (segment 1 alone).
    pub single_ms: Vec<f64>,
    pub single_counts: Counts,
}

/// An image of `n` opaque discs on a grey table (a grid of cells, one disc each), with its segmentation map:
/// disc k has id k + 1.
fn objects_image(n: usize) -> (tg_gpu::models::tgs::image::Rgba8, Vec<u32>) {
    let (w, h) = (640usize, 480usize);
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let (cw, ch) = (w / cols, h / rows);
    let r = 0.38 * cw.min(ch) as f64;
    let mut data = vec![0u8; w * h * 4];
    let mut ids = vec![0u32; w * h];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let (cx, cy) = (u / cw, v / ch);
            let k = cy * cols + cx;
            let (dx, dy) = (
                u as f64 - (cx as f64 + 0.5) * cw as f64,
                v as f64 - (cy as f64 + 0.5) * ch as f64,
            );
            let px = if k < n && cx < cols && dx * dx + dy * dy < r * r {
                ids[i] = k as u32 + 1;
                [(40 * k % 256) as u8, (u % 256) as u8, (v % 256) as u8, 255]
            } else {
                [128, 128, 128, 255]
            };
            data[4 * i..4 * i + 4].copy_from_slice(&px);
        }
    }
    (
        tg_gpu::models::tgs::image::Rgba8 {
            width: w,
            height: h,
            data,
        },
        ids,
    )
}

impl PipelineBench {
    /// (p50, p99) of the blocking frames' latencies.
    pub fn p50_p99(&self) -> (f64, f64) {
        p50_p99(&self.latencies_ms)
    }

    /// Frames per second of the blocking frames (one after another).
    pub fn blocking_frames_per_s(&self) -> f64 {
        self.latencies_ms.len() as f64 * 1e3 / self.latencies_ms.iter().sum::<f64>()
    }
}

/// Run `frames` steady-state frames (after one warm-up).
/// `allocations` reads the host allocation counter of the process (the binary installs a counting allocator).
pub fn bench_pipeline(
    ctx: &Context,
    files: Option<(&Path, &Path)>,
    cgn: &Path,
    frames: usize,
    segments: Option<usize>,
    gpu_scoring: bool,
    allocations: Option<&dyn Fn() -> usize>,
) -> Result<PipelineBench> {
    if frames == 0 {
        return Err(Error::input("--frames must be at least 1"));
    }
    if segments == Some(0) {
        return Err(Error::input("--segments must be at least 1"));
    }
    let seeded;
    let (tgs_path, dino_path) = match files {
        Some((a, b)) => (a.to_path_buf(), b.to_path_buf()),
        None => {
            seeded = crate::bench::SeededFiles::write("tg-gpu-bench-pipeline")?;
            (seeded.tgs.clone(), seeded.dinov2.clone())
        }
    };
    let weights_label = if files.is_some() {
        "given weights"
    } else {
        "seeded full-size"
    };
    let tgs = SafeTensors::open(&tgs_path)?;
    let dino = SafeTensors::open(&dino_path)?;
    let cgn_w = CgnWeights::from_safetensors(&SafeTensors::open(cgn)?)?;
    let tgs_w = TgsWeights::load(&tgs, &dino)?;
    // The grasp network sees the whole dense cloud (it is below Contact-GraspNet's 20000-point subsampling).
    let cgn_gflop = crate::bench::grasp::forward_gflop(&cgn_w, tgs_w.dense_points());
    let w = PipelineWeights {
        tgs: tgs_w,
        cgn: cgn_w,
    };
    let before = ctx.counts();
    // A loop that wants grasps only: the cloud is not kept (with the GPU post-processing it then never comes back).
    let opts = PipelineOptions {
        keep_cloud: false,
        post_device: if gpu_scoring {
            PostDevice::Gpu
        } else {
            PostDevice::Auto
        },
        ..Default::default()
    };
    let pipe = Pipeline::new(ctx, &w, opts)?;
    let weight_bytes = (ctx.counts() - before).upload_bytes;
    let img = bench_image();
    let rgba: Vec<u8> = (0..img.size * img.size)
        .flat_map(|i| {
            let a = img.mask[i];
            let c = |k: usize| (img.rgb[3 * i + k] * 255.0).round() as u8;
            [c(0), c(1), c(2), (a * 255.0).round() as u8]
        })
        .collect();
    let frame = Frame {
        image: tg_gpu::io::image::RgbaImage {
            width: img.size,
            height: img.size,
            data: rgba.into(),
        },
        mask: None,
        intrinsics: None,
        camera_pose: None,
        scale: Scale::CameraDistance(0.6),
        segmap: None,
    };
    if let Some(n) = segments {
        return bench_segments(ctx, &pipe, n, frames, allocations, weight_bytes);
    }
    pipe.run(ctx, &frame)?; // warm-up: pipelines compiled, pool filled
    let mut latencies_ms = Vec::with_capacity(frames);
    let mut per_frame = Counts::default();
    let mut host_allocations = None;
    let mut record_ms = 0.0;
    let mut stages = Vec::new();
    for _ in 0..frames {
        let a0 = allocations.map(|f| f());
        let t = Instant::now();
        let r = pipe.run(ctx, &frame)?;
        latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
        // The result is dropped before counting, so what the frame allocated for its own output counts too.
        per_frame = r.counts;
        record_ms = r
            .timings_ms
            .iter()
            .find(|(k, _)| k == RECORD_TIMING)
            .map(|(_, v)| *v)
            .unwrap_or(f64::NAN);
        stages = r.stages.clone();
        drop(r);
        host_allocations = allocations.zip(a0).map(|(f, a0)| f() - a0);
    }
    let in_flight = run_in_flight(ctx, &pipe, &frame, frames, IN_FLIGHT)?;
    // The reconstruction stage by stage (each submitted and waited for on its own).
    let (out, times) = pipe.tgs().forward_timed(ctx)?;
    let dense: Vec<usize> = out.points_up.iter().map(|p| p.numel() / 3).collect();
    drop(out);
    let flops = stage_flops(&tgs, &dino, &dense);
    let recorded = reconstruction_flops(&tgs, &dino, &dense, PipelineOptions::default().record);
    let whole = reconstruction_flops(&tgs, &dino, &dense, Record::Whole);
    let mut rows: Vec<Row> = times
        .iter()
        .map(|(name, ms)| Row {
            kernel: name.to_string(),
            size: weights_label.into(),
            gpu_ms: *ms,
            work: flops
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, f)| *f)
                .unwrap_or(0.0),
            unit: "GFLOP/s",
            cpu_ms: None,
        })
        .collect();
    let total = recorded + cgn_gflop * 1e9;
    rows.push(Row {
        kernel: "frame: image → grasps (1 submission)".into(),
        size: format!("{} points", pipe.points()),
        gpu_ms: crate::bench::median(latencies_ms.clone()),
        work: total,
        unit: "GFLOP/s",
        cpu_ms: None,
    });
    Ok(PipelineBench {
        rows,
        latencies_ms,
        per_frame,
        weight_bytes,
        host_allocations,
        record_ms,
        // What the readbacks carried (the context's count): the result buffer, padded to its 256-byte slots.
        stages,
        gflop_frame: total / 1e9,
        gflop_whole_reconstruction: whole / 1e9,
        in_flight,
        segments: None,
    })
}

/// `--segments n`: `frames` frames of `n` objects, each after a frame of one object of the same image (both
/// warmed up first), on the same pipeline; the rows are the two medians.
fn bench_segments(
    ctx: &Context,
    pipe: &Pipeline,
    n: usize,
    frames: usize,
    allocations: Option<&dyn Fn() -> usize>,
    weight_bytes: usize,
) -> Result<PipelineBench> {
    use tg_gpu::pipeline::image::{FrameSegmap, SegmentChoice};
    let (image, ids) = objects_image(n);
    let (w, h) = (image.width, image.height);
    let frame = |segments: SegmentChoice| Frame {
        image: (&image).into(),
        mask: None,
        intrinsics: None,
        camera_pose: None,
        scale: Scale::CameraDistance(0.6),
        segmap: Some(FrameSegmap {
            width: w,
            height: h,
            ids: ids.clone(),
            segments,
        }),
    };
    let (all, one) = (
        frame(SegmentChoice::All),
        frame(SegmentChoice::Ids(vec![1])),
    );
    // Warm-up: pipelines compiled, the pool and the n input sets filled.
    pipe.run(ctx, &one)?;
    pipe.run_segments(ctx, &all)?;
    let (mut latencies_ms, mut single_ms) = (Vec::new(), Vec::new());
    let (mut per_frame, mut single_counts) = (Counts::default(), Counts::default());
    let (mut host_allocations, mut record_ms, mut stages) = (None, 0.0, Vec::new());
    for _ in 0..frames {
        let t = Instant::now();
        let r = pipe.run(ctx, &one)?;
        single_ms.push(t.elapsed().as_secs_f64() * 1e3);
        single_counts = r.counts;
        drop(r);
        let a0 = allocations.map(|f| f());
        let t = Instant::now();
        let r = pipe.run_segments(ctx, &all)?;
        latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if r.segments.len() != n {
            return Err(Error::Device(format!(
                "{} segments came back for {n}",
                r.segments.len()
            )));
        }
        per_frame = r.counts;
        record_ms = r
            .timings_ms
            .iter()
            .find(|(k, _)| k == RECORD_TIMING)
            .map(|(_, v)| *v)
            .unwrap_or(f64::NAN);
        stages = r.segments[0].result.stages.clone();
        drop(r);
        host_allocations = allocations.zip(a0).map(|(f, a0)| f() - a0);
    }
    let rows = vec![
        Row {
            kernel: "frame: one object (1 submission)".into(),
            size: format!("{} points", pipe.points()),
            gpu_ms: crate::bench::median(single_ms.clone()),
            work: 0.0,
            unit: "GFLOP/s",
            cpu_ms: None,
        },
        Row {
            kernel: format!("frame: {n} objects (1 submission)"),
            size: format!("{n} × {} points", pipe.points()),
            gpu_ms: crate::bench::median(latencies_ms.clone()),
            work: 0.0,
            unit: "GFLOP/s",
            cpu_ms: None,
        },
    ];
    Ok(PipelineBench {
        rows,
        latencies_ms,
        per_frame,
        weight_bytes,
        host_allocations,
        record_ms,
        stages,
        gflop_frame: f64::NAN,
        gflop_whole_reconstruction: f64::NAN,
        // The N-object frames are timed blocking only.
        in_flight: InFlight {
            depth: 0,
            latencies_ms: Vec::new(),
            frames_per_s: f64::NAN,
        },
        segments: Some(SegmentsBench {
            n,
            single_ms,
            single_counts,
        }),
    })
}
