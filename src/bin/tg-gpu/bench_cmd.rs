//! `tg-gpu bench` flags and dispatch; the benches themselves are `crate::bench`.

use clap::Subcommand;
use tg_gpu::paths::{resolve, CGN_WEIGHTS};

use crate::{bench_grasp, context};

#[derive(Subcommand)]
pub enum BenchWhat {
    /// Image → grasps frames through the loop API (seeded full-size TGS weights unless given): per-stage ms and
    /// GFLOP/s, p50/p99 over N frames, the matmul floor, and the per-frame submissions/readbacks/allocations.
    Pipeline {
        #[arg(long, requires = "dinov2")]
        weights: Option<std::path::PathBuf>,
        #[arg(long, requires = "weights")]
        dinov2: Option<std::path::PathBuf>,
        /// Contact-GraspNet weights (default: the bundled conversion).
        #[arg(long)]
        cgn: Option<std::path::PathBuf>,
        /// Timed frames after one warm-up.
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// A frame of N objects with a segmentation map (every segment in the frame's one submission), timed
        /// against one object of the same image, interleaved in the same run: both latencies and their ratio.
        #[arg(long, value_name = "N")]
        segments: Option<usize>,
        /// Post-process on the GPU, in the frame's submission, even on a software adapter (where the host is
        /// faster and is the default): the readback then holds the ranked grasps only.
        #[arg(long)]
        gpu_scoring: bool,
    },
    /// Contact-GraspNet forward + post-processing on a 20000-point cloud: median ms per stage, CPU reference time.
    Grasp(bench_grasp::BenchGraspArgs),
    /// Gaussian splatting: median ms per frame and per stage at 16k, 100k, 1M Gaussians, 512² and 1920×1080.
    Render {
        /// Only 16k and 100k Gaussians at 512² and 256², fewer repetitions.
        #[arg(long)]
        quick: bool,
        #[arg(long, default_value_t = 10)]
        reps: usize,
    },
    /// Core kernels: matmul, elementwise, ...
    Kernels {
        /// Smaller sizes and fewer repetitions.
        #[arg(long)]
        quick: bool,
    },
    /// TGS reconstruction at full size on seeded weights: DINOv2-B and the point generator per block; with
    /// --forward the whole forward per stage (GFLOP/s against each stage's FLOPs) beside the adapter's matmul rate.
    Reconstruct {
        /// Fewer repetitions; no CPU reference for the point-transformer block.
        #[arg(long)]
        quick: bool,
        /// Also time the whole part-1 networks on a software adapter (minutes on lavapipe).
        #[arg(long)]
        full: bool,
        /// The whole image → Gaussians forward, stage by stage (about 1 TFLOP: minutes on a software adapter).
        #[arg(long)]
        forward: bool,
        /// With --forward: real weights instead of the seeded full-size ones (both files needed).
        #[arg(long, requires = "dinov2")]
        weights: Option<std::path::PathBuf>,
        #[arg(long, requires = "weights")]
        dinov2: Option<std::path::PathBuf>,
        /// With --forward: timed repetitions per stage.
        #[arg(long, default_value_t = 2)]
        reps: usize,
    },
    /// One matmul shape and kernel configuration (for tuning on an adapter). Without --tiles or --blocked it
    /// runs the kernel `matmul` picks for this adapter.
    Matmul {
        #[arg(long, default_value_t = 1024)]
        m: usize,
        #[arg(long, default_value_t = 1024)]
        n: usize,
        #[arg(long, default_value_t = 1024)]
        k: usize,
        /// Tiled kernel (GPUs) with tile BM,BN,BK,TM,TN, e.g. 64,64,16,4,4
        #[arg(long, conflicts_with = "blocked")]
        tiles: Option<String>,
        /// Register-blocked kernel (software adapters): block RM,RN per lane and LC lanes along n, e.g. 16,16,8
        #[arg(long)]
        blocked: Option<String>,
        #[arg(long, default_value_t = 5)]
        reps: usize,
        /// Also time the CPU reference.
        #[arg(long)]
        cpu: bool,
    },
}

/// `tg-gpu bench` with no subcommand: every bench briefly, one table.
pub fn run_all(adapter: Option<&str>) -> tg_gpu::Result<()> {
    let ctx = context(adapter)?;
    let mut rows = crate::bench::bench_kernels(&ctx, true)?;
    rows.extend(crate::bench::tgs::bench_reconstruct(&ctx, true, false)?);
    let g = crate::bench::grasp::bench_grasp(
        &ctx,
        &crate::bench::grasp::BenchGraspOptions {
            reps: 2,
            input: None,
            no_cpu: true,
            weights: None,
            kernels: false,
        },
    )?;
    crate::bench::grasp::print_report(&g, false);
    if !ctx.is_software() {
        let cgn = resolve(None, CGN_WEIGHTS);
        let b = crate::bench::pipeline::bench_pipeline(
            &ctx,
            None,
            &cgn,
            3,
            None,
            false,
            Some(&crate::alloc_count::allocations),
        )?;
        let (p50, p99) = b.p50_p99();
        rows.extend(b.rows);
        println!("# pipeline: p50 {p50:.1} ms, p99 {p99:.1} ms per frame");
    } else {
        println!("# software adapter: the full-size TGS forward and pipeline (about 1 TFLOP a frame) are left out; `tg-gpu bench pipeline` runs them");
    }
    let k = tg_gpu::ops::matmul::MatmulKernel::auto(&ctx, 1024, 1024, 1024);
    rows.push(crate::bench::bench_matmul(
        &ctx, 1024, 1024, 1024, k, 3, false,
    )?);
    crate::bench::print_table(&ctx, "tg-gpu bench (all, brief)", &rows);
    Ok(())
}

pub fn run(adapter: Option<&str>, what: &BenchWhat) -> tg_gpu::Result<()> {
    let ctx = context(adapter)?;
    match what {
        BenchWhat::Pipeline {
            weights,
            dinov2,
            cgn,
            frames,
            segments,
            gpu_scoring,
        } => {
            let cgn = resolve(cgn.as_deref(), CGN_WEIGHTS);
            let files = weights.as_deref().zip(dinov2.as_deref());
            let mut b = crate::bench::pipeline::bench_pipeline(
                &ctx,
                files,
                &cgn,
                *frames,
                *segments,
                *gpu_scoring,
                Some(&crate::alloc_count::allocations),
            )?;
            let mut rows = std::mem::take(&mut b.rows);
            let k = tg_gpu::ops::matmul::MatmulKernel::auto(&ctx, 1024, 1024, 1024);
            rows.push(crate::bench::bench_matmul(
                &ctx, 1024, 1024, 1024, k, 3, false,
            )?);
            crate::bench::print_table(&ctx, "tg-gpu bench pipeline", &rows);
            let (p50, p99) = b.p50_p99();
            println!(
                "frame latency over {} frames: p50 {p50:.1} ms, p99 {p99:.1} ms",
                b.latencies_ms.len()
            );
            let f = &b.in_flight;
            let (i50, i99) = crate::bench::pipeline::p50_p99(&f.latencies_ms);
            if f.depth > 0 {
                println!(
                "frames in flight: {} over {} frames, latency p50 {i50:.1} ms, p99 {i99:.1} ms, {:.2} frames/s \
                 (blocking {:.2} frames/s)",
                f.depth,
                f.latencies_ms.len(),
                f.frames_per_s,
                b.blocking_frames_per_s()
            );
            }
            println!(
                "per frame: {} submissions, {} readbacks, {} allocations",
                b.per_frame.submissions, b.per_frame.readbacks, b.per_frame.buffers
            );
            println!(
                "per frame host: {} allocations, {} dispatches, {:.1} ms recording, {} bytes read back",
                b.host_allocations
                    .map(|a| a.to_string())
                    .unwrap_or_else(|| "?".into()),
                b.per_frame.dispatches,
                b.record_ms,
                b.per_frame.readback_bytes
            );
            println!("stages recorded: {}", b.stages.join(", "));
            if let Some(s) = &b.segments {
                let (one, all) = (
                    crate::bench::median(s.single_ms.clone()),
                    crate::bench::median(b.latencies_ms.clone()),
                );
                println!(
                    "segments: {} objects in one frame {all:.1} ms (median of {}), one object of the same image \
                     {one:.1} ms, ratio {:.2} (goal < 2); one object per frame: {} submissions, {} readbacks",
                    s.n,
                    b.latencies_ms.len(),
                    all / one,
                    s.single_counts.submissions,
                    s.single_counts.readbacks
                );
            }
            if b.segments.is_none() {
                println!(
                    "GFLOP per frame: {:.1} (whole reconstruction {:.1})",
                    b.gflop_frame, b.gflop_whole_reconstruction
                );
            }
            println!(
                "model on the device: {:.1} MiB uploaded once",
                b.weight_bytes as f64 / (1u64 << 20) as f64
            );
            Ok(())
        }
        BenchWhat::Grasp(a) => {
            crate::bench::grasp::run_bench_grasp(&ctx, &a.clone().into_options())
        }
        BenchWhat::Render { quick, reps } => {
            let (sizes, res): (&[usize], &[(u32, u32)]) = if *quick {
                (&[16_384, 100_000], &[(256, 256), (512, 512)])
            } else {
                (&[16_384, 100_000, 1_000_000], &[(512, 512), (1920, 1080)])
            };
            let reps = if *quick { (*reps).min(3) } else { *reps };
            // Rows print as they finish: the 1M-Gaussian cases take minutes on a software adapter.
            crate::bench::render::print_render_bench_header(&ctx);
            crate::bench::render::bench_render(&ctx, sizes, res, reps, 16_384, &mut |r| {
                crate::bench::render::print_render_bench_row(r)
            })?;
            // The adapter's own rate, measured in the same run, beside the CPU reference column.
            let k = tg_gpu::ops::matmul::MatmulKernel::auto(&ctx, 1024, 1024, 1024);
            let m = crate::bench::bench_matmul(&ctx, 1024, 1024, 1024, k, 3, false)?;
            println!(
                "# baseline in the same run: {} {} {:.1} ms, {:.1} {}",
                m.kernel,
                m.size,
                m.gpu_ms,
                m.rate(m.gpu_ms),
                m.unit
            );
            Ok(())
        }
        BenchWhat::Kernels { quick } => {
            let rows = crate::bench::bench_kernels(&ctx, *quick)?;
            crate::bench::print_table(&ctx, "tg-gpu bench kernels", &rows);
            Ok(())
        }
        BenchWhat::Reconstruct {
            quick,
            full,
            forward,
            weights,
            dinov2,
            reps,
        } => {
            if *reps == 0 {
                return Err(tg_gpu::Error::input("--reps must be at least 1"));
            }
            if *forward {
                use tg_gpu::ops::matmul::MatmulKernel;
                let files = weights.as_deref().zip(dinov2.as_deref());
                let (mut rows, bytes) = crate::bench::tgs::bench_tgs_forward(&ctx, files, *reps)?;
                // The floor: this adapter's own matmul rate, measured in the same run.
                let k = MatmulKernel::auto(&ctx, 1024, 1024, 1024);
                rows.push(crate::bench::bench_matmul(
                    &ctx, 1024, 1024, 1024, k, 3, false,
                )?);
                crate::bench::print_table(&ctx, "tg-gpu bench reconstruct --forward", &rows);
                println!(
                    "# model on the device: {:.1} MiB of weights",
                    bytes / (1u64 << 20) as f64
                );
                return Ok(());
            }
            let rows = crate::bench::tgs::bench_reconstruct(&ctx, *quick, *full)?;
            crate::bench::print_table(&ctx, "tg-gpu bench reconstruct", &rows);
            Ok(())
        }
        BenchWhat::Matmul {
            m,
            n,
            k,
            tiles,
            blocked,
            reps,
            cpu,
        } => {
            use tg_gpu::ops::matmul::{MatmulBlock, MatmulKernel, MatmulTiles};
            let kernel = match (tiles, blocked) {
                (Some(t), _) => {
                    let t = parse_u32s(t, 5, "--tiles", "BM,BN,BK,TM,TN")?;
                    MatmulKernel::Tiled(MatmulTiles {
                        bm: t[0],
                        bn: t[1],
                        bk: t[2],
                        tm: t[3],
                        tn: t[4],
                    })
                }
                (None, Some(b)) => {
                    let b = parse_u32s(b, 3, "--blocked", "RM,RN,LC")?;
                    MatmulKernel::Blocked(MatmulBlock {
                        rm: b[0],
                        rn: b[1],
                        lc: b[2],
                    })
                }
                (None, None) => MatmulKernel::auto(&ctx, *m, *n, *k),
            };
            let row = crate::bench::bench_matmul(&ctx, *m, *n, *k, kernel, *reps, *cpu)?;
            crate::bench::print_table(&ctx, "tg-gpu bench matmul", &[row]);
            Ok(())
        }
    }
}

/// `count` comma-separated unsigned integers for option `opt` (shaped like `form`).
fn parse_u32s(s: &str, count: usize, opt: &str, form: &str) -> tg_gpu::Result<Vec<u32>> {
    let v: Vec<u32> = s
        .split(',')
        .map(|v| v.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|_| tg_gpu::Error::input(format!("{opt} `{s}`: expected {form}")))?;
    if v.len() != count {
        return Err(tg_gpu::Error::input(format!(
            "{opt} `{s}`: expected {count} numbers ({form})"
        )));
    }
    Ok(v)
}
