// Uniform parameters shared by the two attention kernels (attention.wgsl, attention_blocked.wgsl); mirrored by
// `Params` in src/ops/attention.rs. Row strides ld* and element offsets *off per operand.
struct Params {
    nq: u32,
    nk: u32,
    heads: u32,
    scale: f32,
    ldq: u32,
    ldk: u32,
    ldv: u32,
    ldo: u32,
    qoff: u32,
    koff: u32,
    voff: u32,
    ooff: u32,
}
