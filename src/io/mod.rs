//! File formats: point clouds and arrays.

pub mod ply;
