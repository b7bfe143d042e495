// Tiled matmul with bias, fused activation and an optional residual: y[m, n] = act(sum_k x[m, k] * w[n, k] + b[n])
// + r[m, n] (the residual added in f32 after the activation, as a separate `r + y` would).
// w is in PyTorch's Linear layout [out, in]. Each workgroup computes a BM x BN tile of y, staging BK-deep slices
// of x and w through workgroup memory; each invocation owns a TM x TN block of accumulators.
// Host constants: BM, BN, BK, TM, TN (workgroup = (BN/TN) x (BM/TM) invocations).

#include "matmul_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;   // m x n, read when p.has_res != 0

const WX: u32 = BN / TN;
const WY: u32 = BM / TM;
const NT: u32 = WX * WY;

var<workgroup> xs: array<f32, BK * BM>; // [k][m]
var<workgroup> ws: array<f32, BK * BN>; // [k][n]

#include "activation.wgsl"

@compute @workgroup_size(WX, WY, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let row0 = (wid.y + wid.z * nwg.y) * BM;
    let col0 = wid.x * BN;
    let tid = lid.y * WX + lid.x;
    var acc: array<f32, TM * TN>;
    for (var i = 0u; i < TM * TN; i++) { acc[i] = 0.0; }

    let ntiles = (p.k + BK - 1u) / BK;
    for (var t = 0u; t < ntiles; t++) {
        let k0 = t * BK;
        // Cooperative loads; consecutive invocations read consecutive k for coalescing.
        for (var e = tid; e < BK * BM; e += NT) {
            let kk = e % BK;
            let mm = e / BK;
            let gr = row0 + mm;
            let gk = k0 + kk;
            var v = 0.0;
            if (gr < p.m && gk < p.k) { v = x[gr * p.ldx + gk]; }
            xs[kk * BM + mm] = v;
        }
        for (var e = tid; e < BK * BN; e += NT) {
            let kk = e % BK;
            let nn = e / BK;
            let gc = col0 + nn;
            let gk = k0 + kk;
            var v = 0.0;
            if (gc < p.n && gk < p.k) { v = w[gc * p.k + gk]; }
            ws[kk * BN + nn] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            var a: array<f32, TM>;
            var c: array<f32, TN>;
            for (var i = 0u; i < TM; i++) { a[i] = xs[kk * BM + lid.y * TM + i]; }
            for (var j = 0u; j < TN; j++) { c[j] = ws[kk * BN + lid.x + j * WX]; }
            for (var i = 0u; i < TM; i++) {
                for (var j = 0u; j < TN; j++) {
                    acc[i * TN + j] = fma(a[i], c[j], acc[i * TN + j]);
                }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < TM; i++) {
        let r = row0 + lid.y * TM + i;
        if (r >= p.m) { continue; }
        for (var j = 0u; j < TN; j++) {
            // Columns strided by WX so neighbouring invocations write neighbouring addresses.
            let cidx = col0 + lid.x + j * WX;
            if (cidx >= p.n) { continue; }
            var v = acc[i * TN + j];
            if (p.has_bias != 0u) { v += b[cidx]; }
            var o = activate(v, p.act);
            if (p.has_res != 0u) { o += res[r * p.ldy + cidx]; }
            y[r * p.ldy + cidx] = o;
        }
    }
}

// Variant for TM = TN = 4 with the accumulators held in four vec4 registers (no dynamically indexed private
// array, which software rasterizers such as lavapipe spill to memory). Invocation (lx, ly) owns rows
// ly*4 .. ly*4+3 and columns lx*4 .. lx*4+3 of the tile.
var<workgroup> xs4: array<vec4<f32>, BK * BM / 4>; // [k][m/4]
var<workgroup> ws4: array<vec4<f32>, BK * BN / 4>; // [k][n/4]

fn load_x(r: u32, kk: u32) -> f32 {
    if (r < p.m && kk < p.k) { return x[r * p.ldx + kk]; }
    return 0.0;
}

fn load_w(c: u32, kk: u32) -> f32 {
    if (c < p.n && kk < p.k) { return w[c * p.k + kk]; }
    return 0.0;
}

@compute @workgroup_size(WX, WY, 1)
fn main_v4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let row0 = (wid.y + wid.z * nwg.y) * BM;
    let col0 = wid.x * BN;
    let tid = lid.y * WX + lid.x;
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    let ntiles = (p.k + BK - 1u) / BK;
    for (var t = 0u; t < ntiles; t++) {
        let k0 = t * BK;
        for (var e = tid; e < BK * BM / 4u; e += NT) {
            let kk = e % BK;
            let m4 = e / BK;
            let r = row0 + m4 * 4u;
            xs4[kk * (BM / 4u) + m4] = vec4<f32>(load_x(r, k0 + kk), load_x(r + 1u, k0 + kk),
                                                 load_x(r + 2u, k0 + kk), load_x(r + 3u, k0 + kk));
        }
        for (var e = tid; e < BK * BN / 4u; e += NT) {
            let kk = e % BK;
            let n4 = e / BK;
            let c = col0 + n4 * 4u;
            ws4[kk * (BN / 4u) + n4] = vec4<f32>(load_w(c, k0 + kk), load_w(c + 1u, k0 + kk),
                                                 load_w(c + 2u, k0 + kk), load_w(c + 3u, k0 + kk));
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            let a = xs4[kk * (BM / 4u) + lid.y];
            let bv = ws4[kk * (BN / 4u) + lid.x];
            c0 = fma(vec4<f32>(a.x), bv, c0);
            c1 = fma(vec4<f32>(a.y), bv, c1);
            c2 = fma(vec4<f32>(a.z), bv, c2);
            c3 = fma(vec4<f32>(a.w), bv, c3);
        }
        workgroupBarrier();
    }
    let cbase = col0 + lid.x * 4u;
    var bias = vec4<f32>(0.0);
    if (p.has_bias != 0u) {
        for (var j = 0u; j < 4u; j++) {
            if (cbase + j < p.n) { bias[j] = b[cbase + j]; }
        }
    }
    let rows = array<vec4<f32>, 4>(c0 + bias, c1 + bias, c2 + bias, c3 + bias);
    for (var i = 0u; i < 4u; i++) {
        let r = row0 + lid.y * 4u + i;
        if (r >= p.m) { continue; }
        let v = rows[i];
        for (var j = 0u; j < 4u; j++) {
            if (cbase + j < p.n) {
                var o = activate(v[j], p.act);
                if (p.has_res != 0u) { o += res[r * p.ldy + cbase + j]; }
                y[r * p.ldy + cbase + j] = o;
            }
        }
    }
}


