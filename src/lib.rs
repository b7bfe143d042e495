//! tg-gpu: one RGB(A) image of a tabletop object → ranked 6-DoF parallel-jaw grasps, on wgpu compute.
//!
//! Layout follows the pipeline: `gpu` (device, kernel registry, tensors, buffer pool), `ops` (one WGSL kernel per
//! file with its host side and CPU reference), `weights` (safetensors / PyTorch checkpoints), `models` (the networks),
//! `render` (tile-based Gaussian splatting), `grasp` (poses, filtering, formats), `io` (point clouds, arrays).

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
