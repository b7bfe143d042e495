//! Fused multi-head attention: both kernels (tiled, and register-blocked in its one-lane and, where the adapter has
//! subgroups, two-lane forms) against the f64 CPU reference for self- and cross-attention, odd token counts that
//! divide neither tile nor block, several tile and block shapes, strided views into one fused qkv buffer (and
//! unaligned views, which only the tiled kernel takes), and 4096 × 4093 (checked on a sample of rows so the CPU side
//! stays cheap), with poisoned outputs; kernel selection and bad-shape errors.
//!
//! Tolerance: rel L2 ≤ 2e-5. Each output is a convex combination of v rows: scores are f32 dot products of 64 terms
//! (≈ √64·ε relative), the online softmax rescales by exp(m_old − m_new) once per key tile (tiled) or per key that
//! raises a running max (blocked, O(log Nk) times for random keys), and exp()/exp2() are accurate to a few ULP for
//! the |s| ≲ 40 used here (Vulkan allows 3 + 2|x| ULP: ~1e-5 relative at |x| = 40 in the worst case, far smaller on
//! average over many terms). The blocked kernel also folds scale·log2(e) into q (one more rounding per element).
//! Observed errors are ≈ 5e-7, so a wrong rescale, a dropped key or a mis-addressed column fails by orders of
//! magnitude.

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::gpu::{Context, Tensor};
use tg_gpu::ops::attention::{
    attention, attention_cpu, attention_into, AttnBlock, AttnInput, AttnKernel, AttnTiles, HEAD_DIM,
};

const TOL: f64 = 2e-5;

/// Every kernel form this adapter can run: the tiled default, the auto-chosen block and the one-lane block (the
/// fallback for adapters without subgroups), without repeats.
fn kernels(ctx: &Context) -> Vec<AttnKernel> {
    let mut v = vec![
        AttnKernel::Tiled(AttnTiles::default()),
        AttnKernel::Blocked(AttnBlock::for_ctx(ctx)),
        AttnKernel::Blocked(AttnBlock { rq: 8, lanes: 1 }),
    ];
    v.dedup();
    v
}

/// out = attention of whole tensors q `[nq, ·]`, k, v through `kernel`.
fn run_whole(
    ctx: &Context,
    [q, k, v]: [&Tensor; 3],
    heads: usize,
    scale: f32,
    kernel: AttnKernel,
) -> Tensor {
    let nq = q.shape[0];
    ctx.run("attn", |st| {
        let out = st.alloc_f32(&[nq, heads * HEAD_DIM])?;
        let (q, k, v) = (
            AttnInput::whole(q),
            AttnInput::whole(k),
            AttnInput::whole(v),
        );
        attention_into(st, q, k, v, heads, scale, &out, kernel)?;
        Ok(out)
    })
    .unwrap()
}

#[allow(clippy::too_many_arguments)]
fn run_case(
    ctx: &Context,
    rng: &mut Rng,
    nq: usize,
    nk: usize,
    heads: usize,
    qscale: f32,
    kernel: AttnKernel,
) {
    let w = heads * HEAD_DIM;
    let q = rng.vec_normal(nq * w, qscale);
    let k = rng.vec_normal(nk * w, 1.0);
    let v = rng.vec_normal(nk * w, 1.0);
    let qt = ctx.upload_f32(&q, &[nq, w]).unwrap();
    let kt = ctx.upload_f32(&k, &[nk, w]).unwrap();
    let vt = ctx.upload_f32(&v, &[nk, w]).unwrap();
    let scale = 1.0 / (HEAD_DIM as f32).sqrt();
    let out = run_whole(ctx, [&qt, &kt, &vt], heads, scale, kernel);
    let got = ctx.download_f32(&out).unwrap();
    let want = attention_cpu(&q, &k, &v, nq, nk, heads, scale);
    let e = rel_l2(&got, &want);
    assert!(
        e < TOL,
        "nq {nq} nk {nk} heads {heads} {}: rel L2 {e}",
        kernel.describe()
    );
}

#[test]
fn self_and_cross_attention_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("attention");
    for kern in kernels(&ctx) {
        run_case(&ctx, &mut rng, 1, 1, 1, 1.0, kern);
        run_case(&ctx, &mut rng, 77, 77, 2, 1.0, kern); // self, odd
        run_case(&ctx, &mut rng, 37, 53, 3, 1.0, kern); // cross, divides no tile or block
        run_case(&ctx, &mut rng, 45, 325, 3, 2.0, kern); // cross to a DINOv2-sized context, peakier softmax
        run_case(&ctx, &mut rng, 130, 9, 1, 4.0, kern); // fewer keys than one tile
    }
}

#[test]
fn other_tile_and_block_shapes_agree() {
    let ctx = test_context();
    let mut rng = Rng::fresh("attention tiles");
    let mut shapes: Vec<AttnKernel> = [
        AttnTiles { bq: 16, bk: 8 },
        AttnTiles { bq: 32, bk: 64 },
        AttnTiles { bq: 128, bk: 16 },
    ]
    .into_iter()
    .map(AttnKernel::from)
    .collect();
    shapes.push(AttnBlock { rq: 3, lanes: 1 }.into());
    if AttnBlock::for_ctx(&ctx).lanes == 2 {
        shapes.push(AttnBlock { rq: 5, lanes: 2 }.into());
        shapes.push(AttnBlock { rq: 1, lanes: 2 }.into());
    }
    for kern in shapes {
        run_case(&ctx, &mut rng, 67, 101, 2, 1.5, kern);
    }
}

#[test]
fn auto_picks_blocked_on_software_adapters_only() {
    let ctx = test_context();
    let t = ctx.upload_f32(&vec![0.5; 8 * 64], &[8, 64]).unwrap();
    let a = AttnInput::whole(&t);
    let kern = AttnKernel::auto(&ctx, &a, &a, &a);
    assert_eq!(
        matches!(kern, AttnKernel::Blocked(_)),
        ctx.is_software(),
        "{} on {}",
        kern.describe(),
        ctx.describe()
    );
    // A view the blocked kernel cannot read as vec4 always gets the tiled one.
    let odd = AttnInput {
        t: &t,
        rows: 7,
        ld: 65,
        offset: 1,
    };
    assert!(matches!(
        AttnKernel::auto(&ctx, &odd, &a, &a),
        AttnKernel::Tiled(_)
    ));
}

/// q, k, v as column blocks of one `[n, ld]` buffer starting at column `col0` (a fused projection, possibly with
/// padding), output contiguous; checked against the CPU reference on the extracted blocks.
fn views_case(ctx: &Context, rng: &mut Rng, ld_pad: usize, col0: usize, kernel: AttnKernel) {
    let (n, heads) = (53, 2);
    let w = heads * HEAD_DIM;
    let ld = 3 * w + ld_pad;
    let qkv = rng.vec_normal(n * ld, 1.0);
    let t = ctx.upload_f32(&qkv, &[n, ld]).unwrap();
    let view = |i: usize| AttnInput {
        t: &t,
        rows: n,
        ld,
        offset: col0 + i * w,
    };
    let scale = 0.125;
    let out = ctx
        .run("attn views", |st| {
            let out = st.alloc_f32(&[n, w])?;
            attention_into(st, view(0), view(1), view(2), heads, scale, &out, kernel)?;
            Ok(out)
        })
        .unwrap();
    let split = |i: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|r| qkv[r * ld + col0 + i * w..][..w].to_vec())
            .collect()
    };
    let want = attention_cpu(&split(0), &split(1), &split(2), n, n, heads, scale);
    let e = rel_l2(&ctx.download_f32(&out).unwrap(), &want);
    assert!(
        e < TOL,
        "ld {ld} col0 {col0} {}: rel L2 {e}",
        kernel.describe()
    );
}

#[test]
fn fused_qkv_views() {
    let ctx = test_context();
    let mut rng = Rng::fresh("attention views");
    for kern in kernels(&ctx) {
        views_case(&ctx, &mut rng, 0, 0, kern);
        // Padded rows and a shifted start, still multiples of 4.
        views_case(&ctx, &mut rng, 8, 4, kern);
    }
    // Unaligned stride and offset: the tiled kernel handles them, the blocked one refuses clearly.
    views_case(
        &ctx,
        &mut rng,
        3,
        1,
        AttnKernel::Tiled(AttnTiles::default()),
    );
    let t = ctx.upload_f32(&vec![0.5; 5 * 131], &[5, 131]).unwrap();
    let odd = AttnInput {
        t: &t,
        rows: 5,
        ld: 131,
        offset: 1,
    };
    let err = ctx
        .run("attn unaligned", |st| {
            let out = st.alloc_f32(&[5, 64])?;
            attention_into(st, odd, odd, odd, 1, 0.125, &out, AttnBlock::for_ctx(&ctx))
        })
        .unwrap_err();
    assert!(err.to_string().contains("vec4"), "{err}");
}

#[test]
fn attention_4096_by_4093_sampled_rows() {
    // The largest size the spec needs, through every kernel form; the CPU reference runs on 40 sampled query rows.
    let ctx = test_context();
    let mut rng = Rng::fresh("attention 4096");
    let (nq, nk, heads) = (4096, 4093, 1);
    let w = heads * HEAD_DIM;
    let q = rng.vec_normal(nq * w, 1.0);
    let k = rng.vec_normal(nk * w, 1.0);
    let v = rng.vec_normal(nk * w, 1.0);
    let qt = ctx.upload_f32(&q, &[nq, w]).unwrap();
    let kt = ctx.upload_f32(&k, &[nk, w]).unwrap();
    let vt = ctx.upload_f32(&v, &[nk, w]).unwrap();
    let rows: Vec<usize> = (0..40)
        .map(|i| if i == 39 { nq - 1 } else { rng.below(nq) })
        .collect();
    let qs: Vec<f32> = rows
        .iter()
        .flat_map(|&r| q[r * w..(r + 1) * w].to_vec())
        .collect();
    let want = attention_cpu(&qs, &k, &v, rows.len(), nk, heads, 0.125);
    let mut outs: Vec<(String, Tensor)> = kernels(&ctx)
        .into_iter()
        .map(|kern| {
            let out = run_whole(&ctx, [&qt, &kt, &vt], heads, 0.125, kern);
            (kern.describe(), out)
        })
        .collect();
    // And the plain entry point (auto kernel).
    let out = ctx
        .run("attn big auto", |st| attention(st, &qt, &kt, &vt, heads))
        .unwrap();
    outs.push(("auto".into(), out));
    for (name, out) in &outs {
        let got = ctx.download_f32(out).unwrap();
        assert!(
            got.iter().all(|v| v.is_finite()),
            "{name}: unwritten (poisoned) outputs"
        );
        let got_s: Vec<f32> = rows
            .iter()
            .flat_map(|&r| got[r * w..(r + 1) * w].to_vec())
            .collect();
        let e = rel_l2(&got_s, &want);
        assert!(e < TOL, "{name}: rel L2 {e}");
    }
}

#[test]
fn attention_rejects_bad_shapes_and_blocks() {
    let ctx = test_context();
    let q = ctx.upload_f32(&vec![0.5; 3 * 64], &[3, 64]).unwrap();
    let k = ctx.upload_f32(&vec![0.5; 4 * 64], &[4, 64]).unwrap();
    let v = ctx.upload_f32(&vec![0.5; 5 * 64], &[5, 64]).unwrap();
    assert!(ctx.run("bad", |st| attention(st, &q, &k, &v, 1)).is_err());
    assert!(ctx.run("bad", |st| attention(st, &q, &k, &k, 2)).is_err());
    for block in [
        AttnBlock { rq: 0, lanes: 1 },
        AttnBlock { rq: 100, lanes: 1 },
        AttnBlock { rq: 4, lanes: 3 },
        AttnBlock { rq: 4, lanes: 4 },
    ] {
        let r = ctx.run("bad block", |st| {
            let out = st.alloc_f32(&[3, 64])?;
            let (a, b) = (AttnInput::whole(&q), AttnInput::whole(&k));
            attention_into(st, a, b, b, 1, 0.125, &out, block)
        });
        assert!(r.is_err(), "{block:?} accepted");
    }
}
