//! Indirect dispatch arguments written on the device (`shaders/indirect_args.wgsl`), with their CPU reference.
//!
//! A stage whose size is a count computed earlier in the same submission (the renderer's tile intersections, the
//! total of a prefix sum) dispatches over it with [`Stage::dispatch_indirect`] instead of reading the count back:
//! one single-thread dispatch clamps the count to the capacity of the buffers that were allocated for it and writes
//! the workgroup counts for up to four group sizes. The kernels dispatched this way read the clamped count from
//! `count` to bound their indices (the 2-D split can add up to `x - 1` idle groups).

use crate::gpu::{split_groups, DType, Shader, ShaderSpec, Stage, Tensor, MAX_GROUPS_PER_DIM};
use crate::params_layout;
use crate::{Error, Result};

pub static INDIRECT_ARGS: Shader<Params> = Shader::new(ShaderSpec {
    name: "indirect_args",
    source: include_str!("../../shaders/indirect_args.wgsl"),
    consts: &[("MAX_GROUPS", MAX_GROUPS_PER_DIM)],
    floats: &[],
    params: params_layout!(Params {
        capacity,
        n_args,
        empty_on_overflow,
        _p,
        per_group
    }),
});

/// Group sizes one call can serve (the uniform's `per_group: vec4<u32>`).
pub const MAX_ARGS: usize = 4;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    capacity: u32,
    n_args: u32,
    empty_on_overflow: u32,
    _p: u32,
    per_group: [u32; 4],
}

/// What a total over the capacity becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnOverflow {
    /// The capacity: the stages run over as much as the buffers hold.
    Clamp,
    /// Zero: the stages do nothing (the caller detects the overflow from the total and records the work again).
    Empty,
}

/// What [`indirect_args`] wrote: the clamped count (\[1\] u32) and 3 u32 of workgroup counts per group size.
pub struct IndirectArgs {
    pub count: Tensor,
    pub args: Tensor,
}

impl IndirectArgs {
    /// Element offset of the arguments for the `k`-th group size (for [`Stage::dispatch_indirect`]).
    pub fn at(k: usize) -> usize {
        3 * k
    }
}

/// Records the dispatch that turns `total[0]` (u32, on the device) into min(total, `capacity`) (or 0 over the
/// capacity, with [`OnOverflow::Empty`]) and the workgroup counts of ⌈that / g⌉ groups for each `g` in `per_group`.
pub fn indirect_args(
    st: &mut Stage,
    total: &Tensor,
    capacity: u32,
    overflow: OnOverflow,
    per_group: &[u32],
) -> Result<IndirectArgs> {
    if total.dtype != DType::U32 || total.numel() < 1 {
        return Err(Error::shape(
            "indirect_args",
            format!(
                "total must be ≥ 1 u32, got {:?} {:?}",
                total.shape, total.dtype
            ),
        ));
    }
    if per_group.is_empty() || per_group.len() > MAX_ARGS || per_group.contains(&0) {
        return Err(Error::shape(
            "indirect_args",
            format!("1 to {MAX_ARGS} non-zero group sizes, got {per_group:?}"),
        ));
    }
    let count = st.alloc(&[1], DType::U32)?;
    let args = st.alloc(&[3 * per_group.len()], DType::U32)?;
    let mut pg = [1u32; 4];
    pg[..per_group.len()].copy_from_slice(per_group);
    let p = Params {
        capacity,
        n_args: per_group.len() as u32,
        empty_on_overflow: (overflow == OnOverflow::Empty) as u32,
        _p: 0,
        per_group: pg,
    };
    let k = st.kernel(&INDIRECT_ARGS, "indirect_args", &[])?;
    st.dispatch(&k, &p, &[total, &count, &args], [1, 1, 1])?;
    Ok(IndirectArgs { count, args })
}

/// CPU reference: (the live count, the workgroup counts per group size; (0, 1, 1) for none).
pub fn indirect_args_cpu(
    total: u32,
    capacity: u32,
    overflow: OnOverflow,
    per_group: &[u32],
) -> (u32, Vec<[u32; 3]>) {
    let live = if overflow == OnOverflow::Empty && total > capacity {
        0
    } else {
        total.min(capacity)
    };
    let args = per_group
        .iter()
        .map(|&g| match live.div_ceil(g) {
            0 => [0, 1, 1],
            n => split_groups(n),
        })
        .collect();
    (live, args)
}
