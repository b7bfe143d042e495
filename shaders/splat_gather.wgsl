// Gaussian splatting: tile counts in depth order (their exclusive scan gives each Gaussian its first intersection
// slot). Consts: WG.

struct Params {
    n: u32,
    capacity: u32,
    num_tiles: u32,
    grid_x: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> g_vals: array<u32>;
@group(0) @binding(2) var<storage, read> g_counts: array<u32>;
@group(0) @binding(3) var<storage, read_write> g_sorted_counts: array<u32>;

@compute @workgroup_size(WG)
fn gather_counts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * WG;
    if (j >= p.n) {
        return;
    }
    g_sorted_counts[j] = g_counts[g_vals[j]];
}
