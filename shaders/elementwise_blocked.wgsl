// Vec4 forms of the elementwise kernels (activation, residual add with optional row broadcast, GEGLU): every
// invocation moves V vec4 (one per unrolled step, WG apart so a SIMD vector's lanes touch adjacent 16-byte words).
// On lavapipe a vec4 load costs about one scalar gather, so this cuts the memory instructions ~4·V-fold per
// invocation; on GPUs the same shape is the usual 128-bit coalesced access. All counts below are in vec4 units;
// the host only picks this kernel when n, the broadcast period and the GEGLU width are multiples of 4.
// Linear workgroup index wid.x + wid.y * nwg.x (2-D past 65535). Host constants: WG, V.

struct Params {
    n: u32,     // output vec4 count
    act: u32,   // 0 none, 1 GELU (erf), 2 SiLU, 3 ReLU
    bmod: u32,  // add: b vec4 index = i % bmod (bmod = n: same shape, no modulo)
    h: u32,     // geglu: output row width in vec4 (input rows are 2h wide: [value | gate])
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> y: array<vec4<f32>>;

#include "activation.wgsl"

fn act4(v: vec4<f32>, act: u32) -> vec4<f32> {
    if (act == 0u) { return v; }
    return vec4<f32>(activate(v.x, act), activate(v.y, act), activate(v.z, act), activate(v.w, act));
}

fn first(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * (WG * V) + lid.x;
}

@compute @workgroup_size(WG)
fn unary(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i0 = first(wid, nwg, lid);
#unroll k V
    {
        let i = i0 + {k}u * WG;
        if (i < p.n) { y[i] = act4(a[i], p.act); }
    }
#end
}

@compute @workgroup_size(WG)
fn add(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_id) lid: vec3<u32>) {
    let i0 = first(wid, nwg, lid);
    // Uniform: a same-shape add skips the modulo (an integer division per lane on a CPU adapter).
    let same = p.bmod == p.n;
#unroll k V
    {
        let i = i0 + {k}u * WG;
        if (i < p.n) {
            var j = i;
            if (!same) { j = i % p.bmod; }
            y[i] = act4(a[i] + b[j], p.act);
        }
    }
#end
}

@compute @workgroup_size(WG)
fn geglu(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i0 = first(wid, nwg, lid);
#unroll k V
    {
        let i = i0 + {k}u * WG;
        if (i < p.n) {
            let r = i / p.h;
            let src = i + r * p.h;  // r·2h + (i − r·h)
            y[i] = a[src] * act4(a[src + p.h], 1u);
        }
    }
#end
}
