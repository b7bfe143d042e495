// Elementwise kernels: activation, residual add (optionally broadcasting b along rows), GEGLU.
// One invocation per output element; the linear workgroup index is wid.x + wid.y * nwg.x (2-D past 65535).
// Host constants: WG (workgroup size).

struct Params {
    n: u32,     // number of output elements
    act: u32,   // 0 none, 1 GELU (erf), 2 SiLU, 3 ReLU
    bmod: u32,  // add: b index = i % bmod (bmod = n for same-shape add)
    h: u32,     // geglu: output width (input rows are 2h wide: [value | gate])
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

#include "activation.wgsl"

fn index(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid.x;
}

@compute @workgroup_size(WG)
fn unary(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) { return; }
    y[i] = activate(a[i], p.act);
}

@compute @workgroup_size(WG)
fn add(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) { return; }
    y[i] = activate(a[i] + b[i % p.bmod], p.act);
}

@compute @workgroup_size(WG)
fn geglu(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) { return; }
    let r = i / p.h;
    let c = i % p.h;
    let v = a[r * 2u * p.h + c];
    let g = a[r * 2u * p.h + p.h + c];
    y[i] = v * activate(g, 1u);
}
