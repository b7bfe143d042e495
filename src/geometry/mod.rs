//! CPU geometry of observed clouds and of the hand, with no kernel and no GPU: the support-plane fit (RANSAC +
//! PCA), voxel grids, local normals, the hand's collision boxes and the grasp terms. It sits at the bottom of the
//! layers so that `ops` (whose grasp-scoring kernels reproduce it, `ops::grasp_score`) and `grasp` (which runs it
//! on the CPU path) both build on it without importing each other.

pub mod grasp;
