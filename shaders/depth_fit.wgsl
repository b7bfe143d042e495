// Robust fit of a depth image's scale σ and offset δ = σ·e along the crop centre's ray to a reconstructed cloud
// (ops::depth_fit documents the estimator; its CPU reference `depth_fit_cpu` is the same algorithm in f64).
// Entry points, in recording order: depth_fit_clear → depth_fit_project → depth_fit_zbuffer → depth_fit_visible
// → ROUNDS × (depth_fit_observe, depth_fit_cost, depth_fit_pick) → depth_fit_observe (round = ROUNDS: the chosen
// offset) → depth_fit_final. Every median is an exact select (4 radix passes of 8 bits over the f32 bits of
// non-negative keys) inside one workgroup per candidate offset; sums are fixed-order trees (deterministic).
// Host constants: WG (a power of two ≥ 256), K (candidates 2K + 1 per round), LMEDS, ROUNDS, REFITS, MIN_OBS;
// floats TAU_FLOOR, MAD, INLIER_K, AGREE, RELIEF, VIS_CELLS, VIS_TOL, BIG (the cost of an invalid candidate).

struct Params {
    r0: vec4<f32>,   // rows of R (TGS → scale-1 camera), t1 in w
    r1: vec4<f32>,
    r2: vec4<f32>,
    axis: vec4<f32>, // the crop centre's unit ray (xyz)
    k: vec4<f32>,    // fx, fy, cx, cy (OpenCV pixel centres)
    w: u32,
    h: u32,
    n: u32,          // cloud points
    area: u32,       // masked pixels
    round: u32,      // observe / cost / pick: the round; ROUNDS for the final observation
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> cloud: array<f32>;               // [n, 3] TGS frame
@group(0) @binding(2) var<storage, read> depth: array<f32>;               // [h, w]: 0 unmasked, < 0 masked invalid
@group(0) @binding(3) var<storage, read_write> atoms: array<atomic<u32>>; // A_* header, then the z-buffer
@group(0) @binding(4) var<storage, read_write> work: array<f32>;          // S_* state, candidates, camera points
@group(0) @binding(5) var<storage, read_write> obs: array<vec2<f32>>;     // [2K + 1, n] (model z, depth); x = 0: none
@group(0) @binding(6) var<storage, read_write> result: array<f32>;        // O_* (ops::depth_fit::Out)

// atoms
const A_NIN: u32 = 0u;    // points on a masked pixel
const A_NVIS: u32 = 1u;   // visible points
const A_LO: u32 = 2u;     // 3 order keys of the cloud's per-axis minimum, then 3 of its maximum
const A_ZBUF: u32 = 16u;
// work: state
const S_CENTER: u32 = 0u;
const S_HALF: u32 = 1u;
const S_TAU: u32 = 2u;
const S_FITTED: u32 = 3u;
const S_POLISH: u32 = 4u;
const S_NOBS0: u32 = 5u;
const S_SIGMA0: u32 = 6u;
const S_VALID0: u32 = 7u;
const S_STATUS: u32 = 8u;
const S_COUNT: u32 = 9u;
const S_EFINAL: u32 = 10u;
const S_SPAN: u32 = 11u;
// work: per candidate (stride 8): cost, σ, observations, valid, mean and std of the model depths
const CAND: u32 = 32u;
const CAM: u32 = 576u;    // [n, 4]: scale-1 camera point, visible flag
// result
const O_SIGMA: u32 = 0u;
const O_DELTA: u32 = 1u;
const O_STATUS: u32 = 2u;
const O_COUNT: u32 = 3u;
const O_VISIBLE: u32 = 4u;
const O_OBSERVED: u32 = 5u;
const O_INLIERS: u32 = 6u;
const O_RMS: u32 = 7u;
const O_THRESHOLD: u32 = 8u;
const O_FITTED: u32 = 9u;
const O_EVALS: u32 = 10u;
const O_E: u32 = 11u;
const TOO_FEW: f32 = 1.0;
const FAILED: f32 = 2.0;
const KEY_RATIO: u32 = 0u;
const KEY_RESID: u32 = 1u;
const KEY_DEPTH: u32 = 2u;

var<workgroup> hist: array<atomic<u32>, 256>;
var<workgroup> sel_prefix: u32;
var<workgroup> sel_rank: u32;
var<workgroup> red: array<f32, WG>;
var<workgroup> wg_best: u32;
var<workgroup> wg_flag: u32;

fn cam_point(i: u32) -> vec3<f32> {
    let q = vec3<f32>(cloud[3u * i], cloud[3u * i + 1u], cloud[3u * i + 2u]);
    return vec3<f32>(dot(p.r0.xyz, q) + p.r0.w, dot(p.r1.xyz, q) + p.r1.w, dot(p.r2.xyz, q) + p.r2.w);
}

// Pixel-edge image coordinates of a camera point in front (z > 0).
fn project(q: vec3<f32>) -> vec2<f32> {
    return vec2<f32>(p.k.x * q.x / q.z + p.k.z + 0.5, p.k.y * q.y / q.z + p.k.w + 0.5);
}

// The pixel index a camera point lands on, or 0xffffffff outside the image / behind the camera.
fn pixel_of(q: vec3<f32>) -> u32 {
    if (q.z <= 0.0) {
        return 0xffffffffu;
    }
    let x = project(q);
    let c = floor(x.x);
    let r = floor(x.y);
    if (c >= 0.0 && r >= 0.0 && c < f32(p.w) && r < f32(p.h)) {
        return u32(r) * p.w + u32(c);
    }
    return 0xffffffffu;
}

// The visibility z-buffer's cell size in pixels (about six front-surface points share a cell).
fn cell_size() -> f32 {
    let n_in = max(atomicLoad(&atoms[A_NIN]), 1u);
    return max(sqrt(VIS_CELLS * f32(p.area) / f32(n_in)), 1.0);
}

fn cell_of(pix: u32, cell: f32) -> u32 {
    let gw = u32(ceil(f32(p.w) / cell));
    let gh = u32(ceil(f32(p.h) / cell));
    let c = pix % p.w;
    let r = pix / p.w;
    return min(u32(f32(r) / cell), gh - 1u) * gw + min(u32(f32(c) / cell), gw - 1u);
}

// Monotonic u32 key of an f32 (atomic min / max of signed values).
fn order_key(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

fn from_key(k: u32) -> f32 {
    return bitcast<f32>(select(~k, k & 0x7fffffffu, (k & 0x80000000u) != 0u));
}

// Candidate k's offset e (metres per unit scale) in the current round.
fn cand_e(k: u32) -> f32 {
    return work[S_CENTER] + work[S_HALF] * (f32(i32(k) - i32(K)) / f32(K));
}

// One invocation per word of atoms; the workgroups may be laid out in 2-D past 65535 (linear wid.x + wid.y·nwg.x).
@compute @workgroup_size(WG)
fn depth_fit_clear(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < A_ZBUF) {
        var v = 0u;
        if (i >= A_LO && i < A_LO + 3u) {
            v = 0xffffffffu;
        }
        atomicStore(&atoms[i], v);
    } else if (i < A_ZBUF + p.w * p.h) {
        atomicStore(&atoms[i], 0x7f800000u); // +inf
    }
}

@compute @workgroup_size(WG)
fn depth_fit_project(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n) {
        return;
    }
    let v = cam_point(i);
    work[CAM + 4u * i] = v.x;
    work[CAM + 4u * i + 1u] = v.y;
    work[CAM + 4u * i + 2u] = v.z;
    work[CAM + 4u * i + 3u] = 0.0;
    for (var a = 0u; a < 3u; a = a + 1u) {
        let key = order_key(cloud[3u * i + a]);
        atomicMin(&atoms[A_LO + a], key);
        atomicMax(&atoms[A_LO + 3u + a], key);
    }
    let pix = pixel_of(v);
    if (pix != 0xffffffffu && depth[pix] != 0.0) {
        atomicAdd(&atoms[A_NIN], 1u);
    }
}

fn cam_of(i: u32) -> vec3<f32> {
    return vec3<f32>(work[CAM + 4u * i], work[CAM + 4u * i + 1u], work[CAM + 4u * i + 2u]);
}

@compute @workgroup_size(WG)
fn depth_fit_zbuffer(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n) {
        return;
    }
    let v = cam_of(i);
    let pix = pixel_of(v);
    if (pix != 0xffffffffu) {
        // z > 0: its f32 bits order as the values do.
        atomicMin(&atoms[A_ZBUF + cell_of(pix, cell_size())], bitcast<u32>(v.z));
    }
}

@compute @workgroup_size(WG)
fn depth_fit_visible(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i == 0u) {
        var span = 0.0;
        for (var a = 0u; a < 3u; a = a + 1u) {
            span = max(span, from_key(atomicLoad(&atoms[A_LO + 3u + a])) - from_key(atomicLoad(&atoms[A_LO + a])));
        }
        work[S_CENTER] = 0.0;
        work[S_HALF] = span;
        work[S_SPAN] = span;
        work[S_TAU] = 0.0;
        work[S_FITTED] = 0.0;
        work[S_POLISH] = 0.0;
        work[S_STATUS] = 0.0;
        work[S_COUNT] = 0.0;
        work[S_EFINAL] = 0.0;
    }
    if (i >= p.n) {
        return;
    }
    let v = cam_of(i);
    let pix = pixel_of(v);
    if (pix == 0xffffffffu) {
        return;
    }
    let cell = cell_size();
    let zmin = bitcast<f32>(atomicLoad(&atoms[A_ZBUF + cell_of(pix, cell)]));
    let tol = VIS_TOL * cell * v.z / min(p.k.x, p.k.y);
    if (v.z <= zmin + tol) {
        work[CAM + 4u * i + 3u] = 1.0;
        atomicAdd(&atoms[A_NVIS], 1u);
    }
}

// Depth at pixel-edge coordinates x: the valid masked pixels of the 3×3 block around the nearest pixel that agree
// with the block's median to AGREE, a least-squares plane through them (integer offsets: the normal equations
// are exact) evaluated at x; the median when fewer than 3 agree or they are collinear; < 0 when none is valid.
fn sample_depth(x: vec2<f32>) -> f32 {
    let u = x.x - 0.5;
    let v = x.y - 0.5;
    let cf = clamp(floor(u + 0.5), -2.0, f32(p.w) + 2.0);
    let rf = clamp(floor(v + 0.5), -2.0, f32(p.h) + 2.0);
    let c0 = i32(cf);
    let r0 = i32(rf);
    var zs: array<f32, 9>;
    var du: array<f32, 9>;
    var dv: array<f32, 9>;
    var n = 0u;
    for (var j = 0; j < 9; j = j + 1) {
        let r = r0 + j / 3 - 1;
        let c = c0 + j % 3 - 1;
        if (c >= 0 && r >= 0 && c < i32(p.w) && r < i32(p.h)) {
            let z = depth[u32(r) * p.w + u32(c)];
            if (z > 0.0) {
                zs[n] = z;
                du[n] = f32(c - c0);
                dv[n] = f32(r - r0);
                n = n + 1u;
            }
        }
    }
    if (n == 0u) {
        return -1.0;
    }
    // the median (rank n/2): the first value with at most n/2 below it and more than n/2 at or below it
    let rank = n / 2u;
    var zmed = zs[0];
    for (var a = 0u; a < n; a = a + 1u) {
        var below = 0u;
        var upto = 0u;
        for (var b = 0u; b < n; b = b + 1u) {
            below = below + select(0u, 1u, zs[b] < zs[a]);
            upto = upto + select(0u, 1u, zs[b] <= zs[a]);
        }
        if (below <= rank && upto > rank) {
            zmed = zs[a];
            break;
        }
    }
    // normal equations of z = a + b·du + c·dv
    var m00 = 0.0; var m01 = 0.0; var m02 = 0.0; var m11 = 0.0; var m12 = 0.0; var m22 = 0.0;
    var q0 = 0.0; var q1 = 0.0; var q2 = 0.0;
    var kept = 0u;
    for (var a = 0u; a < n; a = a + 1u) {
        if (abs(zs[a] - zmed) <= AGREE * zmed) {
            let x1 = du[a];
            let x2 = dv[a];
            m00 = m00 + 1.0; m01 = m01 + x1; m02 = m02 + x2;
            m11 = m11 + x1 * x1; m12 = m12 + x1 * x2; m22 = m22 + x2 * x2;
            q0 = q0 + zs[a]; q1 = q1 + x1 * zs[a]; q2 = q2 + x2 * zs[a];
            kept = kept + 1u;
        }
    }
    // adjugate of the symmetric matrix; its determinant is an integer
    let c00 = m11 * m22 - m12 * m12;
    let c01 = m02 * m12 - m01 * m22;
    let c02 = m01 * m12 - m02 * m11;
    let c11 = m00 * m22 - m02 * m02;
    let c12 = m01 * m02 - m00 * m12;
    let c22 = m00 * m11 - m01 * m01;
    let det = m00 * c00 + m01 * c01 + m02 * c02;
    if (kept < 3u || abs(det) < 0.5) {
        return zmed;
    }
    let a0 = (c00 * q0 + c01 * q1 + c02 * q2) / det;
    let a1 = (c01 * q0 + c11 * q1 + c12 * q2) / det;
    let a2 = (c02 * q0 + c12 * q1 + c22 * q2) / det;
    return a0 + a1 * (u - cf) + a2 * (v - rf);
}

// gid.x: point, gid.y: candidate (round < ROUNDS) — or the final offset into row 0 (round = ROUNDS).
@compute @workgroup_size(WG)
fn depth_fit_observe(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let c = gid.y;
    if (i >= p.n) {
        return;
    }
    var e = 0.0;
    if (p.round == ROUNDS) {
        e = work[S_EFINAL];
    } else {
        let live = p.round == 0u || (work[S_FITTED] != 0.0 && (p.round < LMEDS || work[S_POLISH] != 0.0));
        if (!live) {
            return;
        }
        e = cand_e(c);
    }
    var o = vec2<f32>(0.0, 0.0);
    if (work[CAM + 4u * i + 3u] != 0.0) {
        let q = cam_of(i) + p.axis.xyz * e;
        if (q.z > 0.0) {
            let z = sample_depth(project(q));
            if (z > 0.0) {
                o = vec2<f32>(q.z, z);
            }
        }
    }
    obs[c * p.n + i] = o;
}

fn key_of(o: vec2<f32>, kind: u32, sig: f32) -> f32 {
    if (kind == KEY_RATIO) {
        return o.y / o.x;
    }
    if (kind == KEY_RESID) {
        return abs(o.y - sig * o.x);
    }
    return o.y;
}

// The rank-th smallest key over candidate row c's observations (its first `cnt` points; 0 skips the work): an
// exact radix select on the key's bits (keys ≥ 0). Call in uniform control flow; garbage when rank ≥ count.
fn select_rank(lid: u32, c: u32, cnt: u32, kind: u32, sig: f32, rank: u32) -> f32 {
    let masks = array<u32, 4>(0u, 0xff000000u, 0xffff0000u, 0xffffff00u);
    if (lid == 0u) {
        sel_prefix = 0u;
        sel_rank = rank;
    }
    workgroupBarrier();
    for (var ps = 0u; ps < 4u; ps = ps + 1u) {
        let shift = 24u - 8u * ps;
        if (lid < 256u) {
            atomicStore(&hist[lid], 0u);
        }
        workgroupBarrier();
        let prefix = sel_prefix;
        let hi = masks[ps];
        for (var i = lid; i < cnt; i = i + WG) {
            let o = obs[c * p.n + i];
            if (o.x > 0.0) {
                let b = bitcast<u32>(key_of(o, kind, sig));
                if ((b & hi) == (prefix & hi)) {
                    atomicAdd(&hist[(b >> shift) & 255u], 1u);
                }
            }
        }
        workgroupBarrier();
        if (lid == 0u) {
            var acc = 0u;
            for (var d = 0u; d < 256u; d = d + 1u) {
                let hd = atomicLoad(&hist[d]);
                if (acc + hd > sel_rank) {
                    sel_prefix = sel_prefix | (d << shift);
                    sel_rank = sel_rank - acc;
                    break;
                }
                acc = acc + hd;
            }
        }
        workgroupBarrier();
    }
    let r = bitcast<f32>(sel_prefix);
    workgroupBarrier();
    return r;
}

fn wg_sum(lid: u32, x: f32) -> f32 {
    red[lid] = x;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (lid < w) {
            red[lid] = red[lid] + red[lid + w];
        }
        workgroupBarrier();
    }
    let s = red[0];
    workgroupBarrier();
    return s;
}

// Over candidate row c's observations within `tau` of z = s·m: (Σ m·z, Σ m², count), for σ's least squares.
fn inlier_sums(lid: u32, c: u32, cnt: u32, s: f32, tau: f32) -> vec3<f32> {
    var a = 0.0;
    var b = 0.0;
    var ni = 0.0;
    for (var i = lid; i < cnt; i = i + WG) {
        let o = obs[c * p.n + i];
        if (o.x > 0.0 && abs(o.y - s * o.x) <= tau) {
            a = a + o.x * o.y;
            b = b + o.x * o.x;
            ni = ni + 1.0;
        }
    }
    return vec3<f32>(wg_sum(lid, a), wg_sum(lid, b), wg_sum(lid, ni));
}

fn is_valid(n_obs: f32, n_vis: f32) -> bool {
    return n_obs >= f32(MIN_OBS) && 2.0 * n_obs > n_vis;
}

// One workgroup per candidate: observations, σ by median ratio, the round's cost (LMedS: the median absolute
// residual over every visible point, unobserved = +∞; polish: the truncated quadratic at S_TAU).
@compute @workgroup_size(WG)
fn depth_fit_cost(@builtin(local_invocation_id) lid3: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let lid = lid3.x;
    let c = wid.x;
    if (lid == 0u) {
        let live = p.round == 0u || (work[S_FITTED] != 0.0 && (p.round < LMEDS || work[S_POLISH] != 0.0));
        wg_flag = select(0u, 1u, live);
    }
    let live = workgroupUniformLoad(&wg_flag) != 0u;
    let cnt = select(0u, p.n, live);
    let n_vis = f32(atomicLoad(&atoms[A_NVIS]));
    var k_obs = 0.0;
    var k_m = 0.0;
    for (var i = lid; i < cnt; i = i + WG) {
        let o = obs[c * p.n + i];
        if (o.x > 0.0) {
            k_obs = k_obs + 1.0;
            k_m = k_m + o.x;
        }
    }
    let n_obs = wg_sum(lid, k_obs);
    // the relief test reads round 0's centre only
    var mean = 0.0;
    var sd = 0.0;
    if (p.round == 0u) {
        mean = wg_sum(lid, k_m) / max(n_obs, 1.0);
        var k_v = 0.0;
        for (var i = lid; i < cnt; i = i + WG) {
            let o = obs[c * p.n + i];
            if (o.x > 0.0) {
                k_v = k_v + (o.x - mean) * (o.x - mean);
            }
        }
        sd = sqrt(wg_sum(lid, k_v) / max(n_obs, 1.0));
    }
    let valid = is_valid(n_obs, n_vis);
    let sig = select_rank(lid, c, cnt, KEY_RATIO, 0.0, u32(n_obs) / 2u);
    var cost = BIG;
    if (p.round < LMEDS) {
        let rank = u32(n_vis) / 2u;
        let res = select_rank(lid, c, cnt, KEY_RESID, sig, rank);
        if (valid && f32(rank) < n_obs) {
            cost = res;
        }
    } else {
        let tau = work[S_TAU];
        let ls = inlier_sums(lid, c, cnt, sig, tau);
        var s_ls = sig;
        if (ls.z >= f32(MIN_OBS)) {
            s_ls = ls.x / ls.y;
        }
        var q = 0.0;
        for (var i = lid; i < cnt; i = i + WG) {
            let o = obs[c * p.n + i];
            if (o.x > 0.0) {
                let r = o.y - s_ls * o.x;
                q = q + min(r * r, tau * tau);
            }
        }
        let sse = wg_sum(lid, q) + tau * tau * (n_vis - n_obs);
        if (valid) {
            cost = sse;
        }
    }
    if (lid == 0u && live) {
        let at = CAND + 8u * c;
        work[at] = cost;
        work[at + 1u] = sig;
        work[at + 2u] = n_obs;
        work[at + 3u] = select(0.0, 1.0, valid);
        work[at + 4u] = mean;
        work[at + 5u] = sd;
    }
}

// The round's best candidate: the centre unless another costs strictly less (lowest index first).
fn best_candidate() -> u32 {
    var best = K;
    for (var k = 0u; k <= 2u * K; k = k + 1u) {
        if (work[CAND + 8u * k] < work[CAND + 8u * best]) {
            best = k;
        }
    }
    return best;
}

// One workgroup: the round's choice, the next round's bracket, and after the last LMedS round the polish's
// threshold (MAD at the chosen offset).
@compute @workgroup_size(WG)
fn depth_fit_pick(@builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    if (lid == 0u) {
        let r = p.round;
        var fitted = work[S_FITTED] != 0.0;
        var polish_now = 0u;
        if (r == 0u) {
            let c0 = CAND + 8u * K;
            work[S_NOBS0] = work[c0 + 2u];
            work[S_SIGMA0] = work[c0 + 1u];
            work[S_VALID0] = work[c0 + 3u];
            if (work[c0 + 2u] < f32(MIN_OBS)) {
                work[S_STATUS] = TOO_FEW;
                work[S_COUNT] = work[c0 + 2u];
                fitted = false;
            } else {
                fitted = work[c0 + 5u] >= RELIEF * work[c0 + 4u];
            }
            work[S_FITTED] = select(0.0, 1.0, fitted);
        }
        let polish = work[S_POLISH] != 0.0;
        if (fitted && (r < LMEDS || polish)) {
            let best = best_candidate();
            let e = cand_e(best);
            work[S_CENTER] = e;
            work[S_EFINAL] = e;
            if (r + 1u == LMEDS) {
                // the polish brackets ±(the first round's step) around the LMedS optimum
                work[S_HALF] = work[S_SPAN] / f32(K);
                let ok = work[CAND + 8u * best + 3u] != 0.0;
                work[S_POLISH] = select(0.0, 1.0, ok);
                if (ok) {
                    polish_now = 1u;
                    wg_best = best;
                    red[0] = work[CAND + 8u * best + 1u];
                }
            } else {
                work[S_HALF] = work[S_HALF] / f32(K);
            }
        }
        wg_flag = polish_now;
    }
    let go = workgroupUniformLoad(&wg_flag) != 0u;
    let best = wg_best;
    let sig = red[0];
    workgroupBarrier();
    let cnt = select(0u, p.n, go);
    var k_obs = 0.0;
    for (var i = lid; i < cnt; i = i + WG) {
        if (obs[best * p.n + i].x > 0.0) {
            k_obs = k_obs + 1.0;
        }
    }
    let n_obs = wg_sum(lid, k_obs);
    let mad = select_rank(lid, best, cnt, KEY_RESID, sig, u32(n_obs) / 2u);
    let zmed = select_rank(lid, best, cnt, KEY_DEPTH, 0.0, u32(n_obs) / 2u);
    if (lid == 0u && go) {
        work[S_TAU] = max(INLIER_K * MAD * mad, TAU_FLOOR * zmed);
    }
}

// One workgroup: σ by REFITS inlier least-squares refits at the chosen offset (row 0 of obs), the status and the
// statistics.
@compute @workgroup_size(WG)
fn depth_fit_final(@builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let cnt = p.n;
    let n_vis = f32(atomicLoad(&atoms[A_NVIS]));
    var k_obs = 0.0;
    for (var i = lid; i < cnt; i = i + WG) {
        if (obs[i].x > 0.0) {
            k_obs = k_obs + 1.0;
        }
    }
    let n_obs = wg_sum(lid, k_obs);
    let half = u32(n_obs) / 2u;
    let sig_e = select_rank(lid, 0u, cnt, KEY_RATIO, 0.0, half);
    let zmed = select_rank(lid, 0u, cnt, KEY_DEPTH, 0.0, half);
    var status = work[S_STATUS];
    var count = work[S_COUNT];
    var s = sig_e;
    if (!is_valid(n_obs, n_vis)) {
        s = work[S_SIGMA0];
        if (status == 0.0 && work[S_VALID0] == 0.0) {
            status = TOO_FEW;
            count = work[S_NOBS0];
        }
    }
    let floor_m = TAU_FLOOR * zmed;
    var inliers = 0.0;
    var rms = 0.0;
    var tau = 0.0;
    for (var it = 0u; it < REFITS; it = it + 1u) {
        let mad = select_rank(lid, 0u, cnt, KEY_RESID, s, half);
        let t = max(INLIER_K * MAD * mad, floor_m);
        let ls = inlier_sums(lid, 0u, cnt, s, t);
        let sn = ls.z;
        let s_new = ls.x / max(ls.y, 1e-30);
        var q = 0.0;
        for (var i = lid; i < cnt; i = i + WG) {
            let o = obs[i];
            if (o.x > 0.0 && abs(o.y - s * o.x) <= t) {
                let r = o.y - s_new * o.x;
                q = q + r * r;
            }
        }
        let ss = wg_sum(lid, q);
        if (status == 0.0) {
            if (sn < f32(MIN_OBS)) {
                status = TOO_FEW;
                count = sn;
            } else {
                s = s_new;
                inliers = sn;
                rms = sqrt(ss / sn);
                tau = t;
            }
        }
    }
    if (status == 0.0 && !(s > 0.0 && s < BIG)) {
        status = FAILED;
        count = s;
    }
    if (status != 0.0) {
        s = 1.0; // keeps the frame's later stages finite; collect raises the status
    }
    if (lid == 0u) {
        let fitted = work[S_FITTED];
        let e = work[S_EFINAL];
        result[O_SIGMA] = s;
        result[O_DELTA] = s * e;
        result[O_STATUS] = status;
        result[O_COUNT] = count;
        result[O_VISIBLE] = n_vis;
        result[O_OBSERVED] = n_obs;
        result[O_INLIERS] = inliers;
        result[O_RMS] = rms;
        result[O_THRESHOLD] = tau;
        result[O_FITTED] = fitted;
        var rounds = 1u;
        if (fitted != 0.0) {
            rounds = select(LMEDS, ROUNDS, work[S_POLISH] != 0.0);
        }
        result[O_EVALS] = f32(rounds * (2u * K + 1u));
        result[O_E] = e;
    }
}
