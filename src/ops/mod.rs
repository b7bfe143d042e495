//! Compute ops: one WGSL kernel per file in `shaders/`, its host side (bind groups, dispatch math) and its CPU
//! reference in the module of the same name.

use crate::gpu::ShaderSpec;

pub mod elementwise;
pub mod matmul;
pub mod radix_sort;

/// Every shader in `shaders/`; a device-free test validates each with naga and checks none is missing.
pub static ALL_SHADERS: &[&ShaderSpec] = &[
    &matmul::MATMUL,
    &elementwise::ELEMENTWISE,
    &radix_sort::RADIX_SORT,
    &radix_sort::PREFIX_SUM,
    &crate::render::gpu::SPLAT_GATHER,
    &crate::render::gpu::SPLAT_PROJECT,
    &crate::render::gpu::SPLAT_EMIT,
    &crate::render::gpu::SPLAT_TILE_RANGES,
    &crate::render::gpu::SPLAT_RASTERIZE,
];
