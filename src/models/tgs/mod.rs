//! TGS (Triplane Meets Gaussian Splatting) inputs: the condition image (`image`) and the condition camera
//! (`camera`), spec §1.

pub mod camera;
pub mod image;
