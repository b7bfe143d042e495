// Register-blocked matmul for software adapters: y[m, n] = act(sum_k x[m, k] * w[n, k] + b[n]) (+ r[m, n] when
// p.has_res, added in f32 after the activation), w in PyTorch's
// Linear layout [out, in], k and n multiples of 4 (x and w are read as vec4 along k, y written as vec4 along n).
//
// Why a second matmul: on lavapipe each invocation is one SIMD lane of a CPU core and every buffer or
// workgroup-memory access costs a masked, bounds-checked gather or scatter, while arithmetic is cheap. The tiled
// kernel in matmul.wgsl spends two loads per 16 FMAs per lane; here an invocation owns an RM x 4·RN4 block of
// outputs held in named registers (expanded by `#unroll`) and reads x and w straight from the buffers, so one
// k-step costs RM + 4·RN4 vec4 loads for 16·RM·RN4 FMAs (16 x 16: 32 loads per 1024). No workgroup memory, no
// barriers; stores are vec4 too, which matters when k is short. On a discrete GPU this would be uncoalesced
// and spill; matmul.rs picks the tiled kernel there.
// Host constants: RM (rows per lane), RN4 (vec4 column groups per lane), LANES (workgroup size; one SIMD vector
// on lavapipe), LC (lanes side by side along n; LR = LANES / LC lanes stack along m, so a narrow y still gets a
// full block per lane). Lane l of workgroup (gx, gy) owns rows (gy·LR + l / LC)·RM .. +RM and columns
// (gx·LC + l % LC)·4·RN4 .. +4·RN4. Column j = 4q + c of the block is named _{q}_{c}.

#include "matmul_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> res: array<vec4<f32>>;  // laid out like y, read when p.has_res != 0

#include "activation.wgsl"

@compute @workgroup_size(LANES, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let r0 = ((wid.y + wid.z * nwg.y) * (LANES / LC) + lid.x / LC) * RM;
    let c0 = (wid.x * LC + lid.x % LC) * (4u * RN4);
    if (r0 >= p.m) { return; }
    let k4 = p.k / 4u;
    // Rows and columns past the edge are clamped to the last one: their loads stay in bounds and their results
    // are simply not stored.
#unroll i RM
    let xr{i} = min(r0 + {i}u, p.m - 1u) * (p.ldx / 4u);
#end
#unroll q RN4
#unroll c 4
    let wr{q}_{c} = min(c0 + {q}u * 4u + {c}u, p.n - 1u) * k4;
#end
#end
#unroll i RM
#unroll q RN4
#unroll c 4
    var s{i}_{q}_{c} = 0.0;
#end
#end
#end
    for (var t = 0u; t < k4; t++) {
#unroll i RM
        let a{i} = x[xr{i} + t];
#end
#unroll q RN4
#unroll c 4
        let b{q}_{c} = w[wr{q}_{c} + t];
#unroll i RM
        s{i}_{q}_{c} += dot(a{i}, b{q}_{c});
#end
#end
#end
    }
    // n is a multiple of 4, so a vec4 column group is either wholly inside y or wholly past its edge.
#unroll q RN4
    if (c0 + {q}u * 4u < p.n) {
        var bias = vec4<f32>(0.0);
        if (p.has_bias != 0u) {
            let cb = c0 + {q}u * 4u;
            bias = vec4<f32>(b[cb], b[cb + 1u], b[cb + 2u], b[cb + 3u]);
        }
#unroll i RM
        if (r0 + {i}u < p.m) {
            let v = vec4<f32>(s{i}_{q}_0, s{i}_{q}_1, s{i}_{q}_2, s{i}_{q}_3) + bias;
            let at = ((r0 + {i}u) * p.ldy + c0) / 4u + {q}u;
            var o = vec4<f32>(activate(v.x, p.act), activate(v.y, p.act), activate(v.z, p.act), activate(v.w, p.act));
            if (p.has_res != 0u) { o += res[at]; }
            y[at] = o;
        }
#end
    }
#end
}
