//! The hand: one definition of a parallel-jaw gripper as boxes in its gripper-base frame (`HandModel`), read by
//! every user — the geometric checks (`geometry::grasp`), their WGSL kernels (`ops::grasp_score`,
//! `ops::grasp_candidates`, through `PANDA`'s fields as constants), the network's grasp construction
//! (`ops::build_grasps::GripperParams`), the network-only collision check (`grasp::postprocess::collides`) and
//! the drawing (`grasp::draw`).
//!
//! Gripper-base frame: origin at the flange, x the closing (baseline) axis, z the approach, metres. The finger
//! contact line (TCP) is at z = `tcp_depth`. A `HandModel` is plain data (serde), so that a later hand can come
//! from a file.
//!
//! Two Panda models, on purpose: `HandModel::panda()` (= `PANDA`, the Franka collision meshes, the product path)
//! and `HandModel::panda_cgn()` (Contact-GraspNet's own check, the bounding boxes of its `hand.stl` /
//! `finger.stl` as `mesh_utils.PandaGripper` places them), which the network-only path keeps so that it stays
//! the reference's behaviour. Their fingers span different z ranges (0.0584–0.1122 vs 0.0518–0.1055 m) because
//! the two sources place the finger meshes differently; both agree on the opening (0.08 m) and the TCP depth.

use serde::{Deserialize, Serialize};

/// An axis-aligned box in the gripper-base frame (corners `lo` ≤ `hi`, metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandBox {
    pub lo: [f32; 3],
    pub hi: [f32; 3],
}

impl HandBox {
    /// Is `l` (gripper-base frame) inside the box grown by `margin` on every side (faces included)?
    #[inline]
    pub fn contains(&self, l: [f32; 3], margin: f32) -> bool {
        (0..3).all(|k| l[k] >= self.lo[k] - margin && l[k] <= self.hi[k] + margin)
    }
}

/// One finger (the two are mirror images about x = 0), its inner face at |x| = opening/2.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Finger {
    /// Along the approach: from `z0` (where the finger leaves the palm) to the tip at `z1`.
    pub z0: f32,
    pub z1: f32,
    /// Half the finger's width across the closing plane (y).
    pub half_width: f32,
    /// The pad: this thick (outward from the inner face) over the whole length.
    pub pad_thickness: f32,
    /// The finger's base block: this thick, from `z0` up to `base_z1`.
    pub base_thickness: f32,
    pub base_z1: f32,
}

/// A parallel-jaw hand as boxes: the body (flange, palm, the arm behind it) and two fingers.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandModel {
    /// Gripper base → finger contact line (TCP) along the approach.
    pub tcp_depth: f32,
    /// The hand opens this wide (inner faces at ±max_opening/2) before it closes.
    pub max_opening: f32,
    pub finger: Finger,
    /// Body boxes; a model with fewer repeats one (only the union counts).
    pub body: [HandBox; 3],
    /// Radius around the gripper base inside which the collision tests look at points (a cheap reject; it
    /// should hold every box of the open hand).
    pub reach: f32,
}

/// The product path's hand (`HandModel::panda()`), as a constant for the kernels' compile-time constants.
pub const PANDA: HandModel = HandModel::panda();

impl HandModel {
    /// Franka Panda hand from the Franka collision meshes `hand.obj` / `finger.obj`: fingers 0.021 wide from
    /// z = 0.0584 to the tip at z = 0.1122, a pad 0.0145 thick over the whole length and a base block 0.0264
    /// thick below z = 0.0854; body: flange plate, palm, and a stub for the last arm link behind the flange.
    /// Farthest corner a fingertip, ≈ 0.125 m: reach 0.13.
    pub const fn panda() -> HandModel {
        HandModel {
            tcp_depth: 0.1034,
            max_opening: 0.08,
            finger: Finger {
                z0: 0.0584,
                z1: 0.1122,
                half_width: 0.0105,
                pad_thickness: 0.0145,
                base_thickness: 0.0264,
                base_z1: 0.0854,
            },
            body: [
                HandBox {
                    lo: [-0.102, -0.0316, -0.010],
                    hi: [0.102, 0.0316, 0.010],
                },
                HandBox {
                    lo: [-0.102, -0.021, 0.010],
                    hi: [0.102, 0.021, 0.066],
                },
                HandBox {
                    lo: [-0.045, -0.045, -0.100],
                    hi: [0.045, 0.045, -0.010],
                },
            ],
            reach: 0.13,
        }
    }

    /// Contact-GraspNet's Panda (the network-only path's collision check): bounding boxes of the wheel's
    /// `hand.stl` and `finger.stl`, fingers translated to z = depth/2 as `mesh_utils.PandaGripper` does — one palm
    /// box and fingers 0.0264 thick (pad = base block) from z = 0.0518 to 0.1055. Its reach, 0.125, is the
    /// reference's cheap reject as it was (it clips the palm's far corners by under 3 mm; kept so the network-only
    /// path's results do not move).
    pub const fn panda_cgn() -> HandModel {
        let palm = HandBox {
            lo: [-0.1004, -0.0316, -0.0259],
            hi: [0.104, 0.0316, 0.066],
        };
        HandModel {
            tcp_depth: 0.1034,
            max_opening: 0.08,
            finger: Finger {
                z0: 0.0518,
                z1: 0.1055,
                half_width: 0.0105,
                pad_thickness: 0.0264,
                base_thickness: 0.0264,
                base_z1: 0.1055,
            },
            body: [palm, palm, palm],
            reach: 0.125,
        }
    }

    /// The finger's length along the approach (palm to tip).
    pub fn finger_depth(&self) -> f32 {
        self.finger.z1 - self.finger.z0
    }

    /// Every box of the hand open to `opening`: the body, then pad and base block of the +x finger, then of the
    /// −x finger.
    pub fn boxes(&self, opening: f32) -> [HandBox; 7] {
        let o = opening / 2.0;
        let f = &self.finger;
        let w = f.half_width;
        let b = |lo: [f32; 3], hi: [f32; 3]| HandBox { lo, hi };
        [
            self.body[0],
            self.body[1],
            self.body[2],
            b([o, -w, f.z0], [o + f.pad_thickness, w, f.z1]),
            b([o, -w, f.z0], [o + f.base_thickness, w, f.base_z1]),
            b([-o - f.pad_thickness, -w, f.z0], [-o, w, f.z1]),
            b([-o - f.base_thickness, -w, f.z0], [-o, w, f.base_z1]),
        ]
    }
}
