// Farthest point sampling, one workgroup looping over the m picks (torch_cluster semantics, fixed start index).
// dist_j = min over picks of ((dx*dx + dy*dy) + dz*dz) in f32; the next pick is argmax dist, ties -> lowest index.
// Each thread scans a strided slice of the points (ascending, strict > keeps its lowest index), then a tree
// reduction picks (max value, then min index). The picks are split over several dispatches of CHUNK picks
// (dist persists in its buffer): lavapipe silently stops a single dispatch that loops over all 2048 picks of a
// 20000-point cloud. Host constants: WG (threads; a power of two).

struct Params {
    n: u32,      // points
    m: u32,      // picks
    start: u32,  // first pick
    k0: u32,     // this dispatch makes picks k0 .. k1 (the host splits the m picks over several dispatches)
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

var<workgroup> sv: array<f32, WG>;
var<workgroup> si: array<u32, WG>;

fn point(j: u32) -> vec3<f32> {
    return vec3<f32>(pts[3u * j], pts[3u * j + 1u], pts[3u * j + 2u]);
}

fn d2(a: vec3<f32>, b: vec3<f32>) -> f32 {
    let dx = a.x - b.x;
    let dy = a.y - b.y;
    let dz = a.z - b.z;
    return dx * dx + dy * dy + dz * dz;
}

@compute @workgroup_size(WG)
fn fps(@builtin(local_invocation_id) lid: vec3<u32>) {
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
    for (var k = max(p.k0, 1u); k < p.k1; k = k + 1u) {
        var bv = -1.0;
        var bi = 0xffffffffu;
        for (var j = t; j < p.n; j = j + WG) {
            let dd = d2(point(j), c);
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
        c = point(best);
        if (t == 0u) {
            out_idx[k] = best;
            out_pos[3u * k] = c.x;
            out_pos[3u * k + 1u] = c.y;
            out_pos[3u * k + 2u] = c.z;
        }
        workgroupBarrier();
    }
}
