// Uniform parameters shared by the two matmul kernels (matmul.wgsl, matmul_blocked.wgsl); mirrored by
// `Params` in src/ops/matmul.rs.
struct Params {
    m: u32,
    n: u32,
    k: u32,
    act: u32,      // 0 none, 1 GELU (exact erf), 2 SiLU, 3 ReLU
    has_bias: u32,
    ldx: u32,      // row stride of x (elements; a multiple of 4 for the blocked kernel)
    ldy: u32,      // row stride of y (elements)
    has_res: u32,  // 1: add the residual r (laid out like y) after the activation
}
