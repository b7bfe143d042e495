//! `tg-gpu bench render`: the GPU tile renderer on synthetic TGS-like scenes over a moving camera (an orbit that
//! zooms in and out, so the intersection count changes every frame): median ms per frame and per stage (GPU
//! timestamps), what a steady-state frame costs (submissions, readbacks, buffers created), and the CPU reference in
//! the same run for small scenes.

use std::time::Instant;

use crate::bench::median;
use tg_gpu::gpu::{Context, Counts};
use tg_gpu::render::camera::{Camera, Orbit};
use tg_gpu::render::cpu::{render_cpu, RenderOptions};
use tg_gpu::render::gaussian_ply::Gaussians;
use tg_gpu::render::gpu::{render_gpu_ex, GpuScene};
use tg_gpu::rng::Rng;
use tg_gpu::Result;

/// A random scene of `n` Gaussians filling roughly the unit sphere the way TGS objects do (scales up to ~0.05,
/// SH degree 3), for benchmarks.
pub fn synthetic_scene(n: usize, rng: &mut Rng) -> Gaussians {
    let mut g = Gaussians {
        sh_degree: 3,
        ..Default::default()
    };
    // Smaller splats for denser scenes keep the screen coverage (and the work per pixel) comparable.
    let base = 0.03 * (16384.0 / n.max(1) as f32).cbrt();
    for _ in 0..n {
        let m = [
            rng.range(-0.5, 0.5),
            rng.range(-0.5, 0.5),
            rng.range(-0.5, 0.5),
        ];
        g.means.push(m);
        g.scales.push([
            base * rng.range(0.2, 1.5),
            base * rng.range(0.2, 1.5),
            base * rng.range(0.2, 1.5),
        ]);
        g.rotations
            .push([rng.normal(), rng.normal(), rng.normal(), rng.normal()]);
        g.opacities.push(rng.range(0.05, 1.0));
        for _ in 0..48 {
            g.sh.push(rng.normal() * 0.3);
        }
    }
    g
}

/// One line of `tg-gpu bench render`.
#[derive(Clone, Debug)]
pub struct RenderBenchRow {
    pub gaussians: usize,
    pub width: u32,
    pub height: u32,
    /// Median wall-clock ms per frame over the second lap of the camera path (recording, the submission, the wait
    /// and the image's readback).
    pub frame_ms: f64,
    /// Median GPU ms per kernel (timestamp queries; empty where the adapter has none).
    pub stages: Vec<(String, f64)>,
    /// Smallest and largest intersection totals over both laps.
    pub intersections: u32,
    pub max_intersections: u32,
    /// Submissions, readbacks and buffers created over the timed lap and over the warm-up lap (`frames` each).
    pub lap: Counts,
    pub warmup: Counts,
    pub frames: usize,
    /// Capacity growths (frames rendered twice) during the warm-up and the timed lap, and the capacity after both.
    pub growths: [u32; 2],
    pub capacity: u32,
    /// CPU reference time for the first view (small cases only).
    pub cpu_ms: Option<f64>,
}

/// The bench's camera path at `phase` (one orbit per unit): elevation 15° ± 10°, distance 1.9 × (1 ± 0.25), so the
/// intersection count changes with every view.
pub fn moving_camera(w: u32, h: u32, phase: f32) -> Result<Camera> {
    let t = phase * std::f32::consts::TAU;
    Camera::orbit(
        w,
        h,
        &Orbit {
            azimuth_deg: 30.0 + t.to_degrees(),
            elevation_deg: 15.0 + 10.0 * t.sin(),
            distance: 1.9 * (1.0 + 0.25 * (2.0 * t).cos()),
            ..Orbit::default()
        },
    )
}

/// Benchmarks the GPU renderer on synthetic scenes: `sizes` × `resolutions`, median of `reps` frames after a warm-up;
/// the CPU reference is timed once for scenes of at most `cpu_max` Gaussians at the smallest resolution.
pub fn bench_render(
    ctx: &Context,
    sizes: &[usize],
    resolutions: &[(u32, u32)],
    reps: usize,
    cpu_max: usize,
    on_row: &mut dyn FnMut(&RenderBenchRow),
) -> Result<Vec<RenderBenchRow>> {
    crate::bench::check_reps(reps)?;
    let mut rng = Rng::new(0x5EED_5A1A7);
    let mut rows = Vec::new();
    for &n in sizes {
        let g = synthetic_scene(n, &mut rng);
        let scene = GpuScene::upload(ctx, &g)?;
        for (ri, &(w, h)) in resolutions.iter().enumerate() {
            let frames = reps.max(2);
            // Lap 2 sees views between lap 1's, so no view (and no intersection total) repeats.
            let lap = |offset: f32| -> Result<Vec<Camera>> {
                (0..frames)
                    .map(|k| moving_camera(w, h, (k as f32 + offset) / frames as f32))
                    .collect()
            };
            let (path, timed) = (lap(0.0)?, lap(0.5)?);
            let opts = RenderOptions::default();
            // Lap 1 (warm-up): pipelines, the frame-sized buffers, and the capacity growths this path needs.
            let mut growths = [0; 2];
            let (mut lo, mut hi) = (u32::MAX, 0);
            let before = ctx.counts();
            for cam in &path {
                let (_, stats, _) = render_gpu_ex(ctx, &scene, cam, &opts, false)?;
                growths[0] += stats.retries;
                lo = lo.min(stats.intersections);
                hi = hi.max(stats.intersections);
            }
            let warmup = ctx.counts() - before;
            // Lap 2, timed and counted.
            let before = ctx.counts();
            let mut frame = Vec::with_capacity(frames);
            for cam in &timed {
                let t = Instant::now();
                let (_, stats, _) = render_gpu_ex(ctx, &scene, cam, &opts, false)?;
                frame.push(t.elapsed().as_secs_f64() * 1e3);
                growths[1] += stats.retries;
                lo = lo.min(stats.intersections);
                hi = hi.max(stats.intersections);
            }
            let lap = ctx.counts() - before;
            // Per-stage GPU times from separate profiled frames, so the timestamps do not slow the timed ones.
            let mut per: Vec<(String, Vec<f64>)> = Vec::new();
            for cam in path.iter().take(5) {
                let (_, _, t) = render_gpu_ex(ctx, &scene, cam, &opts, true)?;
                for (k, ms) in t {
                    match per.iter_mut().find(|(n, _)| *n == k) {
                        Some(e) => e.1.push(ms),
                        None => per.push((k, vec![ms])),
                    }
                }
            }
            let cpu_ms = if n <= cpu_max && ri == 0 {
                let t = Instant::now();
                render_cpu(&g, &path[0], &opts)?;
                Some(t.elapsed().as_secs_f64() * 1e3)
            } else {
                None
            };
            let row = RenderBenchRow {
                gaussians: n,
                width: w,
                height: h,
                frame_ms: median(frame),
                stages: per.into_iter().map(|(k, v)| (k, median(v))).collect(),
                intersections: lo,
                max_intersections: hi,
                lap,
                warmup,
                frames,
                growths,
                capacity: scene.capacity.load(std::sync::atomic::Ordering::Relaxed),
                cpu_ms,
            };
            on_row(&row);
            rows.push(row);
        }
    }
    Ok(rows)
}

/// The header of the `tg-gpu bench render` table.
pub fn print_render_bench_header(ctx: &Context) {
    println!(
        "# tg-gpu bench render (median ms over a moving camera's second lap; stages are GPU timestamps summed per \
         kernel; cpu ms is the CPU reference on the path's first view)"
    );
    println!("# adapter: {}", ctx.describe());
    println!(
        "{:>9} {:>11} {:>17} {:>10} {:>10}  stages",
        "gaussians", "image", "isects", "frame ms", "cpu ms"
    );
}

/// One row of the `tg-gpu bench render` table.
pub fn print_render_bench_row(r: &RenderBenchRow) {
    let stages: Vec<String> = r
        .stages
        .iter()
        .map(|(k, v)| format!("{}={v:.3}", k.trim_start_matches("splat_")))
        .collect();
    println!(
        "{:>9} {:>11} {:>17} {:>10.3} {:>10}  {}",
        r.gaussians,
        format!("{}x{}", r.width, r.height),
        format!("{}..{}", r.intersections, r.max_intersections),
        r.frame_ms,
        r.cpu_ms
            .map(|c| format!("{c:.1}"))
            .unwrap_or_else(|| "-".into()),
        if stages.is_empty() {
            "(no timestamps)".to_string()
        } else {
            stages.join(" ")
        }
    );
    let per = |v: usize| {
        let x = v as f64 / r.frames as f64;
        if x.fract() == 0.0 {
            format!("{x}")
        } else {
            format!("{x:.2}")
        }
    };
    println!(
        "per frame: {} submissions, {} readbacks, {} allocations",
        per(r.lap.submissions),
        per(r.lap.readbacks),
        per(r.lap.buffers)
    );
    println!(
        "# over {} frames of the moving camera (a second lap, between the first one's views) with {} capacity \
         growth(s); warm-up lap: {} submissions, {} readbacks, {} allocations, {} growth(s); capacity {} \
         intersections",
        r.frames,
        r.growths[1],
        per(r.warmup.submissions),
        per(r.warmup.readbacks),
        per(r.warmup.buffers),
        r.growths[0],
        r.capacity
    );
}
