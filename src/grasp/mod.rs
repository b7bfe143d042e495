//! Grasp poses from network outputs, post-processing (threshold, top-k, NMS, mask filtering, collision check with the
//! Franka Panda hand), output formats (JSON, graspnetAPI `.npy`, raw dump, PNG), the `grasp-cloud` command and
//! `bench grasp`. Frames are documented in `pipeline`.

pub mod draw;
pub mod output;
pub mod postprocess;
pub mod score_gpu;
