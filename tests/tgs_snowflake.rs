//! The Snowflake SPD++ upsampler against the TGS tiny goldens (fixture README §7, tolerances §9.1) with the golden
//! inputs of each stage injected: `spd_feat_cond` from `dino_pg_tokens` (atol 1e-4), stage 0 from `points_coarse`,
//! the stage-0 condition and `spd0_knn_idx` → `points_up1` (atol 2e-5), stage 1 from golden `points_up1`, zero
//! condition, K_prev from our stage 0 and `spd1_knn_idx` → `points_up2` (atol 2e-5), on the GPU and on the CPU
//! reference; the GPU kNN on `points_coarse` and `points_up1` against the golden index rows; a repeated forward that
//! allocates nothing; GPU vs CPU on random odd-width weights and inputs; errors that name what is wrong.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, rel_l2, test_context, Rng};
use tg_gpu::gpu::{Context, DType, Tensor};
use tg_gpu::models::snowflake::{SnowflakeDims, SnowflakeWeights};
use tg_gpu::ops::knn::{knn, knn_cpu, knn_dist, KNN_K};
use tg_gpu::weights::{SafeTensors, VarBuilder};

const PREFIX: &str = "pointcloud_generator.pointcloud_upsampling.decoder";

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

fn open() -> (SafeTensors, SafeTensors) {
    (
        SafeTensors::open(data("tiny_tgs.safetensors")).unwrap(),
        SafeTensors::open(data("goldens.safetensors")).unwrap(),
    )
}

fn get_i32(g: &SafeTensors, name: &str, shape: &[usize]) -> Vec<i32> {
    let raw = g.raw(name).unwrap();
    assert_eq!(raw.shape, shape, "{name}");
    bytemuck::pod_collect_to_vec(raw.data)
}

/// `[C, T]` channel-first → `[T, C]` token-major.
fn transpose(x: &[f32], c: usize, t: usize) -> Vec<f32> {
    (0..t * c).map(|i| x[(i % c) * t + i / c]).collect()
}

/// The stage-0 condition as fixture README §7 derives it: `spd_feat_cond` without CLS as C×18×18, bilinearly resized
/// to 252×252 (align_corners=False, torch's f32 source-index formula), the column at each point's `spd0_src_pixel`,
/// zeros for −1. Only the needed pixels are evaluated. Returns `[N, C]`.
fn stage0_cond(feat: &[f32], c: usize, src_pixel: &[i32]) -> Vec<f32> {
    let (t, g, out) = (feat.len() / c, 18usize, 252usize);
    assert_eq!(t, 1 + g * g);
    let scale = g as f32 / out as f32;
    let taps = |dst: usize| {
        let s = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
        let i0 = s as usize;
        let i1 = (i0 + 1).min(g - 1);
        let l1 = s - i0 as f32;
        (i0, i1, 1.0 - l1, l1)
    };
    let mut cond = vec![0f32; src_pixel.len() * c];
    for (n, &px) in src_pixel.iter().enumerate() {
        if px < 0 {
            continue;
        }
        let (y0, y1, hy0, hy1) = taps(px as usize / out);
        let (x0, x1, wx0, wx1) = taps(px as usize % out);
        for ch in 0..c {
            let f = |y: usize, x: usize| feat[ch * t + 1 + y * g + x];
            cond[n * c + ch] = hy0 * (wx0 * f(y0, x0) + wx1 * f(y0, x1))
                + hy1 * (wx0 * f(y1, x0) + wx1 * f(y1, x1));
        }
    }
    cond
}

#[test]
fn widths_come_from_the_weights() {
    let (tgs, _) = open();
    let w = SnowflakeWeights::load(&VarBuilder::new(&tgs).pp(PREFIX)).unwrap();
    assert_eq!(w.up_factors(), vec![2, 4]);
    assert_eq!((w.cond_dim(), w.token_dim()), (128, 128));
    assert_eq!((w.stages[0].q_width(), w.stages[0].k_width()), (128, 128));
    // A wrong prefix names the first tensor looked for.
    let e = SnowflakeWeights::load(&VarBuilder::new(&tgs).pp("decoderX")).expect_err("must fail");
    assert!(
        e.to_string()
            .contains("decoderX.mlp_feat_cond.mlp.0.weight"),
        "{e}"
    );
}

#[test]
fn feat_cond_matches_golden() {
    let ctx = test_context();
    let (tgs, g) = open();
    let w = SnowflakeWeights::load(&VarBuilder::new(&tgs).pp(PREFIX)).unwrap();
    let m = w.upload(&ctx).unwrap();
    let tokens = g.get_f32("dino_pg_tokens", &[325, 128]).unwrap();
    let want = transpose(&g.get_f32("spd_feat_cond", &[128, 325]).unwrap(), 128, 325);
    let tt = ctx.upload_f32(&tokens, &[325, 128]).unwrap();
    let y = ctx.run("feat cond", |st| m.feat_cond(st, &tt)).unwrap();
    assert_eq!(y.shape, vec![325, 128]);
    let gpu = ctx.download_f32(&y).unwrap();
    let cpu = w.feat_cond_cpu(&tokens);
    let (eg, ec) = (max_abs(&gpu, &want), max_abs(&cpu, &want));
    eprintln!("spd_feat_cond: gpu max abs {eg}, cpu max abs {ec}");
    assert!(eg < 1e-4 && ec < 1e-4, "gpu {eg}, cpu {ec}");
}

fn as_u32(v: &[i32]) -> Vec<u32> {
    v.iter().map(|&i| i as u32).collect()
}

#[test]
fn stages_match_goldens() {
    let ctx = test_context();
    let (tgs, g) = open();
    let w = SnowflakeWeights::load(&VarBuilder::new(&tgs).pp(PREFIX)).unwrap();
    let m = w.upload(&ctx).unwrap();
    assert_eq!(m.stages(), 2);
    let p0 = g.get_f32("points_coarse", &[2048, 3]).unwrap();
    let p1 = g.get_f32("points_up1", &[4096, 3]).unwrap();
    let p2 = g.get_f32("points_up2", &[16384, 3]).unwrap();
    let knn0 = get_i32(&g, "spd0_knn_idx", &[2048, 16]);
    let knn1 = get_i32(&g, "spd1_knn_idx", &[4096, 16]);
    let cond0 = stage0_cond(
        &g.get_f32("spd_feat_cond", &[128, 325]).unwrap(),
        128,
        &get_i32(&g, "spd0_src_pixel", &[2048]),
    );
    let up = |v: &[f32], s: &[usize]| ctx.upload_f32(v, s).unwrap();
    let (p0t, p1t, c0t) = (
        up(&p0, &[2048, 3]),
        up(&p1, &[4096, 3]),
        up(&cond0, &[2048, 128]),
    );
    let k0t = ctx.upload(&knn0, &[2048, 16], DType::I32).unwrap();
    let k1t = ctx.upload(&knn1, &[4096, 16], DType::I32).unwrap();
    let forward = |ctx: &Context| {
        ctx.run("snowflake", |st| {
            let s0 = m.stage(st, 0, &p0t, Some(&c0t), None, Some(&k0t))?;
            let s1 = m.stage(st, 1, &p1t, None, Some(&s0.feat), Some(&k1t))?;
            Ok((s0, s1))
        })
        .unwrap()
    };
    let (s0, s1) = forward(&ctx);
    assert_eq!(s0.points.shape, vec![4096, 3]);
    assert_eq!(s0.feat.shape, vec![4096, 128]);
    assert_eq!(s1.points.shape, vec![16384, 3]);
    let g0 = ctx.download_f32(&s0.points).unwrap();
    let g1 = ctx.download_f32(&s1.points).unwrap();
    let f0 = ctx.download_f32(&s0.feat).unwrap();
    let (e0, e1) = (max_abs(&g0, &p1), max_abs(&g1, &p2));
    eprintln!("gpu: points_up1 max abs {e0}, points_up2 max abs {e1}");
    assert!(
        e0 < 2e-5 && e1 < 2e-5,
        "gpu points: stage 0 {e0}, stage 1 {e1}"
    );

    // The CPU reference on the same golden inputs, stage 1 fed our CPU stage-0 K_cur.
    let c0 = w.stage_cpu(0, &p0, Some(&cond0), None, Some(&as_u32(&knn0)));
    let c1 = w.stage_cpu(1, &p1, None, Some(&c0.feat), Some(&as_u32(&knn1)));
    let (ec0, ec1) = (max_abs(&c0.points, &p1), max_abs(&c1.points, &p2));
    let ef = rel_l2(&f0, &c0.feat);
    eprintln!(
        "cpu: points_up1 max abs {ec0}, points_up2 max abs {ec1}; K_cur gpu-vs-cpu rel L2 {ef}"
    );
    assert!(
        ec0 < 2e-5 && ec1 < 2e-5,
        "cpu points: stage 0 {ec0}, stage 1 {ec1}"
    );
    // K_cur: both f32 evaluations of the same layers (GPU f32 sums, CPU f64 sums rounded per layer).
    assert!(ef < 1e-5, "K_cur rel L2 {ef}");

    // Steady state: the same forward again creates no buffer and reproduces the bytes.
    drop((s0, s1));
    let before = ctx.pool_allocations();
    let (s0, s1) = forward(&ctx);
    assert_eq!(ctx.download_f32(&s0.points).unwrap(), g0);
    assert_eq!(ctx.download_f32(&s1.points).unwrap(), g1);
    assert_eq!(
        ctx.pool_allocations(),
        before,
        "a repeated forward created buffers"
    );
}

#[test]
fn gpu_knn_matches_golden_rows() {
    // The official float32 distance formula reproduces the golden rows exactly, as sets and even in order; the
    // fixture's tightest stage-1 row (relative 16th/17th gap 1.2e-6) included. With exact distances one stage-1 row
    // picks another set (fixture §9.2), which the count below shows.
    let ctx = test_context();
    let (_, g) = open();
    for (pts, idx, n) in [
        ("points_coarse", "spd0_knn_idx", 2048usize),
        ("points_up1", "spd1_knn_idx", 4096),
    ] {
        let p = g.get_f32(pts, &[n, 3]).unwrap();
        let want = as_u32(&get_i32(&g, idx, &[n, 16]));
        let pt = ctx.upload_f32(&p, &[n, 3]).unwrap();
        let k = ctx.run("knn", |st| knn(st, &pt, &pt)).unwrap();
        let got = ctx.download_u32(&k).unwrap();
        let sorted = |r: &[u32]| {
            let mut v = r.to_vec();
            v.sort();
            v
        };
        let as_sets = got
            .chunks(KNN_K)
            .zip(want.chunks(KNN_K))
            .filter(|(a, b)| sorted(a) != sorted(b))
            .count();
        let in_order = got
            .chunks(KNN_K)
            .zip(want.chunks(KNN_K))
            .filter(|(a, b)| a != b)
            .count();
        // Exact (f64) distances for comparison: rows whose set would change.
        let exact_flips = (0..n)
            .filter(|&i| {
                let q = &p[3 * i..3 * i + 3];
                let mut d: Vec<(f64, u32)> = (0..n)
                    .map(|j| {
                        let y = &p[3 * j..3 * j + 3];
                        let e: f64 = (0..3).map(|a| (q[a] as f64 - y[a] as f64).powi(2)).sum();
                        (e, j as u32)
                    })
                    .collect();
                d.select_nth_unstable_by(KNN_K - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                sorted(&d[..KNN_K].iter().map(|v| v.1).collect::<Vec<_>>())
                    != sorted(&want[i * KNN_K..(i + 1) * KNN_K])
            })
            .count();
        eprintln!(
            "{idx}: {as_sets} of {n} rows differ as sets, {in_order} in order; exact f64 distances would change {exact_flips}"
        );
        assert_eq!(as_sets, 0, "{idx}: {as_sets} rows differ as sets");
        // The CPU reference agrees as well.
        assert_eq!(knn_cpu(&p, &p, KNN_K), got, "{idx}: cpu reference");
        // How tight the boundary gets under the official formula (relative 16th/17th gap per row).
        let gaps: Vec<f64> = (0..n)
            .map(|i| {
                let q = &p[3 * i..3 * i + 3];
                let mut d: Vec<f32> = (0..n).map(|j| knn_dist(q, &p[3 * j..3 * j + 3])).collect();
                d.sort_by(f32::total_cmp);
                ((d[KNN_K] - d[KNN_K - 1]) / d[KNN_K]) as f64
            })
            .collect();
        let tight = gaps.iter().copied().fold(f64::MAX, f64::min);
        let ties: Vec<usize> = (0..n).filter(|&i| gaps[i] == 0.0).collect();
        // Rows whose 16th and 17th official-formula distances are bit-equal: the golden breaks those ties towards
        // the lower index, as the kernel does.
        eprintln!("{idx}: smallest relative 16th/17th gap {tight:e}, exact f32 ties at the boundary in rows {ties:?}");
    }
}

fn dims() -> SnowflakeDims {
    // Odd widths everywhere they are free (the blocked matmul and vec4 elementwise fall back to their scalar forms).
    SnowflakeDims {
        token_dim: 19,
        cond_hidden: 23,
        cond_dim: 13,
        up_factors: vec![3, 2],
        feat: 21,
        small: 11,
        mlp2_hidden: 29,
        attn: 9,
        pos_hidden: 7,
        attn_hidden: 33,
        ps_in: 5,
    }
}

/// kNN rows equal up to near-ties. Stage 1's points are stage 0's children, which sit close together, so two
/// neighbours can be equidistant to within the ulp by which the GPU's and the CPU's evaluation of the kernel's
/// formula differ (fused multiply-adds): then their order may swap. Per row and rank, the GPU's neighbour must be
/// as far as the CPU's to within 1e-6 × (1 + |q|² + |p|²), a few f32 ulp of the formula's terms; the indices
/// must be distinct.
fn assert_knn_equivalent(pts: &[f32], gpu: &[u32], cpu: &[u32], k: usize, what: &str) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: row count");
    let p = |i: u32| &pts[3 * i as usize..3 * i as usize + 3];
    let sq = |v: &[f32]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    for (row, (g, c)) in gpu.chunks(k).zip(cpu.chunks(k)).enumerate() {
        let q = &pts[3 * row..3 * row + 3];
        let mut seen = g.to_vec();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(
            seen.len(),
            k,
            "{what}: row {row} repeats a neighbour: {g:?}"
        );
        for r in 0..k {
            let (dg, dc) = (knn_dist(q, p(g[r])), knn_dist(q, p(c[r])));
            let tol = 1e-6 * (1.0 + sq(q) + sq(p(g[r])).max(sq(p(c[r]))));
            assert!(
                (dg - dc).abs() <= tol,
                "{what}: row {row} rank {r}: GPU {} at {dg}, CPU {} at {dc}",
                g[r],
                c[r]
            );
        }
    }
}

#[test]
fn random_stages_gpu_match_cpu() {
    // Tolerance: GPU and CPU evaluate the same f32 layers (GPU f32 sums, CPU f64 sums rounded per layer), through
    // two training-mode BatchNorms and a softmax; the golden runs show GPU-vs-float64 floors near 1e-6 on points, so
    // 2e-5 on points (O(1)) and 1e-4 relative L2 on features bound it with margin.
    let ctx = test_context();
    let mut rng = Rng::fresh("snowflake random");
    let d = dims();
    let w = SnowflakeWeights::seeded(&d, &mut rng);
    let m = w.upload(&ctx).unwrap();
    assert_eq!(m.up_factors(), d.up_factors);
    let n = 151;
    let pts = rng.vec_normal(n * 3, 0.3);
    let cond = rng.vec_normal(n * d.cond_dim, 1.0);
    let tokens = rng.vec_normal(37 * d.token_dim, 1.0);
    let (pt, ct) = (
        ctx.upload_f32(&pts, &[n, 3]).unwrap(),
        ctx.upload_f32(&cond, &[n, d.cond_dim]).unwrap(),
    );
    let tt = ctx.upload_f32(&tokens, &[37, d.token_dim]).unwrap();
    let (fc, s0, s1) = ctx
        .run("snowflake random", |st| {
            let fc = m.feat_cond(st, &tt)?;
            let s0 = m.stage(st, 0, &pt, Some(&ct), None, None)?;
            let s1 = m.stage(st, 1, &s0.points, None, Some(&s0.feat), None)?;
            Ok((fc, s0, s1))
        })
        .unwrap();
    let e = rel_l2(&ctx.download_f32(&fc).unwrap(), &w.feat_cond_cpu(&tokens));
    assert!(e < 1e-5, "feat_cond rel L2 {e}");
    // kNN: the GPU's rows equal the CPU reference's (random data has no near-ties at this size).
    let k0 = ctx.download_u32(&s0.knn).unwrap();
    assert_eq!(k0, knn_cpu(&pts, &pts, KNN_K), "stage-0 knn");
    let c0 = w.stage_cpu(0, &pts, Some(&cond), None, Some(&k0));
    let g0p = ctx.download_f32(&s0.points).unwrap();
    let g0f = ctx.download_f32(&s0.feat).unwrap();
    let (ep, ef) = (max_abs(&g0p, &c0.points), rel_l2(&g0f, &c0.feat));
    eprintln!("random stage 0: points max abs {ep}, K_cur rel L2 {ef}");
    assert!(ep < 2e-5 && ef < 1e-4, "stage 0: points {ep}, K_cur {ef}");
    // Stage 1 on the GPU's stage-0 output (so both sides see the same points) and its kNN.
    let k1 = ctx.download_u32(&s1.knn).unwrap();
    let c1 = w.stage_cpu(1, &g0p, None, Some(&g0f), Some(&k1));
    assert_knn_equivalent(&g0p, &k1, &knn_cpu(&g0p, &g0p, KNN_K), KNN_K, "stage-1 knn");
    let (ep, ef) = (
        max_abs(&ctx.download_f32(&s1.points).unwrap(), &c1.points),
        rel_l2(&ctx.download_f32(&s1.feat).unwrap(), &c1.feat),
    );
    eprintln!("random stage 1: points max abs {ep}, K_cur rel L2 {ef}");
    assert!(ep < 2e-5 && ef < 1e-4, "stage 1: points {ep}, K_cur {ef}");
    assert_eq!(s1.points.shape, vec![n * 3 * 2, 3]);
}

#[test]
fn bad_inputs_are_errors() {
    let ctx = test_context();
    let mut rng = Rng::new(7);
    let d = dims();
    let m = SnowflakeWeights::seeded(&d, &mut rng).upload(&ctx).unwrap();
    let up = |n: usize, c: usize| -> Tensor { ctx.upload_f32(&vec![0.1; n * c], &[n, c]).unwrap() };
    let (p, cond_bad, kp_bad) = (up(40, 3), up(40, d.cond_dim + 1), up(39, d.feat));
    let msg = |r: tg_gpu::Result<tg_gpu::models::snowflake::SpdStage>| {
        r.expect_err("must fail").to_string()
    };
    let e = msg(ctx.run("x", |st| m.stage(st, 0, &p, Some(&cond_bad), None, None)));
    assert!(
        e.contains("cond") && e.contains(&format!("[40, {}]", d.cond_dim)),
        "{e}"
    );
    let e = msg(ctx.run("x", |st| m.stage(st, 1, &p, None, Some(&kp_bad), None)));
    assert!(e.contains("k_prev"), "{e}");
    let e = msg(ctx.run("x", |st| m.stage(st, 2, &p, None, None, None)));
    assert!(e.contains("stage 2"), "{e}");
    let e = ctx
        .run("x", |st| m.feat_cond(st, &up(5, d.token_dim + 2)))
        .expect_err("must fail")
        .to_string();
    assert!(e.contains(&format!("[T, {}]", d.token_dim)), "{e}");
}

#[test]
fn wrong_weight_shapes_are_named() {
    // The decoder's tensors rewritten with one width changed: loading names that tensor and the shape it expected.
    use std::borrow::Cow;
    use tg_gpu::weights::{write_safetensors, WriteTensor};
    let (tgs, _) = open();
    let names: Vec<String> = tgs
        .names()
        .filter(|n| n.starts_with(PREFIX))
        .map(|s| s.to_string())
        .collect();
    let raws: Vec<_> = names.iter().map(|n| tgs.raw(n).unwrap()).collect();
    let bad = format!("{PREFIX}.uppers.1.skip_transformer.conv_value.weight");
    let ts: Vec<WriteTensor> = names
        .iter()
        .zip(&raws)
        .map(|(n, r)| {
            let (shape, data) = if *n == bad {
                // [64, 128, 1] → [64, 127, 1]
                (vec![64, 127, 1], Cow::Borrowed(&r.data[..64 * 127 * 4]))
            } else {
                (r.shape.clone(), Cow::Borrowed(r.data))
            };
            WriteTensor {
                name: n.clone(),
                dtype: r.dtype,
                shape,
                data,
            }
        })
        .collect();
    let p = std::env::temp_dir().join(format!(
        "tg-gpu-snowflake-{}.safetensors",
        std::process::id()
    ));
    write_safetensors(&p, &ts, &Default::default()).unwrap();
    let file = SafeTensors::open(&p).unwrap();
    let e = SnowflakeWeights::load(&VarBuilder::new(&file).pp(PREFIX))
        .expect_err("must fail")
        .to_string();
    let _ = std::fs::remove_file(&p);
    assert!(
        e.contains(&bad) && e.contains("[64, 128, 1]") && e.contains("[64, 127, 1]"),
        "{e}"
    );
}
