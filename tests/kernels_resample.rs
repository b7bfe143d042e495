//! Bilinear and bicubic resampling (PyTorch align_corners=False semantics): GPU vs the separable f64 CPU reference,
//! up- and downsampling at sizes that do not divide, both layouts, and the scale-factor mapping of the DINOv2
//! position-embedding interpolation (37×37 → 18×18 with source scale 37/18.1, spec §3.2), poisoned outputs.
//! Every case runs both kernels (per element; row form with 16 rows per lane, and 3 so row blocks end mid-image
//! and restart the sliding row window) on every adapter, plus the adapter's pick.
//!
//! Tolerance: rel L2 ≤ 1e-5. Each output is ≤ 16 f32 products (a few ε), but the source coordinate is computed in
//! f32 as PyTorch does for float tensors, against f64 in the reference: an error of up to n·ε ≈ 37 · 1.2e-7 ≈ 4e-6
//! pixels, times the local slope of unit-variance random data (≈ 1–2 per pixel).

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::ops::resample::{
    plan, resample, resample_cpu, resample_with, Filter, ImageLayout, ResampleKernel, Size,
};

const TOL: f64 = 1e-5;

const KERNELS: [Option<ResampleKernel>; 4] = [
    None,
    Some(ResampleKernel::PerElement),
    Some(ResampleKernel::Rows { rows: 16 }),
    Some(ResampleKernel::Rows { rows: 3 }),
];

#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &tg_gpu::gpu::Context,
    xt: &tg_gpu::gpu::Tensor,
    layout: ImageLayout,
    h: usize,
    w: usize,
    size: Size,
    filter: Filter,
    kern: Option<ResampleKernel>,
) -> tg_gpu::gpu::Tensor {
    ctx.run("resample", |st| match kern {
        None => resample(st, xt, layout, h, w, size, filter),
        Some(k) => resample_with(st, xt, layout, h, w, size, filter, k),
    })
    .unwrap()
}

#[test]
fn resample_planes_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("resample");
    for filter in [Filter::Bilinear, Filter::Bicubic] {
        for &(planes, h, w, size) in &[
            (3, 7, 5, Size::To(19, 11)),
            (2, 37, 29, Size::To(18, 13)),
            (1, 1, 1, Size::To(3, 2)),
            (4, 16, 16, Size::Factor(2.5, 0.75)),
            (5, 37, 37, Size::Factor(18.1 / 37.0, 18.1 / 37.0)),
        ] {
            let x = rng.vec_normal(planes * h * w, 1.0);
            let xt = ctx.upload_f32(&x, &[planes, h, w]).unwrap();
            let (want, ho, wo) = resample_cpu(&x, h, w, size, filter).unwrap();
            for kern in KERNELS {
                let y = run(&ctx, &xt, ImageLayout::Planes, h, w, size, filter, kern);
                assert_eq!(y.shape, vec![planes, ho, wo]);
                let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
                assert!(
                    e < TOL,
                    "{filter:?} {planes}×{h}×{w} {size:?} {kern:?}: rel L2 {e}"
                );
            }
        }
    }
}

#[test]
fn resample_channels_last_matches_planes() {
    // The position-embedding grid is stored [37·37, C] (tokens): resample it in place of a transpose.
    let ctx = test_context();
    let mut rng = Rng::fresh("resample tokens");
    let f = 18.1 / 37.0;
    // The DINOv2 case (bicubic by factor), and a bilinear upsampling of 2 images with 3 channels.
    for (bsz, h, w, c, size, filter) in [
        (1, 37, 37, 24, Size::Factor(f, f), Filter::Bicubic),
        (2, 9, 7, 3, Size::To(40, 31), Filter::Bilinear),
    ] {
        let x = rng.vec_normal(bsz * h * w * c, 1.0);
        let xt = ctx.upload_f32(&x, &[bsz, h, w, c]).unwrap();
        let mut planes = vec![0f32; x.len()];
        for b in 0..bsz {
            for p in 0..h * w {
                for ch in 0..c {
                    planes[(b * c + ch) * h * w + p] = x[(b * h * w + p) * c + ch];
                }
            }
        }
        let (wp, ho, wo) = resample_cpu(&planes, h, w, size, filter).unwrap();
        let mut want = vec![0f32; wp.len()];
        for b in 0..bsz {
            for ch in 0..c {
                for p in 0..ho * wo {
                    want[(b * ho * wo + p) * c + ch] = wp[(b * c + ch) * ho * wo + p];
                }
            }
        }
        for kern in KERNELS {
            let layout = ImageLayout::ChannelsLast { channels: c };
            let y = run(&ctx, &xt, layout, h, w, size, filter, kern);
            assert_eq!(y.shape, vec![bsz, ho, wo, c]);
            let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
            assert!(e < TOL, "{filter:?} {bsz}×{h}×{w}×{c} {kern:?}: rel L2 {e}");
        }
    }
}

#[test]
fn scale_factor_mapping_is_pytorchs() {
    // Spec §3.2: factor (18 + 0.1)/37 gives 18 outputs and source scale 37/18.1 = 2.044199 (not 37/18).
    let f = 18.1 / 37.0;
    let (ho, wo, sy, _) = plan(37, 37, Size::Factor(f, f)).unwrap();
    assert_eq!((ho, wo), (18, 18));
    assert!((sy - 2.044199).abs() < 1e-6, "{sy}");
    // Keys weights with A = −0.75 at t = 0.5 are (−0.09375, 0.59375, 0.59375, −0.09375): 4 → 2 samples
    // sources 0.5 (taps −1, 0, 1, 2 clamped to 0, 0, 1, 2) and 2.5 (taps 1, 2, 3, 4 → 3).
    let (y, _, _) =
        resample_cpu(&[1.0, 2.0, 4.0, 8.0], 1, 4, Size::To(1, 2), Filter::Bicubic).unwrap();
    assert!(
        (y[0] - 1.3125).abs() < 1e-6 && (y[1] - 6.1875).abs() < 1e-6,
        "{y:?}"
    );
    // Weights sum to 1: a constant image stays constant under the factor mapping.
    let (y, _, _) = resample_cpu(
        &vec![2.5; 37 * 37],
        37,
        37,
        Size::Factor(f, f),
        Filter::Bicubic,
    )
    .unwrap();
    assert!(y.iter().all(|&v| (v - 2.5).abs() < 1e-6));
    // Bilinear at 2× upsampling: PyTorch's first output samples source 0 (clamped from −0.25), the second 0.25.
    let (y, _, _) = resample_cpu(&[0.0, 4.0], 1, 2, Size::To(1, 4), Filter::Bilinear).unwrap();
    assert_eq!(y, vec![0.0, 1.0, 3.0, 4.0]);
}
