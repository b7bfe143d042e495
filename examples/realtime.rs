//! The loop a robot runs: weights uploaded once, then one image → grasps per frame through `Pipeline::submit`
//! and `Pipeline::collect` with N frames in flight (default 2; 1 is the blocking `run`), with per-frame latency,
//! p50/p99, throughput and the GPU counters (submissions, readbacks, buffer creations per frame).
//!
//! ```sh
//! cargo run --release --example realtime -- IMAGE_OR_DIR [--frames N] [--in-flight N] [--weights W --dinov2 D --cgn C]
//!     [--object-size METRES | --camera-distance METRES]
//! ```
//! A directory is read in name order (PNG/JPEG/WebP) and cycled until N frames have run; one image is repeated.

use std::path::PathBuf;
use std::time::Instant;

use tg_gpu::gpu::Context;
use tg_gpu::models::contact_graspnet::CgnWeights;
use tg_gpu::models::tgs::model::TgsWeights;
use tg_gpu::paths::{CGN_WEIGHTS, DINOV2_WEIGHTS, TGS_WEIGHTS};
use tg_gpu::pipeline::image::{Frame, Pipeline, PipelineOptions, PipelineWeights, Scale};
use tg_gpu::pipeline::reconstruct::open_weights;

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn value(args: &[String], flag: &str) -> Option<String> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1).cloned())
}

fn run() -> tg_gpu::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let input = args
        .first()
        .filter(|a| !a.starts_with("--"))
        .map(PathBuf::from)
        .ok_or_else(|| {
            tg_gpu::Error::input(
                "usage: realtime IMAGE_OR_DIR [--frames N] [--in-flight N] [--weights W --dinov2 D --cgn C]",
            )
        })?;
    let frames: usize =
        match value(&args, "--frames") {
            Some(v) => v.parse().ok().filter(|&n| n >= 1).ok_or_else(|| {
                tg_gpu::Error::input(format!("--frames `{v}`: expected a count ≥ 1"))
            })?,
            None => 10,
        };
    let in_flight: usize = match value(&args, "--in-flight") {
        Some(v) => v.parse().ok().filter(|&n| n >= 1).ok_or_else(|| {
            tg_gpu::Error::input(format!("--in-flight `{v}`: expected a count ≥ 1"))
        })?,
        None => 2,
    };
    let num = |flag: &str| -> tg_gpu::Result<Option<f64>> {
        value(&args, flag)
            .map(|v| {
                v.parse::<f64>()
                    .map_err(|_| tg_gpu::Error::input(format!("{flag} `{v}`: expected metres")))
            })
            .transpose()
    };
    let scale = match (num("--object-size")?, num("--camera-distance")?) {
        (Some(m), _) => Scale::ObjectSize(m),
        (None, Some(d)) => Scale::CameraDistance(d),
        _ => Scale::Nominal,
    };
    let mut paths: Vec<PathBuf> = if input.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&input)
            .map_err(|e| tg_gpu::Error::file(&input, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    ["png", "jpg", "jpeg", "webp"].contains(&e.to_ascii_lowercase().as_str())
                })
            })
            .collect();
        v.sort();
        v
    } else {
        vec![input.clone()]
    };
    if paths.is_empty() {
        return Err(tg_gpu::Error::file(
            &input,
            "no PNG/JPEG/WebP images in the folder",
        ));
    }
    paths.truncate(frames.max(1));
    let images = paths
        .iter()
        .map(|p| tg_gpu::io::image::decode_file(p))
        .collect::<tg_gpu::Result<Vec<_>>>()?;

    let ctx = Context::from_env()?;
    println!("adapter: {}", ctx.describe());
    // The commands' default-path rule (tg_gpu::paths::resolve).
    let path = |flag: &str, default: &str| {
        tg_gpu::paths::resolve(value(&args, flag).map(PathBuf::from).as_deref(), default)
    };
    let tgs = open_weights(&path("--weights", TGS_WEIGHTS), "TGS")?;
    let dino = open_weights(
        &path("--dinov2", DINOV2_WEIGHTS),
        "DINOv2 (point generator)",
    )?;
    let cgn = path("--cgn", CGN_WEIGHTS);
    let t = Instant::now();
    let weights = PipelineWeights {
        tgs: TgsWeights::load(&tgs, &dino)?,
        cgn: CgnWeights::from_safetensors(&tg_gpu::weights::SafeTensors::open(&cgn)?)?,
    };
    let pipe = Pipeline::new(&ctx, &weights, PipelineOptions::default())?;
    println!(
        "weights loaded and uploaded once: {:.0} ms",
        t.elapsed().as_secs_f64() * 1e3
    );

    // Frames in flight: submit frame i, then collect the oldest once `in_flight` are out, so the host prepares
    // and post-processes one frame while the GPU runs the next. Latency is submit → grasps, per frame.
    let mut lat = Vec::with_capacity(frames);
    let mut out = std::collections::VecDeque::with_capacity(in_flight);
    let t_all = Instant::now();
    for i in 0..frames + in_flight {
        if i < frames {
            let frame = Frame {
                image: (&images[i % images.len()]).into(),
                mask: None,
                intrinsics: None,
                camera_pose: None,
                scale: match &scale {
                    Scale::ObjectSize(m) => Scale::ObjectSize(*m),
                    Scale::CameraDistance(d) => Scale::CameraDistance(*d),
                    _ => Scale::Nominal,
                },
                segmap: None,
            };
            out.push_back((i, Instant::now(), pipe.submit(&ctx, &frame)?));
        }
        if out.len() < in_flight && i < frames {
            continue;
        }
        let Some((k, t, ticket)) = out.pop_front() else {
            break;
        };
        let r = pipe.collect(&ctx, ticket)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        lat.push(ms);
        let best = r
            .grasps
            .first()
            .map(|g| {
                format!(
                    "best score {:.3} at [{:+.3}, {:+.3}, {:+.3}]",
                    g.score, g.contact[0], g.contact[1], g.contact[2]
                )
            })
            .unwrap_or_else(|| "no grasp above the threshold".into());
        // With frames in flight a frame's counter window overlaps its neighbours'; the totals stay exact.
        println!(
            "frame {k:>4}: {ms:>9.1} ms  {} grasps, {best}; {} submissions, {} readbacks, {} allocations",
            r.grasps.len(),
            r.counts.submissions,
            r.counts.readbacks,
            r.counts.buffers
        );
    }
    let wall = t_all.elapsed().as_secs_f64();
    let mut s = lat.clone();
    s.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    println!(
        "latency over {} frames, {in_flight} in flight: p50 {:.1} ms, p99 {:.1} ms; throughput {:.2} frames/s",
        s.len(),
        q(0.5),
        q(0.99),
        s.len() as f64 / wall
    );
    Ok(())
}
