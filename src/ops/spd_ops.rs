//! Small row kernels of the Snowflake SPD stage (`shaders/spd_ops.wgsl`), all on row-major `[rows, C]` tensors:
//! channel concatenation with row repetition or broadcast (`pack_into`), the per-channel max over all rows
//! (`colmax`), and the child points X\[n\] + tanh(δ\[n·r + j\]) / radius^s (`child_points`). CPU references beside.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static SPD_OPS: Shader<Params> = Shader::new(ShaderSpec {
    name: "spd_ops",
    source: include_str!("../../shaders/spd_ops.wgsl"),
    consts: &[("WG", WG)],
    floats: &[],
    params: params_layout!(Params {
        rows,
        w,
        src_ld,
        dst_ld,
        off,
        div,
        mode,
        scale
    }),
});

const WG: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    rows: u32,
    w: u32,
    src_ld: u32,
    dst_ld: u32,
    off: u32,
    div: u32,
    mode: u32,
    scale: f32,
}

/// Where `pack_into` reads a column block from.
#[derive(Clone, Copy)]
pub enum PackSrc<'a> {
    /// Row r of the destination takes row r / `div` of the tensor (`div` = 1: same rows; r_up: nearest upsample;
    /// the destination's row count: one row broadcast).
    Rows { t: &'a Tensor, div: usize },
    /// Zeros of the given width.
    Zeros(usize),
}

/// Write `src` into columns `off..off + w` of `dst` `[rows, ld]`.
pub fn pack_into(st: &mut Stage, dst: &Tensor, off: usize, src: PackSrc) -> Result<()> {
    let ld = dst.dim_back(0);
    let rows = dst.numel() / ld.max(1);
    let (t, w, div, mode) = match src {
        PackSrc::Rows { t, div } => {
            let w = t.dim_back(0);
            let src_rows = t.numel() / w.max(1);
            if div == 0 || rows.div_ceil(div) > src_rows {
                return Err(Error::shape(
                    "pack",
                    format!("source {:?} cannot fill {rows} rows at 1/{div}", t.shape),
                ));
            }
            (t, w, div, 0)
        }
        PackSrc::Zeros(w) => (dst, w, 1, 1),
    };
    if off + w > ld {
        return Err(Error::shape(
            "pack",
            format!(
                "{w} columns at {off} do not fit rows of {ld} ({:?})",
                dst.shape
            ),
        ));
    }
    let p = Params {
        rows: rows as u32,
        w: w as u32,
        src_ld: w as u32,
        dst_ld: ld as u32,
        off: off as u32,
        div: div as u32,
        mode,
        scale: 1.0,
    };
    let k = st.kernel(&SPD_OPS, "pack", &[])?;
    // In zero mode the source slot is unused; any read-only buffer other than dst would do, but a storage buffer
    // bound read-only and read-write in one dispatch is a conflict, so bind a 1-element scratch.
    if mode == 1 {
        let scratch = st.alloc_f32(&[1])?;
        return st.dispatch_linear(
            &k,
            &p,
            &[&scratch, &scratch, dst],
            ((rows * w) as u32).div_ceil(WG),
        );
    }
    st.dispatch_linear(&k, &p, &[t, t, dst], ((rows * w) as u32).div_ceil(WG))
}

/// `[C]` = max over the rows of `x` `[rows, C]`.
pub fn colmax(st: &mut Stage, x: &Tensor) -> Result<Tensor> {
    let c = x.dim_back(0);
    let rows = x.numel() / c.max(1);
    if c == 0 || rows == 0 {
        return Err(Error::shape("colmax", format!("empty input {:?}", x.shape)));
    }
    let out = st.alloc_f32(&[c])?;
    let p = Params {
        rows: rows as u32,
        w: c as u32,
        src_ld: c as u32,
        dst_ld: 1,
        off: 0,
        div: 1,
        mode: 0,
        scale: 1.0,
    };
    let k = st.kernel(&SPD_OPS, "colmax", &[])?;
    st.dispatch_linear(&k, &p, &[x, x, &out], c as u32)?;
    Ok(out)
}

/// Child points `[n·r, 3]`: row n·r + j = parent\[n\] + tanh(delta\[n·r + j\]) / scale.
pub fn child_points(
    st: &mut Stage,
    parent: &Tensor,
    delta: &Tensor,
    r: usize,
    scale: f32,
) -> Result<Tensor> {
    let n = parent.numel() / 3;
    if parent.dim_back(0) != 3 || delta.dim_back(0) != 3 || delta.numel() != n * r * 3 || r == 0 {
        return Err(Error::shape(
            "child_points",
            format!(
                "parents {:?}, offsets {:?}: expected [n, 3] and [n·{r}, 3]",
                parent.shape, delta.shape
            ),
        ));
    }
    let out = st.alloc_f32(&[n * r, 3])?;
    let p = Params {
        rows: (n * r) as u32,
        w: 3,
        src_ld: 3,
        dst_ld: 3,
        off: 0,
        div: r as u32,
        mode: 0,
        scale,
    };
    let k = st.kernel(&SPD_OPS, "child_points", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[parent, delta, &out],
        ((n * r * 3) as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// CPU reference of `pack_into` (a `None` source is zeros of that width): the concatenation `[rows, Σ w]`.
pub fn pack_cpu(rows: usize, parts: &[(Option<&[f32]>, usize, usize)]) -> Vec<f32> {
    let ld: usize = parts.iter().map(|p| p.1).sum();
    let mut out = vec![0f32; rows * ld];
    let mut off = 0;
    for &(src, w, div) in parts {
        if let Some(s) = src {
            for r in 0..rows {
                let sr = r / div;
                out[r * ld + off..r * ld + off + w].copy_from_slice(&s[sr * w..sr * w + w]);
            }
        }
        off += w;
    }
    out
}

/// CPU reference of `colmax`.
pub fn colmax_cpu(x: &[f32], c: usize) -> Vec<f32> {
    let mut m = vec![f32::MIN; c];
    for row in x.chunks(c) {
        for (a, &v) in m.iter_mut().zip(row) {
            *a = a.max(v);
        }
    }
    m
}

/// CPU reference of `child_points`.
pub fn child_points_cpu(parent: &[f32], delta: &[f32], r: usize, scale: f32) -> Vec<f32> {
    delta
        .iter()
        .enumerate()
        .map(|(g, &d)| parent[(g / 3 / r) * 3 + g % 3] + d.tanh() / scale)
        .collect()
}
