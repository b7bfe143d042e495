//! GPU radix sort of (u32 key, u32 value) pairs (`shaders/radix_sort.wgsl`), built on the u32 exclusive prefix sum
//! of `ops::prefix_sum`, with its CPU reference.
//!
//! The sort is a stable LSD radix sort, 4 bits per pass (histogram per block → exclusive scan of the digit-major
//! histogram → stable scatter), over only the low `bits` bits of the key, so a key known to be < 2¹¹ costs 3 passes
//! rather than 8. Stability makes two sorts compose: sorting by depth and then stably by tile gives (tile, depth)
//! order without a 64-bit key. Blocks are `WG·EPT` elements; dispatches over 65535 workgroups go 2-D.
//! `sort_pairs_counted` sorts a count that lives on the device (indirect dispatch over capacity-sized buffers).

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::indirect_args::{indirect_args, IndirectArgs, OnOverflow};
use crate::ops::prefix_sum::exclusive_scan;
use crate::params_layout;
use crate::{Error, Result};

/// Digits per pass (4 bits): the kernel's histogram width; the host sizes the histogram with it.
pub const RADIX: u32 = 16;

pub static RADIX_SORT: Shader<Params> = Shader::new(ShaderSpec {
    name: "radix_sort",
    source: include_str!("../../shaders/radix_sort.wgsl"),
    consts: &[("WG", 256), ("EPT", 4), ("RADIX", RADIX), ("COUNTED", 0)],
    floats: &[],
    params: params_layout!(Params {
        n,
        shift,
        nblocks,
        _pad
    }),
});

/// Workgroup shape of the sort and scan kernels. The default is 256 threads × 4 elements; tests use small blocks
/// to reach the 2-D dispatch path with modest sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SortConfig {
    pub wg: u32,
    pub ept: u32,
}

impl Default for SortConfig {
    fn default() -> Self {
        SortConfig { wg: 256, ept: 4 }
    }
}

impl SortConfig {
    /// The shape for this adapter. On lavapipe (software), fewer, longer threads win because every workgroup
    /// barrier is emulated: a 4M-pair 16-bit sort took 5.4 s at 256×4 and 2.2 s at 64×32 (2 shared cores). On
    /// hardware the default 256×4 keeps reads close to coalesced; it has not been measured on a GPU here.
    pub fn for_adapter(ctx: &crate::gpu::Context) -> SortConfig {
        if ctx.software_forms() {
            SortConfig { wg: 64, ept: 32 }
        } else {
            SortConfig::default()
        }
    }
    pub(crate) fn block(self) -> u32 {
        self.wg * self.ept
    }
    pub(crate) fn consts(self) -> [(&'static str, u32); 2] {
        [("WG", self.wg), ("EPT", self.ept)]
    }
    fn counted_consts(self) -> [(&'static str, u32); 3] {
        [("WG", self.wg), ("EPT", self.ept), ("COUNTED", 1)]
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
/// The sort's and the prefix sum's uniform (`shaders/radix_sort.wgsl`, `shaders/prefix_sum.wgsl`).
pub struct Params {
    pub(crate) n: u32,
    pub(crate) shift: u32,
    pub(crate) nblocks: u32,
    pub(crate) _pad: u32,
}

pub(crate) fn check_u32(op: &str, t: &Tensor, n: usize) -> Result<()> {
    if t.dtype != DType::U32 || t.numel() < n {
        return Err(Error::shape(
            op,
            format!(
                "expected ≥ {n} u32 elements, got {:?} {:?}",
                t.shape, t.dtype
            ),
        ));
    }
    Ok(())
}

/// The arguments both sorts share: `len` u32 keys and values, at most 32 key bits, and a block the packed
/// counters can hold.
fn check_sort_args(
    name: &str,
    keys: &Tensor,
    vals: &Tensor,
    len: usize,
    bits: u32,
    cfg: SortConfig,
) -> Result<()> {
    // The op's name is formatted only for an error: a frame sorts several times.
    for (what, t) in [("keys", keys), ("values", vals)] {
        if check_u32(name, t, len).is_err() {
            check_u32(&format!("{name} {what}"), t, len)?;
        }
    }
    if bits > 32 || len > u32::MAX as usize {
        return Err(Error::shape(
            name,
            format!("bits {bits} > 32 or {len} elements over u32"),
        ));
    }
    if cfg.block() > 65535 {
        return Err(Error::shape(
            name,
            "block of more than 65535 elements overflows the packed counters",
        ));
    }
    Ok(())
}

/// Sorts the first `n` (key, value) pairs by the low 4·⌈bits/4⌉ bits of the key, stably. Returns new tensors (the inputs
/// are left unchanged). Keys with higher bits set are sorted by their low bits only.
pub fn sort_pairs(
    st: &mut Stage,
    keys: &Tensor,
    vals: &Tensor,
    n: usize,
    bits: u32,
    cfg: SortConfig,
) -> Result<(Tensor, Tensor)> {
    check_sort_args("sort_pairs", keys, vals, n, bits, cfg)?;
    let len = [n.max(1)];
    let bufs = [
        (st.alloc(&len, DType::U32)?, st.alloc(&len, DType::U32)?),
        (st.alloc(&len, DType::U32)?, st.alloc(&len, DType::U32)?),
    ];
    let passes = bits.div_ceil(4).max(1);
    let nblocks = (n as u32).div_ceil(cfg.block()).max(1);
    let hist = st.alloc(&[RADIX as usize * nblocks as usize], DType::U32)?;
    let kh = st.kernel(&RADIX_SORT, "histogram", &cfg.consts())?;
    let ks = st.kernel(&RADIX_SORT, "scatter", &cfg.consts())?;
    if n == 0 {
        st.zero(&bufs[0].0);
        st.zero(&bufs[0].1);
        let [a, _] = bufs;
        return Ok(a);
    }
    for pass in 0..passes {
        let p = Params {
            n: n as u32,
            shift: 4 * pass,
            nblocks,
            _pad: 0,
        };
        let (src_k, src_v) = if pass == 0 {
            (keys, vals)
        } else {
            (
                &bufs[(pass as usize + 1) % 2].0,
                &bufs[(pass as usize + 1) % 2].1,
            )
        };
        let (dk, dv) = (&bufs[pass as usize % 2].0, &bufs[pass as usize % 2].1);
        // Both entry points share one binding set; the histogram only touches keys and hist.
        st.dispatch_linear(&kh, &p, &[src_k, src_v, &hist, dk, dv], nblocks)?;
        let (offsets, _) = exclusive_scan(st, &hist, RADIX as usize * nblocks as usize, cfg)?;
        st.dispatch_linear(&ks, &p, &[src_k, src_v, &offsets, dk, dv], nblocks)?;
    }
    let [a, b] = bufs;
    Ok(if (passes - 1).is_multiple_of(2) { a } else { b })
}

/// [`sort_pairs`] over the first min(`count[0]`, `capacity`) pairs, where `count` is a one-element u32 tensor
/// written earlier in the same submission (the number is never on the host): the histogram and scatter passes are
/// dispatched indirectly over that count's blocks and read it to bound their indices, so the work follows the live
/// count while every buffer is sized by `capacity` (the same buffers frame after frame). The first live pairs of the
/// result are exactly those [`sort_pairs`] gives for that count; the pairs past it are unspecified.
///
/// The per-pass scan runs over the capacity's whole digit-major histogram, whose entries for blocks past the count
/// stay zero (cleared once here, written by no pass), so every live pair lands where the live-sized sort puts it;
/// that scan is `RADIX / (wg·ept)` of the capacity (1/64 at the software shape).
pub fn sort_pairs_counted(
    st: &mut Stage,
    keys: &Tensor,
    vals: &Tensor,
    count: &Tensor,
    capacity: usize,
    bits: u32,
    cfg: SortConfig,
) -> Result<(Tensor, Tensor)> {
    check_sort_args("sort_pairs_counted", keys, vals, capacity, bits, cfg)?;
    check_u32("sort_pairs_counted count", count, 1)?;
    let len = [capacity.max(1)];
    let bufs = [
        (st.alloc(&len, DType::U32)?, st.alloc(&len, DType::U32)?),
        (st.alloc(&len, DType::U32)?, st.alloc(&len, DType::U32)?),
    ];
    let passes = bits.div_ceil(4).max(1);
    let nblocks = (capacity as u32).div_ceil(cfg.block()).max(1);
    let hist = st.alloc(&[RADIX as usize * nblocks as usize], DType::U32)?;
    st.zero(&hist);
    let ia = indirect_args(
        st,
        count,
        capacity as u32,
        OnOverflow::Clamp,
        &[cfg.block()],
    )?;
    let kh = st.kernel(&RADIX_SORT, "histogram", &cfg.counted_consts())?;
    let ks = st.kernel(&RADIX_SORT, "scatter", &cfg.counted_consts())?;
    for pass in 0..passes {
        let p = Params {
            n: capacity as u32,
            shift: 4 * pass,
            nblocks,
            _pad: 0,
        };
        let (src_k, src_v) = if pass == 0 {
            (keys, vals)
        } else {
            (
                &bufs[(pass as usize + 1) % 2].0,
                &bufs[(pass as usize + 1) % 2].1,
            )
        };
        let (dk, dv) = (&bufs[pass as usize % 2].0, &bufs[pass as usize % 2].1);
        let at = IndirectArgs::at(0);
        st.dispatch_indirect(
            &kh,
            &p,
            &[src_k, src_v, &hist, dk, dv, &ia.count],
            &ia.args,
            at,
        )?;
        let (offsets, _) = exclusive_scan(st, &hist, RADIX as usize * nblocks as usize, cfg)?;
        st.dispatch_indirect(
            &ks,
            &p,
            &[src_k, src_v, &offsets, dk, dv, &ia.count],
            &ia.args,
            at,
        )?;
    }
    let [a, b] = bufs;
    Ok(if (passes - 1).is_multiple_of(2) { a } else { b })
}

/// CPU reference: stable sort of the pairs by the low 4·⌈bits/4⌉ bits of the key (what the GPU passes cover).
pub fn sort_pairs_cpu(keys: &[u32], vals: &[u32], bits: u32) -> (Vec<u32>, Vec<u32>) {
    let eff = 4 * bits.div_ceil(4).max(1);
    let mask = if eff >= 32 {
        u32::MAX
    } else {
        (1u32 << eff) - 1
    };
    let mut idx: Vec<usize> = (0..keys.len()).collect();
    idx.sort_by_key(|&i| keys[i] & mask);
    (
        idx.iter().map(|&i| keys[i]).collect(),
        idx.iter().map(|&i| vals[i]).collect(),
    )
}
