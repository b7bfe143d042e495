//! `transform_points` (cloud → grasp-network frame, centred) against its f64 CPU reference on fresh random clouds:
//! odd sizes, a rotation with translation, both scale modes. Bound: each coordinate is a 3-term f32 dot product
//! plus a translation, scaled (relative error ≲ 4 ulp of the magnitude), and the mean is a tree sum of n f32
//! terms (error ≲ log2(WG)·eps·max|p'| + per-thread sequential sums of n/WG terms); 1e-5 of the cloud's magnitude
//! bounds both for n ≤ 20000.

mod common;

use common::{max_abs, random_rotation, test_context, Rng};
use tg_gpu::ops::transform_points::{
    transform_points, transform_points_cpu, transform_points_scaled, MapScale, PointMap,
};

/// A random rotation and translation (the camera 0.5–2 in front) with `scale`.
fn random_map(rng: &mut Rng, scale: MapScale) -> PointMap {
    PointMap {
        a: random_rotation(rng).map(|row| row.map(|v| v as f32)),
        t0: [
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(0.5, 2.0),
        ],
        scale,
    }
}

#[test]
fn transform_points_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("transform_points");
    for (n, scale) in [
        (1usize, MapScale::Fixed(0.37)),
        (257, MapScale::Fixed(2.5)),
        (4099, MapScale::FitExtent(0.12)),
        (16384, MapScale::FitExtent(0.3)),
    ] {
        let pts = rng.vec_uniform(3 * n, -0.7, 0.6);
        let m = random_map(&mut rng, scale);
        let (want, want_stats) = transform_points_cpu(&pts, &m);
        let src = ctx.upload_f32(&pts, &[n, 3]).unwrap();
        let (out, stats) = ctx
            .run("transform_points test", |st| {
                let out = st.alloc_f32(&[n, 3])?;
                let stats = st.alloc_f32(&[4])?;
                transform_points(st, &src, &m, &out, &stats)?;
                Ok((out, stats))
            })
            .unwrap();
        let got = ctx.download_f32(&out).unwrap();
        let got_stats = ctx.download_f32(&stats).unwrap();
        let mag = want_stats[3].abs() as f64 * 3.0;
        let e = max_abs(&got, &want);
        let es = max_abs(&got_stats, &want_stats);
        eprintln!("n {n} {scale:?}: points {e:.2e}, stats {es:.2e} (magnitude {mag:.2})");
        assert!(e < 1e-5 * mag.max(1.0), "points off by {e}");
        assert!(es < 1e-5 * mag.max(1.0), "mean/scale off by {es}");
    }
}

#[test]
fn transform_points_rejects_bad_shapes() {
    let ctx = test_context();
    let src = ctx.upload_f32(&[0.0; 6], &[2, 3]).unwrap();
    let m = PointMap {
        a: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t0: [0.0; 3],
        scale: MapScale::Fixed(1.0),
    };
    let r = ctx.run("bad", |st| {
        let out = st.alloc_f32(&[3, 3])?;
        let stats = st.alloc_f32(&[4])?;
        transform_points(st, &src, &m, &out, &stats)
    });
    assert!(r.is_err());
}

/// The buffer-driven form: s read from the device (a depth fit's σ) gives the fixed-scale reference's output.
#[test]
fn transform_points_scaled_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("transform_points_scaled");
    for n in [1usize, 2053, 16384] {
        let pts = rng.vec_uniform(3 * n, -0.7, 0.6);
        let s = rng.range(0.1, 3.0);
        // the scale is ignored by the scaled form: a different value would show
        let m = random_map(&mut rng, MapScale::FitExtent(7.0));
        let (want, want_stats) = transform_points_cpu(
            &pts,
            &PointMap {
                scale: MapScale::Fixed(s),
                ..m
            },
        );
        let src = ctx.upload_f32(&pts, &[n, 3]).unwrap();
        let scale = ctx.upload_f32(&[s, rng.range(5.0, 9.0)], &[2]).unwrap();
        let (out, stats) = ctx
            .run("transform_points_scaled test", |st| {
                let out = st.alloc_f32(&[n, 3])?;
                let stats = st.alloc_f32(&[4])?;
                transform_points_scaled(st, &src, &m, &scale, &out, &stats)?;
                Ok((out, stats))
            })
            .unwrap();
        let got = ctx.download_f32(&out).unwrap();
        let got_stats = ctx.download_f32(&stats).unwrap();
        let mag = s as f64 * 3.0;
        let e = max_abs(&got, &want);
        let es = max_abs(&got_stats, &want_stats);
        eprintln!("n {n} s {s}: points {e:.2e}, stats {es:.2e}");
        // the bound of `transform_points_matches_cpu`
        assert!(e < 1e-5 * mag.max(1.0), "points off by {e}");
        assert!(es < 1e-5 * mag.max(1.0), "mean/scale off by {es}");
    }
}
