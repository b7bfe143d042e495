//! Grasp construction from the head outputs (cgn-pytorch `forward` + `build_6d_grasps`):
//! b = z1/‖z1‖; a = normalize(z2 − (b·z2)·b); w_c = clamp(w, −W, W/2) with W = gripper width (0.08 on the
//! `inference()` path); y = normalize(a × b); R = [b | y | a] (columns); t = c − d·a + (w_c/2)·b with d the gripper
//! depth (the hand's `tcp_depth`, 0.1034 for the Panda; W its `max_opening`, `GripperParams::of_hand`); width = ReLU(w_c);
//! confidence = sigmoid(logit).
//!
//! Output per point (`GRASP_STRIDE` = 32 floats): 0 logit, 1 confidence, 2 w_c (signed), 3 width, 4..7 b, 7..10 a,
//! 10..13 contact point c, 13 unused, 14..16 unused, 16..32 the 4×4 pose row-major.

use crate::geometry::hand::{HandModel, PANDA};

pub const GRASP_STRIDE: usize = 32;
/// Floats per point of the collapsed head outputs the kernel reads (logit, z1 (3), z2 (3), w).
pub const HEAD_STRIDE: usize = 8;

/// Gripper constants of the inference path: the hand's TCP depth and opening (`HandModel`).
#[derive(Clone, Copy, Debug)]
pub struct GripperParams {
    pub depth: f32,
    pub width: f32,
}

impl GripperParams {
    pub fn of_hand(h: &HandModel) -> GripperParams {
        GripperParams {
            depth: h.tcp_depth,
            width: h.max_opening,
        }
    }
}

impl Default for GripperParams {
    /// `geometry::hand::PANDA`'s: depth 0.1034, width 0.08.
    fn default() -> Self {
        GripperParams::of_hand(&PANDA)
    }
}

#[inline]
fn norm3(v: [f32; 3]) -> [f32; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / l, v[1] / l, v[2] / l]
}

/// CPU reference. `heads` is n×8, `pts` n×3; returns n×GRASP_STRIDE.
pub fn build_grasps_cpu(heads: &[f32], pts: &[f32], g: GripperParams) -> Vec<f32> {
    let n = pts.len() / 3;
    let mut out = vec![0f32; n * GRASP_STRIDE];
    for i in 0..n {
        let h = &heads[i * HEAD_STRIDE..(i + 1) * HEAD_STRIDE];
        let o = &mut out[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
        let logit = h[0];
        let b = norm3([h[1], h[2], h[3]]);
        let z2 = [h[4], h[5], h[6]];
        let bd = b[0] * z2[0] + b[1] * z2[1] + b[2] * z2[2];
        let a = norm3([z2[0] - bd * b[0], z2[1] - bd * b[1], z2[2] - bd * b[2]]);
        let wc = h[7].max(-g.width).min(g.width / 2.0);
        let y = norm3([
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]);
        let c = [pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]];
        let t = [
            c[0] - g.depth * a[0] + (wc / 2.0) * b[0],
            c[1] - g.depth * a[1] + (wc / 2.0) * b[1],
            c[2] - g.depth * a[2] + (wc / 2.0) * b[2],
        ];
        o[0] = logit;
        o[1] = 1.0 / (1.0 + (-logit).exp());
        o[2] = wc;
        o[3] = wc.max(0.0);
        o[4..7].copy_from_slice(&b);
        o[7..10].copy_from_slice(&a);
        o[10..13].copy_from_slice(&c);
        let pose = &mut o[16..32];
        for r in 0..3 {
            pose[r * 4] = b[r];
            pose[r * 4 + 1] = y[r];
            pose[r * 4 + 2] = a[r];
            pose[r * 4 + 3] = t[r];
        }
        pose[12..16].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    }
    out
}

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static BUILD_GRASPS: Shader<BgParams> = Shader::new(ShaderSpec {
    name: "build_grasps",
    source: include_str!("../../shaders/build_grasps.wgsl"),
    consts: &[
        ("WG", 64),
        ("HEAD_STRIDE", HEAD_STRIDE as u32),
        ("GRASP_STRIDE", GRASP_STRIDE as u32),
    ],
    floats: &[],
    params: params_layout!(BgParams {
        n,
        _a,
        depth,
        width
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BgParams {
    n: u32,
    _a: u32,
    depth: f32,
    width: f32,
}

/// GPU grasp construction: heads [n, 8] + points [n, 3] → [n, GRASP_STRIDE].
pub fn build_grasps(
    st: &mut Stage,
    heads: &Tensor,
    pts: &Tensor,
    g: GripperParams,
) -> Result<Tensor> {
    let n = pts.numel() / 3;
    if heads.numel() != n * HEAD_STRIDE {
        return Err(Error::shape(
            "build_grasps",
            format!("heads {:?} for {n} points", heads.shape),
        ));
    }
    let k = st.kernel(&BUILD_GRASPS, "build_grasps", &[])?;
    let out = st.alloc(&[n, GRASP_STRIDE], DType::F32)?;
    let p = BgParams {
        n: n as u32,
        _a: 0,
        depth: g.depth,
        width: g.width,
    };
    st.dispatch_linear(&k, &p, &[heads, pts, &out], (n as u32).div_ceil(64))?;
    Ok(out)
}

/// Rotation (row-major 3×3) and translation of grasp `i` from the per-point grasp array.
pub fn pose(grasps: &[f32], i: usize) -> ([f32; 9], [f32; 3]) {
    let g = &grasps[i * GRASP_STRIDE + 16..i * GRASP_STRIDE + 32];
    (
        [g[0], g[1], g[2], g[4], g[5], g[6], g[8], g[9], g[10]],
        [g[3], g[7], g[11]],
    )
}
