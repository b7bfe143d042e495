//! Compute ops: one WGSL kernel per file in `shaders/`, its host side (bind groups, dispatch math) and its CPU
//! reference in the module of the same name.

use crate::gpu::ShaderSpec;

pub mod attention;
pub mod ball_query;
pub mod batchnorm;
pub mod build_grasps;
pub mod conv;
pub mod elementwise;
pub mod fps;
pub mod gaussian_mlp;
pub mod grasp_candidates;
pub mod grasp_heads;
pub mod grasp_score;
pub mod knn;
pub mod layernorm;
pub mod matmul;
pub mod point_raster;
pub mod project_features;
pub mod radix_sort;
pub mod resample;
pub mod sa_mlp;
pub mod scatter_pool;
pub mod skip_attention;
pub mod softmax;
pub mod spd_ops;
pub mod three_nn;
pub mod transform_points;
pub mod triplane_sample;

/// The shaders of the ops layer (`render::gpu::SHADERS` lists the splatting ones); the device-free test in
/// `tests/shaders.rs` collects every layer's list, validates each shader with naga and checks none is missing.
pub static SHADERS: &[&ShaderSpec] = &[
    &matmul::MATMUL,
    &matmul::MATMUL_BLOCKED,
    &elementwise::ELEMENTWISE,
    &elementwise::ELEMENTWISE_BLOCKED,
    &fps::FPS,
    &ball_query::BALL_QUERY,
    &sa_mlp::SA_MLP,
    &sa_mlp::SA_GROUP,
    &three_nn::THREE_NN,
    &grasp_heads::GRASP_HEADS,
    &build_grasps::BUILD_GRASPS,
    &radix_sort::RADIX_SORT,
    &radix_sort::PREFIX_SUM,
    &layernorm::LAYERNORM,
    &layernorm::LAYERNORM_BLOCKED,
    &softmax::SOFTMAX,
    &softmax::SOFTMAX_BLOCKED,
    &attention::ATTENTION,
    &attention::ATTENTION_BLOCKED,
    &conv::CONV,
    &resample::RESAMPLE,
    &transform_points::TRANSFORM_POINTS,
    &scatter_pool::SCATTER_POOL,
    &point_raster::POINT_RASTER,
    &project_features::PROJECT_FEATURES,
    &triplane_sample::TRIPLANE_SAMPLE,
    &gaussian_mlp::GAUSSIAN_MLP,
    &knn::KNN,
    &batchnorm::BATCHNORM,
    &skip_attention::SKIP_ATTENTION,
    &spd_ops::SPD_OPS,
    &grasp_candidates::GRASP_CANDIDATES,
    &grasp_score::GRASP_SCORE,
];
