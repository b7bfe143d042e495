//! Fused multi-head attention: GPU vs the f64 CPU reference for self- and cross-attention, odd token counts that
//! divide neither tile, several tile shapes, strided views into one fused qkv buffer, and 4096 × 4096 (checked on a
//! sample of rows so the CPU side stays cheap), with poisoned outputs.
//!
//! Tolerance: rel L2 ≤ 2e-5. Each output is a convex combination of v rows: scores are f32 dot products of 64 terms
//! (≈ √64·ε relative), the online softmax rescales by exp(m_old − m_new) once per key tile and exp() is accurate
//! to a few ULP for the |s| ≲ 40 used here (Vulkan allows 3 + 2|x| ULP: ~1e-5 relative at |x| = 40 in the worst
//! case, far smaller on average over many terms).

use tg_gpu::ops::attention::{
    attention, attention_cpu, attention_into, AttnInput, AttnTiles, HEAD_DIM,
};
use tg_gpu::testutil::{rel_l2, test_context, Rng};

const TOL: f64 = 2e-5;

fn run_case(rng: &mut Rng, nq: usize, nk: usize, heads: usize, qscale: f32, tiles: AttnTiles) {
    let ctx = test_context();
    let w = heads * HEAD_DIM;
    let q = rng.vec_normal(nq * w, qscale);
    let k = rng.vec_normal(nk * w, 1.0);
    let v = rng.vec_normal(nk * w, 1.0);
    let qt = ctx.upload_f32(&q, &[nq, w]).unwrap();
    let kt = ctx.upload_f32(&k, &[nk, w]).unwrap();
    let vt = ctx.upload_f32(&v, &[nk, w]).unwrap();
    let scale = 1.0 / (HEAD_DIM as f32).sqrt();
    let out = ctx
        .run("attn", |st| {
            let out = st.alloc_f32(&[nq, w])?;
            attention_into(
                st,
                AttnInput::whole(&qt),
                AttnInput::whole(&kt),
                AttnInput::whole(&vt),
                heads,
                scale,
                &out,
                tiles,
            )?;
            Ok(out)
        })
        .unwrap();
    let got = ctx.download_f32(&out).unwrap();
    let want = attention_cpu(&q, &k, &v, nq, nk, heads, scale);
    let e = rel_l2(&got, &want);
    assert!(
        e < TOL,
        "nq {nq} nk {nk} heads {heads} tiles {tiles:?}: rel L2 {e}"
    );
}

#[test]
fn self_and_cross_attention_match_cpu() {
    let mut rng = Rng::fresh("attention");
    let t = AttnTiles::default();
    run_case(&mut rng, 1, 1, 1, 1.0, t);
    run_case(&mut rng, 77, 77, 2, 1.0, t); // self, odd
    run_case(&mut rng, 45, 325, 3, 2.0, t); // cross to a DINOv2-sized context, peakier softmax
    run_case(&mut rng, 130, 9, 1, 4.0, t); // fewer keys than one tile
}

#[test]
fn other_tile_shapes_agree() {
    let mut rng = Rng::fresh("attention tiles");
    for tiles in [
        AttnTiles { bq: 16, bk: 8 },
        AttnTiles { bq: 32, bk: 64 },
        AttnTiles { bq: 128, bk: 16 },
    ] {
        run_case(&mut rng, 67, 101, 2, 1.5, tiles);
    }
}

#[test]
fn fused_qkv_views() {
    // q, k, v as column blocks of one [N, 3·W] buffer (a fused projection), output contiguous.
    let ctx = test_context();
    let mut rng = Rng::fresh("attention views");
    let (n, heads) = (53, 2);
    let w = heads * HEAD_DIM;
    let qkv = rng.vec_normal(n * 3 * w, 1.0);
    let t = ctx.upload_f32(&qkv, &[n, 3 * w]).unwrap();
    let view = |i: usize| AttnInput {
        t: &t,
        rows: n,
        ld: 3 * w,
        offset: i * w,
    };
    let scale = 0.125;
    let out = ctx
        .run("attn views", |st| {
            let out = st.alloc_f32(&[n, w])?;
            attention_into(
                st,
                view(0),
                view(1),
                view(2),
                heads,
                scale,
                &out,
                AttnTiles::default(),
            )?;
            Ok(out)
        })
        .unwrap();
    let split = |i: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|r| qkv[r * 3 * w + i * w..][..w].to_vec())
            .collect()
    };
    let want = attention_cpu(&split(0), &split(1), &split(2), n, n, heads, scale);
    let e = rel_l2(&ctx.download_f32(&out).unwrap(), &want);
    assert!(e < TOL, "rel L2 {e}");
}

#[test]
fn attention_4096_by_4096_sampled_rows() {
    // The largest size the spec needs; the CPU reference runs on 40 sampled query rows only.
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
    let out = ctx
        .run("attn big", |st| attention(st, &qt, &kt, &vt, heads))
        .unwrap();
    let got = ctx.download_f32(&out).unwrap();
    assert!(
        got.iter().all(|v| v.is_finite()),
        "unwritten (poisoned) outputs"
    );
    let rows: Vec<usize> = (0..40)
        .map(|i| if i == 39 { nq - 1 } else { rng.below(nq) })
        .collect();
    let qs: Vec<f32> = rows
        .iter()
        .flat_map(|&r| q[r * w..(r + 1) * w].to_vec())
        .collect();
    let want = attention_cpu(&qs, &k, &v, rows.len(), nk, heads, 0.125);
    let got_s: Vec<f32> = rows
        .iter()
        .flat_map(|&r| got[r * w..(r + 1) * w].to_vec())
        .collect();
    let e = rel_l2(&got_s, &want);
    assert!(e < TOL, "rel L2 {e}");
}

#[test]
fn attention_rejects_bad_shapes() {
    let ctx = test_context();
    let q = ctx.upload_f32(&vec![0.5; 3 * 64], &[3, 64]).unwrap();
    let k = ctx.upload_f32(&vec![0.5; 4 * 64], &[4, 64]).unwrap();
    let v = ctx.upload_f32(&vec![0.5; 5 * 64], &[5, 64]).unwrap();
    assert!(ctx.run("bad", |st| attention(st, &q, &k, &v, 1)).is_err());
    assert!(ctx.run("bad", |st| attention(st, &q, &k, &k, 2)).is_err());
}
