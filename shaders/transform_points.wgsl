// Map a point cloud into the grasp network's frame in one workgroup: p' = s·(A·p + t0), then centre on the mean.
// s is the given scale, or (fit_extent = 1) target / (largest axis-aligned extent of the input), so an object of
// known size needs no readback. Reductions are fixed-order trees over WG threads (deterministic).
// With SCALE_BUFFER = 1, s is read from the device (scale_src[0], e.g. a depth fit recorded before it in the same
// submission) and fit_extent / scale are ignored.
// Outputs: out = p' − mean (n × 3), stats = (mean.x, mean.y, mean.z, s).
// Host constants: WG (a power of two), SCALE_BUFFER (0 or 1).

struct Params {
    a0: vec4<f32>,   // row 0 of A, t0.x in w
    a1: vec4<f32>,
    a2: vec4<f32>,
    n: u32,
    fit_extent: u32,
    scale: f32,      // used when fit_extent = 0
    fit_to: f32,     // largest extent to fit when fit_extent = 1
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;         // n x 3
@group(0) @binding(2) var<storage, read_write> out: array<f32>;   // n x 3
@group(0) @binding(3) var<storage, read_write> stats: array<f32>;  // 4
#if SCALE_BUFFER
@group(0) @binding(4) var<storage, read> scale_src: array<f32>;    // s at element 0
#end

var<workgroup> red_a: array<vec3<f32>, WG>;
var<workgroup> red_b: array<vec3<f32>, WG>;

fn load(i: u32) -> vec3<f32> {
    return vec3<f32>(src[3u * i], src[3u * i + 1u], src[3u * i + 2u]);
}

fn mapped(q: vec3<f32>, s: f32) -> vec3<f32> {
    let v = vec3<f32>(dot(p.a0.xyz, q) + p.a0.w, dot(p.a1.xyz, q) + p.a1.w, dot(p.a2.xyz, q) + p.a2.w);
    return s * v;
}

@compute @workgroup_size(WG)
fn transform_points(@builtin(local_invocation_id) lid: vec3<u32>) {
    let t = lid.x;
    var s = p.scale;
#if SCALE_BUFFER
    s = scale_src[0];
#else
    if (p.fit_extent == 1u) {
        var lo = vec3<f32>(3.4e38);
        var hi = vec3<f32>(-3.4e38);
        for (var i = t; i < p.n; i = i + WG) {
            let q = load(i);
            lo = min(lo, q);
            hi = max(hi, q);
        }
        red_a[t] = lo;
        red_b[t] = hi;
        workgroupBarrier();
        for (var w = WG / 2u; w > 0u; w = w / 2u) {
            if (t < w) {
                red_a[t] = min(red_a[t], red_a[t + w]);
                red_b[t] = max(red_b[t], red_b[t + w]);
            }
            workgroupBarrier();
        }
        let e = red_b[0] - red_a[0];
        s = p.fit_to / max(max(e.x, e.y), max(e.z, 1e-30));
        workgroupBarrier();
    }
#end
    var acc = vec3<f32>(0.0);
    for (var i = t; i < p.n; i = i + WG) {
        acc = acc + mapped(load(i), s);
    }
    red_a[t] = acc;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (t < w) {
            red_a[t] = red_a[t] + red_a[t + w];
        }
        workgroupBarrier();
    }
    let mean = red_a[0] / f32(max(p.n, 1u));
    for (var i = t; i < p.n; i = i + WG) {
        let v = mapped(load(i), s) - mean;
        out[3u * i] = v.x;
        out[3u * i + 1u] = v.y;
        out[3u * i + 2u] = v.z;
    }
    if (t == 0u) {
        stats[0] = mean.x;
        stats[1] = mean.y;
        stats[2] = mean.z;
        stats[3] = s;
    }
}
