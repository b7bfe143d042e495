//! GPU vs CPU for the projection kernels: `point_raster` (z-buffer winners and source pixels, exact integers) and
//! `project_features` (bilinear token gather framed by image planes). Inputs are fresh random, odd image sizes,
//! points behind the camera and off the image, exact depth ties (duplicated points, and equal world depths under an
//! axis-aligned camera) that must go to the lowest index; outputs are poisoned before the run; a repeated run
//! allocates nothing; bad shapes are errors.

mod common;

use common::{max_abs, test_context, Rng};
use tg_gpu::gpu::{Context, DType, Tensor};
use tg_gpu::ops::point_raster::{
    div_rn_test, point_raster, point_raster_cpu, point_raster_literal_cpu, RasterCamera,
};
use tg_gpu::ops::project_features::{project_features, project_features_cpu};

/// An OpenCV c2w at `centre` looking at the origin, rolled by a random up vector.
fn look_at(rng: &mut Rng, centre: [f32; 3]) -> [[f32; 4]; 4] {
    let norm = |v: [f32; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / l, v[1] / l, v[2] / l]
    };
    let cross = |a: [f32; 3], b: [f32; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let z = norm([-centre[0], -centre[1], -centre[2]]);
    let up = rng.vec_normal(3, 1.0);
    let x = norm(cross([up[0], up[1], up[2]], z));
    let y = cross(z, x);
    let mut m = [[0f32; 4]; 4];
    for i in 0..3 {
        m[i] = [x[i], y[i], z[i], centre[i]];
    }
    m[3][3] = 1.0;
    m
}

/// TGS-like camera at (d, 0, 0) looking at the origin (OpenCV axes), so view depth is d − world x exactly.
fn axis_camera(d: f32, size: usize, f: f32) -> RasterCamera {
    RasterCamera {
        c2w: [
            [0.0, 0.0, -1.0, d],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        k: [
            [f, 0.0, size as f32 / 2.0],
            [0.0, f, size as f32 / 2.0],
            [0.0, 0.0, 1.0],
        ],
    }
}

/// Points in a cube of half-width `half` round the origin; x quantised to `levels` values when given (exact
/// depth ties under `axis_camera`); then copies of some earlier points appended (exact ties in any camera).
fn random_points(rng: &mut Rng, n: usize, half: f32, levels: Option<usize>) -> Vec<f32> {
    let mut p = rng.vec_uniform(n * 3, -half, half);
    if let Some(l) = levels {
        for i in 0..n {
            p[3 * i] = (rng.below(l) as f32 - (l / 2) as f32) * (half / l as f32);
        }
    }
    for _ in 0..n / 8 {
        let a = rng.below(n);
        let b = rng.below(n);
        let (lo, hi) = (a.min(b), a.max(b));
        if lo != hi {
            for k in 0..3 {
                p[3 * hi + k] = p[3 * lo + k];
            }
        }
    }
    p
}

fn gpu_raster(ctx: &Context, pts: &[f32], cam: &RasterCamera, size: usize) -> (Vec<i32>, Vec<i32>) {
    let t = ctx.upload_f32(pts, &[pts.len() / 3, 3]).unwrap();
    let (pix, src) = ctx
        .run("point_raster", |st| point_raster(st, &t, cam, size))
        .unwrap();
    assert_eq!(pix.shape, vec![size * size]);
    assert_eq!(src.shape, vec![pts.len() / 3]);
    (
        ctx.download_i32(&pix).unwrap(),
        ctx.download_i32(&src).unwrap(),
    )
}

fn count_ties(pts: &[f32], pix: &[i32]) -> usize {
    // Pixels whose winner has an exact copy of higher index (same projection and depth: a tie that must resolve
    // to the winner), proving ties were exercised.
    let n = pts.len() / 3;
    pix.iter()
        .filter(|&&w| w >= 0)
        .filter(|&&w| {
            let w = w as usize;
            (w + 1..n).any(|j| pts[3 * j..3 * j + 3] == pts[3 * w..3 * w + 3])
        })
        .count()
}

#[test]
fn window_form_equals_literal_rule() {
    // The kernel's per-point window must find exactly the candidates of the all-pairs rule.
    let mut rng = Rng::fresh("raster literal");
    for &(size, n) in &[(37usize, 301usize), (64, 500), (21, 90)] {
        let cams = [
            axis_camera(1.9, size, size as f32 * 1.37),
            RasterCamera {
                c2w: look_at(&mut rng, [0.3, -0.2, 2.2]),
                k: [
                    [size as f32 * 0.9, 0.0, size as f32 * 0.45],
                    [0.0, size as f32 * 1.1, size as f32 * 0.55],
                    [0.0, 0.0, 1.0],
                ],
            },
        ];
        for cam in &cams {
            let pts = random_points(&mut rng, n, 0.6, Some(9));
            let t = cam.transform(size).unwrap();
            let fast = point_raster_cpu(&pts, &t);
            let lit = point_raster_literal_cpu(&pts, &t);
            assert_eq!(fast.0, lit.0, "pix_to_point, size {size}");
            assert_eq!(fast.1, lit.1, "src_pixel, size {size}");
        }
    }
}

#[test]
fn point_raster_gpu_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("point_raster");
    for &(size, n) in &[(37usize, 4001usize), (100, 6001), (252, 2048), (5, 300)] {
        // Camera at distance 1.9 (some points behind it when the cube reaches past it), random orientation,
        // points spread wider than the view (off-image), and the axis camera with quantised depths (ties).
        let f = size as f32 * 1.37;
        let k = [
            [f, 0.0, size as f32 / 2.0],
            [0.0, f * 0.9, size as f32 / 2.0 + 1.5],
            [0.0, 0.0, 1.0],
        ];
        let dir = {
            let v = rng.vec_normal(3, 1.0);
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / l * 1.9, v[1] / l * 1.9, v[2] / l * 1.9]
        };
        let rand_cam = RasterCamera {
            c2w: look_at(&mut rng, dir),
            k,
        };
        let cases = [
            (
                axis_camera(1.9, size, f),
                random_points(&mut rng, n, 0.6, Some(7)),
            ),
            (rand_cam, random_points(&mut rng, n, 2.0, None)),
        ];
        for (cam, pts) in &cases {
            let t = cam.transform(size).unwrap();
            let (want_pix, want_src) = point_raster_cpu(pts, &t);
            let (pix, src) = gpu_raster(&ctx, pts, cam, size);
            let behind = pts.chunks_exact(3).filter(|p| t.project(p).2 < 0.0).count();
            let won = want_src.iter().filter(|&&s| s >= 0).count();
            eprintln!(
                "size {size}, {n} points: {behind} behind, {won} win a pixel, {} pixels set, {} tie pixels",
                want_pix.iter().filter(|&&w| w >= 0).count(),
                count_ties(pts, &want_pix)
            );
            assert_eq!(pix, want_pix, "pix_to_point, size {size}");
            assert_eq!(src, want_src, "src_pixel, size {size}");
        }
    }
}

#[test]
fn depth_ties_go_to_the_lowest_index() {
    // Three copies of one point and a farther point on the same pixel: the first copy wins; a nearer later point
    // takes over. Also a point exactly at depth 0 (not a candidate: its NDC is infinite) and one behind.
    let ctx = test_context();
    let size = 9;
    let cam = axis_camera(2.0, size, 10.0);
    let pts = vec![
        -0.5, 0.0, 0.0, // 0: farther (depth 2.5), pixel centre
        0.0, 0.0, 0.0, // 1: depth 2
        0.0, 0.0, 0.0, // 2: tie with 1
        0.0, 0.0, 0.0, // 3: tie with 1
        2.0, 0.1, 0.1, // 4: depth 0
        3.0, 0.1, 0.1, // 5: behind
        0.2, 0.36, -0.36, // 6: depth 1.8, centre of pixel (6, 6)
        0.2, 0.36, -0.36, // 7: tie with 6
    ];
    let t = cam.transform(size).unwrap();
    let (pix, src) = gpu_raster(&ctx, &pts, &cam, size);
    let (want_pix, want_src) = point_raster_literal_cpu(&pts, &t);
    assert_eq!(pix, want_pix);
    assert_eq!(src, want_src);
    let centre = (size / 2) * size + size / 2;
    assert_eq!(pix[centre], 1, "ties keep the lowest index");
    assert_eq!(src[0], -1);
    assert_eq!(src[1], centre as i32);
    assert_eq!(
        (src[2], src[3], src[4], src[5], src[7]),
        (-1, -1, -1, -1, -1)
    );
    assert_eq!(src[6], (6 * size + 6) as i32);
    // Now a nearer point appended later takes the centre.
    let mut more = pts.clone();
    more.extend_from_slice(&[0.5, 0.0, 0.0]);
    let (pix2, _) = gpu_raster(&ctx, &more, &cam, size);
    assert_eq!(pix2[centre], 8);
}

#[test]
fn project_features_gpu_matches_cpu() {
    // Same f32 formula on both sides; the device may contract a·b + c into an FMA, so allow a few ulp of the
    // O(1) values: 1e-6 absolute.
    let ctx = test_context();
    let mut rng = Rng::fresh("project_features");
    for &(grid, size, c, n) in &[
        (5usize, 37usize, 7usize, 301usize),
        (18, 252, 24, 1000),
        (3, 3, 1, 17),
    ] {
        let tokens = rng.vec_normal((1 + grid * grid) * c, 1.0);
        let image = rng.vec_uniform(5 * size * size, -1.0, 1.0);
        let src: Vec<i32> = (0..n)
            .map(|_| {
                if rng.below(4) == 0 {
                    -1
                } else {
                    rng.below(size * size) as i32
                }
            })
            .collect();
        let tt = ctx.upload_f32(&tokens, &[1 + grid * grid, c]).unwrap();
        let it = ctx.upload_f32(&image, &[5, size, size]).unwrap();
        let st = ctx.upload(&src, &[n], DType::I32).unwrap();
        for with_image in [false, true] {
            let want = project_features_cpu(
                &src,
                &tokens,
                c,
                grid,
                size,
                with_image.then_some(&image[..]),
            );
            let got: Tensor = ctx
                .run("project_features", |s| {
                    project_features(s, &st, &tt, grid, size, with_image.then_some(&it))
                })
                .unwrap();
            let w = if with_image { c + 5 } else { c };
            assert_eq!(got.shape, vec![n, w]);
            let got = ctx.download_f32(&got).unwrap();
            let e = max_abs(&got, &want);
            eprintln!("grid {grid} size {size} C {c} image {with_image}: max abs {e:e}");
            assert!(e <= 1e-6, "max abs {e}");
            for (i, &s) in src.iter().enumerate() {
                if s < 0 {
                    assert!(
                        got[i * w..(i + 1) * w].iter().all(|&v| v == 0.0),
                        "row {i} not zero"
                    );
                }
            }
        }
    }
}

#[test]
fn repeated_projection_allocates_nothing() {
    let ctx = test_context();
    let mut rng = Rng::fresh("projection pool");
    let size = 45;
    let (grid, c) = (5, 6);
    let pts = random_points(&mut rng, 500, 0.6, None);
    let cam = axis_camera(1.9, size, 60.0);
    let pt = ctx.upload_f32(&pts, &[500, 3]).unwrap();
    let tt = ctx
        .upload_f32(
            &rng.vec_normal((1 + grid * grid) * c, 1.0),
            &[1 + grid * grid, c],
        )
        .unwrap();
    let it = ctx
        .upload_f32(
            &rng.vec_uniform(5 * size * size, 0.0, 1.0),
            &[5, size, size],
        )
        .unwrap();
    let run = || {
        let out = ctx
            .run("projection", |st| {
                let (_pix, src) = point_raster(st, &pt, &cam, size)?;
                project_features(st, &src, &tt, grid, size, Some(&it))
            })
            .unwrap();
        ctx.download_f32(&out).unwrap()
    };
    let first = run();
    let before = ctx.pool_allocations();
    for _ in 0..2 {
        assert_eq!(run(), first);
    }
    assert_eq!(
        ctx.pool_allocations(),
        before,
        "a repeated run created buffers"
    );
}

#[test]
fn bad_shapes_are_errors() {
    let ctx = test_context();
    let cam = axis_camera(1.9, 8, 10.0);
    let bad = ctx.upload_f32(&[0.0; 8], &[2, 4]).unwrap();
    assert!(ctx.run("r", |st| point_raster(st, &bad, &cam, 8)).is_err());
    let singular = RasterCamera {
        c2w: [[0.0; 4]; 4],
        ..cam
    };
    let pts = ctx.upload_f32(&[0.0; 6], &[2, 3]).unwrap();
    assert!(ctx
        .run("r", |st| point_raster(st, &pts, &singular, 8))
        .is_err());
    let src = ctx.upload(&[0i32, -1], &[2], DType::I32).unwrap();
    let tok = ctx.upload_f32(&[0.0; 10 * 2], &[10, 2]).unwrap();
    // 10 tokens is not 1 + 2²
    assert!(ctx
        .run("f", |st| project_features(st, &src, &tok, 2, 8, None))
        .is_err());
    let tok = ctx.upload_f32(&[0.0; 10 * 2], &[5, 4]).unwrap();
    let img = ctx.upload_f32(&[0.0; 4 * 64], &[4, 8, 8]).unwrap();
    assert!(ctx
        .run("f", |st| project_features(st, &src, &tok, 2, 8, Some(&img)))
        .is_err());
    // f32 src_pixel is refused
    assert!(ctx
        .run("f", |st| project_features(st, &bad, &tok, 2, 8, None))
        .is_err());
}

#[test]
fn kernel_division_is_corrected_to_the_ieee_quotient() {
    // WGSL lets a device divide within 2.5 ulp; the rasterizer corrects its quotients so the NDC coordinates (and
    // so the coverage decisions) are the IEEE f32 ones. Start up to 3 ulp off and expect the exact quotient.
    let ctx = test_context();
    let mut rng = Rng::fresh("div_rn");
    let mut rows = Vec::new();
    let mut want = Vec::new();
    for i in 0..999 {
        let a = rng.range(0.001, 400.0);
        let b = if i % 3 == 0 {
            252.0
        } else {
            rng.range(0.01, 5.0)
        };
        let k = (i % 7) as f32 - 3.0;
        rows.extend_from_slice(&[a, b, k]);
        want.push((a / b).to_bits() as i32);
    }
    let t = ctx.upload_f32(&rows, &[999, 3]).unwrap();
    let got = ctx.run("div", |st| div_rn_test(st, &t)).unwrap();
    assert_eq!(ctx.download_i32(&got).unwrap(), want);
}
