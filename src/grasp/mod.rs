//! Grasp poses from network outputs, post-processing (threshold, top-k, NMS, mask filtering, collision check with the
//! Franka Panda hand) and output formats; the `grasp-cloud` command and `bench grasp`.

pub mod bench;
pub mod cli;
