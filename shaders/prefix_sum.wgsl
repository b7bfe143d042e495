// u32 exclusive prefix sum (saturating at 0xFFFFFFFF), block-wise with a recursion on block sums driven by the host (src/ops/prefix_sum.rs).
// Consts: WG, EPT (a block is WG*EPT elements). Workgroups are linearised as wid.x + wid.y * nwg.x.
// scan_blocks: each block of c_in is scanned exclusively into c_out and its sum goes to c_sums[block].
// add_offsets: c_out[i] += c_sums[block of i] (here c_sums holds the scanned block sums; c_in is not read).
// The host recurses on the block sums until one block remains; that block's sum is the total.

struct Params {
    n: u32,
    shift: u32,
    nblocks: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> c_in: array<u32>;
@group(0) @binding(2) var<storage, read_write> c_out: array<u32>;
@group(0) @binding(3) var<storage, read_write> c_sums: array<u32>;


var<workgroup> wsum: array<u32, WG>;

// Saturating add: a sum that does not fit in u32 sticks at 0xFFFFFFFF (so the host can detect it) instead of
// wrapping to a small, plausible-looking number. Saturation is associative, so unsaturated prefixes stay exact.
fn sat_add(a: u32, b: u32) -> u32 {
    let s = a + b;
    return select(s, 0xFFFFFFFFu, s < a);
}

@compute @workgroup_size(WG)
fn scan_blocks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let b = wid.x + wid.y * nwg.x;
    if (b >= p.nblocks) {
        return;
    }
    let base = b * WG * EPT + lid * EPT;
    var vals: array<u32, EPT>;
    var s = 0u;
    for (var e = 0u; e < EPT; e++) {
        var v = 0u;
        if (base + e < p.n) {
            v = c_in[base + e];
        }
        vals[e] = v;
        s = sat_add(s, v);
    }
    wsum[lid] = s;
    workgroupBarrier();
    for (var off = 1u; off < WG; off = off * 2u) {
        var add = 0u;
        if (lid >= off) {
            add = wsum[lid - off];
        }
        workgroupBarrier();
        wsum[lid] = sat_add(wsum[lid], add);
        workgroupBarrier();
    }
    // Exclusive prefix = the previous thread's inclusive value (not inclusive − own, which saturation would break).
    var run = 0u;
    if (lid > 0u) {
        run = wsum[lid - 1u];
    }
    for (var e = 0u; e < EPT; e++) {
        if (base + e < p.n) {
            c_out[base + e] = run;
        }
        run = sat_add(run, vals[e]);
    }
    if (lid == WG - 1u) {
        c_sums[b] = wsum[lid];
    }
}


@compute @workgroup_size(WG)
fn add_offsets(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let b = wid.x + wid.y * nwg.x;
    if (b >= p.nblocks) {
        return;
    }
    let add = c_sums[b];
    let base = b * WG * EPT + lid * EPT;
    for (var e = 0u; e < EPT; e++) {
        if (base + e < p.n) {
            c_out[base + e] = sat_add(c_out[base + e], add);
        }
    }
}
