//! Geometric grasp terms from the observed cloud, for the Franka Panda hand: the scene geometry the terms read
//! (target points, obstacle points, an optional support plane), the open-hand collision test with a clearance
//! margin, the opening measured along the baseline and the re-centring of a grasp between the two surfaces it
//! closes on, the quality terms (antipodality with local normals, pad support, distance of the closing line
//! from the target's centroid, approach against the support plane), the options of these steps
//! (`GeoOptions`) and what a passing grasp is (`Fitted`). Pure CPU: the CPU reference of the scoring kernels
//! (`ops::grasp_score`) and what `grasp::postprocess` runs without them (re-exported there as
//! `geometry::grasp`).
//!
//! Frames: everything is in one frame chosen by the caller (the pipeline uses the network's centred frame),
//! metres. A grasp frame is `Frame { r, t }`: r row-major with columns x = baseline (closing axis),
//! y = z × x, z = approach; t = the gripper base (flange). The finger contact line (TCP) is at t + 0.1034·z.
//! Nothing here knows where the cloud came from: no table height, no up axis. The support plane is fitted to
//! the non-target points when a mask says which those are.

use std::collections::HashMap;

/// Franka Panda hand, gripper-base frame (from the Franka collision meshes `hand.obj` / `finger.obj`), metres.
pub mod hand {
    /// Gripper base → finger contact line (TCP) along the approach.
    pub const TCP_DEPTH: f32 = 0.1034;
    /// The hand opens fully (0.08 m) before it closes.
    pub const MAX_OPENING: f32 = 0.08;
    /// Fingers: inner face at |x| = opening/2, 0.021 wide (y), from z = 0.0584 to the tip at z = 0.1122; a pad
    /// 0.0145 thick over the whole length, and a base block 0.0264 thick below z = 0.0854.
    pub const FINGER_Z0: f32 = 0.0584;
    pub const FINGER_Z1: f32 = 0.1122;
    pub const FINGER_HALF_W: f32 = 0.0105;
    pub const PAD_T: f32 = 0.0145;
    pub const BASE_T: f32 = 0.0264;
    pub const BASE_Z1: f32 = 0.0854;
    /// Hand body boxes (lo, hi): flange plate, palm, and a stub for the last arm link behind the flange.
    pub const BODY: [([f32; 3], [f32; 3]); 3] = [
        ([-0.102, -0.0316, -0.010], [0.102, 0.0316, 0.010]),
        ([-0.102, -0.021, 0.010], [0.102, 0.021, 0.066]),
        ([-0.045, -0.045, -0.100], [0.045, 0.045, -0.010]),
    ];
    /// Every box of the hand open to `opening`, (lo, hi) in the gripper-base frame.
    pub fn boxes(opening: f32) -> [([f32; 3], [f32; 3]); 7] {
        let o = opening / 2.0;
        let w = FINGER_HALF_W;
        [
            BODY[0],
            BODY[1],
            BODY[2],
            ([o, -w, FINGER_Z0], [o + PAD_T, w, FINGER_Z1]),
            ([o, -w, FINGER_Z0], [o + BASE_T, w, BASE_Z1]),
            ([-o - PAD_T, -w, FINGER_Z0], [-o, w, FINGER_Z1]),
            ([-o - BASE_T, -w, FINGER_Z0], [-o, w, BASE_Z1]),
        ]
    }
    /// Radius around the gripper base that holds every box (farthest corner: a fingertip, ≈ 0.125 m).
    pub const REACH: f32 = 0.13;
}

#[inline]
pub fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(v: [f32; 3]) -> Option<[f32; 3]> {
    let l = dot(v, v).sqrt();
    (l > 1e-12 && l.is_finite()).then(|| [v[0] / l, v[1] / l, v[2] / l])
}

/// A grasp frame: rotation row-major (columns = baseline, approach × baseline, approach) and the gripper base.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub r: [f32; 9],
    pub t: [f32; 3],
}

impl Frame {
    pub fn axis(&self, c: usize) -> [f32; 3] {
        [self.r[c], self.r[3 + c], self.r[6 + c]]
    }
    /// World → grasp frame (Rᵀ·(p − t)).
    #[inline]
    pub fn to_local(&self, p: [f32; 3]) -> [f32; 3] {
        let d = sub(p, self.t);
        let r = &self.r;
        [
            r[0] * d[0] + r[3] * d[1] + r[6] * d[2],
            r[1] * d[0] + r[4] * d[1] + r[7] * d[2],
            r[2] * d[0] + r[5] * d[1] + r[8] * d[2],
        ]
    }
    #[inline]
    pub fn to_world(&self, l: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            self.t[0] + r[0] * l[0] + r[1] * l[1] + r[2] * l[2],
            self.t[1] + r[3] * l[0] + r[4] * l[1] + r[5] * l[2],
            self.t[2] + r[6] * l[0] + r[7] * l[1] + r[8] * l[2],
        ]
    }
    /// Rotated by `angle` (rad) about the closing line (the x axis through the TCP): the TCP stays.
    pub fn tilted(&self, angle: f32) -> Frame {
        if angle == 0.0 {
            return *self;
        }
        let (s, c) = angle.sin_cos();
        let (y, z) = (self.axis(1), self.axis(2));
        let y2 = [
            c * y[0] + s * z[0],
            c * y[1] + s * z[1],
            c * y[2] + s * z[2],
        ];
        let z2 = [
            c * z[0] - s * y[0],
            c * z[1] - s * y[1],
            c * z[2] - s * y[2],
        ];
        let tcp = self.tcp();
        let x = self.axis(0);
        Frame {
            r: [x[0], y2[0], z2[0], x[1], y2[1], z2[1], x[2], y2[2], z2[2]],
            t: [
                tcp[0] - hand::TCP_DEPTH * z2[0],
                tcp[1] - hand::TCP_DEPTH * z2[1],
                tcp[2] - hand::TCP_DEPTH * z2[2],
            ],
        }
    }
    /// Moved `d` (m) further along the approach.
    pub fn deeper(&self, d: f32) -> Frame {
        Frame {
            r: self.r,
            t: self.to_world([0.0, 0.0, d]),
        }
    }
    /// The TCP (middle of the finger contact line).
    pub fn tcp(&self) -> [f32; 3] {
        self.to_world([0.0, 0.0, hand::TCP_DEPTH])
    }
    /// Frame from a closing axis, an approach (made orthogonal to it) and the TCP point.
    pub fn from_axes(baseline: [f32; 3], approach: [f32; 3], tcp: [f32; 3]) -> Option<Frame> {
        let x = normalize(baseline)?;
        let z = normalize(sub(approach, {
            let d = dot(approach, x);
            [d * x[0], d * x[1], d * x[2]]
        }))?;
        let y = cross(z, x);
        let t = [
            tcp[0] - hand::TCP_DEPTH * z[0],
            tcp[1] - hand::TCP_DEPTH * z[1],
            tcp[2] - hand::TCP_DEPTH * z[2],
        ];
        Some(Frame {
            r: [x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]],
            t,
        })
    }
}

/// A plane n·p + d = 0 with n pointing to the free side (towards the target).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub n: [f32; 3],
    pub d: f32,
}

impl Plane {
    #[inline]
    pub fn height(&self, p: [f32; 3]) -> f32 {
        dot(self.n, p) + self.d
    }
}

/// Voxel-grid downsampling: the first point of each occupied cell (keeps the order, deterministic).
pub fn voxel_downsample(points: &[[f32; 3]], cell: f32) -> Vec<[f32; 3]> {
    let mut seen: HashMap<[i32; 3], ()> = HashMap::with_capacity(points.len() / 2);
    let mut out = Vec::new();
    for &p in points {
        let k = [
            (p[0] / cell).floor() as i32,
            (p[1] / cell).floor() as i32,
            (p[2] / cell).floor() as i32,
        ];
        if seen.insert(k, ()).is_none() {
            out.push(p);
        }
    }
    out
}

/// Small deterministic RNG for the plane fit (splitmix64).
struct Mix(u64);
impl Mix {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) % n.max(1) as u64) as usize
    }
}

/// The dominant plane of `points` (RANSAC, 200 fixed-seed hypotheses, inlier band `tol`), if it holds at least
/// `min_frac` of them; oriented so that `towards` lies on its positive side. The plane is refined by a
/// least-squares fit (PCA) of its inliers.
pub fn fit_plane(points: &[[f32; 3]], tol: f32, min_frac: f32, towards: [f32; 3]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    // Hypotheses are scored on at most 2000 points (spread over the array) to bound the cost.
    let step = (points.len() / 2000).max(1);
    let probe: Vec<[f32; 3]> = points.iter().step_by(step).copied().collect();
    let mut rng = Mix(0x5eed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..200 {
        let (a, b, c) = (
            probe[rng.below(probe.len())],
            probe[rng.below(probe.len())],
            probe[rng.below(probe.len())],
        );
        let Some(n) = normalize(cross(sub(b, a), sub(c, a))) else {
            continue;
        };
        let pl = Plane { n, d: -dot(n, a) };
        let count = probe.iter().filter(|&&p| pl.height(p).abs() < tol).count();
        if best.is_none_or(|(k, _)| count > k) {
            best = Some((count, pl));
        }
    }
    let (count, pl) = best?;
    if (count as f32) < min_frac * probe.len() as f32 {
        return None;
    }
    let inl: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|&p| pl.height(p).abs() < tol)
        .collect();
    let (c, n) = pca_normal(&inl)?;
    let mut pl = Plane { n, d: -dot(n, c) };
    if pl.height(towards) < 0.0 {
        pl = Plane {
            n: [-n[0], -n[1], -n[2]],
            d: -pl.d,
        };
    }
    Some(pl)
}

/// Centroid and the least-variance direction (unit) of a point set (power iteration on the shifted covariance).
pub fn pca_normal(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut c = [0f64; 3];
    for p in points {
        for k in 0..3 {
            c[k] += p[k] as f64;
        }
    }
    c.iter_mut().for_each(|v| *v /= n);
    let mut m = [[0f64; 3]; 3];
    for p in points {
        let d = [p[0] as f64 - c[0], p[1] as f64 - c[1], p[2] as f64 - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += d[i] * d[j];
            }
        }
    }
    let cf = [c[0] as f32, c[1] as f32, c[2] as f32];
    smallest_eigvec(m).map(|v| (cf, v))
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 (power iteration on trace·I − M).
fn smallest_eigvec(m: [[f64; 3]; 3]) -> Option<[f32; 3]> {
    let tr = m[0][0] + m[1][1] + m[2][2];
    if tr.is_nan() || tr <= 0.0 {
        return None;
    }
    let mut s = [[0f64; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            s[i][j] = if i == j { tr } else { 0.0 } - m[i][j];
        }
    }
    // Start from the row of the cofactor-ish guess: the axis with the least variance.
    let k = (0..3)
        .min_by(|&a, &b| m[a][a].total_cmp(&m[b][b]))
        .unwrap_or(0);
    let mut v = [0f64; 3];
    v[k] = 1.0;
    v[(k + 1) % 3] = 0.1;
    for _ in 0..40 {
        let w = [
            s[0][0] * v[0] + s[0][1] * v[1] + s[0][2] * v[2],
            s[1][0] * v[0] + s[1][1] * v[1] + s[1][2] * v[2],
            s[2][0] * v[0] + s[2][1] * v[1] + s[2][2] * v[2],
        ];
        let l = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if l.is_nan() || l <= 0.0 {
            return None;
        }
        v = [w[0] / l, w[1] / l, w[2] / l];
    }
    Some([v[0] as f32, v[1] as f32, v[2] as f32])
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
    /// Target points (voxel-downsampled) and their unit normals (unsigned, PCA of a 6 mm neighbourhood; zero when
    /// the neighbourhood is too small).
    pub target: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Everything the open hand must not touch, except the support plane's inliers: target + other points.
    pub obstacles: Vec<[f32; 3]>,
    pub plane: Option<Plane>,
    /// Mean of the target points.
    pub centroid: [f32; 3],
}

/// Support plane inlier band (m) and the least share of the non-target points it must hold to count.
pub const PLANE_TOL: f32 = 0.002;
pub const PLANE_MIN_FRAC: f32 = 0.3;

impl SceneGeometry {
    /// `points` N×3 flat, `mask` per point (true = target). Without a mask every point is the target and no
    /// support plane is fitted (an object-only cloud has faces that are no support).
    pub fn new(points: &[f32], mask: Option<&[bool]>) -> SceneGeometry {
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
        let target = voxel_downsample(&target, TARGET_VOXEL);
        let mut centroid = [0f32; 3];
        for p in &target {
            for k in 0..3 {
                centroid[k] += p[k] / target.len() as f32;
            }
        }
        let plane = if others.is_empty() {
            None
        } else {
            fit_plane(&others, PLANE_TOL, PLANE_MIN_FRAC, centroid)
        };
        let rest: Vec<[f32; 3]> = others
            .into_iter()
            .filter(|&p| plane.is_none_or(|pl| pl.height(p) > PLANE_TOL))
            .collect();
        let mut obstacles = target.clone();
        obstacles.extend(voxel_downsample(&rest, OBSTACLE_VOXEL));
        let normals = local_normals(&target, NORMAL_RADIUS);
        SceneGeometry {
            target,
            normals,
            obstacles,
            plane,
            centroid,
        }
    }
}

/// Unsigned unit normal of each point from the PCA of its neighbours within `radius` (zero vector when fewer
/// than 5 neighbours). A uniform grid of `radius` cells keeps this linear in the point count.
pub fn local_normals(points: &[[f32; 3]], radius: f32) -> Vec<[f32; 3]> {
    let key = |p: [f32; 3]| {
        [
            (p[0] / radius).floor() as i32,
            (p[1] / radius).floor() as i32,
            (p[2] / radius).floor() as i32,
        ]
    };
    let mut grid: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
    for (i, &p) in points.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i as u32);
    }
    let r2 = radius * radius;
    let mut nb = Vec::new();
    points
        .iter()
        .map(|&p| {
            nb.clear();
            let k = key(p);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(v) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &j in v {
                                let q = points[j as usize];
                                let d = sub(q, p);
                                if dot(d, d) <= r2 {
                                    nb.push(q);
                                }
                            }
                        }
                    }
                }
            }
            if nb.len() < 5 {
                return [0.0; 3];
            }
            pca_normal(&nb).map_or([0.0; 3], |(_, n)| n)
        })
        .collect()
}

/// Does the hand, open to `hand::MAX_OPENING` at `f`, come within `clearance` of an obstacle point, or within
/// `plane_clearance` of the support plane (any box corner below it)?
pub fn hand_collides(
    f: &Frame,
    obstacles: &[[f32; 3]],
    plane: Option<&Plane>,
    clearance: f32,
    plane_clearance: f32,
) -> bool {
    let boxes = hand::boxes(hand::MAX_OPENING);
    if let Some(pl) = plane {
        for (lo, hi) in &boxes {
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
    let reach = hand::REACH + clearance;
    let reach2 = reach * reach;
    obstacles.iter().any(|&p| {
        let d = sub(p, f.t);
        if dot(d, d) > reach2 {
            return false;
        }
        let l = f.to_local(p);
        boxes
            .iter()
            .any(|(lo, hi)| (0..3).all(|k| l[k] >= lo[k] - clearance && l[k] <= hi[k] + clearance))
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
    target: &[[f32; 3]],
    x_seed: f32,
    search: f32,
) -> Option<Opening> {
    let mut xs = slab_points(f, target, x_seed, search)
        .into_iter()
        .map(|(_, l)| l[0])
        .collect::<Vec<f32>>();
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

/// Target points (index, grasp-frame coordinates) in the pads' sweep with |x − x_seed| ≤ search.
fn slab_points(f: &Frame, target: &[[f32; 3]], x_seed: f32, search: f32) -> Vec<(usize, [f32; 3])> {
    let centre = f.to_world([x_seed, 0.0, 0.5 * (hand::FINGER_Z0 + hand::FINGER_Z1)]);
    let hz = 0.5 * (hand::FINGER_Z1 - hand::FINGER_Z0);
    let rad = (search * search + hz * hz + hand::FINGER_HALF_W * hand::FINGER_HALF_W).sqrt();
    let rad2 = rad * rad;
    let mut out = Vec::new();
    for (i, &p) in target.iter().enumerate() {
        let d = sub(p, centre);
        if dot(d, d) > rad2 {
            continue;
        }
        let l = f.to_local(p);
        if l[1].abs() <= hand::FINGER_HALF_W
            && l[2] >= hand::FINGER_Z0
            && l[2] <= hand::FINGER_Z1
            && (l[0] - x_seed).abs() <= search
        {
            out.push((i, l));
        }
    }
    out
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

/// Depth of the surface layer (m) a pad touches on closing.
pub const CONTACT_BAND: f32 = 0.004;
/// Length scale (m) of the centroid term: a grasp this far off the centroid line keeps e⁻¹ of the term.
pub const CENTROID_SIGMA: f32 = 0.04;

/// Terms of grasp `f` that closes on `op` (grasp frame of `f`).
pub fn terms(f: &Frame, g: &SceneGeometry, op: &Opening) -> Terms {
    let mid = op.mid();
    let half = 0.5 * op.width() + CONTACT_BAND;
    let pts = slab_points(f, &g.target, mid, half);
    let x = f.axis(0);
    let (mut asum, mut an) = (0f32, 0usize);
    let mut cells = [false; 18];
    for &(i, l) in &pts {
        let n = g.normals[i];
        let on_pad =
            (l[0] - op.x_min).abs() <= CONTACT_BAND || (l[0] - op.x_max).abs() <= CONTACT_BAND;
        if on_pad && dot(n, n) > 0.5 {
            asum += dot(n, x).abs();
            an += 1;
        }
        let cy = (((l[1] + hand::FINGER_HALF_W) / (2.0 * hand::FINGER_HALF_W)) * 3.0) as usize;
        let cz = (((l[2] - hand::FINGER_Z0) / (hand::FINGER_Z1 - hand::FINGER_Z0)) * 6.0) as usize;
        cells[cy.min(2) * 6 + cz.min(5)] = true;
    }
    let antipodal = if an > 0 { asum / an as f32 } else { 0.0 };
    let filled = cells.iter().filter(|&&c| c).count() as f32 / 18.0;
    let support = (filled / 0.5).min(1.0);
    // Distance of the centroid from the closing line (through the TCP along x).
    let c = f.to_local(g.centroid);
    let d2 = (c[1] * c[1]) + (c[2] - hand::TCP_DEPTH).powi(2);
    let centroid = (-d2 / (CENTROID_SIGMA * CENTROID_SIGMA)).exp();
    let upright = g.plane.map_or(1.0, |pl| 0.5 * (1.0 - dot(f.axis(2), pl.n)));
    let level = g.plane.map_or(1.0, |pl| 1.0 - dot(f.axis(0), pl.n).abs());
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
    /// Ranking score = conf^w_conf · antipodal^w_antipodal · support^w_support · centroid^w_centroid ·
    /// upright^w_upright · level^w_level.
    pub w_conf: f32,
    pub w_antipodal: f32,
    pub w_support: f32,
    pub w_centroid: f32,
    pub w_upright: f32,
    pub w_level: f32,
    /// Keep only grasps above `threshold` when there is at least one (else all valid ones, flagged).
    pub hard_threshold: bool,
    /// Variants tried per network grasp (best kept): tilts about the closing line through the TCP (degrees)
    /// and moves deeper along the approach (m); the network's own pose is always tried.
    pub tilts_deg: Vec<f32>,
    pub depths: Vec<f32>,
}

impl Default for GeoOptions {
    fn default() -> Self {
        GeoOptions {
            clearance: 0.003,
            plane_clearance: 0.004,
            centre: true,
            refuse_wide: true,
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
            hard_threshold: false,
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
    /// The contact point: on the closing line, at the near surface.
    pub fn contact(&self) -> [f32; 3] {
        self.frame.to_world([self.contact_x, 0.0, hand::TCP_DEPTH])
    }
}
