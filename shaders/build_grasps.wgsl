// Grasp construction per sampled point from the collapsed head outputs (cgn-pytorch forward + build_6d_grasps):
// b = z1/|z1|; a = normalize(z2 - (b.z2) b); w_c = clamp(w, -W, W/2); y = normalize(a x b); R = [b | y | a];
// t = c - d a + (w_c/2) b; width = relu(w_c); conf = sigmoid(logit). Output layout: GRASP_STRIDE floats per point,
// see ops::build_grasps. Host constants: WG, HEAD_STRIDE (floats per point in `heads`), GRASP_STRIDE.

struct Params {
    n: u32,
    _a: u32,
    depth: f32,   // gripper depth d (0.1034)
    width: f32,   // gripper width W (0.08)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> heads: array<f32>;     // n x HEAD_STRIDE
@group(0) @binding(2) var<storage, read> pts: array<f32>;       // n x 3
@group(0) @binding(3) var<storage, read_write> out: array<f32>; // n x GRASP_STRIDE

fn nrm(v: vec3<f32>) -> vec3<f32> {
    let l = sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
    return vec3<f32>(v.x / l, v.y / l, v.z / l);
}

@compute @workgroup_size(WG)
fn build_grasps(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.n) { return; }
    let h = HEAD_STRIDE * i;
    let logit = heads[h];
    let b = nrm(vec3<f32>(heads[h + 1u], heads[h + 2u], heads[h + 3u]));
    let z2 = vec3<f32>(heads[h + 4u], heads[h + 5u], heads[h + 6u]);
    let bd = b.x * z2.x + b.y * z2.y + b.z * z2.z;
    let a = nrm(vec3<f32>(z2.x - bd * b.x, z2.y - bd * b.y, z2.z - bd * b.z));
    let wc = min(max(heads[h + 7u], -p.width), p.width / 2.0);
    let yv = nrm(vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x));
    let c = vec3<f32>(pts[3u * i], pts[3u * i + 1u], pts[3u * i + 2u]);
    let tr = vec3<f32>(c.x - p.depth * a.x + (wc / 2.0) * b.x,
                       c.y - p.depth * a.y + (wc / 2.0) * b.y,
                       c.z - p.depth * a.z + (wc / 2.0) * b.z);
    let o = GRASP_STRIDE * i;
    out[o] = logit;
    out[o + 1u] = 1.0 / (1.0 + exp(-logit));
    out[o + 2u] = wc;
    out[o + 3u] = max(wc, 0.0);
    out[o + 4u] = b.x; out[o + 5u] = b.y; out[o + 6u] = b.z;
    out[o + 7u] = a.x; out[o + 8u] = a.y; out[o + 9u] = a.z;
    out[o + 10u] = c.x; out[o + 11u] = c.y; out[o + 12u] = c.z;
    for (var q = 13u; q < 16u; q = q + 1u) { out[o + q] = 0.0; }
    let R = mat3x3<f32>(b, yv, a);
    for (var r = 0u; r < 3u; r = r + 1u) {
        out[o + 16u + 4u * r] = R[0][r];
        out[o + 16u + 4u * r + 1u] = R[1][r];
        out[o + 16u + 4u * r + 2u] = R[2][r];
    }
    out[o + 16u + 3u] = tr.x;
    out[o + 16u + 7u] = tr.y;
    out[o + 16u + 11u] = tr.z;
    out[o + 28u] = 0.0; out[o + 29u] = 0.0; out[o + 30u] = 0.0; out[o + 31u] = 1.0;
}
