//! Grasp post-processing, every step switchable (`PostOptions`).
//!
//! The product path (`postprocess_cloud`, what `grasp-cloud` and the pipeline run) uses the observed cloud
//! (`geometry::grasp`): contacts off the target mask are dropped (unless that leaves nothing); each network
//! grasp and a few variants of it (tilted about the closing line, moved deeper) are re-centred between the two
//! surfaces they close on, refused when that opening does not fit the open hand or when the open Franka hand
//! (flange, palm, arm stub, pads and finger bases at 0.08 m) comes within the clearance of a cloud point or of
//! the fitted support plane (the hand is `GeoOptions::hand`, a Panda by default); the survivors are ranked by confidence × antipodality × pad support × centroid
//! term × upright² (the approach against the support plane's normal) × level² (the closing line parallel to
//! it) × narrow^0.5 (the opening's unused stroke) × view² (the approach along the camera's line of sight, when
//! the cloud says where the camera was: `SceneGeometry::view`), thinned by NMS on the TCP and the rotation, and
//! cut to top-k. The contact is re-derived from the cloud: the near surface on the closing line.
//! The threshold filters: only grasps that passed the checks with a confidence above it are returned, unless
//! `PostOptions::fallback` is on; then the list is filled up to top-k, after every passing grasp, with the checked
//! grasps below the threshold (by score) or, when no grasp passed the checks, with the network's unchecked
//! grasps (by confidence), each flagged (`Kept::fallback`). The per-candidate checks can also come from the GPU
//! (`grasp::score_gpu`, the same steps in WGSL): `postprocess_ranked` is the tail both paths share.
//!
//! `postprocess` is the network-only path (confidence threshold, strict > as the reference; mask filter;
//! collision with Contact-GraspNet's Panda hand as STL bounding boxes (`HandModel::panda_cgn`) against the
//! network's cloud; sort; NMS; top-k), kept for
//! `PostOptions { geometric: None, .. }` and the bench.
//!
//! All geometry here is in the network's (centred) frame, metres. Grasp frame: origin at the hand base, x the
//! closing (baseline) axis, z the approach; contacts at z = the hand's `tcp_depth` (0.1034 for the Panda).

use crate::geometry::grasp::{narrow_term, view_term, Frame, SceneGeometry, Terms};
pub use crate::geometry::grasp::{Fitted, GeoOptions};
use crate::geometry::hand::HandModel;

/// Whether failed grasps come back, flagged, by default (`PostOptions::fallback`, `--fallback` / `--no-fallback`).
/// On: the behaviour before the flag existed (the list is never empty while the network produced a finite grasp).
/// One constant, so the default can be flipped once both settings are measured on the benchmark with noise.
pub const DEFAULT_FALLBACK: bool = true;

/// NMS radius (m) on the TCP and angle (degrees) of the default post-processing (`PostOptions`, `--nms-dist`,
/// `--nms-angle`). The failure they address is the top-10 list's tail: at 1 cm the grasps past the few best
/// clusters were the other clusters' weaker members and the below-threshold fallbacks (15 % of the lists, 0.72 of
/// their trials succeeding), and with D435 noise those ended `dropped`: ranks 8-10 succeeded in 0.77-0.83 of their
/// trials against 0.96 for rank 1 (DEV objects 1-80). At 5 mm the list keeps more members of the best clusters,
/// still 5 mm or 20° apart (beyond the benchmark's 1 mm / 1° perturbations): with D435 noise s@10 0.882 → 0.915,
/// dropped trials 0.100 → 0.071, fallbacks 15 % → 11 % of the lists; with ideal depth s@10 0.939 → 0.960, s@1
/// unchanged. The price is spread: the mean TCP distance between two grasps of a list fell from 30 to 24 mm.
pub const DEFAULT_NMS_DIST: f32 = 0.005;
pub const DEFAULT_NMS_ANGLE_DEG: f32 = 20.0;

/// Why a returned grasp did not pass (only with `PostOptions::fallback`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fallback {
    /// Passed the geometric checks, but its confidence is not above the threshold.
    BelowThreshold,
    /// Not checked (no grasp passed the checks): the network's own pose, ranked by confidence.
    Unchecked,
}

impl Fallback {
    /// The JSON's per-grasp `fallback` value.
    pub fn as_str(&self) -> &'static str {
        match self {
            Fallback::BelowThreshold => "below_threshold",
            Fallback::Unchecked => "unchecked",
        }
    }
}
pub use crate::ops::build_grasps::pose;
use crate::ops::build_grasps::GRASP_STRIDE;
use crate::ops::grasp_score::score_candidate_cpu;
use glam::Vec3;

/// Which steps run, with their parameters.
#[derive(Clone, Debug)]
pub struct PostOptions {
    /// Keep confidence > threshold (None: no threshold).
    pub threshold: Option<f32>,
    /// Drop grasps whose contact point is off the target mask (only when a mask is given).
    pub mask_filter: bool,
    /// Check the open hand against the scene, on every path: the network-only path's `collides` (the hand open
    /// to its `max_opening` against the cloud) and the geometric checks' open-hand test (`GeoOptions::collision`,
    /// which `postprocess_geometry` sets from this). Off, the grasps may collide; the geometric checks then run
    /// on the CPU (the GPU scorer's kernels always test the hand).
    pub collision: bool,
    /// NMS: a grasp is suppressed when a better one lies within `nms_dist` m and `nms_angle_deg` degrees.
    pub nms: bool,
    pub nms_dist: f32,
    pub nms_angle_deg: f32,
    /// Keep the best k (0: all).
    pub top_k: usize,
    /// Geometric path: fill the list up to top-k with grasps that failed the threshold or (when none passed) the
    /// checks, flagged (`Kept::fallback`); off, only passing grasps come back and the list may be empty.
    pub fallback: bool,
    /// Geometric re-centring, collision model with clearance, and quality ranking from the observed cloud
    /// (`postprocess_cloud`); None = the network's poses ranked by confidence alone (the steps above).
    pub geometric: Option<GeoOptions>,
}

impl Default for PostOptions {
    fn default() -> Self {
        PostOptions {
            threshold: Some(0.5),
            mask_filter: true,
            collision: true,
            nms: true,
            nms_dist: DEFAULT_NMS_DIST,
            nms_angle_deg: DEFAULT_NMS_ANGLE_DEG,
            top_k: 10,
            fallback: DEFAULT_FALLBACK,
            geometric: Some(GeoOptions::default()),
        }
    }
}

/// Counts after each step (for the printed summary).
#[derive(Clone, Debug, Default)]
pub struct PostStats {
    pub candidates: usize,
    pub after_threshold: usize,
    pub after_mask: usize,
    pub after_collision: usize,
    pub after_nms: usize,
    pub kept: usize,
    /// Grasps that passed the geometric checks (opening found and fits, collision-free), any confidence.
    pub geometric_ok: usize,
    /// No grasp passed both the geometric checks and the confidence threshold.
    pub none_above_threshold: bool,
    /// No grasp passed the geometric checks.
    pub none_collision_free: bool,
    /// Returned grasps that are fallbacks (flagged `Kept::fallback`); 0 without `PostOptions::fallback`.
    pub fallback: usize,
}

/// Does the open Panda hand at grasp `i` contain any cloud point? The network-only path's check, with
/// Contact-GraspNet's own hand (`HandModel::panda_cgn`, opened to its `max_opening`), faces included.
pub fn collides(grasps: &[f32], i: usize, cloud: &[f32]) -> bool {
    let (r, t) = pose(grasps, i);
    let f = Frame { r, t };
    let hand = HandModel::panda_cgn();
    let boxes = hand.boxes(hand.max_opening);
    let reach2 = hand.reach * hand.reach;
    cloud.chunks_exact(3).any(|p| {
        let p = [p[0], p[1], p[2]];
        let d = Vec3::from_array(p) - Vec3::from_array(t);
        if d.dot(d) > reach2 {
            return false;
        }
        let l = f.to_local(p);
        boxes.iter().any(|b| b.contains(l, 0.0))
    })
}

/// Rotation angle between two grasps (degrees), ignoring the closing-axis flip symmetry of a parallel jaw
/// (R and R·diag(−1, −1, 1) hold the same gripper pose): the smaller of the two angles.
pub fn rotation_angle_deg(a: &[f32; 9], b: &[f32; 9]) -> f32 {
    let ang = |flip: bool| {
        // trace(Aᵀ B') with B' = B·diag(s, s, 1)
        let s = if flip { -1.0 } else { 1.0 };
        let mut tr = 0.0f32;
        for row in 0..3 {
            tr += a[row * 3] * b[row * 3] * s
                + a[row * 3 + 1] * b[row * 3 + 1] * s
                + a[row * 3 + 2] * b[row * 3 + 2];
        }
        ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
    };
    ang(false).min(ang(true))
}

/// Run the switched-on steps; returns the indices (into the 2048 sampled points) of the kept grasps, best first.
/// `mask` is per sampled point (true = on the target); `cloud` the network's input cloud (centred).
pub fn postprocess(
    grasps: &[f32],
    mask: Option<&[bool]>,
    cloud: &[f32],
    o: &PostOptions,
) -> (Vec<usize>, PostStats) {
    let n = grasps.len() / GRASP_STRIDE;
    let conf = |i: usize| grasps[i * GRASP_STRIDE + 1];
    let mut st = PostStats {
        candidates: n,
        ..Default::default()
    };
    let mut keep: Vec<usize> = (0..n)
        .filter(|&i| {
            grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE]
                .iter()
                .all(|v| v.is_finite())
        })
        .collect();
    if let Some(t) = o.threshold {
        keep.retain(|&i| conf(i) > t);
    }
    st.after_threshold = keep.len();
    if let (true, Some(m)) = (o.mask_filter, mask) {
        keep.retain(|&i| m[i]);
    }
    st.after_mask = keep.len();
    if o.collision {
        keep.retain(|&i| !collides(grasps, i, cloud));
    }
    st.after_collision = keep.len();
    // Sort by score, ties by sampling order (stable).
    keep.sort_by(|&a, &b| conf(b).total_cmp(&conf(a)));
    if o.nms {
        let mut out: Vec<usize> = Vec::new();
        for &i in &keep {
            let (ri, ti) = pose(grasps, i);
            let suppressed = out.iter().any(|&j| {
                let (rj, tj) = pose(grasps, j);
                let d2 = Vec3::from_array(ti).distance_squared(Vec3::from_array(tj));
                d2 < o.nms_dist * o.nms_dist && rotation_angle_deg(&ri, &rj) < o.nms_angle_deg
            });
            if !suppressed {
                out.push(i);
            }
        }
        keep = out;
    }
    st.after_nms = keep.len();
    if o.top_k > 0 {
        keep.truncate(o.top_k);
    }
    st.kept = keep.len();
    (keep, st)
}

/// A kept grasp of `postprocess_cloud`: the sampled point it came from and its (possibly re-centred) pose.
#[derive(Clone, Debug)]
pub struct Kept {
    /// Index among the sampled points (row of the network's grasp array).
    pub index: usize,
    /// Pose in the frame of `cloud` (network frame), row-major 4×4.
    pub pose: [f32; 16],
    /// Measured opening between the two surfaces (m); the network's |w_c| when not measured.
    pub width: f32,
    /// Ranking score (the product of the weighted terms; the network confidence on the unchecked paths).
    pub score: f32,
    pub confidence: f32,
    /// The contact re-derived from the cloud (`Fitted::contact`), network frame; None on the unchecked paths
    /// (the network's contact stands).
    pub contact: Option<[f32; 3]>,
    pub terms: Option<Terms>,
    /// None: passed everything asked of it; else why it is only a fallback.
    pub fallback: Option<Fallback>,
}

impl Kept {
    fn from_network(grasps: &[f32], i: usize) -> Kept {
        let g = &grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
        let mut pose = [0f32; 16];
        pose.copy_from_slice(&g[16..32]);
        Kept {
            index: i,
            pose,
            width: g[2].abs(),
            score: g[1],
            confidence: g[1],
            contact: None,
            terms: None,
            fallback: None,
        }
    }
    fn from_fitted(i: usize, fit: &Fitted, score: f32, conf: f32, hand: &HandModel) -> Kept {
        let f = &fit.frame;
        let r = &f.r;
        Kept {
            index: i,
            pose: [
                r[0], r[1], r[2], f.t[0], r[3], r[4], r[5], f.t[1], r[6], r[7], r[8], f.t[2], 0.0,
                0.0, 0.0, 1.0,
            ],
            width: fit.opening.width(),
            score,
            confidence: conf,
            contact: Some(fit.contact(hand)),
            terms: Some(fit.terms),
            fallback: None,
        }
    }
    pub fn frame(&self) -> Frame {
        let p = &self.pose;
        Frame {
            r: [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]],
            t: [p[3], p[7], p[11]],
        }
    }
}

fn weighted(v: f32, w: f32) -> f32 {
    if w == 0.0 {
        1.0
    } else {
        v.max(1e-6).powf(w)
    }
}

/// Greedy NMS on `hand`'s TCP points and the rotation (in list order), then top-k.
fn nms_top_k(mut kept: Vec<Kept>, o: &PostOptions, hand: &HandModel) -> (Vec<Kept>, usize) {
    if o.nms {
        let mut out: Vec<Kept> = Vec::new();
        for k in kept {
            let fk = k.frame();
            let (tk, rk) = (fk.tcp(hand), fk.r);
            let suppressed = out.iter().any(|j| {
                let fj = j.frame();
                let tj = fj.tcp(hand);
                let d2 = Vec3::from_array(tk).distance_squared(Vec3::from_array(tj));
                d2 < o.nms_dist * o.nms_dist && rotation_angle_deg(&rk, &fj.r) < o.nms_angle_deg
            });
            if !suppressed {
                out.push(k);
            }
        }
        kept = out;
    }
    let after = kept.len();
    if o.top_k > 0 {
        kept.truncate(o.top_k);
    }
    (kept, after)
}

/// Check, re-centre and score grasp `i` as the network posed it; None when it fails a geometric check.
pub fn evaluate_grasp(
    grasps: &[f32],
    i: usize,
    g: &SceneGeometry,
    o: &GeoOptions,
) -> Option<Fitted> {
    let (r, t) = pose(grasps, i);
    let f = Frame { r, t };
    let row = &grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
    let x_seed = f.to_local([row[10], row[11], row[12]])[0];
    evaluate_frame(f, x_seed, g, o)
}

/// Check, re-centre and score a grasp frame whose contact is at grasp-frame x = `x_seed`: the opening measured
/// in the pads' slab, refused when wider than the open hand, the frame moved to its middle, refused when the open
/// hand collides, then the terms. One implementation with the GPU scorer's CPU reference
/// (`ops::grasp_score::score_candidate_cpu`, which also says which step refused).
pub fn evaluate_frame(f: Frame, x_seed: f32, g: &SceneGeometry, o: &GeoOptions) -> Option<Fitted> {
    score_candidate_cpu(f, x_seed, g, o).evaluated()
}

/// The ranking score of `evaluate_frame`'s terms, with `view` the scene's direction towards the camera
/// (`SceneGeometry::view`).
pub fn combined_score(conf: f32, fit: &Fitted, view: Option<[f32; 3]>, o: &GeoOptions) -> f32 {
    let t = &fit.terms;
    weighted(conf, o.w_conf)
        * weighted(t.antipodal, o.w_antipodal)
        * weighted(t.support, o.w_support)
        * weighted(t.centroid, o.w_centroid)
        * weighted(t.upright, o.w_upright)
        * weighted(t.level, o.w_level)
        * weighted(narrow_term(&fit.opening, &o.hand), o.w_narrow)
        * weighted(view_term(&fit.frame, view), o.w_view)
}

/// Grasp `i` and its variants (tilted about the closing line, moved deeper along the approach), each checked
/// and scored; the best-scoring one that passes (with its score), the network's own pose first on ties.
pub fn best_variant(
    grasps: &[f32],
    i: usize,
    g: &SceneGeometry,
    o: &GeoOptions,
) -> Option<(Fitted, f32)> {
    let (r, t) = pose(grasps, i);
    let f0 = Frame { r, t };
    let row = &grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
    let conf = row[1];
    let x_seed = f0.to_local([row[10], row[11], row[12]])[0];
    let mut best: Option<(Fitted, f32)> = None;
    for &d in std::iter::once(&0.0).chain(o.depths.iter().filter(|&&d| d != 0.0)) {
        for &a in std::iter::once(&0.0).chain(o.tilts_deg.iter().filter(|&&a| a != 0.0)) {
            let f = f0.tilted(a.to_radians(), &o.hand).deeper(d);
            if let Some(fit) = evaluate_frame(f, x_seed, g, o) {
                let s = combined_score(conf, &fit, g.view, o);
                if best.as_ref().is_none_or(|b| s > b.1) {
                    best = Some((fit, s));
                }
            }
        }
    }
    best
}

/// The product path: post-processing with the observed cloud. `points` / `points_mask` are the full input cloud
/// and its target mask (input frame), `mean` what the network frame subtracted; `sample_mask` is per sampled
/// point. Returns the grasps that passed the checks with a confidence above the threshold, ranked; with
/// `o.fallback`, then the checked ones below the threshold, or (when none passed the checks) the network's
/// unchecked ones, flagged per grasp, so the list is never empty while the network produced a finite grasp. With
/// `o.geometric == None` this is `postprocess` on `net_cloud`.
pub fn postprocess_cloud(
    grasps: &[f32],
    sample_mask: Option<&[bool]>,
    net_cloud: &[f32],
    points: &[f32],
    points_mask: Option<&[bool]>,
    mean: [f64; 3],
    o: &PostOptions,
) -> (Vec<Kept>, PostStats) {
    let Some(go) = &o.geometric else {
        let (keep, st) = postprocess(grasps, sample_mask, net_cloud, o);
        return (
            keep.iter()
                .map(|&i| Kept::from_network(grasps, i))
                .collect(),
            st,
        );
    };
    let geo = scene_geometry(points, points_mask, mean);
    postprocess_geometry(grasps, sample_mask, &geo, o, go)
}

/// The image path's post-processing of one object's reconstruction `points` (the network frame): the object is
/// the target; the open hand must also clear `neighbours` (N×3 in the same frame: a segmented frame's other
/// reconstructed objects) and `scene` (N×3 in the same frame: the observed scene around the objects, a depth
/// image's pixels of no selected object), in the geometric checks and in the network-only path's collision test
/// alike. The support plane is fitted to `scene` alone (`SceneGeometry::with_neighbours`: the reconstructions are
/// no support); with no scene there is none. With neither it is `postprocess_cloud` on the object alone.
pub fn postprocess_object(
    grasps: &[f32],
    points: &[f32],
    neighbours: &[f32],
    scene: &[f32],
    o: &PostOptions,
) -> (Vec<Kept>, PostStats) {
    let Some(go) = &o.geometric else {
        let all: Vec<f32> = points
            .iter()
            .chain(neighbours)
            .chain(scene)
            .copied()
            .collect();
        let (keep, st) = postprocess(grasps, None, &all, o);
        return (
            keep.iter()
                .map(|&i| Kept::from_network(grasps, i))
                .collect(),
            st,
        );
    };
    let geo = if scene.is_empty() {
        SceneGeometry::with_neighbours(points, None, neighbours)
    } else {
        let all: Vec<f32> = points.iter().chain(scene).copied().collect();
        let mask: Vec<bool> = (0..all.len() / 3).map(|i| i < points.len() / 3).collect();
        SceneGeometry::with_neighbours(&all, Some(&mask), neighbours)
    };
    postprocess_geometry(grasps, None, &geo, o, go)
}

/// The scene geometry of the full input cloud moved into the network frame (minus `mean`).
pub fn scene_geometry(
    points: &[f32],
    points_mask: Option<&[bool]>,
    mean: [f64; 3],
) -> SceneGeometry {
    let shifted: Vec<f32> = points
        .iter()
        .enumerate()
        .map(|(k, &v)| (v as f64 - mean[k % 3]) as f32)
        .collect();
    SceneGeometry::new(&shifted, points_mask)
}

/// `postprocess_cloud` on a prepared scene geometry (same frame as the grasps).
pub fn postprocess_geometry(
    grasps: &[f32],
    sample_mask: Option<&[bool]>,
    geo: &SceneGeometry,
    o: &PostOptions,
    go: &GeoOptions,
) -> (Vec<Kept>, PostStats) {
    let unchecked;
    let go = if o.collision || !go.collision {
        go
    } else {
        unchecked = GeoOptions {
            collision: false,
            ..go.clone()
        };
        &unchecked
    };
    postprocess_ranked(grasps, sample_mask, o, go, |i| {
        best_variant(grasps, i, geo, go)
    })
}

/// `postprocess_geometry` with each grasp's best variant from `best` (`best_variant` on the CPU, or the GPU
/// scorer's `score_gpu::best_variants`): the mask pool, ranking, the threshold, the fallbacks (`o.fallback`), NMS
/// and top-k.
pub fn postprocess_ranked(
    grasps: &[f32],
    sample_mask: Option<&[bool]>,
    o: &PostOptions,
    go: &GeoOptions,
    best: impl Fn(usize) -> Option<(Fitted, f32)>,
) -> (Vec<Kept>, PostStats) {
    let n = grasps.len() / GRASP_STRIDE;
    let conf = |i: usize| grasps[i * GRASP_STRIDE + 1];
    let mut st = PostStats {
        candidates: n,
        ..Default::default()
    };
    let finite: Vec<usize> = (0..n)
        .filter(|&i| {
            grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE]
                .iter()
                .all(|v| v.is_finite())
        })
        .collect();
    let above = |i: usize| o.threshold.is_none_or(|t| conf(i) > t);
    let on_mask = |i: usize| match (o.mask_filter, sample_mask) {
        (true, Some(m)) => m[i],
        _ => true,
    };
    st.after_threshold = finite.iter().filter(|&&i| above(i)).count();
    st.after_mask = finite.iter().filter(|&&i| above(i) && on_mask(i)).count();
    let mut pool: Vec<usize> = finite.iter().copied().filter(|&i| on_mask(i)).collect();
    if pool.is_empty() {
        pool = finite.clone(); // nothing on the mask: the best anywhere, rather than nothing
    }
    let hand = &go.hand;
    let mut valid: Vec<Kept> = pool
        .iter()
        .filter_map(|&i| {
            let (fit, s) = best(i)?;
            Some(Kept::from_fitted(i, &fit, s, conf(i), hand))
        })
        .collect();
    st.geometric_ok = valid.len();
    st.after_collision = valid.iter().filter(|k| above(k.index)).count();
    st.none_above_threshold = st.after_collision == 0;
    st.none_collision_free = valid.is_empty();
    valid.sort_by(|a, b| b.score.total_cmp(&a.score));
    // The threshold filters; with the fallback the rest follow the passing grasps, flagged.
    let (mut kept, below): (Vec<Kept>, Vec<Kept>) = valid.into_iter().partition(|k| above(k.index));
    if o.fallback {
        if st.none_collision_free {
            // A network width wider than the hand opens is refused even here.
            let mut v: Vec<Kept> = pool
                .iter()
                .map(|&i| Kept {
                    fallback: Some(Fallback::Unchecked),
                    ..Kept::from_network(grasps, i)
                })
                .filter(|k| k.width <= hand.max_opening)
                .collect();
            v.sort_by(|a, b| b.score.total_cmp(&a.score));
            kept.extend(v);
        } else {
            kept.extend(below.into_iter().map(|k| Kept {
                fallback: Some(Fallback::BelowThreshold),
                ..k
            }));
        }
    }
    let (kept, after_nms) = nms_top_k(kept, o, hand);
    st.after_nms = after_nms;
    st.kept = kept.len();
    st.fallback = kept.iter().filter(|k| k.fallback.is_some()).count();
    (kept, st)
}
