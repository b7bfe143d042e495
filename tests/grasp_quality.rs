//! Geometric grasp post-processing on synthetic geometry (CPU only): a box standing on a table, sampled on its
//! surface. Known antipodal grasps are accepted and centred between the two faces; grasps through the object,
//! into the table, or wider than the hand are refused; the threshold filters, and the fallbacks (on by default) return failed grasps flagged; the
//! terms rank an antipodal grasp over a skewed one; NMS keeps distinct grasps.

use tg_gpu::geometry::cloud::{local_normals, voxel_downsample};
use tg_gpu::geometry::grasp::{hand_collides, measure_opening, terms, Frame, SceneGeometry};
use tg_gpu::geometry::hand::{HandModel, PANDA};
use tg_gpu::geometry::plane::{fit_plane, Plane};
use tg_gpu::grasp::postprocess::{
    best_variant, combined_score, evaluate_grasp, postprocess_geometry, postprocess_object,
    Fallback, GeoOptions, PostOptions,
};
use tg_gpu::ops::build_grasps::{build_grasps_cpu, GripperParams, GRASP_STRIDE};

/// Surface samples of an axis-aligned box [lo, hi] on a `step` grid (all six faces), plus a table square
/// z = 0 of half size `table` (outside the box footprint). Returns (points, mask).
fn box_scene(lo: [f32; 3], hi: [f32; 3], step: f32, table: f32) -> (Vec<f32>, Vec<bool>) {
    let mut pts = Vec::new();
    let mut mask = Vec::new();
    let n = |a: f32, b: f32| ((b - a) / step).round() as usize;
    for ax in 0..3 {
        let (u, v) = ((ax + 1) % 3, (ax + 2) % 3);
        for side in [lo[ax], hi[ax]] {
            for i in 0..=n(lo[u], hi[u]) {
                for j in 0..=n(lo[v], hi[v]) {
                    let mut p = [0f32; 3];
                    p[ax] = side;
                    p[u] = lo[u] + i as f32 * step;
                    p[v] = lo[v] + j as f32 * step;
                    pts.extend(p);
                    mask.push(true);
                }
            }
        }
    }
    let m = (2.0 * table / 0.004) as usize;
    for i in 0..=m {
        for j in 0..=m {
            let (x, y) = (-table + i as f32 * 0.004, -table + j as f32 * 0.004);
            if x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1] {
                continue;
            }
            pts.extend([x, y, 0.0]);
            mask.push(false);
        }
    }
    (pts, mask)
}

/// (contact, baseline, approach, logit, width head).
type Synth = ([f32; 3], [f32; 3], [f32; 3], f32, f32);

/// Synthetic head outputs → network grasp rows (cgn-pytorch's construction).
fn synth(items: &[Synth]) -> Vec<f32> {
    let mut heads = Vec::new();
    let mut pts = Vec::new();
    for (c, b, a, logit, w) in items {
        heads.extend([*logit, b[0], b[1], b[2], a[0], a[1], a[2], *w]);
        pts.extend(c);
    }
    build_grasps_cpu(&heads, &pts, GripperParams::default())
}

const DOWN: [f32; 3] = [0.0, 0.0, -1.0];
const X: [f32; 3] = [1.0, 0.0, 0.0];
const Y: [f32; 3] = [0.0, 1.0, 0.0];

/// A 4 cm (x) × 10 cm (y) × 6 cm (z) box on the table, sampled every 2 mm.
fn scene() -> SceneGeometry {
    let (p, m) = box_scene([-0.02, -0.05, 0.0], [0.02, 0.05, 0.06], 0.002, 0.2);
    SceneGeometry::new(&p, Some(&m))
}

#[test]
fn support_plane_and_normals() {
    let g = scene();
    let pl = g.plane.expect("the table is found");
    // Fit of exact z = 0 points: normal +z (towards the box) to float precision, offset below 1 µm.
    assert!((pl.n[2] - 1.0).abs() < 1e-5 && pl.d.abs() < 1e-6, "{pl:?}");
    // Table inliers are not obstacle points (the plane stands for them): the obstacles are the box alone.
    assert_eq!(g.target.len(), g.obstacles.len());
    // Normals on the box's top face (away from the edges) are ±z.
    for (p, n) in g.target.iter().zip(&g.normals) {
        if (p[2] - 0.06).abs() < 1e-6 && p[0].abs() < 0.012 && p[1].abs() < 0.04 {
            assert!(n[2].abs() > 0.999, "{p:?} {n:?}");
        }
    }
    // No mask: no plane (an object-only cloud's faces are no support).
    let (p, _) = box_scene([-0.02, -0.05, 0.0], [0.02, 0.05, 0.06], 0.004, 0.0);
    assert!(SceneGeometry::new(&p, None).plane.is_none());
    // Plane direct: tilted plane through the origin, oriented towards the given point.
    let tilted: Vec<[f32; 3]> = (0..400)
        .map(|k| {
            let (u, v) = ((k % 20) as f32 * 0.01, (k / 20) as f32 * 0.01);
            [u, v, 0.5 * u]
        })
        .collect();
    let pl = fit_plane(&tilted, 1e-3, 0.5, [0.0, 0.0, 1.0]).unwrap();
    let want = [-0.5f32 / 1.25f32.sqrt(), 0.0, 1.0 / 1.25f32.sqrt()];
    assert!((0..3).all(|k| (pl.n[k] - want[k]).abs() < 1e-4), "{pl:?}");
    assert_eq!(local_normals(&tilted[..3], 0.01), vec![[0.0; 3]; 3]);
    assert_eq!(voxel_downsample(&tilted, 0.0201).len(), 100);
}

#[test]
fn antipodal_grasp_is_centred_and_accepted() {
    let g = scene();
    // Contact on the −x face 1 cm below the top, baseline +x into the box, top-down, tiny predicted width
    // (as cgn-pytorch predicts): the network's centre sits 1 mm off the contact.
    let grasps = synth(&[([-0.02, 0.01, 0.05], X, DOWN, 2.0, 0.002)]);
    let o = GeoOptions::default();
    let fit = evaluate_grasp(&grasps, 0, &g, &o).expect("accepted");
    let (f, w, t) = (fit.frame, fit.opening.width(), fit.terms);
    let tcp = f.tcp(&PANDA);
    // Centred between the faces x = ±0.02 (2 mm grid: the faces are sampled exactly), TCP kept at the contact
    // line's height and y.
    assert!(tcp[0].abs() < 1e-5, "{tcp:?}");
    assert!((tcp[1] - 0.01).abs() < 1e-5 && (tcp[2] - 0.05).abs() < 1e-5);
    assert!((w - 0.04).abs() < 1e-5, "{w}");
    // The pad band also holds the top face's points next to the edge (normal +z): below 1, above 0.9.
    assert!(t.antipodal > 0.9, "{t:?}");
    assert!(t.support > 0.99, "{t:?}");
    assert!(t.centroid > 0.5, "{t:?}");
    // Straight down onto the fitted table.
    assert!(t.upright > 0.999, "{t:?}");
    // The contact, re-derived from the cloud: the −x face (the network's contact side) on the closing line.
    let c = fit.contact(&PANDA);
    assert!(
        (c[0] + 0.02).abs() < 1e-5 && (c[1] - 0.01).abs() < 1e-5 && (c[2] - 0.05).abs() < 1e-5,
        "{c:?}"
    );
    // Without centring the far finger (at +0.04 from the near contact) would sit inside the box: refused.
    let no_centre = GeoOptions {
        centre: false,
        ..Default::default()
    };
    assert!(evaluate_grasp(&grasps, 0, &g, &no_centre).is_none());
}

#[test]
fn through_object_into_table_and_too_wide_are_refused() {
    let g = scene();
    let o = GeoOptions::default();
    // Baseline along y: the box is 10 cm long that way, wider than the 8 cm hand.
    let wide = synth(&[([0.0, -0.05, 0.05], Y, DOWN, 2.0, 0.0)]);
    assert!(evaluate_grasp(&wide, 0, &g, &o).is_none());
    // Same, with the width check off: the fingers then land in the box (collision) — refused either way.
    let off = GeoOptions {
        refuse_wide: false,
        ..Default::default()
    };
    assert!(evaluate_grasp(&wide, 0, &g, &off).is_none());
    // Contact line 1 mm above the table: the fingertips (0.0088 m past the TCP) go into the table.
    let low = synth(&[([-0.02, 0.0, 0.001], X, DOWN, 2.0, 0.0)]);
    assert!(evaluate_grasp(&low, 0, &g, &o).is_none());
    // From the side (approach +x) with the contact deep inside: the palm would be in the box.
    let through = synth(&[([0.015, 0.0, 0.03], [0.0, 0.0, 1.0], X, 2.0, 0.0)]);
    assert!(evaluate_grasp(&through, 0, &g, &o).is_none());
    // Nothing between the fingers (grasp in free space above the box): refused (it would miss).
    let air = synth(&[([0.0, 0.0, 0.2], X, DOWN, 2.0, 0.0)]);
    assert!(evaluate_grasp(&air, 0, &g, &o).is_none());
}

#[test]
fn hand_boxes_and_clearance() {
    let f = Frame::from_axes(X, DOWN, [0.0, 0.0, 0.3], &PANDA).unwrap();
    let at = |l: [f32; 3]| f.to_world(l);
    // Palm centre, a pad, the wrist stub: inside. Between the open fingers and far away: free.
    for l in [
        [0.0, 0.0, 0.04],
        [0.045, 0.0, 0.1],
        [-0.045, 0.0, 0.07],
        [0.0, 0.0, -0.05],
    ] {
        assert!(hand_collides(&f, &PANDA, &[at(l)], None, 0.0, 0.0), "{l:?}");
    }
    for l in [[0.0, 0.0, 0.1], [0.039, 0.0, 0.1], [0.3, 0.0, 0.0]] {
        assert!(
            !hand_collides(&f, &PANDA, &[at(l)], None, 0.0, 0.0),
            "{l:?}"
        );
    }
    // 2 mm inside the opening from the pad's face: free without clearance, hit with 3 mm.
    let near = [at([0.038, 0.0, 0.1])];
    assert!(!hand_collides(&f, &PANDA, &near, None, 0.0, 0.0));
    assert!(hand_collides(&f, &PANDA, &near, None, 0.003, 0.0));
    // Plane just below the fingertips (TCP at z 0.3, tips 0.0088 lower).
    let pl = Plane {
        n: [0.0, 0.0, 1.0],
        d: -(0.3 - (PANDA.finger.z1 - PANDA.tcp_depth) - 0.002),
    };
    assert!(!hand_collides(&f, &PANDA, &[], Some(&pl), 0.0, 0.001));
    assert!(hand_collides(&f, &PANDA, &[], Some(&pl), 0.0, 0.003));
}

#[test]
fn opening_measurement_and_terms() {
    let g = scene();
    let f = Frame::from_axes(X, DOWN, [0.005, 0.0, 0.05], &PANDA).unwrap();
    let op = measure_opening(&f, &PANDA, &g.target, -0.025, 0.08).unwrap();
    assert!(
        (op.x_min + 0.025).abs() < 1e-5 && (op.x_max - 0.015).abs() < 1e-5,
        "{op:?}"
    );
    // A baseline 30° off the face normal: lower antipodality than the aligned one.
    let c = 30f32.to_radians();
    let skew = Frame::from_axes([c.cos(), c.sin(), 0.0], DOWN, [0.0, 0.0, 0.05], &PANDA).unwrap();
    let ops = measure_opening(&skew, &PANDA, &g.target, 0.0, 0.08).unwrap();
    let ta = terms(
        &Frame::from_axes(X, DOWN, [0.0, 0.0, 0.05], &PANDA).unwrap(),
        &PANDA,
        &g,
        &{
            let f0 = Frame::from_axes(X, DOWN, [0.0, 0.0, 0.05], &PANDA).unwrap();
            measure_opening(&f0, &PANDA, &g.target, 0.0, 0.08).unwrap()
        },
    );
    let ts = terms(&skew, &PANDA, &g, &ops);
    assert!(
        ta.antipodal > 0.9 && ts.antipodal < ta.antipodal - 0.05,
        "{ta:?} {ts:?}"
    );
    // Upright term: (1 − a·n)/2 with the table normal +z — straight down 1, from the side 1/2, 45° down
    // (1 + cos 45°)/2; no support plane known: 1 (neutral).
    assert!((ta.upright - 1.0).abs() < 1e-5, "{ta:?}");
    let side = Frame::from_axes(Y, X, [-0.05, 0.0, 0.03], &PANDA).unwrap();
    assert!((terms(&side, &PANDA, &g, &ops).upright - 0.5).abs() < 1e-4);
    let d45 = Frame::from_axes(Y, [1.0, 0.0, -1.0], [-0.05, 0.0, 0.05], &PANDA).unwrap();
    let want45 = 0.5 * (1.0 + 0.5f32.sqrt());
    assert!((terms(&d45, &PANDA, &g, &ops).upright - want45).abs() < 1e-4);
    let mut no_plane = g.clone();
    no_plane.plane = None;
    assert_eq!(terms(&side, &PANDA, &no_plane, &ops).upright, 1.0);
    // Level term: 1 − |b·n| — a horizontal closing axis 1, one tilted 30° out of the table's plane 1 − sin 30°.
    assert!((ta.level - 1.0).abs() < 1e-5, "{ta:?}");
    let s30 = 30f32.to_radians().sin_cos();
    let tilted = Frame::from_axes(
        [s30.1, 0.0, s30.0],
        [-s30.0, 0.0, s30.1],
        [0.0, 0.0, 0.05],
        &PANDA,
    )
    .unwrap();
    assert!((terms(&tilted, &PANDA, &g, &ops).level - 0.5).abs() < 1e-4);
    assert_eq!(terms(&tilted, &PANDA, &no_plane, &ops).level, 1.0);
    // Centroid term: the same grasp 4 cm along y from the centroid line keeps e^-1 of it (σ = 0.04).
    let far = Frame::from_axes(X, DOWN, [0.0, 0.04, 0.03], &PANDA).unwrap();
    let opf = measure_opening(&far, &PANDA, &g.target, 0.0, 0.08).unwrap();
    let tf = terms(&far, &PANDA, &g, &opf);
    let near = Frame::from_axes(X, DOWN, [0.0, 0.0, 0.03], &PANDA).unwrap();
    let tn = terms(
        &near,
        &PANDA,
        &g,
        &measure_opening(&near, &PANDA, &g.target, 0.0, 0.08).unwrap(),
    );
    let want = |tcp: [f32; 3]| {
        let c = g.centroid;
        (-((c[1] - tcp[1]).powi(2) + (c[2] - tcp[2]).powi(2)) / 0.04f32.powi(2)).exp()
    };
    assert!(
        (tf.centroid - want([0.0, 0.04, 0.03])).abs() < 1e-4,
        "{tf:?} {:?}",
        g.centroid
    );
    assert!(
        (tn.centroid - want([0.0, 0.0, 0.03])).abs() < 1e-4,
        "{tn:?}"
    );
    assert!(tf.centroid < 0.4 && tn.centroid > 0.99);
}

fn opts() -> PostOptions {
    PostOptions::default()
}

#[test]
fn ranking_fallbacks_and_nms() {
    let g = scene();
    let c = 30f32.to_radians();
    let grasps = synth(&[
        ([-0.02, 0.0, 0.05], X, DOWN, 1.0, 0.0), // 0: antipodal, conf 0.73
        ([-0.02, 0.002, 0.05], X, DOWN, 1.2, 0.0), // 1: duplicate of 0 (NMS)
        (
            [-0.02, -0.03, 0.045],
            [c.cos(), c.sin(), 0.0],
            DOWN,
            3.0,
            0.0,
        ), // 2: skewed, high conf
        ([-0.02, 0.0, 0.001], X, DOWN, 4.0, 0.0), // 3: into the table
        ([0.0, -0.05, 0.05], Y, DOWN, 4.0, 0.0), // 4: too wide
    ]);
    let (k, st) = postprocess_geometry(&grasps, None, &g, &opts(), &GeoOptions::default());
    let idx: Vec<usize> = k.iter().map(|k| k.index).collect();
    assert_eq!(st.geometric_ok, 3, "{st:?}");
    assert!(!st.none_above_threshold && !st.none_collision_free);
    assert_eq!(idx.len(), 2, "{idx:?} {st:?}");
    assert!(!idx.contains(&3) && !idx.contains(&4));
    // Each kept grasp is centred (TCP x in the box's middle plane); the aligned one measures the box's width
    // (the skewed one's 2.1 cm wide sweep sees 0.04/cos 30° + 0.021·tan 30°).
    for kk in &k {
        let want = if kk.index == 2 {
            0.04 / c.cos() + 0.021 * c.tan()
        } else {
            0.04
        };
        assert!((kk.width - want).abs() < 0.003, "{kk:?}");
        assert!(kk.frame().tcp(&PANDA)[0].abs() < 0.003, "{kk:?}");
    }
    // Confidence alone ranks the skewed grasp 2 first; with the terms its score is its confidence times
    // terms < 1, and the score is the product as documented.
    let conf_only = GeoOptions {
        w_antipodal: 0.0,
        w_support: 0.0,
        w_centroid: 0.0,
        w_narrow: 0.0,
        ..Default::default()
    };
    let (kc, _) = postprocess_geometry(&grasps, None, &g, &opts(), &conf_only);
    assert_eq!(kc[0].index, 2);
    for kk in &k {
        let t = kk.terms.unwrap();
        // No support plane here: upright = level = 1. The narrow term is 1 − width / 0.08, at weight 0.5.
        let narrow = 1.0 - kk.width / PANDA.max_opening;
        let want = kk.confidence * t.antipodal * t.support * t.centroid * narrow.sqrt();
        assert!((kk.score - want).abs() < 1e-6);
    }
    // The threshold filters: with the fallback off only checked grasps above it come back.
    let no_fb = PostOptions {
        fallback: false,
        ..opts()
    };
    let mixed = synth(&[
        ([-0.02, 0.0, 0.05], X, DOWN, -0.5, 0.0), // 0: passes the checks, conf 0.38 < 0.5
        ([0.0, 0.02, 0.05], X, DOWN, 1.0, 0.0),   // 1: passes, conf 0.73
        ([-0.02, 0.0, 0.001], X, DOWN, 3.0, 0.0), // 2: into the table, conf 0.95
    ]);
    let (k, st) = postprocess_geometry(&mixed, None, &g, &no_fb, &GeoOptions::default());
    assert_eq!(
        k.iter().map(|k| k.index).collect::<Vec<_>>(),
        vec![1],
        "{st:?}"
    );
    assert!(k.iter().all(|k| k.confidence > 0.5 && k.fallback.is_none()));
    assert_eq!(
        (st.geometric_ok, st.after_collision, st.fallback),
        (2, 1, 0)
    );
    // With it on, the checked grasp below the threshold follows the passing one, flagged; the colliding one never.
    let (k, st) = postprocess_geometry(&mixed, None, &g, &opts(), &GeoOptions::default());
    assert_eq!(
        k.iter().map(|k| k.index).collect::<Vec<_>>(),
        vec![1, 0],
        "{st:?}"
    );
    assert_eq!(k[0].fallback, None);
    assert_eq!(k[1].fallback, Some(Fallback::BelowThreshold));
    assert_eq!(st.fallback, 1);
    // Fallback 1: nothing above the threshold → the best below it, flagged; nothing without the fallback.
    let low = synth(&[([-0.02, 0.0, 0.05], X, DOWN, -3.0, 0.0)]);
    let (k, st) = postprocess_geometry(&low, None, &g, &opts(), &GeoOptions::default());
    assert_eq!(k.len(), 1);
    assert_eq!(k[0].fallback, Some(Fallback::BelowThreshold));
    assert!(st.none_above_threshold && !st.none_collision_free, "{st:?}");
    let (k, st) = postprocess_geometry(&low, None, &g, &no_fb, &GeoOptions::default());
    assert!(
        k.is_empty() && st.none_above_threshold && st.fallback == 0,
        "{st:?}"
    );
    // Fallback 2: nothing passes the geometric checks → the best by confidence, unchecked, flagged.
    let bad = synth(&[
        ([-0.02, 0.0, 0.001], X, DOWN, 1.0, 0.0),
        ([0.0, -0.05, 0.05], Y, DOWN, 2.0, 0.0),
    ]);
    let (k, st) = postprocess_geometry(&bad, None, &g, &opts(), &GeoOptions::default());
    assert!(st.none_collision_free && st.geometric_ok == 0, "{st:?}");
    assert_eq!(k.iter().map(|k| k.index).collect::<Vec<_>>(), vec![1, 0]);
    assert!(k.iter().all(|k| k.fallback == Some(Fallback::Unchecked)));
    assert_eq!(st.fallback, 2);
    let (k, st) = postprocess_geometry(&bad, None, &g, &no_fb, &GeoOptions::default());
    assert!(k.is_empty() && st.none_collision_free, "{st:?}");
    // The mask filter: contacts off the mask are dropped, unless that leaves nothing.
    let (k, _) = postprocess_geometry(
        &grasps,
        Some(&[false, false, true, true, true]),
        &g,
        &opts(),
        &GeoOptions::default(),
    );
    assert_eq!(k.iter().map(|k| k.index).collect::<Vec<_>>(), vec![2]);
    let (k, _) = postprocess_geometry(
        &grasps,
        Some(&[false; 5]),
        &g,
        &opts(),
        &GeoOptions::default(),
    );
    assert_eq!(k.len(), 2);
    // A NaN row is never returned.
    let mut nan = grasps.clone();
    nan[GRASP_STRIDE + 1] = f32::NAN;
    let (k, _) = postprocess_geometry(&nan, None, &g, &opts(), &GeoOptions::default());
    assert!(k.iter().all(|k| k.index != 1));
}

#[test]
fn variants_keep_the_tcp_and_prefer_deeper_support() {
    let f = Frame::from_axes(X, DOWN, [0.01, 0.02, 0.03], &PANDA).unwrap();
    let t = f.tilted(20f32.to_radians(), &PANDA);
    // Tilting about the closing line keeps the TCP and the baseline; the approach turns by 20°.
    let (a, b) = (f.tcp(&PANDA), t.tcp(&PANDA));
    assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6), "{a:?} {b:?}");
    assert!((0..3).all(|k| (f.axis(0)[k] - t.axis(0)[k]).abs() < 1e-6));
    let cosang: f32 = (0..3).map(|k| f.axis(2)[k] * t.axis(2)[k]).sum();
    assert!((cosang - 20f32.to_radians().cos()).abs() < 1e-6);
    let d = f.deeper(0.01).tcp(&PANDA);
    assert!((d[2] - 0.02).abs() < 1e-6 && (d[0] - 0.01).abs() < 1e-6);
    // A top-down grasp whose contact line is 2 mm below the box top: the pads hold only the top centimetre.
    // The variants move it deeper (more of the pads on the faces); the kept pose is the deepest tried.
    let g = scene();
    let grasps = synth(&[([-0.02, 0.0, 0.058], X, DOWN, 2.0, 0.0)]);
    let o = GeoOptions::default();
    let e0 = evaluate_grasp(&grasps, 0, &g, &o).unwrap();
    let (f0, t0) = (e0.frame, e0.terms);
    let (b, s) = best_variant(&grasps, 0, &g, &o).unwrap();
    let (fb, w, tb) = (b.frame, b.opening.width(), b.terms);
    assert!(t0.support < 0.9 && tb.support > t0.support, "{t0:?} {tb:?}");
    assert!(
        (fb.tcp(&PANDA)[2] - (0.058 - 0.02)).abs() < 1e-4,
        "{:?}",
        fb.tcp(&PANDA)
    );
    assert!(f0.tcp(&PANDA)[2] > 0.057 && (w - 0.04).abs() < 1e-5);
    assert!((s - combined_score(grasps[1], &b, g.view, &o)).abs() < 1e-7);
}

#[test]
fn hand_model_is_one_definition() {
    // The product hand and Contact-GraspNet's (network-only path) agree on what the network's grasps use.
    let cgn = HandModel::panda_cgn();
    assert_eq!(PANDA, HandModel::panda());
    assert_eq!(cgn.max_opening, PANDA.max_opening);
    assert_eq!(cgn.tcp_depth, PANDA.tcp_depth);
    let g = tg_gpu::ops::build_grasps::GripperParams::default();
    assert_eq!((g.depth, g.width), (PANDA.tcp_depth, PANDA.max_opening));
    // Their finger ranges are the two sources' (collision meshes vs the reference's STL bounding boxes).
    assert_eq!([PANDA.finger.z0, PANDA.finger.z1], [0.0584, 0.1122]);
    assert_eq!([cgn.finger.z0, cgn.finger.z1], [0.0518, 0.1055]);
    assert!((PANDA.finger_depth() - 0.0538).abs() < 1e-6);
    // Open boxes: fingers' inner faces at ±opening/2; every box inside the reach.
    let b = PANDA.boxes(PANDA.max_opening);
    assert_eq!(b[3].lo[0], 0.04);
    assert_eq!(b[5].hi[0], -0.04);
    for hb in &b {
        for c in 0..8 {
            let p = [
                if c & 1 == 0 { hb.lo[0] } else { hb.hi[0] },
                if c & 2 == 0 { hb.lo[1] } else { hb.hi[1] },
                if c & 4 == 0 { hb.lo[2] } else { hb.hi[2] },
            ];
            assert!((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() < PANDA.reach);
        }
    }
    // Plain data: a JSON round trip keeps every number.
    let j = serde_json::to_string(&PANDA).unwrap();
    let back: HandModel = serde_json::from_str(&j).unwrap();
    assert_eq!(back, PANDA);
}

/// The image path with a segmentation map (`postprocess_object`): a neighbour's points are obstacles for the
/// open hand. Box A alone (no table, as a reconstruction is) keeps its two antipodal top-down grasps closing
/// along x (centred: the open fingers' inner faces at x = ±4 cm, clear of A's faces at ±2 cm); a box B standing
/// 1 cm beside A's +x face, where the +x finger reaches down, removes both; B far away changes nothing. On both
/// paths: the geometric checks and the network-only collision test.
#[test]
fn neighbours_are_obstacles_for_the_open_hand() {
    let (a, _) = box_scene([-0.02, -0.05, 0.0], [0.02, 0.05, 0.06], 0.002, 0.0);
    let (near, _) = box_scene([0.03, -0.05, 0.0], [0.07, 0.05, 0.06], 0.002, 0.0);
    let (far, _) = box_scene([0.5, -0.05, 0.0], [0.54, 0.05, 0.06], 0.002, 0.0);
    // Contact on A's −x face, 4 cm wide: the network's centre is then A's middle plane x = 0.
    let grasps = synth(&[
        ([-0.02, 0.0, 0.05], X, DOWN, 1.0, 0.04),
        ([-0.02, -0.03, 0.05], X, DOWN, 1.2, 0.04),
    ]);
    let geo = PostOptions {
        threshold: None,
        fallback: false,
        ..PostOptions::default()
    };
    let net_only = PostOptions {
        geometric: None,
        ..geo.clone()
    };
    for (name, o) in [("geometric", &geo), ("network-only", &net_only)] {
        let kept = |nb: &[f32]| -> Vec<usize> {
            postprocess_object(&grasps, &a, nb, &[], o)
                .0
                .iter()
                .map(|k| k.index)
                .collect()
        };
        let alone = kept(&[]);
        assert!(
            alone.contains(&0) && alone.contains(&1),
            "{name}: alone {alone:?}"
        );
        assert_eq!(kept(&far), alone, "{name}: a far neighbour changes nothing");
        let beside = kept(&near);
        assert!(
            !beside.contains(&0) && !beside.contains(&1),
            "{name}: the grasps whose open finger is inside B are removed: {beside:?}"
        );
        eprintln!("{name}: alone {alone:?}, B beside {beside:?}");
    }
}

/// `postprocess_object` with an observed scene (a depth image's pixels of no object): the support plane is
/// fitted to it and the open hand must clear it. A grasp from the side closing on box A's bottom 5 mm (its
/// fingers reach below the box's base) is kept on the object alone and refused with the table under A; the
/// top-down grasp near A's top is kept either way; a neighbour stays an obstacle on top of the table.
#[test]
fn the_observed_scene_is_the_support_and_an_obstacle() {
    let (a, _) = box_scene([-0.02, -0.05, 0.0], [0.02, 0.05, 0.06], 0.002, 0.0);
    // The table alone: box_scene's table square without the box (its points have mask false).
    let (all, mask) = box_scene([-0.02, -0.05, 0.0], [0.02, 0.05, 0.06], 0.002, 0.2);
    let table: Vec<f32> = all
        .chunks_exact(3)
        .zip(&mask)
        .filter(|&(_, &m)| !m)
        .flat_map(|(p, _)| p.iter().copied())
        .collect();
    assert!(table.len() > 3 * 1000);
    let grasps = synth(&[
        ([-0.02, 0.0, 0.05], X, DOWN, 1.0, 0.04),
        ([-0.02, -0.04, 0.005], X, Y, 1.2, 0.04),
    ]);
    let o = PostOptions {
        threshold: None,
        fallback: false,
        ..PostOptions::default()
    };
    let kept = |scene: &[f32]| -> Vec<usize> {
        let mut k: Vec<usize> = postprocess_object(&grasps, &a, &[], scene, &o)
            .0
            .iter()
            .map(|k| k.index)
            .collect();
        k.sort();
        k
    };
    let alone = kept(&[]);
    let on_table = kept(&table);
    eprintln!("alone {alone:?}, on the table {on_table:?}");
    assert!(
        alone.contains(&1),
        "the low grasp on the object alone: {alone:?}"
    );
    assert_eq!(on_table, vec![0], "the table refuses the low grasp");
    let (near, _) = box_scene([0.03, -0.05, 0.0], [0.07, 0.05, 0.06], 0.002, 0.0);
    let k = postprocess_object(&grasps, &a, &near, &table, &o).0;
    assert!(
        k.is_empty(),
        "a neighbour on the table is still an obstacle"
    );
}
