// PyTorch3D naive point rasterizer (points_per_pixel = 1) into a size×size z-buffer, as TGS's points_projection
// uses it (spec §6.2). Per point: view = [p, 1]·M (row-vector product, w = 1), NDC = ((vx·fx + vz·px)/vz,
// (vy·fy + vz·py)/vz), depth = view z. Pixel (r, c) has NDC centre (1 − (2c+1)/S, 1 − (2r+1)/S); a point is a
// candidate if z ≥ 0 and dx² + dy² < r² (f32). Winner: smallest z, ties → lowest point index.
// The winner key (z, index) needs 64 bits, so it takes two passes of u32 atomics: `min_depth` does atomicMin of the
// z bits (a non-negative f32's bits order like the value; −0 is mapped to +0), `min_index` does atomicMin of the point
// index among candidates whose z bits equal the minimum. `assign` then gives each point the largest pixel index it
// won (TGS's CPU feature assignment: the last write in row-major order), −1 if none, without atomics.
// Every pass is one invocation per point over the small pixel window its disc can touch (`window`), so it needs
// no per-pixel point loop. Empty pixels keep 0xFFFFFFFF, which read as i32 is −1.
// Bit-exactness on any adapter: the winner maps must equal PyTorch3D's f32 results, and a 1-ulp change of an NDC
// coordinate moves dx² + dy² by ~130 ulp of r², so every product goes through `keep` (× a uniform 1.0: a compiler
// that contracts a·b + c into an fma can then only form fma(a·b, 1, c), which rounds like the unfused sum) and
// every division through `div_rn` (WGSL allows 2.5 ulp; this corrects it to the IEEE quotient).
// Host constant: WG.

struct Params {
    n: u32,      // points
    size: u32,   // S
    _p: vec2<u32>,
    view: array<vec4<f32>, 3>,  // view_j = ((p0·m.x + p1·m.y) + p2·m.z) + m.w, m = view[j]
    proj: vec4<f32>,    // fx, fy, px, py in NDC
    radius: vec4<f32>,  // r, r², 1.0 (`keep`), -
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> points: array<f32>;            // n × 3
@group(0) @binding(2) var<storage, read_write> zbuf: array<atomic<u32>>;  // S² z bits
@group(0) @binding(3) var<storage, read_write> pix: array<atomic<u32>>;   // S² winner (as i32: −1 empty)
@group(0) @binding(4) var<storage, read_write> src_pixel: array<i32>;     // n

struct Proj {
    ok: bool,  // z ≥ 0 and finite NDC (a NaN/inf NDC is never within the radius)
    x: f32,
    y: f32,
    zbits: u32,
    lo: vec2<i32>,  // (col, row) window, inclusive, clamped to the image
    hi: vec2<i32>,
}

fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

// A product rounded on its own (see the header).
fn keep(x: f32) -> f32 {
    return x * p.radius.z;
}

// Veltkamp split of a into 12 + 12 significant bits (exact for |a| < 2^100).
fn split(a: f32) -> vec2<f32> {
    let c = keep(4097.0 * a);
    let hi = c - (c - a);
    return vec2<f32>(hi, a - hi);
}

// a − q·b, with q·b as an exact Dekker product x + e: a − x is exact (Sterbenz; q ≈ a/b), one rounding after.
fn residual(a: f32, b: f32, q: f32) -> f32 {
    let x = keep(q * b);
    let sq = split(q);
    let sb = split(b);
    let e = ((keep(sq.x * sb.x) - x) + keep(sq.x * sb.y) + keep(sq.y * sb.x)) + keep(sq.y * sb.y);
    return (a - x) - e;
}

fn next_up(q: f32) -> f32 {
    let b = bitcast<u32>(q);
    return select(bitcast<f32>(b - 1u), bitcast<f32>(b + 1u), q > 0.0);
}

fn next_down(q: f32) -> f32 {
    let b = bitcast<u32>(q);
    return select(bitcast<f32>(b + 1u), bitcast<f32>(b - 1u), q > 0.0);
}

// The correctly rounded a / b: start from the device quotient (within 2.5 ulp) and step one ulp at a time while a
// neighbour leaves a smaller residual (a division is never exactly half-way, so the nearest is unique). Outside
// the magnitudes where the exact residual works the device quotient is kept (such points are far off-image).
fn div_from(a: f32, b: f32, q0: f32) -> f32 {
    var q = q0;
    let aq = abs(q);
    if (!finite(q) || aq < 1e-20 || aq > 1e20 || abs(a) > 1e20 || abs(b) > 1e20 || abs(a) < 1e-20 || abs(b) < 1e-20) {
        return q;
    }
    for (var k = 0; k < 4; k = k + 1) {
        let r = abs(residual(a, b, q));
        let up = next_up(q);
        let dn = next_down(q);
        let ru = abs(residual(a, b, up));
        let rd = abs(residual(a, b, dn));
        if (ru < r && ru <= rd) {
            q = up;
        } else if (rd < r) {
            q = dn;
        } else {
            break;
        }
    }
    return q;
}

fn div_rn(a: f32, b: f32) -> f32 {
    return div_from(a, b, a / b);
}

fn dot_row(m: vec4<f32>, q: vec3<f32>) -> f32 {
    return ((keep(q.x * m.x) + keep(q.y * m.y)) + keep(q.z * m.z)) + m.w;
}

// Columns c with |xf(c) − x| < r satisfy (S(1 − x − r) − 1)/2 < c < (S(1 − x + r) − 1)/2; floor/ceil of those
// bounds adds at least a fraction of a column each side, which absorbs the rounding of this estimate (the exact
// f32 test runs on every pixel of the window).
fn window(x: f32) -> vec2<i32> {
    let s = f32(p.size);
    let r = p.radius.x;
    let lo = clamp(floor((s * (1.0 - x - r) - 1.0) * 0.5), -1.0, s);
    let hi = clamp(ceil((s * (1.0 - x + r) - 1.0) * 0.5), -1.0, s);
    return vec2<i32>(max(i32(lo), 0), min(i32(hi), i32(p.size) - 1));
}

fn project(i: u32) -> Proj {
    let q = vec3<f32>(points[3u * i], points[3u * i + 1u], points[3u * i + 2u]);
    let vx = dot_row(p.view[0], q);
    let vy = dot_row(p.view[1], q);
    let vz = dot_row(p.view[2], q);
    let x = div_rn(keep(vx * p.proj.x) + keep(vz * p.proj.z), vz);
    let y = div_rn(keep(vy * p.proj.y) + keep(vz * p.proj.w), vz);
    var o: Proj;
    o.ok = !(vz < 0.0) && finite(x) && finite(y);
    o.x = x;
    o.y = y;
    o.zbits = select(bitcast<u32>(vz), 0u, vz == 0.0);
    let wc = window(x);
    let wr = window(y);
    o.lo = vec2<i32>(wc.x, wr.x);
    o.hi = vec2<i32>(wc.y, wr.y);
    return o;
}

fn covers(o: Proj, r: i32, c: i32) -> bool {
    let s = f32(p.size);
    let xf = 1.0 - div_rn(f32(2 * c + 1), s);
    let yf = 1.0 - div_rn(f32(2 * r + 1), s);
    let dx = xf - o.x;
    let dy = yf - o.y;
    return keep(dx * dx) + keep(dy * dy) < p.radius.y;
}

@compute @workgroup_size(WG)
fn init(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_id) lid: vec3<u32>) {
    let g = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (g >= p.size * p.size) { return; }
    atomicStore(&zbuf[g], 0xffffffffu);
    atomicStore(&pix[g], 0xffffffffu);
}

@compute @workgroup_size(WG)
fn min_depth(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.n) { return; }
    let o = project(i);
    if (!o.ok) { return; }
    for (var r = o.lo.y; r <= o.hi.y; r = r + 1) {
        for (var c = o.lo.x; c <= o.hi.x; c = c + 1) {
            if (covers(o, r, c)) {
                atomicMin(&zbuf[u32(r) * p.size + u32(c)], o.zbits);
            }
        }
    }
}

@compute @workgroup_size(WG)
fn min_index(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.n) { return; }
    let o = project(i);
    if (!o.ok) { return; }
    for (var r = o.lo.y; r <= o.hi.y; r = r + 1) {
        for (var c = o.lo.x; c <= o.hi.x; c = c + 1) {
            let k = u32(r) * p.size + u32(c);
            if (covers(o, r, c) && atomicLoad(&zbuf[k]) == o.zbits) {
                atomicMin(&pix[k], i);
            }
        }
    }
}

@compute @workgroup_size(WG)
fn assign(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.n) { return; }
    let o = project(i);
    var best = -1;
    if (o.ok) {
        for (var r = o.lo.y; r <= o.hi.y; r = r + 1) {
            for (var c = o.lo.x; c <= o.hi.x; c = c + 1) {
                let k = u32(r) * p.size + u32(c);
                // A pixel this point does not cover cannot hold its index, so no coverage test is needed.
                if (atomicLoad(&pix[k]) == i) {
                    best = max(best, i32(k));
                }
            }
        }
    }
    src_pixel[i] = best;
}

// Test entry for `div_rn`'s correction: rows (a, b, k) of `points`, start k ulps off the device quotient (a/b > 0),
// the corrected quotient's bits to `src_pixel`.
@compute @workgroup_size(WG)
fn div_test(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.n) { return; }
    let a = points[3u * i];
    let b = points[3u * i + 1u];
    let q0 = bitcast<f32>(u32(i32(bitcast<u32>(a / b)) + i32(points[3u * i + 2u])));
    src_pixel[i] = bitcast<i32>(div_from(a, b, q0));
}
