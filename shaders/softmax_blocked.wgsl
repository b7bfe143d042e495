// Softmax over the last dim for software adapters: one subgroup-sized workgroup per row, the row read as vec4,
// max and sum reduced with subgroupMax / subgroupAdd (no workgroup memory, no barriers; see layernorm_blocked.wgsl
// for why that matters on lavapipe). The first pass keeps an online (max, Σ exp(x − max)) per lane, rescaled once
// per vec4, so the row is read twice instead of three times. Row width in vec4: the host picks this kernel only
// for widths that are multiples of 4, on adapters whose subgroups are exactly WG wide. Host constant: WG.

#include "softmax_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> y: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn softmax(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_id) lidv: vec3<u32>) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) { return; }
    let l = lidv.x;
    let d4 = p.dim / 4u;
    let base = row * d4;
    // A lane without elements keeps (−max f32, 0) and contributes 0 · exp(−huge) = 0 below.
    var mx = -3.4028235e38;
    var s = 0.0;
    for (var i = l; i < d4; i += WG) {
        let v = x[base + i];
        let nm = max(mx, max(max(v.x, v.y), max(v.z, v.w)));
        let e = exp(v - nm);
        s = s * exp(mx - nm) + (e.x + e.y + e.z + e.w);
        mx = nm;
    }
    let rm = subgroupMax(mx);
    let inv = 1.0 / subgroupAdd(s * exp(mx - rm));
    for (var i = l; i < d4; i += WG) { y[base + i] = exp(x[base + i] - rm) * inv; }
}
