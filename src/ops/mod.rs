//! One WGSL kernel per file with its host side and CPU reference.

pub mod ball_query;
pub mod build_grasps;
pub mod fps;
pub mod grasp_heads;
pub mod sa_mlp;
pub mod three_nn;
