// Indirect dispatch arguments from a count that lives on the device (host side: src/ops/indirect_args.rs).
// One thread: live = min(total[0], p.capacity) goes to count[0] (0 instead when p.empty_on_overflow is set and the
// total is over the capacity: a frame that will be recorded again skips its work), and for each of the first p.n_args group sizes
// per_group[k] the workgroup counts of ceil(live / per_group[k]) groups, split into 2-D past MAX_GROUPS per
// dimension exactly as the host's `split_groups` does (kernels linearise wid.x + wid.y * nwg.x), go to
// args[3k .. 3k + 3]. No groups at all is (0, 1, 1): a dispatch that does nothing.
// Consts: MAX_GROUPS (from Rust: gpu::MAX_GROUPS_PER_DIM).

struct Params {
    capacity: u32,
    n_args: u32,
    empty_on_overflow: u32,
    _p: u32,
    per_group: vec4<u32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a_total: array<u32>;
@group(0) @binding(2) var<storage, read_write> a_count: array<u32>;
@group(0) @binding(3) var<storage, read_write> a_args: array<u32>;

@compute @workgroup_size(1)
fn indirect_args() {
    let total = a_total[0];
    let live = select(min(total, p.capacity), 0u, p.empty_on_overflow != 0u && total > p.capacity);
    a_count[0] = live;
    for (var k = 0u; k < p.n_args; k++) {
        let per = p.per_group[k];
        // ceil without the overflow of live + per - 1.
        let groups = live / per + select(0u, 1u, live % per != 0u);
        var g = vec3<u32>(groups, 1u, 1u);
        if (groups > MAX_GROUPS) {
            let y = groups / MAX_GROUPS + select(0u, 1u, groups % MAX_GROUPS != 0u);
            g = vec3<u32>(groups / y + select(0u, 1u, groups % y != 0u), y, 1u);
        }
        a_args[3u * k] = g.x;
        a_args[3u * k + 1u] = g.y;
        a_args[3u * k + 2u] = g.z;
    }
}
