//! File formats: `npy` (NumPy arrays and `.npz` members), `depth` (depth images + intrinsics → point clouds).

pub mod depth;
pub mod npy;
