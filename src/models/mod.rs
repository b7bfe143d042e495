//! The networks: TGS's image input and cameras (`tgs`), the camera embedder MLP, camera-modulated DINOv2 and the
//! point generator.

pub mod camera_embedder;
pub mod dinov2;
pub mod point_generator;
pub mod tgs;
