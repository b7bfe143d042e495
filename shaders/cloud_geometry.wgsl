// The scene geometry of a cloud on the device: geometry::grasp::SceneGeometry::with_neighbours(points, None,
// neighbours) step by step (host side and the order of the steps: src/ops/cloud_geometry.rs). Every entry point
// runs over a capacity (p.cap rows, one thread per row, workgroups linearised as wid.x + wid.y * nwg.x) and reads
// the live count of its point set from the control buffer `ctl` (slot p.cnt), so nothing goes to the host.
//
// Cells. cell_of(q) = floor(q / p.cell) per axis, saturated to i32 as Rust's `as` does (geometry::cloud::cell_of),
// kept as the order-preserving biased u32 (i32 bits ^ 0x80000000). Sort keys are the cells relative to the point
// set's least cell (min_cells), one full u32 word per axis: exact for any finite cloud. When the three extents fit
// in 32 bits together (plan_key: any cloud under 2^10 cells a side, e.g. 2 m at 2 mm), one packed word
// (z | y | x, z most significant) is sorted instead of three; both orders are the same (z, y, x) lexicographic one.
//
// Host constants: WG (threads per workgroup), HIST (ctl slot of the neighbour-count histogram), HIST_LEN (its
// bins; the last one holds every count past it), STATUS, THR, CENT (ctl slots of the status word, the keep
// threshold's f32 bits and the centroid's three f32 bits), STATUS_HIST (the status bit for a median in the last
// bin), MIN_PCA (the least neighbourhood with a normal), MAX_OFF (ctl offset of a grid's greatest-cell words from
// its least-cell words), PLAN (ctl slots of the key plan: packed flag, packed count, wide count, y and z shifts)
// and the f32 SURFACE_MIN_NEIGHBOURS, SURFACE_MIN_SHARE
// (geometry::cloud::drop_sparse's rule).

struct Params {
    cap: u32,   // rows the dispatch covers
    cnt: u32,   // ctl slot of the live count (of `src`)
    cnt2: u32,  // ctl slot of a second count (concat: of `src2`)
    mn: u32,    // ctl slot of the three least-cell words (stored complemented: atomicMax on zeroed words)
    cell: f32,  // cell size (m): the voxel, or the neighbourhood radius of a grid
    r2: f32,    // neighbourhood radius² (m²), the CPU's radius * radius
    thr: f32,   // threshold: the fixed least count (mode 1)
    mode: u32,  // count_nb: 1 = histogram the counts; threshold: 0 = drop_sparse's median rule, 1 = p.thr
    out: u32,   // ctl slot written (concat)
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// One binding set for every entry point (the registry builds one layout per file); each entry's use is named at it.
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> src2: array<f32>;
@group(0) @binding(3) var<storage, read_write> ua: array<u32>;
@group(0) @binding(4) var<storage, read_write> ub: array<u32>;
@group(0) @binding(5) var<storage, read_write> uc: array<u32>;
@group(0) @binding(6) var<storage, read_write> ud: array<u32>;
@group(0) @binding(7) var<storage, read_write> dst: array<f32>;
@group(0) @binding(8) var<storage, read_write> ctl: array<atomic<u32>>;

fn row(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}
fn live(slot: u32) -> u32 {
    return min(atomicLoad(&ctl[slot]), p.cap);
}
fn pt(i: u32) -> vec3<f32> {
    return vec3<f32>(src[3u * i], src[3u * i + 1u], src[3u * i + 2u]);
}
fn pt2(i: u32) -> vec3<f32> {
    return vec3<f32>(src2[3u * i], src2[3u * i + 1u], src2[3u * i + 2u]);
}
// Bit test, not x == x: a compiler may assume no NaN in float comparisons.
fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}
fn axis_cell(x: f32) -> u32 {
    let f = floor(x / p.cell);
    var c: i32;
    if (f >= 2147483648.0) {
        c = 2147483647;
    } else if (f < -2147483648.0) {
        c = -2147483647 - 1;
    } else {
        c = i32(f);
    }
    return bitcast<u32>(c) ^ 0x80000000u;
}
fn cell_of(q: vec3<f32>) -> vec3<u32> {
    return vec3<u32>(axis_cell(q.x), axis_cell(q.y), axis_cell(q.z));
}
fn min_cell() -> vec3<u32> {
    return vec3<u32>(~atomicLoad(&ctl[p.mn]), ~atomicLoad(&ctl[p.mn + 1u]), ~atomicLoad(&ctl[p.mn + 2u]));
}
// (z, y, x) lexicographic: the order the three stable sorts (x, then y, then z) leave.
fn less(a: vec3<u32>, b: vec3<u32>) -> bool {
    if (a.z != b.z) {
        return a.z < b.z;
    }
    if (a.y != b.y) {
        return a.y < b.y;
    }
    return a.x < b.x;
}

// ---------------------------------------------------------------- compaction
// finite: ua[i] = 1 when row i of src is finite (all rows < p.cap).
@compute @workgroup_size(WG)
fn finite_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    if (i >= p.cap) {
        return;
    }
    ua[i] = select(0u, 1u, finite(src[3u * i]) && finite(src[3u * i + 1u]) && finite(src[3u * i + 2u]));
}

// compact: rows with ua[i] != 0 go to dst row ub[i] (ub = exclusive scan of ua: input order kept).
@compute @workgroup_size(WG)
fn compact(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    if (i >= p.cap || ua[i] == 0u) {
        return;
    }
    let k = ub[i];
    dst[3u * k] = src[3u * i];
    dst[3u * k + 1u] = src[3u * i + 1u];
    dst[3u * k + 2u] = src[3u * i + 2u];
}

// concat: dst = the live rows of src, then those of src2; ctl[p.out] = both counts.
@compute @workgroup_size(WG)
fn concat(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    let a = live(p.cnt);
    let b = live(p.cnt2);
    if (i == 0u) {
        atomicStore(&ctl[p.out], min(a + b, p.cap));
    }
    if (i >= p.cap) {
        return;
    }
    if (i < a) {
        for (var k = 0u; k < 3u; k++) {
            dst[3u * i + k] = src[3u * i + k];
        }
    } else if (i - a < b) {
        for (var k = 0u; k < 3u; k++) {
            dst[3u * i + k] = src2[3u * (i - a) + k];
        }
    }
}

// ---------------------------------------------------------------- cells and their sort
var<workgroup> wg_min: array<atomic<u32>, 3>;
var<workgroup> wg_max: array<atomic<u32>, 3>;

// min_cells: the least cell of the live rows of src into ctl[p.mn ..], complemented, and the greatest into
// ctl[p.mn + MAX_OFF ..] (ctl zeroed before).
@compute @workgroup_size(WG)
fn min_cells(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    if (lid < 3u) {
        atomicStore(&wg_min[lid], 0u);
        atomicStore(&wg_max[lid], 0u);
    }
    workgroupBarrier();
    if (i < live(p.cnt)) {
        let c = cell_of(pt(i));
        for (var a = 0u; a < 3u; a++) {
            atomicMax(&wg_min[a], ~c[a]);
            atomicMax(&wg_max[a], c[a]);
        }
    }
    workgroupBarrier();
    if (lid < 3u) {
        let m = atomicLoad(&wg_min[lid]);
        if (m != 0u) {
            atomicMax(&ctl[p.mn + lid], m);
        }
        atomicMax(&ctl[p.mn + MAX_OFF + lid], atomicLoad(&wg_max[lid]));
    }
}

// plan_key (one thread): whether the relative cells of the live rows fit one packed word (the bit lengths of the
// three extents sum to at most 32); the live count for the packed sort and for the three-word sort (the other 0,
// so its dispatches are empty) and the packing shifts, into ctl[PLAN ..].
@compute @workgroup_size(1)
fn plan_key() {
    let n = live(p.cnt);
    var bits = vec3<u32>(0u);
    if (n > 0u) {
        for (var a = 0u; a < 3u; a++) {
            let ext = atomicLoad(&ctl[p.mn + MAX_OFF + a]) - ~atomicLoad(&ctl[p.mn + a]);
            bits[a] = 32u - countLeadingZeros(ext);
        }
    }
    let packed = bits.x + bits.y + bits.z <= 32u;
    atomicStore(&ctl[PLAN], select(0u, 1u, packed));
    atomicStore(&ctl[PLAN + 1u], select(0u, n, packed));
    atomicStore(&ctl[PLAN + 2u], select(n, 0u, packed));
    atomicStore(&ctl[PLAN + 3u], bits.x);
    atomicStore(&ctl[PLAN + 4u], bits.x + bits.y);
}

// pack_keys: ua[j] = the packed key of the relative cell (ub x, uc y, ud z) of each row counted for the packed sort.
@compute @workgroup_size(WG)
fn pack_keys(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let j = row(wid, nwg, lid);
    if (j >= live(PLAN + 1u)) {
        return;
    }
    // A shift of 32 happens only for fields that are 0 (the bits sum to ≤ 32); WGSL takes shifts modulo 32.
    let sy = atomicLoad(&ctl[PLAN + 3u]);
    let sz = atomicLoad(&ctl[PLAN + 4u]);
    ua[j] = ub[j] | select(uc[j] << sy, 0u, sy >= 32u) | select(ud[j] << sz, 0u, sz >= 32u);
}

// pick: ua[j] = the order of the sort that ran (ub the packed one's, uc the three-word one's).
@compute @workgroup_size(WG)
fn pick(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let j = row(wid, nwg, lid);
    if (j >= live(p.cnt)) {
        return;
    }
    ua[j] = select(uc[j], ub[j], atomicLoad(&ctl[PLAN]) != 0u);
}

// keys: the relative cell of each live row (ua x, ub y, uc z) and its index (ud), the sorts' input.
@compute @workgroup_size(WG)
fn cell_keys(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    if (i >= live(p.cnt)) {
        return;
    }
    let r = cell_of(pt(i)) - min_cell();
    ua[i] = r.x;
    ub[i] = r.y;
    uc[i] = r.z;
    ud[i] = i;
}

// gather: ua[j] = ub[uc[j]] for the live rows (the next word's keys in the order of the last sort).
@compute @workgroup_size(WG)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let j = row(wid, nwg, lid);
    if (j >= live(p.cnt)) {
        return;
    }
    ua[j] = ub[uc[j]];
}

// gather_points: dst row j = src row ua[j] (the points in cell order) and ub row j its relative cell (x, y, z).
@compute @workgroup_size(WG)
fn gather_points(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let j = row(wid, nwg, lid);
    if (j >= live(p.cnt)) {
        return;
    }
    let k = ua[j];
    let q = pt(k);
    let c = cell_of(q) - min_cell();
    for (var a = 0u; a < 3u; a++) {
        dst[3u * j + a] = q[a];
        ub[3u * j + a] = c[a];
    }
}

// mark_first: ua = the stable cell order of src's live rows; ub[ua[j]] = 1 for the first of each run of one
// cell, the lowest input index in that cell (ub zeroed before): voxel_downsample's "first point of each cell".
@compute @workgroup_size(WG)
fn mark_first(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let j = row(wid, nwg, lid);
    if (j >= live(p.cnt)) {
        return;
    }
    let k = ua[j];
    if (j == 0u || any(cell_of(pt(k)) != cell_of(pt(ua[j - 1u])))) {
        ub[k] = 1u;
    }
}

// ---------------------------------------------------------------- neighbourhoods
// src2 holds the same live rows as src in cell order and ub their relative cells (gather_points). In (z, y, x)
// order the cells x - 1, x, x + 1 of one (y, z) are one run of rows: 9 binary searches cover the 27 cells.

fn key_at(j: u32) -> vec3<u32> {
    return vec3<u32>(ub[3u * j], ub[3u * j + 1u], ub[3u * j + 2u]);
}

// The first sorted row whose relative cell is not less than `c`, among the first n.
fn lower_bound(c: vec3<u32>, n: u32) -> u32 {
    var lo = 0u;
    var hi = n;
    while (lo < hi) {
        let mid = lo + (hi - lo) / 2u;
        if (less(key_at(mid), c)) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return lo;
}

// Column k (0..9: y offset k % 3 - 1, z offset k / 3 - 1) of the cells around `own`: its first cell (x - 1, or x
// at 0) into `out`, or false past the u32 range of relative cells.
fn column(own: vec3<u32>, k: u32, out: ptr<function, vec3<u32>>) -> bool {
    let d = vec2<u32>(k % 3u, k / 3u);
    let yz = own.yz;
    for (var a = 0u; a < 2u; a++) {
        if ((yz[a] == 0u && d[a] == 0u) || (yz[a] == 0xffffffffu && d[a] == 2u)) {
            return false;
        }
    }
    *out = vec3<u32>(select(own.x - 1u, 0u, own.x == 0u), yz + d - vec2<u32>(1u));
    return true;
}

// Whether sorted row j (key kj) is still in the column that starts at c and ends at x = xhi.
fn in_column(kj: vec3<u32>, c: vec3<u32>, xhi: u32) -> bool {
    return kj.z == c.z && kj.y == c.y && kj.x <= xhi;
}

fn within(q: vec3<f32>, x: vec3<f32>) -> bool {
    let d = vec3<f32>(x.x - q.x, x.y - q.y, x.z - q.z);
    return d.x * d.x + d.y * d.y + d.z * d.z <= p.r2;
}

// count_nb: ua[i] = the live rows within the radius of row i, itself included (p.cell = the radius, src2 and ub
// as gather_points leaves them); with
// p.mode = 1 also their histogram in ctl[HIST ..].
@compute @workgroup_size(WG)
fn count_nb(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    let n = live(p.cnt);
    if (i >= n) {
        return;
    }
    let q = pt(i);
    let own = cell_of(q) - min_cell();
    let xhi = select(own.x + 1u, own.x, own.x == 0xffffffffu);
    var count = 0u;
    for (var k = 0u; k < 9u; k++) {
        var c: vec3<u32>;
        if (!column(own, k, &c)) {
            continue;
        }
        for (var j = lower_bound(c, n); j < n && in_column(key_at(j), c, xhi); j++) {
            if (within(q, pt2(j))) {
                count += 1u;
            }
        }
    }
    ua[i] = count;
    if (p.mode == 1u) {
        atomicAdd(&ctl[HIST + min(count, HIST_LEN - 1u)], 1u);
    }
}

// threshold (one thread): the least neighbour count a row needs, as f32 bits in ctl[THR]: drop_sparse's
// max(SURFACE_MIN_NEIGHBOURS, SURFACE_MIN_SHARE * median) from the histogram (the median is the count of rank
// n / 2, as the CPU's sorted[len / 2]), or p.thr.
@compute @workgroup_size(1)
fn threshold() {
    var t = p.thr;
    if (p.mode == 0u) {
        let n = live(p.cnt);
        var acc = 0u;
        var median = 0u;
        for (var v = 0u; v < HIST_LEN; v++) {
            acc += atomicLoad(&ctl[HIST + v]);
            if (acc > n / 2u) {
                median = v;
                break;
            }
        }
        if (n > 0u && median == HIST_LEN - 1u) {
            atomicOr(&ctl[STATUS], STATUS_HIST);
        }
        t = max(SURFACE_MIN_NEIGHBOURS, SURFACE_MIN_SHARE * f32(median));
    }
    atomicStore(&ctl[THR], bitcast<u32>(t));
}

// keep: ub[i] = 1 for the live rows with f32(count ua[i]) >= the threshold, 0 for every other row < p.cap.
@compute @workgroup_size(WG)
fn keep(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    if (i >= p.cap) {
        return;
    }
    let t = bitcast<f32>(atomicLoad(&ctl[THR]));
    ub[i] = select(0u, 1u, i < live(p.cnt) && f32(ua[i]) >= t);
}

// normals: dst row i = the unsigned unit normal of row i's neighbourhood (geometry::plane::pca_normal: the least
// eigenvector of the scatter matrix, 40 power iterations on trace·I − M from the least-variance axis), zero with
// fewer than MIN_PCA neighbours or a degenerate neighbourhood. f32, about the query point (the CPU: f64 about the
// centroid).
@compute @workgroup_size(WG)
fn normals(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = row(wid, nwg, lid);
    let n = live(p.cnt);
    if (i >= n) {
        return;
    }
    let q = pt(i);
    let own = cell_of(q) - min_cell();
    let xhi = select(own.x + 1u, own.x, own.x == 0xffffffffu);
    var count = 0u;
    var sum = vec3<f32>(0.0);
    for (var round = 0u; round < 2u; round++) {
        // round 0: count and sum of the offsets; round 1: the scatter about their mean.
        var mean = vec3<f32>(0.0);
        if (round == 1u) {
            if (count < MIN_PCA) {
                break;
            }
            mean = sum / f32(count);
        }
        var m0 = vec3<f32>(0.0);
        var m1 = vec3<f32>(0.0);
        var m2 = vec3<f32>(0.0);
        for (var k = 0u; k < 9u; k++) {
            var c: vec3<u32>;
            if (!column(own, k, &c)) {
                continue;
            }
            for (var j = lower_bound(c, n); j < n && in_column(key_at(j), c, xhi); j++) {
                let x = pt2(j);
                if (!within(q, x)) {
                    continue;
                }
                let d = x - q;
                if (round == 0u) {
                    count += 1u;
                    sum += d;
                } else {
                    let e = d - mean;
                    m0 += e * e.x;
                    m1 += e * e.y;
                    m2 += e * e.z;
                }
            }
        }
        if (round == 1u) {
            var v = vec3<f32>(0.0);
            let diag = vec3<f32>(m0.x, m1.y, m2.z);
            let tr = diag.x + diag.y + diag.z;
            if (tr > 0.0) {
                // Start from the axis with the least variance (the first of equals), as the CPU.
                var a = 0u;
                if (diag.y < diag[a]) {
                    a = 1u;
                }
                if (diag.z < diag[a]) {
                    a = 2u;
                }
                v[a] = 1.0;
                v[(a + 1u) % 3u] = 0.1;
                let s0 = vec3<f32>(tr, 0.0, 0.0) - m0;
                let s1 = vec3<f32>(0.0, tr, 0.0) - m1;
                let s2 = vec3<f32>(0.0, 0.0, tr) - m2;
                for (var it = 0u; it < 40u; it++) {
                    let w = s0 * v.x + s1 * v.y + s2 * v.z;
                    let l = sqrt(w.x * w.x + w.y * w.y + w.z * w.z);
                    if (!(l > 0.0)) {
                        v = vec3<f32>(0.0);
                        break;
                    }
                    v = w / l;
                }
            }
            dst[3u * i] = v.x;
            dst[3u * i + 1u] = v.y;
            dst[3u * i + 2u] = v.z;
            return;
        }
    }
    dst[3u * i] = 0.0;
    dst[3u * i + 1u] = 0.0;
    dst[3u * i + 2u] = 0.0;
}

// ---------------------------------------------------------------- centroid and header
var<workgroup> red: array<vec3<f32>, WG>;

// centroid (one workgroup): the mean of src's live rows as the CPU sums it (each row / n), into ctl[CENT ..].
@compute @workgroup_size(WG)
fn centroid(@builtin(local_invocation_index) lid: u32) {
    let n = live(p.cnt);
    var s = vec3<f32>(0.0);
    for (var i = lid; i < n; i += WG) {
        s += pt(i) / f32(n);
    }
    red[lid] = s;
    workgroupBarrier();
    for (var off = WG / 2u; off > 0u; off /= 2u) {
        if (lid < off) {
            red[lid] += red[lid + off];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        atomicStore(&ctl[CENT], bitcast<u32>(red[0].x));
        atomicStore(&ctl[CENT + 1u], bitcast<u32>(red[0].y));
        atomicStore(&ctl[CENT + 2u], bitcast<u32>(red[0].z));
    }
}

// header (one thread): ua = n_target (ctl[p.cnt]), n_obst (ctl[p.cnt2]), the status, 0, the centroid's bits, 0.
@compute @workgroup_size(1)
fn header() {
    ua[0] = atomicLoad(&ctl[p.cnt]);
    ua[1] = atomicLoad(&ctl[p.cnt2]);
    ua[2] = atomicLoad(&ctl[STATUS]);
    ua[3] = 0u;
    for (var k = 0u; k < 3u; k++) {
        ua[4u + k] = atomicLoad(&ctl[CENT + k]);
    }
    ua[7] = 0u;
}
