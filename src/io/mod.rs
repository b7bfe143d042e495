//! File formats: `npy` (NumPy arrays and `.npz` members), `depth` (depth images + intrinsics → point clouds),
//! `ply` (generic PLY reader/writer: point clouds and Gaussian splats).

pub mod depth;
pub mod npy;
pub mod ply;
