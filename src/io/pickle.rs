//! The **restricted unpickler** shared by PyTorch checkpoints (`weights::pth`) and `.npy` object arrays
//! (`io::npy`, e.g. the dicts inside the cgn-pytorch `.npz` scenes). It knows a fixed list of opcodes and a fixed
//! list of globals (`collections.OrderedDict`, torch's tensor-rebuild functions, the storage classes and — only when
//! asked for, for `.npy` object arrays — numpy's array reconstruction). No global is ever "called" beyond building
//! the plain data it stands for, so a pickle can never run code. Any other global is either refused with an error
//! naming it (`.npy` object arrays) or, for checkpoints (`UnpickleOptions::placeholders`), becomes an inert
//! placeholder that records the class name and nothing else (see `weights::pth` for how tensors are then taken).
//!
//! Objects live in an arena (`Pickle::objs`) and the stack and memo hold indices into it, so pickle's shared-reference
//! semantics (memoize an empty dict, fill it later) hold exactly.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Element type of a tensor or array read from a pickle: the crate's one weight dtype.
pub use crate::io::dtype::WDType as PtDType;

impl PtDType {
    fn from_storage_class(name: &str) -> Option<PtDType> {
        Some(match name {
            "DoubleStorage" => PtDType::F64,
            "FloatStorage" => PtDType::F32,
            "HalfStorage" => PtDType::F16,
            "BFloat16Storage" => PtDType::BF16,
            "LongStorage" => PtDType::I64,
            "IntStorage" => PtDType::I32,
            "ShortStorage" => PtDType::I16,
            "CharStorage" => PtDType::I8,
            "ByteStorage" => PtDType::U8,
            "BoolStorage" => PtDType::Bool,
            _ => return None,
        })
    }
    /// numpy dtype string without byte order (`f4`, `i8`, `b1`, `u1` ...).
    pub fn from_numpy(code: &str) -> Option<PtDType> {
        Some(match code {
            "f8" => PtDType::F64,
            "f4" => PtDType::F32,
            "f2" => PtDType::F16,
            "i8" => PtDType::I64,
            "i4" => PtDType::I32,
            "i2" => PtDType::I16,
            "i1" => PtDType::I8,
            "u1" => PtDType::U8,
            "b1" => PtDType::Bool,
            _ => return None,
        })
    }
}

/// A global the unpickler accepts. Everything else is refused.
#[derive(Clone, Debug, PartialEq)]
pub enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    Storage(PtDType),
    NpReconstruct,
    NpNdarray,
    NpDtype,
    /// Not on the allow-list: with `placeholders` an inert value that is never called (REDUCE / NEWOBJ on it give an
    /// `Obj::Opaque`), otherwise the unpickler stops with an error naming it.
    Refused(String),
}

/// (alias, name that holds the data) for a parameter shared under several names.
pub type Alias = (String, String);

/// A tensor as the pickle describes it: a view into a storage.
#[derive(Clone, Debug)]
pub struct TensorRef {
    pub storage_key: String,
    pub dtype: PtDType,
    pub offset: usize,
    pub shape: Vec<usize>,
    pub stride: Vec<usize>,
}

/// A numpy array rebuilt from `_reconstruct` + `BUILD`.
#[derive(Clone, Debug)]
pub struct NdArray {
    pub dtype: PtDType,
    pub shape: Vec<usize>,
    pub fortran: bool,
    pub data: Vec<u8>,
}

/// One unpickled object.
#[derive(Clone, Debug)]
pub enum Obj {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<usize>),
    List(Vec<usize>),
    /// Insertion-ordered (OrderedDict and plain dicts both keep order since Python 3.7).
    Dict(Vec<(usize, usize)>),
    Global(Global),
    Storage {
        dtype: PtDType,
        key: String,
        numel: usize,
    },
    Tensor(TensorRef),
    NdArray(NdArray),
    /// numpy dtype object: (code, little-endian?)
    NpDtype(String, bool),
    /// Inert stand-in for an instance of an off-allow-list class (`module.name`): nothing was called to make it and
    /// its state, items and arguments were discarded.
    Opaque(String),
}

/// Options of the unpickler.
#[derive(Clone, Copy, Debug, Default)]
pub struct UnpickleOptions {
    /// Accept numpy's `_reconstruct`, `ndarray`, `dtype` (for `.npy` object arrays). Off for checkpoints.
    pub allow_numpy: bool,
    /// Unknown globals become inert placeholders instead of an error (checkpoints: see the module doc).
    pub placeholders: bool,
}

/// Deepest nesting of dicts the tensor walk follows (state_dicts are one or two levels deep; a self-referential
/// memo would otherwise recurse forever).
const MAX_TREE_DEPTH: usize = 64;

/// The result of unpickling: the arena and the index of the root object.
#[derive(Debug)]
pub struct Pickle {
    pub objs: Vec<Obj>,
    pub root: usize,
}

const MARK: usize = usize::MAX;

fn perr(what: &str, msg: impl Into<String>) -> Error {
    Error::file(PathBuf::from(what), msg.into())
}

fn resolve_global(module: &str, name: &str, opts: UnpickleOptions) -> Global {
    match (module, name) {
        ("collections", "OrderedDict") => Global::OrderedDict,
        ("torch._utils", "_rebuild_tensor_v2") => Global::RebuildTensorV2,
        ("torch._utils", "_rebuild_parameter") => Global::RebuildParameter,
        ("torch", s) if PtDType::from_storage_class(s).is_some() => {
            Global::Storage(PtDType::from_storage_class(s).unwrap_or(PtDType::F32))
        }
        ("numpy.core.multiarray", "_reconstruct") | ("numpy._core.multiarray", "_reconstruct")
            if opts.allow_numpy =>
        {
            Global::NpReconstruct
        }
        ("numpy", "ndarray") if opts.allow_numpy => Global::NpNdarray,
        ("numpy", "dtype") if opts.allow_numpy => Global::NpDtype,
        _ => Global::Refused(format!("{module}.{name}")),
    }
}

impl Pickle {
    /// Interpret `data` (the bytes of a pickle). `what` names the source in errors.
    pub fn load(data: &[u8], what: &str, opts: UnpickleOptions) -> Result<Pickle> {
        let mut m = Machine {
            d: data,
            pos: 0,
            objs: Vec::new(),
            stack: Vec::new(),
            memo: HashMap::new(),
            what,
            opts,
        };
        let root = m.run()?;
        Ok(Pickle { objs: m.objs, root })
    }

    pub fn get(&self, i: usize) -> &Obj {
        &self.objs[i]
    }

    /// Look a string key up in a dict object.
    pub fn dict_get(&self, dict: usize, key: &str) -> Option<usize> {
        match &self.objs[dict] {
            Obj::Dict(items) => items
                .iter()
                .find(|(k, _)| matches!(&self.objs[*k], Obj::Str(s) if s == key))
                .map(|(_, v)| *v),
            _ => None,
        }
    }

    pub fn as_str(&self, i: usize) -> Option<&str> {
        match &self.objs[i] {
            Obj::Str(s) => Some(s),
            _ => None,
        }
    }

    /// Every tensor reachable through nested dicts from `root`, with dotted names, in insertion order. `what` names
    /// the source in errors: a dict that contains itself, nesting deeper than `MAX_TREE_DEPTH`, or a placeholder for
    /// an off-allow-list global inside the tree (e.g. a `__reduce__` to `os.system` among the weights) is refused.
    pub fn tensors(&self, root: usize, what: &Path) -> Result<Vec<(String, TensorRef)>> {
        let mut out = Vec::new();
        let mut path = Vec::new();
        self.collect(root, "", &mut path, &mut out, what)?;
        Ok(out)
    }

    fn collect(
        &self,
        i: usize,
        prefix: &str,
        path: &mut Vec<usize>,
        out: &mut Vec<(String, TensorRef)>,
        what: &Path,
    ) -> Result<()> {
        let at = || {
            if prefix.is_empty() {
                "the weights root".to_string()
            } else {
                format!("`{prefix}`")
            }
        };
        match &self.objs[i] {
            Obj::Tensor(t) => out.push((prefix.to_string(), t.clone())),
            Obj::Dict(items) => {
                if path.contains(&i) {
                    return Err(Error::file(
                        what,
                        format!("{} contains itself (a self-referential pickle memo)", at()),
                    ));
                }
                if path.len() >= MAX_TREE_DEPTH {
                    return Err(Error::file(
                        what,
                        format!("{} is nested more than {MAX_TREE_DEPTH} dicts deep", at()),
                    ));
                }
                path.push(i);
                for (k, v) in items {
                    let key = match &self.objs[*k] {
                        Obj::Str(s) => s.clone(),
                        Obj::Int(n) => n.to_string(),
                        _ => continue,
                    };
                    let name = if prefix.is_empty() {
                        key
                    } else {
                        format!("{prefix}.{key}")
                    };
                    self.collect(*v, &name, path, out, what)?;
                }
                path.pop();
            }
            Obj::Opaque(g) | Obj::Global(Global::Refused(g)) => {
                return Err(Error::file(
                    what,
                    format!(
                        "{} among the weights is an object of `{g}`, which is not on the restricted unpickler's \
                         allow-list (nothing was run); pick the weights with --key"
                    , at()),
                ))
            }
            _ => {}
        }
        Ok(())
    }
}

struct Machine<'a> {
    d: &'a [u8],
    pos: usize,
    objs: Vec<Obj>,
    stack: Vec<usize>,
    memo: HashMap<u64, usize>,
    what: &'a str,
    opts: UnpickleOptions,
}

impl<'a> Machine<'a> {
    fn err(&self, msg: impl Into<String>) -> Error {
        perr(
            self.what,
            format!("pickle at byte {}: {}", self.pos, msg.into()),
        )
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if n > self.d.len() - self.pos {
            return Err(self.err(format!("truncated: need {n} more bytes")));
        }
        let s = &self.d[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn line(&mut self) -> Result<String> {
        let start = self.pos;
        while self.pos < self.d.len() && self.d[self.pos] != b'\n' {
            self.pos += 1;
        }
        if self.pos >= self.d.len() {
            return Err(self.err("truncated: unterminated text line"));
        }
        let s = String::from_utf8(self.d[start..self.pos].to_vec())
            .map_err(|_| self.err("non-UTF-8 text"))?;
        self.pos += 1;
        Ok(s)
    }
    fn push(&mut self, o: Obj) {
        self.objs.push(o);
        self.stack.push(self.objs.len() - 1);
    }
    fn pop(&mut self) -> Result<usize> {
        match self.stack.pop() {
            Some(MARK) | None => Err(self.err("stack underflow")),
            Some(i) => Ok(i),
        }
    }
    fn top(&self) -> Result<usize> {
        match self.stack.last() {
            Some(&MARK) | None => Err(self.err("stack underflow")),
            Some(&i) => Ok(i),
        }
    }
    fn pop_mark(&mut self) -> Result<Vec<usize>> {
        let m = self
            .stack
            .iter()
            .rposition(|&i| i == MARK)
            .ok_or_else(|| self.err("MARK not found"))?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items)
    }
    fn memo_put(&mut self, k: u64) -> Result<()> {
        let t = self.top()?;
        self.memo.insert(k, t);
        Ok(())
    }
    fn memo_get(&mut self, k: u64) -> Result<()> {
        let i = *self
            .memo
            .get(&k)
            .ok_or_else(|| self.err(format!("memo key {k} missing")))?;
        self.stack.push(i);
        Ok(())
    }
    fn int_of(&self, i: usize) -> Result<i64> {
        match &self.objs[i] {
            Obj::Int(v) => Ok(*v),
            Obj::Bool(b) => Ok(*b as i64),
            o => Err(self.err(format!("expected an int, found {}", kind(o)))),
        }
    }
    fn usize_tuple(&self, i: usize) -> Result<Vec<usize>> {
        match &self.objs[i] {
            Obj::Tuple(v) | Obj::List(v) => v
                .iter()
                .map(|&j| {
                    let x = self.int_of(j)?;
                    usize::try_from(x).map_err(|_| self.err(format!("negative size {x}")))
                })
                .collect(),
            o => Err(self.err(format!("expected a tuple of ints, found {}", kind(o)))),
        }
    }
    fn dict_insert(&mut self, d: usize, k: usize, v: usize) -> Result<()> {
        // Replace an existing string/int key so OrderedDict semantics hold.
        let same = |objs: &Vec<Obj>, a: usize, b: usize| match (&objs[a], &objs[b]) {
            (Obj::Str(x), Obj::Str(y)) => x == y,
            (Obj::Int(x), Obj::Int(y)) => x == y,
            _ => false,
        };
        let existing = match &self.objs[d] {
            // A dict subclass we do not build (AttributeDict, defaultdict): its items are dropped with it.
            Obj::Opaque(_) => return Ok(()),
            Obj::Dict(items) => items.iter().position(|(kk, _)| same(&self.objs, *kk, k)),
            o => return Err(self.err(format!("SETITEM on {}", kind(o)))),
        };
        if let Obj::Dict(items) = &mut self.objs[d] {
            match existing {
                Some(p) => items[p].1 = v,
                None => items.push((k, v)),
            }
        }
        Ok(())
    }

    fn reduce(&mut self, f: usize, args: usize) -> Result<Obj> {
        let g = match &self.objs[f] {
            // Calling a placeholder (or an instance of one) builds another placeholder; nothing runs.
            Obj::Global(Global::Refused(n)) | Obj::Opaque(n) if self.opts.placeholders => {
                return Ok(Obj::Opaque(n.clone()))
            }
            Obj::Global(g) => g.clone(),
            o => {
                return Err(self.err(format!(
                    "REDUCE on a {} (only known globals can be called)",
                    kind(o)
                )))
            }
        };
        let a = match &self.objs[args] {
            Obj::Tuple(v) => v.clone(),
            o => {
                return Err(self.err(format!(
                    "REDUCE arguments must be a tuple, found {}",
                    kind(o)
                )))
            }
        };
        match g {
            Global::OrderedDict => Ok(Obj::Dict(Vec::new())),
            Global::RebuildTensorV2 => {
                if a.len() < 4 {
                    return Err(
                        self.err("_rebuild_tensor_v2 needs (storage, offset, size, stride, ...)")
                    );
                }
                let (dtype, key, numel) = match &self.objs[a[0]] {
                    Obj::Storage { dtype, key, numel } => (*dtype, key.clone(), *numel),
                    o => {
                        return Err(self.err(format!(
                            "_rebuild_tensor_v2: first argument is a {}",
                            kind(o)
                        )))
                    }
                };
                let offset = self.int_of(a[1])?;
                let offset =
                    usize::try_from(offset).map_err(|_| self.err("negative storage offset"))?;
                let shape = self.usize_tuple(a[2])?;
                let stride = self.usize_tuple(a[3])?;
                if shape.len() != stride.len() {
                    return Err(self.err("tensor size and stride have different ranks"));
                }
                // Highest element index the view touches must lie inside the storage.
                if shape.iter().all(|&s| s > 0) {
                    // Checked: sizes and strides come from the file.
                    let last = shape
                        .iter()
                        .zip(&stride)
                        .try_fold(offset, |acc, (s, st)| {
                            (s - 1).checked_mul(*st)?.checked_add(acc)
                        })
                        .ok_or_else(|| {
                            self.err(format!("tensor view of storage `{key}` overflows"))
                        })?;
                    if last >= numel {
                        return Err(self.err(format!(
                            "tensor view reaches element {last} of storage `{key}` with {numel} elements"
                        )));
                    }
                }
                Ok(Obj::Tensor(TensorRef {
                    storage_key: key,
                    dtype,
                    offset,
                    shape,
                    stride,
                }))
            }
            Global::RebuildParameter => match a.first().map(|&i| &self.objs[i]) {
                Some(Obj::Tensor(t)) => Ok(Obj::Tensor(t.clone())),
                _ => Err(self.err("_rebuild_parameter: first argument is not a tensor")),
            },
            Global::NpReconstruct => Ok(Obj::NdArray(NdArray {
                dtype: PtDType::U8,
                shape: vec![0],
                fortran: false,
                data: Vec::new(),
            })),
            Global::NpDtype => {
                let code = a.first().and_then(|&i| match &self.objs[i] {
                    Obj::Str(s) => Some(s.clone()),
                    _ => None,
                });
                let code = code.ok_or_else(|| self.err("numpy.dtype without a type code"))?;
                Ok(Obj::NpDtype(code, true))
            }
            Global::Storage(_) | Global::NpNdarray => {
                Err(self.err("storage classes / ndarray are not callable here"))
            }
            Global::Refused(n) => Err(self.err(format!("refused global `{n}`"))),
        }
    }

    fn build(&mut self, target: usize, state: usize) -> Result<()> {
        match self.objs[target].clone() {
            Obj::NdArray(_) => {
                // state = (version, shape, dtype, is_fortran, raw bytes)
                let st = match &self.objs[state] {
                    Obj::Tuple(v) if v.len() == 5 => v.clone(),
                    _ => return Err(self.err("ndarray state is not a 5-tuple")),
                };
                let shape = self.usize_tuple(st[1])?;
                let (code, little) = match &self.objs[st[2]] {
                    Obj::NpDtype(c, l) => (c.clone(), *l),
                    o => return Err(self.err(format!("ndarray dtype is a {}", kind(o)))),
                };
                if code.starts_with('O') {
                    // Object array: its payload is a list of the objects themselves; keep that list.
                    let payload = self.objs[st[4]].clone();
                    self.objs[target] = payload;
                    return Ok(());
                }
                let dtype = PtDType::from_numpy(&code).ok_or_else(|| {
                    self.err(format!(
                        "unsupported numpy dtype `{code}` (object arrays of objects?)"
                    ))
                })?;
                if !little && dtype.size() > 1 {
                    return Err(self.err("big-endian numpy arrays are not supported"));
                }
                let fortran = matches!(self.objs[st[3]], Obj::Bool(true));
                let data = match &self.objs[st[4]] {
                    Obj::Bytes(b) => b.clone(),
                    Obj::Str(s) => s.as_bytes().to_vec(),
                    o => return Err(self.err(format!("ndarray data is a {}", kind(o)))),
                };
                let n: usize = shape.iter().product();
                if data.len() != n * dtype.size() {
                    return Err(self.err(format!(
                        "ndarray data has {} bytes, shape {:?} of {} needs {}",
                        data.len(),
                        shape,
                        code,
                        n * dtype.size()
                    )));
                }
                self.objs[target] = Obj::NdArray(NdArray {
                    dtype,
                    shape,
                    fortran,
                    data,
                });
                Ok(())
            }
            Obj::NpDtype(code, _) => {
                // state = (3, '<' | '>' | '|' | '=', ...)
                let little = match &self.objs[state] {
                    Obj::Tuple(v) if v.len() > 1 => {
                        !matches!(&self.objs[v[1]], Obj::Str(s) if s == ">")
                    }
                    _ => true,
                };
                self.objs[target] = Obj::NpDtype(code, little);
                Ok(())
            }
            Obj::Dict(_) | Obj::Tensor(_) | Obj::Opaque(_) => {
                // torch sets `_metadata` on OrderedDicts and may attach tensor attributes: nothing inference needs.
                // A placeholder's state (`__setstate__` would run code) is dropped unread.
                Ok(())
            }
            o => Err(self.err(format!("BUILD on a {}", kind(&o)))),
        }
    }

    fn persistent_load(&mut self, pid: usize) -> Result<Obj> {
        // ('storage', StorageClass, key, location, numel)
        let t = match &self.objs[pid] {
            Obj::Tuple(v) if v.len() == 5 => v.clone(),
            _ => {
                return Err(self
                    .err("persistent id is not a ('storage', class, key, location, numel) tuple"))
            }
        };
        if !matches!(&self.objs[t[0]], Obj::Str(s) if s == "storage") {
            return Err(self.err("persistent id kind is not 'storage'"));
        }
        let dtype = match &self.objs[t[1]] {
            Obj::Global(Global::Storage(d)) => *d,
            o => return Err(self.err(format!("persistent id storage type is a {}", kind(o)))),
        };
        let key = match &self.objs[t[2]] {
            Obj::Str(s) => s.clone(),
            Obj::Int(i) => i.to_string(),
            _ => return Err(self.err("persistent id key is not a string")),
        };
        let numel = self.int_of(t[4])?;
        let numel = usize::try_from(numel).map_err(|_| self.err("negative storage size"))?;
        Ok(Obj::Storage { dtype, key, numel })
    }

    fn run(&mut self) -> Result<usize> {
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return Err(self.err(format!("pickle protocol {p} is not supported")));
                    }
                }
                0x95 => {
                    self.u64()?; // FRAME length: frames are just a framing hint
                }
                b'.' => return self.pop(),
                b'(' => self.stack.push(MARK),
                b'}' => self.push(Obj::Dict(Vec::new())),
                b']' => self.push(Obj::List(Vec::new())),
                b')' => self.push(Obj::Tuple(Vec::new())),
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n || self.stack[self.stack.len() - n..].contains(&MARK) {
                        return Err(self.err("stack underflow in TUPLEn"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push(Obj::Tuple(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    match &mut self.objs[l] {
                        Obj::List(items) => items.push(v),
                        Obj::Opaque(_) => {}
                        _ => return Err(self.err("APPEND on a non-list")),
                    }
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    match &mut self.objs[l] {
                        Obj::List(v) => v.extend(items),
                        Obj::Opaque(_) => {}
                        _ => return Err(self.err("APPENDS on a non-list")),
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    self.dict_insert(d, k, v)?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    if items.len() % 2 != 0 {
                        return Err(self.err("SETITEMS with an odd number of items"));
                    }
                    let d = self.top()?;
                    for kv in items.chunks(2) {
                        self.dict_insert(d, kv[0], kv[1])?;
                    }
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()? as u64;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()? as u64;
                    self.memo_get(k)?;
                }
                // Every binary integer opcode: BININT (4 bytes, signed), BININT1 / BININT2 (1 / 2 bytes, unsigned),
                // LONG1 / LONG4 (a length, then that many bytes of two's complement), through `le_int`.
                b'J' | b'K' | b'M' | 0x8a | 0x8b => {
                    let (name, n, signed) = match op {
                        b'J' => ("BININT", 4, true),
                        b'K' => ("BININT1", 1, false),
                        b'M' => ("BININT2", 2, false),
                        0x8a => ("LONG1", self.u8()? as usize, true),
                        _ => ("LONG4", self.u32()? as usize, true),
                    };
                    let b = self.take(n)?;
                    let v = le_int(b, signed)
                        .ok_or_else(|| self.err(format!("{name} integer wider than 64 bits")))?;
                    self.push(Obj::Int(v));
                }
                // Protocol 0's text integers: INT (`I`, with `01` / `00` for True / False) and LONG (`L`, a trailing
                // `L`), through `text_int`.
                b'I' | b'L' => {
                    let line = self.line()?;
                    let o = match (op, line.as_str()) {
                        (b'I', "01") => Obj::Bool(true),
                        (b'I', "00") => Obj::Bool(false),
                        _ => Obj::Int(text_int(&line).ok_or_else(|| {
                            self.err(format!("bad or over-64-bit text integer `{line}`"))
                        })?),
                    };
                    self.push(o);
                }

                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Obj::Float(f64::from_be_bytes(a)));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32()? as usize,
                        0x8c => self.u8()? as usize,
                        _ => self.u64()? as usize,
                    };
                    let b = self.take(n)?;
                    let s = String::from_utf8(b.to_vec())
                        .map_err(|_| self.err("invalid UTF-8 string"))?;
                    self.push(Obj::Str(s));
                }
                b'B' | b'C' | 0x8e => {
                    let n = match op {
                        b'B' => self.u32()? as usize,
                        b'C' => self.u8()? as usize,
                        _ => self.u64()? as usize,
                    };
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Bytes(b));
                }
                b'N' => self.push(Obj::None),
                0x88 => self.push(Obj::Bool(true)),
                0x89 => self.push(Obj::Bool(false)),
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = resolve_global(&module, &name, self.opts);
                    if let Global::Refused(n) = &g {
                        if !self.opts.placeholders {
                            return Err(self.err(format!(
                                "refused global `{n}`: not on the unpickler's allow-list"
                            )));
                        }
                    }
                    self.push(Obj::Global(g));
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (m, n) = match (&self.objs[module], &self.objs[name]) {
                        (Obj::Str(m), Obj::Str(n)) => (m.clone(), n.clone()),
                        _ => return Err(self.err("STACK_GLOBAL needs two strings")),
                    };
                    let g = resolve_global(&m, &n, self.opts);
                    if let Global::Refused(n) = &g {
                        if !self.opts.placeholders {
                            return Err(self.err(format!(
                                "refused global `{n}`: not on the unpickler's allow-list"
                            )));
                        }
                    }
                    self.push(Obj::Global(g));
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let o = self.reduce(f, args)?;
                    self.push(o);
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?;
                    self.build(target, state)?;
                }
                0x81 | 0x92 => {
                    // NEWOBJ cls args / NEWOBJ_EX cls args kwargs: `cls.__new__`, only for placeholders and
                    // OrderedDict (a dict subclass pickled by protocol 2 this way).
                    if op == 0x92 {
                        self.pop()?;
                    }
                    let _args = self.pop()?;
                    let cls = self.pop()?;
                    let o = match &self.objs[cls] {
                        Obj::Global(Global::OrderedDict) => Obj::Dict(Vec::new()),
                        Obj::Global(Global::Refused(n)) | Obj::Opaque(n)
                            if self.opts.placeholders =>
                        {
                            Obj::Opaque(n.clone())
                        }
                        o => {
                            return Err(self.err(format!(
                                "NEWOBJ on a {} (only placeholders and OrderedDict)",
                                kind(o)
                            )))
                        }
                    };
                    self.push(o);
                }
                0x8f => self.push(Obj::List(Vec::new())), // EMPTY_SET: kept as a list
                0x90 => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    match &mut self.objs[l] {
                        Obj::List(v) => v.extend(items),
                        Obj::Opaque(_) => {}
                        _ => return Err(self.err("ADDITEMS on a non-set")),
                    }
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    self.push(Obj::List(items));
                }
                b'2' => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Obj::List(items));
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    if items.len() % 2 != 0 {
                        return Err(self.err("DICT with an odd number of items"));
                    }
                    let d = self.objs.len();
                    self.push(Obj::Dict(Vec::new()));
                    for kv in items.chunks(2) {
                        self.dict_insert(d, kv[0], kv[1])?;
                    }
                }
                b'T' | b'U' => {
                    // Python 2 byte strings: kept as bytes.
                    let n = if op == b'T' {
                        self.u32()? as usize
                    } else {
                        self.u8()? as usize
                    };
                    let b = self.take(n)?.to_vec();
                    self.push(Obj::Bytes(b));
                }

                b'Q' => {
                    let pid = self.pop()?;
                    let o = self.persistent_load(pid)?;
                    self.push(o);
                }
                b'0' => {
                    self.pop()?;
                }
                other => {
                    return Err(self.err(format!(
                        "opcode 0x{other:02x} is not supported by the restricted unpickler"
                    )))
                }
            }
        }
    }
}

/// The one little-endian integer decoder of the unpickler: `b` as two's complement (`signed`) or unsigned; `None`
/// when the value does not fit an i64.
fn le_int(b: &[u8], signed: bool) -> Option<i64> {
    let neg = signed && b.last().is_some_and(|&x| x & 0x80 != 0);
    // Bytes above the eighth must be pure sign extension.
    let ext = if neg { 0xFF } else { 0x00 };
    if b.len() > 8 && b[8..].iter().any(|&x| x != ext) {
        return None;
    }
    let mut a = [ext; 8];
    let k = b.len().min(8);
    a[..k].copy_from_slice(&b[..k]);
    let v = i64::from_le_bytes(a);
    // A value that needed all 64 bits unsigned (or its sign bit only through the ninth byte) does not fit.
    if (v < 0) != neg {
        return None;
    }
    Some(v)
}

/// Decimal text of protocol 0's INT / LONG (an optional trailing `L`), as an i64.
fn text_int(s: &str) -> Option<i64> {
    s.strip_suffix('L').unwrap_or(s).parse::<i64>().ok()
}

fn kind(o: &Obj) -> &'static str {
    match o {
        Obj::None => "None",
        Obj::Bool(_) => "bool",
        Obj::Int(_) => "int",
        Obj::Float(_) => "float",
        Obj::Str(_) => "str",
        Obj::Bytes(_) => "bytes",
        Obj::Tuple(_) => "tuple",
        Obj::List(_) => "list",
        Obj::Dict(_) => "dict",
        Obj::Global(_) => "global",
        Obj::Storage { .. } => "storage",
        Obj::Tensor(_) => "tensor",
        Obj::NdArray(_) => "ndarray",
        Obj::NpDtype(..) => "dtype",
        Obj::Opaque(_) => "placeholder object",
    }
}
