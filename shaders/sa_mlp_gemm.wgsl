// Set-abstraction grouping for the GEMM path of an SA branch (the per-edge MLP then runs as dense matmuls over
// m * (cap + 1) edge rows, see ops::sa_mlp::sa_branch_gemm):
// edge_l0:  level 0, first layer applied per edge: relu(b0 + W0 (p_j - c_i)) (o0 = c columns; W0 transposed in
//           wts at w0, summed x, y, z in order like the CPU reference) — a K = 3 matmul would waste the tiles;
// edge_uv:  levels 1-2, first layer already applied: relu((u_j - v_i) + b0) with the factorised u, v;
// edge_max: per (centre, channel) max and min over the centre's rows of the last layer's output, then the last BN
//           as s * max + t (s >= 0) or s * min + t (s < 0), written at column `col` of the level's output.
// Edge lists come from ball_query (self-loop quirk applied, padded by repetition). Host constants: WG.

struct Params {
    m: u32,        // centres
    ne: u32,       // rows per centre (cap + 1)
    branch: u32,   // which of ball_query's three edge lists
    c: u32,        // columns of the rows produced / reduced
    b0: u32,       // edge_l0 / edge_uv: offset of b0 in wts
    sc: u32,       // edge_max: offsets of the affine in wts
    sh: u32,
    col: u32,      // edge_max: output column offset
    ystride: u32,  // edge_max: output row stride
    w0: u32,       // edge_l0: offset of W0^T in wts
    _b: u32, _c: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;          // sources x 3
@group(0) @binding(2) var<storage, read> centres: array<f32>;      // m x 3
@group(0) @binding(3) var<storage, read> edges: array<u32>;        // 3 x m x ne
@group(0) @binding(4) var<storage, read> u: array<vec4<f32>>;      // sources x c/4
@group(0) @binding(5) var<storage, read> v: array<vec4<f32>>;      // m x c/4
@group(0) @binding(6) var<storage, read> wts: array<f32>;
@group(0) @binding(7) var<storage, read> h: array<vec4<f32>>;      // edge_max input: (m * ne) x c/4
@group(0) @binding(8) var<storage, read_write> out: array<vec4<f32>>;

fn gid(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid.x;
}

fn w4(at: u32) -> vec4<f32> {
    return vec4<f32>(wts[at], wts[at + 1u], wts[at + 2u], wts[at + 3u]);
}

// One thread per (edge row, 4 channels): channels are vec4 groups (c, ystride and col are multiples of 4, checked
// by the host), a quarter of the gathers of a thread per element on software adapters.
@compute @workgroup_size(WG)
fn edge_l0(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = gid(wid, nwg, lid);
    let c4 = p.c / 4u;
    if (g >= p.m * p.ne * c4) { return; }
    let r = g / c4;
    let o = (g % c4) * 4u;
    let i = r / p.ne;
    let j = edges[p.branch * p.m * p.ne + r];
    let rx = src[3u * j] - centres[3u * i];
    let ry = src[3u * j + 1u] - centres[3u * i + 1u];
    let rz = src[3u * j + 2u] - centres[3u * i + 2u];
    var acc = w4(p.b0 + o);
    acc = acc + w4(p.w0 + o) * rx;
    acc = acc + w4(p.w0 + p.c + o) * ry;
    acc = acc + w4(p.w0 + 2u * p.c + o) * rz;
    out[g] = max(acc, vec4<f32>(0.0));
}

@compute @workgroup_size(WG)
fn edge_uv(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = gid(wid, nwg, lid);
    let c4 = p.c / 4u;
    if (g >= p.m * p.ne * c4) { return; }
    let r = g / c4;
    let o4 = g % c4;
    let i = r / p.ne;
    let j = edges[p.branch * p.m * p.ne + r];
    out[g] = max((u[j * c4 + o4] - v[i * c4 + o4]) + w4(p.b0 + o4 * 4u), vec4<f32>(0.0));
}

@compute @workgroup_size(WG)
fn edge_max(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = gid(wid, nwg, lid);
    let c4 = p.c / 4u;
    if (g >= p.m * c4) { return; }
    let i = g / c4;
    let o4 = g % c4;
    var mx = vec4<f32>(-3.4e38);
    var mn = vec4<f32>(3.4e38);
    for (var q = 0u; q < p.ne; q = q + 1u) {
        let x = h[(i * p.ne + q) * c4 + o4];
        mx = max(mx, x);
        mn = min(mn, x);
    }
    let s = w4(p.sc + o4 * 4u);
    out[(i * p.ystride + p.col) / 4u + o4] = s * select(mx, mn, s < vec4<f32>(0.0)) + w4(p.sh + o4 * 4u);
}
