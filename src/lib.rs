//! tg-gpu: one RGB(A) image of a tabletop object → ranked 6-DoF parallel-jaw grasps, on wgpu compute.
//!
//! The layers, arrows pointing one way: `pipeline` (the product paths: `pipeline::image` with the loop API
//! `Pipeline`, `pipeline::cloud` for clouds and depth images, `pipeline::reconstruct`, `pipeline::render`) →
//! `models` (the networks) / `grasp` (poses, checks, ranking, formats, drawing) / `render` (tile-based Gaussian
//! splatting) → `ops` (one WGSL kernel per file with its host side and CPU reference) → `gpu` (device, typed kernel
//! registry, tensors, buffer pool, stages). At the bottom: `geometry` (CPU geometry and the hand model), `io`
//! (inputs and formats), `weights` (safetensors / PyTorch checkpoints), `outputs` (the all-or-nothing writer),
//! `paths` (default files, resolved at run time). The library parses no command line: `src/bin/tg-gpu` does.

pub mod error;
pub use error::{Error, Result};
pub mod geometry;
pub mod gpu;
pub mod grasp;
pub mod io;
pub mod models;
pub mod ops;
pub mod outputs;
pub mod paths;
pub mod pipeline;
pub mod render;
pub mod rng;
pub mod weights;
