//! `depth_fit` (the depth image's scale and offset on the GPU) against its f64 CPU reference `depth_fit_cpu`, on
//! fresh random scenes: a random ellipsoid cloud under a random rotation and camera, its depth rendered at a random
//! true scale and offset with sensor noise, outlier and invalid pixels; a flat target (no relief: the offset is
//! not fitted); and a mask that misses the cloud (too few observations). The kernel's scratch and outcome are
//! poisoned before the run (`test_context`).
//!
//! Tolerance. The estimator is a chain of discrete choices (the pixel a point lands on, the z-buffer's test, each
//! inlier threshold, the order statistic a median picks, the grid candidate a round keeps), and the kernel makes
//! them on f32 values that differ from the reference's f64 ones by ~1e-7 relative. Most runs make every choice
//! alike (σ agrees to ~1e-7). But the LMedS cost is flat along the scale–offset ridge (a few cm of relief at
//! ~0.4 m separate them weakly), so two candidates of a round can cost the same to f32 rounding and the two
//! implementations keep different ones: measured, σ then differs by up to ~1.5e-3 and δ by ~1 mm. Two such fits
//! are equally consistent with the depth: each lands the median point within the other's residual, so the bound
//! is on where they put the cloud: every point within the final inlier threshold τ (3·1.4826·MAD, about 4.4 noise
//! standard deviations) of the other fit's, σ within 1 %, the visible count to 1 % (+2); and where the two kept
//! the same offset, σ to 1e-4 and the observed and inlier counts to 1 % (+2).
//!

mod common;

use common::{random_rotation, test_context, Rng};
use tg_gpu::ops::depth_fit::{
    depth_fit, depth_fit_cpu, depth_fit_with_scratch, encode_depth, sample_depth, DepthFitGeometry,
    DepthFitOut, STATUS_OK, STATUS_TOO_FEW, WORK_CAM, WORK_E_FINAL,
};

/// A random camera looking at the origin of the cloud from `dist` (scale 1) along a ray near the optical axis.
fn geometry(rng: &mut Rng, w: usize, h: usize, dist: f64) -> DepthFitGeometry {
    let a = [
        rng.range(-0.15, 0.15) as f64,
        rng.range(-0.15, 0.15) as f64,
        1.0,
    ];
    let n = (a[0] * a[0] + a[1] * a[1] + 1.0f64).sqrt();
    let axis = a.map(|v| v / n);
    let f = w as f64 * rng.range(0.9, 1.3) as f64;
    DepthFitGeometry {
        r: random_rotation(rng),
        t1: axis.map(|v| v * dist),
        axis,
        k: [
            f,
            f * rng.range(0.95, 1.05) as f64,
            w as f64 * rng.range(0.45, 0.55) as f64,
            h as f64 * rng.range(0.45, 0.55) as f64,
        ],
        width: w,
        height: h,
    }
}

/// Points on an ellipsoid of semi-axes `ax` (a flat one when an axis is 0: a filled disc).
fn ellipsoid(rng: &mut Rng, n: usize, ax: [f64; 3]) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let d: Vec<f64> = (0..3).map(|_| rng.normal() as f64).collect();
            let l = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            let s = if ax.contains(&0.0) {
                (rng.uniform() as f64).sqrt()
            } else {
                1.0
            };
            [0, 1, 2].map(|k| ax[k] * d[k] / l * s)
        })
        .collect()
}

/// The depth the true scale σ and offset δ give: `dense` (TGS frame) splatted into a z-buffer (its nearest pixel),
/// masked where hit, with Gaussian noise, 5 % outlier depths and 2 % invalid pixels under the mask.
fn render(
    rng: &mut Rng,
    g: &DepthFitGeometry,
    dense: &[[f64; 3]],
    sigma: f64,
    delta: f64,
    noise: f64,
) -> (Vec<f32>, Vec<bool>) {
    let (w, h) = (g.width, g.height);
    let mut z = vec![f64::INFINITY; w * h];
    for p in dense {
        let v = [0, 1, 2].map(|i| {
            sigma * (g.r[i][0] * p[0] + g.r[i][1] * p[1] + g.r[i][2] * p[2] + g.t1[i])
                + delta * g.axis[i]
        });
        let (u, y) = (g.k[0] * v[0] / v[2] + g.k[2], g.k[1] * v[1] / v[2] + g.k[3]);
        let (c, r) = (u.round() as i64, y.round() as i64);
        if r >= 0 && c >= 0 && (r as usize) < h && (c as usize) < w {
            let i = r as usize * w + c as usize;
            z[i] = z[i].min(v[2]);
        }
    }
    let mask: Vec<bool> = z.iter().map(|v| v.is_finite()).collect();
    let metres = z
        .iter()
        .map(|&v| {
            if !v.is_finite() {
                return 0.0;
            }
            match rng.below(100) {
                0..=4 => rng.range(0.05, 3.0),
                5 | 6 => f32::NAN,
                _ => (v + noise * rng.normal() as f64) as f32,
            }
        })
        .collect();
    (metres, mask)
}

fn run_gpu(
    ctx: &tg_gpu::gpu::Context,
    cloud: &[f32],
    enc: &[f32],
    area: usize,
    g: &DepthFitGeometry,
) -> DepthFitOut {
    let c = ctx.upload_f32(cloud, &[cloud.len() / 3, 3]).unwrap();
    let d = ctx.upload_f32(enc, &[g.height, g.width]).unwrap();
    let out = ctx
        .run("depth_fit test", |st| depth_fit(st, &c, &d, area, g))
        .unwrap();
    DepthFitOut::from_words(&ctx.download_f32(&out).unwrap()).unwrap()
}

fn close_count(a: usize, b: usize, n: usize) -> bool {
    a.abs_diff(b) <= n / 100 + 2
}

#[test]
fn depth_fit_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("depth_fit");
    for (case, (n, w, h, flat)) in [
        (2048 + 37, 160usize, 120usize, false),
        (5003, 200, 150, false),
        (3001, 160, 120, true),
    ]
    .into_iter()
    .enumerate()
    {
        let ax = if flat {
            [0.0, rng.range(0.2, 0.4) as f64, rng.range(0.2, 0.4) as f64]
        } else {
            [0, 1, 2].map(|_| rng.range(0.15, 0.4) as f64)
        };
        let dist = rng.range(1.6, 2.2) as f64;
        let mut g = geometry(&mut rng, w, h, dist);
        if flat {
            // the disc faces the camera: its normal (TGS x) along the optical axis
            g.r = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
        }
        let pts = ellipsoid(&mut rng, n, ax);
        let dense = ellipsoid(&mut rng, 40 * n, ax);
        let sigma = rng.range(0.2, 0.6) as f64;
        let delta = if flat {
            0.0
        } else {
            rng.range(-0.05, 0.05) as f64
        };
        let (metres, mask) = render(&mut rng, &g, &dense, sigma, delta, 3e-4);
        let (enc, area) = encode_depth(&metres, &mask);
        let cloud: Vec<f32> = pts.iter().flat_map(|p| p.map(|v| v as f32)).collect();
        let want = depth_fit_cpu(&cloud, &enc, area, &g).unwrap();
        let got = run_gpu(&ctx, &cloud, &enc, area, &g);
        eprintln!("case {case}: truth σ {sigma:.6} δ {delta:+.6}\n  cpu {want:?}\n  gpu {got:?}");
        assert_eq!(got.status, STATUS_OK, "{got:?}");
        assert_eq!(want.status, STATUS_OK, "{want:?}");
        assert_eq!(got.offset_fitted, !flat);
        assert_eq!(want.offset_fitted, !flat);
        assert_eq!(got.evaluations, want.evaluations);
        let land = |s: f64, d: f64, p: &[f64; 3]| {
            [0, 1, 2].map(|i| {
                s * (g.r[i][0] * p[0] + g.r[i][1] * p[1] + g.r[i][2] * p[2] + g.t1[i])
                    + d * g.axis[i]
            })
        };
        let apart = |a: (f64, f64), b: (f64, f64)| {
            pts.iter()
                .map(|p| {
                    let (x, y) = (land(a.0, a.1, p), land(b.0, b.1, p));
                    (0..3).map(|i| (x[i] - y[i]).powi(2)).sum::<f64>().sqrt()
                })
                .fold(0.0, f64::max)
        };
        let ds = (got.sigma - want.sigma).abs() / want.sigma;
        let dl = apart((got.sigma, got.delta), (want.sigma, want.delta));
        eprintln!(
            "  σ rel diff {ds:.2e}, δ diff {:.2e} m, cloud lands {:.3} mm apart (threshold {:.3} mm)",
            (got.delta - want.delta).abs(),
            dl * 1e3,
            want.threshold_m * 1e3
        );
        assert!(
            dl <= want.threshold_m,
            "GPU and CPU fits land the cloud {dl} m apart"
        );
        assert!(ds < 0.01, "σ {} against {}", got.sigma, want.sigma);
        // the visibility does not depend on the offset search: always alike
        assert!(close_count(got.visible, want.visible, n), "visible");
        // the same candidates kept (offsets alike to far below a final-round step, span/K³ ≈ 3e-5·span): the
        // same observations and inliers, to the few boundary flips, and σ to the inliers' average of them
        let span = ax.iter().fold(0.0f64, |a, &b| a.max(2.0 * b));
        if (got.e - want.e).abs() <= 1e-6 * span {
            assert!(
                ds < 1e-4,
                "σ {} against {} at the same offset",
                got.sigma,
                want.sigma
            );
            assert!(close_count(got.observed, want.observed, n), "observed");
            assert!(close_count(got.inliers, want.inliers, n), "inliers");
        } else {
            eprintln!(
                "  the two kept different candidates (e {} against {})",
                got.e, want.e
            );
        }
        // and the reference lands the cloud where the depth was rendered from (the estimator is not a no-op):
        // scale and offset trade along the ray (a relief of a few cm at ~0.4 m separates them weakly), so the
        // bound is on the points' metric positions, not on σ alone. At these image sizes a pixel covers ~6 mm of the
        // object, so the residual scale τ reaches 11 mm and the ridge is shallow: measured over 330 seeds (990
        // fits), at most 9.1 mm but once 15.0 mm (τ 10.9 mm). The bound, 2.5 cm, still fails an estimator that is
        // off: a scale 10 % off lands the cloud 4–9 cm off.
        let worst = apart((want.sigma, want.delta), (sigma, delta));
        eprintln!(
            "  reference lands the cloud within {:.2} mm of the truth",
            worst * 1e3
        );
        assert!(worst < 2.5e-2, "landing error {worst} m");
    }
}

#[test]
fn depth_fit_reports_too_few_observations() {
    let ctx = test_context();
    let mut rng = Rng::fresh("depth_fit too few");
    let (w, h) = (96, 72);
    let g = geometry(&mut rng, w, h, 1.9);
    let pts = ellipsoid(&mut rng, 2048, [0.3, 0.25, 0.2]);
    let cloud: Vec<f32> = pts.iter().flat_map(|p| p.map(|v| v as f32)).collect();
    // valid depth under a mask only in a corner the cloud does not reach
    let mut metres = vec![0f32; w * h];
    let mut mask = vec![false; w * h];
    for r in 0..3 {
        for c in 0..3 {
            metres[r * w + c] = rng.range(0.5, 1.0);
            mask[r * w + c] = true;
        }
    }
    let (enc, area) = encode_depth(&metres, &mask);
    let want = depth_fit_cpu(&cloud, &enc, area, &g).unwrap();
    let got = run_gpu(&ctx, &cloud, &enc, area, &g);
    eprintln!("cpu {want:?}\ngpu {got:?}");
    assert_eq!(want.status, STATUS_TOO_FEW);
    assert_eq!(got.status, STATUS_TOO_FEW);
    assert_eq!(got.count, want.count);
    assert!(got.sigma.is_finite() && got.delta.is_finite());
}

/// The kernel's stages one by one: its scale-1 camera points against R·p + t1, and its final observations against
/// the reference's `sample_depth` at the kernel's own points and offset, on a depth of independent random values
/// per pixel (so a wrong tap, median or plane shows) with invalid pixels. Bounds: the camera points are a 3-term
/// f32 dot product plus a translation (1e-6 of the magnitude); an observation is a ≤ 9-term plane fit of depths
/// in [0.4, 0.6] (1e-5 relative). The reference projects the kernel's f32 point in f64, ~1e-5 px from the
/// kernel's own projection, so a point that close to a pixel edge may pick the next block: at most 0.2 % may.
#[test]
fn depth_fit_stages_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("depth_fit stages");
    let (w, h) = (97usize, 61usize);
    let g = geometry(&mut rng, w, h, 1.9);
    let n = 3001;
    let pts = ellipsoid(&mut rng, n, [0.3, 0.2, 0.25]);
    let metres: Vec<f32> = (0..w * h)
        .map(|_| {
            if rng.below(20) == 0 {
                f32::NAN
            } else {
                rng.range(0.4, 0.6)
            }
        })
        .collect();
    let mask: Vec<bool> = (0..w * h).map(|_| rng.below(10) != 0).collect();
    let (enc, area) = encode_depth(&metres, &mask);
    let cloud: Vec<f32> = pts.iter().flat_map(|p| p.map(|v| v as f32)).collect();
    let c = ctx.upload_f32(&cloud, &[n, 3]).unwrap();
    let d = ctx.upload_f32(&enc, &[h, w]).unwrap();
    let (out, work, obs) = ctx
        .run("depth_fit stages test", |st| {
            depth_fit_with_scratch(st, &c, &d, area, &g)
        })
        .unwrap();
    let out = DepthFitOut::from_words(&ctx.download_f32(&out).unwrap()).unwrap();
    let work = ctx.download_f32(&work).unwrap();
    let obs = ctx.download_f32(&obs).unwrap();
    let e = work[WORK_E_FINAL] as f64;
    let (mut worst_v, mut checked, mut off, mut visible) = (0f64, 0, 0, 0);
    for (i, p) in pts.iter().enumerate() {
        let v = &work[WORK_CAM + 4 * i..WORK_CAM + 4 * i + 4];
        for ((row, t), got) in g.r.iter().zip(g.t1).zip(v) {
            let want = row[0] * p[0] + row[1] * p[1] + row[2] * p[2] + t;
            worst_v = worst_v.max((*got as f64 - want).abs());
        }
        assert!(v[3] == 0.0 || v[3] == 1.0, "visible flag {}", v[3]);
        if v[3] == 0.0 {
            continue;
        }
        visible += 1;
        let q = [0, 1, 2].map(|k| v[k] as f64 + g.axis[k] * e);
        let x = [
            g.k[0] * q[0] / q[2] + g.k[2] + 0.5,
            g.k[1] * q[1] / q[2] + g.k[3] + 0.5,
        ];
        let want = sample_depth(&g, &enc, x);
        let (gm, gz) = (obs[2 * i] as f64, obs[2 * i + 1] as f64);
        checked += 1;
        let ok = match want {
            None => gm == 0.0,
            Some(z) => (gz - z).abs() <= 1e-5 * z && (gm - q[2]).abs() <= 1e-5 * q[2],
        };
        if !ok {
            off += 1;
            eprintln!("point {i} at {x:?}: kernel ({gm}, {gz}), reference {want:?}");
        }
    }
    eprintln!(
        "camera points within {worst_v:.2e}; {checked} visible observations at e = {e:.5}, {off} off; {out:?}"
    );
    assert!(worst_v < 1e-6 * 3.0, "camera points off by {worst_v}");
    assert_eq!(visible, out.visible);
    assert!(checked > 100, "only {checked} visible points");
    assert!(
        off * 500 <= checked,
        "{off} of {checked} observations differ"
    );
}
