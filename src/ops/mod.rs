//! Compute ops: one WGSL kernel per file in `shaders/`, its host side (bind groups, dispatch math) and its CPU
//! reference in the module of the same name.

use crate::gpu::ShaderSpec;

pub mod attention;
pub mod ball_query;
pub mod batchnorm;
pub mod build_grasps;
pub mod cloud_geometry;
pub mod conv;
pub mod depth_fit;
pub mod elementwise;
pub mod fps;
pub mod gather_rows;
pub mod gaussian_mlp;
pub mod grasp_candidates;
pub mod grasp_heads;
pub mod grasp_rank;
pub mod grasp_score;
pub mod indirect_args;
pub mod knn;
pub mod layernorm;
pub mod matmul;
pub mod neighbour_points;
pub mod point_raster;
pub mod prefix_sum;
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
pub mod warp;

/// The shaders of the ops layer (`render::gpu::SHADERS` lists the splatting ones); the device-free test in
/// `tests/shaders.rs` collects every layer's list, validates each shader with naga and checks none is missing.
pub static SHADERS: &[&ShaderSpec] = &[
    matmul::MATMUL.spec(),
    matmul::MATMUL_BLOCKED.spec(),
    elementwise::ELEMENTWISE.spec(),
    elementwise::ELEMENTWISE_BLOCKED.spec(),
    fps::FPS.spec(),
    ball_query::BALL_QUERY.spec(),
    sa_mlp::SA_MLP.spec(),
    sa_mlp::SA_MLP_GEMM.spec(),
    three_nn::THREE_NN.spec(),
    grasp_heads::GRASP_HEADS.spec(),
    build_grasps::BUILD_GRASPS.spec(),
    radix_sort::RADIX_SORT.spec(),
    prefix_sum::PREFIX_SUM.spec(),
    indirect_args::INDIRECT_ARGS.spec(),
    layernorm::LAYERNORM.spec(),
    layernorm::LAYERNORM_BLOCKED.spec(),
    softmax::SOFTMAX.spec(),
    softmax::SOFTMAX_BLOCKED.spec(),
    attention::ATTENTION.spec(),
    attention::ATTENTION_BLOCKED.spec(),
    conv::CONV.spec(),
    resample::RESAMPLE.spec(),
    transform_points::TRANSFORM_POINTS.spec(),
    scatter_pool::SCATTER_POOL.spec(),
    point_raster::POINT_RASTER.spec(),
    project_features::PROJECT_FEATURES.spec(),
    triplane_sample::TRIPLANE_SAMPLE.spec(),
    gaussian_mlp::GAUSSIAN_MLP.spec(),
    knn::KNN.spec(),
    batchnorm::BATCHNORM.spec(),
    skip_attention::SKIP_ATTENTION.spec(),
    spd_ops::SPD_OPS.spec(),
    grasp_candidates::GRASP_CANDIDATES.spec(),
    grasp_score::GRASP_SCORE.spec(),
    grasp_rank::GRASP_RANK.spec(),
    warp::WARP.spec(),
    depth_fit::DEPTH_FIT.spec(),
    neighbour_points::NEIGHBOUR_POINTS.spec(),
    gather_rows::GATHER_ROWS.spec(),
    cloud_geometry::CLOUD_GEOMETRY.spec(),
];
