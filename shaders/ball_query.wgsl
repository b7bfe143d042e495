// Ball query for the three radii of a set-abstraction level in one scan (torch_cluster `radius`, CUDA semantics):
// one thread per centre walks the sources in ascending index order and keeps, per radius, the first CAP with
// ((dx*dx + dy*dy) + dz*dz) < r^2 (strict, f32). Unused slots are 0xffffffff; counts are written separately.
// It also writes each centre's message-passing edge list with torch_geometric's self-loop quirk applied and a
// fixed length cap + 1: the ball set without source #i, then source #i, then source #i repeated as padding
// (duplicates change no max or min), so the GEMM path of the SA MLP sees (cap + 1) rows per centre.
// Sources are read four at a time as three vec4 (x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3; binding offsets are
// 256-byte aligned, so the view always is): every lane scans the same sources, and on software adapters each load
// is a gather, so this is a quarter of them. The order of visits, and so the result, is unchanged.
// Host constants: WG.

struct Params {
    n: u32,    // sources
    m: u32,    // centres
    cap: u32,  // neighbours kept per centre and radius
    _pad: u32,
    r2: vec4<f32>,  // squared radii of branches 0, 1, 2 (computed on the host as f32(r) * f32(r))
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;          // n x 3
@group(0) @binding(2) var<storage, read> centres: array<f32>;      // m x 3
@group(0) @binding(3) var<storage, read_write> nbr: array<u32>;    // 3 x m x cap
@group(0) @binding(4) var<storage, read_write> cnt: array<u32>;    // 3 x m
@group(0) @binding(5) var<storage, read_write> edges: array<u32>;  // 3 x m x (cap + 1)
@group(0) @binding(6) var<storage, read> src4: array<vec4<f32>>;   // src again, as vec4

fn d2(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let dx = a.x - b.x;
    let dy = a.y - b.y;
    let dz = a.z - b.z;
    return dx * dx + dy * dy + dz * dz;
}

// Source j at squared distance d: kept for every radius it is inside while that radius has room.
fn visit(k: ptr<function, vec3<u32>>, j: u32, d: f32, b0: u32, b1: u32, b2: u32) {
    if (d < p.r2.x && (*k).x < p.cap) { nbr[b0 + (*k).x] = j; (*k).x = (*k).x + 1u; }
    if (d < p.r2.y && (*k).y < p.cap) { nbr[b1 + (*k).y] = j; (*k).y = (*k).y + 1u; }
    if (d < p.r2.z && (*k).z < p.cap) { nbr[b2 + (*k).z] = j; (*k).z = (*k).z + 1u; }
}

@compute @workgroup_size(WG)
fn ball_query(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.m) { return; }
    let c = vec3<f32>(centres[3u * i], centres[3u * i + 1u], centres[3u * i + 2u]);
    var k = vec3<u32>(0u, 0u, 0u);
    let b0 = (0u * p.m + i) * p.cap;
    let b1 = (1u * p.m + i) * p.cap;
    let b2 = (2u * p.m + i) * p.cap;
    let n4 = p.n / 4u;
    for (var g = 0u; g < n4; g = g + 1u) {
        if (all(k == vec3<u32>(p.cap))) { break; }
        let a = src4[3u * g];
        let b = src4[3u * g + 1u];
        let e = src4[3u * g + 2u];
        visit(&k, 4u * g, d2(a.xyz, c), b0, b1, b2);
        visit(&k, 4u * g + 1u, d2(vec3<f32>(a.w, b.xy), c), b0, b1, b2);
        visit(&k, 4u * g + 2u, d2(vec3<f32>(b.zw, e.x), c), b0, b1, b2);
        visit(&k, 4u * g + 3u, d2(e.yzw, c), b0, b1, b2);
    }
    for (var j = 4u * n4; j < p.n; j = j + 1u) {
        if (all(k == vec3<u32>(p.cap))) { break; }
        visit(&k, j, d2(vec3<f32>(src[3u * j], src[3u * j + 1u], src[3u * j + 2u]), c), b0, b1, b2);
    }
    for (var q = k.x; q < p.cap; q = q + 1u) { nbr[b0 + q] = 0xffffffffu; }
    for (var q = k.y; q < p.cap; q = q + 1u) { nbr[b1 + q] = 0xffffffffu; }
    for (var q = k.z; q < p.cap; q = q + 1u) { nbr[b2 + q] = 0xffffffffu; }
    cnt[i] = k.x;
    cnt[p.m + i] = k.y;
    cnt[2u * p.m + i] = k.z;
    let ne = p.cap + 1u;
    for (var r = 0u; r < 3u; r = r + 1u) {
        let nb = (r * p.m + i) * p.cap;
        let eb = (r * p.m + i) * ne;
        let kr = k[r];
        var e = 0u;
        for (var q = 0u; q < kr; q = q + 1u) {
            let j = nbr[nb + q];
            if (j != i) {
                edges[eb + e] = j;
                e = e + 1u;
            }
        }
        for (; e < ne; e = e + 1u) { edges[eb + e] = i; }
    }
}
