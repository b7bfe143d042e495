// Geometric check and terms of one candidate grasp frame per workgroup: grasp::postprocess::evaluate_frame on
// the GPU. Threads stride over the points; decisions are made by thread 0 and shared through workgroup memory.
//  1. measure_opening: target points in the pads' slab (|y| <= p.finger_half_w, p.finger_z0 <= z <= p.finger_z1,
//     |x - x_seed| <= p.max_opening) go into p.bins (<= BINS) bins of BIN_W along x (BIN_W < PIECE_GAP, so every bin lies in
//     one connected run) as per-bin min/max of the order-preserving bit pattern of x and the least |x - x_seed|.
//     The bin with the least distance (ties: the lower x, as the CPU's first minimum in sorted order) holds the
//     seed point; the run grows over occupied bins while next.min - prev.max <= PIECE_GAP, exactly the CPU's walk
//     over the sorted xs.
//  2. refuse_wide, centring (t moved along x to the middle of the opening).
//  3. hand_collides: box corners against the plane, then obstacle points against the 7 boxes with clearance.
//  4. terms: antipodal (mean |n.x| of pad-band points with a normal), support (CELLS_Y x CELLS_Z cells), centroid.
// Status: 0 no opening, 1 too wide, 2 collides, 3 ok. Values row (SCORE_STRIDE): t (3), width, x_min, x_max,
// antipodal, support, centroid, upright, contact_x (the near surface), level; see ops::grasp_score for what each status fills.
// Host constants: WG, BINS (sized for the widest hand accepted), CAND_STRIDE, SCORE_STRIDE, CELLS_Y, CELLS_Z and the
// f32 constants BIN_W, PIECE_GAP, CONTACT_BAND, CENTROID_SIGMA. The hand's numbers and boxes come in the params.

struct Params {
    n: u32,          // candidates
    n_target: u32,
    n_obst: u32,
    has_plane: u32,
    plane: vec4<f32>,    // n.xyz, d (n.p + d = 0, n towards the free side)
    centroid: vec4<f32>, // target centroid .xyz
    clearance: f32,
    plane_clearance: f32,
    centre: u32,
    refuse_wide: u32,
    max_opening: f32,    // the hand (GeoOptions::hand): opening, finger slab, TCP depth, reach
    finger_z0: f32,
    finger_z1: f32,
    finger_half_w: f32,
    tcp_depth: f32,
    reach: f32,
    bins: u32,           // opening-search bins of this hand, <= BINS
    from_header: u32,    // 1: n_target, n_obst and the centroid come from scene_hdr (ops::cloud_geometry's header,
                         // written on the device); n_target / n_obst above are then the buffers' rows

    boxes: array<vec4<f32>, 14>, // hand.boxes(hand.max_opening): lo, hi per box (.xyz)
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> cand: array<f32>;         // n x CAND_STRIDE
@group(0) @binding(2) var<storage, read> tgt: array<f32>;          // n_target x 3
@group(0) @binding(3) var<storage, read> normals: array<f32>;      // n_target x 3
@group(0) @binding(4) var<storage, read> obst: array<f32>;         // n_obst x 3
@group(0) @binding(5) var<storage, read_write> status: array<u32>; // n
@group(0) @binding(6) var<storage, read_write> vals: array<f32>;   // n x SCORE_STRIDE
@group(0) @binding(7) var<storage, read> scene_hdr: array<u32>;    // n_target, n_obst, status, 0, centroid bits, 0

var<workgroup> bmin: array<atomic<u32>, BINS>;
var<workgroup> bmax: array<atomic<u32>, BINS>;
var<workgroup> bdist: array<atomic<u32>, BINS>;
var<workgroup> hit: atomic<u32>;
var<workgroup> cells: atomic<u32>;
var<workgroup> red_sum: array<f32, WG>;
var<workgroup> red_n: array<u32, WG>;
// Thread 0's decisions: stage (0 no opening, 1 too wide, 3 go on), centred t, x_min, x_max.
var<workgroup> dec_stage: u32;
var<workgroup> dec_t: vec3<f32>;
var<workgroup> dec_x: vec2<f32>;
var<workgroup> dec_near_min: u32;

var<private> R: array<f32, 9>;


// Frame::to_local / to_world with the CPU's operation order.
fn to_local(q: vec3<f32>, t: vec3<f32>) -> vec3<f32> {
    let d = vec3<f32>(q.x - t.x, q.y - t.y, q.z - t.z);
    return vec3<f32>(R[0] * d.x + R[3] * d.y + R[6] * d.z,
                     R[1] * d.x + R[4] * d.y + R[7] * d.z,
                     R[2] * d.x + R[5] * d.y + R[8] * d.z);
}
fn to_world(l: vec3<f32>, t: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(t.x + R[0] * l.x + R[1] * l.y + R[2] * l.z,
                     t.y + R[3] * l.x + R[4] * l.y + R[5] * l.z,
                     t.z + R[6] * l.x + R[7] * l.y + R[8] * l.z);
}
fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 { return a.x * b.x + a.y * b.y + a.z * b.z; }
fn tpoint(i: u32) -> vec3<f32> { return vec3<f32>(tgt[3u * i], tgt[3u * i + 1u], tgt[3u * i + 2u]); }

// Monotone f32 <-> u32 map (negative values reversed below the positives), for atomicMin/Max on floats.
fn key(x: f32) -> u32 {
    let b = bitcast<u32>(x);
    return select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}
fn unkey(k: u32) -> f32 {
    return bitcast<f32>(select(~k, k ^ 0x80000000u, (k & 0x80000000u) != 0u));
}

// The slab_points sphere prefilter: centre and squared radius around the slab at x_seed, half-length `search`.
fn slab_centre(seed: f32, t: vec3<f32>) -> vec3<f32> {
    return to_world(vec3<f32>(seed, 0.0, 0.5 * (p.finger_z0 + p.finger_z1)), t);
}
fn slab_rad2(search: f32) -> f32 {
    let hz = 0.5 * (p.finger_z1 - p.finger_z0);
    let hw = p.finger_half_w;
    let rad = sqrt(search * search + hz * hz + hw * hw);
    return rad * rad;
}
fn in_slab(l: vec3<f32>, seed: f32, search: f32) -> bool {
    return abs(l.y) <= p.finger_half_w && l.z >= p.finger_z0 && l.z <= p.finger_z1
        && abs(l.x - seed) <= search;
}

@compute @workgroup_size(WG)
fn grasp_score(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_id) lid: vec3<u32>) {
    let ci = wid.x + wid.y * nwg.x;
    if (ci >= p.n) { return; } // uniform per workgroup
    let tid = lid.x;
    let cb = ci * CAND_STRIDE;
    var n_target = p.n_target;
    var n_obst = p.n_obst;
    var scene_c = p.centroid.xyz;
    if (p.from_header != 0u) {
        n_target = min(scene_hdr[0], p.n_target);
        n_obst = min(scene_hdr[1], p.n_obst);
        scene_c = vec3<f32>(bitcast<f32>(scene_hdr[4]), bitcast<f32>(scene_hdr[5]), bitcast<f32>(scene_hdr[6]));
    }
    for (var k = 0u; k < 9u; k = k + 1u) { R[k] = cand[cb + k]; }
    let t0 = vec3<f32>(cand[cb + 9u], cand[cb + 10u], cand[cb + 11u]);
    let seed = cand[cb + 12u];
    let search = p.max_opening;
    let nb = p.bins;
    let gap = PIECE_GAP;
    let band = CONTACT_BAND;

    for (var b = tid; b < nb; b = b + WG) {
        atomicStore(&bmin[b], 0xffffffffu);
        atomicStore(&bmax[b], 0u);
        atomicStore(&bdist[b], 0xffffffffu);
    }
    if (tid == 0u) {
        atomicStore(&hit, 0u);
        atomicStore(&cells, 0u);
    }
    workgroupBarrier();

    // 1. Opening: bin the slab points.
    {
        let c = slab_centre(seed, t0);
        let rad2 = slab_rad2(search);
        let lo = seed - search;
        let bw = BIN_W;
        for (var i = tid; i < n_target; i = i + WG) {
            let q = tpoint(i);
            let d = vec3<f32>(q.x - c.x, q.y - c.y, q.z - c.z);
            if (dot3(d, d) > rad2) { continue; }
            let l = to_local(q, t0);
            if (!in_slab(l, seed, search)) { continue; }
            // Monotone in x: rounding of the subtraction and division never reorders two points.
            let b = min(u32(max(floor((l.x - lo) / bw), 0.0)), nb - 1u);
            atomicMin(&bmin[b], key(l.x));
            atomicMax(&bmax[b], key(l.x));
            atomicMin(&bdist[b], bitcast<u32>(abs(l.x - seed)));
        }
    }
    workgroupBarrier();

    if (tid == 0u) {
        var best = nb;
        var bd = 0xffffffffu;
        for (var b = 0u; b < nb; b = b + 1u) {
            let v = atomicLoad(&bdist[b]);
            if (atomicLoad(&bmin[b]) != 0xffffffffu && v < bd) { bd = v; best = b; }
        }
        var stage = 0u;
        var near_min = 1u;
        var t = t0;
        var x_min = 0.0;
        var x_max = 0.0;
        if (best < nb) {
            var s = best;
            var e = best;
            // Walk down over occupied bins while the gap to the next lower point is <= PIECE_GAP.
            var j = best;
            loop {
                if (j == 0u) { break; }
                j = j - 1u;
                let m = atomicLoad(&bmax[j]);
                if (m == 0u) { continue; }
                if (unkey(atomicLoad(&bmin[s])) - unkey(m) <= gap) { s = j; } else { break; }
            }
            j = best;
            loop {
                j = j + 1u;
                if (j >= nb) { break; }
                let m = atomicLoad(&bmin[j]);
                if (m == 0xffffffffu) { continue; }
                if (unkey(m) - unkey(atomicLoad(&bmax[e])) <= gap) { e = j; } else { break; }
            }
            x_min = unkey(atomicLoad(&bmin[s]));
            x_max = unkey(atomicLoad(&bmax[e]));
            // The near surface (the contact's side), decided before centring as the CPU does.
            near_min = select(0u, 1u, abs(seed - x_min) <= abs(seed - x_max));
            stage = 3u;
            if (p.refuse_wide != 0u && x_max - x_min > p.max_opening - 2.0 * p.clearance) {
                stage = 1u;
            } else if (p.centre != 0u) {
                let mid = 0.5 * (x_min + x_max);
                t = to_world(vec3<f32>(mid, 0.0, 0.0), t0);
                x_min = x_min - mid;
                x_max = x_max - mid;
            }
        }
        dec_stage = stage;
        dec_near_min = near_min;
        dec_t = t;
        dec_x = vec2<f32>(x_min, x_max);
        // Plane: any box corner below plane_clearance.
        if (stage == 3u && p.has_plane != 0u) {
            let n = p.plane.xyz;
            for (var bi = 0u; bi < 7u; bi = bi + 1u) {
                let blo = p.boxes[2u * bi].xyz;
                let bhi = p.boxes[2u * bi + 1u].xyz;
                for (var c = 0u; c < 8u; c = c + 1u) {
                    let l = vec3<f32>(select(bhi.x, blo.x, (c & 1u) == 0u),
                                      select(bhi.y, blo.y, (c & 2u) == 0u),
                                      select(bhi.z, blo.z, (c & 4u) == 0u));
                    if (dot3(n, to_world(l, t)) + p.plane.w < p.plane_clearance) { atomicStore(&hit, 1u); }
                }
            }
        }
    }
    workgroupBarrier();
    let stage = dec_stage;
    let t = dec_t;
    let x_min = dec_x.x;
    let x_max = dec_x.y;

    // 3. Obstacle points against the boxes grown by the clearance.
    if (stage == 3u && atomicLoad(&hit) == 0u) {
        let cl = p.clearance;
        let reach = p.reach + cl;
        let reach2 = reach * reach;
        for (var i = tid; i < n_obst; i = i + WG) {
            if (atomicLoad(&hit) != 0u) { break; } // another thread found one
            let q = vec3<f32>(obst[3u * i], obst[3u * i + 1u], obst[3u * i + 2u]);
            let d = vec3<f32>(q.x - t.x, q.y - t.y, q.z - t.z);
            if (dot3(d, d) > reach2) { continue; }
            let l = to_local(q, t);
            for (var bi = 0u; bi < 7u; bi = bi + 1u) {
                let blo = p.boxes[2u * bi].xyz;
                let bhi = p.boxes[2u * bi + 1u].xyz;
                if (l.x >= blo.x - cl && l.x <= bhi.x + cl && l.y >= blo.y - cl && l.y <= bhi.y + cl
                    && l.z >= blo.z - cl && l.z <= bhi.z + cl) {
                    atomicStore(&hit, 1u);
                    break;
                }
            }
        }
    }
    workgroupBarrier();
    let collides = atomicLoad(&hit) != 0u;
    let ok = stage == 3u && !collides;

    // 4. Terms on the centred frame: the slab around the opening's middle, half-length width/2 + band.
    var asum = 0.0;
    var an = 0u;
    if (ok) {
        let mid = 0.5 * (x_min + x_max);
        let half = 0.5 * (x_max - x_min) + band;
        let c = slab_centre(mid, t);
        let rad2 = slab_rad2(half);
        let xa = vec3<f32>(R[0], R[3], R[6]);
        let hw = p.finger_half_w;
        let z0 = p.finger_z0;
        let z1 = p.finger_z1;
        var mask = 0u;
        for (var i = tid; i < n_target; i = i + WG) {
            let q = tpoint(i);
            let d = vec3<f32>(q.x - c.x, q.y - c.y, q.z - c.z);
            if (dot3(d, d) > rad2) { continue; }
            let l = to_local(q, t);
            if (!in_slab(l, mid, half)) { continue; }
            let nn = vec3<f32>(normals[3u * i], normals[3u * i + 1u], normals[3u * i + 2u]);
            let on_pad = abs(l.x - x_min) <= band || abs(l.x - x_max) <= band;
            if (on_pad && dot3(nn, nn) > 0.5) {
                asum = asum + abs(dot3(nn, xa));
                an = an + 1u;
            }
            let cy = min(u32(max(((l.y + hw) / (2.0 * hw)) * f32(CELLS_Y), 0.0)), CELLS_Y - 1u);
            let cz = min(u32(max(((l.z - z0) / (z1 - z0)) * f32(CELLS_Z), 0.0)), CELLS_Z - 1u);
            mask = mask | (1u << (cy * CELLS_Z + cz));
        }
        if (mask != 0u) { atomicOr(&cells, mask); }
    }
    red_sum[tid] = asum;
    red_n[tid] = an;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if (tid < s) {
            red_sum[tid] = red_sum[tid] + red_sum[tid + s];
            red_n[tid] = red_n[tid] + red_n[tid + s];
        }
        workgroupBarrier();
    }

    if (tid == 0u) {
        var st = stage;
        if (stage == 3u && collides) { st = 2u; }
        var antipodal = 0.0;
        var support = 0.0;
        var centroid = 0.0;
        var upright = 0.0;
        var level = 0.0;
        if (ok) {
            upright = 1.0;
            level = 1.0;
            if (p.has_plane != 0u) {
                upright = 0.5 * (1.0 - dot3(vec3<f32>(R[2], R[5], R[8]), p.plane.xyz));
                level = 1.0 - abs(dot3(vec3<f32>(R[0], R[3], R[6]), p.plane.xyz));
            }
            if (red_n[0] > 0u) { antipodal = red_sum[0] / f32(red_n[0]); }
            let filled = f32(countOneBits(atomicLoad(&cells))) / f32(CELLS_Y * CELLS_Z);
            support = min(filled / 0.5, 1.0);
            let cl = to_local(scene_c, t);
            let dz = cl.z - p.tcp_depth;
            let sg = CENTROID_SIGMA;
            let d2 = cl.y * cl.y + dz * dz;
            centroid = exp(-d2 / (sg * sg));
        }
        status[ci] = st;
        let o = ci * SCORE_STRIDE;
        vals[o] = t.x;
        vals[o + 1u] = t.y;
        vals[o + 2u] = t.z;
        vals[o + 3u] = x_max - x_min;
        vals[o + 4u] = x_min;
        vals[o + 5u] = x_max;
        vals[o + 6u] = antipodal;
        vals[o + 7u] = support;
        vals[o + 8u] = centroid;
        vals[o + 9u] = upright;
        vals[o + 10u] = select(x_max, x_min, dec_near_min != 0u);
        vals[o + 11u] = level;
        for (var k = 12u; k < SCORE_STRIDE; k = k + 1u) { vals[o + k] = 0.0; }
    }
}
