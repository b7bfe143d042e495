//! Compute ops: one WGSL kernel per file in `shaders/`, its host side (bind groups, dispatch math) and its CPU
//! reference in the module of the same name.

use crate::gpu::ShaderSpec;

pub mod attention;
pub mod conv;
pub mod elementwise;
pub mod layernorm;
pub mod matmul;
pub mod resample;
pub mod softmax;

/// Every shader in `shaders/`; a device-free test validates each with naga and checks none is missing.
pub static ALL_SHADERS: &[&ShaderSpec] = &[
    &matmul::MATMUL,
    &elementwise::ELEMENTWISE,
    &layernorm::LAYERNORM,
    &softmax::SOFTMAX,
    &attention::ATTENTION,
    &conv::CONV,
    &resample::RESAMPLE,
];
