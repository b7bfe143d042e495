// The ranking tail of the geometric grasp checks on the GPU: grasp::score_gpu::postprocess_scored (best variant per
// grasp, mask pool, threshold, fallbacks, stable sort by score, greedy NMS, top-k) without a readback of the
// candidates. Host side and the order of the passes: src/ops/grasp_rank.rs.
//
// SELECT = 0, entry rank_best, one thread per network grasp row i: the row's flags (finite, on the mask, above the
//   threshold, has a passing variant, network width fits the hand), its best variant (the highest combined score
//   among the Ok candidates, ties keep the earlier one) and score, the pose NMS compares (TCP and rotation of the
//   fitted frame, or of the network's pose when no variant passed) into info[i]; and the sort pair
//   (key = complement of the order-preserving bits of the score, or of the confidence without a passing variant:
//   an ascending stable sort is then f32::total_cmp descending with ties in row order; value = i).
// SELECT = 1, entry rank_select, ONE workgroup: the counts, the pool (rows on the mask, or every finite row when
//   none is), the list in sorted order (the passing grasps, then the fallbacks) compacted by a workgroup scan, the
//   greedy NMS over the whole list (every survivor counts in after_nms), and the first cap survivors + the stats
//   written to out (RANK_HEADER words, then RANK_STRIDE words per row; f32 as bits).
// Host constants: WG, SELECT, GRASP_STRIDE, POSE_OFFSET, CAND_STRIDE, SCORE_STRIDE, INFO_STRIDE, RANK_HEADER,
// RANK_STRIDE, STATUS_OK and the f32 constant MIN_TERM (the 1e-6 floor of postprocess::weighted).

struct Params {
    rows: u32,        // network grasp rows
    n_scored: u32,    // rows with candidates (the first ones)
    nv: u32,          // variants per scored row
    cap: u32,         // most rows written to out
    has_thr: u32,
    use_mask: u32,    // mask_filter and a mask given
    fallback: u32,
    nms: u32,
    has_view: u32,
    threshold: f32,
    max_opening: f32, // the hand's
    tcp_depth: f32,
    nms_dist2: f32,   // nms_dist * nms_dist as the CPU computes it
    nms_cos: f32,     // the least cosine within nms_angle_deg (cos_bound)
    _a: u32,
    _b: u32,
    view: vec4<f32>,  // towards the camera (.xyz)
    w_lo: vec4<f32>,  // weights: conf, antipodal, support, centroid
    w_hi: vec4<f32>,  // weights: upright, level, narrow, view
}

@group(0) @binding(0) var<uniform> p: Params;

// info row (INFO_STRIDE u32): flags, best candidate, score bits, tcp xyz, rotation row-major (9)
const F_FINITE: u32 = 1u;
const F_MASK: u32 = 2u;
const F_ABOVE: u32 = 4u;
const F_BEST: u32 = 8u;
const F_WIDTH: u32 = 16u;
const IDX_MASK: u32 = 0x3fffffffu; // list entry: row | code << 30

#if SELECT
@group(0) @binding(1) var<storage, read> grasps: array<f32>;      // rows x GRASP_STRIDE
@group(0) @binding(2) var<storage, read> cand: array<f32>;        // n_scored*nv x CAND_STRIDE
@group(0) @binding(3) var<storage, read> values: array<f32>;      // n_scored*nv x SCORE_STRIDE
@group(0) @binding(4) var<storage, read> info: array<u32>;        // rows x INFO_STRIDE
@group(0) @binding(5) var<storage, read> order: array<u32>;       // rows: row indices, best key first
@group(0) @binding(6) var<storage, read_write> list: array<u32>;  // rows: the ranked list, then its survivors
@group(0) @binding(7) var<storage, read_write> out: array<u32>;   // RANK_HEADER + cap x RANK_STRIDE
@group(0) @binding(8) var<storage, read_write> surv: array<f32>;  // rows x 4: the NMS survivors' TCPs

var<workgroup> counts: array<atomic<u32>, 8>;
var<workgroup> scan: array<u32, WG>;
var<workgroup> shared_u: u32;
var<workgroup> nms_n: u32; // survivors so far
var<workgroup> blk_prev: atomic<u32>;
var<workgroup> blk_in: array<atomic<u32>, NB>;
const NB: u32 = 32u; // NMS block: one bit per entry in a u32

const C_FM: u32 = 0u;     // finite and on the mask
const C_THR: u32 = 1u;    // finite and above
const C_MASK: u32 = 2u;   // finite, above and on the mask
const C_GEO: u32 = 3u;    // in the pool with a passing variant
const C_COLL: u32 = 4u;   // ... and above
const C_FB: u32 = 5u;     // written rows that are fallbacks

fn in_pool(f: u32, pool_mask: bool) -> bool {
    return (f & F_FINITE) != 0u && ((f & F_MASK) != 0u || !pool_mask);
}

// Whether row i is in part `part` of the list (0: passing grasps; 1: the fallbacks), given the pool and whether
// any pool row passed the checks.
fn selected(i: u32, part: u32, pool_mask: bool, checked: bool) -> bool {
    let f = info[i * INFO_STRIDE];
    if (!in_pool(f, pool_mask)) {
        return false;
    }
    let best = (f & F_BEST) != 0u;
    let above = (f & F_ABOVE) != 0u;
    if (part == 0u) {
        return checked && best && above;
    }
    if (p.fallback == 0u) {
        return false;
    }
    if (checked) {
        return best && !above;
    }
    return (f & F_WIDTH) != 0u;
}

fn info_f(i: u32, k: u32) -> f32 {
    return bitcast<f32>(info[i * INFO_STRIDE + k]);
}

// Whether postprocess::rotation_angle_deg(a, b) < nms_angle: the larger of the two flips' cosines
// (tr - 1) / 2, clamped, with the CPU's operation order, against the least f32 cosine whose Rust acos in degrees
// is under the angle (the host's `ops::grasp_rank::cos_bound`), so the GPU's acos, far looser than Rust's, never
// decides.
fn within_angle(a: array<f32, 9>, b: array<f32, 9>) -> bool {
    var best = -1.0;
    for (var flip = 0u; flip < 2u; flip++) {
        let s = select(1.0, -1.0, flip == 1u);
        var tr = 0.0;
        for (var row = 0u; row < 3u; row++) {
            tr += a[row * 3u] * b[row * 3u] * s + a[row * 3u + 1u] * b[row * 3u + 1u] * s
                + a[row * 3u + 2u] * b[row * 3u + 2u];
        }
        best = max(best, clamp((tr - 1.0) / 2.0, -1.0, 1.0));
    }
    return best >= p.nms_cos;
}

fn rot_of(i: u32) -> array<f32, 9> {
    var r: array<f32, 9>;
    for (var k = 0u; k < 9u; k++) {
        r[k] = info_f(i, 6u + k);
    }
    return r;
}

fn tcp_of(i: u32) -> vec3<f32> {
    return vec3<f32>(info_f(i, 3u), info_f(i, 4u), info_f(i, 5u));
}

// Whether kept row a suppresses row b (postprocess::nms_top_k: TCPs closer than nms_dist and rotations within
// nms_angle, both strict).
fn suppresses(a: u32, b: u32) -> bool {
    let d = tcp_of(b) - tcp_of(a);
    let d2 = d.x * d.x + d.y * d.y + d.z * d.z;
    return d2 < p.nms_dist2 && within_angle(rot_of(b), rot_of(a));
}

fn put_f(at: u32, v: f32) {
    out[at] = bitcast<u32>(v);
}

@compute @workgroup_size(WG)
fn rank_select(@builtin(local_invocation_index) lid: u32) {
    if (lid < 8u) {
        atomicStore(&counts[lid], 0u);
    }
    workgroupBarrier();
    for (var i = lid; i < p.rows; i += WG) {
        let f = info[i * INFO_STRIDE];
        if ((f & F_FINITE) != 0u) {
            let m = (f & F_MASK) != 0u;
            let a = (f & F_ABOVE) != 0u;
            if (m) { atomicAdd(&counts[C_FM], 1u); }
            if (a) { atomicAdd(&counts[C_THR], 1u); }
            if (a && m) { atomicAdd(&counts[C_MASK], 1u); }
        }
    }
    workgroupBarrier();
    if (lid == 0u) {
        shared_u = atomicLoad(&counts[C_FM]);
    }
    // Nothing on the mask: the pool is every finite row.
    let pool_mask = workgroupUniformLoad(&shared_u) > 0u;
    for (var i = lid; i < p.rows; i += WG) {
        let f = info[i * INFO_STRIDE];
        if (in_pool(f, pool_mask) && (f & F_BEST) != 0u) {
            atomicAdd(&counts[C_GEO], 1u);
            if ((f & F_ABOVE) != 0u) { atomicAdd(&counts[C_COLL], 1u); }
        }
    }
    workgroupBarrier();
    if (lid == 0u) {
        shared_u = atomicLoad(&counts[C_GEO]);
    }
    let checked = workgroupUniformLoad(&shared_u) > 0u;

    // The list in sorted order, part 0 then part 1. Each thread owns a contiguous segment of the sorted rows:
    // it counts its selected rows, one scan over the threads' counts (inclusive Hillis-Steele) gives its first
    // slot, and it writes its rows there in order; a few barriers per part rather than a scan per chunk.
    let seg = (p.rows + WG - 1u) / WG;
    let lo = min(lid * seg, p.rows);
    let hi = min(lo + seg, p.rows);
    var m = 0u;
    for (var part = 0u; part < 2u; part++) {
        let code = select(select(2u, 1u, checked), 0u, part == 0u);
        var c = 0u;
        for (var j = lo; j < hi; j++) {
            if (selected(order[j], part, pool_mask, checked)) { c += 1u; }
        }
        scan[lid] = c;
        workgroupBarrier();
        for (var off = 1u; off < WG; off *= 2u) {
            var v = scan[lid];
            if (lid >= off) { v += scan[lid - off]; }
            workgroupBarrier();
            scan[lid] = v;
            workgroupBarrier();
        }
        var at = m + scan[lid] - c;
        for (var j = lo; j < hi; j++) {
            let idx = order[j];
            if (selected(idx, part, pool_mask, checked)) {
                list[at] = idx | (code << 30u);
                at += 1u;
            }
        }
        m += scan[WG - 1u];
        workgroupBarrier();
    }
    storageBarrier();
    if (lid == 0u) {
        shared_u = m;
    }
    let len = workgroupUniformLoad(&shared_u);

    // Greedy NMS in list order, NB entries at a time: the threads test the block's entries against the
    // survivors so far (bit e of blk_prev: entry e is suppressed by one) and against the block's earlier entries
    // (bit s of blk_in[e]: entry s would suppress entry e), then thread 0 resolves the block in order with the
    // bits and appends its survivors. Survivors are compacted to the front of `list`: a survivor's slot is at or
    // before its own, so no unread entry is overwritten.
    var nk = len;
    if (p.nms != 0u) {
        if (lid == 0u) {
            nms_n = 0u;
        }
        for (var base = 0u; base < len; base += NB) {
            let nb = min(NB, len - base);
            let kept = workgroupUniformLoad(&nms_n); // survivors before this block (has a barrier)
            if (lid < NB) {
                atomicStore(&blk_in[lid], 0u);
            }
            if (lid == 0u) {
                atomicStore(&blk_prev, 0u);
            }
            workgroupBarrier();
            // One thread per entry, stopping at its first suppressor: the least work (a software adapter runs
            // the workgroup on one core).
            // The survivors' TCPs are read from the compact `surv`, the rotation only for a close one.
            for (var e = lid; e < nb; e += WG) {
                let b = list[base + e] & IDX_MASK;
                let tb = tcp_of(b);
                let rb = rot_of(b);
                for (var s = 0u; s < kept; s++) {
                    let d = tb - vec3<f32>(surv[4u * s], surv[4u * s + 1u], surv[4u * s + 2u]);
                    if (d.x * d.x + d.y * d.y + d.z * d.z < p.nms_dist2
                        && within_angle(rb, rot_of(list[s] & IDX_MASK))) {
                        atomicOr(&blk_prev, 1u << e);
                        break;
                    }
                }
            }
            for (var q = lid; q < nb * nb; q += WG) {
                let e = q % nb;
                let s = q / nb;
                if (s < e && suppresses(list[base + s] & IDX_MASK, list[base + e] & IDX_MASK)) {
                    atomicOr(&blk_in[e], 1u << s);
                }
            }
            workgroupBarrier();
            if (lid == 0u) {
                let prev = atomicLoad(&blk_prev);
                var alive = 0u;
                var n = kept;
                for (var e = 0u; e < nb; e++) {
                    if (((prev >> e) & 1u) == 0u && (atomicLoad(&blk_in[e]) & alive) == 0u) {
                        alive |= 1u << e;
                        let le = list[base + e];
                        list[n] = le;
                        let t = tcp_of(le & IDX_MASK);
                        surv[4u * n] = t.x;
                        surv[4u * n + 1u] = t.y;
                        surv[4u * n + 2u] = t.z;
                        n += 1u;
                    }
                }
                nms_n = n;
            }
            storageBarrier();
        }
        nk = workgroupUniformLoad(&nms_n);
    }

    // The first cap survivors.
    let count = min(nk, p.cap);
    for (var r = lid; r < count; r += WG) {
        let e = list[r];
        let i = e & IDX_MASK;
        let code = e >> 30u;
        let o = RANK_HEADER + r * RANK_STRIDE;
        let g = i * GRASP_STRIDE;
        out[o] = i;
        out[o + 1u] = code;
        let conf = grasps[g + 1u];
        if (code == 2u) {
            atomicAdd(&counts[C_FB], 1u);
            for (var k = 0u; k < 16u; k++) {
                put_f(o + 2u + k, grasps[g + POSE_OFFSET + k]);
            }
            put_f(o + 18u, abs(grasps[g + 2u]));
            put_f(o + 19u, conf);
            for (var k = 21u; k < RANK_STRIDE; k++) {
                out[o + k] = 0u;
            }
        } else {
            if (code == 1u) {
                atomicAdd(&counts[C_FB], 1u);
            }
            let c = info[i * INFO_STRIDE + 1u];
            let cb = c * CAND_STRIDE;
            let vb = c * SCORE_STRIDE;
            let t = vec3<f32>(values[vb], values[vb + 1u], values[vb + 2u]);
            for (var row = 0u; row < 3u; row++) {
                for (var col = 0u; col < 3u; col++) {
                    put_f(o + 2u + row * 4u + col, cand[cb + row * 3u + col]);
                }
                put_f(o + 2u + row * 4u + 3u, t[row]);
            }
            put_f(o + 14u, 0.0);
            put_f(o + 15u, 0.0);
            put_f(o + 16u, 0.0);
            put_f(o + 17u, 1.0);
            put_f(o + 18u, values[vb + 5u] - values[vb + 4u]);
            put_f(o + 19u, info_f(i, 2u));
            // Fitted::contact: to_world([contact_x, 0, tcp_depth]) with Frame::to_world's order.
            let x = vec3<f32>(cand[cb], cand[cb + 3u], cand[cb + 6u]);
            let y = vec3<f32>(cand[cb + 1u], cand[cb + 4u], cand[cb + 7u]);
            let z = vec3<f32>(cand[cb + 2u], cand[cb + 5u], cand[cb + 8u]);
            let cx = values[vb + 10u];
            let contact = t + x * cx + y * 0.0 + z * p.tcp_depth;
            put_f(o + 21u, contact.x);
            put_f(o + 22u, contact.y);
            put_f(o + 23u, contact.z);
            put_f(o + 24u, values[vb + 6u]);  // antipodal
            put_f(o + 25u, values[vb + 7u]);  // support
            put_f(o + 26u, values[vb + 8u]);  // centroid
            put_f(o + 27u, values[vb + 9u]);  // upright
            put_f(o + 28u, values[vb + 11u]); // level
            for (var k = 29u; k < RANK_STRIDE; k++) {
                out[o + k] = 0u;
            }
        }
        put_f(o + 20u, conf);
    }
    workgroupBarrier();
    if (lid == 0u) {
        out[0] = count;
        out[1] = p.rows;
        out[2] = atomicLoad(&counts[C_THR]);
        out[3] = atomicLoad(&counts[C_MASK]);
        out[4] = atomicLoad(&counts[C_COLL]);
        out[5] = nk;
        out[6] = count;
        out[7] = atomicLoad(&counts[C_GEO]);
        out[8] = select(0u, 1u, atomicLoad(&counts[C_COLL]) == 0u);
        out[9] = select(0u, 1u, atomicLoad(&counts[C_GEO]) == 0u);
        out[10] = atomicLoad(&counts[C_FB]);
        out[11] = p.cap;
        for (var k = 12u; k < RANK_HEADER; k++) {
            out[k] = 0u;
        }
    }
}
#else
@group(0) @binding(1) var<storage, read> grasps: array<f32>;      // rows x GRASP_STRIDE
@group(0) @binding(2) var<storage, read> cand: array<f32>;        // n_scored*nv x CAND_STRIDE
@group(0) @binding(3) var<storage, read> status: array<u32>;      // n_scored*nv
@group(0) @binding(4) var<storage, read> values: array<f32>;      // n_scored*nv x SCORE_STRIDE
@group(0) @binding(5) var<storage, read> mask: array<u32>;        // rows (read only with use_mask)
@group(0) @binding(6) var<storage, read_write> info: array<u32>;  // rows x INFO_STRIDE
@group(0) @binding(7) var<storage, read_write> keys: array<u32>;  // rows
@group(0) @binding(8) var<storage, read_write> vals: array<u32>;  // rows

// postprocess::weighted: w == 0 -> 1, else max(v, 1e-6)^w.
fn weighted(v: f32, w: f32) -> f32 {
    if (w == 0.0) {
        return 1.0;
    }
    return pow(max(v, MIN_TERM), w);
}

fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

// postprocess::combined_score of candidate k with confidence conf, the same product order.
fn combined(conf: f32, k: u32) -> f32 {
    let vb = k * SCORE_STRIDE;
    let cb = k * CAND_STRIDE;
    let narrow = clamp(1.0 - (values[vb + 5u] - values[vb + 4u]) / p.max_opening, 0.0, 1.0);
    var view = 1.0;
    if (p.has_view != 0u) {
        let a = vec3<f32>(cand[cb + 2u], cand[cb + 5u], cand[cb + 8u]);
        let v = p.view;
        view = clamp(0.5 * (1.0 - (a.x * v.x + a.y * v.y + a.z * v.z)), 0.0, 1.0);
    }
    return weighted(conf, p.w_lo.x) * weighted(values[vb + 6u], p.w_lo.y)
        * weighted(values[vb + 7u], p.w_lo.z) * weighted(values[vb + 8u], p.w_lo.w)
        * weighted(values[vb + 9u], p.w_hi.x) * weighted(values[vb + 11u], p.w_hi.y)
        * weighted(narrow, p.w_hi.z) * weighted(view, p.w_hi.w);
}

// f32::total_cmp order as u32, complemented: ascending = descending by total_cmp.
fn desc_key(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return ~(b ^ select(0x80000000u, 0xffffffffu, (b >> 31u) != 0u));
}

@compute @workgroup_size(WG)
fn rank_best(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid;
    if (i >= p.rows) { return; }
    let g = i * GRASP_STRIDE;
    var fin = true;
    for (var k = 0u; k < GRASP_STRIDE; k++) {
        fin = fin && finite(grasps[g + k]);
    }
    let conf = grasps[g + 1u];
    var f = 0u;
    if (fin) { f |= F_FINITE; }
    if (p.use_mask == 0u || mask[i] != 0u) { f |= F_MASK; }
    if (p.has_thr == 0u || conf > p.threshold) { f |= F_ABOVE; }
    if (abs(grasps[g + 2u]) <= p.max_opening) { f |= F_WIDTH; }
    var has = false;
    var best = 0.0;
    var bk = 0u;
    if (i < p.n_scored) {
        for (var v = 0u; v < p.nv; v++) {
            let k = i * p.nv + v;
            if (status[k] == STATUS_OK) {
                let s = combined(conf, k);
                if (!has || s > best) {
                    has = true;
                    best = s;
                    bk = k;
                }
            }
        }
    }
    let o = i * INFO_STRIDE;
    var r: array<f32, 9>;
    var t: vec3<f32>;
    if (has) {
        f |= F_BEST;
        let cb = bk * CAND_STRIDE;
        for (var k = 0u; k < 9u; k++) {
            r[k] = cand[cb + k];
        }
        let vb = bk * SCORE_STRIDE;
        t = vec3<f32>(values[vb], values[vb + 1u], values[vb + 2u]);
    } else {
        let pb = g + POSE_OFFSET;
        r = array<f32, 9>(grasps[pb], grasps[pb + 1u], grasps[pb + 2u],
                          grasps[pb + 4u], grasps[pb + 5u], grasps[pb + 6u],
                          grasps[pb + 8u], grasps[pb + 9u], grasps[pb + 10u]);
        t = vec3<f32>(grasps[pb + 3u], grasps[pb + 7u], grasps[pb + 11u]);
        best = conf;
    }
    // Frame::tcp = to_world([0, 0, tcp_depth]), Frame::to_world's order.
    let x = vec3<f32>(r[0], r[3], r[6]);
    let y = vec3<f32>(r[1], r[4], r[7]);
    let z = vec3<f32>(r[2], r[5], r[8]);
    let tcp = t + x * 0.0 + y * 0.0 + z * p.tcp_depth;
    info[o] = f;
    info[o + 1u] = bk;
    info[o + 2u] = bitcast<u32>(best);
    info[o + 3u] = bitcast<u32>(tcp.x);
    info[o + 4u] = bitcast<u32>(tcp.y);
    info[o + 5u] = bitcast<u32>(tcp.z);
    for (var k = 0u; k < 9u; k++) {
        info[o + 6u + k] = bitcast<u32>(r[k]);
    }
    info[o + 15u] = 0u;
    keys[i] = desc_key(best);
    vals[i] = i;
}
#end
