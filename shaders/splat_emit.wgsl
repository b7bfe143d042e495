// Gaussian splatting, stage 2: tile–Gaussian intersections. Consts: WG.
// `emit`: each visible Gaussian, in depth order, writes (tile id, Gaussian index) for every tile of its rectangle.
// The number written is the count from `project`, and the tile of the k-th slot comes from the same rectangle, so
// count and emit cannot disagree; should the rectangle ever hold fewer tiles than counted, the remaining slots get the
// sentinel tile id `num_tiles` (sorted last, ignored by the tile ranges). Writes past `capacity` are dropped.

struct Params {
    n: u32,
    capacity: u32,
    num_tiles: u32,
    grid_x: u32,
}

@group(0) @binding(0) var<uniform> p: Params;

@group(0) @binding(1) var<storage, read> e_vals: array<u32>;
@group(0) @binding(2) var<storage, read> e_rects: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read> e_counts: array<u32>;
@group(0) @binding(4) var<storage, read> e_offsets: array<u32>;
@group(0) @binding(5) var<storage, read_write> e_keys_out: array<u32>;
@group(0) @binding(6) var<storage, read_write> e_vals_out: array<u32>;

// Tile id of the k-th tile of `rect` (row-major inside the rectangle), or the sentinel when k is past its end.
fn rect_tile(rect: vec4<u32>, k: u32) -> u32 {
    let w = rect.z - rect.x;
    let area = w * (rect.w - rect.y);
    if (k >= area) {
        return p.num_tiles;
    }
    return (rect.y + k / w) * p.grid_x + rect.x + k % w;
}

@compute @workgroup_size(WG)
fn emit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * WG;
    if (j >= p.n) {
        return;
    }
    let g = e_vals[j];
    let cnt = e_counts[g];
    if (cnt == 0u) {
        return;
    }
    let rect = e_rects[g];
    let off = e_offsets[j];
    for (var k = 0u; k < cnt; k++) {
        let slot = off + k;
        if (slot >= p.capacity) {
            break;
        }
        e_keys_out[slot] = rect_tile(rect, k);
        e_vals_out[slot] = g;
    }
}
