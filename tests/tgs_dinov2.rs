//! Camera embedders and the camera-modulated DINOv2 against the TGS tiny goldens (stage by stage from the golden
//! inputs, README §9.1 tolerances), one full-width block (768 wide, 12 heads, 325 tokens) GPU vs CPU on fresh
//! random weights, and the loader's errors for missing and mis-shaped tensors.

mod common;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{max_abs, rel_l2, test_context, Rng};
use tg_gpu::models::camera_embedder::CameraEmbedderWeights;
use tg_gpu::models::dinov2::{Dinov2Config, Dinov2Weights, LayerWeights, ModulationSource};
use tg_gpu::weights::{write_safetensors, SafeTensors, VarBuilder, WriteTensor};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

fn pg_dinov2(backbone: &SafeTensors, tgs: &SafeTensors) -> tg_gpu::Result<Dinov2Weights> {
    let mods = ModulationSource {
        mods: Some(VarBuilder::new(tgs).pp("pointcloud_generator.image_tokenizer.modulations")),
    };
    Dinov2Weights::load(&VarBuilder::new(backbone), &mods)
}

#[test]
fn camera_embedders_match_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    for (prefix, vec, emb) in [
        (
            "pointcloud_generator.camera_embedder",
            "cam_vec_pg",
            "cam_emb_pg",
        ),
        ("camera_embedder", "cam_vec_main", "cam_emb_main"),
    ] {
        let w = CameraEmbedderWeights::load(&VarBuilder::new(&tgs).pp(prefix)).unwrap();
        let v = g.get_f32(vec, &[25]).unwrap();
        let want = g.get_f32(emb, &[w.dim_out]).unwrap();
        let cpu = w.forward_cpu(&v);
        let m = w.upload(&ctx).unwrap();
        let vt = ctx.upload_f32(&v, &[1, 25]).unwrap();
        let y = ctx.run("cam emb", |st| m.forward(st, &vt)).unwrap();
        let gpu = ctx.download_f32(&y).unwrap();
        // README §9.1: f32 vs f64 floor 9e-8; sums of ≤ 128 products of O(1) values in f32 stay below 1e-5.
        assert!(
            max_abs(&cpu, &want) < 1e-5,
            "{prefix} cpu {}",
            max_abs(&cpu, &want)
        );
        assert!(
            max_abs(&gpu, &want) < 1e-5,
            "{prefix} gpu {}",
            max_abs(&gpu, &want)
        );
    }
}

#[test]
fn pg_dinov2_config_pos_embed_and_tokens_match_goldens() {
    let ctx = test_context();
    let backbone = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = pg_dinov2(&backbone, &tgs).unwrap();
    assert_eq!(
        w.cfg,
        Dinov2Config {
            hidden: 128,
            layers: 2,
            heads: 2,
            mlp: 512,
            pos_grid: 37,
            cond_dim: 128
        }
    );
    let d = w.cfg.hidden;
    // Position embedding (README §9.1 floor 7.7e-6; tolerance 1e-4).
    let pos = w.pos_embed_interp(252).unwrap();
    let e = max_abs(
        &pos,
        &g.get_f32("dino_pg_pos_embed_interp", &[325, d]).unwrap(),
    );
    assert!(e < 1e-4, "pos embed max abs {e}");
    // Tokens from the golden image and golden camera embedding (README: atol 1e-4 for DINOv2 tokens).
    let image = g.get_f32("image_normalized", &[3, 252, 252]).unwrap();
    let cond = g.get_f32("cam_emb_pg", &[128]).unwrap();
    let want = g.get_f32("dino_pg_tokens", &[325, d]).unwrap();
    let cpu = w.forward_cpu(&image, 252, &cond).unwrap();
    assert!(
        max_abs(&cpu, &want) < 1e-4,
        "cpu tokens max abs {}",
        max_abs(&cpu, &want)
    );
    let m = w.upload(&ctx, 252).unwrap();
    let it = ctx.upload_f32(&image, &[1, 3, 252, 252]).unwrap();
    let ct = ctx.upload_f32(&cond, &[1, 128]).unwrap();
    let y = ctx.run("dinov2 pg", |st| m.forward(st, &it, &ct)).unwrap();
    assert_eq!(y.shape, vec![325, d]);
    let gpu = ctx.download_f32(&y).unwrap();
    let e = max_abs(&gpu, &want);
    eprintln!(
        "dinov2 pg tokens: gpu max abs {e}, cpu max abs {}",
        max_abs(&cpu, &want)
    );
    assert!(e < 1e-4, "gpu tokens max abs {e}");
}

#[test]
fn full_width_block_gpu_matches_cpu() {
    // dinov2-base width: 768, 12 heads, MLP 3072, 325 tokens, 768-wide condition.
    // Tolerance rel L2 ≤ 5e-5: two LayerNorms, sums of 768 and 3072 f32 products (√k·ε ≈ 7e-6 each), attention
    // (≤ 2e-5, see kernels_attention) and the LayerScale folded into the output weights (one extra rounding).
    let ctx = test_context();
    let mut rng = Rng::fresh("dinov2 block 768");
    let (d, m, c, n) = (768, 3072, 768, 325);
    let cfg = Dinov2Config {
        hidden: d,
        layers: 1,
        heads: 12,
        mlp: m,
        pos_grid: 18,
        cond_dim: c,
    };
    let w = Dinov2Weights {
        cfg,
        patch_w: rng.vec_normal(d * 3 * 14 * 14, 0.05),
        patch_b: rng.vec_normal(d, 0.1),
        cls: rng.vec_normal(d, 0.5),
        pos: rng.vec_normal((1 + 18 * 18) * d, 0.5),
        layers: vec![LayerWeights::seeded(&cfg, &mut rng)],
        ln_w: vec![1.0; d],
        ln_b: vec![0.0; d],
    };
    let x = rng.vec_normal(n * d, 1.0);
    let cond = rng.vec_normal(c, 1.0);
    let mods = w.modulations_cpu(&cond);
    let want = w.block_cpu(0, &x, &mods[0], &mods[1]);
    let g = w.upload(&ctx, 252).unwrap();
    let xt = ctx.upload_f32(&x, &[n, d]).unwrap();
    let ct = ctx.upload_f32(&cond, &[1, c]).unwrap();
    let (y, m1) = ctx
        .run("block", |st| {
            let mods = g.modulations(st, &ct)?;
            Ok((
                g.block(st, 0, &xt, &mods[0].0, &mods[0].1)?,
                mods[0].0.clone(),
            ))
        })
        .unwrap();
    let e_mod = rel_l2(&ctx.download_f32(&m1).unwrap(), &mods[0]);
    assert!(e_mod < 1e-5, "modulation rel L2 {e_mod}");
    let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
    eprintln!("full-width block rel L2 {e}");
    assert!(e < 5e-5, "block rel L2 {e}");
}

/// Copy of `src` with `drop` removed and `reshape` given a wrong shape (one fewer row of its last dim... kept simple:
/// flattened), written to a temp file.
fn doctored(src: &SafeTensors, drop: Option<&str>, flatten: Option<&str>, tag: &str) -> PathBuf {
    let names: Vec<String> = src
        .names()
        .map(|s| s.to_string())
        .filter(|n| Some(n.as_str()) != drop)
        .collect();
    let raws: Vec<_> = names.iter().map(|n| src.raw(n).unwrap()).collect();
    let ts: Vec<WriteTensor> = names
        .iter()
        .zip(&raws)
        .map(|(n, r)| {
            let shape = if Some(n.as_str()) == flatten {
                vec![r.shape.iter().product()]
            } else {
                r.shape.clone()
            };
            WriteTensor {
                name: n.clone(),
                dtype: r.dtype,
                shape,
                data: Cow::Borrowed(r.data),
            }
        })
        .collect();
    let p = std::env::temp_dir().join(format!(
        "tg-gpu-dino-{}-{tag}.safetensors",
        std::process::id()
    ));
    write_safetensors(&p, &ts, &BTreeMap::new()).unwrap();
    p
}

#[test]
fn loader_names_missing_and_misshaped_tensors() {
    let backbone = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let p = doctored(
        &backbone,
        Some("encoder.layer.1.mlp.fc2.bias"),
        None,
        "missing",
    );
    let e = pg_dinov2(&SafeTensors::open(&p).unwrap(), &tgs)
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        e.contains("encoder.layer.1.mlp.fc2.bias") && e.contains("missing"),
        "{e}"
    );
    std::fs::remove_file(&p).ok();
    let p = doctored(
        &backbone,
        None,
        Some("encoder.layer.0.attention.attention.key.weight"),
        "shape",
    );
    let e = pg_dinov2(&SafeTensors::open(&p).unwrap(), &tgs)
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        e.contains("encoder.layer.0.attention.attention.key.weight") && e.contains("[128, 128]"),
        "{e}"
    );
    std::fs::remove_file(&p).ok();
    // Modulations missing under both names.
    let p = doctored(
        &tgs,
        Some("pointcloud_generator.image_tokenizer.modulations.3.linear2.weight"),
        None,
        "mod",
    );
    let e = pg_dinov2(&backbone, &SafeTensors::open(&p).unwrap())
        .err()
        .expect("must fail")
        .to_string();
    assert!(
        e.contains("modulations.3.linear2.weight") && e.contains("norm2_modulation"),
        "{e}"
    );
    std::fs::remove_file(&p).ok();
}
