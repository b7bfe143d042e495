// Farthest point sampling, one workgroup looping over the m picks (torch_cluster semantics, fixed start index).
// dist_j = min over picks of ((dx*dx + dy*dy) + dz*dz) in f32; the next pick is argmax dist, ties -> lowest index.
//
// Invocation t owns points t, t + WG, t + 2·WG, ... (ascending, so a strict > keeps its lowest index). The first
// R of them live in named registers for the whole dispatch (`#unroll`: point and running distance), so a pick
// scans registers instead of gathering from the buffers, which on lavapipe was 5x faster; points past R·WG are
// streamed from `pts` and `dist`. Per pick the workgroup argmax is
// - SUBGROUPS = 1: subgroupMax / subgroupMin inside each subgroup, then one workgroup atomic per subgroup on the
//   distance's bits (non-negative f32 order like u32) and on the index: two barriers per pick. The atomic pairs
//   alternate by pick parity so a slot is reset while nobody can be using it.
// - SUBGROUPS = 0: a tree reduction through workgroup memory (log2 WG barriers).
// One dispatch makes picks k0 .. k1 (the running distances persist in `dist` between dispatches). The host records
// all m picks as one dispatch, except on a software adapter whose invocation would run more loop iterations than
// llvmpipe allows one invocation (it stops the invocation silently): see `fps::picks_per_dispatch`.
// Host constants: WG (threads; a power of two), R (points cached per thread), SUBGROUPS (0 or 1).

struct Params {
    n: u32,      // points
    m: u32,      // picks
    start: u32,  // first pick
    k0: u32,     // this dispatch makes picks k0 .. k1 (all m unless the host splits them, see above)
    k1: u32,
    _a: u32,
    _b: u32,
    _c: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> pts: array<f32>;          // n x 3
@group(0) @binding(2) var<storage, read_write> dist: array<f32>;   // n (scratch)
@group(0) @binding(3) var<storage, read_write> out_idx: array<u32>; // m
@group(0) @binding(4) var<storage, read_write> out_pos: array<f32>; // m x 3 (the picked points)

#if SUBGROUPS
var<workgroup> amax: array<atomic<u32>, 2>;
var<workgroup> amin: array<atomic<u32>, 2>;
#else
var<workgroup> sv: array<f32, WG>;
var<workgroup> si: array<u32, WG>;
#end

fn point(j: u32) -> vec3<f32> {
    return vec3<f32>(pts[3u * j], pts[3u * j + 1u], pts[3u * j + 2u]);
}

fn sqdist(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let dx = a.x - b.x;
    let dy = a.y - b.y;
    let dz = a.z - b.z;
    return dx * dx + dy * dy + dz * dz;
}

@compute @workgroup_size(WG)
fn fps(@builtin(local_invocation_id) lid: vec3<u32>
#if SUBGROUPS
       , @builtin(subgroup_invocation_id) sid: u32
#end
       ) {
    let t = lid.x;
    var c = point(p.start);
    if (p.k0 == 0u) {
        if (t == 0u) {
            out_idx[0] = p.start;
            out_pos[0] = c.x;
            out_pos[1] = c.y;
            out_pos[2] = c.z;
        }
    } else {
        c = point(out_idx[p.k0 - 1u]);
    }
#if SUBGROUPS
    if (t == 0u) {
        for (var s = 0u; s < 2u; s++) {
            atomicStore(&amax[s], 0u);
            atomicStore(&amin[s], 0xffffffffu);
        }
    }
    workgroupBarrier();
#end
    // Cached points; d < 0 marks a slot past the end. Before the first pick every distance is +inf.
#unroll r R
    let j{r} = t + {r}u * WG;
    let q{r} = point(min(j{r}, p.n - 1u));
    var d{r} = -1.0;
    if (j{r} < p.n) { d{r} = select(3.4028235e38, dist[j{r}], p.k0 > 1u); }
#end
    for (var k = max(p.k0, 1u); k < p.k1; k = k + 1u) {
        var bv = -1.0;
        var bi = 0xffffffffu;
#unroll r R
        if (d{r} >= 0.0) {
            d{r} = min(d{r}, sqdist(q{r}, c));
            if (d{r} > bv) {
                bv = d{r};
                bi = j{r};
            }
        }
#end
        for (var j = t + R * WG; j < p.n; j = j + WG) {
            let dd = sqdist(point(j), c);
            var dj = dd;
            if (k > 1u) {
                dj = min(dist[j], dd);
            }
            dist[j] = dj;
            if (dj > bv) {
                bv = dj;
                bi = j;
            }
        }
#if SUBGROUPS
        let slot = k & 1u;
        let sgmax = max(subgroupMax(bv), 0.0);
        let sgbest = subgroupMin(select(0xffffffffu, bi, max(bv, 0.0) == sgmax));
        if (sid == 0u) { atomicMax(&amax[slot], bitcast<u32>(sgmax)); }
        workgroupBarrier();
        if (sid == 0u && bitcast<u32>(sgmax) == atomicLoad(&amax[slot])) { atomicMin(&amin[slot], sgbest); }
        // The other slot was last read before the barrier above, and is next written after the one below.
        if (t == 0u) {
            atomicStore(&amax[1u - slot], 0u);
            atomicStore(&amin[1u - slot], 0xffffffffu);
        }
        workgroupBarrier();
        let best = atomicLoad(&amin[slot]);
#else
        sv[t] = bv;
        si[t] = bi;
        workgroupBarrier();
        for (var s = WG / 2u; s > 0u; s = s >> 1u) {
            if (t < s) {
                let ov = sv[t + s];
                let oi = si[t + s];
                if (ov > sv[t] || (ov == sv[t] && oi < si[t])) {
                    sv[t] = ov;
                    si[t] = oi;
                }
            }
            workgroupBarrier();
        }
        let best = si[0];
        workgroupBarrier();
#end
        c = point(best);
        if (t == 0u) {
            out_idx[k] = best;
            out_pos[3u * k] = c.x;
            out_pos[3u * k + 1u] = c.y;
            out_pos[3u * k + 2u] = c.z;
        }
    }
#unroll r R
    if (j{r} < p.n) { dist[j{r}] = d{r}; }
#end
}
