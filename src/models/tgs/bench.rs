//! `tg-gpu bench reconstruct`: the full-size networks of reconstruction part 1 (dinov2-base width, the
//! 512-wide 10-layer point transformer) on seeded random weights — median ms per block and for the whole network,
//! GFLOP/s against the spec's FLOP counts (§12: matmul MACs × 2), the CPU reference's time per block in the same
//! run. Whole-network rows run on hardware adapters only unless `full` is set (minutes on lavapipe).

use std::time::Instant;

use crate::bench::{time_ms, Row};
use crate::gpu::Context;
use crate::models::dinov2::{Dinov2Config, Dinov2Weights};
use crate::models::point_generator::{PointGeneratorWeights, Transformer1DConfig};
use crate::testutil::Rng;
use crate::Result;

const TOKENS: usize = 325;

/// FLOPs of one DINOv2 block at width d, MLP m, n tokens (spec §12's per-layer formula × 2).
pub fn dinov2_block_flops(n: usize, d: usize, m: usize) -> f64 {
    2.0 * (n * d * 3 * d + 2 * n * n * d + n * d * d + 2 * n * d * m) as f64
}

/// FLOPs of one Transformer1D block (N tokens, M context tokens of width x, inner i, GEGLU width f).
pub fn transformer1d_block_flops(nn: usize, mm: usize, x: usize, i: usize, f: usize) -> f64 {
    let self_attn = nn * i * 3 * i + 2 * nn * nn * i + nn * i * i;
    let cross = 2 * nn * i * i + 2 * mm * x * i + 2 * nn * mm * i;
    let ff = nn * i * 2 * f + nn * f * i;
    2.0 * (self_attn + cross + ff) as f64
}

fn row(kernel: &str, size: String, gpu_ms: f64, work: f64, cpu_ms: Option<f64>) -> Row {
    Row {
        kernel: kernel.into(),
        size,
        gpu_ms,
        work,
        unit: "GFLOP/s",
        cpu_ms,
    }
}

pub fn bench_reconstruct(ctx: &Context, quick: bool, full: bool) -> Result<Vec<Row>> {
    let reps = if quick { 2 } else { 5 };
    let whole = full || !ctx.is_software();
    let mut rng = Rng::new(5);
    let mut rows = Vec::new();

    // DINOv2-B: one block (GPU and CPU reference), then all 12 with embedding and final norm.
    let cfg = Dinov2Config {
        hidden: 768,
        layers: 1,
        heads: 12,
        mlp: 3072,
        pos_grid: 37,
        cond_dim: 768,
    };
    let w1 = Dinov2Weights::seeded(cfg, &mut rng);
    let g1 = w1.upload(ctx, 252)?;
    let x = rng.vec_normal(TOKENS * 768, 1.0);
    let cond = rng.vec_normal(768, 1.0);
    let xt = ctx.upload_f32(&x, &[TOKENS, 768])?;
    let ct = ctx.upload_f32(&cond, &[1, 768])?;
    let mods = ctx.run("mods", |st| g1.modulations(st, &ct))?;
    let ms = time_ms(reps, || {
        ctx.run("bench dinov2 block", |st| {
            g1.block(st, 0, &xt, &mods[0].0, &mods[0].1).map(drop)
        })?;
        ctx.wait()
    })?;
    let cm = w1.modulations_cpu(&cond);
    let s = Instant::now();
    std::hint::black_box(w1.block_cpu(0, &x, &cm[0], &cm[1]));
    let cpu = s.elapsed().as_secs_f64() * 1e3;
    rows.push(row(
        "dinov2 block",
        format!("{TOKENS}x768 h12 mlp3072"),
        ms,
        dinov2_block_flops(TOKENS, 768, 3072),
        Some(cpu),
    ));
    drop((g1, mods));
    if whole {
        let w = Dinov2Weights::seeded(Dinov2Config { layers: 12, ..cfg }, &mut rng);
        let g = w.upload(ctx, 252)?;
        let img = ctx.upload_f32(&rng.vec_normal(3 * 252 * 252, 1.0), &[1, 3, 252, 252])?;
        let ms = time_ms(reps, || {
            ctx.run("bench dinov2", |st| g.forward(st, &img, &ct).map(drop))?;
            ctx.wait()
        })?;
        let flops = 12.0 * dinov2_block_flops(TOKENS, 768, 3072)
            + 2.0 * (324 * 768 * 588) as f64
            + 2.0 * (24 * 768 * 1536) as f64;
        rows.push(row(
            "dinov2-b (12 blocks)",
            "252x252 -> 325x768".into(),
            ms,
            flops,
            None,
        ));
    }

    // Point transformer: one block (GPU; CPU reference when not quick), then the whole generator.
    let pcfg = Transformer1DConfig {
        channels: 512,
        inner: 512,
        heads: 8,
        layers: 1,
        cross_dim: 768,
        ff: 2048,
    };
    let n = 2048;
    let ctx_tokens = rng.vec_normal(TOKENS * 768, 1.0);
    let tt = ctx.upload_f32(&ctx_tokens, &[TOKENS, 768])?;
    let p1 = PointGeneratorWeights::seeded(n, pcfg, &mut rng);
    let g = p1.upload(ctx)?;
    let ms = time_ms(reps, || {
        ctx.run("bench point block", |st| {
            g.backbone.forward(st, &g.tokens_tensor(), &tt).map(drop)
        })?;
        ctx.wait()
    })?;
    let cpu = (!quick).then(|| {
        let s = Instant::now();
        std::hint::black_box(p1.backbone.forward_cpu(&p1.tokens, &ctx_tokens));
        s.elapsed().as_secs_f64() * 1e3
    });
    // One block plus the in/out projections and GroupNorm of the stack (proj FLOPs: 2 · 2·N·512²).
    let proj = 2.0 * 2.0 * (n * 512 * 512) as f64;
    rows.push(row(
        "point transformer 1 blk",
        format!("{n}x512 ctx {TOKENS}x768 h8"),
        ms,
        transformer1d_block_flops(n, TOKENS, 768, 512, 2048) + proj,
        cpu,
    ));
    drop(g);
    if whole {
        let p =
            PointGeneratorWeights::seeded(n, Transformer1DConfig { layers: 10, ..pcfg }, &mut rng);
        let g = p.upload(ctx)?;
        let ms = time_ms(reps, || {
            ctx.run("bench point generator", |st| g.forward(st, &tt).map(drop))?;
            ctx.wait()
        })?;
        let flops = 10.0 * transformer1d_block_flops(n, TOKENS, 768, 512, 2048)
            + proj
            + 2.0 * (n * 512 * 3) as f64;
        rows.push(row(
            "point generator (10 blk)",
            format!("{n}x512 -> {n}x3"),
            ms,
            flops,
            None,
        ));
    }
    Ok(rows)
}
