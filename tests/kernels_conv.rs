//! Convolutions: the 14×14/stride-14 patch embedding (and a padded strided conv) as im2col + matmul, the 1×1 conv,
//! and ConvTranspose2d (k = s = 2 as TGS uses, and general k/s/padding, NCHW and channels-last input): GPU vs the
//! direct-loop CPU references (f64 sums) on fresh random inputs, poisoned outputs, sizes that leave a remainder.
//!
//! Tolerance: rel L2 ≤ 1e-5 — sums of ≤ 3·14·14 = 588 f32 products (f32 accumulation error ≈ √k·ε ≈ 3e-6).

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::ops::conv::{
    conv1x1, conv2d, conv2d_cpu, conv_transpose2d, conv_transpose2d_cpu, conv_transpose2d_with,
    ConvTransposeKernel, Layout,
};
use tg_gpu::ops::matmul::{matmul_cpu, Act};

const TOL: f64 = 1e-5;

#[test]
fn patch_embedding_and_strided_conv_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("conv2d");
    // (B, C, H, W, O, k, stride, pad): the patch embedding on 5×4 patches plus a 3-pixel remainder PyTorch drops,
    // and a padded 3×3 stride-2 conv.
    for &(b, c, h, w, o, k, s, pad) in &[
        (2, 3, 73, 59, 37, 14, 14, 0),
        (1, 5, 11, 9, 6, 3, 2, 1),
        (1, 1, 1, 1, 1, 1, 1, 0),
    ] {
        let x = rng.vec_normal(b * c * h * w, 1.0);
        let wt = rng.vec_normal(o * c * k * k, 0.2);
        let bias = rng.vec_normal(o, 1.0);
        let xt = ctx.upload_f32(&x, &[b, c, h, w]).unwrap();
        let wtt = ctx.upload_f32(&wt, &[o, c, k, k]).unwrap();
        let bt = ctx.upload_f32(&bias, &[o]).unwrap();
        let y = ctx
            .run("conv2d", |st| conv2d(st, &xt, &wtt, Some(&bt), s, pad))
            .unwrap();
        let (ho, wo) = ((h + 2 * pad - k) / s + 1, (w + 2 * pad - k) / s + 1);
        assert_eq!(y.shape, vec![b, ho * wo, o]);
        let want = conv2d_cpu(&x, b, c, h, w, &wt, o, k, k, Some(&bias), s, pad);
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
        assert!(
            e < TOL,
            "conv {b}×{c}×{h}×{w} → {o} k{k} s{s} p{pad}: rel L2 {e}"
        );
    }
}

#[test]
fn conv1x1_is_a_matmul_on_tokens() {
    let ctx = test_context();
    let mut rng = Rng::fresh("conv1x1");
    let (n, c, o) = (97, 35, 19);
    let x = rng.vec_normal(n * c, 1.0);
    let wt = rng.vec_normal(o * c, 0.5);
    let bias = rng.vec_normal(o, 1.0);
    let xt = ctx.upload_f32(&x, &[n, c]).unwrap();
    let wtt = ctx.upload_f32(&wt, &[o, c, 1, 1]).unwrap();
    let bt = ctx.upload_f32(&bias, &[o]).unwrap();
    let y = ctx
        .run("conv1x1", |st| conv1x1(st, &xt, &wtt, Some(&bt)))
        .unwrap();
    // Cross-check with the direct conv reference: tokens are the pixels of an n×1 image in NCHW order.
    let mut nchw = vec![0f32; c * n];
    for t in 0..n {
        for ch in 0..c {
            nchw[ch * n + t] = x[t * c + ch];
        }
    }
    let want = conv2d_cpu(&nchw, 1, c, n, 1, &wt, o, 1, 1, Some(&bias), 1, 0);
    assert!(rel_l2(&want, &matmul_cpu(&x, &wt, Some(&bias), n, o, c, Act::None)) < 1e-6);
    let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
    assert!(e < TOL, "rel L2 {e}");
    let bad = ctx
        .upload_f32(&vec![0.0; o * c * 4], &[o, c, 2, 2])
        .unwrap();
    assert!(ctx.run("bad", |st| conv1x1(st, &xt, &bad, None)).is_err());
}

#[test]
fn conv_transpose2d_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("convT");
    // (B, Cin, H, W, Cout, k, stride, pad). Where kernel = stride and no padding both forms run (the matmul form
    // is what `conv_transpose2d` picks there); the other cases only gather.
    for &(b, cin, h, w, cout, k, s, pad) in &[
        (3, 13, 5, 6, 7, 2, 2, 0),
        (2, 8, 3, 5, 4, 3, 3, 0),
        (1, 4, 7, 3, 5, 3, 2, 1),
        (2, 3, 4, 4, 2, 4, 3, 0),
    ] {
        let x = rng.vec_normal(b * cin * h * w, 1.0);
        let wt = rng.vec_normal(cin * cout * k * k, 0.5);
        let bias = rng.vec_normal(cout, 1.0);
        let xt = ctx.upload_f32(&x, &[b, cin, h, w]).unwrap();
        let wtt = ctx.upload_f32(&wt, &[cin, cout, k, k]).unwrap();
        let bt = ctx.upload_f32(&bias, &[cout]).unwrap();
        // Channels-last copy of the same input.
        let mut tok = vec![0f32; x.len()];
        for bi in 0..b {
            for ci in 0..cin {
                for p in 0..h * w {
                    tok[(bi * h * w + p) * cin + ci] = x[(bi * cin + ci) * h * w + p];
                }
            }
        }
        let tt = ctx.upload_f32(&tok, &[b, h * w, cin]).unwrap();
        let mut kernels = vec![None, Some(ConvTransposeKernel::Gather)];
        if k == s && pad == 0 {
            kernels.push(Some(ConvTransposeKernel::Matmul));
        }
        for kernel in kernels {
            let (y1, y2) = ctx
                .run("convT", |st| {
                    let run = |st: &mut _, x, layout, bias| match kernel {
                        None => conv_transpose2d(st, x, layout, h, w, &wtt, bias, s, pad),
                        Some(kn) => {
                            conv_transpose2d_with(st, x, layout, h, w, &wtt, bias, s, pad, kn)
                        }
                    };
                    Ok((
                        run(st, &xt, Layout::Nchw, Some(&bt))?,
                        run(st, &tt, Layout::Tokens, None)?,
                    ))
                })
                .unwrap();
            let ho = (h - 1) * s + k - 2 * pad;
            let wo = (w - 1) * s + k - 2 * pad;
            assert_eq!(y1.shape, vec![b, cout, ho, wo]);
            let want1 =
                conv_transpose2d_cpu(&x, b, cin, h, w, &wt, cout, k, k, Some(&bias), s, pad);
            let want2 = conv_transpose2d_cpu(&x, b, cin, h, w, &wt, cout, k, k, None, s, pad);
            let e1 = rel_l2(&ctx.download_f32(&y1).unwrap(), &want1);
            let e2 = rel_l2(&ctx.download_f32(&y2).unwrap(), &want2);
            assert!(
                e1 < TOL && e2 < TOL,
                "convT {b}×{cin}×{h}×{w} → {cout} k{k} s{s} p{pad} {kernel:?}: {e1} {e2}"
            );
        }
        if k != s || pad != 0 {
            let e = ctx
                .run("convT matmul", |st| {
                    let kn = ConvTransposeKernel::Matmul;
                    conv_transpose2d_with(st, &xt, Layout::Nchw, h, w, &wtt, None, s, pad, kn)
                })
                .unwrap_err();
            assert!(e.to_string().contains("kernel = stride"), "{e}");
        }
    }
}

#[test]
fn conv_rejects_bad_shapes() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.0; 2 * 5 * 5], &[1, 2, 5, 5]).unwrap();
    let w = ctx
        .upload_f32(&[1.0; 3 * 3 * 6 * 6], &[3, 3, 6, 6])
        .unwrap();
    assert!(ctx.run("bad", |st| conv2d(st, &x, &w, None, 1, 0)).is_err());
    let wt = ctx
        .upload_f32(&[1.0; 3 * 2 * 2 * 2], &[3, 2, 2, 2])
        .unwrap();
    assert!(ctx
        .run("bad", |st| conv_transpose2d(
            st,
            &x,
            Layout::Nchw,
            5,
            5,
            &wt,
            None,
            2,
            0
        ))
        .is_err());
}
