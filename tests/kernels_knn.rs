//! GPU vs CPU reference for the Snowflake kernels on fresh random data, odd sizes included: kNN-16 (`ops::knn`),
//! training-mode BatchNorm (`ops::batchnorm`), the SkipTransformer gathers and per-channel softmax aggregation
//! (`ops::skip_attention`) and the SPD row kernels (`ops::spd_ops`). Outputs are pooled, hence poisoned.

mod common;

use common::{max_abs, test_context, Rng};
use tg_gpu::gpu::{Context, DType, Tensor};
use tg_gpu::ops::batchnorm::{
    batchnorm_train, batchnorm_train_cpu, batchnorm_train_with, BnKernel, BATCHNORM,
};
use tg_gpu::ops::knn::{knn, knn_cpu, knn_dist, KNN_K};
use tg_gpu::ops::matmul::Act;
use tg_gpu::ops::skip_attention::{
    qk_pe, qk_pe_cpu, rel_pos, rel_pos_cpu, softmax_agg, softmax_agg_cpu,
};
use tg_gpu::ops::spd_ops::{
    child_points, child_points_cpu, colmax, colmax_cpu, pack_cpu, pack_into, PackSrc,
};

/// Rows where the GPU's kNN differs from the CPU's must be near-ties: the GPU row, under the CPU formula, is
/// ascending and its largest distance exceeds the CPU's K-th by at most `tol`, the formula's rounding bound
/// (a driver may fuse the squared norms' multiply-adds, which the CPU does not: a few ulp of |q|² + |y|²).
/// Returns the number of rows that differ.
fn check_knn_rows(src: &[f32], qry: &[f32], gpu: &[u32], cpu: &[u32], what: &str) -> usize {
    let mut differ = 0;
    for (i, (g, c)) in gpu.chunks(KNN_K).zip(cpu.chunks(KNN_K)).enumerate() {
        if g == c {
            continue;
        }
        differ += 1;
        let q = &qry[3 * i..3 * i + 3];
        let sq = |v: &[f32]| v.iter().map(|a| a * a).sum::<f32>();
        let tol = 8.0 * f32::EPSILON * (sq(q) + src.chunks(3).map(sq).fold(0.0, f32::max));
        let d = |j: u32| knn_dist(q, &src[3 * j as usize..3 * j as usize + 3]);
        let mut u = g.to_vec();
        u.sort();
        u.dedup();
        assert_eq!(
            u.len(),
            KNN_K,
            "{what} row {i}: repeated or invalid indices {g:?}"
        );
        assert!(
            g.iter().all(|&j| (j as usize) < src.len() / 3),
            "{what} row {i}: {g:?}"
        );
        for w in g.windows(2) {
            assert!(
                d(w[1]) >= d(w[0]) - tol,
                "{what} row {i}: not ascending {g:?}"
            );
        }
        let kth = d(c[KNN_K - 1]);
        let gmax = g.iter().map(|&j| d(j)).fold(f32::MIN, f32::max);
        assert!(
            gmax <= kth + tol,
            "{what} row {i}: gpu {g:?} vs cpu {c:?}: farthest {gmax} > K-th {kth} + {tol}"
        );
        eprintln!("{what} row {i}: near-tie within {tol} (gpu {g:?}, cpu {c:?})");
    }
    differ
}

fn run_knn(ctx: &Context, src: &[f32], qry: &[f32]) -> Vec<u32> {
    let s = ctx.upload_f32(src, &[src.len() / 3, 3]).unwrap();
    let q = ctx.upload_f32(qry, &[qry.len() / 3, 3]).unwrap();
    let out = ctx.run("knn", |st| knn(st, &s, &q)).unwrap();
    assert_eq!(out.shape, vec![qry.len() / 3, KNN_K]);
    ctx.download_u32(&out).unwrap()
}

#[test]
fn knn_matches_cpu_on_random_points() {
    let ctx = test_context();
    let mut rng = Rng::fresh("knn");
    // (sources, queries, self-query): exactly K sources, one partial tile, many tiles, a separate query set.
    for &(n, m, own) in &[
        (16, 16, true),
        (203, 203, true),
        (1000, 1000, true),
        (77, 31, false),
    ] {
        let src = rng.vec_normal(n * 3, 0.3);
        let qry = if own {
            src.clone()
        } else {
            rng.vec_normal(m * 3, 0.3)
        };
        let gpu = run_knn(&ctx, &src, &qry);
        let cpu = knn_cpu(&src, &qry, KNN_K);
        let differ = check_knn_rows(&src, &qry, &gpu, &cpu, &format!("n={n} m={m}"));
        eprintln!("knn n={n} m={m}: {differ} of {m} rows differ (all proven near-ties)");
        if own {
            // The point itself is a neighbour at distance ≈ 0 (not exactly: the formula cancels).
            for (i, row) in gpu.chunks(KNN_K).enumerate() {
                assert!(row.contains(&(i as u32)), "row {i} lacks itself: {row:?}");
            }
        }
    }
}

#[test]
fn knn_exact_ties_keep_the_lower_index() {
    // Every point three times (shuffled): duplicates have bit-identical distances, which must come out in index
    // order on both sides, and duplicated sets must agree exactly.
    let ctx = test_context();
    let mut rng = Rng::fresh("knn ties");
    let base = rng.vec_uniform(41 * 3, -0.5, 0.5);
    let mut order: Vec<usize> = (0..123).map(|i| i % 41).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i + 1));
    }
    let src: Vec<f32> = order
        .iter()
        .flat_map(|&b| base[3 * b..3 * b + 3].to_vec())
        .collect();
    let gpu = run_knn(&ctx, &src, &src);
    let cpu = knn_cpu(&src, &src, KNN_K);
    check_knn_rows(&src, &src, &gpu, &cpu, "duplicates");
    for (i, row) in gpu.chunks(KNN_K).enumerate() {
        // The nearest three are the point's own copies, in ascending index order.
        let mut copies: Vec<u32> = (0..123)
            .filter(|&j| order[j] == order[i])
            .map(|j| j as u32)
            .collect();
        copies.sort();
        assert_eq!(&row[..3], &copies[..], "row {i}: {row:?}");
        for w in row.windows(2) {
            let q = &src[3 * i..3 * i + 3];
            let d = |j: u32| knn_dist(q, &src[3 * j as usize..3 * j as usize + 3]);
            if d(w[0]) == d(w[1]) && order[w[0] as usize] == order[w[1] as usize] {
                assert!(w[0] < w[1], "row {i}: tie out of index order {row:?}");
            }
        }
    }
}

#[test]
fn knn_refuses_too_few_sources() {
    let ctx = test_context();
    let s = ctx.upload_f32(&[0.0; 15 * 3], &[15, 3]).unwrap();
    let e = ctx.run("knn", |st| knn(st, &s, &s)).expect_err("must fail");
    assert!(e.to_string().contains("need at least 16"), "{e}");
}

#[test]
fn batchnorm_matches_cpu() {
    // Tolerance: outputs are O(1) (normalised, γ ≈ 1); the GPU's f32 mean and variance are block sums of 64 rows
    // then ≤ 1100 block sums, relative error ≲ 1e-6 even with a mean of 5 (two-pass keeps x − μ exact to ulp(5)),
    // so max abs 2e-5 bounds it with margin; the CPU reference is f64.
    let ctx = test_context();
    let mut rng = Rng::fresh("batchnorm");
    for &(rows, c, offset, act) in &[
        (1usize, 5usize, 0.0f32, Act::None),
        (37, 3, 0.0, Act::Relu),
        (1000, 67, 5.0, Act::None),
        (999, 68, 5.0, Act::Relu),
        (70_001, 256, 0.5, Act::Relu),
    ] {
        let x: Vec<f32> = rng
            .vec_normal(rows * c, 1.3)
            .iter()
            .map(|v| v + offset)
            .collect();
        let g: Vec<f32> = rng.vec_normal(c, 0.1).iter().map(|v| v + 1.0).collect();
        let b = rng.vec_normal(c, 0.05);
        let xt = ctx.upload_f32(&x, &[rows, c]).unwrap();
        let gt = ctx.upload_f32(&g, &[c]).unwrap();
        let bt = ctx.upload_f32(&b, &[c]).unwrap();
        let want = batchnorm_train_cpu(&x, c, &g, &b, 1e-5, act);
        let mut forms = vec![BnKernel::Scalar];
        if c % 4 == 0 {
            forms.push(BnKernel::Vec4);
        }
        let mut outs = Vec::new();
        for kernel in forms {
            let y = ctx
                .run("bn", |st| {
                    batchnorm_train_with(st, &xt, &gt, &bt, 1e-5, act, kernel)
                })
                .unwrap();
            let got = ctx.download_f32(&y).unwrap();
            let e = max_abs(&got, &want);
            eprintln!("batchnorm {rows}x{c} offset {offset} {act:?} {kernel:?}: max abs {e}");
            assert!(e < 2e-5, "batchnorm {rows}x{c} {kernel:?}: max abs {e}");
            outs.push(got);
        }
        // Both forms sum every channel in the same order.
        assert!(outs.windows(2).all(|w| w[0] == w[1]), "forms differ");
    }
    // The vec4 form refuses a width it cannot run; its source validates without a device too.
    let x3 = ctx.upload_f32(&[1.0; 6], &[2, 3]).unwrap();
    let g3 = ctx.upload_f32(&[1.0; 3], &[3]).unwrap();
    let e = ctx
        .run("bn", |st| {
            batchnorm_train_with(st, &x3, &g3, &g3, 1e-5, Act::None, BnKernel::Vec4)
        })
        .expect_err("must fail");
    assert!(e.to_string().contains("multiple of 4"), "{e}");
    BATCHNORM
        .validate(&BATCHNORM.resolve(&[("VEC4", 1)]).unwrap())
        .unwrap();
    // Determinism: the same input gives the same bits.
    let x = rng.vec_normal(5000 * 33, 1.0);
    let xt = ctx.upload_f32(&x, &[5000, 33]).unwrap();
    let gt = ctx.upload_f32(&[1.0; 33], &[33]).unwrap();
    let bt = ctx.upload_f32(&[0.0; 33], &[33]).unwrap();
    let run = || {
        let y = ctx
            .run("bn", |st| {
                batchnorm_train(st, &xt, &gt, &bt, 1e-5, Act::None)
            })
            .unwrap();
        ctx.download_f32(&y).unwrap()
    };
    assert_eq!(run(), run());
}

fn up(ctx: &Context, v: &[f32], shape: &[usize]) -> Tensor {
    ctx.upload_f32(v, shape).unwrap()
}

fn random_knn(rng: &mut Rng, n: usize, kn: usize) -> Vec<u32> {
    (0..n * kn).map(|_| rng.below(n) as u32).collect()
}

#[test]
fn skip_attention_kernels_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("skip attention");
    for &(n, kn, d) in &[(1usize, 1usize, 1usize), (37, 16, 13), (301, 5, 64)] {
        let pos = rng.vec_normal(n * 3, 0.4);
        let idx = random_knn(&mut rng, n, kn);
        let q = rng.vec_normal(n * d, 1.0);
        let k = rng.vec_normal(n * d, 1.0);
        let v = rng.vec_normal(n * d, 1.0);
        let pe = rng.vec_normal(n * kn * d, 1.0);
        let logits = rng.vec_normal(n * kn * d, 3.0);
        let (pt, qt, kt, vt) = (
            up(&ctx, &pos, &[n, 3]),
            up(&ctx, &q, &[n, d]),
            up(&ctx, &k, &[n, d]),
            up(&ctx, &v, &[n, d]),
        );
        let pet = up(&ctx, &pe, &[n * kn, d]);
        let lt = up(&ctx, &logits, &[n * kn, d]);
        // Injected indices come as i32 from the goldens; the kernels read either.
        let it = ctx.upload(&idx, &[n, kn], DType::I32).unwrap();
        let (r, h, a) = ctx
            .run("skip attention", |st| {
                Ok((
                    rel_pos(st, &pt, &it)?,
                    qk_pe(st, &qt, &kt, &pet, &it)?,
                    softmax_agg(st, &lt, &vt, &pet, kn)?,
                ))
            })
            .unwrap();
        // One subtraction per element (and (q − k) + pe, no products): bit-exact.
        assert_eq!(
            ctx.download_f32(&r).unwrap(),
            rel_pos_cpu(&pos, &idx, kn),
            "rel_pos n={n}"
        );
        assert_eq!(
            ctx.download_f32(&h).unwrap(),
            qk_pe_cpu(&q, &k, &pe, &idx, kn, d),
            "qk_pe n={n}"
        );
        // Softmax weights from f32 exp (a few ulp) times O(1) values summed over ≤ 16 terms: ≤ 1e-5 abs.
        let e = max_abs(
            &ctx.download_f32(&a).unwrap(),
            &softmax_agg_cpu(&logits, &v, &pe, kn, d),
        );
        eprintln!("softmax_agg n={n} K={kn} d={d}: max abs {e}");
        assert!(e < 1e-5, "softmax_agg n={n}: max abs {e}");
    }
}

#[test]
fn spd_row_kernels_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("spd ops");
    let (n, r, wa, wb, wc) = (53usize, 3usize, 7usize, 5usize, 9usize);
    let a = rng.vec_normal(n * wa, 1.0);
    let g = rng.vec_normal(wb, 1.0);
    let par = rng.vec_normal(n.div_ceil(r) * wc, 1.0);
    let (at, gt, pt) = (
        up(&ctx, &a, &[n, wa]),
        up(&ctx, &g, &[1, wb]),
        up(&ctx, &par, &[n.div_ceil(r), wc]),
    );
    let ld = wa + wb + wc + 4;
    let (y, m) = ctx
        .run("pack", |st| {
            let y = st.alloc_f32(&[n, ld])?;
            pack_into(st, &y, 0, PackSrc::Rows { t: &at, div: 1 })?;
            pack_into(st, &y, wa, PackSrc::Rows { t: &gt, div: n })?;
            pack_into(st, &y, wa + wb, PackSrc::Rows { t: &pt, div: r })?;
            pack_into(st, &y, wa + wb + wc, PackSrc::Zeros(4))?;
            Ok((y, colmax(st, &at)?))
        })
        .unwrap();
    let want = pack_cpu(
        n,
        &[
            (Some(&a), wa, 1),
            (Some(&g), wb, n),
            (Some(&par), wc, r),
            (None, 4, 1),
        ],
    );
    assert_eq!(ctx.download_f32(&y).unwrap(), want, "pack");
    assert_eq!(ctx.download_f32(&m).unwrap(), colmax_cpu(&a, wa), "colmax");
    // A column max over more rows than one workgroup's stride.
    let big = rng.vec_normal(4099 * 3, 1.0);
    let bt = up(&ctx, &big, &[4099, 3]);
    let m = ctx.run("colmax", |st| colmax(st, &bt)).unwrap();
    assert_eq!(
        ctx.download_f32(&m).unwrap(),
        colmax_cpu(&big, 3),
        "colmax 4099 rows"
    );
    // Children: tanh within a few ulp of 1 (WGSL tanh is exp-based), so ≤ 1e-6 abs on O(1) points.
    let parents = rng.vec_normal(29 * 3, 0.3);
    let delta = rng.vec_normal(29 * 4 * 3, 1.0);
    let (p, dt) = (up(&ctx, &parents, &[29, 3]), up(&ctx, &delta, &[29 * 4, 3]));
    let c = ctx
        .run("children", |st| child_points(st, &p, &dt, 4, 2.0))
        .unwrap();
    let e = max_abs(
        &ctx.download_f32(&c).unwrap(),
        &child_points_cpu(&parents, &delta, 4, 2.0),
    );
    eprintln!("child_points: max abs {e}");
    assert!(e < 1e-6, "child_points max abs {e}");
}
