// Register-blocked fused attention for software adapters: out = softmax(q·kᵀ·scale)·v per head, online softmax
// over chunks of BK keys, same operands and Params as attention.wgsl (row strides ld*, element offsets *off, head h
// in columns h·D .. h·D + D), but every row stride and offset a multiple of 4 (all operands are read as vec4).
//
// Why a second kernel: on lavapipe each invocation is one SIMD lane and every buffer or workgroup-memory load is a
// masked gather while arithmetic is cheap. attention.wgsl loads each staged k and v vec4 once per query; here an
// invocation owns RQ queries whose q rows and accumulators sit in named registers (expanded by `#unroll`), and
// each k / v vec4 is read straight from the buffer once for all RQ of them: 2·D/4 loads per key for 4·RQ·D FMAs.
// No workgroup memory, no barriers. On a discrete GPU this spills and is uncoalesced; attention.rs picks the
// tiled kernel there.
// Host constants: RQ (queries per invocation), BK (keys per softmax chunk), D4 (head dim / 4), LANES (workgroup
// size; one SIMD vector on lavapipe). Invocation l of workgroup (gx, h) owns queries (gx·LANES + l)·RQ .. +RQ.

// Same layout as attention.wgsl's Params (one Rust struct fills both).
struct Params {
    nq: u32, nk: u32, heads: u32, scale: f32,
    ldq: u32, ldk: u32, ldv: u32, ldo: u32,
    qoff: u32, koff: u32, voff: u32, ooff: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> qb: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> kb: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> vb: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> ob: array<vec4<f32>>;

const NEG: f32 = -3.4028235e38;

@compute @workgroup_size(LANES, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let h = wid.y;
    let q0 = (wid.x * LANES + lid.x) * RQ;
    if (q0 >= p.nq) { return; }
    // Strides and offsets in vec4 units (the host checked divisibility by 4).
    let ldk = p.ldk / 4u;
    let ldv = p.ldv / 4u;
    let kbase = p.koff / 4u + h * D4;
    let vbase = p.voff / 4u + h * D4;
    // Queries past the end are clamped to the last one: their loads stay in bounds, their results are not stored.
    // The scale is folded into q once instead of into every score.
#unroll r RQ
    let qr{r} = p.qoff / 4u + min(q0 + {r}u, p.nq - 1u) * (p.ldq / 4u) + h * D4;
#unroll d D4
    let q{r}_{d} = qb[qr{r} + {d}u] * p.scale;
    var a{r}_{d} = vec4<f32>(0.0);
#end
    var m{r} = NEG;
    var l{r} = 0.0;
#end
    for (var k0 = 0u; k0 < p.nk; k0 += BK) {
        // Scores of the chunk; keys past the end are clamped for the load and get a −∞-like score, so exp() gives
        // exactly 0 for them.
#unroll j BK
        let kr{j} = kbase + min(k0 + {j}u, p.nk - 1u) * ldk;
#unroll r RQ
        var s{r}_{j} = 0.0;
#end
#unroll d D4
        let k{j}_{d} = kb[kr{j} + {d}u];
#unroll r RQ
        s{r}_{j} += dot(q{r}_{d}, k{j}_{d});
#end
#end
#unroll r RQ
        s{r}_{j} = select(NEG, s{r}_{j}, k0 + {j}u < p.nk);
#end
#end
        // Online softmax: rescale each query's sum and accumulator once per chunk.
#unroll r RQ
        var mx{r} = m{r};
#unroll j BK
        mx{r} = max(mx{r}, s{r}_{j});
#end
        let c{r} = exp(m{r} - mx{r});
        m{r} = mx{r};
        l{r} *= c{r};
#unroll d D4
        a{r}_{d} *= c{r};
#end
#unroll j BK
        let p{r}_{j} = exp(s{r}_{j} - mx{r});
        l{r} += p{r}_{j};
#end
#end
#unroll j BK
        let vr{j} = vbase + min(k0 + {j}u, p.nk - 1u) * ldv;
#unroll d D4
        let v{j}_{d} = vb[vr{j} + {d}u];
#unroll r RQ
        a{r}_{d} = fma(vec4<f32>(p{r}_{j}), v{j}_{d}, a{r}_{d});
#end
#end
#end
    }
#unroll r RQ
    if (q0 + {r}u < p.nq) {
        let inv{r} = 1.0 / l{r};
        let o{r} = p.ooff / 4u + (q0 + {r}u) * (p.ldo / 4u) + h * D4;
#unroll d D4
        ob[o{r} + {d}u] = a{r}_{d} * inv{r};
#end
    }
#end
}
