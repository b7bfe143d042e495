//! Tile-based 3D Gaussian splatting: cameras, Gaussian scenes and their PLY form, the CPU reference renderer and
//! PNG output. See `cpu` for the exact rendering rules (3DGS, spec §10).

pub mod camera;
pub mod cpu;
pub mod gaussian_ply;
pub mod gpu;
pub mod png;

pub use camera::{Camera, Orbit};
pub use cpu::{render_cpu, RenderImage, RenderOptions};
pub use gaussian_ply::{Gaussians, ShLayout};
pub use gpu::{render_gpu, GpuScene};
