//! Every name and full-size shape of the real TGS `state_dict` (`src/models/tgs/state_dict_keys.tsv`, 952 entries,
//! the spec's listing) loads through the model loaders with nothing missing, and every tensor that
//! is read counts: `SafeTensors::unused_names` lists what no loader consumed.
//!
//! The weights file is written with the real shapes but no data: the header is real and the payload is a sparse
//! hole (reads as zeros), so 1.16 GB of f32 costs no disk and no write time; only the loaders' host copies (the
//! largest, the main DINOv2 with its modulations, about 460 MB) are materialised, one loader at a time.
//!
//! Both alias spellings of the 48 shared modulation tensors are covered: once stored under the in-backbone names
//! (`image_tokenizer.model.encoder.layer.{i}.norm{1,2}_modulation.linear2.*`, what `tg-gpu convert` keeps when those
//! come first in the pickle) with `image_tokenizer.modulations.{k}.*` as aliases, once the other way round.
//!
//! The loader is the whole model's (`TgsWeights::load`); the test fails when anything is left unread apart from
//! the tensors the official inference never reads either (`UNUSED_BY_DESIGN`).

mod common;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use tg_gpu::models::camera_embedder::CameraEmbedderWeights;
use tg_gpu::models::tgs::model::TgsWeights;
use tg_gpu::weights::{SafeTensors, VarBuilder, ALIASES_KEY};

/// Stored but unused by the forward by design: DINOv2's `mask_token` buffer (masked-image pretraining only, spec
/// §11) and the SPD skip-transformers' BatchNorm running statistics and counters (the official inference runs BN in
/// training mode, with batch statistics, spec §5.5).
const UNUSED_BY_DESIGN: &[&str] = &[
    "embeddings.mask_token",
    "running_mean",
    "running_var",
    "num_batches_tracked",
];

fn by_design(n: &str) -> bool {
    UNUSED_BY_DESIGN.iter().any(|s| n.ends_with(s))
}

struct Entry {
    name: String,
    shape: Vec<usize>,
    dtype: &'static str,
}

fn tsv() -> Vec<Entry> {
    common::seeded::STATE_DICT_KEYS
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            assert_eq!(f.len(), 3, "{l}");
            let shape: Vec<usize> = serde_json::from_str(f[1]).unwrap();
            let dtype = match f[2] {
                "float32" => "F32",
                "int64" => "I64",
                d => panic!("dtype {d}"),
            };
            Entry {
                name: f[0].to_string(),
                shape,
                dtype,
            }
        })
        .collect()
}

/// Safetensors with the given tensors whose payload is a sparse hole (zeros).
fn write_sparse(path: &Path, tensors: &[&Entry], aliases: &BTreeMap<String, String>) {
    let mut header = serde_json::Map::new();
    if !aliases.is_empty() {
        let mut m = serde_json::Map::new();
        m.insert(
            ALIASES_KEY.into(),
            serde_json::Value::String(serde_json::to_string(aliases).unwrap()),
        );
        header.insert("__metadata__".into(), serde_json::Value::Object(m));
    }
    let mut off = 0usize;
    for t in tensors {
        let es = if t.dtype == "I64" { 8 } else { 4 };
        let n = t.shape.iter().product::<usize>() * es;
        header.insert(
            t.name.clone(),
            serde_json::json!({"dtype": t.dtype, "shape": t.shape, "data_offsets": [off, off + n]}),
        );
        off += n;
    }
    let mut h = serde_json::Value::Object(header).to_string();
    while !h.len().is_multiple_of(8) {
        h.push(' ');
    }
    let mut f = std::fs::File::create(path).unwrap();
    f.write_all(&(h.len() as u64).to_le_bytes()).unwrap();
    f.write_all(h.as_bytes()).unwrap();
    f.set_len((8 + h.len() + off) as u64).unwrap();
}

/// `image_tokenizer.model.encoder.layer.{i}.norm{w}_modulation.linear2.{p}` → `image_tokenizer.modulations.{k}...`.
fn alias_pair(name: &str) -> Option<String> {
    let rest = name.strip_prefix("image_tokenizer.model.encoder.layer.")?;
    let (i, rest) = rest.split_once('.')?;
    let (norm, param) = rest.split_once("_modulation.linear2.")?;
    let w: usize = norm.strip_prefix("norm")?.parse().ok()?;
    let k = 2 * i.parse::<usize>().ok()? + w - 1;
    Some(format!("image_tokenizer.modulations.{k}.linear2.{param}"))
}

/// The whole model's loader, as `reconstruct` calls it.
fn load_all(tgs: &SafeTensors, hf: &SafeTensors) {
    let w = TgsWeights::load(tgs, hf).unwrap();
    assert_eq!(w.coarse.dino_pg.cfg.layers, 12);
    assert_eq!(w.dense_points(), 16384);
}

fn check(tag: &str, store_backbone_spelling: bool) {
    let entries = tsv();
    assert_eq!(entries.len(), 952);
    let dir = std::env::temp_dir().join(format!("tg_gpu_rel_sd_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Each aliased pair is stored once, the other spelling mapped to it (as `tg-gpu convert` writes it).
    let mut aliases = BTreeMap::new();
    let mut stored = Vec::new();
    let mods: std::collections::HashSet<String> =
        entries.iter().filter_map(|e| alias_pair(&e.name)).collect();
    for e in &entries {
        match alias_pair(&e.name) {
            Some(m) if store_backbone_spelling => {
                aliases.insert(m, e.name.clone());
                stored.push(e);
            }
            Some(m) => {
                aliases.insert(e.name.clone(), m);
            }
            None if store_backbone_spelling && mods.contains(&e.name) => {}
            None => stored.push(e),
        }
    }
    assert_eq!(aliases.len(), 48);
    assert_eq!(stored.len(), 952 - 48);
    let tgs_path = dir.join("tgs_full.safetensors");
    write_sparse(&tgs_path, &stored, &aliases);
    // The point generator's DINOv2 comes from HF `dinov2-base`: the main backbone's names without the prefix and
    // without the modulation aliases (not in the state_dict, spec §11).
    let hf: Vec<Entry> = entries
        .iter()
        .filter(|e| alias_pair(&e.name).is_none())
        .filter_map(|e| {
            Some(Entry {
                name: e.name.strip_prefix("image_tokenizer.model.")?.to_string(),
                shape: e.shape.clone(),
                dtype: e.dtype,
            })
        })
        .collect();
    let hf_path = dir.join("dinov2_base.safetensors");
    write_sparse(&hf_path, &hf.iter().collect::<Vec<_>>(), &BTreeMap::new());

    let tgs = SafeTensors::open(&tgs_path).unwrap();
    let hfw = SafeTensors::open(&hf_path).unwrap();
    // Every tsv name resolves, under either spelling.
    for e in &entries {
        assert!(tgs.contains(&e.name), "{}", e.name);
        assert_eq!(tgs.shape(&e.name).unwrap(), e.shape, "{}", e.name);
    }
    load_all(&tgs, &hfw);
    let hf_unused: Vec<String> = hfw
        .unused_names()
        .into_iter()
        .filter(|n| !by_design(n))
        .collect();
    assert!(hf_unused.is_empty(), "HF DINOv2 unused: {hf_unused:?}");
    let unused: Vec<String> = tgs
        .unused_names()
        .into_iter()
        .filter(|n| !by_design(n))
        .collect();
    assert!(
        unused.is_empty(),
        "stored but no stage reads them: {unused:?}"
    );
    eprintln!(
        "{tag}: {} stored tensors, {} consumed, {} left for part-2 loaders",
        stored.len(),
        stored.len() - unused.len(),
        unused.len()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn full_state_dict_loads_in_backbone_spelling() {
    check("backbone", true);
}

#[test]
fn full_state_dict_loads_modulations_spelling() {
    check("mods", false);
}

#[test]
fn a_missing_name_is_named() {
    let entries = tsv();
    let dir = std::env::temp_dir().join(format!("tg_gpu_rel_sd_missing_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let kept: Vec<&Entry> = entries
        .iter()
        .filter(|e| e.name.starts_with("pointcloud_generator.camera_embedder."))
        .filter(|e| e.name != "pointcloud_generator.camera_embedder.layers.2.bias")
        .collect();
    let p = dir.join("partial.safetensors");
    write_sparse(&p, &kept, &BTreeMap::new());
    let st = SafeTensors::open(&p).unwrap();
    let e = CameraEmbedderWeights::load(
        &VarBuilder::new(&st).pp("pointcloud_generator.camera_embedder"),
    )
    .err()
    .expect("missing tensor is an error")
    .to_string();
    assert!(
        e.contains("pointcloud_generator.camera_embedder.layers.2.bias")
            && e.contains("partial.safetensors"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
