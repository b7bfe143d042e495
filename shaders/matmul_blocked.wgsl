// Register-blocked matmul for software adapters: y[m, n] = act(sum_k x[m, k] * w[n, k] + b[n]), w in PyTorch's
// Linear layout [out, in], k a multiple of 4 (x and w are read as vec4 along k).
//
// Why a second matmul: on lavapipe each invocation is one SIMD lane of a CPU core and every buffer or
// workgroup-memory load costs a masked, bounds-checked gather, while arithmetic is cheap. The tiled kernel in
// matmul.wgsl spends two loads per 16 FMAs per lane; here an invocation owns an RM x RN block of outputs held in
// named registers (expanded by `#unroll`) and reads x and w straight from the buffers, so one k-step costs
// RM + RN vec4 loads for 4·RM·RN FMAs (16 x 16: 32 loads per 1024). No workgroup memory, no barriers. On a
// discrete GPU this would be uncoalesced and spill; matmul.rs picks the tiled kernel there.
// Host constants: RM, RN (the block), LANES (workgroup size; one SIMD vector on lavapipe).
// Invocation l of workgroup (gx, gy) owns rows gy·RM .. +RM and columns (gx·LANES + l)·RN .. +RN.

#include "matmul_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

#include "activation.wgsl"

@compute @workgroup_size(LANES, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let r0 = (wid.y + wid.z * nwg.y) * RM;
    let c0 = (wid.x * LANES + lid.x) * RN;
    if (r0 >= p.m) { return; }
    let k4 = p.k / 4u;
    // Rows and columns past the edge are clamped to the last one: their loads stay in bounds and their results
    // are simply not stored.
#unroll i RM
    let xr{i} = min(r0 + {i}u, p.m - 1u) * (p.ldx / 4u);
#end
#unroll j RN
    let wr{j} = min(c0 + {j}u, p.n - 1u) * k4;
#end
#unroll i RM
#unroll j RN
    var s{i}_{j} = 0.0;
#end
#end
    for (var t = 0u; t < k4; t++) {
#unroll i RM
        let a{i} = x[xr{i} + t];
#end
#unroll j RN
        let b{j} = w[wr{j} + t];
#unroll i RM
        s{i}_{j} += dot(a{i}, b{j});
#end
#end
    }
#unroll j RN
    if (c0 + {j}u < p.n) {
        var bias = 0.0;
        if (p.has_bias != 0u) { bias = b[c0 + {j}u]; }
#unroll i RM
        if (r0 + {i}u < p.m) { y[(r0 + {i}u) * p.ldy + c0 + {j}u] = activate(s{i}_{j} + bias, p.act); }
#end
    }
#end
}
