//! Kernel registry: every WGSL file is declared once as a `ShaderSpec`; the registry composes its source
//! (constants generated from Rust, so WGSL and Rust share one definition), builds the bind-group layout by
//! reflecting the module with naga, and caches shader modules, pipelines and bind groups.

use std::collections::HashMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::gpu::Context;
use crate::{Error, Result};

/// WGSL snippets in `shaders/lib/` that kernels pull in with a line `#include "name.wgsl"`.
pub static INCLUDES: &[(&str, &str)] = &[
    (
        "activation.wgsl",
        include_str!("../../shaders/lib/activation.wgsl"),
    ),
    (
        "matmul_params.wgsl",
        include_str!("../../shaders/lib/matmul_params.wgsl"),
    ),
    (
        "attention_params.wgsl",
        include_str!("../../shaders/lib/attention_params.wgsl"),
    ),
    (
        "softmax_params.wgsl",
        include_str!("../../shaders/lib/softmax_params.wgsl"),
    ),
    (
        "layernorm_params.wgsl",
        include_str!("../../shaders/lib/layernorm_params.wgsl"),
    ),
];

/// One WGSL source file, the constants it expects the host to define, and the layout of its `Params`. Declared
/// through [`Shader`], which ties it to the Rust type of those params.
pub struct ShaderSpec {
    pub name: &'static str,
    pub source: &'static str,
    /// `u32` constants with their defaults (a kernel may override them: tile sizes, `#if` flags).
    pub consts: &'static [(&'static str, u32)],
    /// `f32` constants, fixed: each becomes `const NAME: f32 = <literal>;` with the shortest literal that parses
    /// back to the same bits (`tests/shaders.rs` checks naga reads each one back exactly).
    pub floats: &'static [(&'static str, f32)],
    /// The Rust struct the host writes into the shader's `var<uniform> p: Params` (binding 0); a device-free test
    /// compares it with the WGSL struct naga lays out (size, offsets, names and types), so the two cannot drift.
    pub params: ParamsLayout,
}

/// A shader whose uniform `Params` is the Rust type `P`: [`Context::kernel`] turns it into a [`Kernel<P>`], and
/// [`Stage::dispatch`](crate::gpu::Stage::dispatch) takes only a `&P` for that kernel, so another kernel's params
/// cannot be passed even when their sizes agree.
pub struct Shader<P> {
    spec: ShaderSpec,
    _params: PhantomData<fn(&P)>,
}

impl<P: bytemuck::Pod> Shader<P> {
    /// `spec.params` must describe `P` (`params_layout!(P { … })`): the size is checked here, at compile time for
    /// a `static`, and the type itself when the first pipeline is built.
    pub const fn new(spec: ShaderSpec) -> Self {
        assert!(
            spec.params.size == std::mem::size_of::<P>(),
            "ShaderSpec::params does not describe the Shader's params type"
        );
        Shader {
            spec,
            _params: PhantomData,
        }
    }

    /// The untyped description (for lists of every shader, such as `ops::SHADERS`).
    pub const fn spec(&self) -> &ShaderSpec {
        &self.spec
    }
}

impl<P> std::ops::Deref for Shader<P> {
    type Target = ShaderSpec;
    fn deref(&self) -> &ShaderSpec {
        &self.spec
    }
}

/// A WGSL scalar type a uniform member can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
    U32,
    I32,
    F32,
}

/// The WGSL type a Rust params field stands for: a scalar, `vecN<scalar>` (N = 2, 3, 4) or `array<…, count>` of
/// either. In a uniform an array's stride is a multiple of 16, so a Rust `[S; N]` of a scalar is always a vector and
/// an array is `[[S; 4]; N]` (`array<vec4<S>, N>`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WgslType {
    pub scalar: Scalar,
    /// 1 for a scalar, else the vector width.
    pub width: u32,
    /// `Some(n)` for `array<element, n>`.
    pub count: Option<u32>,
}

impl WgslType {
    const fn scalar(scalar: Scalar) -> WgslType {
        WgslType {
            scalar,
            width: 1,
            count: None,
        }
    }

    /// `[T; n]` where `T` stands for `inner`.
    const fn array_of(inner: WgslType, n: usize) -> WgslType {
        assert!(
            inner.count.is_none(),
            "a params field may not be an array of arrays"
        );
        if inner.width == 1 {
            assert!(
                n >= 2 && n <= 4,
                "a params [scalar; N] is a WGSL vecN, so N must be 2, 3 or 4 (use [[T; 4]; M] for arrays)"
            );
            WgslType {
                width: n as u32,
                ..inner
            }
        } else {
            WgslType {
                count: Some(n as u32),
                ..inner
            }
        }
    }
}

/// A Rust type a params field may have, with the WGSL type it stands for.
pub trait HostType: Copy {
    const WGSL: WgslType;
}

impl HostType for u32 {
    const WGSL: WgslType = WgslType::scalar(Scalar::U32);
}

impl HostType for i32 {
    const WGSL: WgslType = WgslType::scalar(Scalar::I32);
}

impl HostType for f32 {
    const WGSL: WgslType = WgslType::scalar(Scalar::F32);
}

impl<T: HostType, const N: usize> HostType for [T; N] {
    const WGSL: WgslType = WgslType::array_of(T::WGSL, N);
}

/// The WGSL type of the field `get` reads (used by [`params_layout!`](crate::params_layout)).
pub const fn field_type<P, T: HostType>(_get: fn(P) -> T) -> WgslType {
    T::WGSL
}

/// One field of a params struct.
#[derive(Debug)]
pub struct ParamsField {
    pub name: &'static str,
    pub offset: usize,
    pub ty: WgslType,
}

/// Size, fields and type of a `#[repr(C)]` Rust params struct, built with [`params_layout!`](crate::params_layout).
#[derive(Debug)]
pub struct ParamsLayout {
    pub rust_type: &'static str,
    pub size: usize,
    /// The struct's `TypeId`, checked against the [`Shader`]'s type parameter when a pipeline is built.
    pub type_id: fn() -> std::any::TypeId,
    /// Every field, in declaration order.
    pub fields: &'static [ParamsField],
}

/// `params_layout!(Type { field, … })`: the [`ParamsLayout`] of a params struct, every field listed in order.
#[macro_export]
macro_rules! params_layout {
    ($t:ident { $($f:ident),* $(,)? }) => {
        $crate::gpu::registry::ParamsLayout {
            rust_type: stringify!($t),
            size: ::std::mem::size_of::<$t>(),
            type_id: ::std::any::TypeId::of::<$t>,
            fields: &[$($crate::gpu::registry::ParamsField {
                name: stringify!($f),
                offset: ::std::mem::offset_of!($t, $f),
                ty: $crate::gpu::registry::field_type(|p: $t| p.$f),
            }),*],
        }
    };
}

/// One member of the WGSL `Params` as naga lays it out.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UniformMember {
    pub name: String,
    pub offset: u32,
    /// `None` when the member's type has no [`WgslType`] form (a matrix, a nested struct, an f16 ...).
    pub ty: Option<WgslType>,
}

/// The WGSL struct bound as a uniform, as naga lays it out: (size, members).
pub type UniformLayout = (u32, Vec<UniformMember>);

fn wgsl_scalar(s: naga::Scalar) -> Option<Scalar> {
    match (s.kind, s.width) {
        (naga::ScalarKind::Uint, 4) => Some(Scalar::U32),
        (naga::ScalarKind::Sint, 4) => Some(Scalar::I32),
        (naga::ScalarKind::Float, 4) => Some(Scalar::F32),
        _ => None,
    }
}

/// The [`WgslType`] of a naga type, if it has one.
pub fn wgsl_type(module: &naga::Module, ty: naga::Handle<naga::Type>) -> Option<WgslType> {
    match module.types[ty].inner {
        naga::TypeInner::Scalar(s) => Some(WgslType::scalar(wgsl_scalar(s)?)),
        naga::TypeInner::Vector { size, scalar } => Some(WgslType {
            scalar: wgsl_scalar(scalar)?,
            width: size as u32,
            count: None,
        }),
        naga::TypeInner::Array {
            base,
            size: naga::ArraySize::Constant(n),
            ..
        } => {
            let inner = wgsl_type(module, base)?;
            (inner.count.is_none() && inner.width > 1).then_some(WgslType {
                count: Some(n.get()),
                ..inner
            })
        }
        _ => None,
    }
}

/// The layout of the uniform at binding 0 of `module`, if it has one (every shader's `Params`).
pub fn reflect_uniform(module: &naga::Module) -> Option<UniformLayout> {
    let var = module.global_variables.iter().map(|(_, v)| v).find(|v| {
        v.space == naga::AddressSpace::Uniform
            && v.binding.as_ref().map(|b| (b.group, b.binding)) == Some((0, 0))
    })?;
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).ok()?;
    let size = layouter[var.ty].size;
    let members = match &module.types[var.ty].inner {
        naga::TypeInner::Struct { members, .. } => members
            .iter()
            .map(|m| UniformMember {
                name: m.name.clone().unwrap_or_default(),
                offset: m.offset,
                ty: wgsl_type(module, m.ty),
            })
            .collect(),
        _ => Vec::new(),
    };
    Some((size, members))
}

impl ParamsLayout {
    /// How this Rust layout differs from naga's layout of the WGSL `Params` (empty when they agree): the same size,
    /// and member for member the same name, offset and type.
    pub fn mismatches(&self, uniform: &UniformLayout) -> Vec<String> {
        let (size, members) = uniform;
        let mut wrong = Vec::new();
        if *size as usize != self.size {
            wrong.push(format!(
                "size: WGSL {size} B, Rust {} {} B",
                self.rust_type, self.size
            ));
        }
        if members.len() != self.fields.len() {
            wrong.push(format!(
                "{} WGSL members, {} Rust fields",
                members.len(),
                self.fields.len()
            ));
        }
        for (i, f) in self.fields.iter().enumerate() {
            let Some(m) = members.get(i) else { break };
            if m.name != f.name {
                wrong.push(format!("member {i}: WGSL `{}`, Rust `{}`", m.name, f.name));
            }
            if m.offset as usize != f.offset {
                wrong.push(format!(
                    "`{}`: WGSL offset {}, Rust {}",
                    f.name, m.offset, f.offset
                ));
            }
            if m.ty != Some(f.ty) {
                wrong.push(format!(
                    "`{}`: WGSL type {:?}, Rust {:?}",
                    f.name, m.ty, f.ty
                ));
            }
        }
        wrong
    }
}

/// An `f32` as a WGSL literal that parses back to the same bits (Rust's shortest round-trip form).
pub fn f32_literal(v: f32) -> String {
    assert!(v.is_finite(), "WGSL has no literal for {v}");
    format!("{v:?}f")
}

impl ShaderSpec {
    /// The constant values after applying `overrides`; an unknown name is an error, so a typo cannot slip by.
    pub fn resolve(&self, overrides: &[(&str, u32)]) -> Result<Vec<(&'static str, u32)>> {
        for (k, _) in overrides {
            if !self.consts.iter().any(|(n, _)| n == k) {
                return Err(Error::kernel(
                    self.name,
                    format!("unknown constant `{k}` (declared: {:?})", self.consts),
                ));
            }
        }
        Ok(self
            .consts
            .iter()
            .map(|(n, d)| {
                (
                    *n,
                    overrides
                        .iter()
                        .find(|(k, _)| k == n)
                        .map(|(_, v)| *v)
                        .unwrap_or(*d),
                )
            })
            .collect())
    }

    /// The WGSL actually compiled: `enable` directives first, then one `const` per host constant, then the file
    /// after the preprocessor (`preprocess`: `#include`, `#if`, `#unroll`).
    pub fn compose(&self, consts: &[(&str, u32)]) -> String {
        let mut head = String::new();
        let mut body = String::with_capacity(self.source.len() + 256);
        for line in preprocess(self.source, consts) {
            let dst = if line.trim_start().starts_with("enable ") {
                &mut head
            } else {
                &mut body
            };
            dst.push_str(&line);
            dst.push('\n');
        }
        for (n, v) in consts {
            head.push_str(&format!("const {n}: u32 = {v}u;\n"));
        }
        for (n, v) in self.floats {
            head.push_str(&format!("const {n}: f32 = {};\n", f32_literal(*v)));
        }
        head + &body
    }

    /// Parse and validate with naga (no device needed).
    pub fn validate(&self, consts: &[(&str, u32)]) -> Result<naga::Module> {
        let src = self.compose(consts);
        let module = naga::front::wgsl::parse_str(&src).map_err(|e| {
            Error::kernel(self.name, format!("WGSL parse: {}", e.emit_to_string(&src)))
        })?;
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::all(),
        )
        .validate(&module)
        .map_err(|e| {
            Error::kernel(
                self.name,
                format!("WGSL validation: {}", e.emit_to_string(&src)),
            )
        })?;
        Ok(module)
    }
}

/// The registry's preprocessor, line based, blocks nestable:
/// - `#include "name.wgsl"` pastes a snippet from `INCLUDES` (which may hold directives itself);
/// - `#if NAME` … [`#else` …] `#end` keeps the first part when host constant NAME is non-zero, else the second:
///   an optional feature's code (subgroup builtins, say) never reaches a device that lacks the feature;
/// - `#unroll i N` … `#end` repeats the body for i = 0 .. N-1 with every `{i}` replaced by the number (N a host
///   constant or a literal). Software adapters (lavapipe) keep only fully unrolled, named registers out of
///   memory; WGSL has no unroll attribute, and NIR declines to unroll large loops.
///
/// A malformed directive is left as written, so naga reports it with its line.
pub fn preprocess(source: &str, consts: &[(&str, u32)]) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for line in source.lines() {
        match line.trim().strip_prefix("#include ") {
            Some(name) => {
                let name = name.trim().trim_matches('"');
                match INCLUDES.iter().find(|(n, _)| *n == name) {
                    Some((_, src)) => lines.extend(src.lines().map(str::to_string)),
                    None => lines.push(line.to_string()),
                }
            }
            None => lines.push(line.to_string()),
        }
    }
    let refs: Vec<&str> = lines.iter().map(String::as_str).collect();
    expand(&refs, consts)
}

fn lookup(consts: &[(&str, u32)], word: &str) -> Option<u32> {
    consts
        .iter()
        .find(|(k, _)| *k == word)
        .map(|(_, v)| *v)
        .or_else(|| word.parse().ok())
}

/// Index of the `#end` closing the block opened at `lines[open]`, and of its `#else` if any (same depth).
fn block_end(lines: &[&str], open: usize) -> Option<(usize, Option<usize>)> {
    let mut depth = 1;
    let mut els = None;
    for (j, l) in lines.iter().enumerate().skip(open + 1) {
        let t = l.trim();
        if t.starts_with("#unroll ") || t.starts_with("#if ") {
            depth += 1;
        } else if t == "#else" && depth == 1 {
            els = Some(j);
        } else if t == "#end" {
            depth -= 1;
            if depth == 0 {
                return Some((j, els));
            }
        }
    }
    None
}

fn expand(lines: &[&str], consts: &[(&str, u32)]) -> Vec<String> {
    let mut out = Vec::with_capacity(lines.len());
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim();
        if let (Some(rest), Some((end, None))) = (t.strip_prefix("#unroll "), block_end(lines, i)) {
            let mut parts = rest.split_whitespace();
            if let (Some(var), Some(n)) =
                (parts.next(), parts.next().and_then(|c| lookup(consts, c)))
            {
                let inner = expand(&lines[i + 1..end], consts);
                let pat = format!("{{{var}}}");
                for v in 0..n {
                    let vs = v.to_string();
                    out.extend(inner.iter().map(|l| l.replace(&pat, &vs)));
                }
                i = end + 1;
                continue;
            }
        }
        if let (Some(name), Some((end, els))) = (t.strip_prefix("#if "), block_end(lines, i)) {
            if let Some(v) = lookup(consts, name.trim()) {
                let (yes, no) = match els {
                    Some(e) => (&lines[i + 1..e], &lines[e + 1..end]),
                    None => (&lines[i + 1..end], &lines[end..end]),
                };
                out.extend(expand(if v != 0 { yes } else { no }, consts));
                i = end + 1;
                continue;
            }
        }
        out.push(lines[i].to_string());
        i += 1;
    }
    out
}

/// What a binding slot holds, from reflection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Uniform,
    Storage { read_only: bool },
}

/// A built compute pipeline with its bind-group layout, shared by every [`Kernel`] handle to it.
pub struct CompiledKernel {
    pub name: String,
    pub(crate) id: u64,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    /// Slots in binding order 0..n (bindings must be dense).
    pub slots: Vec<Slot>,
    /// Byte size of the uniform `Params` at binding 0 (from naga's layouter), when the shader has one: the
    /// layout's minimum binding size, and the only params length `Stage::dispatch` accepts.
    pub uniform_size: Option<u64>,
    pub workgroup_size: [u32; 3],
}

/// A kernel whose uniform `Params` is the Rust type `P`: [`Stage::dispatch`](crate::gpu::Stage::dispatch) takes a
/// `&P` for it and nothing else. Cloning it clones one `Arc`.
pub struct Kernel<P> {
    compiled: Arc<CompiledKernel>,
    _params: PhantomData<fn(&P)>,
}

impl<P> Clone for Kernel<P> {
    fn clone(&self) -> Self {
        Kernel {
            compiled: self.compiled.clone(),
            _params: PhantomData,
        }
    }
}

impl<P> std::ops::Deref for Kernel<P> {
    type Target = CompiledKernel;
    fn deref(&self) -> &CompiledKernel {
        &self.compiled
    }
}

/// (the `ShaderSpec`'s address, entry point, constants).
type KernelKey = (usize, String, Vec<(&'static str, u32)>);

/// Most bindings a kernel may declare (the widest, batchnorm, has 13): bind keys are fixed arrays, so a lookup
/// allocates nothing.
pub(crate) const MAX_BIND_SLOTS: usize = 16;

/// A bind group's identity: the kernel's id, the slot count and, per slot, (buffer allocation address, offset,
/// size); unused slots are zero.
pub(crate) type BindKey = (u64, usize, [(usize, u64, u64); MAX_BIND_SLOTS]);

/// Most bind groups kept; past it the least recently used quarter goes (dead buffers' groups first).
const BIND_CACHE_CAP: usize = 16384;

struct BindEntry {
    group: wgpu::BindGroup,
    /// The slots' buffers, held weakly: while the entry lives, an address in its key cannot be reused by another
    /// buffer (the `Arc` allocation outlives its last strong reference as long as a `Weak` does), so a key match
    /// is the same buffer; a failed upgrade marks the entry dead.
    buffers: Vec<std::sync::Weak<wgpu::Buffer>>,
    last_used: u64,
}

/// Bounded LRU of bind groups, keyed by buffer addresses (no buffer handles cloned for a lookup).
#[derive(Default)]
pub(crate) struct BindCache {
    map: HashMap<BindKey, BindEntry>,
    tick: u64,
}

impl BindCache {
    pub(crate) fn key(kernel: u64, slots: &[(&Arc<wgpu::Buffer>, u64, u64)]) -> BindKey {
        let mut a = [(0usize, 0u64, 0u64); MAX_BIND_SLOTS];
        for (d, (b, off, size)) in a.iter_mut().zip(slots) {
            *d = (Arc::as_ptr(b) as usize, *off, *size);
        }
        (kernel, slots.len(), a)
    }

    pub(crate) fn get(&mut self, key: &BindKey) -> Option<wgpu::BindGroup> {
        self.tick += 1;
        let e = self.map.get_mut(key)?;
        e.last_used = self.tick;
        Some(e.group.clone())
    }

    pub(crate) fn insert(
        &mut self,
        key: BindKey,
        group: wgpu::BindGroup,
        buffers: Vec<std::sync::Weak<wgpu::Buffer>>,
    ) {
        if self.map.len() >= BIND_CACHE_CAP {
            self.evict(BIND_CACHE_CAP / 4);
        }
        self.tick += 1;
        self.map.insert(
            key,
            BindEntry {
                group,
                buffers,
                last_used: self.tick,
            },
        );
    }

    /// Drop at least `n` entries: those with a dropped buffer, then the least recently used.
    fn evict(&mut self, n: usize) {
        self.map
            .retain(|_, e| e.buffers.iter().all(|w| w.strong_count() > 0));
        let excess = (self.map.len() + n).saturating_sub(BIND_CACHE_CAP);
        if excess == 0 {
            return;
        }
        let mut ticks: Vec<u64> = self.map.values().map(|e| e.last_used).collect();
        ticks.sort_unstable();
        let cut = ticks[excess.min(ticks.len()) - 1];
        self.map.retain(|_, e| e.last_used > cut);
    }
}

/// A `Context::kernel` call already answered: its arguments as given and the pipeline they resolved to.
pub(crate) struct FastEntry {
    spec: usize,
    entry: String,
    overrides: Vec<(String, u32)>,
    pub(crate) kernel: Arc<CompiledKernel>,
}

impl FastEntry {
    pub(crate) fn new(
        spec: usize,
        entry: &str,
        overrides: &[(&str, u32)],
        kernel: Arc<CompiledKernel>,
    ) -> FastEntry {
        FastEntry {
            spec,
            entry: entry.to_string(),
            overrides: overrides.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
            kernel,
        }
    }

    pub(crate) fn is(&self, spec: usize, entry: &str, overrides: &[(&str, u32)]) -> bool {
        self.spec == spec
            && self.entry == entry
            && self.overrides.len() == overrides.len()
            && self
                .overrides
                .iter()
                .zip(overrides)
                .all(|((n, v), (m, w))| n == m && v == w)
    }
}

fn fast_hash(spec: usize, entry: &str, overrides: &[(&str, u32)]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    spec.hash(&mut h);
    entry.hash(&mut h);
    overrides.hash(&mut h);
    h.finish()
}

#[derive(Default)]
pub(crate) struct Registry {
    kernels: Mutex<HashMap<KernelKey, Arc<CompiledKernel>>>,
    /// `Context::kernel`'s calls by a hash of their arguments (each bucket checked exactly).
    fast: Mutex<HashMap<u64, Vec<FastEntry>>>,
    pub(crate) bind_groups: Mutex<BindCache>,
    /// Stage label → its plan (`StagePlan`): what the stage recorded last time, reused where this time matches.
    pub(crate) stage_plans: Mutex<HashMap<String, StagePlan>>,
    next_id: AtomicU64,
}

/// One dispatch's uniform in a stage's plan.
pub(crate) struct PlannedUniform {
    pub(crate) buf: Arc<wgpu::Buffer>,
    /// The params last written to `buf` (its bound size is `bytes.len()` rounded up to 16).
    pub(crate) bytes: Vec<u8>,
}

/// One dispatch's bind group in a stage's plan, with its key and its buffers held weakly (as `BindEntry` does:
/// while the plan holds them, a key match is the same buffers).
pub(crate) struct PlannedBind {
    pub(crate) key: BindKey,
    pub(crate) group: wgpu::BindGroup,
    pub(crate) buffers: [std::sync::Weak<wgpu::Buffer>; MAX_BIND_SLOTS],
}

impl PlannedBind {
    /// The plan's group, when `key` is its key and every buffer in it is still alive.
    pub(crate) fn matches(&self, key: &BindKey) -> bool {
        self.key == *key && self.buffers[..key.1].iter().all(|b| b.strong_count() > 0)
    }
}

/// The i-th dispatch of a stage as last recorded.
#[derive(Default)]
pub(crate) struct PlannedDispatch {
    /// Its own uniform buffer (queue writes land before the whole submission, not in command order, so two
    /// dispatches never share one), rewritten only when the params changed.
    pub(crate) uniform: Option<PlannedUniform>,
    pub(crate) bind: Option<PlannedBind>,
}

/// A stage label's plan, built by its first recording and checked, entry by entry, by every later one: the j-th
/// kernel lookup (`Stage::kernel`) and the i-th dispatch's uniform and bind group. A steady-state frame finds
/// every entry equal and so takes no registry lock, allocates no bind group and writes no uniform per dispatch;
/// an entry that differs is rebuilt in place through the shared caches.
#[derive(Default)]
pub(crate) struct StagePlan {
    pub(crate) dispatches: Vec<PlannedDispatch>,
    pub(crate) kernels: Vec<FastEntry>,
}

/// Most stage labels with a plan; past it the plans are dropped and rebuilt (labels are a fixed set in the
/// pipelines, so this bounds only a caller that makes labels per call).
pub(crate) const STAGE_PLAN_CAP: usize = 256;

impl Registry {
    /// Compute pipelines built so far (one per kernel and constant set).
    pub(crate) fn pipelines(&self) -> usize {
        self.kernels.lock().map(|k| k.len()).unwrap_or(0)
    }
}

/// Binding slots of group 0, in binding order, from a naga module.
pub fn reflect_slots(name: &str, module: &naga::Module) -> Result<Vec<Slot>> {
    let mut found: Vec<(u32, Slot)> = Vec::new();
    for (_, var) in module.global_variables.iter() {
        let Some(b) = &var.binding else { continue };
        if b.group != 0 {
            return Err(Error::kernel(
                name,
                format!("binding group {} used; only group 0 is supported", b.group),
            ));
        }
        let slot = match var.space {
            naga::AddressSpace::Uniform => Slot::Uniform,
            naga::AddressSpace::Storage { access } => Slot::Storage {
                read_only: !access.contains(naga::StorageAccess::STORE),
            },
            other => {
                return Err(Error::kernel(
                    name,
                    format!("unsupported binding space {other:?}"),
                ))
            }
        };
        found.push((b.binding, slot));
    }
    found.sort_by_key(|(b, _)| *b);
    if found.len() > MAX_BIND_SLOTS {
        return Err(Error::kernel(
            name,
            format!(
                "{} bindings, more than the {MAX_BIND_SLOTS} a kernel may have",
                found.len()
            ),
        ));
    }
    for (i, (b, _)) in found.iter().enumerate() {
        if *b as usize != i {
            return Err(Error::kernel(
                name,
                format!("bindings must be dense from 0; found binding {b} at slot {i}"),
            ));
        }
    }
    Ok(found.into_iter().map(|(_, s)| s).collect())
}

/// A shader's spec and its address (the kernel caches' identity for it), checked on every kernel lookup before
/// any cache: a cached pipeline must not be handed out under another params type.
pub(crate) fn checked_spec<P: bytemuck::Pod>(
    shader: &'static Shader<P>,
) -> Result<(&'static ShaderSpec, usize)> {
    let spec = shader.spec();
    if (spec.params.type_id)() != std::any::TypeId::of::<P>() {
        return Err(Error::kernel(
            spec.name,
            format!(
                "the ShaderSpec's params layout is {}, not the Shader's params type {}",
                spec.params.rust_type,
                std::any::type_name::<P>()
            ),
        ));
    }
    Ok((spec, spec as *const ShaderSpec as usize))
}

impl<P> Kernel<P> {
    pub(crate) fn compiled(&self) -> &Arc<CompiledKernel> {
        &self.compiled
    }

    pub(crate) fn from_compiled(compiled: Arc<CompiledKernel>) -> Kernel<P> {
        Kernel {
            compiled,
            _params: PhantomData,
        }
    }
}

impl Context {
    /// The pipeline for `entry` of `shader` with constants `overrides` (defaults otherwise), built once and cached.
    pub fn kernel<P: bytemuck::Pod>(
        &self,
        shader: &'static Shader<P>,
        entry: &str,
        overrides: &[(&str, u32)],
    ) -> Result<Kernel<P>> {
        let (spec, spec_addr) = checked_spec(shader)?;
        // The per-dispatch path: a call made before with these very arguments finds its pipeline without
        // allocating (no key String, no resolved constant list).
        let fast = fast_hash(spec_addr, entry, overrides);
        if let Some(k) = self
            .registry
            .fast
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&fast)
            .and_then(|v| v.iter().find(|e| e.is(spec_addr, entry, overrides)))
        {
            return Ok(Kernel {
                compiled: k.kernel.clone(),
                _params: PhantomData,
            });
        }
        let k = self.kernel_slow(spec, entry, overrides)?;
        self.registry
            .fast
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(fast)
            .or_default()
            .push(FastEntry::new(
                spec_addr,
                entry,
                overrides,
                k.compiled.clone(),
            ));
        Ok(k)
    }

    fn kernel_slow<P: bytemuck::Pod>(
        &self,
        spec: &'static ShaderSpec,
        entry: &str,
        overrides: &[(&str, u32)],
    ) -> Result<Kernel<P>> {
        let consts = spec.resolve(overrides)?;
        // Keyed by the spec's address (a `static`), so two specs sharing a name never share a pipeline.
        let key: KernelKey = (
            spec as *const ShaderSpec as usize,
            entry.to_string(),
            consts.clone(),
        );
        if let Some(k) = self
            .registry
            .kernels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
        {
            return Ok(Kernel {
                compiled: k.clone(),
                _params: PhantomData,
            });
        }
        let kname = format!("{}::{}", spec.name, entry);
        let module = spec.validate(&consts)?;
        let ep = module
            .entry_points
            .iter()
            .find(|e| e.name == entry && e.stage == naga::ShaderStage::Compute)
            .ok_or_else(|| Error::kernel(&kname, "no compute entry point of that name"))?;
        let workgroup_size = ep.workgroup_size;
        let slots = reflect_slots(&kname, &module)?;
        let uniform_size = reflect_uniform(&module).map(|(size, _)| size as u64);
        let src = spec.compose(&consts);
        let k = self.scoped(&kname, || {
            let sm = self
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(&kname),
                    source: wgpu::ShaderSource::Wgsl(src.into()),
                });
            let entries: Vec<wgpu::BindGroupLayoutEntry> = slots
                .iter()
                .enumerate()
                .map(|(i, s)| wgpu::BindGroupLayoutEntry {
                    binding: i as u32,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match s {
                            Slot::Uniform => wgpu::BufferBindingType::Uniform,
                            Slot::Storage { read_only } => wgpu::BufferBindingType::Storage {
                                read_only: *read_only,
                            },
                        },
                        has_dynamic_offset: false,
                        min_binding_size: match s {
                            Slot::Uniform => uniform_size.and_then(wgpu::BufferSize::new),
                            Slot::Storage { .. } => None,
                        },
                    },
                    count: None,
                })
                .collect();
            let layout = self
                .device
                .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(&kname),
                    entries: &entries,
                });
            let pl = self
                .device
                .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(&kname),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
            let pipeline = self
                .device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&kname),
                    layout: Some(&pl),
                    module: &sm,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                });
            CompiledKernel {
                name: kname.clone(),
                id: self.registry.next_id.fetch_add(1, Ordering::Relaxed),
                pipeline,
                layout,
                slots: slots.clone(),
                uniform_size,
                workgroup_size,
            }
        })?;
        let k = Arc::new(k);
        self.registry
            .kernels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key, k.clone());
        Ok(Kernel {
            compiled: k,
            _params: PhantomData,
        })
    }
}
