//! A full-size TGS checkpoint with seeded random values, under every name and shape the official module has
//! (`state_dict_keys.tsv`, the spec's list of the 952 `state_dict` entries of `model_lvis_rel.ckpt`, both alias
//! spellings of the main tokenizer's modulations included), plus the point generator's `facebook/dinov2-base`
//! backbone under Hugging Face names. It feeds `tg-gpu bench reconstruct` (the real checkpoint is 1 GB and not
//! shipped).
//!
//! Values are drawn so that activations stay O(1) through the whole network: linear and conv weights uniform
//! ±1/√fan_in (PyTorch's default), norms near identity, small modulations, and the zero-initialised heads of the
//! official code (point layer, Gaussian heads) given the biases the fixture's calibration used (fixture README §6).

use tg_gpu::weights::{safetensors_bytes, WDType, WriteTensor};
use tg_gpu::Result;

/// The spec's `state_dict` listing: `name \t [shape] \t dtype` per line.
pub const STATE_DICT_KEYS: &str = include_str!("state_dict_keys.tsv");

/// Prefix under which the main tokenizer's backbone sits in the checkpoint; the point generator's frozen backbone
/// has the same names without it (spec §3.4, §11).
const MAIN_BACKBONE: &str = "image_tokenizer.model.";

/// One entry of the listing.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyEntry {
    pub name: String,
    pub shape: Vec<usize>,
    pub int64: bool,
}

/// The parsed listing.
pub fn state_dict_keys() -> Vec<KeyEntry> {
    STATE_DICT_KEYS
        .lines()
        .filter(|l| !l.trim().is_empty())
        .filter_map(|l| {
            let mut f = l.split('\t');
            let name = f.next()?.to_string();
            let shape = f
                .next()?
                .trim_matches(|c| c == '[' || c == ']')
                .split(',')
                .filter(|s| !s.trim().is_empty())
                .map(|s| s.trim().parse().ok())
                .collect::<Option<Vec<usize>>>()?;
            let int64 = f.next()?.trim() == "int64";
            Some(KeyEntry { name, shape, int64 })
        })
        .collect()
}

/// Names that alias another tensor in the official module (the main DINOv2's `norm{1,2}_modulation`, which share
/// storage with `image_tokenizer.modulations.{2i,2i+1}`): the stored name for each.
pub fn alias_of(name: &str) -> Option<String> {
    let rest = name.strip_prefix("image_tokenizer.model.encoder.layer.")?;
    let (layer, tail) = rest.split_once('.')?;
    let i: usize = layer.parse().ok()?;
    let (which, param) = tail.split_once("_modulation.")?;
    let k = match which {
        "norm1" => 2 * i,
        "norm2" => 2 * i + 1,
        _ => return None,
    };
    Some(format!("image_tokenizer.modulations.{k}.{param}"))
}

/// splitmix64: a fast stream for a billion values.
struct Stream(u64);

impl Stream {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [−1, 1).
    fn sym(&mut self) -> f32 {
        ((self.next() >> 40) as f32 / (1u64 << 23) as f32) - 1.0
    }
}

/// The values of one tensor, by the role its name gives it.
fn values(e: &KeyEntry, rng: &mut Stream) -> Vec<f32> {
    let n: usize = e.shape.iter().product();
    let name = e.name.as_str();
    let last = name.rsplit('.').next().unwrap_or("");
    let fill = |v: f32| vec![v; n];
    let mut uni = |scale: f32, offset: f32| -> Vec<f32> {
        (0..n).map(|_| offset + scale * rng.sym()).collect()
    };
    if name.ends_with("running_var") {
        return fill(1.0);
    }
    if name.ends_with("running_mean") || name.ends_with("mask_token") {
        return fill(0.0);
    }
    let is_norm = name.contains("norm") || name.contains("layernorm") || name.contains("_mlp.1.");
    if e.shape.len() == 1 && is_norm && !name.contains("modulation") {
        return if last == "weight" {
            uni(0.1, 1.0)
        } else {
            uni(0.05, 0.0)
        };
    }
    if name.ends_with("lambda1") {
        return uni(0.5, 1.0);
    }
    if name.contains("modulations") || name.contains("_modulation") {
        return uni(0.02, 0.0);
    }
    if name.ends_with("cls_token") || name.ends_with("position_embeddings") {
        return uni(0.5, 0.0);
    }
    if name.ends_with("pcl_embeddings.weight") {
        return uni(1.0, 0.0);
    }
    if name == "tokenizer.embeddings" {
        return uni(0.1, 0.0);
    }
    // The official code zero-initialises these heads; trained values keep the outputs in range. Biases as the
    // fixture's calibration targets: small Gaussians, mid opacity, identity rotation.
    if let Some(head) = name.strip_prefix("renderer.gs_net.out_layers.") {
        let (idx, param) = head.split_once('.').unwrap_or(("", ""));
        if param == "bias" {
            return match idx {
                "1" => fill(-4.0),
                "2" => (0..n).map(|i| if i == 0 { 1.0 } else { 0.0 }).collect(),
                "3" => fill(-1.0),
                _ => fill(0.0),
            };
        }
        return uni(0.02, 0.0);
    }
    if name.starts_with("pointcloud_generator.post_processor.point_layer") {
        return uni(0.01, 0.0);
    }
    // Linear / conv: PyTorch's default ±1/√fan_in (ConvTranspose stores [in, out, k…]: fan_in = out·k).
    let fan_in = if e.shape.len() >= 2 {
        e.shape[1..].iter().product::<usize>()
    } else {
        e.shape.first().copied().unwrap_or(1)
    };
    uni(1.0 / (fan_in.max(1) as f32).sqrt(), 0.0)
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    bytemuck::cast_slice(v).to_vec()
}

/// The seeded checkpoint and dinov2-base files as safetensors images: `(tgs, dinov2)`. The alias names are kept
/// out of the file and listed in its `aliases` metadata, as `tg-gpu convert` stores a real checkpoint.
pub fn seeded_checkpoint(seed: u64) -> Result<(Vec<u8>, Vec<u8>)> {
    let keys = state_dict_keys();
    let mut rng = Stream(seed);
    let mut tgs = Vec::new();
    let mut dino = Vec::new();
    let mut aliases = std::collections::BTreeMap::new();
    for e in &keys {
        if let Some(stored) = alias_of(&e.name) {
            aliases.insert(e.name.clone(), stored);
            continue;
        }
        if e.int64 {
            tgs.push(WriteTensor {
                name: e.name.clone(),
                dtype: WDType::I64,
                shape: e.shape.clone(),
                data: vec![0u8; 8 * e.shape.iter().product::<usize>()].into(),
            });
            continue;
        }
        tgs.push(WriteTensor {
            name: e.name.clone(),
            dtype: WDType::F32,
            shape: e.shape.clone(),
            data: f32_bytes(&values(e, &mut rng)).into(),
        });
        if let Some(hf) = e.name.strip_prefix(MAIN_BACKBONE) {
            dino.push(WriteTensor {
                name: hf.to_string(),
                dtype: WDType::F32,
                shape: e.shape.clone(),
                data: f32_bytes(&values(e, &mut rng)).into(),
            });
        }
    }
    let aliases = serde_json::to_string(&aliases).map_err(|e| {
        tg_gpu::Error::input(format!(
            "seeded checkpoint: cannot serialise the alias table: {e}"
        ))
    })?;
    let tgs = safetensors_bytes(
        &tgs,
        &[
            ("aliases", aliases),
            (
                "source",
                format!("tg-gpu seeded full-size TGS, seed {seed}"),
            ),
        ],
    )?;
    let dino = safetensors_bytes(
        &dino,
        &[("source", format!("tg-gpu seeded dinov2-base, seed {seed}"))],
    )?;
    Ok((tgs, dino))
}
