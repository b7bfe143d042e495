// One set-abstraction branch: per centre (one workgroup), the edge set = capped ball set minus source #i plus
// source #i (torch_geometric's self-loop quirk), the shared 3-layer MLP (Linear -> ReLU; BN folded into the next
// Linear) per edge, a running max and min per output channel, and the last BN as s*max+t (s >= 0) or s*min+t
// (s < 0), written into the level's concatenated output at column `col`.
// Layer 0: level 0 computes b0 + W0 (p_j - c_i) per edge; later levels use the factorised form
// (u_j - v_i) + b0 with u = W_x x_j + W_p p_j per source and v = W_p c_i per centre (grasp_heads::point_layer).
// Sums run in input-channel order like the CPU reference. Edges are processed EC at a time through two
// workgroup buffers of EC x HMAX activations. Host constants: WG, EC, HMAX (widest hidden layer), ECAP (cap + 1).

struct Params {
    m: u32, cap: u32, level0: u32, branch: u32,
    o0: u32, o1: u32, o2: u32, ystride: u32,
    w0: u32, b0: u32, w1: u32, b1: u32,
    w2: u32, b2: u32, sc: u32, sh: u32,
    col: u32, _a: u32, _b: u32, _c: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;      // sources x 3
@group(0) @binding(2) var<storage, read> centres: array<f32>;  // m x 3
@group(0) @binding(3) var<storage, read> nbr: array<u32>;      // 3 x m x cap (ball_query)
@group(0) @binding(4) var<storage, read> cnt: array<u32>;      // 3 x m
@group(0) @binding(5) var<storage, read> u: array<f32>;        // sources x o0 (levels > 0)
@group(0) @binding(6) var<storage, read> v: array<f32>;        // m x o0 (levels > 0)
@group(0) @binding(7) var<storage, read> wts: array<f32>;      // packed weights, offsets in p
@group(0) @binding(8) var<storage, read_write> y: array<f32>;  // m x ystride

var<workgroup> edges: array<u32, ECAP>;
var<workgroup> ne: u32;
var<workgroup> bufa: array<f32, EC * HMAX>;
var<workgroup> bufb: array<f32, EC * HMAX>;

@compute @workgroup_size(WG)
fn sa_mlp(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = wid.x + wid.y * nwg.x;
    if (i >= p.m) { return; }
    let t = lid.x;
    if (t == 0u) {
        let base = (p.branch * p.m + i) * p.cap;
        let c = cnt[p.branch * p.m + i];
        var k = 0u;
        for (var q = 0u; q < c; q = q + 1u) {
            let j = nbr[base + q];
            if (j != i) {
                edges[k] = j;
                k = k + 1u;
            }
        }
        edges[k] = i;
        ne = k + 1u;
    }
    let n_e = workgroupUniformLoad(&ne);
    let ci = vec3<f32>(centres[3u * i], centres[3u * i + 1u], centres[3u * i + 2u]);
    var mx = array<f32, 2>(-3.4e38, -3.4e38);
    var mn = array<f32, 2>(3.4e38, 3.4e38);
    for (var e0 = 0u; e0 < n_e; e0 = e0 + EC) {
        let ce = min(EC, n_e - e0);
        // layer 0 -> bufa
        for (var o = t; o < p.o0; o = o + WG) {
            for (var e = 0u; e < ce; e = e + 1u) {
                let j = edges[e0 + e];
                var acc: f32;
                if (p.level0 == 1u) {
                    let r = vec3<f32>(src[3u * j] - ci.x, src[3u * j + 1u] - ci.y, src[3u * j + 2u] - ci.z);
                    acc = wts[p.b0 + o];
                    acc = acc + wts[p.w0 + o] * r.x;
                    acc = acc + wts[p.w0 + p.o0 + o] * r.y;
                    acc = acc + wts[p.w0 + 2u * p.o0 + o] * r.z;
                } else {
                    acc = (u[j * p.o0 + o] - v[i * p.o0 + o]) + wts[p.b0 + o];
                }
                bufa[e * HMAX + o] = max(acc, 0.0);
            }
        }
        workgroupBarrier();
        // layer 1: bufa -> bufb
        for (var o = t; o < p.o1; o = o + WG) {
            var acc: array<f32, EC>;
            let bias = wts[p.b1 + o];
            for (var e = 0u; e < EC; e = e + 1u) { acc[e] = bias; }
            for (var k = 0u; k < p.o0; k = k + 1u) {
                let w = wts[p.w1 + k * p.o1 + o];
                for (var e = 0u; e < EC; e = e + 1u) { acc[e] = acc[e] + w * bufa[e * HMAX + k]; }
            }
            for (var e = 0u; e < ce; e = e + 1u) { bufb[e * HMAX + o] = max(acc[e], 0.0); }
        }
        workgroupBarrier();
        // layer 2: bufb -> running max / min (up to 2 channels per thread)
        for (var oi = 0u; oi < 2u; oi = oi + 1u) {
            let o = t + oi * WG;
            if (o < p.o2) {
                var acc: array<f32, EC>;
                let bias = wts[p.b2 + o];
                for (var e = 0u; e < EC; e = e + 1u) { acc[e] = bias; }
                for (var k = 0u; k < p.o1; k = k + 1u) {
                    let w = wts[p.w2 + k * p.o2 + o];
                    for (var e = 0u; e < EC; e = e + 1u) { acc[e] = acc[e] + w * bufb[e * HMAX + k]; }
                }
                for (var e = 0u; e < ce; e = e + 1u) {
                    let h = max(acc[e], 0.0);
                    mx[oi] = max(mx[oi], h);
                    mn[oi] = min(mn[oi], h);
                }
            }
        }
        workgroupBarrier();
    }
    for (var oi = 0u; oi < 2u; oi = oi + 1u) {
        let o = t + oi * WG;
        if (o < p.o2) {
            let s = wts[p.sc + o];
            let h = select(mx[oi], mn[oi], s < 0.0);
            y[i * p.ystride + p.col + o] = s * h + wts[p.sh + o];
        }
    }
}
