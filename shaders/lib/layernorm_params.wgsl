// Uniform parameters shared by layernorm.wgsl and layernorm_blocked.wgsl; mirrored by `Params` in
// src/ops/layernorm.rs.
struct Params {
    rows: u32,          // layernorm: number of rows; groupnorm: samples
    dim: u32,           // layernorm: row width; groupnorm: channels C
    eps: f32,
    flags: u32,         // bit 0: affine weight/bias, bit 1: modulation (layernorm only)
    rows_per_sample: u32, // layernorm: modulation row = row / rows_per_sample; groupnorm: tokens N
    groups: u32,        // groupnorm: number of groups (C / groups consecutive channels each)
    _p: vec2<u32>,
}
