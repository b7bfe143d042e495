// LayerNorm over the last dim (one workgroup per row) with optional affine weight/bias and an optional per-sample
// modulation y = LN(x)·(1 + scale) + shift (TGS's adaptive LayerNorm, spec §3.3: applied after the affine), and
// GroupNorm over channels-last tokens [B, N, C] (one workgroup per (sample, group)).
// Statistics are two-pass (mean, then Σ(x − mean)²) so large means do not cancel. Host constant: WG (a power of 2).

#include "layernorm_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
// Modulation [samples, 2·dim]: scale = first dim entries, shift = last dim (the Modulation module's output).
@group(0) @binding(4) var<storage, read> m: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

var<workgroup> red: array<f32, WG>;

// Sum of `v` over the workgroup; every invocation gets the result.
fn wg_sum(v: f32, lid: u32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s / 2u) {
        if (lid < s) { red[lid] += red[lid + s]; }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

@compute @workgroup_size(WG)
fn layernorm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_id) lidv: vec3<u32>) {
    let row = wid.x + wid.y * nwg.x;
    // Uniform across the workgroup, so the early return keeps barriers uniform.
    if (row >= p.rows) { return; }
    let lid = lidv.x;
    let base = row * p.dim;
    var s = 0.0;
    for (var i = lid; i < p.dim; i += WG) { s += x[base + i]; }
    let mean = wg_sum(s, lid) / f32(p.dim);
    var q = 0.0;
    for (var i = lid; i < p.dim; i += WG) {
        let d = x[base + i] - mean;
        q += d * d;
    }
    let rstd = inverseSqrt(wg_sum(q, lid) / f32(p.dim) + p.eps);
    let mrow = (row / p.rows_per_sample) * 2u * p.dim;
    for (var i = lid; i < p.dim; i += WG) {
        var v = (x[base + i] - mean) * rstd;
        if ((p.flags & 1u) != 0u) { v = v * w[i] + b[i]; }
        if ((p.flags & 2u) != 0u) { v = v * (1.0 + m[mrow + i]) + m[mrow + p.dim + i]; }
        y[base + i] = v;
    }
}

@compute @workgroup_size(WG)
fn groupnorm(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_id) lidv: vec3<u32>) {
    let gi = wid.x + wid.y * nwg.x;
    if (gi >= p.rows * p.groups) { return; }
    let lid = lidv.x;
    let sample = gi / p.groups;
    let g = gi % p.groups;
    let cg = p.dim / p.groups;
    let c0 = g * cg;
    let n = p.rows_per_sample * cg;
    let base = sample * p.rows_per_sample * p.dim;
    var s = 0.0;
    for (var e = lid; e < n; e += WG) { s += x[base + (e / cg) * p.dim + c0 + e % cg]; }
    let mean = wg_sum(s, lid) / f32(n);
    var q = 0.0;
    for (var e = lid; e < n; e += WG) {
        let d = x[base + (e / cg) * p.dim + c0 + e % cg] - mean;
        q += d * d;
    }
    let rstd = inverseSqrt(wg_sum(q, lid) / f32(n) + p.eps);
    for (var e = lid; e < n; e += WG) {
        let c = c0 + e % cg;
        let idx = base + (e / cg) * p.dim + c;
        var v = (x[idx] - mean) * rstd;
        if ((p.flags & 1u) != 0u) { v = v * w[c] + b[c]; }
        y[idx] = v;
    }
}
