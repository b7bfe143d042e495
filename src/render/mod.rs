//! Tile-based 3D Gaussian splatting: cameras (`camera`), Gaussian scenes and their PLY form (`gaussian_ply`), the CPU
//! reference renderer (`cpu`, which also states the exact rendering rules: 3DGS, spec §10), the GPU tile renderer
//! (`gpu`), PNG output (`png`) and the render-to-PNG job and benchmark behind the CLI (`job`).

pub mod camera;
pub mod cpu;
pub mod gaussian_ply;
pub mod gpu;
pub mod png;

pub use camera::{Camera, Orbit};
pub use cpu::{render_cpu, RenderImage, RenderOptions};
pub use gaussian_ply::{Gaussians, ShLayout};
pub use gpu::{render_gpu, GpuScene};
