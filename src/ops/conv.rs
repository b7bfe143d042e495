//! Convolutions (`shaders/conv.wgsl`), PyTorch weight layouts throughout:
//! - `conv2d`: Conv2d (weight `[out, in, kh, kw]`, bias, stride, zero padding) on an NCHW image as im2col + the
//!   tiled matmul; the output is channels-last tokens `[B, Ho·Wo, out]` — DINOv2's patch embedding (14×14, stride
//!   14) followed by its `flatten(2).transpose(1, 2)`.
//! - `conv1x1`: a 1×1 conv on channels-last tokens is a matmul with the `[out, in, 1, 1]` weight seen as `[out, in]`.
//! - `conv_transpose2d`: ConvTranspose2d (weight `[in, out, kh, kw]`, any kernel/stride/padding, no output padding),
//!   NCHW or channels-last input, NCHW output.
//!
//! CPU references (direct loops, f64 sums; the transposed one in scatter form) beside the host ops.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::ops::matmul::{matmul, Act};
use crate::params_layout;
use crate::{Error, Result};

pub static CONV: Shader<Params> = Shader::new(ShaderSpec {
    name: "conv",
    source: include_str!("../../shaders/conv.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(Params {
        b,
        cin,
        h,
        w,
        cout,
        ho,
        wo,
        kh,
        kw,
        stride,
        pad,
        has_bias,
        x_bs,
        x_cs,
        x_ps,
        _p0
    }),
});

const WG: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    b: u32,
    cin: u32,
    h: u32,
    w: u32,
    cout: u32,
    ho: u32,
    wo: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    pad: u32,
    has_bias: u32,
    x_bs: u32,
    x_cs: u32,
    x_ps: u32,
    _p0: u32,
}

/// Memory layout of an image input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `[B, C, H, W]`
    Nchw,
    /// `[B, H·W, C]` (tokens, channels last)
    Tokens,
}

fn image_dims(
    op: &str,
    x: &Tensor,
    layout: Layout,
    c: usize,
    h: usize,
    w: usize,
) -> Result<(usize, [u32; 3])> {
    let per = c * h * w;
    if per == 0 || !x.numel().is_multiple_of(per) {
        return Err(Error::shape(
            op,
            format!(
                "input {:?} is not a whole number of {c}×{h}×{w} images",
                x.shape
            ),
        ));
    }
    let strides = match layout {
        Layout::Nchw => [per as u32, (h * w) as u32, 1],
        Layout::Tokens => [per as u32, 1, c as u32],
    };
    Ok((x.numel() / per, strides))
}

/// Output size of a conv along one axis.
pub fn conv_out(n: usize, k: usize, stride: usize, pad: usize) -> usize {
    (n + 2 * pad).saturating_sub(k) / stride + 1
}

/// Conv2d of NCHW `x` (`[B, C, H, W]`) with weight `[O, C, kh, kw]` → tokens `[B, Ho·Wo, O]`.
pub fn conv2d(
    st: &mut Stage,
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    if w.shape.len() != 4 || x.shape.len() < 3 || stride == 0 {
        return Err(Error::shape(
            "conv2d",
            format!(
                "x {:?}, weight {:?}: need [B,C,H,W] and [O,C,kh,kw]",
                x.shape, w.shape
            ),
        ));
    }
    let (o, c, kh, kw) = (w.shape[0], w.shape[1], w.shape[2], w.shape[3]);
    let (h, wd) = (x.dim_back(1), x.dim_back(0));
    if x.dim_back(2) != c || h + 2 * pad < kh || wd + 2 * pad < kw {
        return Err(Error::shape(
            "conv2d",
            format!(
                "x {:?} does not fit weight {:?} (pad {pad})",
                x.shape, w.shape
            ),
        ));
    }
    let (b, xs) = image_dims("conv2d", x, Layout::Nchw, c, h, wd)?;
    let (ho, wo) = (conv_out(h, kh, stride, pad), conv_out(wd, kw, stride, pad));
    let ncol = c * kh * kw;
    let cols = st.alloc_f32(&[b * ho * wo, ncol])?;
    let p = Params {
        b: b as u32,
        cin: c as u32,
        h: h as u32,
        w: wd as u32,
        cout: o as u32,
        ho: ho as u32,
        wo: wo as u32,
        kh: kh as u32,
        kw: kw as u32,
        stride: stride as u32,
        pad: pad as u32,
        has_bias: 0,
        x_bs: xs[0],
        x_cs: xs[1],
        x_ps: xs[2],
        _p0: 0,
    };
    let k = st.kernel(&CONV, "im2col", &[("WG", WG)])?;
    st.dispatch_linear(
        &k,
        &p,
        &[x, x, x, &cols],
        (cols.numel() as u32).div_ceil(WG),
    )?;
    let wm = w.reshape(&[o, ncol])?;
    let y = matmul(st, &cols, &wm, bias, Act::None)?;
    y.reshape(&[b, ho * wo, o])
}

/// 1×1 conv on channels-last tokens `[..., C]` with weight `[O, C, 1, 1]` (or `[O, C, 1]`, `[O, C]`).
pub fn conv1x1(st: &mut Stage, x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    if w.shape.len() < 2 || w.shape[2..].iter().any(|&d| d != 1) {
        return Err(Error::shape(
            "conv1x1",
            format!("weight {:?} is not [O, C, 1, 1]", w.shape),
        ));
    }
    let wm = w.reshape(&w.shape[..2])?;
    matmul(st, x, &wm, bias, Act::None)
}

/// How `conv_transpose2d` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvTransposeKernel {
    /// One invocation per output element gathering its taps (any kernel, stride and padding).
    Gather,
    /// Kernel = stride and no padding (the TGS triplane upsampler): every input pixel owns its own kh×kw output
    /// patch, so the whole op is one matmul [B·H·W, Cin] · [Cin, Cout·kh·kw] and a pixel shuffle, and runs at the
    /// matmul's speed (measured on lavapipe, 3×512×32×32 → 80: 0.44 GFLOP/s gathering).
    Matmul,
}

impl ConvTransposeKernel {
    pub fn auto(kh: usize, kw: usize, stride: usize, pad: usize) -> ConvTransposeKernel {
        if kh == stride && kw == stride && pad == 0 {
            ConvTransposeKernel::Matmul
        } else {
            ConvTransposeKernel::Gather
        }
    }
}

/// ConvTranspose2d; x is `[B, Cin, H, W]` (`Layout::Nchw`) or `[B, H·W, Cin]` (`Layout::Tokens`, with `h`, `w`
/// giving the grid); weight `[Cin, Cout, kh, kw]` → `[B, Cout, Ho, Wo]`, Ho = (H − 1)·stride − 2·pad + kh.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d(
    st: &mut Stage,
    x: &Tensor,
    layout: Layout,
    h: usize,
    w: usize,
    wt: &Tensor,
    bias: Option<&Tensor>,
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let (kh, kw) = (wt.dim_back(1), wt.dim_back(0));
    let kernel = ConvTransposeKernel::auto(kh, kw, stride, pad);
    conv_transpose2d_with(st, x, layout, h, w, wt, bias, stride, pad, kernel)
}

/// As `conv_transpose2d` with an explicit kernel.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d_with(
    st: &mut Stage,
    x: &Tensor,
    layout: Layout,
    h: usize,
    w: usize,
    wt: &Tensor,
    bias: Option<&Tensor>,
    stride: usize,
    pad: usize,
    kernel: ConvTransposeKernel,
) -> Result<Tensor> {
    if wt.shape.len() != 4 || stride == 0 {
        return Err(Error::shape(
            "conv_transpose2d",
            format!("weight {:?} is not [Cin, Cout, kh, kw]", wt.shape),
        ));
    }
    let (cin, cout, kh, kw) = (wt.shape[0], wt.shape[1], wt.shape[2], wt.shape[3]);
    let (b, xs) = image_dims("conv_transpose2d", x, layout, cin, h, w)?;
    if ((h - 1) * stride + kh) <= 2 * pad || ((w - 1) * stride + kw) <= 2 * pad {
        return Err(Error::shape(
            "conv_transpose2d",
            format!("padding {pad} leaves no output for {h}×{w}"),
        ));
    }
    if let Some(bt) = bias {
        if bt.numel() != cout {
            return Err(Error::shape(
                "conv_transpose2d",
                format!("bias {:?} for {cout} outputs", bt.shape),
            ));
        }
    }
    let ho = (h - 1) * stride + kh - 2 * pad;
    let wo = (w - 1) * stride + kw - 2 * pad;
    let mut p = Params {
        b: b as u32,
        cin: cin as u32,
        h: h as u32,
        w: w as u32,
        cout: cout as u32,
        ho: ho as u32,
        wo: wo as u32,
        kh: kh as u32,
        kw: kw as u32,
        stride: stride as u32,
        pad: pad as u32,
        has_bias: bias.is_some() as u32,
        x_bs: xs[0],
        x_cs: xs[1],
        x_ps: xs[2],
        _p0: 0,
    };
    let y = st.alloc_f32(&[b, cout, ho, wo])?;
    let bias_or = bias.unwrap_or(wt);
    if kernel == ConvTransposeKernel::Gather {
        let k = st.kernel(&CONV, "conv_transpose2d", &[("WG", WG)])?;
        let groups = (y.numel() as u32).div_ceil(WG);
        st.dispatch_linear(&k, &p, &[x, wt, bias_or, &y], groups)?;
        return Ok(y);
    }
    if kh != stride || kw != stride || pad != 0 {
        return Err(Error::shape(
            "conv_transpose2d",
            format!("the matmul form needs kernel = stride and no padding (k {kh}×{kw}, s {stride}, p {pad})"),
        ));
    }
    // Rows [B·H·W, Cin] from either layout, and W' = [Cout·kh·kw, Cin] (the weight as a 1×(Cout·kh·kw) image
    // with Cin channels), both through im2col with a 1×1 window.
    let unit = |p: &Params| Params {
        kh: 1,
        kw: 1,
        stride: 1,
        pad: 0,
        ho: p.h,
        wo: p.w,
        ..*p
    };
    let k_cols = st.kernel(&CONV, "im2col", &[("WG", WG)])?;
    let cols = st.alloc_f32(&[b * h * w, cin])?;
    let pc = unit(&p);
    st.dispatch_linear(
        &k_cols,
        &pc,
        &[x, x, x, &cols],
        (cols.numel() as u32).div_ceil(WG),
    )?;
    let n = cout * kh * kw;
    let wtt = st.alloc_f32(&[n, cin])?;
    let pw = unit(&Params {
        b: 1,
        h: 1,
        w: n as u32,
        x_bs: (cin * n) as u32,
        x_cs: n as u32,
        x_ps: 1,
        ..p
    });
    st.dispatch_linear(
        &k_cols,
        &pw,
        &[wt, wt, wt, &wtt],
        (wtt.numel() as u32).div_ceil(WG),
    )?;
    let patches = matmul(st, &cols, &wtt, None, Act::None)?;
    drop(cols);
    drop(wtt);
    p.x_bs = 0;
    let k_ps = st.kernel(&CONV, "pixel_shuffle", &[("WG", WG)])?;
    let groups = (y.numel() as u32).div_ceil(WG);
    st.dispatch_linear(&k_ps, &p, &[&patches, wt, bias_or, &y], groups)?;
    Ok(y)
}

/// CPU reference of `conv2d` (NCHW in, tokens `[B, Ho·Wo, O]` out).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_cpu(
    x: &[f32],
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    o: usize,
    kh: usize,
    kw: usize,
    bias: Option<&[f32]>,
    stride: usize,
    pad: usize,
) -> Vec<f32> {
    let (ho, wo) = (conv_out(h, kh, stride, pad), conv_out(w, kw, stride, pad));
    let mut y = vec![0f32; b * ho * wo * o];
    for bi in 0..b {
        for oy in 0..ho {
            for ox in 0..wo {
                for oc in 0..o {
                    let mut s = bias.map(|bb| bb[oc] as f64).unwrap_or(0.0);
                    for ci in 0..c {
                        for ky in 0..kh {
                            let iy = (oy * stride + ky) as isize - pad as isize;
                            if iy < 0 || iy >= h as isize {
                                continue;
                            }
                            for kx in 0..kw {
                                let ix = (ox * stride + kx) as isize - pad as isize;
                                if ix < 0 || ix >= w as isize {
                                    continue;
                                }
                                let xv =
                                    x[((bi * c + ci) * h + iy as usize) * w + ix as usize] as f64;
                                s += xv * wt[((oc * c + ci) * kh + ky) * kw + kx] as f64;
                            }
                        }
                    }
                    y[(bi * ho * wo + oy * wo + ox) * o + oc] = s as f32;
                }
            }
        }
    }
    y
}

/// CPU reference of `conv_transpose2d` on NCHW input, in scatter form (each input pixel adds its kernel footprint).
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d_cpu(
    x: &[f32],
    b: usize,
    cin: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    cout: usize,
    kh: usize,
    kw: usize,
    bias: Option<&[f32]>,
    stride: usize,
    pad: usize,
) -> Vec<f32> {
    let ho = (h - 1) * stride + kh - 2 * pad;
    let wo = (w - 1) * stride + kw - 2 * pad;
    let mut acc = vec![0f64; b * cout * ho * wo];
    for bi in 0..b {
        for oc in 0..cout {
            if let Some(bb) = bias {
                acc[(bi * cout + oc) * ho * wo..][..ho * wo]
                    .iter_mut()
                    .for_each(|v| *v = bb[oc] as f64);
            }
        }
        for ci in 0..cin {
            for iy in 0..h {
                for ix in 0..w {
                    let xv = x[((bi * cin + ci) * h + iy) * w + ix] as f64;
                    for oc in 0..cout {
                        for ky in 0..kh {
                            let oy = (iy * stride + ky) as isize - pad as isize;
                            if oy < 0 || oy >= ho as isize {
                                continue;
                            }
                            for kx in 0..kw {
                                let ox = (ix * stride + kx) as isize - pad as isize;
                                if ox < 0 || ox >= wo as isize {
                                    continue;
                                }
                                acc[((bi * cout + oc) * ho + oy as usize) * wo + ox as usize] +=
                                    xv * wt[((ci * cout + oc) * kh + ky) * kw + kx] as f64;
                            }
                        }
                    }
                }
            }
        }
    }
    acc.into_iter().map(|v| v as f32).collect()
}
