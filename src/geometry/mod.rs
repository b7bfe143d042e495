//! CPU geometry of observed clouds and of the hand, with no kernel and no GPU. It sits at the bottom of the
//! layers so that `ops` (whose grasp-scoring kernels reproduce it, `ops::grasp_score`) and `grasp` (which runs
//! it on the CPU path) both build on it without importing each other.
//!
//! - `plane`: the support plane (`Plane`), its RANSAC fit (`fit_plane`) and the PCA normal (`pca_normal`).
//! - `cloud`: voxel-grid downsampling and local normals of an observed cloud.
//! - `hand`: the one hand model (`HandModel`, `hand::PANDA`): finger and body boxes, opening, TCP depth.
//! - `grasp`: the grasp frame, the opening along the baseline, the open-hand collision test, the quality terms,
//!   their options (`GeoOptions`), what a passing grasp is (`Fitted`) and what they read (`SceneGeometry`).
//! - `plausible`: whether an input is geometry a gripper can act on (cloud extent in metres, distinct points,
//!   depth range, scale bounds, a non-empty target), checked before any network.
//! - `view`: the direction towards the camera of a single-view cloud, from its points alone.
//!
//! Vectors are glam's (`Vec3` here, f32 like the kernels); public structs keep `[f32; 3]` where they are rows
//! of GPU buffers.

pub mod cloud;
pub mod grasp;
pub mod hand;
pub mod plane;
pub mod plausible;
pub mod view;

use glam::Vec3;

/// `v / |v|`, or None when |v| is zero, tiny (≤ 1e-12) or not finite. Divides by the length (glam's
/// `try_normalize` multiplies by its reciprocal, which can differ in the last bit from the kernels' division).
#[inline]
pub(crate) fn unit(v: Vec3) -> Option<Vec3> {
    let l = v.dot(v).sqrt();
    (l > 1e-12 && l.is_finite()).then(|| v / l)
}
