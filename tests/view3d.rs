//! `pipeline::view3d` (the `grasp --png-3d` pictures) on the CPU, without a device: the view rule (the input
//! camera's centre, aimed at the centre, one focal length, the turntable at one distance about the up axis, a
//! camera looking along the up axis), the splats of a cloud (`Gaussians::isotropic`, sized by
//! `geometry::cloud::nearest_distances`) landing where the camera projects the points, and the refusals.

use tg_gpu::geometry::cloud::nearest_distances;
use tg_gpu::geometry::hand::HandModel;
use tg_gpu::grasp::draw::Pinhole;
use tg_gpu::io::depth::Intrinsics;
use tg_gpu::pipeline::view3d::{
    render_views, scene_radius, views, FrameGaussians, Object3d, VIEW_MIN_SIDE,
};
use tg_gpu::render::{render_cpu, Camera, Gaussians, RenderOptions};

fn k() -> Intrinsics {
    Intrinsics {
        fx: 500.0,
        fy: 520.0,
        cx: 300.0,
        cy: 250.0,
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

#[test]
fn nearest_distances_are_the_spacing() {
    // A 10 × 10 grid at 1 cm, a point 0.5 m away, and a duplicate of the first point.
    let mut pts: Vec<[f32; 3]> = (0..100)
        .map(|i| [(i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 0.0])
        .collect();
    pts.push([0.5, 0.5, 0.5]);
    pts.push([0.0, 0.0, 0.0]);
    let d = nearest_distances(&pts, 0.03);
    assert_eq!(d[0], 0.0, "the duplicate is a neighbour at 0");
    for (i, &x) in d.iter().enumerate().take(100).skip(1) {
        assert!((x - 0.01).abs() < 1e-6, "grid point {i}: {x}");
    }
    assert_eq!(d[100], 0.03, "the isolated point gets the radius");
}

#[test]
fn isotropic_splats_are_round_and_coloured() {
    let g = Gaussians::isotropic(vec![[0.0, 0.0, 0.0]], &[0.05], &[[0.2, 0.6, 0.9]], 0.95).unwrap();
    let cam = Camera::orbit(
        64,
        64,
        &tg_gpu::render::Orbit {
            distance: 2.0,
            ..Default::default()
        },
    )
    .unwrap();
    let img = render_cpu(&g, &cam, &RenderOptions::default()).unwrap();
    // At the centre pixel the splat's colour is blended over white with α ≈ 0.95.
    let (x, y) = (32usize, 32usize);
    let c = &img.rgb[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3];
    let a = img.alpha[y * 64 + x];
    assert!(a > 0.9, "{a}");
    for (got, want) in c.iter().zip([0.2f32, 0.6, 0.9]) {
        let expect = want * a + (1.0 - a);
        assert!((got - expect).abs() < 0.02, "{c:?} vs {want} at α {a}");
    }
    // Round: the same coverage 4.5 px left, right, up and down of the splat's centre, which projects to
    // (31.5, 31.5) in the renderer's pixel coordinates (pixel i sampled at i; `render::cpu`).
    let at = |px: usize, py: usize| img.alpha[py * 64 + px];
    let r = [at(36, 32), at(27, 32), at(32, 36), at(32, 27)];
    assert!(r.iter().all(|v| (v - r[0]).abs() < 0.05), "{r:?}");
    assert!(Gaussians::isotropic(vec![[0.0; 3]], &[], &[[0.5; 3]], 0.9).is_err());
}

#[test]
fn views_turn_about_the_up_axis_at_one_distance() {
    let centre = [0.05, -0.02, 0.6];
    let cam = Pinhole {
        intrinsics: k(),
        cam_to_world: None,
    };
    let vs = views(&cam, 640, 480, centre, 0.1, [0.0, -1.0, 0.0], Some(4)).unwrap();
    assert_eq!(vs.len(), 4);
    let d0 = norm(centre);
    for (i, v) in vs.iter().enumerate() {
        assert_eq!((v.width, v.height), (640, 480), "the aspect and size kept");
        let m = v.camera.cam_to_world.unwrap();
        let eye = [m[3], m[7], m[11]];
        assert!(
            (norm(sub(eye, centre)) - d0).abs() < 1e-9,
            "view {i}: distance"
        );
        // The centre projects to the middle of the view.
        let (px, z) = v.camera.project(centre);
        assert!(
            (px[0] - 319.5).abs() < 1e-6 && (px[1] - 239.5).abs() < 1e-6,
            "view {i}: {px:?}"
        );
        assert!((z - d0).abs() < 1e-9);
        // The turn is about the up axis (−y): every eye at the input camera's height.
        assert!((eye[1] - 0.0).abs() < 1e-9, "view {i}: eye {eye:?}");
        // The sphere of radius 0.1 fills 0.9 of the half-height: a point at 0.1 from the centre along the
        // view's x axis (perpendicular to the ray) projects inside that.
        let x = [m[0], m[4], m[8]];
        let edge = [0, 1, 2].map(|c| centre[c] + 0.1 * x[c]);
        let (pe, _) = v.camera.project(edge);
        assert!(
            pe[0] - 319.5 < 0.9 * 240.0 && pe[0] - 319.5 > 0.85 * 240.0,
            "view {i}: {pe:?}"
        );
    }
    // View 0 looks from the input camera's centre; view 2 from the far side.
    let e = |i: usize| {
        let m = vs[i].camera.cam_to_world.unwrap();
        [m[3], m[7], m[11]]
    };
    assert!(norm(e(0)) < 1e-12);
    let far = e(2);
    assert!((far[0] - 2.0 * centre[0]).abs() < 1e-9 && (far[2] - 2.0 * centre[2]).abs() < 1e-9);
    // A small photo is drawn at VIEW_MIN_SIDE on its long side.
    let small = views(&cam, 200, 100, centre, 0.1, [0.0, -1.0, 0.0], None).unwrap();
    assert_eq!(
        (small[0].width, small[0].height),
        (VIEW_MIN_SIDE as u32, VIEW_MIN_SIDE as u32 / 2)
    );
    // Looking straight down the up axis (a top-down camera pose, world z up): a finite camera, no NaN.
    let down = Pinhole {
        intrinsics: k(),
        cam_to_world: Some([
            1.0, 0.0, 0.0, 0.0, //
            0.0, -1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0, 1.0, //
            0.0, 0.0, 0.0, 1.0,
        ]),
    };
    let top = views(&down, 640, 480, [0.0; 3], 0.1, [0.0, 0.0, 1.0], Some(3)).unwrap();
    for v in &top {
        let (px, z) = v.camera.project([0.0; 3]);
        assert!(
            px.iter().all(|x| x.is_finite()) && (z - 1.0).abs() < 1e-9,
            "{px:?} {z}"
        );
    }
    // Refusals: no view, too many, the centre at the camera.
    assert!(views(&cam, 640, 480, centre, 0.1, [0.0, -1.0, 0.0], Some(0)).is_err());
    assert!(views(&cam, 640, 480, centre, 0.1, [0.0, -1.0, 0.0], Some(3601)).is_err());
    assert!(views(&cam, 640, 480, [0.0; 3], 0.1, [0.0, -1.0, 0.0], None).is_err());
}

/// A plane of points rendered through `render_views`: pixels where its points project are covered (not the
/// white background), pixels well off it are white; an empty scene is refused.
#[test]
fn splats_land_where_the_view_projects_the_points() {
    // A 10 cm square at 0.6 m, facing the camera, 2 mm apart.
    let cloud: Vec<f32> = (0..51 * 51)
        .flat_map(|i| {
            [
                (i % 51) as f32 * 0.002 - 0.05,
                (i / 51) as f32 * 0.002 - 0.05,
                0.6,
            ]
        })
        .collect();
    let objects = [Object3d {
        segment: None,
        cloud: &cloud,
        grasps: &[],
        gaussians: None,
    }];
    let hand = HandModel::panda();
    let centre = [0.0, 0.0, 0.6];
    let cam = Pinhole {
        intrinsics: k(),
        cam_to_world: None,
    };
    let r = scene_radius(&objects, centre, &hand);
    let vs = views(&cam, 640, 480, centre, r, [0.0, -1.0, 0.0], None).unwrap();
    let png = render_views(&objects, &vs, &hand).unwrap();
    let img = image::load_from_memory(&png[0]).unwrap().to_rgb8();
    let v = &vs[0];
    let (a, _) = v.camera.project([-0.045, -0.045, 0.6]);
    let (b, _) = v.camera.project([0.045, 0.045, 0.6]);
    let (mut inside, mut outside) = (0, 0);
    for y in 0..v.height {
        for x in 0..v.width {
            let (u, w) = (x as f64, y as f64);
            let c = img.get_pixel(x, y).0;
            if u > a[0] && u < b[0] && w > a[1] && w < b[1] {
                assert_ne!(c, [255, 255, 255], "({x}, {y}) inside the square");
                inside += 1;
            } else if u < a[0] - 20.0 || u > b[0] + 20.0 || w < a[1] - 20.0 || w > b[1] + 20.0 {
                assert_eq!(c, [255, 255, 255], "({x}, {y}) off the square");
                outside += 1;
            }
        }
    }
    assert!(inside > 1000 && outside > 1000, "{inside} {outside}");
    let none: [Object3d; 0] = [];
    assert!(render_views(&none, &vs, &hand).is_err());
}

/// Row-major rotation of the quaternion (w, x, y, z), normalised.
fn quat_mat(q: [f64; 4]) -> [[f64; 3]; 3] {
    let m = glam::DMat3::from_quat(glam::DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize());
    m.transpose().to_cols_array_2d()
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn mat_vec(a: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}

/// Fresh random anisotropic Gaussians with degree-3 colours (TGS's), moved by a random similarity into the grasps'
/// frame and rendered from a camera there (`seen_from` its eye), equal the untouched Gaussians rendered through
/// that camera moved into TGS's frame instead (w2c·similarity, divided by the scale: the same pinhole image),
/// which needs no SH rotation. The two differ only by f32 rounding (the blend's cut-offs may flip on a few
/// pixels: a bound of 0.01 per channel, mean 1e-4). The naive move that keeps the SH coefficients as they are is
/// visibly different, so the check sees a missing rotation of the colours' directions; so is the degree-0 part
/// alone, so the colours' view dependence is exercised.
#[test]
fn frame_gaussians_render_as_the_camera_moved_into_tgs_frame() {
    let mut rng = tg_gpu::rng::Rng::fresh("frame_gaussians");
    let n = 300;
    let tgs = Gaussians {
        means: (0..n)
            .map(|_| std::array::from_fn(|_| rng.range(-0.4, 0.4)))
            .collect(),
        scales: (0..n)
            .map(|_| std::array::from_fn(|_| rng.range(0.01, 0.07)))
            .collect(),
        rotations: (0..n)
            .map(|_| std::array::from_fn(|_| rng.normal()))
            .collect(),
        opacities: (0..n).map(|_| rng.range(0.3, 0.9)).collect(),
        sh: rng.vec_normal(n * 16 * 3, 0.4),
        sh_degree: 3,
    };
    let q: [f64; 4] = std::array::from_fn(|_| rng.normal() as f64);
    let r = quat_mat(q);
    let scale = 1.4;
    let translation = [0.1, -0.15, 2.2];
    let fg = FrameGaussians {
        tgs: tgs.clone(),
        rotation: r,
        scale,
        translation,
    };
    // The camera in the grasps' frame: a small tilt, its centre off the origin.
    let rc = quat_mat([1.0, 0.08, -0.05, 0.03]);
    let eye = [0.05, 0.02, -0.1];
    let tc = mat_vec(&rc, eye).map(|v| -v);
    let f32m = |m: [[f64; 3]; 3]| m.map(|row| row.map(|v| v as f32));
    let cam = Camera {
        width: 160,
        height: 120,
        fx: 150.0,
        fy: 150.0,
        cx: 80.0,
        cy: 60.0,
        rot: f32m(rc),
        trans: tc.map(|v| v as f32),
    };
    let moved = fg.seen_from(eye);
    assert_eq!(moved.sh_degree, 0);
    let opts = RenderOptions::default();
    let a = render_cpu(&moved, &cam, &opts).unwrap();
    // p_cam = Rc·(s·R·p + t) + tc, divided by s: rot Rc·R, trans (Rc·t + tc)/s.
    let rt = mat_vec(&rc, translation);
    let cam_tgs = Camera {
        rot: f32m(mat_mul(&rc, &r)),
        trans: std::array::from_fn(|i| ((rt[i] + tc[i]) / scale) as f32),
        ..cam.clone()
    };
    let b = render_cpu(&tgs, &cam_tgs, &opts).unwrap();
    let diff = |x: &[f32], y: &[f32]| {
        let d: Vec<f32> = x.iter().zip(y).map(|(p, q)| (p - q).abs()).collect();
        (
            d.iter().copied().fold(0f32, f32::max),
            d.iter().sum::<f32>() / d.len() as f32,
        )
    };
    let covered = b.alpha.iter().filter(|&&v| v > 0.5).count();
    assert!(covered > 2000, "the Gaussians cover {covered} pixels");
    let (worst, mean) = diff(&a.rgb, &b.rgb);
    eprintln!(
        "moved vs camera moved: max {worst:.2e}, mean {mean:.2e} over {covered} covered pixels"
    );
    assert!(worst < 0.01 && mean < 1e-4, "max {worst}, mean {mean}");
    let (worst_a, _) = diff(&a.alpha, &b.alpha);
    assert!(worst_a < 0.01, "alpha off by {worst_a}");
    // The naive move (positions and shapes, SH as decoded) and the DC colour alone are both wrong here.
    let naive = Gaussians {
        sh: tgs.sh.clone(),
        sh_degree: 3,
        ..moved.clone()
    };
    let dc_only = Gaussians {
        sh: (0..n)
            .flat_map(|i| tgs.sh[i * 48..i * 48 + 3].to_vec())
            .collect(),
        sh_degree: 0,
        ..moved.clone()
    };
    for (what, g) in [("naive", naive), ("dc only", dc_only)] {
        let c = render_cpu(&g, &cam, &opts).unwrap();
        let (_, m) = diff(&c.rgb, &b.rgb);
        eprintln!("{what}: mean {m:.2e}");
        assert!(m > 100.0 * mean.max(1e-6), "{what}: mean {m}");
    }
    // The map itself: a centre lands at s·R·p + t.
    let p = tgs.means[7].map(f64::from);
    let want: [f64; 3] = std::array::from_fn(|i| scale * mat_vec(&r, p)[i] + translation[i]);
    let got = moved.means[7].map(f64::from);
    assert!(norm(sub(got, want)) < 1e-5, "{got:?} vs {want:?}");
}

/// The depth test of the grippers over a rendered view: a gripper straddling a 10 cm square of points at 0.6 m
/// (`render_views`, the cloud's splats), its baseline tilted towards the camera, so one finger passes 3.2 cm in
/// front of the square and the other 3.2 cm behind it (the slack is a tenth of the square's radius, about
/// 6 mm): over the square the front finger is drawn in the best rank's green, the back one is hidden (the
/// splats' grey shows); off the square both are drawn.
#[test]
fn grippers_behind_the_surface_are_hidden() {
    let cloud: Vec<f32> = (0..51 * 51)
        .flat_map(|i| {
            [
                (i % 51) as f32 * 0.002 - 0.05,
                (i / 51) as f32 * 0.002 - 0.05,
                0.6,
            ]
        })
        .collect();
    // Columns: baseline b, approach × baseline, approach a (the grasps' convention); base at (−0.13, 0, 0.6).
    let (b, a) = ([0.0, 0.6, 0.8], [1.0, 0.0, 0.0]);
    let ab = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let base = [-0.13, 0.0, 0.6];
    let pose: [[f64; 4]; 4] = [
        [b[0], ab[0], a[0], base[0]],
        [b[1], ab[1], a[1], base[1]],
        [b[2], ab[2], a[2], base[2]],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let q = 0.04;
    let grasp = tg_gpu::pipeline::cloud::Grasp {
        sample: 0,
        input_row: 0,
        score: 1.0,
        confidence: 1.0,
        logit: 0.0,
        width: 2.0 * q as f32,
        signed_width: 2.0 * q as f32,
        pose,
        contact: [0.03, 0.03, 0.6],
        approach: [1.0, 0.0, 0.0],
        baseline: [0.0, 0.6, 0.8],
        fallback: None,
    };
    let grasps = [grasp];
    let objects = [Object3d {
        segment: None,
        cloud: &cloud,
        grasps: &grasps,
        gaussians: None,
    }];
    let hand = HandModel::panda();
    let centre = [0.0, 0.0, 0.6];
    let cam = Pinhole {
        intrinsics: k(),
        cam_to_world: None,
    };
    let vs = views(
        &cam,
        640,
        480,
        centre,
        scene_radius(&objects, centre, &hand),
        [0.0, -1.0, 0.0],
        None,
    )
    .unwrap();
    let img = image::load_from_memory(&render_views(&objects, &vs, &hand).unwrap()[0])
        .unwrap()
        .to_rgb8();
    let v = &vs[0];
    let green = [40u8, 200, 40];
    let finger = |sign: f64, x: f64| [x, base[1] + sign * q * b[1], base[2] + sign * q * b[2]];
    for i in 0..=40 {
        // Over the square (x from −0.045 to −0.025) and off it (x from −0.07 to −0.055).
        let over = -0.045 + 0.02 * i as f64 / 40.0;
        let off = -0.07 + 0.015 * i as f64 / 40.0;
        for (sign, x, drawn) in [
            (-1.0, over, true),
            (1.0, over, false),
            (1.0, off, true),
            (-1.0, off, true),
        ] {
            let (px, _) = v.camera.project(finger(sign, x));
            let c = img.get_pixel(px[0].round() as u32, px[1].round() as u32).0;
            if drawn {
                assert_eq!(c, green, "finger {sign} at x = {x}: {c:?}");
            } else {
                assert_ne!(c, green, "finger {sign} at x = {x} behind the square drawn");
                assert!(
                    c.iter().max().unwrap() - c.iter().min().unwrap() < 40,
                    "{c:?} is no splat grey"
                );
            }
        }
    }
}
