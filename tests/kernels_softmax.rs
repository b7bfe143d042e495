//! Softmax over the last dim: GPU vs the f64 CPU reference on fresh random inputs with large offsets (a naive
//! exp(x)/Σexp(x) overflows at |x| > 88), poisoned outputs, odd widths.
//!
//! Tolerance: rel L2 ≤ 2e-6 — one exp per element (a few ULP on lavapipe/GPUs for arguments ≤ ~30 after the max
//! shift) and an f32 tree sum over ≤ 1000 terms (≈ log2(n)·ε).

use tg_gpu::ops::softmax::{softmax, softmax_cpu, softmax_wg};
use tg_gpu::testutil::{rel_l2, test_context, Rng};

#[test]
fn softmax_matches_cpu_and_is_stable() {
    let ctx = test_context();
    let mut rng = Rng::fresh("softmax");
    for &(rows, dim, spread) in &[
        (1, 1, 1.0),
        (7, 3, 2.0),
        (33, 257, 4.0),
        (5, 1000, 3.0),
        (3, 325, 8.0),
    ] {
        let off = rng.range(-300.0, 300.0);
        let x: Vec<f32> = rng
            .vec_normal(rows * dim, spread)
            .iter()
            .map(|v| v + off)
            .collect();
        let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
        let y = ctx.run("softmax", |st| softmax(st, &xt)).unwrap();
        let got = ctx.download_f32(&y).unwrap();
        let e = rel_l2(&got, &softmax_cpu(&x, dim));
        assert!(e < 2e-6, "{rows}×{dim}: rel L2 {e}");
        for r in got.chunks(dim) {
            let s: f64 = r.iter().map(|&v| v as f64).sum();
            assert!((s - 1.0).abs() < 1e-5, "row sums to {s}");
        }
    }
}

#[test]
fn softmax_workgroup_sizes_agree() {
    let ctx = test_context();
    let mut rng = Rng::fresh("softmax wg");
    let (rows, dim) = (6, 301);
    let x = rng.vec_normal(rows * dim, 3.0);
    let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
    let want = softmax_cpu(&x, dim);
    for wg in [1, 64, 256] {
        let y = ctx.run("softmax wg", |st| softmax_wg(st, &xt, wg)).unwrap();
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
        assert!(e < 2e-6, "wg {wg}: rel L2 {e}");
    }
    assert!(ctx.run("bad", |st| softmax_wg(st, &xt, 3)).is_err());
}
