// Set-abstraction grouping for the GEMM path of an SA branch (the per-edge MLP then runs as dense matmuls over
// m * (cap + 1) edge rows, see ops::sa_mlp::sa_branch_gemm):
// edge_rel: level 0 rows [p_j - c_i] (3 columns);
// edge_uv:  levels 1-2, first layer already applied: relu((u_j - v_i) + b0) with the factorised u, v;
// edge_max: per (centre, channel) max and min over the centre's rows of the last layer's output, then the last BN
//           as s * max + t (s >= 0) or s * min + t (s < 0), written at column `col` of the level's output.
// Edge lists come from ball_query (self-loop quirk applied, padded by repetition). Host constants: WG.

struct Params {
    m: u32,        // centres
    ne: u32,       // rows per centre (cap + 1)
    branch: u32,   // which of ball_query's three edge lists
    c: u32,        // columns of the rows produced / reduced
    b0: u32,       // edge_uv: offset of b0 in wts
    sc: u32,       // edge_max: offsets of the affine in wts
    sh: u32,
    col: u32,      // edge_max: output column offset
    ystride: u32,  // edge_max: output row stride
    _a: u32, _b: u32, _c: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;      // sources x 3
@group(0) @binding(2) var<storage, read> centres: array<f32>;  // m x 3
@group(0) @binding(3) var<storage, read> edges: array<u32>;    // 3 x m x ne
@group(0) @binding(4) var<storage, read> u: array<f32>;        // sources x c
@group(0) @binding(5) var<storage, read> v: array<f32>;        // m x c
@group(0) @binding(6) var<storage, read> wts: array<f32>;
@group(0) @binding(7) var<storage, read> h: array<f32>;        // edge_max input: (m * ne) x c
@group(0) @binding(8) var<storage, read_write> out: array<f32>;

fn gid(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid.x;
}

@compute @workgroup_size(WG)
fn edge_rel(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let r = gid(wid, nwg, lid);
    if (r >= p.m * p.ne) { return; }
    let i = r / p.ne;
    let j = edges[p.branch * p.m * p.ne + r];
    out[3u * r] = src[3u * j] - centres[3u * i];
    out[3u * r + 1u] = src[3u * j + 1u] - centres[3u * i + 1u];
    out[3u * r + 2u] = src[3u * j + 2u] - centres[3u * i + 2u];
}

@compute @workgroup_size(WG)
fn edge_uv(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = gid(wid, nwg, lid);
    if (g >= p.m * p.ne * p.c) { return; }
    let r = g / p.c;
    let o = g % p.c;
    let i = r / p.ne;
    let j = edges[p.branch * p.m * p.ne + r];
    out[g] = max((u[j * p.c + o] - v[i * p.c + o]) + wts[p.b0 + o], 0.0);
}

@compute @workgroup_size(WG)
fn edge_max(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = gid(wid, nwg, lid);
    if (g >= p.m * p.c) { return; }
    let i = g / p.c;
    let o = g % p.c;
    var mx = -3.4e38;
    var mn = 3.4e38;
    for (var q = 0u; q < p.ne; q = q + 1u) {
        let x = h[(i * p.ne + q) * p.c + o];
        mx = max(mx, x);
        mn = min(mn, x);
    }
    let s = wts[p.sc + o];
    out[i * p.ystride + p.col + o] = s * select(mx, mn, s < 0.0) + wts[p.sh + o];
}
