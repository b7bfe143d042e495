// Register-blocked fused attention for software adapters: out = softmax(q·kᵀ·scale)·v per head, online softmax
// one key at a time, same operands and Params as attention.wgsl (row strides ld*, element offsets *off, head h in
// columns h·D .. h·D + D), but every row stride and offset a multiple of 4 (all operands are read as vec4).
//
// Why a second kernel: on lavapipe each invocation is one SIMD lane and every buffer or workgroup-memory load is a
// masked gather while arithmetic is cheap. attention.wgsl loads each staged k and v vec4 once per query; here
// 2^SPLIT_LOG2 adjacent lanes own RQ queries together, each lane holding q and the accumulator for its DL vec4
// columns in named registers (expanded by `#unroll`), and each k / v vec4 is read straight from the buffer once
// for all RQ queries. Splitting the head dim over two lanes halves the registers and the unrolled code per query
// (so more queries share each load for the same compile time); the partial scores are summed with a subgroup
// shuffle, after which both lanes hold bit-identical scores (a + b = b + a) and take the same softmax path.
// No workgroup memory, no barriers. On a discrete GPU this spills and is uncoalesced; attention.rs picks the
// tiled kernel there.
// Host constants: RQ (queries per lane group), DL (vec4 columns per lane), SPLIT_LOG2 (log2 lanes per group; the
// head dim is DL << SPLIT_LOG2 vec4s), LANES (workgroup size; one SIMD vector on lavapipe, within one subgroup).
// Lane group g of workgroup (gx, h) owns queries (gx·LANES / 2^SPLIT_LOG2 + g)·RQ .. +RQ.

#include "attention_params.wgsl"

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> qb: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> kb: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> vb: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> ob: array<vec4<f32>>;

const NEG: f32 = -3.4028235e38;
const D4: u32 = DL << SPLIT_LOG2;

@compute @workgroup_size(LANES, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let h = wid.y;
    let q0 = (wid.x * (LANES >> SPLIT_LOG2) + (lid.x >> SPLIT_LOG2)) * RQ;
    // Whole lane groups leave together, so the shuffle partners of every remaining lane remain. (The early exit
    // also measured faster on lavapipe than running the clamped rows.)
    if (q0 >= p.nq) { return; }
    // This lane's share of the head dim.
    let dpart = (lid.x & ((1u << SPLIT_LOG2) - 1u)) * DL;
    // Strides and offsets in vec4 units (the host checked divisibility by 4).
    let ldk = p.ldk / 4u;
    let ldv = p.ldv / 4u;
    let kbase = p.koff / 4u + h * D4 + dpart;
    let vbase = p.voff / 4u + h * D4 + dpart;
    // Queries past the end are clamped to the last one: their loads stay in bounds, their results are not stored.
    // The scale and log2(e) are folded into q once, so scores are in base 2 and exp2 needs no multiply.
#unroll r RQ
    let qr{r} = p.qoff / 4u + min(q0 + {r}u, p.nq - 1u) * (p.ldq / 4u) + h * D4 + dpart;
#unroll d DL
    let q{r}_{d} = qb[qr{r} + {d}u] * (p.scale * 1.4426950408889634);
    var a{r}_{d} = vec4<f32>(0.0);
#end
    var m{r} = NEG;
    var l{r} = 0.0;
#end
    for (var j = 0u; j < p.nk; j++) {
        let kr = kbase + j * ldk;
        let vr = vbase + j * ldv;
#unroll r RQ
        var s{r} = 0.0;
#end
#unroll d DL
        let k{d} = kb[kr + {d}u];
#unroll r RQ
        s{r} += dot(q{r}_{d}, k{d});
#end
#end
#unroll t SPLIT_LOG2
#unroll r RQ
        s{r} += subgroupShuffleXor(s{r}, 1u << {t}u);
#end
#end
        // Online softmax, rescaling only when a lane's running max grows (for most keys no lane's does, and the
        // whole block is skipped).
#unroll r RQ
        if (s{r} > m{r}) {
            let c = exp2(m{r} - s{r});
            m{r} = s{r};
            l{r} *= c;
#unroll d DL
            a{r}_{d} *= c;
#end
        }
        let p{r} = exp2(s{r} - m{r});
        l{r} += p{r};
#end
#unroll d DL
        let v{d} = vb[vr + {d}u];
#unroll r RQ
        a{r}_{d} = fma(vec4<f32>(p{r}), v{d}, a{r}_{d});
#end
#end
    }
#unroll r RQ
    if (q0 + {r}u < p.nq) {
        let inv{r} = 1.0 / l{r};
        let o{r} = p.ooff / 4u + (q0 + {r}u) * (p.ldo / 4u) + h * D4 + dpart;
#unroll d DL
        ob[o{r} + {d}u] = a{r}_{d} * inv{r};
#end
    }
#end
}
