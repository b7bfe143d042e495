// Uniform parameters shared by softmax.wgsl and softmax_blocked.wgsl; mirrored by `Params` in
// src/ops/softmax.rs.
struct Params {
    rows: u32,
    dim: u32,
    _p: vec2<u32>,
}
