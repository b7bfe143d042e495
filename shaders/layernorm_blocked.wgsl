// LayerNorm (+ affine, + TGS modulation) and channels-last GroupNorm for software adapters: one subgroup-sized
// workgroup per row (per (sample, group) for GroupNorm), rows read as vec4, statistics reduced with subgroupAdd.
// On lavapipe a workgroup of WG = subgroup size is one SIMD vector: no workgroup memory, no barriers (the tree
// reduction in layernorm.wgsl pays 2·log2(WG) of them per row), and a vec4 gather costs about one scalar one.
// One pass gathers Σ(x − k) and Σ(x − k)² with k = the row's (group's) first value: the shifted variance only
// cancels by (mean − k)²/var ≈ a few ε, as k is one sample of the row. Sizes in vec4: the host picks this kernel
// only when the row width (the group width for GroupNorm) is a multiple of 4 and the adapter has subgroups of
// exactly WG. Linear workgroup index wid.x + wid.y * nwg.x. Host constant: WG (= the subgroup size).

#include "layernorm_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> m: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> y: array<vec4<f32>>;

fn hsum(v: vec4<f32>) -> f32 { return v.x + v.y + v.z + v.w; }

// (mean, rstd) from the lanes' shifted partial sums over n values.
fn stats(s: vec4<f32>, q: vec4<f32>, k: f32, n: f32) -> vec2<f32> {
    let ms = subgroupAdd(hsum(s)) / n;
    let var_ = max(subgroupAdd(hsum(q)) / n - ms * ms, 0.0);
    return vec2<f32>(k + ms, inverseSqrt(var_ + p.eps));
}

@compute @workgroup_size(WG)
fn layernorm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_id) lidv: vec3<u32>) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) { return; }
    let l = lidv.x;
    let d4 = p.dim / 4u;
    let base = row * d4;
    let k = x[base].x;
    var s = vec4<f32>(0.0);
    var q = vec4<f32>(0.0);
    for (var i = l; i < d4; i += WG) {
        let v = x[base + i] - k;
        s += v;
        q += v * v;
    }
    let st = stats(s, q, k, f32(p.dim));
    let mrow = (row / p.rows_per_sample) * 2u * d4;
    for (var i = l; i < d4; i += WG) {
        var v = (x[base + i] - st.x) * st.y;
        if ((p.flags & 1u) != 0u) { v = v * w[i] + b[i]; }
        if ((p.flags & 2u) != 0u) { v = v * (1.0 + m[mrow + i]) + m[mrow + d4 + i]; }
        y[base + i] = v;
    }
}

@compute @workgroup_size(WG)
fn groupnorm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_id) lidv: vec3<u32>) {
    let gi = wid.x + wid.y * nwg.x;
    if (gi >= p.rows * p.groups) { return; }
    let l = lidv.x;
    let sample = gi / p.groups;
    let c4 = p.dim / 4u;
    let g4 = c4 / p.groups;         // vec4 per token in the group
    let c0 = (gi % p.groups) * g4;  // the group's first vec4 column
    let base = sample * p.rows_per_sample * c4 + c0;
    let k = x[base].x;
    var s = vec4<f32>(0.0);
    var q = vec4<f32>(0.0);
    // Lanes stride over tokens; each reads its token's g4 vec4 of the group.
    for (var t = l; t < p.rows_per_sample; t += WG) {
        let r = base + t * c4;
        for (var j = 0u; j < g4; j++) {
            let v = x[r + j] - k;
            s += v;
            q += v * v;
        }
    }
    let st = stats(s, q, k, f32(p.rows_per_sample * g4 * 4u));
    for (var t = l; t < p.rows_per_sample; t += WG) {
        let r = base + t * c4;
        for (var j = 0u; j < g4; j++) {
            var v = (x[r + j] - st.x) * st.y;
            if ((p.flags & 1u) != 0u) { v = v * w[c0 + j] + b[c0 + j]; }
            y[r + j] = v;
        }
    }
}
