//! Softmax over the last dim: GPU vs the f64 CPU reference on fresh random inputs with large offsets (a naive
//! exp(x)/Σexp(x) overflows at |x| > 88), poisoned outputs, odd widths. Each case runs the adapter's pick, the tree
//! kernel and (widths in whole vec4, adapters with fixed-width subgroups) the subgroup kernel.
//!
//! Tolerance: rel L2 ≤ 2e-6 — one exp per element (a few ULP on lavapipe/GPUs for arguments ≤ ~30 after the max
//! shift) and an f32 tree sum over ≤ 2048 terms (≈ log2(n)·ε); the subgroup kernel's online sum rescales each
//! lane's partial sum once per vec4 (one more rounding and exp per 4 terms, a few ε).

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::ops::layernorm::{row_workgroup, RowKernel};
use tg_gpu::ops::softmax::{softmax, softmax_cpu, softmax_wg, softmax_with};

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
        (4, 64, 5.0),
        (2, 2048, 3.0),
        (3, 12, 30.0),
    ] {
        let off = rng.range(-300.0, 300.0);
        let x: Vec<f32> = rng
            .vec_normal(rows * dim, spread)
            .iter()
            .map(|v| v + off)
            .collect();
        let xt = ctx.upload_f32(&x, &[rows, dim]).unwrap();
        let want = softmax_cpu(&x, dim);
        let fits = dim % 4 == 0;
        let mut kernels = vec![
            None,
            Some(RowKernel::Tree {
                wg: row_workgroup(&ctx),
            }),
        ];
        let sg = RowKernel::subgroup_width(&ctx);
        if let (true, Some(wg)) = (fits, sg) {
            kernels.push(Some(RowKernel::Subgroup { wg }));
        }
        for kern in kernels {
            let y = ctx
                .run("softmax", |st| match kern {
                    None => softmax(st, &xt),
                    Some(k) => softmax_with(st, &xt, k),
                })
                .unwrap();
            let got = ctx.download_f32(&y).unwrap();
            let e = rel_l2(&got, &want);
            assert!(e < 2e-6, "{rows}×{dim} {kern:?}: rel L2 {e}");
            for r in got.chunks(dim) {
                let s: f64 = r.iter().map(|&v| v as f64).sum();
                assert!((s - 1.0).abs() < 1e-5, "{kern:?}: row sums to {s}");
            }
        }
        if let (false, Some(wg)) = (fits, sg) {
            let r = ctx.run("refuse", |st| {
                softmax_with(st, &xt, RowKernel::Subgroup { wg })
            });
            assert!(r.is_err(), "subgroup softmax accepted width {dim}");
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
