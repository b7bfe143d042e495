//! The camera's direction from a single-view cloud alone (`geometry::view::estimate_view`, run by
//! `SceneGeometry::new`) and the ranking's view term that reads it (`geometry::grasp::view_term`), CPU only. Each
//! scene is fresh: a box or a cylinder of random size and yaw on the table, ray-cast exactly
//! (`common::scene`) through a camera at a random distance, elevation and azimuth like the grasp benchmark's, and
//! back-projected into the world frame (z up), which says nothing of where the camera was. What the term does to
//! grasp quality is measured by the grasp_eval benchmark (README's quality table), not here.

mod common;

use common::scene::{camera, render, Object, Shape};
use common::Rng;
use glam::Vec3;
use tg_gpu::geometry::grasp::{view_term, Frame, GeoOptions, SceneGeometry};
use tg_gpu::geometry::hand::PANDA;
use tg_gpu::grasp::postprocess::{postprocess_geometry, PostOptions};
use tg_gpu::ops::build_grasps::{build_grasps_cpu, GripperParams};

/// A random object on the table, seen from a random camera: (world points N×3, target mask, camera centre).
fn single_view(rng: &mut Rng) -> (Vec<f32>, Vec<bool>, Vec3) {
    let shape = if rng.uniform() < 0.5 {
        Shape::Box {
            size: [
                rng.range(0.03, 0.08) as f64,
                rng.range(0.03, 0.08) as f64,
                rng.range(0.03, 0.12) as f64,
            ],
            yaw: rng.range(0.0, std::f32::consts::PI) as f64,
        }
    } else {
        Shape::Cylinder {
            radius: rng.range(0.015, 0.04) as f64,
            height: rng.range(0.03, 0.12) as f64,
        }
    };
    let obj = Object {
        shape,
        at: [rng.range(-0.02, 0.02) as f64, rng.range(-0.02, 0.02) as f64],
    };
    let cam = camera(
        rng.range(0.5, 0.7) as f64,
        rng.range(40.0, 65.0) as f64,
        rng.range(0.0, 360.0) as f64,
    );
    let r = render(&[obj], 640, 480, cam);
    let k = r.intrinsics;
    let mut pts = Vec::new();
    let mut mask = Vec::new();
    for v in 0..r.height {
        for u in 0..r.width {
            let z = r.depth[v * r.width + u] as f64;
            if z <= 0.0 {
                continue;
            }
            let c = [
                (u as f64 - k.cx) / k.fx * z,
                (v as f64 - k.cy) / k.fy * z,
                z,
            ];
            for row in cam.iter().take(3) {
                pts.push((row[0] * c[0] + row[1] * c[1] + row[2] * c[2] + row[3]) as f32);
            }
            mask.push(r.segmap[v * r.width + u] == 1);
        }
    }
    let eye = Vec3::new(cam[0][3] as f32, cam[1][3] as f32, cam[2][3] as f32);
    (pts, mask, eye)
}

#[test]
fn the_camera_direction_comes_from_a_single_view() {
    let mut rng = Rng::fresh("view_estimate");
    let mut errs = Vec::new();
    for case in 0..6 {
        let (pts, mask, eye) = single_view(&mut rng);
        let g = SceneGeometry::new(&pts, Some(&mask));
        let v = Vec3::from_array(g.view.unwrap_or_else(|| panic!("case {case}: no view")));
        let want = (eye - Vec3::from_array(g.centroid)).normalize();
        let deg = v.dot(want).clamp(-1.0, 1.0).acos().to_degrees();
        // Orthographic estimate of a perspective view: the rays through a ≤ 12 cm object at ≥ 0.5 m spread by up
        // to ±7°, and a small or flat object leaves a shallow minimum. In 300 cases (50 runs) the median was about
        // 4°, 1 in 100 cases past 20° and the worst 27°. What the ranking needs is the side the camera saw: allow
        // 35° per case, where a wrong side is 60° or more.
        assert!(deg < 35.0, "case {case}: view off by {deg:.1}°");
        errs.push(deg);
    }
    // And the estimate is no fixed guess: straight up would be 25–50° off for these cameras (40–65° elevation).
    errs.sort_by(f32::total_cmp);
    let median = 0.5 * (errs[2] + errs[3]);
    eprintln!("view errors {errs:.1?}°, median {median:.1}°");
    assert!(median < 10.0, "median view error {median:.1}°");
}

/// The box of `the_camera_direction_comes_from_a_single_view`'s kind sampled on every face (as a fused or
/// reconstructed cloud would be) on a table: from any direction its far faces lie behind its near ones.
#[test]
fn no_view_for_a_cloud_seen_from_all_sides() {
    let mut rng = Rng::fresh("view_all_sides");
    let (hx, hy, h) = (
        rng.range(0.02, 0.04),
        rng.range(0.02, 0.04),
        rng.range(0.04, 0.1),
    );
    let mut pts = Vec::new();
    let mut mask = Vec::new();
    let step = 0.002;
    let mut push = |p: [f32; 3], m: bool| {
        pts.extend(p);
        mask.push(m);
    };
    for i in -100..=100 {
        for j in -100..=100 {
            let (x, y) = (i as f32 * step, j as f32 * step);
            let inside = x.abs() <= hx && y.abs() <= hy;
            if !inside {
                push([x, y, 0.0], false);
            }
            if inside {
                push([x, y, h], true);
            }
            if inside && (x.abs() > hx - step || y.abs() > hy - step) {
                let mut z = 0.0;
                while z < h {
                    push([x, y, z], true);
                    z += step;
                }
            }
        }
    }
    let g = SceneGeometry::new(&pts, Some(&mask));
    assert!(g.plane.is_some());
    assert_eq!(g.view, None, "a closed object is no single view");
}

#[test]
fn the_ranking_prefers_the_line_of_sight() {
    // view_term itself: 1 along the line of sight, ½ across it, 0 from behind, 1 with no view.
    let f = Frame::from_axes([1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0; 3], &PANDA).unwrap();
    assert_eq!(view_term(&f, None), 1.0);
    assert!((view_term(&f, Some([0.0, 0.0, 1.0])) - 1.0).abs() < 1e-6);
    assert!((view_term(&f, Some([0.0, 1.0, 0.0])) - 0.5).abs() < 1e-6);
    assert!(view_term(&f, Some([0.0, 0.0, -1.0])).abs() < 1e-6);

    // A 4 cm cube on the table, closed on its x faces by two grasps of equal confidence: one straight down, one
    // tilted 40° about the closing line (both clear the table). With the camera straight above, the top-down
    // one is first; with the camera low on the −y side (elevation 30°), the tilted one that comes along its line
    // of sight is, although upright ranks it lower. Without the view term the order would not change.
    let mut pts = Vec::new();
    let mut mask = Vec::new();
    let s = 0.002;
    for i in -60..=60 {
        for j in -60..=60 {
            let (x, y) = (i as f32 * s, j as f32 * s);
            let inside = x.abs() <= 0.02 && y.abs() <= 0.02;
            pts.extend([x, y, if inside { 0.04 } else { 0.0 }]);
            mask.push(inside);
            if inside && x.abs() > 0.02 - s {
                for k in 0..20 {
                    pts.extend([x, y, k as f32 * s]);
                    mask.push(true);
                }
            }
        }
    }
    let mut g = SceneGeometry::new(&pts, Some(&mask));
    let tilt = 40f32.to_radians();
    let tilted = [0.0, tilt.sin(), -tilt.cos()];
    let heads: Vec<([f32; 3], [f32; 3], [f32; 3])> = vec![
        ([-0.02, 0.0, 0.03], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
        ([-0.02, 0.0, 0.03], [1.0, 0.0, 0.0], tilted),
    ];
    let grasps = synth(&heads);
    let order = |g: &SceneGeometry, o: &GeoOptions| -> Vec<usize> {
        let (k, _) = postprocess_geometry(&grasps, None, g, &opts(), o);
        k.iter().map(|k| k.index).collect()
    };
    let o = GeoOptions {
        tilts_deg: vec![],
        depths: vec![],
        ..GeoOptions::default()
    };
    let el = 30f32.to_radians();
    g.view = Some([0.0, -el.cos(), el.sin()]);
    assert_eq!(order(&g, &o), vec![1, 0], "camera low on −y");
    g.view = Some([0.0, 0.0, 1.0]);
    assert_eq!(order(&g, &o), vec![0, 1], "camera above");
    g.view = Some([0.0, -el.cos(), el.sin()]);
    let no_view = GeoOptions { w_view: 0.0, ..o };
    assert_eq!(order(&g, &no_view), vec![0, 1], "no view term");
}

fn opts() -> PostOptions {
    PostOptions {
        threshold: None,
        nms: false,
        fallback: false,
        ..PostOptions::default()
    }
}

/// Network grasp rows from (contact, closing direction, approach): logit 2 (confidence 0.88), width head 0
/// (cgn-pytorch's construction).
fn synth(items: &[([f32; 3], [f32; 3], [f32; 3])]) -> Vec<f32> {
    let mut heads = Vec::new();
    let mut pts = Vec::new();
    for (c, b, a) in items {
        heads.extend([2.0, b[0], b[1], b[2], a[0], a[1], a[2], 0.0]);
        pts.extend(c);
    }
    build_grasps_cpu(&heads, &pts, GripperParams::default())
}
