// Rows of `src` picked by a list on the device: dst row k = src row index(k) for k < count, zeros past it (so a
// short list leaves nothing stale in a reused buffer). The list is a block of u32 words of its own layout: the
// count at word `count_word`, row k's index at word `first + k·stride` (e.g. `ops::grasp_rank`'s output: the
// count in its header, each ranked row's index in its first word). An index past src's rows gives a zero row
// (the list's consumer checks the indices it reads back).
// Host constants: WG.

struct Params {
    width: u32,     // words per row
    src_rows: u32,
    cap: u32,       // rows of dst
    count_word: u32,
    first: u32,
    stride: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> list: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<u32>;
@group(0) @binding(3) var<storage, read_write> dst: array<u32>;

@compute @workgroup_size(WG)
fn gather_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = gid.x + gid.y * nwg.x * WG;
    if (t >= p.cap * p.width) {
        return;
    }
    let k = t / p.width;
    let c = t % p.width;
    var v = 0u;
    if (k < min(list[p.count_word], p.cap)) {
        let i = list[p.first + k * p.stride];
        if (i < p.src_rows) {
            v = src[i * p.width + c];
        }
    }
    dst[t] = v;
}
