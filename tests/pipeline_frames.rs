//! Pipeline geometry on known geometry (CPU only): the preprocess crop box on synthetic images, the TGS → camera →
//! world map against an independent analytic truth (default intrinsics) and its stated exactness elsewhere, every
//! scale source on a box of known size with a depth image ray-cast from its true metric pose (10 % outlier depth
//! pixels, a background wall under a dilated mask), and every bad input.

mod common;

use std::path::PathBuf;

use common::Rng;
use tg_gpu::io::depth::{DepthImage, Intrinsics};
use tg_gpu::models::tgs::camera::CondCamera;
use tg_gpu::models::tgs::image::{Rgba8, COND_SIZE};
use tg_gpu::pipeline::frames::{
    camera_to_world, camera_to_world_flat, cond_focal, cond_project, cond_unproject,
    default_intrinsics, fit_scale, largest_extent, FrameMap, Mat3, Mat4, Rigid, ScaleSource, Vec3,
};
use tg_gpu::pipeline::preprocess::{preprocess, CropBox, Mask, MaskSource};

// ------------------------------------------------------------------ helpers

fn dist(a: Vec3, b: Vec3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

fn transpose(a: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [a[0][i], a[1][i], a[2][i]])
}

/// Rotation about a unit axis (Rodrigues).
fn rot(axis: Vec3, ang: f64) -> Mat3 {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|v| v / n);
    let (s, c) = ang.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

fn pose(r: &Mat3, t: Vec3) -> Mat4 {
    [
        [r[0][0], r[0][1], r[0][2], t[0]],
        [r[1][0], r[1][1], r[1][2], t[1]],
        [r[2][0], r[2][1], r[2][2], t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn max_mat_diff(a: &Mat4, b: &Mat4) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// A box in the TGS frame: centre, rotation (columns = box axes), half extents.
struct BoxT {
    c: Vec3,
    r: Mat3,
    h: Vec3,
}

fn tgs_box() -> BoxT {
    BoxT {
        c: [0.03, -0.02, 0.01],
        r: mat_mul(&rot([0.0, 0.0, 1.0], 0.6), &rot([1.0, 0.0, 0.0], 0.25)),
        h: [0.32, 0.22, 0.16],
    }
}

/// Points on the six faces of the box (a regular grid per face), TGS frame.
fn box_points(b: &BoxT, per_edge: usize) -> Vec<Vec3> {
    let mut out = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..per_edge {
                for j in 0..per_edge {
                    let mut l = [0.0; 3];
                    l[axis] = sign * b.h[axis];
                    l[u] = b.h[u] * (2.0 * (i as f64 + 0.5) / per_edge as f64 - 1.0);
                    l[v] = b.h[v] * (2.0 * (j as f64 + 0.5) / per_edge as f64 - 1.0);
                    let w = mat_vec(&b.r, l);
                    out.push([w[0] + b.c[0], w[1] + b.c[1], w[2] + b.c[2]]);
                }
            }
        }
    }
    out
}

fn flat(pts: &[Vec3]) -> Vec<f32> {
    pts.iter().flat_map(|p| p.map(|v| v as f32)).collect()
}

/// Ray-cast depth (metres) of the box's true metric pose (TGS box through `truth`, a similarity) at every pixel
/// centre, plus the hit mask; background = a wall at `wall` metres.
fn render_depth(
    b: &BoxT,
    truth: &dyn Fn(Vec3) -> Vec3,
    sigma: f64,
    k: &Intrinsics,
    w: usize,
    h: usize,
    wall: f64,
) -> (Vec<f32>, Vec<bool>) {
    // metric box: centre, axes (mapped unit axes), half extents
    let c = truth(b.c);
    let axes: Vec<Vec3> = (0..3)
        .map(|a| {
            let e = [b.r[0][a], b.r[1][a], b.r[2][a]];
            let p = truth([b.c[0] + e[0], b.c[1] + e[1], b.c[2] + e[2]]);
            [p[0] - c[0], p[1] - c[1], p[2] - c[2]].map(|v| v / sigma)
        })
        .collect();
    let hm = b.h.map(|v| v * sigma);
    let mut depth = vec![wall as f32; w * h];
    let mut hit = vec![false; w * h];
    for r in 0..h {
        for col in 0..w {
            let d = [(col as f64 - k.cx) / k.fx, (r as f64 - k.cy) / k.fy, 1.0];
            let (mut tn, mut tf) = (f64::MIN, f64::MAX);
            for a in 0..3 {
                let o = -(axes[a][0] * c[0] + axes[a][1] * c[1] + axes[a][2] * c[2]);
                let dd = axes[a][0] * d[0] + axes[a][1] * d[1] + axes[a][2] * d[2];
                let (t1, t2) = ((-hm[a] - o) / dd, (hm[a] - o) / dd);
                tn = tn.max(t1.min(t2));
                tf = tf.min(t1.max(t2));
            }
            if tn <= tf && tn > 0.0 {
                depth[r * w + col] = tn as f32; // d.z = 1, so the ray parameter is the depth
                hit[r * w + col] = true;
            }
        }
    }
    (depth, hit)
}

fn dilate(m: &[bool], w: usize, h: usize, r: isize) -> Vec<bool> {
    let mut out = vec![false; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            if m[(y * w as isize + x) as usize] {
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (xx, yy) = (x + dx, y + dy);
                        if xx >= 0 && yy >= 0 && xx < w as isize && yy < h as isize {
                            out[(yy * w as isize + xx) as usize] = true;
                        }
                    }
                }
            }
        }
    }
    out
}

fn msg<T: std::fmt::Debug>(r: tg_gpu::Result<T>) -> String {
    r.expect_err("expected an error").to_string()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_pipeline_frames_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

const W: usize = 640;
const H: usize = 480;

fn cam() -> CondCamera {
    CondCamera::default()
}

// ------------------------------------------------------------------ TGS → camera map

/// With the default intrinsics the real camera is the TGS camera scaled: check against the spec's C_cv written out
/// here (camera x = world +y, y = world −z, z = world −x, centre (d, 0, 0)), and the pixel correspondence.
#[test]
fn default_intrinsics_map_is_the_scaled_condition_camera() {
    let crop = CropBox {
        x0: 170.0,
        y0: -20.0,
        side: 300.0,
        width: W,
        height: H,
    };
    let k = default_intrinsics(&crop, &cam());
    let f_t = 126.0 / 20f64.to_radians().tan();
    assert!((k.fx - f_t * 300.0 / 252.0).abs() < 1e-9 && k.fx == k.fy);
    assert_eq!((k.cx, k.cy), (170.0 + 150.0 - 0.5, -20.0 + 150.0 - 0.5));
    let (sigma, delta) = (0.23, 0.04);
    let map = FrameMap::new(&crop, &k, &cam())
        .unwrap()
        .with_scale(sigma, delta)
        .unwrap();
    assert!(
        (map.distance_per_scale - 1.9).abs() < 1e-9,
        "{}",
        map.distance_per_scale
    );
    assert!(map.plane_error_px < 1e-9, "{}", map.plane_error_px);
    let d = 1.9;
    let truth = |p: Vec3| [sigma * p[1], -sigma * p[2], sigma * (d - p[0]) + delta];
    let mut rng = Rng::fresh("default-intrinsics map");
    let (mut e_pos, mut e_px): (f64, f64) = (0.0, 0.0);
    for _ in 0..500 {
        let p = [0, 1, 2].map(|_| rng.range(-0.6, 0.6) as f64);
        let q = map.apply(p);
        e_pos = e_pos.max(dist(q, truth(p)));
        // with offset 0 the pixel correspondence is exact at every point
        let m0 = map.with_scale(sigma, 0.0).unwrap();
        let pt = cond_project(&cam(), p).unwrap();
        let want = crop.cond_to_original(pt);
        let got = m0.project(m0.apply(p)).unwrap();
        e_px = e_px.max((got[0] - want[0]).hypot(got[1] - want[1]));
        let back = map.inverse_apply(q);
        assert!(dist(back, p) < 1e-12);
    }
    eprintln!("default intrinsics: max |q − truth| {e_pos:.2e} m, max pixel error {e_px:.2e} px");
    assert!(e_pos < 1e-12 && e_px < 1e-9);
    // origin at depth scale·d_t (+ offset) on the crop centre's ray, which is the optical axis here
    let o = map.apply([0.0; 3]);
    assert!(dist(o, [0.0, 0.0, sigma * d + delta]) < 1e-12);
}

fn custom_setup() -> (CropBox, Intrinsics) {
    (
        CropBox {
            x0: 380.0,
            y0: 60.0,
            side: 180.0,
            width: W,
            height: H,
        },
        Intrinsics {
            fx: 600.0,
            fy: 570.0,
            cx: 330.2,
            cy: 231.7,
        },
    )
}

/// Off-centre crop, fx ≠ fy: the optical axis is exact, object-plane points within the stated bound, the map is a
/// similarity (orthonormal R, det +1), and the inverse and pose maps round-trip.
#[test]
fn custom_intrinsics_axis_exact_plane_within_bound() {
    let (crop, k) = custom_setup();
    let base = FrameMap::new(&crop, &k, &cam()).unwrap();
    let map = base.with_scale(0.31, -0.02).unwrap();
    let r = &map.r;
    let rtr = mat_mul(&transpose(r), r);
    for (i, row) in rtr.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            assert!((v - (i == j) as u8 as f64).abs() < 1e-12);
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    assert!((det - 1.0).abs() < 1e-12);
    let centre = crop.centre();
    // TGS optical axis: the points (x, 0, 0) for any x; they land on the crop centre's ray, any scale or offset
    let mut e_axis: f64 = 0.0;
    for x in [-0.8, -0.3, 0.0, 0.4, 1.2] {
        let u = map.project(map.apply([x, 0.0, 0.0])).unwrap();
        e_axis = e_axis.max((u[0] - centre[0]).hypot(u[1] - centre[1]));
    }
    // object plane, scale-only map: within plane_error_px; the bound is what a grid finer than the one used
    // inside finds (to 1 %)
    let m0 = base.with_scale(0.31, 0.0).unwrap();
    let mut e_plane: f64 = 0.0;
    let mut e_inner: f64 = 0.0;
    for i in 0..=60 {
        for j in 0..=60 {
            let p = [252.0 * j as f64 / 60.0, 252.0 * i as f64 / 60.0];
            let x = cond_unproject(&cam(), p, 1.9);
            let u = m0.project(m0.apply(x)).unwrap();
            let want = crop.cond_to_original(p);
            let e = (u[0] - want[0]).hypot(u[1] - want[1]);
            e_plane = e_plane.max(e);
            // the object occupies the central 75 %
            if (31.5..=220.5).contains(&p[0]) && (31.5..=220.5).contains(&p[1]) {
                e_inner = e_inner.max(e);
            }
        }
    }
    eprintln!(
        "custom intrinsics: axis error {e_axis:.2e} px; object-plane ray error max {e_plane:.3} px over the crop \
         ({:.2} % of its side), {e_inner:.3} px over the central 75 %; stated bound {:.3} px; d_eff {:.4} \
         (f_r {:.2} cond px)",
        100.0 * e_plane / crop.side,
        map.plane_error_px,
        map.distance_per_scale,
        map.cond_focal_real
    );
    assert!(e_axis < 1e-9);
    assert!(e_plane <= map.plane_error_px * 1.01 + 1e-9);
    // The similarity cannot undo the oblique crop's keystone and anisotropy: for this crop, about 15° off the
    // principal point and 17° wide, that is 10.8 px at the square's corners (6 % of its side) and 6.5 px within the
    // object's central 75 %. Pin it so a change in the geometry shows.
    assert!(map.plane_error_px < 0.065 * crop.side && e_inner < 0.04 * crop.side);
    // Warped into the virtual camera (`CondView::Warp`) the same crop has no keystone or anisotropy left: the same
    // map, with the condition pixels through `FrameMap::homography`.
    let warped =
        FrameMap::new_with(&crop, &k, &cam(), tg_gpu::pipeline::frames::CondView::Warp).unwrap();
    eprintln!(
        "the same crop warped: object-plane ray error {:.1e} px (cropped {:.2} px)",
        warped.plane_error_px, map.plane_error_px
    );
    assert!(
        warped.plane_error_px < 1e-9
            && (warped.distance_per_scale - map.distance_per_scale).abs() < 1e-12
    );
    // a crop centred on the principal point with fx ≠ fy: only the anisotropy (fy/fx = 0.95) is left
    let centred = CropBox {
        x0: k.cx + 0.5 - 90.0,
        y0: k.cy + 0.5 - 90.0,
        ..crop
    };
    let mc = FrameMap::new(&centred, &k, &cam()).unwrap();
    eprintln!(
        "centred crop, fy/fx 0.95: object-plane ray error {:.3} px",
        mc.plane_error_px
    );
    assert!(mc.plane_error_px < 0.02 * crop.side);
    let ks = Intrinsics { fy: k.fx, ..k };
    let ms = FrameMap::new(&centred, &ks, &cam()).unwrap();
    assert!(ms.plane_error_px < 1e-9, "{}", ms.plane_error_px);
    // d_eff = d_t·f_r/f_t, f_r ≈ the crop's focal in condition pixels (≈ √(fx·fy)·252/side, times 1/cos θ to
    // 1/cos²θ for the tilt: +3.5 % to +7 % at 15°)
    let f_r_naive = (k.fx * k.fy).sqrt() * 252.0 / crop.side;
    assert!((1.0..1.08).contains(&(map.cond_focal_real / f_r_naive)));
    assert!(
        (map.distance_per_scale - 1.9 * map.cond_focal_real / cond_focal(&cam())).abs() < 1e-12
    );
    // origin at distance scale·d_eff + offset along the axis
    let o = map.apply([0.0; 3]);
    let want = map.axis.map(|v| v * (0.31 * map.distance_per_scale - 0.02));
    assert!(dist(o, want) < 1e-12);
    // inverse and poses
    let mut rng = Rng::fresh("custom map round trips");
    for _ in 0..100 {
        let p = [0, 1, 2].map(|_| rng.range(-1.0, 1.0) as f64);
        assert!(dist(map.inverse_apply(map.apply(p)), p) < 1e-12);
        let g = pose(
            &rot(
                [rng.range(-1.0, 1.0) as f64, 0.3, 1.0],
                rng.range(-3.0, 3.0) as f64,
            ),
            p,
        );
        let gc = map.apply_pose(&g);
        // rotation R·Rg, translation = the mapped position (the gripper is not scaled)
        let want_r = mat_mul(&map.r, &[0, 1, 2].map(|i| [g[i][0], g[i][1], g[i][2]]));
        for i in 0..3 {
            for j in 0..3 {
                assert!((gc[i][j] - want_r[i][j]).abs() < 1e-12);
            }
        }
        assert!(dist([gc[0][3], gc[1][3], gc[2][3]], map.apply(p)) < 1e-12);
        assert!(max_mat_diff(&map.inverse_pose(&gc), &g) < 1e-12);
    }
}

// ------------------------------------------------------------------ scale sources on a known box

struct Scene {
    map: FrameMap,
    truth_sigma: f64,
    truth_delta: f64,
    pts: Vec<Vec3>,
    depth: DepthImage<'static>,
    mask: Vec<bool>,
}

fn scene(
    crop: &CropBox,
    k: &Intrinsics,
    sigma: f64,
    delta: f64,
    noise_m: f64,
    rng: &mut Rng,
) -> Scene {
    let base = FrameMap::new(crop, k, &cam()).unwrap();
    let truth_map = base.with_scale(sigma, delta).unwrap();
    let b = tgs_box();
    let pts = box_points(&b, 40);
    let truth = |p: Vec3| truth_map.apply(p);
    let wall = sigma * base.distance_per_scale + delta + 0.5;
    let (mut depth, hit) = render_depth(&b, &truth, sigma, k, W, H, wall);
    // a segmentation 2 px too generous: background wall pixels under the mask
    let mask = dilate(&hit, W, H, 2);
    // sensor noise (Gaussian, `noise_m` standard deviation) on every pixel
    if noise_m > 0.0 {
        depth
            .iter_mut()
            .for_each(|z| *z += (noise_m * rng.normal() as f64) as f32);
    }
    // exactly 10 % of the masked pixels (partial Fisher–Yates) get arbitrary depths, some invalid
    let mut masked: Vec<usize> = (0..W * H).filter(|&i| mask[i]).collect();
    let n_out = masked.len() / 10;
    for j in 0..n_out {
        let pick = j + rng.below(masked.len() - j);
        masked.swap(j, pick);
        let i = masked[j];
        depth[i] = match rng.below(10) {
            0 => f32::NAN,
            1 => 0.0,
            _ => rng.range(0.05, 3.0),
        };
    }
    eprintln!(
        "scene: {} box points, {} masked pixels ({} hit the box), {n_out} outlier depth pixels",
        pts.len(),
        masked.len(),
        hit.iter().filter(|&&h| h).count()
    );
    Scene {
        map: base,
        truth_sigma: sigma,
        truth_delta: delta,
        pts,
        depth: DepthImage {
            width: W,
            height: H,
            metres: depth.into(),
        },
        mask,
    }
}

/// Max distance between the fitted map's and the true map's images of the box points, camera and world frames.
fn check_landing(
    s: &Scene,
    fitted: &FrameMap,
    t_true: &FrameMap,
    world: &Rigid,
    what: &str,
    bound: f64,
) -> (f64, f64) {
    let (mut ec, mut ew): (f64, f64) = (0.0, 0.0);
    for &p in &s.pts {
        let (a, b) = (fitted.apply(p), t_true.apply(p));
        ec = ec.max(dist(a, b));
        ew = ew.max(dist(world.apply(a), world.apply(b)));
    }
    // a grasp pose on the box (contact at a face point): the pose lands with the same rigid motion
    let g = pose(&rot([0.2, 1.0, -0.4], 1.1), s.pts[17]);
    let gw = world.apply_pose(&fitted.apply_pose(&g));
    let gt = world.apply_pose(&t_true.apply_pose(&g));
    let eg = dist(
        [gw[0][3], gw[1][3], gw[2][3]],
        [gt[0][3], gt[1][3], gt[2][3]],
    );
    eprintln!(
        "{what}: scale {:.6} (true {:.6}), offset {:+.5} m (true {:+.5}); max error camera {:.3} mm, world {:.3} mm, \
         grasp contact {:.3} mm",
        fitted.scale,
        t_true.scale,
        fitted.offset,
        t_true.offset,
        ec * 1e3,
        ew * 1e3,
        eg * 1e3
    );
    assert!(
        ec < bound && ew < bound && eg < bound,
        "{what}: {ec} {ew} {eg}"
    );
    (ec, ew)
}

fn world_pose() -> Rigid {
    // camera looking down at a table, 0.8 m up: a rigid camera-to-world
    let r = mat_mul(&rot([0.0, 0.0, 1.0], 0.7), &rot([1.0, 0.0, 0.0], -2.2));
    camera_to_world(pose(&r, [0.4, -0.25, 0.8])).unwrap()
}

fn all_sources(crop: &CropBox, k: &Intrinsics, label: &str) {
    let mut rng = Rng::fresh(label);
    let world = world_pose();
    // Depth with 0.5 mm Gaussian sensor noise too. The box's seen relief (about ±5 cm at 0.4–1 m) separates scale
    // from offset only weakly, and noise biases the fit along that trade-off (scale low, offset long). Measured
    // over 12 seeds: default intrinsics (box at 0.4 m) 0.7–1.6 mm, custom (box at 1 m) 0.01–0.2 mm; with 1 mm noise
    // the default case reaches 1.6–2.8 mm. Hence 2.5 mm here; the noiseless case below holds the 2 mm.
    let s = scene(crop, k, 0.21, 0.035, 0.5e-3, &mut rng);
    let truth = s.map.with_scale(s.truth_sigma, s.truth_delta).unwrap();
    let src = ScaleSource::Depth {
        depth: &s.depth,
        mask: &s.mask,
    };
    let fit = fit_scale(&s.map, &flat(&s.pts), &src).unwrap();
    eprintln!("{label} noisy depth fit: {:?}", fit.depth.as_ref().unwrap());
    check_landing(
        &s,
        &fit.map,
        &truth,
        &world,
        &format!("{label} depth, 0.5 mm noise"),
        2.5e-3,
    );
    // depth: scale and an offset along the ray
    let s = scene(crop, k, 0.21, 0.035, 0.0, &mut rng);
    let truth = s.map.with_scale(s.truth_sigma, s.truth_delta).unwrap();
    let cloud = flat(&s.pts);
    let fit = fit_scale(
        &s.map,
        &cloud,
        &ScaleSource::Depth {
            depth: &s.depth,
            mask: &s.mask,
        },
    )
    .unwrap();
    assert_eq!(fit.source, "depth");
    assert!(!fit.nominal);
    eprintln!("{label} depth fit: {:?}", fit.depth.as_ref().unwrap());
    assert!(fit.depth.as_ref().unwrap().offset_fitted);
    check_landing(
        &s,
        &fit.map,
        &truth,
        &world,
        &format!("{label} depth"),
        2e-3,
    );
    // scale and offset each within 2 mm (the scale as the shift it causes at the object's distance)
    assert!((fit.map.offset - s.truth_delta).abs() < 2e-3);
    assert!((fit.map.scale - s.truth_sigma).abs() * s.map.distance_per_scale < 2e-3);

    // camera distance and object size: the true pose has no offset (D = scale·d_eff)
    let truth0 = s.map.with_scale(s.truth_sigma, 0.0).unwrap();
    let d_real = dist(truth0.apply([0.0; 3]), [0.0; 3]);
    let fit = fit_scale(&s.map, &cloud, &ScaleSource::CameraDistance(d_real)).unwrap();
    assert_eq!(fit.source, "camera-distance");
    check_landing(
        &s,
        &fit.map,
        &truth0,
        &world,
        &format!("{label} camera distance"),
        2e-3,
    );

    let size = s.truth_sigma * largest_extent(&s.pts);
    let fit = fit_scale(&s.map, &cloud, &ScaleSource::ObjectSize(size)).unwrap();
    assert_eq!(fit.source, "object-size");
    check_landing(
        &s,
        &fit.map,
        &truth0,
        &world,
        &format!("{label} object size"),
        2e-3,
    );

    let fit = fit_scale(&s.map, &cloud, &ScaleSource::Nominal).unwrap();
    assert!(fit.nominal && fit.map.scale == 1.0 && fit.source == "nominal");
    check_landing(
        &s,
        &fit.map,
        &s.map,
        &world,
        &format!("{label} nominal"),
        2e-3,
    );
}

#[test]
fn every_scale_source_default_intrinsics() {
    let crop = CropBox {
        x0: 250.0,
        y0: 110.0,
        side: 260.0,
        width: W,
        height: H,
    };
    let k = default_intrinsics(&crop, &cam());
    all_sources(&crop, &k, "default intrinsics");
    // the brief's rule holds exactly here: camera distance d → scale d/d_t
    let map = FrameMap::new(&crop, &k, &cam()).unwrap();
    let fit = fit_scale(&map, &[0.1, 0.2, 0.3], &ScaleSource::CameraDistance(0.57)).unwrap();
    assert!((fit.map.scale - 0.57 / 1.9).abs() < 1e-12);
}

#[test]
fn every_scale_source_custom_intrinsics() {
    let (crop, k) = custom_setup();
    all_sources(&crop, &k, "custom intrinsics");
}

/// Depth fit when the seen part is one plane facing the camera: no relief, so the offset is not separable and is
/// fixed at 0; the scale still lands the points.
#[test]
fn depth_fit_without_relief_falls_back_to_scale_only() {
    let crop = CropBox {
        x0: 250.0,
        y0: 110.0,
        side: 260.0,
        width: W,
        height: H,
    };
    let k = default_intrinsics(&crop, &cam());
    let map = FrameMap::new(&crop, &k, &cam()).unwrap();
    // a flat square facing the TGS camera (x = 0 plane in the TGS frame)
    let mut pts = Vec::new();
    for i in 0..60 {
        for j in 0..60 {
            pts.push([
                0.0,
                -0.3 + 0.6 * i as f64 / 59.0,
                -0.3 + 0.6 * j as f64 / 59.0,
            ]);
        }
    }
    let truth = map.with_scale(0.4, 0.0).unwrap();
    let z = truth.apply([0.0; 3])[2];
    let mut depth = vec![0f32; W * H];
    let mut mask = vec![false; W * H];
    for &p in &pts {
        let u = truth.project(truth.apply(p)).unwrap();
        let i = u[1] as usize * W + u[0] as usize;
        depth[i] = z as f32;
        mask[i] = true;
    }
    let mask = dilate(&mask, W, H, 1);
    for i in 0..W * H {
        if mask[i] {
            depth[i] = z as f32;
        }
    }
    let d = DepthImage {
        width: W,
        height: H,
        metres: depth.into(),
    };
    let fit = fit_scale(
        &map,
        &flat(&pts),
        &ScaleSource::Depth {
            depth: &d,
            mask: &mask,
        },
    )
    .unwrap();
    let st = fit.depth.unwrap();
    eprintln!("flat target: scale {} (true 0.4), {st:?}", fit.map.scale);
    assert!(!st.offset_fitted);
    assert!((fit.map.scale - 0.4).abs() * 1.9 < 1e-4);
}

// ------------------------------------------------------------------ preprocess

fn synthetic(
    w: usize,
    h: usize,
    obj: (usize, usize, usize, usize),
    dot: (usize, usize, usize),
) -> (Rgba8, Vec<bool>) {
    let (ox, oy, ow, oh) = obj;
    let mut data = vec![0u8; w * h * 4];
    let mut mask = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let inside = x >= ox && x < ox + ow && y >= oy && y < oy + oh;
            // the object is an ellipse touching its box on all four sides: the mask's bbox is exactly obj
            let (ex, ey) = (
                (x as f64 + 0.5 - (ox as f64 + ow as f64 / 2.0)) / (ow as f64 / 2.0),
                (y as f64 + 0.5 - (oy as f64 + oh as f64 / 2.0)) / (oh as f64 / 2.0),
            );
            let on = inside && (ex * ex + ey * ey <= 1.0 || ex.abs() < 0.2 || ey.abs() < 0.2);
            mask[i] = on;
            let lit = x >= dot.0 && x < dot.0 + dot.2 && y >= dot.1 && y < dot.1 + dot.2;
            let v = if lit { 250 } else { 60 };
            data[i * 4..i * 4 + 4].copy_from_slice(&[v, v, 90, 255]);
        }
    }
    (
        Rgba8 {
            width: w,
            height: h,
            data,
        },
        mask,
    )
}

/// Centroid of (R − 60) over condition pixels near `around` (condition coords), in condition pixel-edge coordinates.
fn centroid(rgba: &[u8], around: [f64; 2], radius: f64) -> [f64; 2] {
    let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
    for r in 0..COND_SIZE {
        for c in 0..COND_SIZE {
            let (x, y) = (c as f64 + 0.5, r as f64 + 0.5);
            if (x - around[0]).hypot(y - around[1]) > radius {
                continue;
            }
            let wgt = rgba[(r * COND_SIZE + c) * 4] as f64 - 60.0;
            sx += wgt * x;
            sy += wgt * y;
            s += wgt;
        }
    }
    [sx / s, sy / s]
}

fn crop_case(w: usize, h: usize, obj: (usize, usize, usize, usize), dot: (usize, usize, usize)) {
    let (img, m) = synthetic(w, h, obj, dot);
    let mask = Mask::from_bools(w, h, m.clone(), "synthetic").unwrap();
    let pre = preprocess(&img, Some(&mask)).unwrap();
    assert_eq!(pre.mask_source, MaskSource::File);
    assert_eq!(pre.cond_rgba.len(), COND_SIZE * COND_SIZE * 4);
    assert_eq!(pre.mask, m);
    // exact crop: side = floor(max(w, h)/0.75), centred with the official integer offsets
    let (ox, oy, ow, oh) = obj;
    let side = ow.max(oh) * 4 / 3;
    let want = CropBox {
        x0: ox as f64 - (side / 2 - ow / 2) as f64,
        y0: oy as f64 - (side / 2 - oh / 2) as f64,
        side: side as f64,
        width: w,
        height: h,
    };
    assert_eq!(pre.crop, want);
    assert_eq!(side, (ow.max(oh) as f64 / 0.75).floor() as usize);
    // the dot's centroid maps back to the original within 0.5 px
    let truth = [
        dot.0 as f64 + dot.2 as f64 / 2.0,
        dot.1 as f64 + dot.2 as f64 / 2.0,
    ];
    let guess = pre.crop.original_to_cond(truth);
    let radius = (dot.2 as f64 * 252.0 / side as f64 + 6.0).max(8.0);
    let c = centroid(&pre.cond_rgba, guess, radius);
    let back = pre.crop.cond_to_original(c);
    let e = (back[0] - truth[0]).hypot(back[1] - truth[1]);
    eprintln!(
        "crop {:?}: dot centroid maps back {e:.3} px from the truth",
        pre.crop
    );
    assert!(e < 0.5, "{e}");
    // the mask's corners map to the box's edges in condition pixels; outside the mask alpha is 0
    let a = |x: usize, y: usize| pre.cond_rgba[(y * COND_SIZE + x) * 4 + 3];
    assert_eq!(a(1, 1), 0);
    assert_eq!(a(250, 250), 0);
    let cc = pre
        .crop
        .original_to_cond([ox as f64 + ow as f64 / 2.0, oy as f64 + oh as f64 / 2.0]);
    assert_eq!(a(cc[0] as usize, cc[1] as usize), 255);
}

#[test]
fn preprocess_crop_box_upscaled_off_centre_object() {
    // 80×70 object in the upper right of a 400×300 image: square 106, upscaled ×2.38
    crop_case(400, 300, (250, 40, 80, 70), (281, 58, 4));
}

#[test]
fn preprocess_crop_box_downscaled_odd_sizes() {
    // 501×449 object, odd sizes everywhere: square 668, downscaled ×0.377
    crop_case(901, 703, (37, 211, 501, 449), (190, 340, 9));
}

#[test]
fn preprocess_mask_sources() {
    let (mut img, m) = synthetic(200, 150, (30, 20, 60, 90), (50, 50, 3));
    // opaque, no mask: the whole frame, square floor(200/0.75) = 266
    let pre = preprocess(&img, None).unwrap();
    assert_eq!(pre.mask_source, MaskSource::WholeFrame);
    assert_eq!(
        pre.crop,
        CropBox {
            x0: -33.0,
            y0: -58.0,
            side: 266.0,
            width: 200,
            height: 150
        }
    );
    assert!(pre.mask.iter().all(|&b| b));
    // the image's alpha as the mask; the box is that of α > 0 (official), the mask α > 127
    for (i, &on) in m.iter().enumerate() {
        img.data[i * 4 + 3] = if on { 255 } else { 0 };
    }
    img.data[(100 * 200 + 150) * 4 + 3] = 40; // a faint pixel outside: in the box, not in the mask
    let pre = preprocess(&img, None).unwrap();
    assert_eq!(pre.mask_source, MaskSource::Alpha);
    assert!(!pre.mask[100 * 200 + 150]);
    let (bw, bh) = (151 - 30, 110 - 20);
    let side = bw.max(bh) * 4 / 3;
    assert_eq!(pre.crop.side, side as f64);
    assert_eq!(pre.crop.x0, 30.0 - (side / 2 - bw / 2) as f64);
    // a mask file: 8-bit gray, 16-bit gray and RGBA-with-alpha PNGs all read the same mask
    let (w, h) = (200u32, 150u32);
    let gray: Vec<u8> = m.iter().map(|&b| if b { 200 } else { 10 }).collect();
    let p8 = tmp("mask8.png");
    image::save_buffer(&p8, &gray, w, h, image::ColorType::L8).unwrap();
    let g16: Vec<u8> = m
        .iter()
        .flat_map(|&b| (if b { 60000u16 } else { 1000 }).to_ne_bytes())
        .collect();
    let p16 = tmp("mask16.png");
    image::save_buffer(&p16, &g16, w, h, image::ColorType::L16).unwrap();
    let rgba: Vec<u8> = m
        .iter()
        .flat_map(|&b| [0, 0, 0, if b { 255 } else { 0 }])
        .collect();
    let pa = tmp("mask_alpha.png");
    image::save_buffer(&pa, &rgba, w, h, image::ColorType::Rgba8).unwrap();
    for p in [&p8, &p16, &pa] {
        let mk = Mask::from_file(p).unwrap();
        assert_eq!(mk.object, m, "{}", p.display());
        let pre = preprocess(&img, Some(&mk)).unwrap();
        assert_eq!(pre.mask_source, MaskSource::File);
        // the object box is 60×90: side floor(90/0.75)
        assert_eq!(pre.crop.side, 120.0);
    }
}

#[test]
fn preprocess_bad_inputs() {
    let (img, m) = synthetic(200, 150, (30, 20, 60, 90), (50, 50, 3));
    // mask of another size, in memory and from a file
    let small = Mask::from_bools(100, 150, m[..100 * 150].to_vec(), "small").unwrap();
    let e = msg(preprocess(&img, Some(&small)));
    assert!(
        e.contains("mask")
            && e.contains("100×150")
            && e.contains("expected the image's size 200×150"),
        "{e}"
    );
    let p = tmp("mask_small.png");
    image::save_buffer(&p, &vec![255u8; 120 * 80], 120, 80, image::ColorType::L8).unwrap();
    let e = msg(preprocess(&img, Some(&Mask::from_file(&p).unwrap())));
    assert!(
        e.contains("mask_small.png") && e.contains("expected the image's size"),
        "{e}"
    );
    // empty mask
    let empty = Mask::from_bools(200, 150, vec![false; 200 * 150], "empty").unwrap();
    let e = msg(preprocess(&img, Some(&empty)));
    assert!(
        e.contains("mask empty") && e.contains("at least one object pixel"),
        "{e}"
    );
    let pe = tmp("mask_empty.png");
    image::save_buffer(&pe, &vec![127u8; 200 * 150], 200, 150, image::ColorType::L8).unwrap();
    let e = msg(preprocess(&img, Some(&Mask::from_file(&pe).unwrap())));
    assert!(e.contains("mask_empty.png") && e.contains("empty"), "{e}");
    // fully transparent image without a mask
    let mut clear = img.clone();
    clear.data.chunks_mut(4).for_each(|p| p[3] = 0);
    let e = msg(preprocess(&clear, None));
    assert!(
        e.contains("image alpha") && e.contains("fully transparent"),
        "{e}"
    );
    // malformed buffer, wrong bool count, unreadable mask file
    let bad = Rgba8 {
        width: 10,
        height: 10,
        data: vec![0; 12],
    };
    assert!(msg(preprocess(&bad, None)).contains("image"));
    assert!(msg(Mask::from_bools(3, 3, vec![true; 8], "m")).contains("expected 9"));
    let e = msg(Mask::from_file(&tmp("does_not_exist.png")));
    assert!(
        e.contains("does_not_exist.png") && e.contains("cannot read mask"),
        "{e}"
    );
}

// ------------------------------------------------------------------ bad geometry inputs

#[test]
fn frames_bad_inputs() {
    let (crop, k) = custom_setup();
    let c = cam();
    // intrinsics that do not fit the image
    for (bad, want) in [
        (Intrinsics { cx: 700.0, ..k }, "principal point"),
        (Intrinsics { cy: -3.0, ..k }, "principal point"),
        (Intrinsics { fx: 0.0, ..k }, "focal lengths must be > 0"),
        (Intrinsics { fy: -10.0, ..k }, "focal lengths must be > 0"),
        (Intrinsics { fx: f64::NAN, ..k }, "not finite"),
        (
            Intrinsics {
                cx: f64::INFINITY,
                ..k
            },
            "not finite",
        ),
    ] {
        let e = msg(FrameMap::new(&crop, &bad, &c));
        assert!(e.contains("intrinsics") && e.contains(want), "{e}");
    }
    let e = msg(FrameMap::new(&CropBox { side: 0.0, ..crop }, &k, &c));
    assert!(e.contains("crop box") && e.contains("side > 0"), "{e}");
    let e = msg(FrameMap::new(
        &CropBox {
            x0: f64::NAN,
            ..crop
        },
        &k,
        &c,
    ));
    assert!(e.contains("crop box"), "{e}");
    let e = msg(FrameMap::new(
        &crop,
        &k,
        &CondCamera {
            distance: -1.0,
            ..c
        },
    ));
    assert!(e.contains("condition camera"), "{e}");
    let map = FrameMap::new(&crop, &k, &c).unwrap();
    assert!(msg(map.with_scale(f64::NAN, 0.0)).contains("scale"));
    assert!(msg(map.with_scale(0.0, 0.0)).contains("scale"));

    let cloud = flat(&box_points(&tgs_box(), 10));
    // scale sources
    for (src, want) in [
        (ScaleSource::CameraDistance(f64::NAN), "camera distance"),
        (ScaleSource::CameraDistance(-0.5), "camera distance"),
        (ScaleSource::ObjectSize(0.0), "object size"),
        (ScaleSource::ObjectSize(f64::INFINITY), "object size"),
    ] {
        let e = msg(fit_scale(&map, &cloud, &src));
        assert!(e.contains(want) && e.contains("expected"), "{e}");
    }
    let e = msg(fit_scale(
        &map,
        &[0.1, 0.1, 0.1, 0.1, 0.1, 0.1],
        &ScaleSource::ObjectSize(0.2),
    ));
    assert!(e.contains("extent is 0"), "{e}");
    // bad clouds
    let mut nan = cloud.clone();
    nan[7] = f32::NAN;
    let e = msg(fit_scale(&map, &nan, &ScaleSource::Nominal));
    assert!(
        e.contains("reconstructed cloud") && e.contains("point 2") && e.contains("non-finite"),
        "{e}"
    );
    assert!(msg(fit_scale(&map, &[], &ScaleSource::Nominal)).contains("non-empty N×3"));
    assert!(msg(fit_scale(&map, &[1.0, 2.0], &ScaleSource::Nominal)).contains("N×3"));
    // depth of another size
    let mask = vec![true; W * H];
    let d_small = DepthImage {
        width: 320,
        height: 240,
        metres: vec![0.5; 320 * 240].into(),
    };
    let e = msg(fit_scale(
        &map,
        &cloud,
        &ScaleSource::Depth {
            depth: &d_small,
            mask: &mask,
        },
    ));
    assert!(
        e.contains("depth image is 320×240") && e.contains("expected the image's size 640×480"),
        "{e}"
    );
    // no valid depth under the mask: zeros, NaN, or valid depth only outside the mask
    let mut outside = vec![0f32; W * H];
    outside[0] = 0.7;
    let mut m2 = vec![true; W * H];
    m2[0] = false;
    for (metres, m) in [
        (vec![0f32; W * H], &mask),
        (vec![f32::NAN; W * H], &mask),
        (outside, &m2),
    ] {
        let d = DepthImage {
            width: W,
            height: H,
            metres: metres.into(),
        };
        let e = msg(fit_scale(
            &map,
            &cloud,
            &ScaleSource::Depth { depth: &d, mask: m },
        ));
        assert!(
            e.contains("no valid depth pixel") && e.contains("under the object mask"),
            "{e}"
        );
    }
    // mask of another size for the depth fit
    let d_ok = DepthImage {
        width: W,
        height: H,
        metres: vec![0.5; W * H].into(),
    };
    let e = msg(fit_scale(
        &map,
        &cloud,
        &ScaleSource::Depth {
            depth: &d_ok,
            mask: &mask[..100],
        },
    ));
    assert!(e.contains("mask has 100 pixels"), "{e}");
    // valid depth only where the reconstruction does not project
    let mut far = vec![false; W * H];
    far[W * H - 1] = true;
    let e = msg(fit_scale(
        &map,
        &cloud,
        &ScaleSource::Depth {
            depth: &d_ok,
            mask: &far,
        },
    ));
    assert!(
        e.contains("visible reconstruction points fall on valid depth"),
        "{e}"
    );
}

#[test]
fn camera_pose_validation() {
    let r = rot([0.3, -1.0, 0.5], 0.9);
    let good = pose(&r, [0.1, 0.2, 0.3]);
    let t = camera_to_world(good).unwrap();
    assert!(max_mat_diff(&t.matrix(), &good) == 0.0);
    let p = [0.3, -0.2, 0.9];
    assert!(dist(t.inverse().apply(t.apply(p)), p) < 1e-12);
    // flat input, 16 numbers
    let f: Vec<f64> = good.iter().flatten().copied().collect();
    assert_eq!(camera_to_world_flat(&f).unwrap(), t);
    assert!(msg(camera_to_world_flat(&f[..15])).contains("expected 16"));
    // a grasp pose: world = T · cam
    let g = pose(&rot([1.0, 1.0, 0.0], 0.4), [0.0, 0.05, 0.6]);
    let gw = t.apply_pose(&g);
    let want = {
        let mut m = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] = (0..4).map(|k| good[i][k] * g[k][j]).sum();
            }
        }
        m
    };
    assert!(max_mat_diff(&gw, &want) < 1e-12);
    // tiny noise within 1e-4 passes
    let mut near = good;
    near[0][0] += 2e-5;
    assert!(camera_to_world(near).is_ok());
    // rejections, each saying what is wrong
    let mut scaled = good;
    for row in scaled.iter_mut().take(3) {
        for v in row.iter_mut().take(3) {
            *v *= 1.01;
        }
    }
    let mut shear = good;
    shear[0][1] += 0.01;
    let mut reflect = good;
    for row in reflect.iter_mut().take(3) {
        row[2] = -row[2];
    }
    let mut last = good;
    last[3] = [0.0, 0.0, 0.1, 1.0];
    let mut nan = good;
    nan[1][3] = f64::NAN;
    for (m, want) in [
        (scaled, "not orthonormal"),
        (shear, "not orthonormal"),
        ([[0.0; 4]; 4], "last row"),
        (reflect, "determinant"),
        (last, "last row"),
        (nan, "non-finite"),
    ] {
        let e = msg(camera_to_world(m));
        assert!(
            e.contains("camera pose") && e.contains(want) && e.contains("expected"),
            "{e}"
        );
    }
    // all-zero with a proper last row is still not a rotation
    let mut zero = [[0.0; 4]; 4];
    zero[3][3] = 1.0;
    assert!(msg(camera_to_world(zero)).contains("not orthonormal"));
}

// ------------------------------------------------------------------ the perspective-correct crop (issue 18.7)

/// A textured box in a camera's frame: centre, axes (columns), half extents (metres).
struct Solid {
    c: Vec3,
    r: Mat3,
    h: Vec3,
}

/// Ray-cast RGBA8 (straight alpha) of `s`, 4×4 samples per pixel: the pixel-edge point (u, v) looks along
/// `rot · kinv · (u, v, 1)` from the origin. Colour: a smooth 3-D texture of the box-local hit point (period
/// 4 cm, continuous across faces), α the covered fraction.
fn render_solid(s: &Solid, kinv: &Mat3, rot: &Mat3, w: usize, h: usize) -> Rgba8 {
    const N: usize = 4;
    let rt = transpose(&s.r);
    let o = mat_vec(&rt, s.c).map(|v| -v);
    let k = 2.0 * std::f64::consts::PI / 0.04;
    let mut data = vec![0u8; w * h * 4];
    for row in 0..h {
        for col in 0..w {
            let (mut rgb, mut hits) = ([0.0f64; 3], 0);
            for a in 0..N {
                for b in 0..N {
                    let u = col as f64 + (b as f64 + 0.5) / N as f64;
                    let v = row as f64 + (a as f64 + 0.5) / N as f64;
                    let d = mat_vec(&rt, mat_vec(rot, mat_vec(kinv, [u, v, 1.0])));
                    let (mut tn, mut tf) = (f64::MIN, f64::MAX);
                    for ax in 0..3 {
                        let (t1, t2) = ((-s.h[ax] - o[ax]) / d[ax], (s.h[ax] - o[ax]) / d[ax]);
                        tn = tn.max(t1.min(t2));
                        tf = tf.min(t1.max(t2));
                    }
                    if tn <= tf && tn > 0.0 {
                        let l = [0, 1, 2].map(|i| o[i] + tn * d[i]);
                        for (ch, c) in rgb.iter_mut().enumerate() {
                            *c += 128.0
                                + 100.0 * (k * l[ch] + 0.7 * l[(ch + 1) % 3] * k + ch as f64).sin();
                        }
                        hits += 1;
                    }
                }
            }
            if hits > 0 {
                let px = &mut data[(row * w + col) * 4..][..4];
                for ch in 0..3 {
                    px[ch] = (rgb[ch] / hits as f64).round() as u8;
                }
                px[3] = (255.0 * hits as f64 / (N * N) as f64).round() as u8;
            }
        }
    }
    Rgba8 {
        width: w,
        height: h,
        data,
    }
}

/// kinv of a pinhole with pixel-edge principal point (cx, cy): (u, v, 1) ↦ ((u − cx)/fx, (v − cy)/fy, 1).
fn kinv(fx: f64, fy: f64, cx: f64, cy: f64) -> Mat3 {
    [
        [1.0 / fx, 0.0, -cx / fx],
        [0.0, 1.0 / fy, -cy / fy],
        [0.0, 0.0, 1.0],
    ]
}

/// RMS difference of two condition images composited over white (what DINOv2 sees, 0..1), over the pixels
/// where either has any alpha.
fn cond_rms(a: &[u8], b: &[u8]) -> f64 {
    use tg_gpu::models::tgs::image::cond_from_rgba;
    let (ca, cb) = (
        cond_from_rgba(a, 252).unwrap(),
        cond_from_rgba(b, 252).unwrap(),
    );
    let (mut s, mut n) = (0.0, 0usize);
    for i in 0..252 * 252 {
        if ca.mask[i] > 0.0 || cb.mask[i] > 0.0 {
            for c in 0..3 {
                s += (ca.rgb[i * 3 + c] as f64 - cb.rgb[i * 3 + c] as f64).powi(2);
            }
            n += 3;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

/// Issue 18.7: a box rendered centred and rendered off-centre (the same box turned about the camera centre by Q,
/// 24° off the principal point), each through the real camera. The off-centre image warped into its virtual camera
/// (`FrameMap::homography`) must match (a) that virtual camera's own ray-cast view of the box and (b) the centred
/// image warped into the same view (Qᵀ·R_v), to interpolation error; today's crop + resize must not.
///
/// The bound B = 2·e_interp: e_interp is the error of resampling alone, measured by ray-casting the same view at
/// the real camera's sampling density on an axis-aligned grid (so its map to the condition image is a pure scale,
/// no perspective to get wrong) and resizing it through the same warp. A correct homography leaves each warped
/// image within about e_interp of the truth (the real images sample the view 0.95–1.06× as densely, and fy/fx =
/// 0.95), and two of them within 2·e_interp of each other; a geometric error of d pixels adds about |∇I|·d.
#[test]
fn warped_off_centre_box_matches_centred() {
    let k = Intrinsics {
        fx: 600.0,
        fy: 570.0,
        cx: 319.5,
        cy: 239.5,
    };
    let kr = kinv(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5);
    let eye = rot([0.0, 0.0, 1.0], 0.0);
    let centred = Solid {
        c: [0.0, 0.0, 0.6],
        r: rot([1.0, 0.4, 0.2], 0.7),
        h: [0.05, 0.04, 0.03],
    };
    // Q: the optical axis → the ray of pixel (540, 370), then a roll about it (none, and 0.2 rad: the box then
    // shows turned in the virtual view, whose roll is the crop's, so only the same-view comparisons apply).
    for roll in [0.0, 0.2] {
        same_view_after_warp(&k, &kr, &eye, &centred, roll);
    }
}

fn same_view_after_warp(k: &Intrinsics, kr: &Mat3, eye: &Mat3, centred: &Solid, roll: f64) {
    use tg_gpu::ops::warp::Homography;
    use tg_gpu::pipeline::frames::warp_view;
    use tg_gpu::pipeline::preprocess::cut;
    let k = *k;
    let d = [(540.0 - k.cx) / k.fx, (370.0 - k.cy) / k.fy, 1.0];
    let n = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
    let q = mat_mul(&rot(d, roll), &rot([-d[1], d[0], 0.0], (1.0 / n).acos()));
    let off = Solid {
        c: mat_vec(&q, centred.c),
        r: mat_mul(&q, &centred.r),
        h: centred.h,
    };
    let img_c = render_solid(centred, kr, eye, W, H);
    let img_o = render_solid(&off, kr, eye, W, H);
    let (cut_c, cut_o) = (cut(&img_c, None).unwrap(), cut(&img_o, None).unwrap());
    let map_o = warp_view(&cut_o, &img_o, &k, &cam()).unwrap();
    let old_map = FrameMap::new(&cut_o.crop, &k, &cam()).unwrap();
    let (r_o, f_o) = (map_o.virtual_rotation, map_o.cond_focal_real);
    let kv = kinv(f_o, f_o, 126.0, 126.0);
    // (a) the truth: the virtual camera's own view of the off-centre box
    let truth = render_solid(&off, &kv, &r_o, 252, 252).data;
    let warped_o = cut_o
        .clone()
        .warp(&img_o, &map_o.homography())
        .unwrap()
        .cond_rgba;
    // (b) the centred image into the same view: rotation Qᵀ·R_v, H = K·Qᵀ·R_v·K_v⁻¹ written out here
    let r_ref = mat_mul(&transpose(&q), &r_o);
    let kmat = [
        [k.fx, 0.0, k.cx + 0.5],
        [0.0, k.fy, k.cy + 0.5],
        [0.0, 0.0, 1.0],
    ];
    let kv_inv = [
        [1.0 / f_o, 0.0, -126.0 / f_o],
        [0.0, 1.0 / f_o, -126.0 / f_o],
        [0.0, 0.0, 1.0],
    ];
    let h_ref = Homography {
        m: mat_mul(&kmat, &mat_mul(&r_ref, &kv_inv)),
    };
    let warped_c = cut_c.clone().warp(&img_c, &h_ref).unwrap().cond_rgba;
    // resampling alone: the view ray-cast at the real density s on an axis-aligned grid, resized by s
    let s = k.fx / f_o;
    let side = (252.0 * s).ceil() as usize;
    let hi = render_solid(
        &off,
        &kinv(f_o * s, f_o * s, 126.0 * s, 126.0 * s),
        &r_o,
        side,
        side,
    );
    let resized = cut(&hi, None)
        .unwrap()
        .warp(&hi, &Homography::scale_translate([s, s], [0.0, 0.0]))
        .unwrap()
        .cond_rgba;
    let e_interp = cond_rms(&resized, &truth);
    let bound = 2.0 * e_interp;
    // today's crops of both images
    let old_o = cut_o.clone().crop_resize(&img_o).cond_rgba;
    let old_c = cut_c.clone().crop_resize(&img_c).cond_rgba;
    // the pipeline's own view of the centred image (`warp_view` re-centred on its box)
    let map_c = warp_view(&cut_c, &img_c, &k, &cam()).unwrap();
    let own_c = cut_c.warp(&img_c, &map_c.homography()).unwrap().cond_rgba;
    let (e_new, d_new) = (cond_rms(&warped_o, &truth), cond_rms(&warped_o, &warped_c));
    let (e_old, d_old) = (cond_rms(&old_o, &truth), cond_rms(&old_o, &old_c));
    let d_own = cond_rms(&warped_o, &own_c);
    // keystone in condition pixels at the box's corners: each pipeline's pixels against its own virtual camera
    // (the crop's: `FrameMap::new` over the cut's box; the warp's: `warp_view`)
    let (mut ks_old, mut ks_new): (f64, f64) = (0.0, 0.0);
    let hinv = map_o.homography().inverse().unwrap();
    let view = |m: &FrameMap, x: Vec3| {
        let xv = mat_vec(&transpose(&m.virtual_rotation), x);
        let f = m.cond_focal_real;
        [f * xv[0] / xv[2] + 126.0, f * xv[1] / xv[2] + 126.0]
    };
    for corner in 0..8 {
        let l = [0, 1, 2].map(|a| {
            if corner >> a & 1 == 1 {
                off.h[a]
            } else {
                -off.h[a]
            }
        });
        let x = mat_vec(&off.r, l);
        let x = [x[0] + off.c[0], x[1] + off.c[1], x[2] + off.c[2]];
        let u = map_o.project(x).unwrap();
        let (o, w_old) = (cut_o.crop.original_to_cond(u), view(&old_map, x));
        let (nw, w_new) = (hinv.apply(u).unwrap(), view(&map_o, x));
        ks_old = ks_old.max((o[0] - w_old[0]).hypot(o[1] - w_old[1]));
        ks_new = ks_new.max((nw[0] - w_new[0]).hypot(nw[1] - w_new[1]));
    }
    eprintln!(
        "roll {roll}: off-centre crop {:?}, re-centred view's square {:?}: keystone (object-plane ray error over the \
         square) {:.2} px crop → {:.1e} px warp; box corners vs the virtual camera {ks_old:.2} → {ks_new:.1e} \
         condition px",
        cut_o.crop, map_o.crop, old_map.plane_error_px, map_o.plane_error_px
    );
    eprintln!(
        "rms over white (0..1): resampling alone {e_interp:.4} (bound {bound:.4}); warp vs truth {e_new:.4}, warp \
         off-centre vs centred {d_new:.4}; crop vs truth {e_old:.4}, crop off-centre vs centred {d_old:.4}; warp \
         vs the centred image in its own view {d_own:.4}"
    );
    assert!(
        old_map.plane_error_px >= 5.0,
        "the setup must keystone: {}",
        old_map.plane_error_px
    );
    assert!(
        map_o.plane_error_px < 1e-6 && ks_new < 1e-6,
        "{} {ks_new}",
        map_o.plane_error_px
    );
    assert!(
        e_new <= bound && d_new <= bound,
        "warp: {e_new} / {d_new} vs {bound}"
    );
    assert!(
        e_old > bound && d_old > bound,
        "the crop should not agree: {e_old} / {d_old} vs {bound}"
    );
    if roll == 0.0 {
        // Each image in the view the pipeline picks for it (re-centred on its own box in the virtual camera): the
        // same view up to the boxes' pixel quantization (α > 0 covers whole pixels: ≤ 1 px per edge) and the
        // polar fit's roll for fy ≠ fx; measured within the same bound.
        assert!(d_own <= bound, "own views {d_own} vs {bound}");
    }
}
