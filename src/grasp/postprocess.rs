//! Grasp post-processing, every step switchable (`PostOptions`): confidence threshold (strict >, as the reference),
//! contact filtering by a target mask (a grasp whose contact point is not on the target is dropped — the reference's
//! `conf × mask`), collision check of each grasp against the cloud with the Franka Panda hand as boxes, sort by score,
//! grasp NMS by translation and rotation distance, top-k.
//!
//! All geometry here is in the network's (centred) frame, metres. Grasp frame: origin at the hand base, x the
//! closing (baseline) axis, z the approach; contacts at z = 0.1034.

use crate::ops::build_grasps::GRASP_STRIDE;

/// Panda hand as boxes in the grasp frame (from the bounding boxes of the wheel's `hand.stl` and `finger.stl`,
/// fingers placed as `mesh_utils.PandaGripper` does: translated to z = depth/2, inner faces at x = ±q).
pub mod panda {
    /// Palm: x, y, z ranges.
    pub const PALM: [[f32; 2]; 3] = [[-0.1004, 0.104], [-0.0316, 0.0316], [-0.0259, 0.066]];
    /// Finger thickness along x (outward from the inner face), half-width along y, z range.
    pub const FINGER_X: f32 = 0.0264;
    pub const FINGER_Y: f32 = 0.0105;
    pub const FINGER_Z: [f32; 2] = [0.0518, 0.1055];
    /// Maximum opening (fingers' inner faces at ±0.04).
    pub const MAX_OPENING: f32 = 0.08;
}

/// Which steps run, with their parameters.
#[derive(Clone, Debug)]
pub struct PostOptions {
    /// Keep confidence > threshold (None: no threshold).
    pub threshold: Option<f32>,
    /// Drop grasps whose contact point is off the target mask (only when a mask is given).
    pub mask_filter: bool,
    /// Collision check against the cloud with the hand open to `panda::MAX_OPENING`.
    pub collision: bool,
    /// NMS: a grasp is suppressed when a better one lies within `nms_dist` m and `nms_angle_deg` degrees.
    pub nms: bool,
    pub nms_dist: f32,
    pub nms_angle_deg: f32,
    /// Keep the best k (0: all).
    pub top_k: usize,
}

impl Default for PostOptions {
    fn default() -> Self {
        PostOptions {
            threshold: Some(0.5),
            mask_filter: true,
            collision: true,
            nms: true,
            nms_dist: 0.02,
            nms_angle_deg: 30.0,
            top_k: 10,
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
}

/// Rotation (row-major 3×3) and translation of grasp `i` from the per-point grasp array.
pub fn pose(grasps: &[f32], i: usize) -> ([f32; 9], [f32; 3]) {
    let g = &grasps[i * GRASP_STRIDE + 16..i * GRASP_STRIDE + 32];
    (
        [g[0], g[1], g[2], g[4], g[5], g[6], g[8], g[9], g[10]],
        [g[3], g[7], g[11]],
    )
}

fn in_box(p: [f32; 3], b: &[[f32; 2]; 3]) -> bool {
    (0..3).all(|k| p[k] >= b[k][0] && p[k] <= b[k][1])
}

/// Does the open Panda hand at grasp `i` contain any cloud point?
pub fn collides(grasps: &[f32], i: usize, cloud: &[f32]) -> bool {
    let (r, t) = pose(grasps, i);
    let q = panda::MAX_OPENING / 2.0;
    let left = [
        [q, q + panda::FINGER_X],
        [-panda::FINGER_Y, panda::FINGER_Y],
        panda::FINGER_Z,
    ];
    let right = [
        [-q - panda::FINGER_X, -q],
        [-panda::FINGER_Y, panda::FINGER_Y],
        panda::FINGER_Z,
    ];
    // Bounding sphere of all boxes around the origin, for a cheap reject.
    let reach2 = 0.125f32 * 0.125;
    cloud.chunks_exact(3).any(|p| {
        let d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
        if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > reach2 {
            return false;
        }
        // grasp frame: Rᵀ·d (columns of R are the axes)
        let l = [
            r[0] * d[0] + r[3] * d[1] + r[6] * d[2],
            r[1] * d[0] + r[4] * d[1] + r[7] * d[2],
            r[2] * d[0] + r[5] * d[1] + r[8] * d[2],
        ];
        in_box(l, &panda::PALM) || in_box(l, &left) || in_box(l, &right)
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
                let d2: f32 = (0..3).map(|k| (ti[k] - tj[k]).powi(2)).sum();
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
