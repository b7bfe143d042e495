//! Geometric scoring of candidate grasp frames (`grasp_candidates` rows): per candidate the whole of
//! `grasp::postprocess::evaluate_frame` — the opening measured in the pads' slab (`geometry::grasp::measure_opening`),
//! the refusal of an opening wider than the open hand, the re-centring, the open-hand collision test
//! (`geometry::grasp::hand_collides`) and the terms (`geometry::grasp::terms`) — with the failing step named.
//!
//! Output: `status` \[n\] u32 (`Status`), `values` \[n, SCORE_STRIDE\] f32 = t (3), width, x_min, x_max, antipodal,
//! support, centroid, upright, contact_x (the near surface, as `Fitted::contact_x`), level. What each status fills: `NoOpening` the candidate's own t and zeros; `TooWide` its own t,
//! the measured width and extent (candidate frame, not centred), zero terms; `Collides` the centred t, width and
//! extent (centred frame when `centre`), zero terms; `Ok` everything, as `evaluate_frame` returns it.
//!
//! Every geometric constant comes from `geometry` (the scene-independent f32 ones as WGSL literals through
//! `ShaderSpec::floats`), none is written in the WGSL. The hand (`GeoOptions::hand`) rides in the params: its
//! opening, finger slab, TCP depth, reach and the boxes of `hand.boxes(hand.max_opening)`, so one compiled kernel
//! serves every hand; `bins` = the opening search's bins for that hand, at most `BINS`.
//!
//! The scene's counts and centroid ride in the params too, or, with `ScoreScene::header`, the kernel reads them
//! from a device header written earlier in the same submission (`ops::cloud_geometry`; the counts clamped to the
//! buffers' rows), so a scene built on the device is scored without a readback.

use crate::geometry::grasp::{
    hand_collides, measure_opening, terms, Fitted, Frame, GeoOptions, Opening, SceneGeometry,
    Terms, CENTROID_SIGMA, CONTACT_BAND, PIECE_GAP,
};
use crate::geometry::hand::{HandBox, HandModel, MAX_HAND_OPENING};
use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::cloud_geometry::HEADER_LEN;
use crate::ops::grasp_candidates::{candidate, CAND_STRIDE};
use crate::params_layout;
use crate::{Error, Result};

/// Floats per row of `values`.
pub const SCORE_STRIDE: usize = 12;
/// The pads' support cells across (y) and along (z) the finger, as `geometry::grasp::terms` lays them out.
pub const CELLS_Y: u32 = 3;
pub const CELLS_Z: u32 = 6;
/// Bin width of the opening search along x: below PIECE_GAP, so all points of one bin lie in one connected run
/// and the run walk over bins equals the CPU's walk over the sorted points.
pub const BIN_W: f32 = PIECE_GAP / 2.0;
/// Bins over the search window ±max_opening of `hand` (+1: the window's far edge and rounding).
pub fn bins_of(hand: &HandModel) -> u32 {
    (4.0 * hand.max_opening / PIECE_GAP) as u32 + 1
}
/// Size of the kernel's workgroup bin arrays (a WGSL constant): enough for the widest opening a hand may have,
/// `MAX_HAND_OPENING` (81 bins, under 1 KB for the three arrays); each dispatch walks only its hand's `bins_of`.
pub const BINS: u32 = (4.0 * MAX_HAND_OPENING / PIECE_GAP) as u32 + 1;
/// Threads per candidate (default; `auto_wg` picks per adapter).
pub const WG: u32 = 64;

/// Why a candidate failed, or that it passed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Status {
    NoOpening = 0,
    TooWide = 1,
    Collides = 2,
    Ok = 3,
}

impl Status {
    pub fn from_u32(v: u32) -> Option<Status> {
        Some(match v {
            0 => Status::NoOpening,
            1 => Status::TooWide,
            2 => Status::Collides,
            3 => Status::Ok,
            _ => return None,
        })
    }
}

/// One scored candidate: its frame after centring (rotation unchanged), the opening and the terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CandidateScore {
    pub status: Status,
    pub frame: Frame,
    pub width: f32,
    pub x_min: f32,
    pub x_max: f32,
    /// Frame x of the surface nearest the contact (`Fitted::contact_x`); meaningful when `Ok`.
    pub contact_x: f32,
    pub terms: Terms,
}

impl CandidateScore {
    /// What `evaluate_frame` returns for this candidate.
    pub fn evaluated(&self) -> Option<Fitted> {
        (self.status == Status::Ok).then_some(Fitted {
            frame: self.frame,
            opening: Opening {
                x_min: self.x_min,
                x_max: self.x_max,
            },
            contact_x: self.contact_x,
            terms: self.terms,
        })
    }
}

/// CPU reference for one candidate: `evaluate_frame`'s steps through the public `geometry::grasp` functions, keeping
/// which step refused it.
pub fn score_candidate_cpu(
    f: Frame,
    x_seed: f32,
    g: &SceneGeometry,
    o: &GeoOptions,
) -> CandidateScore {
    let mut out = CandidateScore {
        status: Status::NoOpening,
        frame: f,
        width: 0.0,
        x_min: 0.0,
        x_max: 0.0,
        contact_x: 0.0,
        terms: Terms::default(),
    };
    let hand = &o.hand;
    let Some(mut op) = measure_opening(&f, hand, &g.target, x_seed, hand.max_opening) else {
        return out;
    };
    // The near surface (the contact's side), decided before centring as `evaluate_frame` does.
    let near_min = (x_seed - op.x_min).abs() <= (x_seed - op.x_max).abs();
    let near = |op: &Opening| if near_min { op.x_min } else { op.x_max };
    out.width = op.width();
    out.x_min = op.x_min;
    out.x_max = op.x_max;
    out.contact_x = near(&op);
    if o.refuse_wide && op.width() > hand.max_opening - 2.0 * o.clearance {
        out.status = Status::TooWide;
        return out;
    }
    let mut f = f;
    if o.centre {
        let m = op.mid();
        f.t = f.to_world([m, 0.0, 0.0]);
        op.x_min -= m;
        op.x_max -= m;
    }
    out.frame = f;
    out.width = op.width();
    out.x_min = op.x_min;
    out.x_max = op.x_max;
    out.contact_x = near(&op);
    if o.collision
        && hand_collides(
            &f,
            hand,
            &g.obstacles,
            g.plane.as_ref(),
            o.clearance,
            o.plane_clearance,
        )
    {
        out.status = Status::Collides;
        return out;
    }
    out.status = Status::Ok;
    out.terms = terms(&f, hand, g, &op);
    out
}

/// CPU reference over a candidate array (`CAND_STRIDE` rows).
pub fn grasp_score_cpu(cand: &[f32], g: &SceneGeometry, o: &GeoOptions) -> Vec<CandidateScore> {
    (0..cand.len() / CAND_STRIDE)
        .map(|k| {
            let (f, x_seed) = candidate(cand, k);
            score_candidate_cpu(f, x_seed, g, o)
        })
        .collect()
}

/// Results from the downloaded `status` / `values` and the candidate rows (for the rotation).
pub fn unpack_scores(cand: &[f32], status: &[u32], values: &[f32]) -> Result<Vec<CandidateScore>> {
    let n = status.len();
    if cand.len() != n * CAND_STRIDE || values.len() != n * SCORE_STRIDE {
        return Err(Error::shape(
            "grasp_score",
            format!(
                "{} candidate floats, {n} statuses, {} values: expected rows of {CAND_STRIDE} and {SCORE_STRIDE}",
                cand.len(),
                values.len()
            ),
        ));
    }
    (0..n)
        .map(|k| {
            let status = Status::from_u32(status[k]).ok_or_else(|| {
                Error::kernel(
                    "grasp_score",
                    format!("candidate {k}: status {:#x}", status[k]),
                )
            })?;
            let (mut frame, _) = candidate(cand, k);
            let v = &values[k * SCORE_STRIDE..(k + 1) * SCORE_STRIDE];
            frame.t = [v[0], v[1], v[2]];
            Ok(CandidateScore {
                status,
                frame,
                width: v[3],
                x_min: v[4],
                x_max: v[5],
                contact_x: v[10],
                terms: Terms {
                    antipodal: v[6],
                    support: v[7],
                    centroid: v[8],
                    upright: v[9],
                    level: v[11],
                },
            })
        })
        .collect()
}

pub static GRASP_SCORE: Shader<ScoreParams> = Shader::new(ShaderSpec {
    name: "grasp_score",
    source: include_str!("../../shaders/grasp_score.wgsl"),
    consts: &[
        ("WG", WG),
        ("BINS", BINS),
        ("CAND_STRIDE", CAND_STRIDE as u32),
        ("SCORE_STRIDE", SCORE_STRIDE as u32),
        ("CELLS_Y", CELLS_Y),
        ("CELLS_Z", CELLS_Z),
    ],
    floats: &[
        ("BIN_W", BIN_W),
        ("PIECE_GAP", PIECE_GAP),
        ("CONTACT_BAND", CONTACT_BAND),
        ("CENTROID_SIGMA", CENTROID_SIGMA),
    ],
    params: params_layout!(ScoreParams {
        n,
        n_target,
        n_obst,
        has_plane,
        plane,
        centroid,
        clearance,
        plane_clearance,
        centre,
        refuse_wide,
        max_opening,
        finger_z0,
        finger_z1,
        finger_half_w,
        tcp_depth,
        reach,
        bins,
        from_header,
        boxes
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ScoreParams {
    n: u32,
    n_target: u32,
    n_obst: u32,
    has_plane: u32,
    plane: [f32; 4],
    centroid: [f32; 4],
    clearance: f32,
    plane_clearance: f32,
    centre: u32,
    refuse_wide: u32,
    max_opening: f32,
    finger_z0: f32,
    finger_z1: f32,
    finger_half_w: f32,
    tcp_depth: f32,
    reach: f32,
    bins: u32,
    from_header: u32,
    boxes: [[f32; 4]; 14],
}

/// The scene as the kernel reads it: GPU tensors and the counts / plane / centroid that go in the params, or,
/// with `header`, the counts and centroid the device wrote (`ops::cloud_geometry::SceneTensors::header`).
pub struct ScoreScene<'a> {
    /// [≥ n_target, 3], [≥ n_target, 3], [≥ n_obst, 3]
    pub target: &'a Tensor,
    pub normals: &'a Tensor,
    pub obstacles: &'a Tensor,
    /// With `header`: the rows of `target` / `normals` and of `obstacles` (the device's counts are clamped to them).
    pub n_target: usize,
    pub n_obst: usize,
    pub plane: Option<crate::geometry::plane::Plane>,
    /// Unused with `header`.
    pub centroid: [f32; 3],
    /// \[HEADER_LEN\] u32 (`ops::cloud_geometry::HEADER_LEN`): n_target, n_obst, status, 0, the centroid's bits, 0.
    pub header: Option<&'a Tensor>,
}

/// Threads per candidate for this adapter: `WG` on a GPU; fewer on a software adapter, where every workgroup
/// barrier is costly (llvmpipe, the shipped scene: about 0.35 s at 16 against 0.55 s at 64).
pub fn auto_wg(ctx: &crate::gpu::Context) -> u32 {
    if ctx.software_forms() {
        16
    } else {
        WG
    }
}

/// GPU scoring of `cand` \[n, CAND_STRIDE\] → (status \[n\] u32, values \[n, SCORE_STRIDE\] f32), `auto_wg` threads
/// per candidate.
pub fn grasp_score(
    st: &mut Stage,
    cand: &Tensor,
    scene: &ScoreScene,
    o: &GeoOptions,
) -> Result<(Tensor, Tensor)> {
    let wg = auto_wg(st.ctx());
    grasp_score_wg(st, cand, scene, o, wg)
}

/// `grasp_score` with `wg` threads per candidate (a power of two ≤ 256).
pub fn grasp_score_wg(
    st: &mut Stage,
    cand: &Tensor,
    scene: &ScoreScene,
    o: &GeoOptions,
    wg: u32,
) -> Result<(Tensor, Tensor)> {
    let n = cand.numel() / CAND_STRIDE;
    if cand.numel() != n * CAND_STRIDE {
        return Err(Error::shape(
            "grasp_score",
            format!("candidates {:?} are not rows of {CAND_STRIDE}", cand.shape),
        ));
    }
    for (name, t, k) in [
        ("target", scene.target, scene.n_target),
        ("normals", scene.normals, scene.n_target),
        ("obstacles", scene.obstacles, scene.n_obst),
    ] {
        if t.numel() < 3 * k {
            return Err(Error::shape(
                "grasp_score",
                format!("{name} {:?} hold fewer than {k} points [{k}, 3]", t.shape),
            ));
        }
    }
    if !wg.is_power_of_two() || !(1..=256).contains(&wg) {
        return Err(Error::kernel(
            "grasp_score",
            format!("{wg} threads per candidate: need a power of two up to 256 (tree reduction)"),
        ));
    }
    let k = st.kernel(&GRASP_SCORE, "grasp_score", &[("WG", wg)])?;
    let status = st.alloc(&[n], DType::U32)?;
    let values = st.alloc(&[n, SCORE_STRIDE], DType::F32)?;
    let hand = &o.hand;
    // A hand that passed `HandModel::validate` fits the bins; anything else would index past them.
    let bins = bins_of(hand);
    if !hand.max_opening.is_finite() || hand.max_opening <= 0.0 || bins > BINS {
        return Err(Error::kernel(
            "grasp_score",
            format!(
                "hand opening {} m: the opening search holds at most {MAX_HAND_OPENING} m",
                hand.max_opening
            ),
        ));
    }
    let mut boxes = [[0f32; 4]; 14];
    for (i, HandBox { lo, hi }) in hand.boxes(hand.max_opening).iter().enumerate() {
        boxes[2 * i] = [lo[0], lo[1], lo[2], 0.0];
        boxes[2 * i + 1] = [hi[0], hi[1], hi[2], 0.0];
    }
    let pl = scene
        .plane
        .map_or([0.0; 4], |p| [p.n[0], p.n[1], p.n[2], p.d]);
    let c = scene.centroid;
    let p = ScoreParams {
        n: n as u32,
        n_target: scene.n_target as u32,
        n_obst: scene.n_obst as u32,
        has_plane: scene.plane.is_some() as u32,
        plane: pl,
        centroid: [c[0], c[1], c[2], 0.0],
        clearance: o.clearance,
        plane_clearance: o.plane_clearance,
        centre: o.centre as u32,
        refuse_wide: o.refuse_wide as u32,
        max_opening: hand.max_opening,
        finger_z0: hand.finger.z0,
        finger_z1: hand.finger.z1,
        finger_half_w: hand.finger.half_width,
        tcp_depth: hand.tcp_depth,
        reach: hand.reach,
        bins,
        from_header: scene.header.is_some() as u32,
        boxes,
    };
    // Without a device header the kernel reads its counts from the params; a stand-in fills the binding.
    let stand_in;
    let header = match scene.header {
        Some(h) => {
            if h.dtype != DType::U32 || h.numel() < HEADER_LEN {
                return Err(Error::shape(
                    "grasp_score",
                    format!(
                        "scene header {:?} {:?}: expected [{HEADER_LEN}] u32",
                        h.shape, h.dtype
                    ),
                ));
            }
            h
        }
        None => {
            stand_in = st.alloc(&[HEADER_LEN], DType::U32)?;
            &stand_in
        }
    };
    st.dispatch_linear(
        &k,
        &p,
        &[
            cand,
            scene.target,
            scene.normals,
            scene.obstacles,
            &status,
            &values,
            header,
        ],
        n as u32,
    )?;
    Ok((status, values))
}
