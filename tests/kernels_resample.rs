//! Bilinear and bicubic resampling (PyTorch align_corners=False semantics): GPU vs the separable f64 CPU reference,
//! up- and downsampling at sizes that do not divide, both layouts, and the scale-factor mapping of the DINOv2
//! position-embedding interpolation (37×37 → 18×18 with source scale 37/18.1, spec §3.2), poisoned outputs.
//!
//! Tolerance: rel L2 ≤ 1e-5. Each output is ≤ 16 f32 products (a few ε), but the source coordinate is computed in
//! f32 as PyTorch does for float tensors, against f64 in the reference: an error of up to n·ε ≈ 37 · 1.2e-7 ≈ 4e-6
//! pixels, times the local slope of unit-variance random data (≈ 1–2 per pixel).

use tg_gpu::ops::resample::{plan, resample, resample_cpu, Filter, ImageLayout, Size};
use tg_gpu::testutil::{rel_l2, test_context, Rng};

const TOL: f64 = 1e-5;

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
            let y = ctx
                .run("resample", |st| {
                    resample(st, &xt, ImageLayout::Planes, h, w, size, filter)
                })
                .unwrap();
            let (want, ho, wo) = resample_cpu(&x, h, w, size, filter).unwrap();
            assert_eq!(y.shape, vec![planes, ho, wo]);
            let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
            assert!(e < TOL, "{filter:?} {planes}×{h}×{w} {size:?}: rel L2 {e}");
        }
    }
}

#[test]
fn resample_channels_last_matches_planes() {
    // The position-embedding grid is stored [37·37, C] (tokens): resample it in place of a transpose.
    let ctx = test_context();
    let mut rng = Rng::fresh("resample tokens");
    let (h, w, c) = (37, 37, 24);
    let f = 18.1 / 37.0;
    let x = rng.vec_normal(h * w * c, 1.0);
    let xt = ctx.upload_f32(&x, &[1, h, w, c]).unwrap();
    let y = ctx
        .run("resample cl", |st| {
            resample(
                st,
                &xt,
                ImageLayout::ChannelsLast { channels: c },
                h,
                w,
                Size::Factor(f, f),
                Filter::Bicubic,
            )
        })
        .unwrap();
    assert_eq!(y.shape, vec![1, 18, 18, c]);
    let mut planes = vec![0f32; x.len()];
    for p in 0..h * w {
        for ch in 0..c {
            planes[ch * h * w + p] = x[p * c + ch];
        }
    }
    let (wp, ho, wo) = resample_cpu(&planes, h, w, Size::Factor(f, f), Filter::Bicubic).unwrap();
    let mut want = vec![0f32; wp.len()];
    for ch in 0..c {
        for p in 0..ho * wo {
            want[p * c + ch] = wp[ch * ho * wo + p];
        }
    }
    let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
    assert!(e < TOL, "rel L2 {e}");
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
