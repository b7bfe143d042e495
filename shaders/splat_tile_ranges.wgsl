// Gaussian splatting, stage 3: per-tile [start, end) ranges in the tile-sorted intersection list. Consts: WG.
// `clear_ranges` zeroes the ranges (empty tiles stay [0, 0)); `tile_ranges` marks the boundaries where the tile id
// changes, over the first min(r_count[0], p.n) keys: the count is the frame's intersection total, written on the
// device (ops::indirect_args), p.n the capacity of the list, and `tile_ranges` is dispatched indirectly over it.
// Sentinel ids (>= num_tiles) are ignored.

struct Params {
    n: u32,
    num_tiles: u32,
    _p: vec2<u32>,
}

@group(0) @binding(0) var<uniform> p: Params;

// One binding set for both entry points (the registry builds one layout per file).
@group(0) @binding(1) var<storage, read> r_keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> r_ranges: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> r_count: array<u32>;

@compute @workgroup_size(WG)
fn clear_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = gid.x + gid.y * nwg.x * WG;
    if (t < p.num_tiles) {
        r_ranges[t] = vec2<u32>(0u);
    }
}

@compute @workgroup_size(WG)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let n = min(r_count[0], p.n);
    if (i >= n) {
        return;
    }
    let t = r_keys[i];
    if (t >= p.num_tiles) {
        return;
    }
    if (i == 0u || r_keys[i - 1u] != t) {
        r_ranges[t].x = i;
    }
    if (i + 1u == n || r_keys[i + 1u] != t) {
        r_ranges[t].y = i + 1u;
    }
}
