//! LayerNorm (plain, affine, adaptive modulation) and GroupNorm: GPU vs the f64 CPU reference on fresh random
//! inputs, poisoned outputs, odd widths around the workgroup size, and one row count that needs a 2-D dispatch.
//!
//! Tolerance: rel L2 ≤ 1e-5. Each output is (x − mean)·rstd·w + b with mean and variance summed in f32 over ≤ 1000
//! values by a tree reduction (error ~ log2(n)·ε ≈ 1e-6 relative); the inputs carry a mean offset of up to 10 so a
//! one-pass E[x²] − E[x]² variance (error ~ offset²/var · ε ≈ 1e-5) would sit at the bound.

use tg_gpu::ops::layernorm::{
    groupnorm, groupnorm_cpu, layernorm, layernorm_cpu, layernorm_into_wg, Affine,
};
use tg_gpu::testutil::{rel_l2, test_context, Rng};

const TOL: f64 = 1e-5;

#[test]
fn layernorm_plain_affine_and_modulated_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("layernorm");
    // (samples, rows per sample, dim): dims below, at and above the 256-wide workgroup, none dividing it.
    for &(samples, rps, dim) in &[
        (1, 1, 1),
        (1, 5, 7),
        (3, 11, 333),
        (2, 13, 768),
        (1, 3, 1000),
    ] {
        let rows = samples * rps;
        let offset = rng.range(-10.0, 10.0);
        let x: Vec<f32> = rng
            .vec_normal(rows * dim, 2.0)
            .iter()
            .map(|v| v + offset)
            .collect();
        let w = rng.vec_normal(dim, 1.0);
        let b = rng.vec_normal(dim, 1.0);
        let m = rng.vec_normal(samples * 2 * dim, 0.5);
        let eps = if dim == 1 { 1e-2 } else { 1e-6 };
        let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
        let wt = ctx.upload_f32(&w, &[dim]).unwrap();
        let bt = ctx.upload_f32(&b, &[dim]).unwrap();
        let mt = ctx.upload_f32(&m, &[samples, 2 * dim]).unwrap();
        let aff = Affine {
            weight: &wt,
            bias: &bt,
        };
        let (y0, y1, y2, y3) = ctx
            .run("ln", |st| {
                Ok((
                    layernorm(st, &xt, eps, None, None)?,
                    layernorm(st, &xt, eps, Some(aff), None)?,
                    layernorm(st, &xt, eps, Some(aff), Some(&mt))?,
                    layernorm(st, &xt, eps, None, Some(&mt))?,
                ))
            })
            .unwrap();
        let cases = [
            (y0, layernorm_cpu(&x, dim, eps, None, None), "plain"),
            (
                y1,
                layernorm_cpu(&x, dim, eps, Some((&w, &b)), None),
                "affine",
            ),
            (
                y2,
                layernorm_cpu(&x, dim, eps, Some((&w, &b)), Some(&m)),
                "affine+mod",
            ),
            (y3, layernorm_cpu(&x, dim, eps, None, Some(&m)), "mod"),
        ];
        for (got, want, what) in cases {
            let e = rel_l2(&ctx.download_f32(&got).unwrap(), &want);
            assert!(e < TOL, "{samples}×{rps}×{dim} {what}: rel L2 {e}");
        }
    }
}

#[test]
fn layernorm_modulation_follows_tgs_formula() {
    // Spec §3.3: y = LN(x)·(1 + scale) + shift after the affine, scale = m[..dim], shift = m[dim..], per sample.
    // Checked here on the CPU reference by hand for one element so the reference itself is pinned.
    let x = [1.0f32, 2.0, 3.0, 4.0];
    let m = [0.5f32, 0.5, -1.0, 2.0, 0.0, 0.0, 10.0, 10.0];
    let y = layernorm_cpu(&x, 4, 0.0, Some((&[2.0; 4], &[1.0; 4])), Some(&m));
    let ln0 = (1.0 - 2.5) / 1.25f64.sqrt();
    let want0 = (2.0 * ln0 + 1.0) * 1.5;
    assert!((y[0] as f64 - want0).abs() < 1e-6, "{} vs {want0}", y[0]);
    let ln2 = (3.0 - 2.5) / 1.25f64.sqrt();
    assert!((y[2] as f64 - ((2.0 * ln2 + 1.0) * 0.0 + 10.0)).abs() < 1e-6);
}

#[test]
fn layernorm_workgroup_sizes_agree() {
    // The adapter picks 64 (software) or 256 (GPU) invocations per row; every power of two must give the same rows.
    let ctx = test_context();
    let mut rng = Rng::fresh("layernorm wg");
    let (rows, dim) = (9, 777);
    let x = rng.vec_normal(rows * dim, 1.0);
    let m = rng.vec_normal(3 * 2 * dim, 0.5);
    let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
    let mt = ctx.upload_f32(&m, &[3, 2 * dim]).unwrap();
    let want = layernorm_cpu(&x, dim, 1e-5, None, Some(&m));
    for wg in [1, 32, 64, 256] {
        let y = ctx
            .run("ln wg", |st| {
                let y = st.alloc_f32(&[rows, dim])?;
                layernorm_into_wg(st, &xt, 1e-5, None, Some(&mt), &y, wg)?;
                Ok(y)
            })
            .unwrap();
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
        assert!(e < TOL, "wg {wg}: rel L2 {e}");
    }
    let e = ctx.run("ln bad wg", |st| {
        layernorm_into_wg(st, &xt, 1e-5, None, None, &xt, 48)
    });
    assert!(e.is_err());
}

#[test]
fn layernorm_past_65535_rows_uses_2d_dispatch() {
    let ctx = test_context();
    let mut rng = Rng::fresh("layernorm 2d");
    let (rows, dim) = (70_001, 3);
    let x = rng.vec_normal(rows * dim, 1.0);
    let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
    let y = ctx
        .run("ln 2d", |st| layernorm(st, &xt, 1e-5, None, None))
        .unwrap();
    let e = rel_l2(
        &ctx.download_f32(&y).unwrap(),
        &layernorm_cpu(&x, dim, 1e-5, None, None),
    );
    assert!(e < TOL, "rel L2 {e}");
}

#[test]
fn groupnorm_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("groupnorm");
    // (batch, tokens, channels, groups): TGS's 32 groups of 16, and an odd token count. Every group holds ≥ 16
    // values: with only 2 (e.g. 1 token, 2 channels per group) the pair is often nearly equal, and the f32 mean's
    // rounding (ε·|offset| ≈ 4e-7) divided by their tiny spread exceeds the bound — cancellation, not a bug.
    for &(bsz, n, c, g) in &[(1, 37, 512, 32), (2, 5, 12, 3), (1, 2, 64, 8)] {
        let x: Vec<f32> = rng
            .vec_normal(bsz * n * c, 1.5)
            .iter()
            .map(|v| v + 3.0)
            .collect();
        let w = rng.vec_normal(c, 1.0);
        let b = rng.vec_normal(c, 1.0);
        let xt = ctx.upload_f32(&x, &[bsz, n, c]).unwrap();
        let wt = ctx.upload_f32(&w, &[c]).unwrap();
        let bt = ctx.upload_f32(&b, &[c]).unwrap();
        let eps = 1e-6;
        let (y0, y1) = ctx
            .run("gn", |st| {
                Ok((
                    groupnorm(st, &xt, g, eps, None)?,
                    groupnorm(
                        st,
                        &xt,
                        g,
                        eps,
                        Some(Affine {
                            weight: &wt,
                            bias: &bt,
                        }),
                    )?,
                ))
            })
            .unwrap();
        let e0 = rel_l2(
            &ctx.download_f32(&y0).unwrap(),
            &groupnorm_cpu(&x, n, c, g, eps, None),
        );
        let e1 = rel_l2(
            &ctx.download_f32(&y1).unwrap(),
            &groupnorm_cpu(&x, n, c, g, eps, Some((&w, &b))),
        );
        assert!(e0 < TOL && e1 < TOL, "{bsz}×{n}×{c}/{g}: {e0} {e1}");
    }
}

#[test]
fn layernorm_rejects_bad_shapes() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.0; 12], &[3, 4]).unwrap();
    let w = ctx.upload_f32(&[1.0; 3], &[3]).unwrap();
    let m = ctx.upload_f32(&[1.0; 16], &[2, 8]).unwrap();
    assert!(ctx
        .run("bad", |st| layernorm(
            st,
            &x,
            1e-5,
            Some(Affine {
                weight: &w,
                bias: &w
            }),
            None
        ))
        .is_err());
    // 2 samples do not divide 3 rows.
    let e = ctx
        .run("bad", |st| layernorm(st, &x, 1e-5, None, Some(&m)))
        .unwrap_err();
    assert!(e.to_string().contains("modulation"), "{e}");
    assert!(ctx
        .run("bad", |st| groupnorm(st, &x, 3, 1e-5, None))
        .is_err());
}
