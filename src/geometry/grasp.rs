//! Geometric grasp terms from the observed cloud, for a hand (`HandModel`, `GeoOptions::hand`, passed to each
//! function that needs it): the scene geometry the terms read
//! (target points, obstacle points, an optional support plane), the open-hand collision test with a clearance
//! margin, the opening measured along the baseline and the re-centring of a grasp between the two surfaces it
//! closes on, the quality terms (antipodality with local normals, pad support, distance of the closing line
//! from the target's centroid, approach against the support plane), the options of these steps
//! (`GeoOptions`) and what a passing grasp is (`Fitted`). Pure CPU: the CPU reference of the scoring kernels
//! (`ops::grasp_score`) and what `grasp::postprocess` runs without them.
//!
//! Frames: everything is in one frame chosen by the caller (the pipeline uses the network's centred frame),
//! metres. A grasp frame is `Frame { r, t }`: r row-major with columns x = baseline (closing axis),
//! y = z × x, z = approach; t = the gripper base (flange). The finger contact line (TCP) is at
//! t + `hand.tcp_depth`·z. Nothing here knows where the cloud came from: no table height, no up axis. The
//! support plane is fitted to the non-target points when a mask says which those are.
//!
//! The arithmetic (glam `Vec3`, f32) keeps the order of the WGSL kernels' reference: sums left to right,
//! `to_world` as t + x·l₀ + y·l₁ + z·l₂.

use glam::Vec3;

use super::cloud::{drop_isolated, drop_sparse, local_normals, voxel_downsample};
use super::hand::{HandBox, HandModel, PANDA};
use super::plane::{fit_plane, Plane};
use super::unit;
use super::view::{estimate_view, VIEW_REGION};

#[inline]
fn v3(a: [f32; 3]) -> Vec3 {
    Vec3::from_array(a)
}

/// A grasp frame: rotation row-major (columns = baseline, approach × baseline, approach) and the gripper base.
/// Plain arrays: the candidate rows the kernels read are laid out the same way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub r: [f32; 9],
    pub t: [f32; 3],
}

impl Frame {
    pub fn axis(&self, c: usize) -> [f32; 3] {
        [self.r[c], self.r[3 + c], self.r[6 + c]]
    }
    #[inline]
    fn axes(&self) -> [Vec3; 3] {
        [v3(self.axis(0)), v3(self.axis(1)), v3(self.axis(2))]
    }
    /// From the axes (columns) and the gripper base.
    fn from_columns(x: Vec3, y: Vec3, z: Vec3, t: Vec3) -> Frame {
        Frame {
            r: [x.x, y.x, z.x, x.y, y.y, z.y, x.z, y.z, z.z],
            t: t.to_array(),
        }
    }
    /// World → grasp frame (Rᵀ·(p − t)).
    #[inline]
    pub fn to_local(&self, p: [f32; 3]) -> [f32; 3] {
        let d = v3(p) - v3(self.t);
        let [x, y, z] = self.axes();
        [x.dot(d), y.dot(d), z.dot(d)]
    }
    #[inline]
    pub fn to_world(&self, l: [f32; 3]) -> [f32; 3] {
        let [x, y, z] = self.axes();
        (v3(self.t) + x * l[0] + y * l[1] + z * l[2]).to_array()
    }
    /// Rotated by `angle` (rad) about the closing line (the x axis through `hand`'s TCP): the TCP stays.
    pub fn tilted(&self, angle: f32, hand: &HandModel) -> Frame {
        if angle == 0.0 {
            return *self;
        }
        let (s, c) = angle.sin_cos();
        let [x, y, z] = self.axes();
        let y2 = c * y + s * z;
        let z2 = c * z - s * y;
        let tcp = v3(self.tcp(hand));
        Frame::from_columns(x, y2, z2, tcp - hand.tcp_depth * z2)
    }
    /// Moved `d` (m) further along the approach.
    pub fn deeper(&self, d: f32) -> Frame {
        Frame {
            r: self.r,
            t: self.to_world([0.0, 0.0, d]),
        }
    }
    /// `hand`'s TCP (middle of the finger contact line).
    pub fn tcp(&self, hand: &HandModel) -> [f32; 3] {
        self.to_world([0.0, 0.0, hand.tcp_depth])
    }
    /// Frame of `hand` from a closing axis, an approach (made orthogonal to it) and the TCP point.
    pub fn from_axes(
        baseline: [f32; 3],
        approach: [f32; 3],
        tcp: [f32; 3],
        hand: &HandModel,
    ) -> Option<Frame> {
        let x = unit(v3(baseline))?;
        let a = v3(approach);
        let z = unit(a - a.dot(x) * x)?;
        let y = z.cross(x);
        Some(Frame::from_columns(x, y, z, v3(tcp) - hand.tcp_depth * z))
    }
}

/// Cell size of the target points' voxel grid (m): finer than the pads' smallest feature the terms look at.
pub const TARGET_VOXEL: f32 = 0.002;
/// Cell size for other obstacle points (m): about the clearance margin; finer buys nothing for the hand test.
pub const OBSTACLE_VOXEL: f32 = 0.003;
/// Radius of the neighbourhood a local normal is fitted to (m).
pub const NORMAL_RADIUS: f32 = 0.006;

/// What the geometric terms read, built once per scene.
#[derive(Clone, Debug)]
pub struct SceneGeometry {
    /// Target points (voxel-downsampled, isolated returns dropped: `cloud::drop_sparse`) and their unit normals (unsigned, PCA of a 6 mm neighbourhood; zero when
    /// the neighbourhood is too small).
    pub target: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Everything the open hand must not touch, except the support's band (`support_band`): target + other
    /// points (downsampled; truly isolated returns dropped, `cloud::drop_isolated`).
    pub obstacles: Vec<[f32; 3]>,
    pub plane: Option<Plane>,
    /// Mean of the target points.
    pub centroid: [f32; 3],
    /// Unit direction from the scene towards the camera that saw it (`view::estimate_view`), for a single-view
    /// cloud with a support plane; None otherwise (no view term in the ranking).
    pub view: Option<[f32; 3]>,
}

/// Support plane inlier band (m) and the least share of the non-target points it must hold to count.
pub const PLANE_TOL: f32 = 0.002;
pub const PLANE_MIN_FRAC: f32 = 0.3;
/// The widest the support's band may grow to (m) from its measured spread (`support_band`).
pub const PLANE_BAND_MAX: f32 = 0.006;

/// The band about the fitted support plane (m) that holds the support's own points: three robust standard
/// deviations (1.4826 × the median absolute height) of the non-target points within `PLANE_BAND_MAX` of it,
/// clamped to [`PLANE_TOL`, `PLANE_BAND_MAX`]. Ideal depth leaves the 2 mm band; a depth camera's table
/// (σ ≈ 1.3 mm at 0.6 m, more at grazing incidence) leaves 15 % of its points outside 2 mm, and those became
/// obstacles that kept the fingertips off the low half of the object.
pub fn support_band(others: &[[f32; 3]], plane: &Plane) -> f32 {
    let mut h: Vec<f32> = others
        .iter()
        .map(|&p| plane.height(p).abs())
        .filter(|&h| h < PLANE_BAND_MAX)
        .collect();
    if h.len() < 16 {
        return PLANE_TOL;
    }
    let mid = h.len() / 2;
    let (_, m, _) = h.select_nth_unstable_by(mid, f32::total_cmp);
    (3.0 * 1.4826 * *m).clamp(PLANE_TOL, PLANE_BAND_MAX)
}

impl SceneGeometry {
    /// `points` N×3 flat, `mask` per point (true = target), one camera's view. Without a mask every point is
    /// the target and no support plane is fitted (an object-only cloud has faces that are no support). With a
    /// support plane the camera's direction is estimated from the points (`view::estimate_view`).
    pub fn new(points: &[f32], mask: Option<&[bool]>) -> SceneGeometry {
        let mut g = Self::with_neighbours(points, mask, &[]);
        if let Some(pl) = g.plane {
            // The points near the target on the estimate's 3 mm grid, and how many of the target's own.
            let c = v3(g.centroid);
            let near = |want: Option<bool>| -> Vec<[f32; 3]> {
                let pts: Vec<[f32; 3]> = points
                    .chunks_exact(3)
                    .enumerate()
                    .filter(|&(i, p)| {
                        want.is_none_or(|w| mask.is_some_and(|m| m[i] == w))
                            && p.iter().all(|v| v.is_finite())
                            && v3([p[0], p[1], p[2]]).distance_squared(c)
                                < VIEW_REGION * VIEW_REGION
                    })
                    .map(|(_, p)| [p[0], p[1], p[2]])
                    .collect();
                voxel_downsample(&pts, OBSTACLE_VOXEL)
            };
            g.view = estimate_view(&near(None), near(Some(true)).len(), g.centroid, pl.n);
        }
        g
    }

    /// `new`, with `neighbours` (N×3 flat, the same frame) as more obstacles: other objects the open hand must
    /// clear that are neither target nor support (no plane is fitted to them), e.g. a segmented frame's other
    /// reconstructions on the image path. Downsampled and filtered as the other obstacles are. No view is
    /// estimated: a reconstruction is no single view.
    pub fn with_neighbours(
        points: &[f32],
        mask: Option<&[bool]>,
        neighbours: &[f32],
    ) -> SceneGeometry {
        let pts: Vec<[f32; 3]> = points
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        let (target, others): (Vec<[f32; 3]>, Vec<[f32; 3]>) = match mask {
            Some(m) if m.iter().any(|&b| b) => {
                let mut t = Vec::new();
                let mut o = Vec::new();
                for (p, &b) in points.chunks_exact(3).zip(m) {
                    let p = [p[0], p[1], p[2]];
                    if p.iter().all(|v| v.is_finite()) {
                        if b {
                            t.push(p)
                        } else {
                            o.push(p)
                        }
                    }
                }
                (t, o)
            }
            _ => (pts, Vec::new()),
        };
        let seen = voxel_downsample(&target, TARGET_VOXEL);
        // Isolated returns (a depth camera's flying pixels) are no contact: they would be phantom surface for
        // the opening, the pads' support, the normals and the centroid. As obstacles they only lose the truly
        // isolated ones (`drop_isolated`): a sparse point may be a thinly seen surface, and dropping it can cost
        // a collision, where keeping a phantom costs a refused grasp.
        let target = drop_sparse(&seen, NORMAL_RADIUS);
        let mut centroid = Vec3::ZERO;
        for p in &target {
            centroid += v3(*p) / target.len() as f32;
        }
        let centroid = centroid.to_array();
        let plane = if others.is_empty() {
            None
        } else {
            fit_plane(&others, PLANE_TOL, PLANE_MIN_FRAC, centroid)
        };
        let band = plane.map_or(PLANE_TOL, |pl| support_band(&others, &pl));
        let rest: Vec<[f32; 3]> = others
            .into_iter()
            .filter(|&p| plane.is_none_or(|pl| pl.height(p) > band))
            .chain(
                neighbours
                    .chunks_exact(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .filter(|p| p.iter().all(|v| v.is_finite())),
            )
            .collect();
        let mut obstacles = seen;
        obstacles.extend(voxel_downsample(&rest, OBSTACLE_VOXEL));
        let obstacles = drop_isolated(&obstacles, NORMAL_RADIUS);
        let normals = local_normals(&target, NORMAL_RADIUS);
        SceneGeometry {
            target,
            normals,
            obstacles,
            plane,
            centroid,
            view: None,
        }
    }
}

/// Does `hand`, open to its `max_opening` at `f`, come within `clearance` of an obstacle point, or within
/// `plane_clearance` of the support plane (any box corner below it)?
pub fn hand_collides(
    f: &Frame,
    hand: &HandModel,
    obstacles: &[[f32; 3]],
    plane: Option<&Plane>,
    clearance: f32,
    plane_clearance: f32,
) -> bool {
    let boxes = hand.boxes(hand.max_opening);
    if let Some(pl) = plane {
        for HandBox { lo, hi } in &boxes {
            for c in 0..8 {
                let l = [
                    if c & 1 == 0 { lo[0] } else { hi[0] },
                    if c & 2 == 0 { lo[1] } else { hi[1] },
                    if c & 4 == 0 { lo[2] } else { hi[2] },
                ];
                if pl.height(f.to_world(l)) < plane_clearance {
                    return true;
                }
            }
        }
    }
    let reach = hand.reach + clearance;
    let reach2 = reach * reach;
    obstacles.iter().any(|&p| {
        let d = v3(p) - v3(f.t);
        if d.dot(d) > reach2 {
            return false;
        }
        let l = f.to_local(p);
        boxes.iter().any(|b| b.contains(l, clearance))
    })
}

/// The part of the target between the open fingers, along the baseline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Opening {
    /// Extent along the grasp x axis (grasp frame, metres): the two surfaces the fingers close on.
    pub x_min: f32,
    pub x_max: f32,
}

impl Opening {
    pub fn width(&self) -> f32 {
        self.x_max - self.x_min
    }
    pub fn mid(&self) -> f32 {
        0.5 * (self.x_min + self.x_max)
    }
}

/// Largest gap (m) along the baseline inside one closed-on piece: a wider gap splits the target points in the
/// closing region into separate pieces (the fingers would close on the piece that holds the contact).
pub const PIECE_GAP: f32 = 0.01;

/// In the closing region of `f` (the slab the pads sweep: |y| ≤ finger half width, pad z range), the connected
/// run of target points along x (gaps ≤ `PIECE_GAP`) that holds the point nearest `x_seed` (grasp frame), within
/// `search` of it. None if the region holds no target point.
pub fn measure_opening(
    f: &Frame,
    hand: &HandModel,
    target: &[[f32; 3]],
    x_seed: f32,
    search: f32,
) -> Option<Opening> {
    OPENING_SCRATCH.with_borrow_mut(|(slab, xs)| {
        slab_points(f, hand, target, x_seed, search, slab);
        xs.clear();
        xs.extend(slab.iter().map(|(_, l)| l[0]));
        opening_of(xs, x_seed)
    })
}

/// Points of a slab: (index, grasp-frame coordinates).
type SlabPoints = Vec<(usize, [f32; 3])>;

thread_local! {
    /// Per-thread scratch of the per-candidate queries: the checks run for every grasp × variant of every frame,
    /// and a fresh Vec for each query was most of a frame's host allocations.
    static OPENING_SCRATCH: std::cell::RefCell<(SlabPoints, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    static TERMS_SCRATCH: std::cell::RefCell<SlabPoints> =
        const { std::cell::RefCell::new(Vec::new()) };
}

/// `measure_opening` on the baseline coordinates `xs` of the slab's points (sorted here).
fn opening_of(xs: &mut [f32], x_seed: f32) -> Option<Opening> {
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f32::total_cmp);
    let mut s = (0..xs.len())
        .min_by(|&a, &b| (xs[a] - x_seed).abs().total_cmp(&(xs[b] - x_seed).abs()))
        .unwrap_or(0);
    let mut e = s;
    while s > 0 && xs[s] - xs[s - 1] <= PIECE_GAP {
        s -= 1;
    }
    while e + 1 < xs.len() && xs[e + 1] - xs[e] <= PIECE_GAP {
        e += 1;
    }
    Some(Opening {
        x_min: xs[s],
        x_max: xs[e],
    })
}

/// Target points (index, grasp-frame coordinates) in the pads' sweep with |x − x_seed| ≤ search, into `out`
/// (cleared first), in target order.
fn slab_points(
    f: &Frame,
    hand: &HandModel,
    target: &[[f32; 3]],
    x_seed: f32,
    search: f32,
    out: &mut SlabPoints,
) {
    let fg = &hand.finger;
    let centre = f.to_world([x_seed, 0.0, 0.5 * (fg.z0 + fg.z1)]);
    let hz = 0.5 * (fg.z1 - fg.z0);
    let rad = (search * search + hz * hz + fg.half_width * fg.half_width).sqrt();
    let rad2 = rad * rad;
    out.clear();
    for (i, &p) in target.iter().enumerate() {
        let d = v3(p) - v3(centre);
        if d.dot(d) > rad2 {
            continue;
        }
        let l = f.to_local(p);
        if l[1].abs() <= fg.half_width
            && l[2] >= fg.z0
            && l[2] <= fg.z1
            && (l[0] - x_seed).abs() <= search
        {
            out.push((i, l));
        }
    }
}

/// Geometric terms of a (centred) grasp, each in [0, 1], higher is better.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Terms {
    /// Mean |n·x| of the points the pads touch (within `CONTACT_BAND` of the two closed-on surfaces).
    pub antipodal: f32,
    /// Share of the pads' (y, z) cells (3 × 6) that hold target points between the fingers, saturating at half.
    pub support: f32,
    /// exp(−(d/σ)²) of the distance d of the closing line from the target's centroid, σ = `CENTROID_SIGMA`.
    pub centroid: f32,
    /// (1 − a·n)/2 for the approach a and the support plane's normal n: 1 straight down onto the support, 0 from
    /// below it; 1 when no support plane is known.
    pub upright: f32,
    /// 1 − |b·n| for the closing axis b: 1 when both fingers close at one height over the support, 0 when one
    /// closes straight above the other; 1 when no support plane is known.
    pub level: f32,
}

/// The narrow term of an opening, in [0, 1]: the share of the hand's stroke the grasp leaves unused,
/// 1 − width / `hand.max_opening`. Not one of the kernels' `Terms`: the ranking (`combined_score`) reads it
/// from the fitted opening. A grasp that
/// closes on a wide part of the object holds it by the pads' edges on faces that the single view saw least of
/// (their far halves are unseen) and drops it more often: on DEV objects 1-80 with D435 noise, grasps wider
/// than 5 cm succeeded in 0.74 of their trials against 0.96 for 2-5 cm ones (0.84 against 0.97 with ideal
/// depth).
pub fn narrow_term(op: &Opening, hand: &HandModel) -> f32 {
    (1.0 - op.width() / hand.max_opening).clamp(0.0, 1.0)
}

/// The view term of a grasp frame, in [0, 1]: (1 − a·v)/2 for the approach a and the direction v towards the
/// camera (`SceneGeometry::view`): 1 approaching along the line of sight, ½ across it, 0 from behind the object;
/// 1 when no view is known. Not one of the kernels' `Terms`: the ranking (`combined_score`) reads it from the
/// fitted frame. A hand that comes along the line of sight sweeps space the camera saw to be empty, and its
/// fingers close on the seen rim; one that comes from the side puts its far finger where the object's unseen
/// back is. On DEV objects 1-80 with ideal depth, grasps whose approach made more than about 55° with the line of
/// sight (a·(−v) < 0.6) collided in 0.15 of their trials and succeeded in 0.81, against no collision and 0.96
/// success within 35° of it (a·(−v) ≥ 0.8).
pub fn view_term(f: &Frame, view: Option<[f32; 3]>) -> f32 {
    view.map_or(1.0, |v| {
        (0.5 * (1.0 - v3(f.axis(2)).dot(v3(v)))).clamp(0.0, 1.0)
    })
}

/// Depth of the surface layer (m) a pad touches on closing.
pub const CONTACT_BAND: f32 = 0.004;
/// Length scale (m) of the centroid term: a grasp this far off the centroid line keeps e⁻¹ of the term.
pub const CENTROID_SIGMA: f32 = 0.04;

/// Terms of grasp `f` of `hand` that closes on `op` (grasp frame of `f`).
pub fn terms(f: &Frame, hand: &HandModel, g: &SceneGeometry, op: &Opening) -> Terms {
    let mid = op.mid();
    let half = 0.5 * op.width() + CONTACT_BAND;
    TERMS_SCRATCH.with_borrow_mut(|pts| {
        slab_points(f, hand, &g.target, mid, half, pts);
        terms_of(f, hand, g, op, pts)
    })
}

/// `terms` given the slab's points around the opening.
fn terms_of(
    f: &Frame,
    hand: &HandModel,
    g: &SceneGeometry,
    op: &Opening,
    pts: &[(usize, [f32; 3])],
) -> Terms {
    let fg = &hand.finger;
    let x = v3(f.axis(0));
    let (mut asum, mut an) = (0f32, 0usize);
    let mut cells = [false; 18];
    for &(i, l) in pts {
        let n = g.normals[i];
        let on_pad =
            (l[0] - op.x_min).abs() <= CONTACT_BAND || (l[0] - op.x_max).abs() <= CONTACT_BAND;
        if on_pad && v3(n).dot(v3(n)) > 0.5 {
            asum += v3(n).dot(x).abs();
            an += 1;
        }
        let cy = (((l[1] + fg.half_width) / (2.0 * fg.half_width)) * 3.0) as usize;
        let cz = (((l[2] - fg.z0) / (fg.z1 - fg.z0)) * 6.0) as usize;
        cells[cy.min(2) * 6 + cz.min(5)] = true;
    }
    let antipodal = if an > 0 { asum / an as f32 } else { 0.0 };
    let filled = cells.iter().filter(|&&c| c).count() as f32 / 18.0;
    let support = (filled / 0.5).min(1.0);
    // Distance of the centroid from the closing line (through the TCP along x).
    let c = f.to_local(g.centroid);
    let d2 = (c[1] * c[1]) + (c[2] - hand.tcp_depth).powi(2);
    let centroid = (-d2 / (CENTROID_SIGMA * CENTROID_SIGMA)).exp();
    let upright = g
        .plane
        .map_or(1.0, |pl| 0.5 * (1.0 - v3(f.axis(2)).dot(v3(pl.n))));
    let level = g.plane.map_or(1.0, |pl| 1.0 - x.dot(v3(pl.n)).abs());
    Terms {
        antipodal,
        support,
        centroid,
        upright,
        level,
    }
}

/// The geometric steps of `grasp::postprocess::postprocess_cloud`.
#[derive(Clone, Debug)]
pub struct GeoOptions {
    /// Clearance (m) the open hand must keep from every cloud point, and from the fitted support plane.
    pub clearance: f32,
    pub plane_clearance: f32,
    /// Move each grasp along its baseline to the middle of the two surfaces it closes on.
    pub centre: bool,
    /// Refuse grasps whose measured opening does not fit the open hand (minus the clearance on both sides).
    pub refuse_wide: bool,
    /// Refuse grasps whose open hand comes within the clearances of the scene (`hand_collides`). Set from
    /// `grasp::postprocess::PostOptions::collision` (`--no-collision`) by the post-processing; the GPU scorer's
    /// kernels always test the hand, so with this off the checks run on the CPU.
    pub collision: bool,
    /// Ranking score = conf^w_conf · antipodal^w_antipodal · support^w_support · centroid^w_centroid ·
    /// upright^w_upright · level^w_level · narrow^w_narrow · view^w_view.
    pub w_conf: f32,
    pub w_antipodal: f32,
    pub w_support: f32,
    pub w_centroid: f32,
    pub w_upright: f32,
    pub w_level: f32,
    pub w_narrow: f32,
    pub w_view: f32,
    /// Variants tried per network grasp (best kept): tilts about the closing line through the TCP (degrees)
    /// and moves deeper along the approach (m); the network's own pose is always tried.
    pub tilts_deg: Vec<f32>,
    pub depths: Vec<f32>,
    /// The hand every check places (its boxes, opening, finger slab and TCP).
    pub hand: HandModel,
}

impl Default for GeoOptions {
    fn default() -> Self {
        GeoOptions {
            clearance: 0.003,
            plane_clearance: 0.004,
            centre: true,
            refuse_wide: true,
            collision: true,
            w_conf: 1.0,
            w_antipodal: 1.0,
            w_support: 1.0,
            w_centroid: 1.0,
            // Prefer approaching down onto the support: a single view sees the tops, not the far sides, so
            // a side grasp's far finger lands on unseen geometry (DEV: collisions 0.057 → 0.028).
            w_upright: 2.0,
            // And a closing line level over it: a tilted one sends the lower finger down the unseen side
            // (DEV objects 1-80: collisions 0.040 → 0.029, s@10 0.916 → 0.933).
            w_level: 2.0,
            // And a narrow opening: wide grasps drop the object (`narrow_term`; DEV objects 1-40 with D435
            // noise: s@1 0.933 → 1.000 at weight 0.5, 0.975 at 1.0).
            w_narrow: 0.5,
            // And along the camera's line of sight, when the cloud says where the camera was (`view_term`; DEV
            // objects 1-80, ideal depth: collisions 0.046 → 0.017, s@10 0.911 → 0.939; D435 noise: collisions
            // 0.016 → 0.008, s@10 0.886 → 0.882).
            w_view: 2.0,
            hand: PANDA,
            tilts_deg: vec![-20.0, 20.0],
            depths: vec![0.01, 0.02],
        }
    }
}

/// A grasp that passed the geometric checks, re-centred.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fitted {
    pub frame: Frame,
    /// The two surfaces the fingers close on, in the fitted frame's x.
    pub opening: Opening,
    /// Fitted-frame x of the surface nearest the network's contact (the contact re-derived from the cloud).
    pub contact_x: f32,
    pub terms: Terms,
}

impl Fitted {
    /// The contact point: on `hand`'s closing line, at the near surface.
    pub fn contact(&self, hand: &HandModel) -> [f32; 3] {
        self.frame.to_world([self.contact_x, 0.0, hand.tcp_depth])
    }
}
