//! Weights: memory-mapped safetensors files, a candle-style `VarBuilder` (prefixes, checkpoint names kept
//! verbatim, every shape checked at load), and an atomic safetensors writer used by `tg-gpu convert`.

pub mod pth;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::gpu::{Context, DType, Tensor};
use crate::{Error, Result};

pub use crate::io::dtype::{bf16_to_f32, f16_to_f32, widen_to_f32, WDType};

/// One tensor's metadata and bytes (borrowed from the mapping).
pub struct RawTensor<'a> {
    pub dtype: WDType,
    pub shape: Vec<usize>,
    pub data: &'a [u8],
}

impl RawTensor<'_> {
    /// Widen to f32 (f16/bf16/f64/ints converted exactly or rounded to nearest).
    pub fn to_f32(&self) -> Vec<f32> {
        widen_to_f32(self.dtype, self.data)
    }
}

/// Metadata key holding `{alias: stored name}` for tensors a checkpoint shared under several names (written by
/// `tg-gpu convert`, which stores shared data once).
pub const ALIASES_KEY: &str = "aliases";

/// A memory-mapped safetensors file.
pub struct SafeTensors {
    path: PathBuf,
    mmap: memmap2::Mmap,
    /// name → (dtype, shape, byte range in the mapping)
    index: BTreeMap<String, (WDType, Vec<usize>, std::ops::Range<usize>)>,
    /// alias → stored name (from the `aliases` metadata).
    aliases: BTreeMap<String, String>,
    pub metadata: BTreeMap<String, String>,
    /// Stored names whose data was read (`raw` / `get_f32`), so a test can prove a loader consumed every tensor.
    used: std::sync::Mutex<std::collections::BTreeSet<String>>,
}

impl SafeTensors {
    pub fn open(path: impl AsRef<Path>) -> Result<SafeTensors> {
        let path = path.as_ref().to_path_buf();
        let f = crate::io::input::open_input(&path, "weights file")?;
        // SAFETY: the file is opened read-only and not modified while mapped (weights are immutable inputs).
        let mmap = unsafe { memmap2::Mmap::map(f.file()) }
            .map_err(|e| Error::file(&path, format!("mmap: {e}")))?;
        let (hlen, meta) = safetensors::SafeTensors::read_metadata(&mmap)
            .map_err(|e| Error::file(&path, format!("not a valid safetensors file: {e}")))?;
        if let Some(dup) = duplicate_key(&mmap[8..8 + hlen]) {
            return Err(Error::Weight {
                file: path.display().to_string(),
                name: dup,
                msg: "appears more than once in the safetensors header (which one is meant is ambiguous)"
                    .into(),
            });
        }
        let base = 8 + hlen;
        let mut index = BTreeMap::new();
        for (name, info) in meta.tensors() {
            let dt = WDType::from_st(info.dtype).ok_or_else(|| Error::Weight {
                file: path.display().to_string(),
                name: name.clone(),
                msg: format!("unsupported dtype {:?}", info.dtype),
            })?;
            let (a, b) = info.data_offsets;
            index.insert(name.clone(), (dt, info.shape.clone(), base + a..base + b));
        }
        let metadata: BTreeMap<String, String> = meta
            .metadata()
            .clone()
            .map(|m| m.into_iter().collect())
            .unwrap_or_default();
        let mut aliases = BTreeMap::new();
        if let Some(js) = metadata.get(ALIASES_KEY) {
            let map: BTreeMap<String, String> = serde_json::from_str(js).map_err(|e| {
                Error::file(
                    &path,
                    format!("metadata `{ALIASES_KEY}` is not a name map: {e}"),
                )
            })?;
            for (a, c) in map {
                if !index.contains_key(&c) {
                    return Err(Error::Weight {
                        file: path.display().to_string(),
                        name: a,
                        msg: format!("alias of `{c}`, which the file does not hold"),
                    });
                }
                aliases.insert(a, c);
            }
        }
        Ok(SafeTensors {
            path,
            mmap,
            index,
            aliases,
            metadata,
            used: Default::default(),
        })
    }

    /// Stored names whose data has been read so far (an alias counts for the name that holds its data).
    pub fn used_names(&self) -> std::collections::BTreeSet<String> {
        self.used.lock().map(|u| u.clone()).unwrap_or_default()
    }

    /// Stored names nothing has read yet.
    pub fn unused_names(&self) -> Vec<String> {
        let used = self.used_names();
        self.index
            .keys()
            .filter(|n| !used.contains(*n))
            .cloned()
            .collect()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.index.keys().map(|s| s.as_str())
    }
    pub fn contains(&self, name: &str) -> bool {
        self.index.contains_key(name) || self.aliases.contains_key(name)
    }
    pub fn len(&self) -> usize {
        self.index.len()
    }
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    fn err(&self, name: &str, msg: impl Into<String>) -> Error {
        Error::Weight {
            file: self.path.display().to_string(),
            name: name.to_string(),
            msg: msg.into(),
        }
    }

    fn lookup(&self, name: &str) -> Result<(&str, RawTensor<'_>)> {
        let stored = self.aliases.get(name).map(|s| s.as_str()).unwrap_or(name);
        let (stored, (dt, shape, range)) = self
            .index
            .get_key_value(stored)
            .ok_or_else(|| self.err(name, "missing"))?;
        Ok((
            stored.as_str(),
            RawTensor {
                dtype: *dt,
                shape: shape.clone(),
                data: &self.mmap[range.clone()],
            },
        ))
    }

    pub fn raw(&self, name: &str) -> Result<RawTensor<'_>> {
        let (stored, raw) = self.lookup(name)?;
        if let Ok(mut u) = self.used.lock() {
            if !u.contains(stored) {
                u.insert(stored.to_string());
            }
        }
        Ok(raw)
    }

    /// A tensor's shape (does not count as reading it).
    pub fn shape(&self, name: &str) -> Result<Vec<usize>> {
        Ok(self.lookup(name)?.1.shape)
    }

    /// The tensor as f32, checking its shape against `expected`.
    pub fn get_f32(&self, name: &str, expected: &[usize]) -> Result<Vec<f32>> {
        let raw = self.raw(name)?;
        if raw.shape != expected {
            return Err(self.err(
                name,
                format!("expected shape {expected:?}, found {:?}", raw.shape),
            ));
        }
        Ok(raw.to_f32())
    }

    pub fn var_builder(&self) -> VarBuilder<'_> {
        VarBuilder::new(self)
    }
}

/// Prefix-scoped access to a weights file, like candle's VarBuilder: `vb.pp("encoder").pp("layer.0").get_f32("weight", ..)`
/// reads `encoder.layer.0.weight`.
#[derive(Clone)]
pub struct VarBuilder<'a> {
    st: &'a SafeTensors,
    prefix: String,
}

impl<'a> VarBuilder<'a> {
    pub fn new(st: &'a SafeTensors) -> VarBuilder<'a> {
        VarBuilder {
            st,
            prefix: String::new(),
        }
    }
    pub fn file(&self) -> &'a SafeTensors {
        self.st
    }
    pub fn pp(&self, p: impl std::fmt::Display) -> VarBuilder<'a> {
        let prefix = if self.prefix.is_empty() {
            p.to_string()
        } else {
            format!("{}.{}", self.prefix, p)
        };
        VarBuilder {
            st: self.st,
            prefix,
        }
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    pub fn name(&self, n: &str) -> String {
        if self.prefix.is_empty() {
            n.to_string()
        } else {
            format!("{}.{}", self.prefix, n)
        }
    }
    pub fn contains(&self, n: &str) -> bool {
        self.st.contains(&self.name(n))
    }
    pub fn shape(&self, n: &str) -> Result<Vec<usize>> {
        self.st.shape(&self.name(n))
    }
    pub fn get_f32(&self, n: &str, expected: &[usize]) -> Result<Vec<f32>> {
        self.st.get_f32(&self.name(n), expected)
    }
    /// Load and upload as a persistent GPU tensor.
    pub fn get_tensor(&self, ctx: &Context, n: &str, expected: &[usize]) -> Result<Tensor> {
        let v = self.get_f32(n, expected)?;
        ctx.upload(&v, expected, DType::F32)
    }
}

/// One tensor to write: name, dtype, shape, little-endian bytes.
pub struct WriteTensor<'a> {
    pub name: String,
    pub dtype: WDType,
    pub shape: Vec<usize>,
    pub data: std::borrow::Cow<'a, [u8]>,
}

/// Serialise tensors as a safetensors file image: u64 header length, JSON header (`__metadata__` first, then the
/// tensors in the given order, data offsets packed in that order) padded with spaces to a multiple of 8, then the
/// data in the same order. Deterministic: the same tensors and metadata give the same bytes.
pub fn safetensors_bytes(tensors: &[WriteTensor], metadata: &[(&str, String)]) -> Result<Vec<u8>> {
    let mut header = String::from("{");
    if !metadata.is_empty() {
        header.push_str("\"__metadata__\":{");
        for (i, (k, v)) in metadata.iter().enumerate() {
            if i > 0 {
                header.push(',');
            }
            header.push_str(&format!("{}:{}", json_str(k), json_str(v)));
        }
        header.push('}');
    }
    let mut off = 0usize;
    let mut seen = std::collections::HashSet::new();
    for (i, t) in tensors.iter().enumerate() {
        if !seen.insert(t.name.as_str()) {
            return Err(Error::input(format!("duplicate tensor name `{}`", t.name)));
        }
        let n: usize = t.shape.iter().product::<usize>() * t.dtype.size();
        if n != t.data.len() {
            return Err(Error::input(format!(
                "tensor `{}`: {} bytes for shape {:?} of {:?}",
                t.name,
                t.data.len(),
                t.shape,
                t.dtype
            )));
        }
        if i > 0 || !metadata.is_empty() {
            header.push(',');
        }
        let shape: Vec<String> = t.shape.iter().map(|d| d.to_string()).collect();
        header.push_str(&format!(
            "{}:{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            json_str(&t.name),
            t.dtype.safetensors_name(),
            shape.join(","),
            off,
            off + n
        ));
        off += n;
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut out = Vec::with_capacity(8 + header.len() + off);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for t in tensors {
        out.extend_from_slice(&t.data);
    }
    Ok(out)
}

/// Write a safetensors file (see `safetensors_bytes`; metadata in key order) through a temporary file and a
/// rename, so a failure never leaves a partial file under `path`.
pub fn write_safetensors(
    path: &Path,
    tensors: &[WriteTensor],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let meta: Vec<(&str, String)> = metadata
        .iter()
        .map(|(k, v)| (k.as_str(), v.clone()))
        .collect();
    let bytes = safetensors_bytes(tensors, &meta).map_err(|e| Error::file(path, e.to_string()))?;
    crate::outputs::write_atomic(path, &bytes)
}

fn json_str(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| format!("\"{s}\""))
}

/// The first top-level key that a safetensors JSON header repeats (a parsed map keeps only the last one, so the
/// header is scanned as a sequence of entries here). `None` when every name is unique or the JSON does not parse
/// (the safetensors parser has already accepted it by then).
fn duplicate_key(header: &[u8]) -> Option<String> {
    use serde::de::{Deserializer, IgnoredAny, MapAccess, Visitor};
    struct Scan;
    impl<'de> Visitor<'de> for Scan {
        type Value = Option<String>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a JSON object")
        }
        fn visit_map<A: MapAccess<'de>>(
            self,
            mut m: A,
        ) -> std::result::Result<Self::Value, A::Error> {
            let mut seen = std::collections::HashSet::new();
            let mut dup = None;
            while let Some(k) = m.next_key::<String>()? {
                m.next_value::<IgnoredAny>()?;
                if dup.is_none() && !seen.insert(k.clone()) {
                    dup = Some(k);
                }
            }
            Ok(dup)
        }
    }
    let mut de = serde_json::Deserializer::from_slice(header);
    de.deserialize_map(Scan).ok().flatten()
}
