//! Regenerates `tests/data/tgs-tiny/` from the shared TGS tiny fixture (`../shared/fixtures/tgs-tiny/`, see its
//! README): the input image, the goldens the tests compare with, and the subset of the tiny weights they load.
//! Ignored by default (the shared folder is not part of the repo): `cargo test --test tgs_extract_fixtures --
//! --ignored`. Tensors are copied byte for byte under their original names.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tg_gpu::weights::{write_safetensors, SafeTensors, WriteTensor};

fn shared() -> PathBuf {
    std::env::var_os("TGS_TINY_FIXTURE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/tgs-tiny")
        })
}

fn subset(src: &Path, dst: &Path, keep: impl Fn(&str) -> bool) {
    let st = SafeTensors::open(src).unwrap();
    let mut names: Vec<String> = st
        .names()
        .filter(|n| keep(n))
        .map(|n| n.to_string())
        .collect();
    names.sort();
    let raws: Vec<_> = names.iter().map(|n| st.raw(n).unwrap()).collect();
    let tensors: Vec<WriteTensor> = names
        .iter()
        .zip(&raws)
        .map(|(n, r)| WriteTensor {
            name: n.clone(),
            dtype: r.dtype,
            shape: r.shape.clone(),
            data: Cow::Borrowed(r.data),
        })
        .collect();
    let mut meta = BTreeMap::new();
    meta.insert(
        "source".to_string(),
        format!(
            "subset of tgs-tiny/{}",
            src.file_name().unwrap().to_string_lossy()
        ),
    );
    write_safetensors(dst, &tensors, &meta).unwrap();
    eprintln!("{}: {} tensors", dst.display(), tensors.len());
}

#[test]
#[ignore]
fn extract_tgs_tiny_fixtures() {
    let src = shared();
    let dst = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tgs-tiny");
    std::fs::create_dir_all(&dst).unwrap();
    std::fs::copy(src.join("input.png"), dst.join("input.png")).unwrap();
    const GOLDENS: &[&str] = &[
        "input_rgba_252_u8",
        "image_normalized",
        "c2w_cond",
        "intrinsic_cond",
        "intrinsic_normed_cond",
        "cam_vec_pg",
        "cam_vec_main",
        "cam_emb_pg",
        "cam_emb_main",
        "dino_pg_pos_embed_interp",
        "dino_pg_tokens",
        "dino_main_pos_embed_interp",
        "dino_main_tokens",
        "points_coarse",
    ];
    subset(
        &src.join("goldens.safetensors"),
        &dst.join("goldens.safetensors"),
        |n| GOLDENS.contains(&n),
    );
    // Everything up to the coarse points and the main tokens: camera embedders, both tokenizers' modulations, the
    // main DINOv2 (image_tokenizer.*), the point tokens, Transformer1D and output layer. The SPD++ upsampler and the
    // unused mask tokens are left out to keep the repo small.
    subset(
        &src.join("tiny_tgs.safetensors"),
        &dst.join("tiny_tgs_coarse.safetensors"),
        |n| {
            [
                "camera_embedder.",
                "pointcloud_generator.",
                "image_tokenizer.",
            ]
            .iter()
            .any(|p| n.starts_with(p))
                && !n.starts_with("pointcloud_generator.pointcloud_upsampling.")
                && !n.ends_with("mask_token")
        },
    );
    subset(
        &src.join("tiny_dinov2_pg.safetensors"),
        &dst.join("tiny_dinov2_pg.safetensors"),
        |n| n != "embeddings.mask_token",
    );
}
