//! PyTorch checkpoints (`.pth` / `.ckpt`, the zip format torch has written since 1.6) read without Python or torch,
//! and a generic converter to safetensors.
//!
//! A checkpoint is a zip archive `<prefix>/data.pkl` (a pickle) plus one raw little-endian storage per tensor under
//! `<prefix>/data/<key>`. The pickle is interpreted by a **restricted unpickler**: it knows a fixed list of opcodes and
//! a fixed list of globals (`collections.OrderedDict`, torch's tensor-rebuild functions, the storage classes and —
//! only when asked for, for `.npy` object arrays — numpy's array reconstruction). No global is ever "called" beyond
//! building the plain data it stands for, so a pickle can never run code. Any other global is either refused with an
//! error naming it (`.npy` object arrays) or, for checkpoints (`UnpickleOptions::placeholders`), becomes an inert
//! placeholder: a Lightning checkpoint also pickles `hyper_parameters` and callbacks (OmegaConf `DictConfig`,
//! Lightning's `AttributeDict`, `typing.Any`, `collections.defaultdict`, ...), and REDUCE / NEWOBJ / BUILD / SETITEMS
//! on such a placeholder only yield another placeholder that records the class name and nothing else. Tensors are
//! taken from the weights root alone (`state_dict`, or the top level without one), and a placeholder met while walking
//! that tree is an error naming the global, so an `os.system` `__reduce__` is never run and never silently dropped
//! from the weights. The unpickler itself is `io::pickle`, shared with `io::npy`'s object arrays.
//!
//! Objects live in an arena (`Pickle::objs`) and the stack and memo hold indices into it, so pickle's shared-reference
//! semantics (memoize an empty dict, fill it later) hold exactly.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use crate::io::pickle::*;
use crate::{Error, Result};

/// One tensor of a checkpoint, materialised contiguous (row-major, little-endian).
#[derive(Clone, Debug)]
pub struct PthTensor {
    pub name: String,
    pub dtype: PtDType,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

/// A loaded checkpoint: its pickle and every storage of the zip, read into memory at `open` (keyed by name).
pub struct Checkpoint {
    pub path: PathBuf,
    pub pickle: Pickle,
    /// Zip prefix (`archive` in torch's default layout).
    pub prefix: String,
    pub version: Option<String>,
    storages: HashMap<String, Vec<u8>>,
}

impl Checkpoint {
    pub fn open(path: &Path) -> Result<Checkpoint> {
        let bytes =
            crate::io::input::read_input(path, "checkpoint", crate::io::input::caps::CHECKPOINT)?;
        Checkpoint::from_bytes(&bytes, path)
    }

    /// Parse a checkpoint held in memory; `path` is only used in error messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Checkpoint> {
        let fe = |m: String| Error::file(path, m);
        let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| {
            fe(format!(
                "not a PyTorch zip checkpoint (legacy non-zip .pth is not supported): {e}"
            ))
        })?;
        let names: Vec<String> = zip.file_names().map(|s| s.to_string()).collect();
        let pkl = names
            .iter()
            .find(|n| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
            .or_else(|| names.iter().find(|n| n.as_str() == "data.pkl"))
            .cloned()
            .ok_or_else(|| fe("zip has no `<prefix>/data.pkl`: not a PyTorch checkpoint".into()))?;
        let prefix = pkl
            .trim_end_matches("data.pkl")
            .trim_end_matches('/')
            .to_string();
        // Every member is inflated through `read_zip_member`: never past the size its header declares, nor past
        // `max` (the storages: the bytes the pickle's tensors name), so a zip bomb is an error, not gigabytes.
        let mut read = |name: &str, max: u64| -> Result<Vec<u8>> {
            let f = zip
                .by_name(name)
                .map_err(|e| fe(format!("zip entry `{name}`: {e}")))?;
            crate::io::input::read_zip_member(f, path, name, max)
        };
        let data_pkl = read(&pkl, crate::io::input::caps::ZIP_MEMBER)?;
        let version_name = if prefix.is_empty() {
            "version".to_string()
        } else {
            format!("{prefix}/version")
        };
        let version = if names.contains(&version_name) {
            Some(
                String::from_utf8_lossy(&read(&version_name, 1 << 10)?)
                    .trim()
                    .to_string(),
            )
        } else {
            None
        };
        let what = format!("{}:{}", path.display(), pkl);
        let opts = UnpickleOptions {
            allow_numpy: false,
            placeholders: true,
        };
        let pickle = Pickle::load(&data_pkl, &what, opts)?;
        let data_prefix = if prefix.is_empty() {
            "data/".to_string()
        } else {
            format!("{prefix}/data/")
        };
        // The bytes each storage the pickle names needs; a member no storage names is never inflated.
        let mut need: HashMap<&str, u64> = HashMap::new();
        for o in &pickle.objs {
            if let Obj::Storage { dtype, key, numel } = o {
                let n = (*numel as u64).saturating_mul(dtype.size() as u64);
                let e = need.entry(key.as_str()).or_insert(0);
                *e = (*e).max(n);
            }
        }
        let mut storages = HashMap::new();
        for n in &names {
            if let Some(key) = n.strip_prefix(&data_prefix) {
                if let Some(&max) = need.get(key) {
                    storages.insert(key.to_string(), read(n, max)?);
                }
            }
        }
        Ok(Checkpoint {
            path: path.to_path_buf(),
            pickle,
            prefix,
            version,
            storages,
        })
    }

    /// The object holding the weights: `checkpoint[key]` when `key` is given, else `state_dict` when the top level
    /// has it (training checkpoints wrap the weights with the optimizer), else the top level itself.
    pub fn weights_root(&self, key: Option<&str>) -> Result<usize> {
        let root = self.pickle.root;
        match key {
            Some(k) => self.pickle.dict_get(root, k).ok_or_else(|| {
                Error::file(&self.path, format!("checkpoint has no top-level key `{k}`"))
            }),
            None => Ok(self.pickle.dict_get(root, "state_dict").unwrap_or(root)),
        }
    }

    /// As `tensors`, but a name that views exactly the same storage bytes as an earlier one (same storage, offset,
    /// shape and stride: PyTorch's shared parameters, e.g. TGS's aliased modulation layers) is stored once; the
    /// second list maps each such alias to the name that holds the data.
    pub fn tensors_dedup(&self, root: usize) -> Result<(Vec<PthTensor>, Vec<Alias>)> {
        let refs = self.pickle.tensors(root, &self.path)?;
        if refs.is_empty() {
            return Err(Error::file(
                &self.path,
                "checkpoint holds no tensors under the chosen key",
            ));
        }
        let mut seen: std::collections::HashMap<(String, usize, Vec<usize>, Vec<usize>), String> =
            std::collections::HashMap::new();
        let mut out = Vec::new();
        let mut aliases = Vec::new();
        for (name, t) in refs {
            let key = (
                t.storage_key.clone(),
                t.offset,
                t.shape.clone(),
                t.stride.clone(),
            );
            if let Some(first) = seen.get(&key) {
                aliases.push((name, first.clone()));
                continue;
            }
            seen.insert(key, name.clone());
            out.push(self.materialise(name, &t)?);
        }
        Ok((out, aliases))
    }

    /// Materialise the tensors under `root` (see `weights_root`), contiguous, in checkpoint order.
    pub fn tensors(&self, root: usize) -> Result<Vec<PthTensor>> {
        let refs = self.pickle.tensors(root, &self.path)?;
        if refs.is_empty() {
            return Err(Error::file(
                &self.path,
                "checkpoint holds no tensors under the chosen key",
            ));
        }
        refs.into_iter()
            .map(|(name, t)| self.materialise(name, &t))
            .collect()
    }

    fn materialise(&self, name: String, t: &TensorRef) -> Result<PthTensor> {
        let st = self
            .storages
            .get(&t.storage_key)
            .ok_or_else(|| Error::Weight {
                file: self.path.display().to_string(),
                name: name.clone(),
                msg: format!("storage `{}` is missing from the zip", t.storage_key),
            })?;
        let es = t.dtype.size();
        let werr = |msg: String| Error::Weight {
            file: self.path.display().to_string(),
            name: name.clone(),
            msg,
        };
        // Sizes come from the file: checked, and the view must fit the storage before anything is reserved.
        let n = t
            .shape
            .iter()
            .try_fold(1usize, |a, &s| a.checked_mul(s))
            .and_then(|n| n.checked_mul(es).map(|b| (n, b)));
        let (n, nbytes) = n.ok_or_else(|| werr(format!("shape {:?} overflows", t.shape)))?;
        if nbytes > st.len() && n > 0 {
            return Err(werr(format!(
                "shape {:?} needs {nbytes} bytes, storage `{}` has {}",
                t.shape,
                t.storage_key,
                st.len()
            )));
        }
        let mut data = Vec::with_capacity(nbytes);
        let need = |idx: usize| -> Result<()> {
            if idx
                .checked_add(1)
                .and_then(|i| i.checked_mul(es))
                .is_none_or(|e| e > st.len())
            {
                return Err(Error::Weight {
                    file: self.path.display().to_string(),
                    name: name.clone(),
                    msg: format!(
                        "storage `{}` has {} bytes, the tensor reads element {idx}",
                        t.storage_key,
                        st.len()
                    ),
                });
            }
            Ok(())
        };
        if n > 0 {
            let mut idx = vec![0usize; t.shape.len()];
            for _ in 0..n {
                // Cannot overflow: the unpickler checked offset + Σ (shape−1)·stride.
                let off = t.offset + idx.iter().zip(&t.stride).map(|(i, s)| i * s).sum::<usize>();
                need(off)?;
                data.extend_from_slice(&st[off * es..(off + 1) * es]);
                for d in (0..idx.len()).rev() {
                    idx[d] += 1;
                    if idx[d] < t.shape[d] {
                        break;
                    }
                    idx[d] = 0;
                }
            }
        }
        Ok(PthTensor {
            name,
            dtype: t.dtype,
            shape: t.shape.clone(),
            data,
        })
    }
}

/// Serialise checkpoint tensors as a safetensors file image (the crate's one writer, `weights::safetensors_bytes`).
pub fn safetensors_bytes(tensors: &[PthTensor], metadata: &[(&str, String)]) -> Result<Vec<u8>> {
    let views: Vec<crate::weights::WriteTensor> = tensors
        .iter()
        .map(|t| crate::weights::WriteTensor {
            name: t.name.clone(),
            dtype: t.dtype,
            shape: t.shape.clone(),
            data: std::borrow::Cow::Borrowed(&t.data),
        })
        .collect();
    crate::weights::safetensors_bytes(&views, metadata)
}

pub use crate::weights::ALIASES_KEY;

/// Summary of a conversion.
#[derive(Debug)]
pub struct ConvertReport {
    pub tensors: usize,
    pub bytes: usize,
    pub source_key: String,
}

/// `tg-gpu convert`: read a PyTorch checkpoint and write its weights as safetensors. `key` picks the top-level entry
/// (default: `state_dict` when present, so a training checkpoint's optimizer state is left out).
pub fn convert_pth(input: &Path, output: &Path, key: Option<&str>) -> Result<ConvertReport> {
    // Before reading anything: the output must be writable and must not be the input (`convert x.pth x.pth`).
    let mut plan = crate::outputs::OutputPlan::new();
    plan.input(input).output("OUTPUT", output);
    if !input.exists() {
        return Err(Error::file(input, "does not exist"));
    }
    plan.check()?;
    let ck = Checkpoint::open(input)?;
    let root = ck.weights_root(key)?;
    let source_key = match key {
        Some(k) => k.to_string(),
        None if root != ck.pickle.root => "state_dict".to_string(),
        None => String::new(),
    };
    let (tensors, aliases) = ck.tensors_dedup(root)?;
    let source = input
        .file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut meta = vec![
        ("format", "pt".to_string()),
        ("source", source),
        ("source_key", source_key.clone()),
        ("torch_zip_version", ck.version.clone().unwrap_or_default()),
    ];
    if !aliases.is_empty() {
        // `SafeTensors` resolves these names, so either spelling of a shared parameter loads.
        let map: std::collections::BTreeMap<String, String> = aliases.into_iter().collect();
        let js = serde_json::to_string(&map)
            .map_err(|e| Error::file(output, format!("cannot serialise the alias table: {e}")))?;
        meta.push((ALIASES_KEY, js));
    }
    let bytes = safetensors_bytes(&tensors, &meta)?;
    plan.put(output, &bytes)?;
    plan.commit()?;
    Ok(ConvertReport {
        tensors: tensors.len(),
        bytes: bytes.len(),
        source_key,
    })
}
