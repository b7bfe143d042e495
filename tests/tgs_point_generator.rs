//! The point generator (Transformer1D with self/cross attention and GEGLU → 2048×3) against the TGS tiny goldens:
//! golden `dino_pg_tokens` in, `points_coarse` out (README §9.1: floor 3.1e-7, suggested atol 2e-5), on the GPU and
//! on the CPU reference; plus a missing-weight error naming the tensor.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, rel_l2, test_context};
use tg_gpu::models::point_generator::PointGeneratorWeights;
use tg_gpu::weights::{SafeTensors, VarBuilder};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

#[test]
fn coarse_points_match_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = PointGeneratorWeights::load(&VarBuilder::new(&tgs).pp("pointcloud_generator")).unwrap();
    let c = w.backbone.cfg;
    assert_eq!(
        (
            w.points,
            c.channels,
            c.inner,
            c.heads,
            c.layers,
            c.cross_dim,
            c.ff
        ),
        (2048, 128, 128, 2, 2, 128, 512)
    );
    let tokens = g.get_f32("dino_pg_tokens", &[325, 128]).unwrap();
    let want = g.get_f32("points_coarse", &[2048, 3]).unwrap();
    let m = w.upload(&ctx).unwrap();
    let tt = ctx.upload_f32(&tokens, &[325, 128]).unwrap();
    let y = ctx.run("point generator", |st| m.forward(st, &tt)).unwrap();
    assert_eq!(y.shape, vec![2048, 3]);
    let gpu = ctx.download_f32(&y).unwrap();
    let cpu = w.forward_cpu(&tokens);
    let (eg, ec) = (max_abs(&gpu, &want), max_abs(&cpu, &want));
    eprintln!(
        "points: gpu max abs {eg}, cpu max abs {ec}, gpu-vs-cpu rel L2 {}",
        rel_l2(&gpu, &cpu)
    );
    assert!(eg < 2e-5, "gpu max abs {eg}");
    assert!(ec < 2e-5, "cpu max abs {ec}");
}

#[test]
fn missing_weights_are_named() {
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    // Loading under a wrong prefix names the first tensor it looked for.
    let e = PointGeneratorWeights::load(&VarBuilder::new(&tgs).pp("pointcloud_generatorX"))
        .err()
        .expect("must fail");
    assert!(
        e.to_string()
            .contains("pointcloud_generatorX.backbone.proj_in.weight"),
        "{e}"
    );
}
