// Uniform parameters shared by softmax.wgsl and softmax_blocked.wgsl; mirrored by `Params` in
// src/ops/softmax.rs.
struct Params {
    rows: u32,
    dim: u32,
    _p0: u32,
    _p1: u32,
}
