//! `tg-gpu bench reconstruct`: the full-size networks of reconstruction part 1 (dinov2-base width, the
//! 512-wide 10-layer point transformer) on seeded random weights — median ms per block and for the whole network,
//! GFLOP/s against the spec's FLOP counts (§12: matmul MACs × 2), the CPU reference's time per block in the same
//! run. Whole-network rows run on hardware adapters only unless `full` is set (minutes on lavapipe).

use std::time::Instant;

use crate::bench::{time_ms, Row};
use tg_gpu::gpu::Context;
use tg_gpu::models::dinov2::{Dinov2Config, Dinov2Weights};
use tg_gpu::models::point_generator::{PointGeneratorWeights, Transformer1DConfig};
use tg_gpu::rng::Rng;
use tg_gpu::weights::SafeTensors;
use tg_gpu::Result;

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

/// Matmul/conv FLOPs (MACs × 2) of each stage of the whole forward, counted from the weight shapes in the files
/// (spec §12's method: every ≥2-D weight times the rows it is applied to, plus the attention products), so they
/// follow the configuration the files hold. Names match the stages of `Tgs::forward_timed`.
pub fn stage_flops(
    tgs: &SafeTensors,
    dino_pg: &SafeTensors,
    dense: &[usize],
) -> Vec<(&'static str, f64)> {
    stage_flops_parts(tgs, dino_pg, dense).0
}

/// FLOPs of one frame's reconstruction as recorded for `record`: the point branch (the point generator's DINOv2,
/// the point generator and SPD++: what a grasps-only frame records) or the whole forward.
pub fn reconstruction_flops(
    tgs: &SafeTensors,
    dino_pg: &SafeTensors,
    dense: &[usize],
    record: tg_gpu::models::tgs::model::Record,
) -> f64 {
    use tg_gpu::models::tgs::model::Record;
    let (stages, main_tokenizer) = stage_flops_parts(tgs, dino_pg, dense);
    let whole: f64 = stages.iter().map(|(_, f)| f).sum();
    match record {
        Record::Whole => whole,
        Record::Points => {
            stages
                .iter()
                .filter(|(n, _)| n.starts_with("coarse") || n.starts_with("spd++"))
                .map(|(_, f)| f)
                .sum::<f64>()
                - main_tokenizer
        }
    }
}

/// The stages' FLOPs, and the main tokenizer's share of the coarse stage (its DINOv2 and modulations).
fn stage_flops_parts(
    tgs: &SafeTensors,
    dino_pg: &SafeTensors,
    dense: &[usize],
) -> (Vec<(&'static str, f64)>, f64) {
    let under = |st: &SafeTensors, prefix: &str| -> Vec<(String, Vec<usize>)> {
        st.names()
            .filter(|n| n.starts_with(prefix))
            .filter_map(|n| Some((n.to_string(), st.shape(n).ok()?)))
            .filter(|(_, s)| s.len() >= 2)
            .collect()
    };
    let numel = |s: &[usize]| s.iter().product::<usize>() as f64;
    let tokens = |st: &SafeTensors, prefix: &str| -> usize {
        // DINOv2: patches from the 252² image at patch 14, plus CLS.
        let _ = (st, prefix);
        (COND / 14) * (COND / 14) + 1
    };
    let dinov2 = |st: &SafeTensors, prefix: &str, mods: &str| -> f64 {
        let t = tokens(st, prefix);
        let mut f = 0.0;
        let mut layers = 0usize;
        let mut width = 0usize;
        for (n, s) in under(st, prefix) {
            if n.contains("position_embeddings")
                || n.contains("cls_token")
                || n.contains("_modulation")
            {
                continue;
            }
            if n.contains("patch_embeddings") {
                f += 2.0 * (t - 1) as f64 * numel(&s);
            } else {
                f += 2.0 * t as f64 * numel(&s);
            }
            if n.ends_with("attention.attention.query.weight") {
                layers += 1;
                width = s[0];
            }
        }
        f += layers as f64 * 4.0 * (t * t * width) as f64;
        f + under(tgs, mods)
            .iter()
            .map(|(_, s)| 2.0 * numel(s))
            .sum::<f64>()
    };
    let transformer = |prefix: &str, n: usize, m: usize| -> f64 {
        let mut f = 0.0;
        let mut attn = 0.0;
        for (name, s) in under(tgs, prefix) {
            let rows = if name.contains("attn2.to_k") || name.contains("attn2.to_v") {
                m
            } else {
                n
            };
            f += 2.0 * rows as f64 * numel(&s);
            if name.ends_with("attn1.to_q.weight") {
                attn += 4.0 * (n * n * s[0]) as f64 + 4.0 * (n * m * s[0]) as f64;
            }
        }
        f + attn
    };
    let t = tokens(tgs, "");
    let p0 = tgs
        .shape("pointcloud_generator.tokenizer.pcl_embeddings.weight")
        .map(|s| s[0])
        .unwrap_or(0);
    let main_tokenizer = dinov2(tgs, "image_tokenizer.model.", "image_tokenizer.modulations");
    let coarse = dinov2(
        dino_pg,
        "",
        "pointcloud_generator.image_tokenizer.modulations",
    ) + main_tokenizer
        + transformer("pointcloud_generator.backbone.", p0, t)
        + under(tgs, "pointcloud_generator.post_processor")
            .iter()
            .map(|(_, s)| 2.0 * p0 as f64 * numel(s))
            .sum::<f64>();
    let spd = "pointcloud_generator.pointcloud_upsampling.decoder.";
    let cond = under(tgs, &format!("{spd}mlp_feat_cond"))
        .iter()
        .map(|(_, s)| 2.0 * t as f64 * numel(s))
        .sum::<f64>();
    let mut out = vec![
        ("coarse (DINOv2 ×2 + point generator)", coarse),
        ("spd++ condition", cond),
    ];
    let names = ["spd++ stage 0", "spd++ stage 1", "spd++ stage 2+"];
    let mut n_in = p0;
    for (s, &n_out) in dense.iter().enumerate() {
        let mut f = 0.0;
        for (name, sh) in under(tgs, &format!("{spd}uppers.{s}.")) {
            let rows = if name.contains("pos_mlp") || name.contains("attn_mlp") {
                16 * n_in
            } else if name.contains("mlp_delta") {
                n_out
            } else {
                n_in
            };
            f += 2.0 * rows as f64 * numel(&sh);
        }
        let i = s.min(names.len() - 1);
        if s < names.len() - 1 {
            out.push((names[i], f));
        } else if let Some(last) = out.iter_mut().find(|(k, _)| *k == names[i]) {
            last.1 += f;
        } else {
            out.push((names[i], f));
        }
        n_in = n_out;
    }
    let n = n_in as f64;
    out.push(("projection", 0.0));
    let enc = under(tgs, "point_encoder.")
        .iter()
        .map(|(_, s)| 2.0 * n * numel(s))
        .sum::<f64>();
    out.push(("point encoder", enc));
    let res = tgs.shape("tokenizer.embeddings").map(|s| s[2]).unwrap_or(0);
    let tri = transformer("backbone.", 3 * res * res, t)
        + under(tgs, "post_processor.upsample")
            .iter()
            .map(|(_, s)| 2.0 * (3 * res * res) as f64 * numel(s))
            .sum::<f64>();
    out.push(("triplane transformer + upsampler", tri));
    let dec = under(tgs, "renderer.")
        .iter()
        .map(|(_, s)| 2.0 * n * numel(s))
        .sum::<f64>();
    out.push(("gaussian decoder", dec));
    (out, main_tokenizer)
}

const COND: usize = tg_gpu::models::tgs::image::COND_SIZE;

/// A synthetic condition image: an opaque textured disc on transparent, for benches.
pub fn bench_image() -> tg_gpu::models::tgs::image::CondImage {
    let s = COND;
    let mut rgba = vec![0u8; s * s * 4];
    for r in 0..s {
        for c in 0..s {
            let (dx, dy) = (c as f32 - 126.0, r as f32 - 126.0);
            if dx * dx + dy * dy < 80.0 * 80.0 {
                let i = 4 * (r * s + c);
                rgba[i] = (r * 255 / s) as u8;
                rgba[i + 1] = (c * 255 / s) as u8;
                rgba[i + 2] = 128;
                rgba[i + 3] = 255;
            }
        }
    }
    tg_gpu::models::tgs::image::cond_from_rgba(&rgba, s).expect("a valid synthetic image")
}

/// The whole TGS forward on seeded full-size weights (or the given files): per-stage ms (each stage submitted and
/// waited for on its own) with GFLOP/s against the stage's FLOP count, the whole forward in one submission, and
/// the device memory the uploaded model holds.
pub fn bench_tgs_forward(
    ctx: &Context,
    files: Option<(&std::path::Path, &std::path::Path)>,
    reps: usize,
) -> Result<(Vec<Row>, f64)> {
    use tg_gpu::models::tgs::camera::CondCamera;
    use tg_gpu::models::tgs::model::TgsWeights;
    let seeded;
    let (tgs_path, dino_path) = match files {
        Some((a, b)) => (a.to_path_buf(), b.to_path_buf()),
        None => {
            seeded = crate::bench::SeededFiles::write("tg-gpu-bench")?;
            (seeded.tgs.clone(), seeded.dinov2.clone())
        }
    };
    let tgs = SafeTensors::open(&tgs_path)?;
    let dino = SafeTensors::open(&dino_path)?;
    let w = TgsWeights::load(&tgs, &dino)?;
    let before = ctx.counts();
    let t = Instant::now();
    let model = w.upload(ctx, COND)?;
    ctx.wait()?;
    let upload_ms = t.elapsed().as_secs_f64() * 1e3;
    let weight_bytes = (ctx.counts() - before).upload_bytes as f64;
    let image = bench_image();
    let cam = CondCamera::default();
    model.write_inputs(ctx, &image, &cam)?;
    let (out, _) = model.forward_timed(ctx)?; // warm-up: pipelines compiled, pool filled
    let dense: Vec<usize> = out.points_up.iter().map(|p| p.numel() / 3).collect();
    drop(out);
    let flops = stage_flops(&tgs, &dino, &dense);
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); flops.len()];
    for _ in 0..reps.max(1) {
        let (_, times) = model.forward_timed(ctx)?;
        for (name, ms) in times {
            if let Some(i) = flops.iter().position(|(n, _)| *n == name) {
                per[i].push(ms);
            }
        }
    }
    let mut rows: Vec<Row> = flops
        .iter()
        .zip(per)
        .map(|((name, f), ms)| {
            row(
                name,
                "seeded full-size".into(),
                crate::bench::median(ms),
                *f,
                None,
            )
        })
        .collect();
    let whole = time_ms(reps.max(1), || {
        ctx.run("bench tgs", |st| model.forward(st).map(drop))?;
        ctx.wait()
    })?;
    let total: f64 = flops.iter().map(|(_, f)| f).sum();
    rows.push(row(
        "whole forward (1 submission)",
        format!("{} points", dense.last().copied().unwrap_or(0)),
        whole,
        total,
        None,
    ));
    eprintln!(
        "model upload {upload_ms:.0} ms; weights on the device {:.2} GiB",
        weight_bytes / (1u64 << 30) as f64
    );
    Ok((rows, weight_bytes))
}
