// Point-wise layer with a two-part input: y[r, o] = act(bias[o] + sum_k<c1 W[k, o] x1[r, k]
// + sum_k<c2 W[c1 + k, o] x2[r, k]), optionally followed by the per-channel affine s*y + t (a final BatchNorm).
// W is stored transposed ([in, out]) inside the packed weight buffer. Used for the feature-propagation MLPs
// ([interpolated, skip] without building the concatenation), the collapsed heads ([xyz, feature] -> 8), and the
// factorised first Linear of SA levels 1-2 (u = W_x x + W_p p, v = W_p c). Sums run in input order like the CPU
// reference. One thread per output element. Host constants: WG.

struct Params {
    rows: u32, c1: u32, c2: u32, out: u32,
    w: u32,      // offset of W^T in wts
    b: u32,      // offset of the bias, or 0xffffffff for none
    s: u32,      // offset of the affine scale, or 0xffffffff for none (shift follows at t)
    t: u32,
    relu: u32,
    _a: u32, _b: u32, _c: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x1: array<f32>;        // rows x c1
@group(0) @binding(2) var<storage, read> x2: array<f32>;        // rows x c2
@group(0) @binding(3) var<storage, read> wts: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;   // rows x out

@compute @workgroup_size(WG)
fn point_layer(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (g >= p.rows * p.out) { return; }
    let r = g / p.out;
    let o = g % p.out;
    var acc = 0.0;
    if (p.b != 0xffffffffu) { acc = wts[p.b + o]; }
    for (var k = 0u; k < p.c1; k = k + 1u) {
        acc = acc + wts[p.w + k * p.out + o] * x1[r * p.c1 + k];
    }
    for (var k = 0u; k < p.c2; k = k + 1u) {
        acc = acc + wts[p.w + (p.c1 + k) * p.out + o] * x2[r * p.c2 + k];
    }
    if (p.relu == 1u) { acc = max(acc, 0.0); }
    if (p.s != 0xffffffffu) { acc = wts[p.s + o] * acc + wts[p.t + o]; }
    y[g] = acc;
}

// concat: y[r, :] = [x1[r, 0..c1], x2[r, 0..c2], 0 ...] (rows x out, out >= c1 + c2: zero columns pad the row to
// a multiple of 4 for the vec4 matmul), the input of a matmul-path layer.
@compute @workgroup_size(WG)
fn concat(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = (wid.x + wid.y * nwg.x) * WG + lid.x;
    let w = p.out;
    if (g >= p.rows * w) { return; }
    let r = g / w;
    let k = g % w;
    if (k < p.c1) {
        y[g] = x1[r * p.c1 + k];
    } else if (k < p.c1 + p.c2) {
        y[g] = x2[r * p.c2 + (k - p.c1)];
    } else {
        y[g] = 0.0;
    }
}

// affine: y = s * x1 + t per channel (a final BatchNorm after a matmul-path stack), rows x out.
@compute @workgroup_size(WG)
fn affine(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (g >= p.rows * p.out) { return; }
    let o = g % p.out;
    y[g] = wts[p.s + o] * x1[g] + wts[p.t + o];
}
