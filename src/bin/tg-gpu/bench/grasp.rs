//! `tg-gpu bench grasp`: Contact-GraspNet on a 20000-point cloud (the bundled scene 005274 unless `--input`):
//! median wall time of the single-submission forward, median GPU time per stage from timestamp queries (FPS,
//! grouping = ball query, SA MLPs incl. the factorised first layers, propagation = 3-NN + interpolation + FP MLPs,
//! heads + grasp construction), post-processing on the CPU, and the CPU reference forward in the same run.
//! GFLOP/s use `forward_gflop`: the spec's §8 counting rules applied to the actual cloud size and the weights' layer
//! widths, with the worst-case edge count (the spec's 21.1 GFLOP at 20000 points; scene 005274's measured edges give
//! 19.2).

use std::path::PathBuf;
use std::time::Instant;

use tg_gpu::gpu::Context;
use tg_gpu::grasp::postprocess::{postprocess, scene_geometry, GeoOptions, PostOptions};
use tg_gpu::grasp::score_gpu::{score_cpu, GraspScorer};
use tg_gpu::models::contact_graspnet::gpu::CgnEngine;
use tg_gpu::models::contact_graspnet::{forward_cpu, level_sizes, CgnWeights, NSAMPLE};
use tg_gpu::ops::build_grasps::GripperParams;
use tg_gpu::ops::build_grasps::GRASP_STRIDE;
use tg_gpu::ops::grasp_candidates::variants_of;
use tg_gpu::ops::sa_mlp::Dense;
use tg_gpu::pipeline::cloud::{load_input, prepare, InputOptions, Region};
use tg_gpu::weights::SafeTensors;
use tg_gpu::Result;

/// FLOPs of the lean forward this engine runs (final SA dropped, heads collapsed, first layer of levels with
/// features factorised) on `n` points, by the spec's §8 rules: a multiply-add is 2, bias + ReLU + BN affine 4 per
/// output, max 1 per channel, a brute-force distance 8 per pair. Edges are the worst case (NSAMPLE + 1 per centre,
/// the reference's quirk): the real count depends on the density and is not read back. In GFLOP.
pub fn forward_gflop(w: &CgnWeights, n: usize) -> f64 {
    let [m0, m1, m2] = level_sizes(n);
    let edges = (NSAMPLE + 1) as f64;
    let mut f = 0f64;
    // FPS (9 per point per step) and the ball query (one distance per centre–source pair, shared by the radii).
    let levels = [(n, m0), (m0, m1), (m1, m2)];
    for &(src, ctr) in &levels {
        f += (src * ctr) as f64 * (9.0 + 8.0);
    }
    let dense = |d: &Dense| (2 * d.inp * d.out + 4 * d.out) as f64;
    for (branches, &(src, ctr)) in w.sa.iter().zip(&levels) {
        for br in branches {
            let e = edges * ctr as f64;
            if br.c_in == 0 {
                f += e * dense(&br.first);
            } else {
                // W·[x_j, p_j] once per source, W_p·c_i once per centre, one subtraction + bias/ReLU per edge.
                f += src as f64 * (2 * br.first.inp * br.first.out) as f64
                    + ctr as f64 * (2 * 3 * br.first.out) as f64
                    + e * (5 * br.first.out) as f64;
            }
            let mut last = br.first.out;
            for d in &br.rest {
                f += e * dense(d);
                last = d.out;
            }
            f += e * last as f64;
        }
    }
    // Feature propagation: FP0 on level-2 points, FP1 on level 1, FP2 on level 0 (3-NN search 8 per pair).
    for (mlp, (rows, src)) in w.fp.iter().zip([(m2, m2), (m1, m2), (m0, m1)]) {
        f += (rows * src * 8) as f64;
        f += rows as f64 * mlp.layers.iter().map(dense).sum::<f64>();
    }
    f += m0 as f64 * (2 * w.heads.inp * w.heads.out + w.heads.out) as f64;
    f * 1e-9
}

/// What `bench_grasp` runs (the `tg-gpu bench grasp` flags of the same names).
#[derive(Debug, Clone)]
pub struct BenchGraspOptions {
    /// Timed repetitions (after one warm-up).
    pub reps: usize,
    /// Input cloud (default: the bundled scene examples/cgn_005274/cloud.npy, 20000 points).
    pub input: Option<PathBuf>,
    /// Skip the CPU reference run.
    pub no_cpu: bool,
    pub weights: Option<PathBuf>,
    /// Also list GPU time per kernel (summed over its dispatches), largest first.
    pub kernels: bool,
}

/// Results of `bench_grasp`.
#[derive(Clone, Debug)]
pub struct BenchGraspReport {
    pub adapter: String,
    pub n_points: usize,
    pub reps: usize,
    /// (stage, median GPU ms) from timestamps; empty when the adapter has none.
    pub stages: Vec<(String, f64)>,
    /// (kernel, median GPU ms summed over its dispatches, dispatches per forward), largest first.
    pub kernels: Vec<(String, f64, usize)>,
    pub forward_wall_ms: f64,
    /// `forward_gflop` for this cloud and these weights.
    pub gflop: f64,
    pub post_ms: f64,
    pub cpu_ms: Option<f64>,
    /// Grasp scoring (`grasp::score_gpu`): candidates (grasps × variants), scene points read (target +
    /// obstacles), median wall ms of the GPU scorer (record, submit, download) and of its CPU reference.
    pub candidates: usize,
    pub scene_points: usize,
    pub score_gpu_ms: f64,
    pub score_cpu_ms: f64,
}

use crate::bench::median;

fn stage_of(kernel_tag: &str) -> &'static str {
    match kernel_tag {
        "fps" => "FPS",
        "ball_query" => "grouping (ball query)",
        "sa_mlp" | "sa_linear" => "SA MLPs",
        "fp" => "propagation (3-NN + FP MLPs)",
        _ => "heads + grasp construction",
    }
}

/// Run the benchmark (library entry point for the CLI).
pub fn bench_grasp(ctx: &Context, a: &BenchGraspOptions) -> Result<BenchGraspReport> {
    crate::bench::check_reps(a.reps)?;
    let input = tg_gpu::paths::resolve(a.input.as_deref(), tg_gpu::paths::BENCH_CLOUD);
    let scene = load_input(&input, &InputOptions::default())?;
    let prep = prepare(&scene, Some(0), Region::Full)?;
    let n = prep.points.len() / 3;
    let weights = CgnWeights::from_safetensors(&SafeTensors::open(tg_gpu::paths::resolve(
        a.weights.as_deref(),
        tg_gpu::paths::CGN_WEIGHTS,
    ))?)?;
    let g = GripperParams::default();
    let engine = CgnEngine::new(ctx, &weights, g)?;
    // Warm-up: pipelines built, pool filled.
    let out = engine.forward(ctx, &prep.points, false)?;
    let reps = a.reps;
    let mut walls = Vec::new();
    let mut per_stage: Vec<Vec<(String, f64)>> = Vec::new();
    let mut per_kernel: Vec<Vec<(String, f64, usize)>> = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        engine.forward(ctx, &prep.points, false)?;
        walls.push(t.elapsed().as_secs_f64() * 1e3);
        if ctx.has_timestamps() {
            engine.set_input(ctx, &prep.points)?;
            let mut st = ctx.stage_profiled("contact-graspnet forward (profiled)", 256);
            let mut tags = Vec::new();
            engine.record_tagged(&mut st, n, &mut tags)?;
            let times = st.submit_profiled()?;
            let mut acc: Vec<(String, f64)> = Vec::new();
            let mut kacc: Vec<(String, f64, usize)> = Vec::new();
            for (i, (kname, ms)) in times.iter().enumerate() {
                match kacc.iter_mut().find(|(k, _, _)| k == kname) {
                    Some(e) => {
                        e.1 += ms;
                        e.2 += 1;
                    }
                    None => kacc.push((kname.clone(), *ms, 1)),
                }
                let s = stage_of(tags.get(i).copied().unwrap_or("heads"));
                match acc.iter_mut().find(|(k, _)| k == s) {
                    Some(e) => e.1 += ms,
                    None => acc.push((s.to_string(), *ms)),
                }
            }
            per_stage.push(acc);
            per_kernel.push(kacc);
        }
    }
    let mut kernels: Vec<(String, f64, usize)> = per_kernel
        .first()
        .map(|first| {
            first
                .iter()
                .map(|(name, _, count)| {
                    let v = per_kernel
                        .iter()
                        .map(|r| r.iter().find(|k| &k.0 == name).map_or(0.0, |k| k.1))
                        .collect();
                    (name.clone(), median(v), *count)
                })
                .collect()
        })
        .unwrap_or_default();
    kernels.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut stages = Vec::new();
    if let Some(first) = per_stage.first() {
        for (name, _) in first {
            let v: Vec<f64> = per_stage
                .iter()
                .map(|r| {
                    r.iter()
                        .find(|(k, _)| k == name)
                        .map(|x| x.1)
                        .unwrap_or(0.0)
                })
                .collect();
            stages.push((name.clone(), median(v)));
        }
    }
    let mut posts = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        let _ = postprocess(&out.grasps, None, &prep.points, &PostOptions::default());
        posts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    // Geometric checks of every grasp × variant (the product path's), GPU scorer against its CPU reference.
    let geo = scene_geometry(&scene.points, scene.mask.as_deref(), prep.mean);
    let go = GeoOptions::default();
    let variants = variants_of(&go);
    let rows = out.grasps.len() / GRASP_STRIDE;
    let mut scorer = GraspScorer::new(ctx)?;
    scorer.set_scene(ctx, &geo)?;
    let gt = ctx.upload_f32(&out.grasps, &[rows, GRASP_STRIDE])?;
    let mut score_gpu = Vec::new();
    for k in 0..=reps {
        let t = Instant::now();
        let mut st = ctx.stage("grasp scoring");
        let s = scorer.record(&mut st, &gt, rows, &variants, &go)?;
        st.submit()?;
        GraspScorer::download(ctx, &s)?;
        if k > 0 {
            score_gpu.push(t.elapsed().as_secs_f64() * 1e3); // the first run builds the pool
        }
    }
    let mut score_cpu_ms = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        score_cpu(&out.grasps, rows, &variants, &geo, &go);
        score_cpu_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu_ms = if a.no_cpu {
        None
    } else {
        let t = Instant::now();
        forward_cpu(&weights, &prep.points, g)?;
        Some(t.elapsed().as_secs_f64() * 1e3)
    };
    Ok(BenchGraspReport {
        adapter: ctx.describe(),
        n_points: n,
        reps,
        stages,
        kernels,
        forward_wall_ms: median(walls),
        gflop: forward_gflop(&weights, n),
        post_ms: median(posts),
        cpu_ms,
        candidates: rows * variants.len(),
        scene_points: geo.target.len() + geo.obstacles.len(),
        score_gpu_ms: median(score_gpu),
        score_cpu_ms: median(score_cpu_ms),
    })
}

pub fn print_report(r: &BenchGraspReport, kernels: bool) {
    println!("tg-gpu bench grasp — adapter: {}", r.adapter);
    println!(
        "Contact-GraspNet, {} points, median of {} runs",
        r.n_points, r.reps
    );
    if r.stages.is_empty() {
        println!("  (adapter has no timestamp queries: per-stage GPU times unavailable)");
    }
    let gpu_total: f64 = r.stages.iter().map(|s| s.1).sum();
    for (k, v) in &r.stages {
        println!("  {k:<34} {v:>10.2} ms (GPU)");
    }
    if !r.stages.is_empty() {
        println!(
            "  {:<34} {:>10.2} ms (GPU, sum of stages)",
            "network", gpu_total
        );
    }
    println!(
        "  {:<34} {:>10.2} ms (CPU, threshold+collision+NMS+top-k)",
        "post-processing", r.post_ms
    );
    println!(
        "  {:<34} {:>10.2} ms (wall: upload, one submission, one packed readback)",
        "forward", r.forward_wall_ms
    );
    let gf = |ms: f64| r.gflop / (ms * 1e-3);
    println!(
        "  GFLOP/s ({:.1} GFLOP: spec §8 rules on these sizes, worst-case edges): {:.1} (wall){}",
        r.gflop,
        gf(r.forward_wall_ms),
        if gpu_total > 0.0 {
            format!(", {:.1} (GPU stages)", gf(gpu_total))
        } else {
            String::new()
        }
    );
    println!(
        "  {:<34} {:>10.2} ms (wall: GPU scorer, one submission + download) vs {:.2} ms CPU reference (same run); {} candidates × {} scene points",
        "grasp scoring", r.score_gpu_ms, r.score_cpu_ms, r.candidates, r.scene_points
    );
    if kernels && !r.kernels.is_empty() {
        println!("  GPU time per kernel:");
        for (k, ms, count) in &r.kernels {
            println!("    {k:<32} {ms:>10.2} ms ({count} dispatches)");
        }
    }
    if let Some(c) = r.cpu_ms {
        println!("  CPU reference forward (same run, 1 thread): {c:.1} ms = {:.2} GFLOP/s; GPU speed-up {:.1}×", gf(c), c / r.forward_wall_ms);
    }
}

pub fn run_bench_grasp(ctx: &Context, a: &BenchGraspOptions) -> Result<()> {
    let r = bench_grasp(ctx, a)?;
    print_report(&r, a.kernels);
    Ok(())
}

#[cfg(test)]
mod tests {
    #[allow(unused_imports)]
    // unused where a harness-less target (benches/kernels.rs) drops the #[test]
    use super::*;

    /// The count reproduces the spec's §8 lean worst case (21.1 GFLOP at 20000 points) from the committed weights'
    /// widths; the spec rounds its rows to 2–3 digits, hence 2 %.
    #[test]
    fn gflop_matches_spec_worst_case() {
        let p = tg_gpu::paths::resolve(None, tg_gpu::paths::CGN_WEIGHTS);
        let w = CgnWeights::from_safetensors(&SafeTensors::open(&p).unwrap()).unwrap();
        let g = forward_gflop(&w, 20_000);
        eprintln!("lean forward at 20000 points, worst-case edges: {g:.3} GFLOP");
        assert!((g - 21.1).abs() < 0.02 * 21.1, "{g} GFLOP");
        assert!(forward_gflop(&w, 5_000) < g, "fewer points, fewer FLOPs");
    }
}
