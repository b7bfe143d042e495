//! GPU vs CPU reference for the triplane kernels (`triplane_sample`: grid_sample, tokens ↔ planes) and the fused
//! Gaussian MLP (both kernel forms), on fresh random data with odd sizes, points inside and outside the ±0.6 box,
//! outputs poisoned before the run; plus the lavapipe timing behind `GaussianMlpKernel::auto` (ignored).
//!
//! Tolerances:
//! - grid_sample: 4 products of O(1) values with weights in [0, 1]; GPU and CPU run the same f32 formula, but the
//!   GPU's division may be 2.5 ulp off, which moves a texel coordinate by ~1e-6 texel and the result by about
//!   |gradient|·1e-6 (values O(1), neighbour differences ≤ ~6) → max abs 2e-5;
//! - layout kernels are copies (+ one add, same f32 op) → exact;
//! - MLP: f32 sums of ≤ 60 products per Linear vs f64 on the CPU (√k·ε ≈ 1e-6 relative), chained through 3–4
//!   Linears and exp/sigmoid (1–2 ulp on GPUs) → relative L2 ≤ 2e-5 per attribute; xyz adds an offset ≤ 0.019 to
//!   the point, so its max abs error ≤ 1e-6.

mod common;

use common::{max_abs, rel_l2, test_context, Rng};
use tg_gpu::ops::gaussian_mlp::{GaussianMlpKernel, GaussianMlpWeights, Linear};
use tg_gpu::ops::triplane_sample::{
    planes_to_tokens, planes_to_tokens_cpu, tokens_to_planes, tokens_to_planes_cpu,
    triplane_sample, triplane_sample_cpu,
};

#[test]
fn triplane_sample_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("triplane_sample");
    for &(c, h, w, n) in &[
        (7usize, 9usize, 11usize, 1001usize),
        (80, 16, 16, 333),
        (1, 1, 3, 17),
    ] {
        let planes = rng.vec_normal(3 * c * h * w, 1.0);
        // ±0.9 covers the outside of the ±0.6 box (zero padding and half-outside taps); add exact box corners.
        let mut pts = rng.vec_uniform(3 * n, -0.9, 0.9);
        pts[..6].copy_from_slice(&[0.6, -0.6, 0.0, -0.6, 0.6, 0.6]);
        // And one point past every tap (0.9 = 1.5 box half-widths: both bilinear taps lie outside any plane of ≥ 1
        // texel), so the all-zero path is always exercised, not only when the random points reach it.
        pts[6..9].copy_from_slice(&[0.9, -0.9, 0.9]);
        let want = triplane_sample_cpu(&planes, c, h, w, &pts, 0.6);
        let pt = ctx.upload_f32(&planes, &[3, c, h, w]).unwrap();
        let xt = ctx.upload_f32(&pts, &[n, 3]).unwrap();
        let y = ctx
            .run("triplane_sample", |st| triplane_sample(st, &pt, &xt, 0.6))
            .unwrap();
        assert_eq!(y.shape, vec![n, 3 * c]);
        let got = ctx.download_f32(&y).unwrap();
        let e = max_abs(&got, &want);
        eprintln!("triplane_sample c {c} {h}×{w} n {n}: max abs {e}");
        assert!(e < 2e-5, "max abs {e}");
        // Some samples are exactly zero (fully outside), some are not: the test exercises both paths.
        assert!(want.contains(&0.0) && want.iter().any(|&v| v != 0.0));
    }
}

#[test]
fn tokens_and_planes_layouts_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("triplane layouts");
    let (c, h, w) = (13, 5, 7);
    let planes = rng.vec_normal(3 * c * h * w, 1.0);
    let emb = rng.vec_normal(3 * c * h * w, 1.0);
    let sum: Vec<f32> = planes.iter().zip(&emb).map(|(a, b)| a + b).collect();
    let want_tok = planes_to_tokens_cpu(&sum, c, h, w);
    let pt = ctx.upload_f32(&planes, &[3, c, h, w]).unwrap();
    let et = ctx.upload_f32(&emb, &[3, c, h, w]).unwrap();
    let (tok, back) = ctx
        .run("layouts", |st| {
            let t = planes_to_tokens(st, &pt, &et)?;
            let b = tokens_to_planes(st, &t, h, w)?;
            Ok((t, b))
        })
        .unwrap();
    assert_eq!(tok.shape, vec![3 * h * w, c]);
    assert_eq!(back.shape, vec![3, c, h, w]);
    assert_eq!(ctx.download_f32(&tok).unwrap(), want_tok);
    assert_eq!(
        ctx.download_f32(&back).unwrap(),
        tokens_to_planes_cpu(&want_tok, c, h, w)
    );
    assert_eq!(tokens_to_planes_cpu(&want_tok, c, h, w), sum);
}

/// Random Linear at PyTorch's default scale ×`gain`.
fn lin(rng: &mut Rng, out: usize, inp: usize, gain: f32) -> Linear {
    let s = gain / (inp as f32).sqrt();
    Linear {
        out,
        inp,
        w: rng.vec_uniform(out * inp, -s, s),
        b: rng.vec_uniform(out, -s, s),
    }
}

fn random_mlp(
    rng: &mut Rng,
    t: usize,
    f: usize,
    hidden: &[usize],
    sh: usize,
) -> GaussianMlpWeights {
    let mut layers = Vec::new();
    let mut inp = t + f;
    for &o in hidden {
        layers.push(lin(rng, o, inp, 2.5));
        inp = o;
    }
    GaussianMlpWeights {
        t,
        layers,
        heads: lin(rng, 11 + sh, inp, 3.0),
        sh,
    }
}

#[test]
fn gaussian_mlp_matches_cpu_both_forms() {
    let ctx = test_context();
    let mut rng = Rng::fresh("gaussian_mlp");
    // Odd widths (padding to vec4), a partial last workgroup, 1 to 3 Linears, the tiny TGS shape.
    let cases: &[(usize, usize, &[usize], usize, usize)] = &[
        (15, 13, &[37, 29, 33], 12, 203),
        (240, 133, &[128, 128, 128], 48, 77),
        (6, 0, &[9], 3, 5),
        (9, 5, &[11, 7], 48, 1),
        // Wider than 4·WG = 128: the unstaged first layer and several output vec4s per lane (17 KB of
        // workgroup memory, within lavapipe's limit).
        (7, 3, &[133, 131], 6, 37),
    ];
    for &(t, f, hidden, sh, n) in cases {
        let w = random_mlp(&mut rng, t, f, hidden, sh);
        let tri = rng.vec_normal(n * t, 1.0);
        let feat = rng.vec_normal(n * f, 1.0);
        let pts = rng.vec_uniform(n * 3, -0.7, 0.7);
        let want = w.forward_cpu(&tri, &feat, &pts);
        let m = w.upload(&ctx).unwrap();
        let tt = ctx.upload_f32(&tri, &[n, t]).unwrap();
        let ft = ctx.upload_f32(&feat, &[n, f]).unwrap();
        let xt = ctx.upload_f32(&pts, &[n, 3]).unwrap();
        for kernel in [GaussianMlpKernel::Fused, GaussianMlpKernel::FirstMatmul] {
            let g = ctx
                .run("gaussian_mlp", |st| {
                    m.forward_with(st, &tt, &ft, &xt, kernel)
                })
                .unwrap();
            assert_eq!(g.shs.shape, vec![n, sh / 3, 3]);
            assert_eq!(g.opacity.shape, vec![n, 1]);
            let d = |t: &tg_gpu::gpu::Tensor| ctx.download_f32(t).unwrap();
            let (gx, go, gs, gr, gh) = (
                d(&g.xyz),
                d(&g.opacity),
                d(&g.scaling),
                d(&g.rotation),
                d(&g.shs),
            );
            let ex = max_abs(&gx, &want.xyz);
            let errs = [
                rel_l2(&go, &want.opacity),
                rel_l2(&gs, &want.scaling),
                rel_l2(&gr, &want.rotation),
                rel_l2(&gh, &want.shs),
            ];
            eprintln!(
                "gaussian_mlp {t}+{f} {hidden:?} sh {sh} n {n} {kernel:?}: xyz max abs {ex:.2e}, rel L2 opacity/scaling/rotation/shs {errs:?}"
            );
            assert!(ex < 1e-6, "xyz {ex}");
            assert!(errs.iter().all(|&e| e < 2e-5), "{errs:?}");
        }
    }
}

/// Timing of both forms at the tiny TGS shape on the default adapter (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn gaussian_mlp_forms_timing() {
    let ctx = test_context();
    ctx.set_poison(false);
    let mut rng = Rng::new(7);
    let (t, f, n) = (240, 133, 16384);
    let w = random_mlp(&mut rng, t, f, &[128, 128, 128], 48);
    let m = w.upload(&ctx).unwrap();
    let tt = ctx
        .upload_f32(&rng.vec_normal(n * t, 1.0), &[n, t])
        .unwrap();
    let ft = ctx
        .upload_f32(&rng.vec_normal(n * f, 1.0), &[n, f])
        .unwrap();
    let xt = ctx
        .upload_f32(&rng.vec_uniform(n * 3, -0.6, 0.6), &[n, 3])
        .unwrap();
    eprintln!("{}", ctx.describe());
    // Alternate the forms so a shared machine's load hits both alike; keep the best of 5 each.
    let forms = [GaussianMlpKernel::Fused, GaussianMlpKernel::FirstMatmul];
    let mut best = [f64::INFINITY; 2];
    for _ in 0..5 {
        for (i, &kernel) in forms.iter().enumerate() {
            let t0 = std::time::Instant::now();
            let g = ctx
                .run("gaussian_mlp", |st| {
                    m.forward_with(st, &tt, &ft, &xt, kernel)
                })
                .unwrap();
            ctx.download_f32(&g.opacity).unwrap();
            best[i] = best[i].min(t0.elapsed().as_secs_f64());
        }
    }
    for (kernel, b) in forms.iter().zip(best) {
        eprintln!("{kernel:?}: {:.1} ms", b * 1e3);
    }
}
