// 3-NN inverse-squared-distance interpolation (torch_geometric knn_interpolate, k = 3).
// three_nn: one thread per target scans all sources, keeps the 3 nearest by ((dx*dx + dy*dy) + dz*dz)
// (strict < so ties keep the lower index), weights 1 / max(d^2, 1e-16), nearest first.
// interp: one thread per (target, channel): (sum_k f_k * w_k) / ((w0 + w1) + w2), terms nearest first.
// Host constants: WG.

struct Params {
    n: u32,  // sources
    m: u32,  // targets
    c: u32,  // feature channels (interp)
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;           // n x 3
@group(0) @binding(2) var<storage, read> tgt: array<f32>;           // m x 3
@group(0) @binding(3) var<storage, read_write> nn_idx: array<u32>;  // m x 3
@group(0) @binding(4) var<storage, read_write> nn_w: array<f32>;    // m x 3
@group(0) @binding(5) var<storage, read> feat: array<f32>;          // n x c
@group(0) @binding(6) var<storage, read_write> out: array<f32>;     // m x c

@compute @workgroup_size(WG)
fn three_nn(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.m) { return; }
    let t = vec3<f32>(tgt[3u * i], tgt[3u * i + 1u], tgt[3u * i + 2u]);
    var bd = vec3<f32>(3.4e38, 3.4e38, 3.4e38);
    var bi = vec3<u32>(0xffffffffu, 0xffffffffu, 0xffffffffu);
    for (var j = 0u; j < p.n; j = j + 1u) {
        let dx = src[3u * j] - t.x;
        let dy = src[3u * j + 1u] - t.y;
        let dz = src[3u * j + 2u] - t.z;
        let d = dx * dx + dy * dy + dz * dz;
        if (d < bd.z) {
            if (d < bd.y) {
                bd.z = bd.y;
                bi.z = bi.y;
                if (d < bd.x) {
                    bd.y = bd.x;
                    bi.y = bi.x;
                    bd.x = d;
                    bi.x = j;
                } else {
                    bd.y = d;
                    bi.y = j;
                }
            } else {
                bd.z = d;
                bi.z = j;
            }
        }
    }
    nn_idx[3u * i] = bi.x;
    nn_idx[3u * i + 1u] = bi.y;
    nn_idx[3u * i + 2u] = bi.z;
    nn_w[3u * i] = 1.0 / max(bd.x, 1e-16);
    nn_w[3u * i + 1u] = 1.0 / max(bd.y, 1e-16);
    nn_w[3u * i + 2u] = 1.0 / max(bd.z, 1e-16);
}

@compute @workgroup_size(WG)
fn interp(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (g >= p.m * p.c) { return; }
    let i = g / p.c;
    let ch = g % p.c;
    let w0 = nn_w[3u * i];
    let w1 = nn_w[3u * i + 1u];
    let w2 = nn_w[3u * i + 2u];
    var acc = 0.0;
    acc = acc + feat[nn_idx[3u * i] * p.c + ch] * w0;
    acc = acc + feat[nn_idx[3u * i + 1u] * p.c + ch] * w1;
    acc = acc + feat[nn_idx[3u * i + 2u] * p.c + ch] * w2;
    out[g] = acc / (w0 + w1 + w2);
}
