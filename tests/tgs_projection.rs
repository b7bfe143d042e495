//! TGS point projection against the goldens (spec §6.1, §6.2, §5.2; fixture README §4, §7, §9): the projection
//! camera from `CondCamera`, the four integer maps (SPD stage 0 from `points_coarse`, the main projection from
//! `points_up2`) exactly on the GPU and in both CPU references, the distance-transform plane, the dense 133-d
//! projected features (atol 1e-4, README §9.1) and the SPD stage-0 condition.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, test_context};
use tg_gpu::gpu::DType;
use tg_gpu::models::tgs::camera::CondCamera;
use tg_gpu::models::tgs::image::{cond_from_rgba, COND_SIZE};
use tg_gpu::models::tgs::image_feature::{
    distance_transform_cpu, image_planes, project_points, projected_features, upload_image_planes,
    ProjectionCamera,
};
use tg_gpu::ops::point_raster::{point_raster_cpu, point_raster_literal_cpu};
use tg_gpu::ops::project_features::project_features;
use tg_gpu::weights::SafeTensors;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

fn goldens() -> SafeTensors {
    SafeTensors::open(data("goldens.safetensors")).unwrap()
}

fn get_i32(g: &SafeTensors, name: &str, shape: &[usize]) -> Vec<i32> {
    let raw = g.raw(name).unwrap();
    assert_eq!(raw.shape, shape, "{name}");
    raw.data
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn diff_count(a: &[i32], b: &[i32]) -> usize {
    a.iter().zip(b).filter(|(x, y)| x != y).count()
}

/// Dense golden features: zeros(N, 133) with `proj_feats_rows` ← `proj_feats_values`.
fn dense_proj_feats(g: &SafeTensors, n: usize) -> (Vec<f32>, usize) {
    let rows_shape = g.shape("proj_feats_rows").unwrap();
    let rows = get_i32(g, "proj_feats_rows", &rows_shape);
    let w = g.shape("proj_feats_values").unwrap()[1];
    let vals = g.get_f32("proj_feats_values", &[rows.len(), w]).unwrap();
    let mut dense = vec![0f32; n * w];
    for (k, &r) in rows.iter().enumerate() {
        dense[r as usize * w..(r as usize + 1) * w].copy_from_slice(&vals[k * w..(k + 1) * w]);
    }
    (dense, w)
}

#[test]
fn projection_camera_reproduces_the_golden_pose_and_intrinsics() {
    let g = goldens();
    let cam = ProjectionCamera::from_cond(&CondCamera::default());
    let c2w: Vec<f32> = cam.c2w.iter().flatten().copied().collect();
    let k: Vec<f32> = cam.intrinsics.iter().flatten().copied().collect();
    assert_eq!(c2w, g.get_f32("c2w_cond", &[4, 4]).unwrap());
    let ek = max_abs(&k, &g.get_f32("intrinsic_cond", &[3, 3]).unwrap());
    eprintln!("intrinsics max abs vs golden {ek:e}");
    assert_eq!(ek, 0.0, "K differs from intrinsic_cond");
}

#[test]
fn integer_maps_match_goldens_exactly() {
    let ctx = test_context();
    let g = goldens();
    let cam = ProjectionCamera::from_cond(&CondCamera::default());
    let s = COND_SIZE;
    let t = cam.raster().transform(s).unwrap();
    for (pts_name, pix_name, src_name, literal) in [
        ("points_coarse", "spd0_pix_to_point", "spd0_src_pixel", true),
        ("points_up2", "main_pix_to_point", "proj_src_pixel", false),
    ] {
        let n = g.shape(pts_name).unwrap()[0];
        let pts = g.get_f32(pts_name, &[n, 3]).unwrap();
        let want_pix = get_i32(&g, pix_name, &[s, s]);
        let want_src = get_i32(&g, src_name, &[n]);
        let pt = ctx.upload_f32(&pts, &[n, 3]).unwrap();
        let (pix, src) = ctx
            .run("projection", |st| project_points(st, &pt, &cam, s))
            .unwrap();
        let pix = ctx.download_i32(&pix).unwrap();
        let src = ctx.download_i32(&src).unwrap();
        let (cpix, csrc) = point_raster_cpu(&pts, &t);
        eprintln!(
            "{pts_name}: GPU {} / {} differing pixels / src, CPU {} / {}; {} points win a pixel",
            diff_count(&pix, &want_pix),
            diff_count(&src, &want_src),
            diff_count(&cpix, &want_pix),
            diff_count(&csrc, &want_src),
            want_src.iter().filter(|&&v| v >= 0).count()
        );
        assert_eq!(pix, want_pix, "{pix_name} (GPU)");
        assert_eq!(src, want_src, "{src_name} (GPU)");
        assert_eq!(cpix, want_pix, "{pix_name} (CPU)");
        assert_eq!(csrc, want_src, "{src_name} (CPU)");
        if literal {
            // The all-pairs rule on the 2048 coarse points (1.3e8 tests) as the independent reference.
            let (lpix, lsrc) = point_raster_literal_cpu(&pts, &t);
            assert_eq!(lpix, want_pix, "{pix_name} (literal)");
            assert_eq!(lsrc, want_src, "{src_name} (literal)");
        }
    }
}

#[test]
fn projected_features_match_goldens() {
    let ctx = test_context();
    let g = goldens();
    let s = COND_SIZE;
    let img = cond_from_rgba(g.raw("input_rgba_252_u8").unwrap().data, s).unwrap();
    let tok_shape = g.shape("dino_main_tokens").unwrap();
    let (ntok, c) = (tok_shape[0], tok_shape[1]);
    let grid = ((ntok - 1) as f64).sqrt().round() as usize;
    assert_eq!(grid * grid + 1, ntok);
    let tokens = g.get_f32("dino_main_tokens", &[ntok, c]).unwrap();
    let n = g.shape("points_up2").unwrap()[0];
    let src = get_i32(&g, "proj_src_pixel", &[n]);
    let (want, w) = dense_proj_feats(&g, n);
    assert_eq!(w, 3 + c + 2);

    // The dist plane against the golden's last column at every projected point.
    let planes = image_planes(&img);
    let dist = distance_transform_cpu(&img.mask, s);
    assert_eq!(&planes[4 * s * s..], &dist[..]);
    let mut e_dist = 0f64;
    let mut e_mask = 0f64;
    for (i, &sp) in src.iter().enumerate() {
        if sp >= 0 {
            let sp = sp as usize;
            e_dist = e_dist.max((dist[sp] as f64 - want[i * w + w - 1] as f64).abs());
            e_mask = e_mask.max((planes[3 * s * s + sp] as f64 - want[i * w + w - 2] as f64).abs());
        }
    }
    eprintln!("dist column max abs {e_dist:e}, mask column {e_mask:e}");
    // IPP-path f32 accumulation reproduced up to path-order ulps (measured 3.7e-9).
    assert!(e_dist < 1e-6, "dist max abs {e_dist}");
    assert_eq!(e_mask, 0.0);

    // Features from the golden source pixels (injected: README §9.2).
    let st = ctx.upload(&src, &[n], DType::I32).unwrap();
    let tt = ctx.upload_f32(&tokens, &[ntok, c]).unwrap();
    let it = upload_image_planes(&ctx, &img).unwrap();
    let got = ctx
        .run("features", |stg| {
            project_features(stg, &st, &tt, grid, s, Some(&it))
        })
        .unwrap();
    let got = ctx.download_f32(&got).unwrap();
    let e = max_abs(&got, &want);
    let e_rgb = (0..n)
        .flat_map(|i| (0..3).map(move |ch| i * w + ch))
        .map(|k| (got[k] - want[k]).abs())
        .fold(0f32, f32::max);
    eprintln!("projected features max abs {e:e} (rgb {e_rgb:e})");
    assert!(e < 1e-4, "projected features max abs {e}");

    // Chained from the golden points through the model wrapper: same rows (the maps are exact).
    let pts = ctx
        .upload_f32(&g.get_f32("points_up2", &[n, 3]).unwrap(), &[n, 3])
        .unwrap();
    let cam = ProjectionCamera::from_cond(&CondCamera::default());
    let (feats, src2) = ctx
        .run("chained", |stg| {
            projected_features(stg, &pts, &cam, &tt, grid, &it)
        })
        .unwrap();
    assert_eq!(ctx.download_i32(&src2).unwrap(), src);
    assert_eq!(ctx.download_f32(&feats).unwrap(), got);
}

#[test]
fn spd_stage0_condition_matches_the_reference() {
    // README §7: spd_feat_cond without CLS as C×g×g, bilinearly resized to S×S (materialised here, separably, as
    // an independent reference), the column at spd0_src_pixel, zeros for −1. Same f32 arithmetic up to the
    // device's FMA contraction: a few ulp of O(1) values.
    let ctx = test_context();
    let g = goldens();
    let s = COND_SIZE;
    let shape = g.shape("spd_feat_cond").unwrap();
    let (c, ntok) = (shape[0], shape[1]);
    let grid = ((ntok - 1) as f64).sqrt().round() as usize;
    let cf = g.get_f32("spd_feat_cond", &[c, ntok]).unwrap();
    let mut tokens = vec![0f32; ntok * c];
    for ch in 0..c {
        for t in 0..ntok {
            tokens[t * c + ch] = cf[ch * ntok + t];
        }
    }
    let n = g.shape("points_coarse").unwrap()[0];
    let src = get_i32(&g, "spd0_src_pixel", &[n]);

    // torch's upsample_bilinear2d (align_corners=False) over the whole image.
    let scale = grid as f32 / s as f32;
    let taps: Vec<(usize, usize, f32, f32)> = (0..s)
        .map(|o| {
            let r = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (r as usize).min(grid - 1);
            let l1 = (r - i0 as f32).clamp(0.0, 1.0);
            (i0, (i0 + 1).min(grid - 1), 1.0 - l1, l1)
        })
        .collect();
    let mut img = vec![0f32; c * s * s];
    for ch in 0..c {
        let v = |y: usize, x: usize| cf[ch * ntok + 1 + y * grid + x];
        for (r, &(y0, y1, wy0, wy1)) in taps.iter().enumerate() {
            for (q, &(x0, x1, wx0, wx1)) in taps.iter().enumerate() {
                img[ch * s * s + r * s + q] = (v(y0, x0) * wx0 + v(y0, x1) * wx1) * wy0
                    + (v(y1, x0) * wx0 + v(y1, x1) * wx1) * wy1;
            }
        }
    }
    let mut want = vec![0f32; n * c];
    for (i, &sp) in src.iter().enumerate() {
        if sp >= 0 {
            for ch in 0..c {
                want[i * c + ch] = img[ch * s * s + sp as usize];
            }
        }
    }
    let st = ctx.upload(&src, &[n], DType::I32).unwrap();
    let tt = ctx.upload_f32(&tokens, &[ntok, c]).unwrap();
    let got = ctx
        .run("spd0 cond", |stg| {
            project_features(stg, &st, &tt, grid, s, None)
        })
        .unwrap();
    assert_eq!(got.shape, vec![n, c]);
    let got = ctx.download_f32(&got).unwrap();
    let e = max_abs(&got, &want);
    let nonzero = src.iter().filter(|&&v| v >= 0).count();
    eprintln!("SPD stage-0 condition: {nonzero} of {n} points conditioned, max abs {e:e}");
    assert!(e < 1e-5, "max abs {e}");
}

#[test]
fn distance_transform_chamfer_steps_and_edge_cases() {
    let s = 9;
    // No foreground: FLT_MAX everywhere, clipped to 1; all foreground: 0.
    assert!(distance_transform_cpu(&vec![0.0; s * s], s)
        .iter()
        .all(|&v| v == 1.0));
    assert!(distance_transform_cpu(&vec![0.9; s * s], s)
        .iter()
        .all(|&v| v == 0.0));
    // One foreground pixel (α = 0.51 > 0.5) at (2, 3); α = 0.5 elsewhere is background. Distances are compared
    // after undoing the /(S/2) in f32 (1e-6), on a 21² image so none reaches the clip at S/2.
    let s = 21;
    let half = s as f32 / 2.0;
    let mut m = vec![0.5; s * s];
    m[2 * s + 3] = 0.51;
    let d = distance_transform_cpu(&m, s);
    let at = |r: usize, c: usize| d[r * s + c] * half;
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    assert_eq!(at(2, 3), 0.0);
    assert!(close(at(2, 4), 0.955));
    assert!(close(at(1, 2), 1.3693));
    assert!(close(at(4, 4), 0.955 + 1.3693)); // one axial + one diagonal step
    assert!(close(at(2, 0), 3.0 * 0.955)); // reaches the left border: the border itself never counts
    assert!(close(at(0, 3), 2.0 * 0.955));
    // 7 rows and 7 columns away: 7 diagonal steps; and left/right symmetry.
    assert!((at(9, 10) - 7.0 * 1.3693).abs() < 1e-5);
    assert!(close(at(2, 1), at(2, 5)));
    // Past S/2 the plane clips to 1.
    let far = distance_transform_cpu(
        &{
            let mut m = vec![0.0; 9 * 9];
            m[0] = 1.0;
            m
        },
        9,
    );
    assert_eq!(far[80], 1.0);
}
