//! Bilinear and bicubic resampling (`shaders/resample.wgsl`) with PyTorch semantics (`F.interpolate`,
//! align_corners=False, no antialias; bicubic is `upsample_bicubic2d` with A = −0.75). `Size::To` resizes to an
//! output size (source scale in/out); `Size::Factor` is PyTorch given `scale_factor`: output floor(in·f) and source
//! scale 1/f — the DINOv2 position-embedding interpolation (spec §3.2: factor 18.1/37 maps 37→18 with scale 37/18.1,
//! not 37/18). Planes `[P, H, W]` or channels-last `[B, H, W, C]`. CPU reference beside it. Two kernels
//! (`ResampleKernel::auto`): one invocation per output element anywhere, and on software adapters the row form
//! (`resample_rows`: uniform output row per workgroup, x taps hoisted, filtered input rows reused down R rows).

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static RESAMPLE: Shader<Params> = Shader::new(ShaderSpec {
    name: "resample",
    source: include_str!("../../shaders/resample.wgsl"),
    consts: &[("WG", 256), ("R", 16)],
    floats: &[("A", CUBIC_A)],
    params: params_layout!(Params {
        planes,
        channels,
        h,
        w,
        ho,
        wo,
        sy,
        sx,
        mode,
        chlast,
        _p
    }),
});

const WG: u32 = 256;
/// Lanes per workgroup of the row form: wide enough for a 252-wide row in 8 groups, narrow enough that an 18-wide
/// one wastes only one SIMD vector of four.
const ROWS_WG: u32 = 32;

/// Which resampling kernel runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResampleKernel {
    /// One invocation per output element.
    PerElement,
    /// Each lane one output column for `rows` consecutive output rows (3-D dispatch).
    Rows { rows: u32 },
}

impl ResampleKernel {
    /// The row form (16 rows per lane) for bilinear on software adapters, where each lane is a SIMD lane that pays
    /// for every gather and each integer division of the per-element index (llvmpipe, 256×18² → 252²: 400 → 275
    /// ms); per element elsewhere, and for bicubic, where the row form measured no faster (768×37² → 18²: 12.0 vs
    /// 12.0 ms, then 12.5 vs 7.3 ms on a loaded machine: 18-wide rows leave most of each 32-lane workgroup idle).
    pub fn auto(ctx: &crate::gpu::Context, filter: Filter) -> ResampleKernel {
        if ctx.software_forms() && filter == Filter::Bilinear {
            ResampleKernel::Rows { rows: 16 }
        } else {
            ResampleKernel::PerElement
        }
    }

    pub fn describe(&self) -> String {
        match self {
            ResampleKernel::PerElement => "per-element".into(),
            ResampleKernel::Rows { rows } => format!("rows/{rows}"),
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    planes: u32,
    channels: u32,
    h: u32,
    w: u32,
    ho: u32,
    wo: u32,
    sy: f32,
    sx: f32,
    mode: u32,
    chlast: u32,
    _p: [u32; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    Bilinear = 0,
    /// Keys cubic with A = −0.75 (PyTorch's bicubic).
    Bicubic = 1,
}

/// How the output size and source-coordinate scale are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Size {
    /// Output (height, width); scale = in/out.
    To(usize, usize),
    /// PyTorch `scale_factor=(fy, fx)` (recompute_scale_factor unset): output floor(in·f), scale = 1/f.
    Factor(f64, f64),
}

/// Where the channels are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageLayout {
    /// `[P, H, W]` (any leading dims flattened into planes, e.g. NCHW)
    Planes,
    /// `[B, H, W, C]` with C = `channels`
    ChannelsLast { channels: usize },
}

/// Output size and (sy, sx) source scales for an `h`×`w` input.
pub fn plan(h: usize, w: usize, size: Size) -> Result<(usize, usize, f64, f64)> {
    let (ho, wo, sy, sx) = match size {
        Size::To(ho, wo) => (
            ho,
            wo,
            h as f64 / ho.max(1) as f64,
            w as f64 / wo.max(1) as f64,
        ),
        Size::Factor(fy, fx) => {
            if !(fy > 0.0 && fx > 0.0 && fy.is_finite() && fx.is_finite()) {
                return Err(Error::shape(
                    "resample",
                    format!("scale factor ({fy}, {fx}) must be positive"),
                ));
            }
            (
                (h as f64 * fy).floor() as usize,
                (w as f64 * fx).floor() as usize,
                1.0 / fy,
                1.0 / fx,
            )
        }
    };
    if ho == 0 || wo == 0 || h == 0 || w == 0 {
        return Err(Error::shape(
            "resample",
            format!("{h}×{w} → {ho}×{wo}: empty image"),
        ));
    }
    Ok((ho, wo, sy, sx))
}

/// Resample `x` whose last dims are the `h`×`w` grid (planes) or `[h, w, C]` (channels-last).
pub fn resample(
    st: &mut Stage,
    x: &Tensor,
    layout: ImageLayout,
    h: usize,
    w: usize,
    size: Size,
    filter: Filter,
) -> Result<Tensor> {
    let kernel = ResampleKernel::auto(st.ctx(), filter);
    resample_with(st, x, layout, h, w, size, filter, kernel)
}

/// As `resample` with an explicit kernel. The row form falls back to the per-element kernel when its 3-D
/// dispatch would exceed the per-dimension workgroup limit.
#[allow(clippy::too_many_arguments)]
pub fn resample_with(
    st: &mut Stage,
    x: &Tensor,
    layout: ImageLayout,
    h: usize,
    w: usize,
    size: Size,
    filter: Filter,
    kernel: ResampleKernel,
) -> Result<Tensor> {
    let (ho, wo, sy, sx) = plan(h, w, size)?;
    let c = match layout {
        ImageLayout::Planes => 1,
        ImageLayout::ChannelsLast { channels } => channels,
    };
    if c == 0 || !x.numel().is_multiple_of(h * w * c) || x.numel() == 0 {
        return Err(Error::shape(
            "resample",
            format!("input {:?} is not a stack of {h}×{w}×{c} images", x.shape),
        ));
    }
    let planes = x.numel() / (h * w);
    let shape = match layout {
        ImageLayout::Planes => {
            let mut s = x.shape[..x.shape.len().saturating_sub(2)].to_vec();
            if s.iter().product::<usize>() != planes {
                s = vec![planes];
            }
            s.extend([ho, wo]);
            s
        }
        ImageLayout::ChannelsLast { channels } => vec![planes / channels, ho, wo, channels],
    };
    let y = st.alloc_f32(&shape)?;
    let p = Params {
        planes: planes as u32,
        channels: c as u32,
        h: h as u32,
        w: w as u32,
        ho: ho as u32,
        wo: wo as u32,
        sy: sy as f32,
        sx: sx as f32,
        mode: filter as u32,
        chlast: matches!(layout, ImageLayout::ChannelsLast { .. }) as u32,
        _p: [0; 2],
    };
    if let ResampleKernel::Rows { rows } = kernel {
        if rows == 0 {
            return Err(Error::shape("resample", "row form with 0 rows per lane"));
        }
        let groups = [
            ((wo * c) as u32).div_ceil(ROWS_WG),
            (ho as u32).div_ceil(rows),
            (planes / c) as u32,
        ];
        if groups
            .iter()
            .all(|&g| g <= st.ctx().limits.max_compute_workgroups_per_dimension)
        {
            let k = st.kernel(&RESAMPLE, "resample_rows", &[("WG", ROWS_WG), ("R", rows)])?;
            st.dispatch(&k, &p, &[x, &y], groups)?;
            return Ok(y);
        }
    }
    let k = st.kernel(&RESAMPLE, "resample", &[("WG", WG)])?;
    st.dispatch_linear(&k, &p, &[x, &y], (y.numel() as u32).div_ceil(WG))?;
    Ok(y)
}

/// The bicubic kernel's coefficient (PyTorch's `upsample_bicubic2d`), the kernel's `A`.
pub const CUBIC_A: f32 = -0.75;

fn cubic_weights(t: f64) -> [f64; 4] {
    const A: f64 = CUBIC_A as f64;
    let c1 = |x: f64| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f64| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

/// 1-D taps (index, weight) of output index `i` along an axis of `n` inputs with source scale `s`.
fn taps(i: usize, n: usize, s: f64, filter: Filter) -> Vec<(usize, f64)> {
    let clampi = |v: i64| v.clamp(0, n as i64 - 1) as usize;
    let src = (i as f64 + 0.5) * s - 0.5;
    match filter {
        Filter::Bilinear => {
            let src = src.max(0.0);
            let i0 = src.floor() as i64;
            let l = src - i0 as f64;
            vec![(clampi(i0), 1.0 - l), (clampi(i0 + 1), l)]
        }
        Filter::Bicubic => {
            let i0 = src.floor() as i64;
            let w = cubic_weights(src - i0 as f64);
            (0..4).map(|a| (clampi(i0 - 1 + a as i64), w[a])).collect()
        }
    }
}

/// CPU reference on planes `[P, h, w]` → `[P, ho, wo]`, separable as PyTorch computes it (f64).
pub fn resample_cpu(
    x: &[f32],
    h: usize,
    w: usize,
    size: Size,
    filter: Filter,
) -> Result<(Vec<f32>, usize, usize)> {
    let (ho, wo, sy, sx) = plan(h, w, size)?;
    let planes = x.len() / (h * w);
    let ty: Vec<_> = (0..ho).map(|i| taps(i, h, sy, filter)).collect();
    let tx: Vec<_> = (0..wo).map(|i| taps(i, w, sx, filter)).collect();
    let mut y = vec![0f32; planes * ho * wo];
    for pl in 0..planes {
        let xp = &x[pl * h * w..(pl + 1) * h * w];
        for (oy, ry) in ty.iter().enumerate() {
            for (ox, rx) in tx.iter().enumerate() {
                let mut v = 0f64;
                for &(iy, wy) in ry {
                    for &(ix, wx) in rx {
                        v += wy * wx * xp[iy * w + ix] as f64;
                    }
                }
                y[(pl * ho + oy) * wo + ox] = v as f32;
            }
        }
    }
    Ok((y, ho, wo))
}
