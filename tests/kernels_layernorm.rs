//! LayerNorm (plain, affine, adaptive modulation) and GroupNorm: GPU vs the f64 CPU reference on fresh random
//! inputs, poisoned outputs, odd widths around the workgroup size, and one row count that needs a 2-D dispatch.
//! Every case runs the adapter's pick and each kernel that can run it explicitly (`kernels`), so on lavapipe both
//! the subgroup vec4 path and the tree fallback are exercised; widths that are not whole vec4 must be refused by
//! the subgroup kernel.
//!
//! Tolerance: rel L2 ≤ 1e-5. Each output is (x − mean)·rstd·w + b with mean and variance summed in f32 over ≤ 1000
//! values by a tree reduction (error ~ log2(n)·ε ≈ 1e-6 relative); the inputs carry a mean offset of up to 10 so a
//! one-pass E[x²] − E[x]² variance (error ~ offset²/var · ε ≈ 1e-5) would sit at the bound. The subgroup kernel's
//! one pass is shifted by the row's first value (error ~ (mean − x₀)²/var · ε, a few ε), so it stays well inside.

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::gpu::Context;
use tg_gpu::ops::layernorm::{
    groupnorm, groupnorm_cpu, groupnorm_with, layernorm, layernorm_cpu, layernorm_into_wg,
    layernorm_into_with, row_workgroup, Affine, RowKernel,
};

const TOL: f64 = 1e-5;

/// The kernels to run where the width is whole vec4 (`fits`): the adapter's pick, the tree, and the subgroup
/// kernel where the adapter has fixed-width subgroups.
fn kernels(ctx: &Context, fits: bool, tree_wg: u32) -> Vec<RowKernel> {
    let mut k = vec![
        RowKernel::auto(ctx, fits, tree_wg),
        RowKernel::Tree { wg: tree_wg },
    ];
    if let (true, Some(wg)) = (fits, RowKernel::subgroup_width(ctx)) {
        k.push(RowKernel::Subgroup { wg });
    }
    k
}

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
        let wants = [
            (None, None, layernorm_cpu(&x, dim, eps, None, None), "plain"),
            (
                Some(aff),
                None,
                layernorm_cpu(&x, dim, eps, Some((&w, &b)), None),
                "affine",
            ),
            (
                Some(aff),
                Some(&mt),
                layernorm_cpu(&x, dim, eps, Some((&w, &b)), Some(&m)),
                "affine+mod",
            ),
            (
                None,
                Some(&mt),
                layernorm_cpu(&x, dim, eps, None, Some(&m)),
                "mod",
            ),
        ];
        let fits = dim % 4 == 0;
        for kern in kernels(&ctx, fits, row_workgroup(&ctx)) {
            for (a, md, want, what) in &wants {
                let y = ctx
                    .run("ln", |st| {
                        let y = st.alloc_f32(&[rows, dim])?;
                        layernorm_into_with(st, &xt, eps, *a, *md, &y, kern)?;
                        Ok(y)
                    })
                    .unwrap();
                let e = rel_l2(&ctx.download_f32(&y).unwrap(), want);
                assert!(e < TOL, "{samples}×{rps}×{dim} {kern:?} {what}: rel L2 {e}");
            }
        }
        // The public entry point (the adapter's pick) too.
        let y = ctx
            .run("ln", |st| layernorm(st, &xt, eps, Some(aff), Some(&mt)))
            .unwrap();
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &wants[2].2);
        assert!(e < TOL, "{samples}×{rps}×{dim} layernorm(): rel L2 {e}");
        if let (false, Some(wg)) = (fits, RowKernel::subgroup_width(&ctx)) {
            let r = ctx.run("ln refuse", |st| {
                let y = st.alloc_f32(&[rows, dim])?;
                layernorm_into_with(st, &xt, eps, None, None, &y, RowKernel::Subgroup { wg })
            });
            assert!(r.is_err(), "subgroup kernel accepted width {dim}");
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
    // Width 3: tree only; width 4: also the subgroup kernel (one vec4 per row, most lanes idle).
    for dim in [3, 4] {
        let rows = 70_001;
        let x = rng.vec_normal(rows * dim, 1.0);
        let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
        let want = layernorm_cpu(&x, dim, 1e-5, None, None);
        for kern in kernels(&ctx, dim % 4 == 0, row_workgroup(&ctx)) {
            let y = ctx
                .run("ln 2d", |st| {
                    let y = st.alloc_f32(&[rows, dim])?;
                    layernorm_into_with(st, &xt, 1e-5, None, None, &y, kern)?;
                    Ok(y)
                })
                .unwrap();
            let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
            assert!(e < TOL, "width {dim} {kern:?}: rel L2 {e}");
        }
    }
}

#[test]
fn groupnorm_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("groupnorm");
    // (batch, tokens, channels, groups): TGS's 32 groups of 16, and an odd token count. Every group holds ≥ 16
    // values: with only 2 (e.g. 1 token, 2 channels per group) the pair is often nearly equal, and the f32 mean's
    // rounding (ε·|offset| ≈ 4e-7) divided by their tiny spread exceeds the bound — cancellation, not a bug.
    // Groups of 16, 4 and 8 channels fit the subgroup kernel's vec4; groups of 6 do not (tree only).
    for &(bsz, n, c, g) in &[
        (1, 37, 512, 32),
        (2, 5, 12, 3),
        (1, 2, 64, 8),
        (1, 9, 30, 5),
    ] {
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
        let aff = Affine {
            weight: &wt,
            bias: &bt,
        };
        let want0 = groupnorm_cpu(&x, n, c, g, eps, None);
        let want1 = groupnorm_cpu(&x, n, c, g, eps, Some((&w, &b)));
        let fits = (c / g) % 4 == 0;
        for kern in kernels(&ctx, fits, 256) {
            let (y0, y1) = ctx
                .run("gn", |st| {
                    Ok((
                        groupnorm_with(st, &xt, g, eps, None, kern)?,
                        groupnorm_with(st, &xt, g, eps, Some(aff), kern)?,
                    ))
                })
                .unwrap();
            let e0 = rel_l2(&ctx.download_f32(&y0).unwrap(), &want0);
            let e1 = rel_l2(&ctx.download_f32(&y1).unwrap(), &want1);
            assert!(
                e0 < TOL && e1 < TOL,
                "{bsz}×{n}×{c}/{g} {kern:?}: {e0} {e1}"
            );
        }
        let y = ctx
            .run("gn", |st| groupnorm(st, &xt, g, eps, Some(aff)))
            .unwrap();
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want1);
        assert!(e < TOL, "{bsz}×{n}×{c}/{g} groupnorm(): {e}");
        if let (false, Some(wg)) = (fits, RowKernel::subgroup_width(&ctx)) {
            let r = ctx.run("gn refuse", |st| {
                groupnorm_with(st, &xt, g, eps, None, RowKernel::Subgroup { wg })
            });
            assert!(r.is_err(), "subgroup kernel accepted groups of {}", c / g);
        }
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
