//! Grasp poses from network outputs, post-processing (threshold, top-k, NMS, mask filtering, collision check with the
//! Franka Panda hand), output formats (JSON, graspnetAPI `.npy`, raw dump, PNG), the `grasp-cloud` command and
//! `bench grasp`. Frames are documented in `pipeline`.

pub mod command;
pub mod draw;
pub mod output;
pub mod pipeline;
pub mod postprocess;
pub mod score_gpu;
/// The observed-cloud geometry the post-processing reads (it lives with the scoring kernels it is the CPU
/// reference of, `ops::grasp_score`).
pub use crate::ops::grasp_geometry as quality;
