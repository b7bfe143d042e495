//! A generic PLY reader and writer (ascii, binary little endian, binary big endian).
//!
//! The file model is deliberately plain: a [`Ply`] is a list of [`PlyElement`]s (e.g. `vertex`, `face`), each with a
//! row count and a list of [`PlyProperty`]s stored column-wise. Scalar properties hold their values as `f64` (exact for
//! every PLY scalar type, all of which are at most 32-bit integers or floats/doubles) together with their declared
//! [`ScalarType`], so a file read and written again keeps its types. List properties (e.g. `vertex_indices`) hold one
//! `Vec<f64>` per row. Lookup helpers ([`Ply::element`], [`PlyElement::property`], [`PlyElement::scalar_f32`]) return
//! errors that name what is missing. Malformed or truncated input is an [`Error::File`] naming the file, the element,
//! the row and the property where parsing stopped. Writing goes to a temporary file in the same directory and is
//! renamed into place, so a failed write never leaves a partial file.

use crate::{Error, Result};
use std::fmt::Write as _;
use std::path::Path;

/// The encoding of the data section.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// The PLY scalar types (both the classic and the sized spellings are accepted on read).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    pub fn parse(s: &str) -> Option<ScalarType> {
        Some(match s {
            "char" | "int8" => ScalarType::I8,
            "uchar" | "uint8" => ScalarType::U8,
            "short" | "int16" => ScalarType::I16,
            "ushort" | "uint16" => ScalarType::U16,
            "int" | "int32" => ScalarType::I32,
            "uint" | "uint32" => ScalarType::U32,
            "float" | "float32" => ScalarType::F32,
            "double" | "float64" => ScalarType::F64,
            _ => return None,
        })
    }
    /// The classic spelling, which every PLY reader understands.
    pub fn name(self) -> &'static str {
        match self {
            ScalarType::I8 => "char",
            ScalarType::U8 => "uchar",
            ScalarType::I16 => "short",
            ScalarType::U16 => "ushort",
            ScalarType::I32 => "int",
            ScalarType::U32 => "uint",
            ScalarType::F32 => "float",
            ScalarType::F64 => "double",
        }
    }
    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::F64 => 8,
        }
    }
    pub fn is_integer(self) -> bool {
        !matches!(self, ScalarType::F32 | ScalarType::F64)
    }
    fn range(self) -> (f64, f64) {
        match self {
            ScalarType::I8 => (i8::MIN as f64, i8::MAX as f64),
            ScalarType::U8 => (0.0, u8::MAX as f64),
            ScalarType::I16 => (i16::MIN as f64, i16::MAX as f64),
            ScalarType::U16 => (0.0, u16::MAX as f64),
            ScalarType::I32 => (i32::MIN as f64, i32::MAX as f64),
            ScalarType::U32 => (0.0, u32::MAX as f64),
            ScalarType::F32 | ScalarType::F64 => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// The values of one property, column-wise (one entry per element row).
#[derive(Clone, Debug, PartialEq)]
pub enum PlyData {
    Scalar {
        ty: ScalarType,
        values: Vec<f64>,
    },
    List {
        count_ty: ScalarType,
        item_ty: ScalarType,
        values: Vec<Vec<f64>>,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct PlyProperty {
    pub name: String,
    pub data: PlyData,
}

impl PlyProperty {
    pub fn scalar(name: &str, ty: ScalarType, values: Vec<f64>) -> Self {
        PlyProperty {
            name: name.to_string(),
            data: PlyData::Scalar { ty, values },
        }
    }
    pub fn scalar_f32(name: &str, values: &[f32]) -> Self {
        Self::scalar(
            name,
            ScalarType::F32,
            values.iter().map(|&v| v as f64).collect(),
        )
    }
    pub fn list(
        name: &str,
        count_ty: ScalarType,
        item_ty: ScalarType,
        values: Vec<Vec<f64>>,
    ) -> Self {
        PlyProperty {
            name: name.to_string(),
            data: PlyData::List {
                count_ty,
                item_ty,
                values,
            },
        }
    }
    pub fn len(&self) -> usize {
        match &self.data {
            PlyData::Scalar { values, .. } => values.len(),
            PlyData::List { values, .. } => values.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The scalar values, or `None` for a list property.
    pub fn values(&self) -> Option<&[f64]> {
        match &self.data {
            PlyData::Scalar { values, .. } => Some(values),
            PlyData::List { .. } => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct PlyElement {
    pub name: String,
    pub count: usize,
    pub properties: Vec<PlyProperty>,
}

impl PlyElement {
    pub fn new(name: &str, count: usize) -> Self {
        PlyElement {
            name: name.to_string(),
            count,
            properties: Vec::new(),
        }
    }
    pub fn property(&self, name: &str) -> Option<&PlyProperty> {
        self.properties.iter().find(|p| p.name == name)
    }
    pub fn has(&self, name: &str) -> bool {
        self.property(name).is_some()
    }
    /// A scalar property as `f32`s; the error names the element and the missing/list property.
    pub fn scalar_f32(&self, name: &str) -> Result<Vec<f32>> {
        Ok(self.scalar_f64(name)?.iter().map(|&v| v as f32).collect())
    }
    pub fn scalar_f64(&self, name: &str) -> Result<&[f64]> {
        let p = self.property(name).ok_or_else(|| {
            let have: Vec<&str> = self.properties.iter().map(|p| p.name.as_str()).collect();
            Error::input(format!(
                "PLY element `{}` has no property `{name}` (it has: {})",
                self.name,
                have.join(" ")
            ))
        })?;
        p.values().ok_or_else(|| {
            Error::input(format!(
                "PLY property `{}.{name}` is a list, expected a scalar",
                self.name
            ))
        })
    }
    /// Adds a property after checking that it has one value per row.
    pub fn push(&mut self, p: PlyProperty) -> Result<()> {
        if p.len() != self.count {
            return Err(Error::input(format!(
                "PLY property `{}.{}` has {} values, the element has {} rows",
                self.name,
                p.name,
                p.len(),
                self.count
            )));
        }
        self.properties.push(p);
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Ply {
    pub format: PlyFormat,
    pub comments: Vec<String>,
    pub elements: Vec<PlyElement>,
}

impl Default for Ply {
    fn default() -> Self {
        Ply {
            format: PlyFormat::BinaryLittleEndian,
            comments: Vec::new(),
            elements: Vec::new(),
        }
    }
}

/// Header property description, before data are read.
enum PropDecl {
    Scalar(ScalarType),
    List(ScalarType, ScalarType),
}

/// Header element description: name, row count, properties.
type ElementDecl = (String, usize, Vec<(String, PropDecl)>);

/// A cursor over the data section that knows where it is, for error messages.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl Ply {
    pub fn element(&self, name: &str) -> Option<&PlyElement> {
        self.elements.iter().find(|e| e.name == name)
    }
    /// Like [`Ply::element`] but an error naming the missing element.
    pub fn require(&self, name: &str) -> Result<&PlyElement> {
        self.element(name).ok_or_else(|| {
            let have: Vec<&str> = self.elements.iter().map(|e| e.name.as_str()).collect();
            Error::input(format!(
                "PLY has no element `{name}` (it has: {})",
                have.join(" ")
            ))
        })
    }

    /// Reads and parses a file; every error names `path`.
    pub fn read(path: impl AsRef<Path>) -> Result<Ply> {
        let path = path.as_ref();
        let bytes = crate::io::input::read_input(path, "PLY file", crate::io::input::caps::PLY)?;
        Ply::parse(&bytes, path)
    }

    /// Parses PLY bytes; `path` is only used in error messages.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Ply> {
        let err = |msg: String| Error::file(path, msg);
        // The header is ASCII lines up to and including "end_header\n" (a CR before the LF is tolerated).
        let marker = b"end_header";
        let hdr_end = find(bytes, marker).ok_or_else(|| {
            err(if bytes.starts_with(b"ply") {
                "PLY header has no `end_header` line (truncated header?)".into()
            } else {
                "not a PLY file (does not start with `ply`)".into()
            })
        })?;
        let mut data_start = hdr_end + marker.len();
        if bytes.get(data_start) == Some(&b'\r') {
            data_start += 1;
        }
        if bytes.get(data_start) == Some(&b'\n') {
            data_start += 1;
        } else if data_start < bytes.len() {
            return Err(err("PLY `end_header` is not followed by a newline".into()));
        }
        let header = std::str::from_utf8(&bytes[..hdr_end])
            .map_err(|_| err("PLY header is not ASCII".into()))?;
        let mut lines = header.lines().map(|l| l.trim_end_matches('\r'));
        if lines.next().map(str::trim) != Some("ply") {
            return Err(err("not a PLY file (first line is not `ply`)".into()));
        }
        let mut format = None;
        let mut comments = Vec::new();
        let mut decls: Vec<ElementDecl> = Vec::new();
        for (i, line) in lines.enumerate() {
            let lno = i + 2;
            let toks: Vec<&str> = line.split_whitespace().collect();
            match toks.first().copied() {
                None => {}
                Some("comment") | Some("obj_info") => {
                    comments.push(line.trim_start()[toks[0].len()..].trim().to_string())
                }
                Some("format") => {
                    if toks.len() != 3 {
                        return Err(err(format!(
                            "PLY header line {lno}: malformed `format` line `{line}`"
                        )));
                    }
                    format = Some(match toks[1] {
                        "ascii" => PlyFormat::Ascii,
                        "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                        "binary_big_endian" => PlyFormat::BinaryBigEndian,
                        f => {
                            return Err(err(format!("PLY header line {lno}: unknown format `{f}`")))
                        }
                    });
                    if toks[2] != "1.0" {
                        return Err(err(format!(
                            "PLY header line {lno}: unsupported version `{}`",
                            toks[2]
                        )));
                    }
                }
                Some("element") => {
                    if toks.len() != 3 {
                        return Err(err(format!(
                            "PLY header line {lno}: malformed `element` line `{line}`"
                        )));
                    }
                    let count: usize = toks[2].parse().map_err(|_| {
                        err(format!(
                            "PLY header line {lno}: element `{}` has a bad count `{}`",
                            toks[1], toks[2]
                        ))
                    })?;
                    decls.push((toks[1].to_string(), count, Vec::new()));
                }
                Some("property") => {
                    let Some(el) = decls.last_mut() else {
                        return Err(err(format!(
                            "PLY header line {lno}: `property` before any `element`"
                        )));
                    };
                    let bad_type = |t: &str| {
                        err(format!(
                            "PLY header line {lno}: unknown property type `{t}` in `{line}`"
                        ))
                    };
                    if toks.get(1) == Some(&"list") {
                        if toks.len() != 5 {
                            return Err(err(format!(
                                "PLY header line {lno}: malformed list property `{line}`"
                            )));
                        }
                        let ct = ScalarType::parse(toks[2]).ok_or_else(|| bad_type(toks[2]))?;
                        let it = ScalarType::parse(toks[3]).ok_or_else(|| bad_type(toks[3]))?;
                        if !ct.is_integer() {
                            return Err(err(format!(
                                "PLY header line {lno}: list count type must be an integer"
                            )));
                        }
                        el.2.push((toks[4].to_string(), PropDecl::List(ct, it)));
                    } else {
                        if toks.len() != 3 {
                            return Err(err(format!(
                                "PLY header line {lno}: malformed property `{line}`"
                            )));
                        }
                        let t = ScalarType::parse(toks[1]).ok_or_else(|| bad_type(toks[1]))?;
                        el.2.push((toks[2].to_string(), PropDecl::Scalar(t)));
                    }
                }
                Some(other) => {
                    return Err(err(format!(
                        "PLY header line {lno}: unknown keyword `{other}`"
                    )));
                }
            }
        }
        let format = format.ok_or_else(|| err("PLY header has no `format` line".into()))?;

        let mut rd = Reader {
            bytes,
            pos: data_start,
            path,
        };
        // ASCII rows are one per line: each row reads its own line's tokens, so a short or long row is reported
        // at that row (a flat token stream would shift every later row and blame the last one).
        let mut ascii_lines = if format == PlyFormat::Ascii {
            let body = std::str::from_utf8(&bytes[data_start..])
                .map_err(|_| err("ascii PLY body is not valid text".into()))?;
            Some(body.lines().filter(|l| !l.trim().is_empty()))
        } else {
            None
        };
        let mut ascii_tokens: Option<std::str::SplitAsciiWhitespace> = None;
        let mut elements = Vec::with_capacity(decls.len());
        for (name, count, props) in decls {
            // Guard against absurd counts before allocating: every row needs at least one byte (binary) or token.
            let min_row: usize = props
                .iter()
                .map(|(_, d)| match d {
                    PropDecl::Scalar(t) => t.size(),
                    PropDecl::List(c, _) => c.size(),
                })
                .sum();
            if format != PlyFormat::Ascii
                && count.saturating_mul(min_row) > bytes.len() - rd.pos.min(bytes.len())
            {
                return Err(err(format!(
                    "PLY truncated: element `{name}` declares {count} rows of at least {min_row} bytes, but only {} \
                     bytes remain",
                    bytes.len() - rd.pos.min(bytes.len())
                )));
            }
            // Counts come from the header: reserve no more rows than the remaining bytes could hold (an ASCII
            // value takes at least two bytes with its separator), so a forged count cannot abort the allocator.
            let room = (bytes.len() - rd.pos.min(bytes.len())) / 2 + 1;
            let cap = crate::io::capped_capacity(count, room);
            if format == PlyFormat::Ascii && !props.is_empty() && count > room {
                return Err(err(format!(
                    "PLY truncated: element `{name}` declares {count} rows, but only {} bytes remain",
                    bytes.len() - rd.pos.min(bytes.len())
                )));
            }
            // Rows without properties take no bytes: nothing to read, but a huge count would still make every
            // later pass over the rows (writing the file back) spin for ever, so it must be plausible too.
            if props.is_empty() && count > room {
                return Err(err(format!(
                    "PLY element `{name}` declares {count} rows but has no properties"
                )));
            }
            let rows = if props.is_empty() { 0 } else { count };
            // Every column is reserved fallibly: a scene too large for the memory left is an error, not an abort.
            let what = format!("PLY element `{name}` ({count} rows)");
            crate::io::input::check_budget(
                cap.saturating_mul(props.len()).saturating_mul(8),
                path,
                &what,
            )?;
            let mut cols: Vec<PlyData> = Vec::new();
            for (_, d) in &props {
                cols.push(match *d {
                    PropDecl::Scalar(ty) => PlyData::Scalar {
                        ty,
                        values: crate::io::input::try_buffer(cap, path, &what)?,
                    },
                    PropDecl::List(count_ty, item_ty) => PlyData::List {
                        count_ty,
                        item_ty,
                        values: crate::io::input::try_buffer(cap, path, &what)?,
                    },
                });
            }
            for row in 0..rows {
                if let Some(lines) = ascii_lines.as_mut() {
                    let line = lines.next().ok_or_else(|| {
                        err(format!(
                            "PLY truncated: element `{name}` row {row} of {count}: no more lines"
                        ))
                    })?;
                    ascii_tokens = Some(line.split_ascii_whitespace());
                }
                for (pi, (pname, _)) in props.iter().enumerate() {
                    let at = |what: &str| {
                        format!("element `{name}` row {row} of {count}, property `{pname}`: {what}")
                    };
                    match &mut cols[pi] {
                        PlyData::Scalar { ty, values } => {
                            let v = match ascii_tokens.as_mut() {
                                Some(t) => ascii_value(t, *ty, path, &at)?,
                                None => rd.value(*ty, format, &at)?,
                            };
                            values.push(v);
                        }
                        PlyData::List {
                            count_ty,
                            item_ty,
                            values,
                        } => {
                            let n = match ascii_tokens.as_mut() {
                                Some(t) => ascii_value(t, *count_ty, path, &at)?,
                                None => rd.value(*count_ty, format, &at)?,
                            };
                            if n < 0.0 {
                                return Err(err(format!(
                                    "PLY {}",
                                    at(&format!("negative list length {n}"))
                                )));
                            }
                            let n = n as usize;
                            if ascii_tokens.is_none()
                                && n.saturating_mul(item_ty.size()) > bytes.len() - rd.pos
                            {
                                return Err(err(format!(
                                    "PLY truncated: {}",
                                    at(&format!("list of {n} items runs past the end of the file"))
                                )));
                            }
                            let mut items = Vec::with_capacity(crate::io::capped_capacity(n, room));
                            for _ in 0..n {
                                items.push(match ascii_tokens.as_mut() {
                                    Some(t) => ascii_value(t, *item_ty, path, &at)?,
                                    None => rd.value(*item_ty, format, &at)?,
                                });
                            }
                            values.push(items);
                        }
                    }
                }
                if let Some(extra) = ascii_tokens.as_mut().and_then(|t| t.next()) {
                    return Err(err(format!(
                        "PLY element `{name}` row {row} of {count}: unexpected extra value `{extra}` \
                         (more values than the {} properties)",
                        props.len()
                    )));
                }
            }
            let properties = props
                .into_iter()
                .zip(cols)
                .map(|((name, _), data)| PlyProperty { name, data })
                .collect();
            elements.push(PlyElement {
                name,
                count,
                properties,
            });
        }
        Ok(Ply {
            format,
            comments,
            elements,
        })
    }

    /// Serialises to bytes in `self.format`. Errors on inconsistent row counts, integer values out of their type's
    /// range, or names containing whitespace.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut h = String::from("ply\n");
        let fmt = match self.format {
            PlyFormat::Ascii => "ascii",
            PlyFormat::BinaryLittleEndian => "binary_little_endian",
            PlyFormat::BinaryBigEndian => "binary_big_endian",
        };
        let _ = writeln!(h, "format {fmt} 1.0");
        for c in &self.comments {
            if c.contains('\n') {
                return Err(Error::input("PLY comment contains a newline"));
            }
            let _ = writeln!(h, "comment {c}");
        }
        let bad_name = |n: &str| n.is_empty() || n.chars().any(|c| c.is_whitespace());
        for e in &self.elements {
            if bad_name(&e.name) {
                return Err(Error::input(format!(
                    "PLY element name `{}` is empty or has whitespace",
                    e.name
                )));
            }
            let _ = writeln!(h, "element {} {}", e.name, e.count);
            for p in &e.properties {
                if bad_name(&p.name) {
                    return Err(Error::input(format!(
                        "PLY property name `{}` is empty or has whitespace",
                        p.name
                    )));
                }
                if p.len() != e.count {
                    return Err(Error::input(format!(
                        "PLY property `{}.{}` has {} values, the element has {} rows",
                        e.name,
                        p.name,
                        p.len(),
                        e.count
                    )));
                }
                match &p.data {
                    PlyData::Scalar { ty, .. } => {
                        let _ = writeln!(h, "property {} {}", ty.name(), p.name);
                    }
                    PlyData::List {
                        count_ty, item_ty, ..
                    } => {
                        if !count_ty.is_integer() {
                            return Err(Error::input(format!(
                                "PLY list `{}` count type must be an integer",
                                p.name
                            )));
                        }
                        let _ = writeln!(
                            h,
                            "property list {} {} {}",
                            count_ty.name(),
                            item_ty.name(),
                            p.name
                        );
                    }
                }
            }
        }
        h.push_str("end_header\n");
        let mut out = h.into_bytes();
        let check =
            |v: f64, ty: ScalarType, e: &PlyElement, p: &PlyProperty, row: usize| -> Result<()> {
                let (lo, hi) = ty.range();
                if ty.is_integer() && !(v >= lo && v <= hi && v.fract() == 0.0) {
                    return Err(Error::input(format!(
                        "PLY `{}.{}` row {row}: value {v} does not fit type {}",
                        e.name,
                        p.name,
                        ty.name()
                    )));
                }
                Ok(())
            };
        for e in &self.elements {
            for row in 0..e.count {
                let mut first = true;
                for p in &e.properties {
                    match &p.data {
                        PlyData::Scalar { ty, values } => {
                            check(values[row], *ty, e, p, row)?;
                            put(&mut out, values[row], *ty, self.format, &mut first);
                        }
                        PlyData::List {
                            count_ty,
                            item_ty,
                            values,
                        } => {
                            let items = &values[row];
                            check(items.len() as f64, *count_ty, e, p, row)?;
                            put(
                                &mut out,
                                items.len() as f64,
                                *count_ty,
                                self.format,
                                &mut first,
                            );
                            for &v in items {
                                check(v, *item_ty, e, p, row)?;
                                put(&mut out, v, *item_ty, self.format, &mut first);
                            }
                        }
                    }
                }
                if self.format == PlyFormat::Ascii {
                    out.push(b'\n');
                }
            }
        }
        Ok(out)
    }

    /// Writes atomically (temporary file in the same directory, then rename).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let bytes = self.to_bytes()?;
        crate::outputs::write_atomic(path.as_ref(), &bytes)
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn ascii_value<'a>(
    toks: &mut impl Iterator<Item = &'a str>,
    ty: ScalarType,
    path: &Path,
    at: &dyn Fn(&str) -> String,
) -> Result<f64> {
    let t = toks.next().ok_or_else(|| {
        Error::file(
            path,
            format!("PLY {}", at("the row is short (value missing)")),
        )
    })?;
    let v: f64 = if ty.is_integer() {
        t.parse::<i64>().map(|v| v as f64).map_err(|_| {
            Error::file(
                path,
                format!(
                    "PLY {}",
                    at(&format!("`{t}` is not a {} integer", ty.name()))
                ),
            )
        })?
    } else {
        t.parse::<f64>().map_err(|_| {
            Error::file(
                path,
                format!("PLY {}", at(&format!("`{t}` is not a number"))),
            )
        })?
    };
    let (lo, hi) = ty.range();
    if ty.is_integer() && !(lo..=hi).contains(&v) {
        return Err(Error::file(
            path,
            format!(
                "PLY {}",
                at(&format!("{t} is out of range for {}", ty.name()))
            ),
        ));
    }
    Ok(if ty == ScalarType::F32 {
        v as f32 as f64
    } else {
        v
    })
}

impl Reader<'_> {
    fn value(
        &mut self,
        ty: ScalarType,
        fmt: PlyFormat,
        at: &dyn Fn(&str) -> String,
    ) -> Result<f64> {
        let n = ty.size();
        if self.pos + n > self.bytes.len() {
            return Err(Error::file(
                self.path,
                format!(
                    "PLY truncated: {}",
                    at(&format!(
                        "needs {n} bytes, {} left",
                        self.bytes.len() - self.pos
                    ))
                ),
            ));
        }
        let b = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        let le = fmt == PlyFormat::BinaryLittleEndian;
        macro_rules! rd {
            ($t:ty) => {{
                let arr: [u8; std::mem::size_of::<$t>()] = b.try_into().unwrap();
                (if le {
                    <$t>::from_le_bytes(arr)
                } else {
                    <$t>::from_be_bytes(arr)
                }) as f64
            }};
        }
        Ok(match ty {
            ScalarType::I8 => rd!(i8),
            ScalarType::U8 => rd!(u8),
            ScalarType::I16 => rd!(i16),
            ScalarType::U16 => rd!(u16),
            ScalarType::I32 => rd!(i32),
            ScalarType::U32 => rd!(u32),
            ScalarType::F32 => rd!(f32),
            ScalarType::F64 => rd!(f64),
        })
    }
}

fn put(out: &mut Vec<u8>, v: f64, ty: ScalarType, fmt: PlyFormat, first: &mut bool) {
    match fmt {
        PlyFormat::Ascii => {
            if !*first {
                out.push(b' ');
            }
            *first = false;
            let s = match ty {
                // `{}` of f32/f64 is the shortest representation that round-trips.
                ScalarType::F32 => format!("{}", v as f32),
                ScalarType::F64 => format!("{v}"),
                _ => format!("{}", v as i64),
            };
            out.extend_from_slice(s.as_bytes());
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let le = fmt == PlyFormat::BinaryLittleEndian;
            macro_rules! wr {
                ($x:expr) => {{
                    let x = $x;
                    out.extend_from_slice(&if le { x.to_le_bytes() } else { x.to_be_bytes() })
                }};
            }
            match ty {
                ScalarType::I8 => wr!(v as i8),
                ScalarType::U8 => wr!(v as u8),
                ScalarType::I16 => wr!(v as i16),
                ScalarType::U16 => wr!(v as u16),
                ScalarType::I32 => wr!(v as i32),
                ScalarType::U32 => wr!(v as u32),
                ScalarType::F32 => wr!(v as f32),
                ScalarType::F64 => wr!(v),
            }
        }
    }
}
