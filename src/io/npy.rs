//! NumPy `.npy` arrays (read and write, format versions 1–3) and `.npz` members (read, through the zip crate).
//!
//! Numeric arrays of the common little-endian dtypes are supported (`f4 f8 f2 i1 i2 i4 i8 u1 b1`, plus `u2` and `u4`
//! which are widened on read). Object arrays (`|O`, e.g. the ground-truth dict inside the cgn-pytorch scenes) are
//! decoded with the restricted unpickler of `io::pickle` with numpy's reconstruction globals allowed and nothing
//! else. Writes are atomic (temp file + rename).

use std::path::Path;

use crate::io::dtype::{bf16_to_f32, f16_to_f32};
use crate::io::pickle::{NdArray, Obj, Pickle, PtDType, UnpickleOptions};
use crate::outputs::write_atomic;
use crate::{Error, Result};

/// A numeric array: dtype, shape (C order) and little-endian bytes.
#[derive(Clone, Debug)]
pub struct Array {
    pub dtype: PtDType,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

/// The content of one `.npy`: a numeric array or an unpickled object array.
pub enum Npy {
    Array(Array),
    Object(Pickle),
}

impl Array {
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// All elements as f64 (exact for every supported dtype except i64 beyond 2^53).
    pub fn to_f64(&self) -> Vec<f64> {
        let es = self.dtype.size();
        self.data
            .chunks_exact(es)
            .map(|c| match self.dtype {
                PtDType::F64 => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
                PtDType::F32 => f32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64,
                PtDType::F16 => f16_to_f32(u16::from_le_bytes([c[0], c[1]])) as f64,
                PtDType::BF16 => bf16_to_f32(u16::from_le_bytes([c[0], c[1]])) as f64,
                PtDType::I64 => i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64,
                PtDType::I32 => i32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64,
                PtDType::I16 => i16::from_le_bytes([c[0], c[1]]) as f64,
                PtDType::I8 => c[0] as i8 as f64,
                PtDType::U8 | PtDType::Bool => c[0] as f64,
            })
            .collect()
    }

    pub fn to_f32(&self) -> Vec<f32> {
        if self.dtype == PtDType::F32 {
            return self
                .data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
        }
        self.to_f64().into_iter().map(|v| v as f32).collect()
    }

    pub fn to_i64(&self) -> Vec<i64> {
        if self.dtype == PtDType::I64 {
            return self
                .data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect();
        }
        self.to_f64().into_iter().map(|v| v as i64).collect()
    }

    pub fn from_ndarray(a: &NdArray) -> Result<Array> {
        if a.fortran && a.shape.iter().filter(|&&s| s > 1).count() > 1 {
            return Err(Error::input(
                "Fortran-ordered numpy arrays are not supported",
            ));
        }
        Ok(Array {
            dtype: a.dtype,
            shape: a.shape.clone(),
            data: a.data.clone(),
        })
    }
}

/// Parse the Python-literal header dict of a `.npy`.
fn parse_header(h: &str, what: &Path) -> Result<(String, bool, Vec<usize>)> {
    let fe = |m: &str| Error::file(what, format!("bad .npy header ({m}): {h}"));
    let find =
        |key: &str| -> Option<usize> { h.find(&format!("'{key}'")).map(|p| p + key.len() + 2) };
    let descr = {
        let p = find("descr").ok_or_else(|| fe("no descr"))?;
        let rest = &h[p..];
        let q1 = rest.find('\'').ok_or_else(|| fe("descr not a string"))?;
        let q2 = rest[q1 + 1..]
            .find('\'')
            .ok_or_else(|| fe("descr not a string"))?;
        rest[q1 + 1..q1 + 1 + q2].to_string()
    };
    let fortran = {
        let p = find("fortran_order").ok_or_else(|| fe("no fortran_order"))?;
        h[p..].trim_start_matches([':', ' ']).starts_with("True")
    };
    let shape = {
        let p = find("shape").ok_or_else(|| fe("no shape"))?;
        let rest = &h[p..];
        let a = rest.find('(').ok_or_else(|| fe("shape not a tuple"))?;
        let b = rest[a..].find(')').ok_or_else(|| fe("shape not a tuple"))? + a;
        rest[a + 1..b]
            .split(',')
            .map(|s| s.trim())
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.trim_end_matches('L')
                    .parse::<usize>()
                    .map_err(|_| fe("shape entry is not an integer"))
            })
            .collect::<Result<Vec<usize>>>()?
    };
    // `split_at(1)` below needs an ASCII byte-order character and a type code.
    if descr.len() < 2 || !descr.is_ascii() {
        return Err(fe("descr is not a dtype string"));
    }
    Ok((descr, fortran, shape))
}

/// The magic, version and header dict of a `.npy` (the first bytes of it suffice): the offset of the data and the
/// parsed header.
fn parse_layout(bytes: &[u8], what: &Path) -> Result<(usize, String, bool, Vec<usize>)> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(Error::file(
            what,
            "not a .npy file (missing \\x93NUMPY magic)",
        ));
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(Error::file(what, "truncated .npy header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(Error::file(
                what,
                format!("unsupported .npy format version {v}"),
            ))
        }
    };
    if hlen > MAX_HEADER {
        return Err(Error::file(
            what,
            format!("the .npy header claims {hlen} bytes, over the {MAX_HEADER}-byte limit"),
        ));
    }
    if bytes.len() < start + hlen {
        return Err(Error::file(what, "truncated .npy header"));
    }
    let header = std::str::from_utf8(&bytes[start..start + hlen])
        .map_err(|_| Error::file(what, "non-UTF-8 .npy header"))?;
    let (descr, fortran, shape) = parse_header(header, what)?;
    Ok((start + hlen, descr, fortran, shape))
}

/// Longest `.npy` header accepted (numpy itself writes well under 1 KiB).
const MAX_HEADER: usize = 1 << 20;

/// Total bytes a `.npy` needs according to its header (`None` for an object array, whose size only the pickle
/// knows), from the first bytes of the file.
pub fn npy_extent(head: &[u8], what: &Path) -> Result<Option<u64>> {
    let (start, descr, _, shape) = parse_layout(head, what)?;
    if descr == "|O" {
        return Ok(None);
    }
    let code = &descr[1..];
    let es = match code {
        "u2" => 2,
        "u4" => 4,
        _ => PtDType::from_numpy(code)
            .ok_or_else(|| Error::file(what, format!("unsupported .npy dtype `{descr}`")))?
            .size(),
    };
    let n = crate::io::checked_bytes(&shape, es).ok_or_else(|| {
        Error::file(
            what,
            format!("shape {shape:?} is too large (element count overflows)"),
        )
    })?;
    Ok(Some(start as u64 + n as u64))
}

/// Parse `.npy` bytes; `what` names the file (or `file.npz:member`) in errors.
pub fn parse_npy(bytes: &[u8], what: &Path) -> Result<Npy> {
    let (data_start, descr, fortran, shape) = parse_layout(bytes, what)?;
    let body = &bytes[data_start..];
    if descr == "|O" {
        let p = Pickle::load(
            body,
            &what.display().to_string(),
            UnpickleOptions {
                allow_numpy: true,
                placeholders: false,
            },
        )?;
        return Ok(Npy::Object(p));
    }
    let (order, code) = descr.split_at(1);
    if order == ">" && !code.ends_with('1') {
        return Err(Error::file(
            what,
            format!("big-endian dtype `{descr}` is not supported"),
        ));
    }
    let n = crate::io::checked_bytes(&shape, 8)
        .map(|_| crate::io::checked_numel(&shape).unwrap_or(0))
        .ok_or_else(|| {
            Error::file(
                what,
                format!("shape {shape:?} is too large (element count overflows)"),
            )
        })?;
    // Widen the unsigned types torch/safetensors have no name for.
    let (dtype, data) = match code {
        "u2" | "u4" => {
            let es = if code == "u2" { 2 } else { 4 };
            if body.len() < n * es {
                return Err(Error::file(
                    what,
                    format!("truncated: {} data bytes, {} needed", body.len(), n * es),
                ));
            }
            let mut d = Vec::with_capacity(n * 8);
            for c in body[..n * es].chunks_exact(es) {
                let v = if es == 2 {
                    u16::from_le_bytes([c[0], c[1]]) as i64
                } else {
                    u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64
                };
                d.extend_from_slice(&v.to_le_bytes());
            }
            (PtDType::I64, d)
        }
        _ => {
            let dt = PtDType::from_numpy(code)
                .ok_or_else(|| Error::file(what, format!("unsupported .npy dtype `{descr}`")))?;
            let need = n * dt.size();
            if body.len() < need {
                return Err(Error::file(
                    what,
                    format!("truncated: {} data bytes, {need} needed", body.len()),
                ));
            }
            (dt, body[..need].to_vec())
        }
    };
    if fortran && shape.iter().filter(|&&s| s > 1).count() > 1 {
        return Err(Error::file(
            what,
            "Fortran-ordered arrays are not supported; save with C order",
        ));
    }
    Ok(Npy::Array(Array { dtype, shape, data }))
}

/// Read a numeric `.npy` (at most `io::input::caps::NPY` bytes).
pub fn read_npy(path: &Path) -> Result<Array> {
    read_npy_capped(path, "NumPy array", crate::io::input::caps::NPY)
}

/// Read a numeric `.npy` that is the input `what`, refusing one whose header declares more than `max` bytes. The
/// magic and header are checked before anything else is read, and only the bytes the header declares are read.
pub fn read_npy_capped(path: &Path, what: &str, max: u64) -> Result<Array> {
    let mut f = crate::io::input::open_input(path, what)?;
    let head = f.read_head(MAX_HEADER + 12)?;
    let need = match npy_extent(&head, path)? {
        Some(n) => n,
        None => f.len(),
    };
    if need > max {
        return Err(Error::file(
            path,
            format!("the {what} declares {need} bytes, over the {max}-byte limit for it"),
        ));
    }
    if need > f.len() {
        return Err(Error::file(
            path,
            format!(
                "truncated: the header declares {need} bytes, the file has {}",
                f.len()
            ),
        ));
    }
    let bytes = f.read_bounded_prefix(need)?;
    match parse_npy(&bytes, path)? {
        Npy::Array(a) => Ok(a),
        Npy::Object(_) => Err(Error::file(
            path,
            "is an object array, expected a numeric array",
        )),
    }
}

/// Read one member (`arr_0`, with or without `.npy`) of a `.npz`.
pub fn read_npz_member(path: &Path, member: &str) -> Result<Npy> {
    read_npz_optional(path, member)?
        .ok_or_else(|| Error::file(path, format!("has no member `{}`", npz_member_name(member))))
}

fn npz_member_name(member: &str) -> String {
    if member.ends_with(".npy") {
        member.to_string()
    } else {
        format!("{member}.npy")
    }
}

/// `read_npz_member`, with None only when the archive has no such member: a member that is there but corrupt,
/// truncated or unreadable is an error (never taken for an absent one).
pub fn read_npz_optional(path: &Path, member: &str) -> Result<Option<Npy>> {
    let f = crate::io::input::open_input(path, "NumPy archive")?;
    let mut z = zip::ZipArchive::new(f.into_file())
        .map_err(|e| Error::file(path, format!("not a .npz (zip) file: {e}")))?;
    let name = npz_member_name(member);
    let e = match z.by_name(&name) {
        Ok(e) => e,
        Err(zip::result::ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(Error::file(path, format!("member `{name}`: {e}"))),
    };
    let bytes = crate::io::input::read_zip_member(e, path, &name, crate::io::input::caps::NPY)?;
    let what = std::path::PathBuf::from(format!("{}:{}", path.display(), name));
    parse_npy(&bytes, &what).map(Some)
}

pub fn read_npz_array(path: &Path, member: &str) -> Result<Array> {
    match read_npz_member(path, member)? {
        Npy::Array(a) => Ok(a),
        Npy::Object(_) => Err(Error::file(
            path,
            format!("member `{member}` is an object array"),
        )),
    }
}

/// `read_npz_array` for an optional member: None when absent; an object array, corrupt or truncated member is
/// an error naming it.
pub fn read_npz_array_optional(path: &Path, member: &str) -> Result<Option<Array>> {
    match read_npz_optional(path, member)? {
        None => Ok(None),
        Some(Npy::Array(a)) => Ok(Some(a)),
        Some(Npy::Object(_)) => Err(Error::file(
            path,
            format!("member `{member}` is an object array, expected a numeric array"),
        )),
    }
}

/// `.npy` bytes (format 1.0) for a C-ordered array.
pub fn npy_bytes(dtype: PtDType, shape: &[usize], data: &[u8]) -> Result<Vec<u8>> {
    let descr = match dtype {
        PtDType::F64 => "<f8",
        PtDType::F32 => "<f4",
        PtDType::F16 => "<f2",
        PtDType::I64 => "<i8",
        PtDType::I32 => "<i4",
        PtDType::I16 => "<i2",
        PtDType::I8 => "|i1",
        PtDType::U8 => "|u1",
        PtDType::Bool => "|b1",
        PtDType::BF16 => return Err(Error::input("bfloat16 has no .npy dtype")),
    };
    let n: usize = shape.iter().product();
    if data.len() != n * dtype.size() {
        return Err(Error::shape(
            "npy_bytes",
            format!(
                "shape {shape:?} needs {} bytes, got {}",
                n * dtype.size(),
                data.len()
            ),
        ));
    }
    let shape_s = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = Vec::with_capacity(10 + h.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(data);
    Ok(out)
}

/// Write an f32 array as `.npy`, atomically.
pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    write_atomic(
        path,
        &npy_bytes(PtDType::F32, shape, bytemuck::cast_slice(data))?,
    )
}

/// Write an f64 array as `.npy`, atomically.
pub fn write_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<()> {
    write_atomic(
        path,
        &npy_bytes(PtDType::F64, shape, bytemuck::cast_slice(data))?,
    )
}

/// Write a bool array as `.npy`, atomically.
pub fn write_npy_bool(path: &Path, data: &[bool]) -> Result<()> {
    let b: Vec<u8> = data.iter().map(|&x| x as u8).collect();
    write_atomic(path, &npy_bytes(PtDType::Bool, &[data.len()], &b)?)
}

/// Helpers to walk an unpickled object array (the ground-truth dict of a scene).
pub fn object_dict_array(p: &Pickle, key: &str) -> Option<Array> {
    // The object array itself is an ndarray of dtype O whose BUILD state holds the object; the unpickler keeps the
    // dict as the last BUILD payload, so search every dict in the arena for the key.
    for (i, o) in p.objs.iter().enumerate() {
        if let Obj::Dict(_) = o {
            if let Some(v) = p.dict_get(i, key) {
                if let Obj::NdArray(a) = p.get(v) {
                    return Array::from_ndarray(a).ok();
                }
            }
        }
    }
    None
}
