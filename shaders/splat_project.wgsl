// Gaussian splatting, stage 1: project each Gaussian, evaluate its SH colour, compute conic, radius and tile
// rectangle, and write the depth sort key. Mirrors `project_one` in src/render/cpu.rs operation for operation.
// Consts: WG.
//
// Inputs (one chunk of the scene): gauss = 3 vec4 per Gaussian [mean.xyz, opacity], [scale.xyz, 0], [q.wxyz];
// sh = (deg+1)²·3 floats each.
// Outputs: splats (ProjSplat), rects (tile rectangle [x0, y0, x1, y1)), keys (depth bits, 0xFFFFFFFF if culled),
// vals (index), counts (tiles covered, 0 if culled).

struct Params {
    r0: vec4<f32>, // w2c rows: rotation | translation
    r1: vec4<f32>,
    r2: vec4<f32>,
    campos: vec4<f32>,
    focal: vec4<f32>, // fx, fy, cx, cy
    lim: vec4<f32>,   // Jacobian clamp on x/z: lo, hi; y/z: lo, hi
    n: u32,
    sh_deg: u32,
    width: u32,
    height: u32,
    grid_x: u32,
    grid_y: u32,
    base: u32, // index of this chunk's first Gaussian (the scene is uploaded in chunks under the binding limit)
    _p: u32,
}

struct ProjSplat {
    xy: vec2<f32>,
    depth: f32,
    opacity: f32,
    conic: vec4<f32>, // a, b, c, 0
    color: vec4<f32>, // r, g, b, 0
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> gauss: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> sh: array<f32>;
@group(0) @binding(3) var<storage, read_write> splats: array<ProjSplat>;
@group(0) @binding(4) var<storage, read_write> rects: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read_write> keys: array<u32>;
@group(0) @binding(6) var<storage, read_write> vals: array<u32>;
@group(0) @binding(7) var<storage, read_write> counts: array<u32>;

// NEAR_CULL, LOW_PASS, TILE and the SH basis constants SH_C0, SH_C1, SH_C2_0..4, SH_C3_0..6 come from Rust
// (render::cpu), the CPU reference's own values.
const TILE_F: f32 = f32(TILE);

fn coef(base: u32, k: u32) -> vec3<f32> {
    let o = base + k * 3u;
    return vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
}

fn eval_sh(deg: u32, base: u32, d: vec3<f32>) -> vec3<f32> {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    var r = SH_C0 * coef(base, 0u);
    if (deg > 0u) {
        r = r - SH_C1 * y * coef(base, 1u) + SH_C1 * z * coef(base, 2u) - SH_C1 * x * coef(base, 3u);
        if (deg > 1u) {
            let xx = x * x;
            let yy = y * y;
            let zz = z * z;
            let xy = x * y;
            let yz = y * z;
            let xz = x * z;
            r = r + SH_C2_0 * xy * coef(base, 4u) + SH_C2_1 * yz * coef(base, 5u)
                + SH_C2_2 * (2.0 * zz - xx - yy) * coef(base, 6u) + SH_C2_3 * xz * coef(base, 7u)
                + SH_C2_4 * (xx - yy) * coef(base, 8u);
            if (deg > 2u) {
                r = r + SH_C3_0 * y * (3.0 * xx - yy) * coef(base, 9u) + SH_C3_1 * xy * z * coef(base, 10u)
                    + SH_C3_2 * y * (4.0 * zz - xx - yy) * coef(base, 11u)
                    + SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coef(base, 12u)
                    + SH_C3_4 * x * (4.0 * zz - xx - yy) * coef(base, 13u)
                    + SH_C3_5 * z * (xx - yy) * coef(base, 14u) + SH_C3_6 * x * (xx - yy) * coef(base, 15u);
            }
        }
    }
    return r;
}

fn cull(i: u32) {
    splats[i] = ProjSplat(vec2<f32>(0.0), 0.0, 0.0, vec4<f32>(0.0), vec4<f32>(0.0));
    rects[i] = vec4<u32>(0u);
    keys[i] = 0xFFFFFFFFu;
    vals[i] = i;
    counts[i] = 0u;
}

fn tile_coord(x: f32, hi: u32) -> u32 {
    return u32(clamp(floor(x), 0.0, f32(hi)));
}

@compute @workgroup_size(WG)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let li = gid.x + gid.y * nwg.x * WG;
    if (li >= p.n) {
        return;
    }
    // li indexes this chunk's inputs, i the scene-wide outputs.
    let i = p.base + li;
    let g0 = gauss[3u * li];
    let g1 = gauss[3u * li + 1u];
    let q4 = gauss[3u * li + 2u];
    let m = g0.xyz;
    let t = vec3<f32>(dot(p.r0.xyz, m) + p.r0.w, dot(p.r1.xyz, m) + p.r1.w, dot(p.r2.xyz, m) + p.r2.w);
    // `!(z > near)` also culls NaN.
    if (!(t.z > NEAR_CULL)) {
        cull(i);
        return;
    }
    // Σ₃D = M·Mᵀ with M = R·diag(s), R from the normalised quaternion (w first).
    let qn = max(sqrt(q4.x * q4.x + q4.y * q4.y + q4.z * q4.z + q4.w * q4.w), 1e-12);
    let qr = q4.x / qn;
    let qx = q4.y / qn;
    let qy = q4.z / qn;
    let qz = q4.w / qn;
    let s = g1.xyz;
    let m0 = vec3<f32>(1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qr * qz), 2.0 * (qx * qz + qr * qy)) * s;
    let m1 = vec3<f32>(2.0 * (qx * qy + qr * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qr * qx)) * s;
    let m2 = vec3<f32>(2.0 * (qx * qz - qr * qy), 2.0 * (qy * qz + qr * qx), 1.0 - 2.0 * (qx * qx + qy * qy)) * s;
    let c00 = m0.x * m0.x + m0.y * m0.y + m0.z * m0.z;
    let c01 = m0.x * m1.x + m0.y * m1.y + m0.z * m1.z;
    let c02 = m0.x * m2.x + m0.y * m2.y + m0.z * m2.z;
    let c11 = m1.x * m1.x + m1.y * m1.y + m1.z * m1.z;
    let c12 = m1.x * m2.x + m1.y * m2.y + m1.z * m2.z;
    let c22 = m2.x * m2.x + m2.y * m2.y + m2.z * m2.z;
    // EWA: T = J·W with the mean clamped to 1.3× the frustum for the Jacobian.
    let fx = p.focal.x;
    let fy = p.focal.y;
    let tz = t.z;
    let tx = clamp(t.x / tz, p.lim.x, p.lim.y) * tz;
    let ty = clamp(t.y / tz, p.lim.z, p.lim.w) * tz;
    let j00 = fx / tz;
    let j02 = -fx * tx / (tz * tz);
    let j11 = fy / tz;
    let j12 = -fy * ty / (tz * tz);
    let t0 = vec3<f32>(j00 * p.r0.x + j02 * p.r2.x, j00 * p.r0.y + j02 * p.r2.y, j00 * p.r0.z + j02 * p.r2.z);
    let t1 = vec3<f32>(j11 * p.r1.x + j12 * p.r2.x, j11 * p.r1.y + j12 * p.r2.y, j11 * p.r1.z + j12 * p.r2.z);
    let s0 = vec3<f32>(c00 * t0.x + c01 * t0.y + c02 * t0.z, c01 * t0.x + c11 * t0.y + c12 * t0.z,
                       c02 * t0.x + c12 * t0.y + c22 * t0.z);
    let s1 = vec3<f32>(c00 * t1.x + c01 * t1.y + c02 * t1.z, c01 * t1.x + c11 * t1.y + c12 * t1.z,
                       c02 * t1.x + c12 * t1.y + c22 * t1.z);
    let a = t0.x * s0.x + t0.y * s0.y + t0.z * s0.z + LOW_PASS;
    let b = t0.x * s1.x + t0.y * s1.y + t0.z * s1.z;
    let c = t1.x * s1.x + t1.y * s1.y + t1.z * s1.z + LOW_PASS;
    let det = a * c - b * b;
    if (!(det > 0.0)) {
        cull(i);
        return;
    }
    let det_inv = 1.0 / det;
    let conic = vec4<f32>(c * det_inv, -b * det_inv, a * det_inv, 0.0);
    let mid = 0.5 * (a + c);
    let disc = sqrt(max(mid * mid - det, 0.1));
    let lambda = max(mid + disc, mid - disc);
    let radius = ceil(3.0 * sqrt(lambda));
    let u = fx * (t.x / tz) + p.focal.z - 0.5;
    let v = fy * (t.y / tz) + p.focal.w - 0.5;
    let rect = vec4<u32>(tile_coord((u - radius) / TILE_F, p.grid_x), tile_coord((v - radius) / TILE_F, p.grid_y),
                         tile_coord((u + radius + TILE_F - 1.0) / TILE_F, p.grid_x),
                         tile_coord((v + radius + TILE_F - 1.0) / TILE_F, p.grid_y));
    // Infinity checks: x − x is NaN for ±inf and NaN.
    let finite = (radius - radius == 0.0) && (u - u == 0.0) && (v - v == 0.0);
    if (!finite || rect.z <= rect.x || rect.w <= rect.y) {
        cull(i);
        return;
    }
    let k = (p.sh_deg + 1u) * (p.sh_deg + 1u);
    let d = m - p.campos.xyz;
    let dir = d / sqrt(dot(d, d));
    let col = max(eval_sh(p.sh_deg, li * k * 3u, dir) + 0.5, vec3<f32>(0.0));
    splats[i] = ProjSplat(vec2<f32>(u, v), tz, g0.w, conic, vec4<f32>(col, 0.0));
    rects[i] = rect;
    keys[i] = bitcast<u32>(tz);
    vals[i] = i;
    counts[i] = (rect.z - rect.x) * (rect.w - rect.y);
}
