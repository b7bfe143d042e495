//! Rows of a tensor picked by an index list that lives on the device (`shaders/gather_rows.wgsl`), with its CPU
//! reference: the GPU post-processing's way to bring each kept grasp's network row back beside the ranked list
//! (`ops::grasp_rank`'s output holds the indices), without reading every row back.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

const WG: u32 = 256;

pub static GATHER_ROWS: Shader<Params> = Shader::new(ShaderSpec {
    name: "gather_rows",
    source: include_str!("../../shaders/gather_rows.wgsl"),
    consts: &[("WG", WG)],
    floats: &[],
    params: params_layout!(Params {
        width,
        src_rows,
        cap,
        count_word,
        first,
        stride,
        _p0,
        _p1
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    width: u32,
    src_rows: u32,
    cap: u32,
    count_word: u32,
    first: u32,
    stride: u32,
    _p0: u32,
    _p1: u32,
}

/// Where an index list lies in a block of u32 words: the count at `count_word`, entry k at `first + k·stride`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IndexList {
    pub count_word: usize,
    pub first: usize,
    pub stride: usize,
}

/// CPU reference: `cap` rows of `width` words; row k = `src` row `index(k)` for k < min(count, cap), zeros past
/// the count or for an index past `src`'s rows.
pub fn gather_rows_cpu(
    list: &[u32],
    at: IndexList,
    src: &[u32],
    width: usize,
    cap: usize,
) -> Vec<u32> {
    let rows = src.len() / width.max(1);
    let count = (list[at.count_word] as usize).min(cap);
    let mut out = vec![0u32; cap * width];
    for k in 0..count {
        let i = list[at.first + k * at.stride] as usize;
        if i < rows {
            out[k * width..(k + 1) * width].copy_from_slice(&src[i * width..(i + 1) * width]);
        }
    }
    out
}

/// Record `dst` [cap, width] (any 32-bit type) = the rows of `src` [rows, width] that `list` names (`at`).
pub fn gather_rows(
    st: &mut Stage,
    list: &Tensor,
    at: IndexList,
    src: &Tensor,
    dst: &Tensor,
) -> Result<()> {
    let (rows, width) = match src.shape.len() {
        1 => (src.shape[0], 1),
        2 => (src.shape[0], src.shape[1]),
        _ => (0, 0),
    };
    let cap = dst.numel() / width.max(1);
    let last = at.first + cap.saturating_sub(1) * at.stride;
    if width == 0
        || rows == 0
        || cap == 0
        || dst.numel() != cap * width
        || at.count_word >= list.numel()
        || last >= list.numel()
        || [src.dtype, dst.dtype, list.dtype]
            .iter()
            .any(|d| d.size() != 4)
    {
        return Err(Error::shape(
            "gather_rows",
            format!(
                "src {:?}, dst {:?}, a list of {} words at {at:?}: expected src [rows, width], dst [cap, width] \
                 and every index word inside the list, all 32-bit",
                src.shape,
                dst.shape,
                list.numel()
            ),
        ));
    }
    let w32 =
        |v: usize| u32::try_from(v).map_err(|_| Error::shape("gather_rows", "sizes past 2³²"));
    let p = Params {
        width: w32(width)?,
        src_rows: w32(rows)?,
        cap: w32(cap)?,
        count_word: w32(at.count_word)?,
        first: w32(at.first)?,
        stride: w32(at.stride)?,
        _p0: 0,
        _p1: 0,
    };
    let k = st.kernel(&GATHER_ROWS, "gather_rows", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[list, src, dst],
        w32((cap * width).div_ceil(WG as usize))?,
    )
}
