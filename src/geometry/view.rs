//! The viewpoint of a single-view cloud, from its points alone (`estimate_view`): the direction towards the
//! camera that took it. A grasp-cloud input is often in a world frame (a table's, a robot's) that says nothing of
//! where the camera was, yet which side of the object the camera saw is what tells the seen surfaces from the
//! unseen ones.
//!
//! The rule: a depth camera sees one surface per ray, so along the true viewing direction no observed point lies
//! behind another (beyond noise, flying pixels and the perspective's spread); along another direction the table
//! behind the object, the object's rim or both sides of a curved cap overlap. `estimate_view` picks, among
//! directions on the free side of the support plane, the one that leaves the fewest points hidden behind another
//! point of their column. Orthographic: at 0.4–1 m from a grasp-sized object the rays through it spread by a few
//! degrees, which bounds the estimate's accuracy: on the first 12 DEV scenes of the grasp benchmark the error was
//! 1–8° (one 14°, a flat object) with ideal depth or its D435 noise, and on ray-cast boxes and cylinders
//! (`tests/grasp_view.rs`) up to about 12°. The ranking's use (`grasp::view_term`) needs the side, not the degree:
//! 15° moves the term of an approach along the line of sight by 2 %.

use glam::Vec3;

use super::unit;

/// Radius (m) about the target's centroid of the points the estimate reads: the object and the table around it,
/// with the object's occlusion shadow (as long as the object is tall at a 45° view, so 0.2 m holds it for
/// objects a parallel-jaw hand can grasp).
pub const VIEW_REGION: f32 = 0.2;
/// Column size (m) across the viewing direction: above the point spacing of a depth camera at 0.6 m (≈ 1 mm)
/// and of the 3 mm voxels the estimate reads, so that a seen surface fills its columns.
pub const VIEW_CELL: f32 = 0.004;
/// A point more than this (m) behind the nearest point of its column counts as hidden: above the depth noise
/// of a depth camera (σ ≈ 1–3 mm at 0.4–0.8 m) and a surface's spread within one column at grazing view.
pub const VIEW_GAP: f32 = 0.01;
/// Above this many hidden points (`view_cost`) at the best direction, as a share of the target's points, the
/// cloud is no single view (a fused or reconstructed cloud): no direction is returned. Ray-cast single views of
/// boxes and cylinders leave below 20 % of their target points' count hidden (table points at the silhouette,
/// the perspective); a closed object seen from all sides about 75 % (its far half, and the table behind it).
pub const VIEW_MAX_COST: f32 = 0.4;
/// Coarse directions on the hemisphere (spacing ≈ 7°), then three refinements about the best.
const VIEW_COARSE: usize = 400;

/// Per-direction scratch of `view_cost`: the per-column nearest depths and each point's (column, depth).
#[derive(Default)]
struct Scratch {
    nearest: Vec<f32>,
    cells: Vec<(u32, f32)>,
}

/// The estimate's cost of direction `d` (towards the camera, orthographic columns along it): the points of
/// `points` more than `VIEW_GAP` behind the nearest one of their `VIEW_CELL` column, over a square grid of
/// ±`VIEW_REGION` about `centre`. The count stops once it passes `bound` (a direction no better than the best so
/// far needs no exact cost).
fn view_cost(points: &[[f32; 3]], centre: Vec3, d: Vec3, bound: usize, s: &mut Scratch) -> usize {
    let side = (2.0 * VIEW_REGION / VIEW_CELL).ceil() as usize + 1;
    s.nearest.clear();
    s.nearest.resize(side * side, f32::NEG_INFINITY);
    s.cells.clear();
    let (u, w) = d.any_orthonormal_pair();
    for &p in points {
        let q = Vec3::from_array(p) - centre;
        let i = ((q.dot(u) + VIEW_REGION) / VIEW_CELL).floor();
        let j = ((q.dot(w) + VIEW_REGION) / VIEW_CELL).floor();
        if i >= 0.0 && j >= 0.0 && (i as usize) < side && (j as usize) < side {
            let (k, t) = (i as usize * side + j as usize, q.dot(d));
            s.nearest[k] = s.nearest[k].max(t);
            s.cells.push((k as u32, t));
        }
    }
    let mut hidden = 0;
    for &(k, t) in &s.cells {
        if t < s.nearest[k as usize] - VIEW_GAP {
            hidden += 1;
            if hidden > bound {
                break;
            }
        }
    }
    hidden
}

/// The unit direction from `centre` towards the camera of a single-view cloud, on the side of `up` (the support
/// plane's normal, towards the target: the camera saw the table from the object's side). `points` are the
/// cloud's points within `VIEW_REGION` of `centre` (downsampled; others are ignored), of which `n_target` are
/// the target's. None when there are too few target points or the best direction's cost is still above
/// `VIEW_MAX_COST` × `n_target` (not one view).
pub fn estimate_view(
    points: &[[f32; 3]],
    n_target: usize,
    centre: [f32; 3],
    up: [f32; 3],
) -> Option<[f32; 3]> {
    let centre = Vec3::from_array(centre);
    let up = unit(Vec3::from_array(up))?;
    if n_target < 64 {
        return None;
    }
    let mut scratch = Scratch::default();
    let mut cost = |d: Vec3, bound: usize| view_cost(points, centre, d, bound, &mut scratch);
    // Fibonacci directions on the hemisphere about `up` (excluding a 3° band at the horizon: a camera level with
    // the support sees no table).
    let t = up.any_orthonormal_pair();
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let mut best: Option<(usize, Vec3)> = None;
    for i in 0..VIEW_COARSE {
        let z = 1.0 - (i as f32 + 0.5) / VIEW_COARSE as f32 * (1.0 - 0.05);
        let r = (1.0 - z * z).sqrt();
        let ph = golden * i as f32;
        let d = up * z + t.0 * (r * ph.cos()) + t.1 * (r * ph.sin());
        let c = cost(d, best.map_or(usize::MAX, |(b, _)| b));
        if best.is_none_or(|(b, _)| c < b) {
            best = Some((c, d));
        }
    }
    let (mut bc, mut bd) = best?;
    // Refine: rings of 8 directions at 4°, 2° and 1° about the best so far.
    for step_deg in [4f32, 2.0, 1.0] {
        let (u, w) = bd.any_orthonormal_pair();
        let (s, c) = step_deg.to_radians().sin_cos();
        let around = bd;
        for k in 0..8 {
            let ph = k as f32 * std::f32::consts::FRAC_PI_4;
            let d = (around * c + (u * ph.cos() + w * ph.sin()) * s).normalize();
            if d.dot(up) <= 0.0 {
                continue;
            }
            let cd = cost(d, bc);
            if cd < bc {
                (bc, bd) = (cd, d);
            }
        }
    }
    (bc as f32 <= VIEW_MAX_COST * n_target as f32).then(|| bd.to_array())
}
