//! `neighbour_points` (a segmented frame's other crops' clouds moved into one crop's network frame) against its
//! CPU reference on fresh random slot layouts: 2–5 crops, odd cloud sizes, clouds and means in one buffer or in
//! two, at random strides and offsets, every crop as `own`. The kernel adds the same f32 difference of means to the
//! same f32 coordinate as the reference, so the bound is exact equality. The output is pooled and poisoned
//! (`test_context`); bad layouts are errors naming the op.

mod common;

use common::{test_context, Rng};
use tg_gpu::ops::neighbour_points::{neighbour_points, neighbour_points_cpu, Slots};

#[test]
fn neighbour_points_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("neighbour_points");
    for (crops, n, shared) in [
        (2usize, 1usize, true),
        (3, 257, false),
        (5, 2048, true),
        (4, 999, false),
    ] {
        // each crop's slot: [padding][cloud n×3][padding][mean 3 + scale]
        let cloud_word = rng.below(40);
        let mean_word = if shared {
            cloud_word + 3 * n + rng.below(9)
        } else {
            rng.below(7)
        };
        let cloud_stride = (mean_word + 4).max(cloud_word + 3 * n) + rng.below(70);
        let mean_stride = if shared {
            cloud_stride
        } else {
            4 + mean_word + rng.below(5)
        };
        let clouds: Vec<Vec<f32>> = (0..crops)
            .map(|_| rng.vec_uniform(3 * n, -0.2, 0.2))
            .collect();
        let means: Vec<[f32; 3]> = (0..crops)
            .map(|_| {
                [
                    rng.range(-0.5, 0.5),
                    rng.range(-0.5, 0.5),
                    rng.range(0.3, 1.2),
                ]
            })
            .collect();
        let mut cbuf = rng.vec_uniform(crops * cloud_stride, -9.0, 9.0);
        let mut mbuf = if shared {
            Vec::new()
        } else {
            rng.vec_uniform(crops * mean_stride, -9.0, 9.0)
        };
        for j in 0..crops {
            cbuf[j * cloud_stride + cloud_word..][..3 * n].copy_from_slice(&clouds[j]);
            let m = if shared { &mut cbuf } else { &mut mbuf };
            m[j * mean_stride + mean_word..][..3].copy_from_slice(&means[j]);
        }
        let c = ctx.upload_f32(&cbuf, &[cbuf.len()]).unwrap();
        let m = if shared {
            c.clone()
        } else {
            ctx.upload_f32(&mbuf, &[mbuf.len()]).unwrap()
        };
        let refs: Vec<&[f32]> = clouds.iter().map(|c| c.as_slice()).collect();
        for own in 0..crops {
            let want = neighbour_points_cpu(&refs, &means, own);
            let out = ctx
                .run("neighbour_points test", |st| {
                    neighbour_points(
                        st,
                        Slots {
                            buf: &c,
                            stride: cloud_stride,
                            word: cloud_word,
                        },
                        Slots {
                            buf: &m,
                            stride: mean_stride,
                            word: mean_word,
                        },
                        n,
                        crops,
                        own,
                    )
                })
                .unwrap();
            assert_eq!(out.shape, [(crops - 1) * n, 3]);
            let got = ctx.download_f32(&out).unwrap();
            assert_eq!(got.len(), want.len());
            let bad = got
                .iter()
                .zip(&want)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(
                bad.is_none(),
                "crops {crops} n {n} own {own}: first mismatch at {bad:?}"
            );
            // and it is the obstacle set the host builds: crop j's points in crop own's frame
            let j = if own == 0 { 1 } else { 0 };
            let slot = if j < own { j } else { j - 1 };
            let d = (0..3)
                .map(|k| (got[3 * slot * n + k] - clouds[j][k]) - (means[j][k] - means[own][k]));
            assert!(d.map(f32::abs).fold(0.0, f32::max) < 1e-6);
        }
    }
}

#[test]
fn neighbour_points_refuses_bad_layouts() {
    let ctx = test_context();
    let b = ctx.upload_f32(&[0.0; 64], &[64]).unwrap();
    let s = |stride, word| Slots {
        buf: &b,
        stride,
        word,
    };
    for (clouds, crops, own) in [(s(32, 0), 1, 0), (s(32, 0), 2, 2), (s(32, 8), 2, 0)] {
        let e = ctx
            .run("neighbour_points bad", |st| {
                neighbour_points(st, clouds, s(32, 0), 9, crops, own)
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("neighbour_points"), "{e}");
    }
}
