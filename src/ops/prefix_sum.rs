//! The u32 exclusive prefix sum (`shaders/prefix_sum.wgsl`), block-wise with a recursion on block sums, and its
//! CPU reference. The radix sort (`ops::radix_sort`) scans its digit histograms with it; the splat renderer and
//! `scatter_pool` scan their counts. It shares the sort's `Params` and `SortConfig` (one block shape for both).

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::radix_sort::{check_u32, Params, SortConfig};
use crate::params_layout;
use crate::{Error, Result};

pub static PREFIX_SUM: Shader<Params> = Shader::new(ShaderSpec {
    name: "prefix_sum",
    source: include_str!("../../shaders/prefix_sum.wgsl"),
    consts: &[("WG", 256), ("EPT", 4)],
    floats: &[],
    params: params_layout!(Params {
        n,
        shift,
        nblocks,
        _pad
    }),
});

/// Exclusive prefix sum of the first `n` elements of `input` (u32, saturating at `u32::MAX` so that an overflow is
/// visible). Returns (sums \[n\], total \[1\]).
pub fn exclusive_scan(
    st: &mut Stage,
    input: &Tensor,
    n: usize,
    cfg: SortConfig,
) -> Result<(Tensor, Tensor)> {
    check_u32("exclusive_scan", input, n)?;
    if n > u32::MAX as usize {
        return Err(Error::shape(
            "exclusive_scan",
            format!("{n} elements is over u32"),
        ));
    }
    let out = st.alloc(&[n.max(1)], DType::U32)?;
    if n == 0 {
        st.zero(&out);
        return Ok((out.clone(), out));
    }
    let total = scan_level(st, input, &out, n as u32, cfg)?;
    Ok((out, total))
}

/// Scans `input[..n]` into `out`; returns a one-element tensor holding the total.
fn scan_level(
    st: &mut Stage,
    input: &Tensor,
    out: &Tensor,
    n: u32,
    cfg: SortConfig,
) -> Result<Tensor> {
    let nblocks = n.div_ceil(cfg.block());
    let sums = st.alloc(&[nblocks as usize], DType::U32)?;
    let k = st.kernel(&PREFIX_SUM, "scan_blocks", &cfg.consts())?;
    let p = Params {
        n,
        shift: 0,
        nblocks,
        _pad: 0,
    };
    st.dispatch_linear(&k, &p, &[input, out, &sums], nblocks)?;
    if nblocks == 1 {
        return Ok(sums);
    }
    let scanned = st.alloc(&[nblocks as usize], DType::U32)?;
    let total = scan_level(st, &sums, &scanned, nblocks, cfg)?;
    let k = st.kernel(&PREFIX_SUM, "add_offsets", &cfg.consts())?;
    st.dispatch_linear(&k, &p, &[input, out, &scanned], nblocks)?;
    Ok(total)
}

/// CPU reference for `exclusive_scan`: (prefix sums, total), saturating.
pub fn exclusive_scan_cpu(v: &[u32]) -> (Vec<u32>, u32) {
    let mut acc = 0u32;
    let out = v
        .iter()
        .map(|&x| {
            let o = acc;
            acc = acc.saturating_add(x);
            o
        })
        .collect();
    (out, acc)
}
