//! TGS (Triplane Meets Gaussian Splatting): the condition image (`image`) and camera (`camera`), spec §1; the
//! per-image feature planes and projection camera (`image_feature`), spec §6.1–§6.2; the coarse reconstruction up
//! to the 2048 points (`coarse`), spec §0–§4; and the whole forward to the 3D Gaussians (`model`), spec §0–§9.

pub mod camera;
pub mod coarse;
pub mod image;
pub mod image_feature;
pub mod model;
