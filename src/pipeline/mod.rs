//! The product paths, with their files: image → reconstruction (`reconstruct`) and image → grasps (`grasp`, the
//! loop API), the CPU geometry between them — preprocessing with the crop kept (`preprocess`) and TGS's frame →
//! the real camera / world at metric scale (`frames`), and the
//! pictures of a frame's reconstruction with its grippers (`view3d`, `grasp --png-3d`); every command plans and writes its files through
//! `crate::outputs::OutputPlan`. The library parses no command lines; `src/bin/` turns arguments into these options.

pub mod cloud;
pub mod cloud_command;
pub mod frames;
pub mod image;
pub mod preprocess;
pub mod reconstruct;
pub mod render;
pub mod scene;
pub mod view3d;
