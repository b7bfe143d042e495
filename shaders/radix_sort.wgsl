// Stable LSD radix sort of (u32 key, u32 value) pairs, 4 bits per pass (the prefix sum it needs is prefix_sum.wgsl).
// Host side: src/ops/radix_sort.rs. Consts prepended by the registry: WG (threads per workgroup), EPT (elements per
// thread; a block is WG*EPT elements), RADIX (digits per pass, 16: the packing below assumes 4-bit digits),
// COUNTED (1: the element count is min(s_count[0], p.n), written on the device, and the dispatch is indirect over
// that count's blocks; p.n and p.nblocks are then the capacity and its blocks, and hist keeps the capacity's
// digit-major layout, its entries for blocks past the count left zero by the host).
// Workgroups are linearised as wid.x + wid.y * nwg.x so that dispatches over
// 65535 workgroups can be split into 2-D.
//
// A pass: `histogram` counts digits per block into hist[digit * nblocks + block]; the exclusive scan of hist (digit
// major) gives each (digit, block) its first output slot; `scatter` ranks each element among equal digits of its block
// (stable: by element index) and writes it there.

struct Params {
    n: u32,
    shift: u32,
    nblocks: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;

// ---------------------------------------------------------------- histogram
// One binding set for both entry points (the registry builds one layout per file): histogram uses keys and hist.
@group(0) @binding(1) var<storage, read> s_keys: array<u32>;
@group(0) @binding(2) var<storage, read> s_vals: array<u32>;
@group(0) @binding(3) var<storage, read_write> s_hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> s_keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> s_vals_out: array<u32>;

#if COUNTED
@group(0) @binding(6) var<storage, read> s_count: array<u32>;

fn live_n() -> u32 {
    return min(s_count[0], p.n);
}

// The live count's blocks, through workgroup memory: a storage read is not provably uniform to WGSL, and the
// early return it decides comes before barriers.
var<workgroup> wg_blocks: u32;

fn live_blocks(lid: u32) -> u32 {
    if (lid == 0u) {
        let n = live_n();
        wg_blocks = n / (WG * EPT) + select(0u, 1u, n % (WG * EPT) != 0u);
    }
    return workgroupUniformLoad(&wg_blocks);
}
#else
fn live_n() -> u32 {
    return p.n;
}

fn live_blocks(lid: u32) -> u32 {
    return p.nblocks;
}
#end

var<workgroup> local_hist: array<atomic<u32>, RADIX>;

@compute @workgroup_size(WG)
fn histogram(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let b = wid.x + wid.y * nwg.x;
    let n = live_n();
    if (b >= live_blocks(lid)) {
        return;
    }
    // Strided so that workgroups narrower than the radix also cover every digit.
    for (var d = lid; d < RADIX; d += WG) {
        atomicStore(&local_hist[d], 0u);
    }
    workgroupBarrier();
    let base = b * WG * EPT;
    for (var e = 0u; e < EPT; e++) {
        let i = base + lid * EPT + e;
        if (i < n) {
            atomicAdd(&local_hist[(s_keys[i] >> p.shift) & 15u], 1u);
        }
    }
    workgroupBarrier();
    for (var d = lid; d < RADIX; d += WG) {
        s_hist[d * p.nblocks + b] = atomicLoad(&local_hist[d]);
    }
}

// ---------------------------------------------------------------- scatter
// scatter: s_hist holds the scanned histogram (each (digit, block)'s first output slot).

// Per-thread digit counts packed as 16-bit fields: digit d lives in word d/2 (vec4 d/8, lane (d/2)%4), bits 16*(d%2).
// Counts stay ≤ WG*EPT ≤ 65535.
var<workgroup> scan_lo: array<vec4<u32>, WG>;
var<workgroup> scan_hi: array<vec4<u32>, WG>;

fn packed_one(d: u32) -> array<vec4<u32>, 2> {
    var r: array<vec4<u32>, 2>;
    r[0] = vec4<u32>(0u);
    r[1] = vec4<u32>(0u);
    if (d < RADIX) {
        r[d / 8u][(d / 2u) % 4u] = 1u << (16u * (d % 2u));
    }
    return r;
}

fn packed_get(lo: vec4<u32>, hi: vec4<u32>, d: u32) -> u32 {
    var w: u32;
    if (d < 8u) {
        w = lo[(d / 2u) % 4u];
    } else {
        w = hi[(d / 2u) % 4u];
    }
    return (w >> (16u * (d % 2u))) & 0xFFFFu;
}

@compute @workgroup_size(WG)
fn scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let b = wid.x + wid.y * nwg.x;
    let n = live_n();
    if (b >= live_blocks(lid)) {
        return;
    }
    let base = b * WG * EPT + lid * EPT;
    var digits: array<u32, EPT>;
    var lo = vec4<u32>(0u);
    var hi = vec4<u32>(0u);
    for (var e = 0u; e < EPT; e++) {
        let i = base + e;
        var d = RADIX; // no digit: past the end
        if (i < n) {
            d = (s_keys[i] >> p.shift) & 15u;
        }
        digits[e] = d;
        let one = packed_one(d);
        lo += one[0];
        hi += one[1];
    }
    // Inclusive Hillis–Steele scan of the packed counts over the workgroup.
    scan_lo[lid] = lo;
    scan_hi[lid] = hi;
    workgroupBarrier();
    for (var off = 1u; off < WG; off = off * 2u) {
        var add_lo = vec4<u32>(0u);
        var add_hi = vec4<u32>(0u);
        if (lid >= off) {
            add_lo = scan_lo[lid - off];
            add_hi = scan_hi[lid - off];
        }
        workgroupBarrier();
        scan_lo[lid] += add_lo;
        scan_hi[lid] += add_hi;
        workgroupBarrier();
    }
    // Exclusive prefix for this thread = inclusive − own counts.
    let ex_lo = scan_lo[lid] - lo;
    let ex_hi = scan_hi[lid] - hi;
    var seen_lo = vec4<u32>(0u);
    var seen_hi = vec4<u32>(0u);
    for (var e = 0u; e < EPT; e++) {
        let d = digits[e];
        if (d < RADIX) {
            let rank = packed_get(ex_lo, ex_hi, d) + packed_get(seen_lo, seen_hi, d);
            let dst = s_hist[d * p.nblocks + b] + rank;
            let i = base + e;
            s_keys_out[dst] = s_keys[i];
            s_vals_out[dst] = s_vals[i];
            let one = packed_one(d);
            seen_lo += one[0];
            seen_hi += one[1];
        }
    }
}
