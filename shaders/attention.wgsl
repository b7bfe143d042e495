// Fused multi-head scaled dot-product attention, flash-attention style: out = softmax(q·kᵀ·scale)·v per head,
// with an online softmax over key tiles so the Nq×Nk score matrix never exists.
// q [Nq, ·], k/v [Nk, ·], out [Nq, ·]: row-major with row strides ld* and element offsets *off; head h uses columns
// h·D .. h·D + D (channel = head·D + d, PyTorch's head split). Self-attention passes the same sequence for q and k/v
// (or views of one fused qkv buffer); cross-attention passes another sequence for k/v.
// Workgroup = BQ invocations, one query row each (q and the accumulator in registers as vec4s); a workgroup walks
// all keys in tiles of BK, staging k and v through workgroup memory. Grid: (ceil(Nq / BQ), heads).
// Host constants: BQ (queries per workgroup), BK (keys per tile), D (head dim, a multiple of 4).

#include "attention_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> qb: array<f32>;
@group(0) @binding(2) var<storage, read> kb: array<f32>;
@group(0) @binding(3) var<storage, read> vb: array<f32>;
@group(0) @binding(4) var<storage, read_write> ob: array<f32>;

const D4: u32 = D / 4u;
const NEG: f32 = -3.4028235e38;

var<workgroup> ks: array<vec4<f32>, BK * D4>;
var<workgroup> vs: array<vec4<f32>, BK * D4>;

@compute @workgroup_size(BQ)
fn attention(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lidv: vec3<u32>) {
    let lid = lidv.x;
    let h = wid.y;
    let qi = wid.x * BQ + lid;
    let valid = qi < p.nq;
    var q: array<vec4<f32>, D4>;
    var acc: array<vec4<f32>, D4>;
    let qbase = p.qoff + qi * p.ldq + h * D;
    for (var d = 0u; d < D4; d++) {
        var v = vec4<f32>(0.0);
        if (valid) {
            let i = qbase + 4u * d;
            // The scale is folded into q once instead of into every score.
            v = vec4<f32>(qb[i], qb[i + 1u], qb[i + 2u], qb[i + 3u]) * p.scale;
        }
        q[d] = v;
        acc[d] = vec4<f32>(0.0);
    }
    var m = NEG;
    var l = 0.0;
    for (var k0 = 0u; k0 < p.nk; k0 += BK) {
        for (var e = lid; e < BK * D4; e += BQ) {
            let j = e / D4;
            let d = e % D4;
            var kv = vec4<f32>(0.0);
            var vv = vec4<f32>(0.0);
            if (k0 + j < p.nk) {
                let ki = p.koff + (k0 + j) * p.ldk + h * D + 4u * d;
                let vi = p.voff + (k0 + j) * p.ldv + h * D + 4u * d;
                kv = vec4<f32>(kb[ki], kb[ki + 1u], kb[ki + 2u], kb[ki + 3u]);
                vv = vec4<f32>(vb[vi], vb[vi + 1u], vb[vi + 2u], vb[vi + 3u]);
            }
            ks[e] = kv;
            vs[e] = vv;
        }
        workgroupBarrier();
        var s: array<f32, BK>;
        var tmax = m;
        for (var j = 0u; j < BK; j++) {
            var dotv = vec4<f32>(0.0);
            for (var d = 0u; d < D4; d++) { dotv = fma(q[d], ks[j * D4 + d], dotv); }
            // Keys past the end get −∞-like scores, so exp() gives exactly 0 for them.
            let sj = select(NEG, dotv.x + dotv.y + dotv.z + dotv.w, k0 + j < p.nk);
            s[j] = sj;
            tmax = max(tmax, sj);
        }
        let corr = exp(m - tmax);
        l = l * corr;
        for (var d = 0u; d < D4; d++) { acc[d] = acc[d] * corr; }
        for (var j = 0u; j < BK; j++) {
            let pj = exp(s[j] - tmax);
            l += pj;
            for (var d = 0u; d < D4; d++) { acc[d] = fma(vec4<f32>(pj), vs[j * D4 + d], acc[d]); }
        }
        m = tmax;
        workgroupBarrier();
    }
    if (valid) {
        let inv = 1.0 / l;
        let obase = p.ooff + qi * p.ldo + h * D;
        for (var d = 0u; d < D4; d++) {
            let v = acc[d] * inv;
            let i = obase + 4u * d;
            ob[i] = v.x;
            ob[i + 1u] = v.y;
            ob[i + 2u] = v.z;
            ob[i + 3u] = v.w;
        }
    }
}
