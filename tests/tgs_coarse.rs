//! Reconstruction part 1 chained on the GPU in one stage, from the golden 252×252 RGBA input: camera vectors →
//! embedders → both DINOv2 tokenizers → point generator, against the goldens (nothing discrete on this path, so the
//! stage tolerances of README §9.1 hold chained: atol 1e-4 for tokens, 2e-5 for points); a repeated run allocates
//! nothing and gives the same bytes; the checkpoint's alias names for the modulations load the same model.

mod common;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{max_abs, test_context};
use tg_gpu::models::tgs::camera::CondCamera;
use tg_gpu::models::tgs::coarse::CoarseWeights;
use tg_gpu::models::tgs::image::{cond_from_rgba, COND_SIZE};
use tg_gpu::weights::{write_safetensors, SafeTensors, WriteTensor};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

#[test]
fn chained_coarse_reconstruction_matches_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = CoarseWeights::load(&tgs, &dino).unwrap();
    assert!(
        w.dino_main.is_some(),
        "the main tokenizer is in the checkpoint"
    );
    let main_pos = w
        .dino_main
        .as_ref()
        .unwrap()
        .pos_embed_interp(COND_SIZE)
        .unwrap();
    assert!(
        max_abs(
            &main_pos,
            &g.get_f32("dino_main_pos_embed_interp", &[325, 128])
                .unwrap()
        ) < 1e-4
    );
    let model = w.upload(&ctx, COND_SIZE).unwrap();
    let image = cond_from_rgba(g.raw("input_rgba_252_u8").unwrap().data, COND_SIZE).unwrap();
    let cam = CondCamera::default();
    let out = model.run(&ctx, &image, &cam).unwrap();
    let points = ctx.download_f32(&out.points).unwrap();
    let t_pg = ctx.download_f32(&out.tokens_pg).unwrap();
    let t_main = ctx.download_f32(out.tokens_main.as_ref().unwrap()).unwrap();
    let e_pg = max_abs(&t_pg, &g.get_f32("dino_pg_tokens", &[325, 128]).unwrap());
    let e_main = max_abs(
        &t_main,
        &g.get_f32("dino_main_tokens", &[325, 128]).unwrap(),
    );
    let e_pts = max_abs(&points, &g.get_f32("points_coarse", &[2048, 3]).unwrap());
    eprintln!("chained: T_pg {e_pg}, T_main {e_main}, points {e_pts}");
    assert!(
        e_pg < 1e-4 && e_main < 1e-4,
        "tokens max abs: pg {e_pg}, main {e_main}"
    );
    assert!(e_pts < 2e-5, "points max abs {e_pts}");
    // Steady state: the same run again allocates no buffer and reproduces the bytes.
    drop(out);
    let before = ctx.pool_allocations();
    let again = model.run(&ctx, &image, &cam).unwrap();
    assert_eq!(ctx.download_f32(&again.points).unwrap(), points);
    assert_eq!(
        ctx.pool_allocations(),
        before,
        "a repeated run created buffers"
    );
}

#[test]
fn modulation_alias_names_load_the_same_weights() {
    // The real checkpoint also names each main modulation `image_tokenizer.model.encoder.layer.{i}.norm{1,2}_
    // modulation.linear2.*` (shared storage); a file holding only those names must load identically.
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let rename = |n: &str| -> String {
        let Some(rest) = n.strip_prefix("image_tokenizer.modulations.") else {
            return n.to_string();
        };
        let (k, tail) = rest.split_once('.').unwrap();
        let k: usize = k.parse().unwrap();
        format!(
            "image_tokenizer.model.encoder.layer.{}.norm{}_modulation.{tail}",
            k / 2,
            k % 2 + 1
        )
    };
    let names: Vec<String> = tgs.names().map(|s| s.to_string()).collect();
    let raws: Vec<_> = names.iter().map(|n| tgs.raw(n).unwrap()).collect();
    let ts: Vec<WriteTensor> = names
        .iter()
        .zip(&raws)
        .map(|(n, r)| WriteTensor {
            name: rename(n),
            dtype: r.dtype,
            shape: r.shape.clone(),
            data: Cow::Borrowed(r.data),
        })
        .collect();
    let p = std::env::temp_dir().join(format!("tg-gpu-alias-{}.safetensors", std::process::id()));
    write_safetensors(&p, &ts, &BTreeMap::new()).unwrap();
    let aliased = SafeTensors::open(&p).unwrap();
    assert!(!aliased.contains("image_tokenizer.modulations.0.linear2.weight"));
    let a = CoarseWeights::load(&aliased, &dino).unwrap();
    let b = CoarseWeights::load(&tgs, &dino).unwrap();
    let (la, lb) = (&a.dino_main.unwrap().layers, &b.dino_main.unwrap().layers);
    for (x, y) in la.iter().zip(lb) {
        assert_eq!(x.mod1_w, y.mod1_w);
        assert_eq!(x.mod2_b, y.mod2_b);
    }
    std::fs::remove_file(&p).ok();
}
