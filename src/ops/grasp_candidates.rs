//! Candidate grasp frames for the geometric scoring (`grasp_score`): every network grasp × every variant
//! (moved deeper along the approach, tilted about the closing line through the TCP), built exactly as
//! `grasp::postprocess::best_variant` builds them: `Frame::tilted(angle).deeper(depth)` of the network pose, with
//! `x_seed` = the contact point's x in the network pose's own frame. Order: grasp-major, then the variants in the
//! order `variants_of` lists them (depth-major, then tilt: `best_variant`'s loops).
//!
//! Output row (`CAND_STRIDE` floats): rotation row-major 0..9, gripper base t 9..12, x_seed 12, zeros 13..16.

use crate::geometry::grasp::{Frame, GeoOptions};
use crate::geometry::hand::HandModel;
use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::build_grasps::{pose, GRASP_STRIDE};
use crate::params_layout;
use crate::{Error, Result};

/// Threads per workgroup (one candidate each).
const WG: u32 = 64;
/// Floats per candidate row.
pub const CAND_STRIDE: usize = 16;
/// Most variants one dispatch takes (they ride in the uniform; the default options make 9).
pub const MAX_VARIANTS: usize = 32;
/// Where `postprocess::pose` reads the 4×4 pose and `evaluate_grasp` the contact point in a grasp row
/// (`build_grasps` layout); the tests check the kernel against those functions, so a move cannot go unnoticed.
pub const POSE_OFFSET: usize = 16;
pub const CONTACT_OFFSET: usize = 10;

/// One variant: moved `depth` m deeper after a tilt of `tilt` rad about the closing line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Variant {
    pub depth: f32,
    pub tilt: f32,
}

/// The variants `best_variant` tries for `o`, in its loop order: the network's own pose first, then depth-major
/// (0, then each non-zero depth), tilt-minor (0, then each non-zero tilt, degrees → radians as it converts).
pub fn variants_of(o: &GeoOptions) -> Vec<Variant> {
    let mut v = Vec::new();
    for &d in std::iter::once(&0.0).chain(o.depths.iter().filter(|&&d| d != 0.0)) {
        for &a in std::iter::once(&0.0).chain(o.tilts_deg.iter().filter(|&&a| a != 0.0)) {
            v.push(Variant {
                depth: d,
                tilt: a.to_radians(),
            });
        }
    }
    v
}

/// CPU reference: `n_grasps × variants.len()` rows of `CAND_STRIDE` from the first `n_grasps` rows of `grasps`,
/// tilted about `hand`'s TCP.
pub fn grasp_candidates_cpu(
    grasps: &[f32],
    n_grasps: usize,
    variants: &[Variant],
    hand: &HandModel,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(n_grasps * variants.len() * CAND_STRIDE);
    for i in 0..n_grasps {
        let (r, t) = pose(grasps, i);
        let f0 = Frame { r, t };
        let row = &grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
        let c = &row[CONTACT_OFFSET..CONTACT_OFFSET + 3];
        let x_seed = f0.to_local([c[0], c[1], c[2]])[0];
        for v in variants {
            let f = f0.tilted(v.tilt, hand).deeper(v.depth);
            out.extend_from_slice(&f.r);
            out.extend_from_slice(&f.t);
            out.push(x_seed);
            out.extend_from_slice(&[0.0; CAND_STRIDE - 13]);
        }
    }
    out
}

/// The frame and x_seed of candidate row `k` of a candidate array.
pub fn candidate(cand: &[f32], k: usize) -> (Frame, f32) {
    let c = &cand[k * CAND_STRIDE..(k + 1) * CAND_STRIDE];
    let mut r = [0f32; 9];
    r.copy_from_slice(&c[..9]);
    (
        Frame {
            r,
            t: [c[9], c[10], c[11]],
        },
        c[12],
    )
}

pub static GRASP_CANDIDATES: Shader<CandParams> = Shader::new(ShaderSpec {
    name: "grasp_candidates",
    source: include_str!("../../shaders/grasp_candidates.wgsl"),
    consts: &[
        ("WG", WG),
        ("MAX_VARIANTS", MAX_VARIANTS as u32),
        ("GRASP_STRIDE", GRASP_STRIDE as u32),
        ("POSE_OFFSET", POSE_OFFSET as u32),
        ("CONTACT_OFFSET", CONTACT_OFFSET as u32),
        ("CAND_STRIDE", CAND_STRIDE as u32),
    ],
    floats: &[],
    params: params_layout!(CandParams {
        n,
        nv,
        tcp_depth,
        _b,
        variants
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CandParams {
    n: u32,
    nv: u32,
    /// The hand's TCP depth (the tilts turn about its contact line).
    tcp_depth: f32,
    _b: u32,
    variants: [[f32; 4]; MAX_VARIANTS],
}

/// GPU candidates: `grasps` [≥ n_grasps, GRASP_STRIDE] → [n_grasps · variants.len(), CAND_STRIDE], tilted about
/// `hand`'s TCP.
pub fn grasp_candidates(
    st: &mut Stage,
    grasps: &Tensor,
    n_grasps: usize,
    variants: &[Variant],
    hand: &HandModel,
) -> Result<Tensor> {
    if grasps.numel() < n_grasps * GRASP_STRIDE {
        return Err(Error::shape(
            "grasp_candidates",
            format!(
                "grasps {:?} hold fewer than {n_grasps} rows of {GRASP_STRIDE}",
                grasps.shape
            ),
        ));
    }
    if variants.is_empty() || variants.len() > MAX_VARIANTS {
        return Err(Error::shape(
            "grasp_candidates",
            format!("{} variants, expected 1..={MAX_VARIANTS}", variants.len()),
        ));
    }
    let k = st.kernel(&GRASP_CANDIDATES, "grasp_candidates", &[])?;
    let m = n_grasps * variants.len();
    let out = st.alloc(&[m, CAND_STRIDE], DType::F32)?;
    let mut p = CandParams {
        n: n_grasps as u32,
        nv: variants.len() as u32,
        tcp_depth: hand.tcp_depth,
        _b: 0,
        variants: [[0.0; 4]; MAX_VARIANTS],
    };
    for (dst, v) in p.variants.iter_mut().zip(variants) {
        // Rust's sin/cos (what Frame::tilted uses), so the GPU's own transcendental accuracy does not enter.
        let (s, c) = v.tilt.sin_cos();
        *dst = [v.depth, s, c, if v.tilt != 0.0 { 1.0 } else { 0.0 }];
    }
    st.dispatch_linear(&k, &p, &[grasps, &out], (m as u32).div_ceil(WG))?;
    Ok(out)
}
