//! The obstacles a segmented frame's crop sees besides its own object, on the GPU (`shaders/neighbour_points.wgsl`):
//! every other crop's network cloud moved into this crop's network frame (each cloud is centred on its own mean,
//! so a point p of crop j is p + (m_j − m_own) there), read straight from the frame's per-crop result slots.
//! The GPU post-processing's counterpart of `pipeline::image::neighbour_points`, with its CPU reference.

use crate::gpu::{Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

const WG: u32 = 256;

pub static NEIGHBOUR_POINTS: Shader<Params> = Shader::new(ShaderSpec {
    name: "neighbour_points",
    source: include_str!("../../shaders/neighbour_points.wgsl"),
    consts: &[("WG", WG)],
    floats: &[],
    params: params_layout!(Params {
        n,
        crops,
        own,
        cloud_stride,
        cloud_word,
        mean_stride,
        mean_word,
        _pad
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    crops: u32,
    own: u32,
    cloud_stride: u32,
    cloud_word: u32,
    mean_stride: u32,
    mean_word: u32,
    _pad: u32,
}

/// Where one part of every crop lies in a buffer of per-crop slots: crop j's part starts at word
/// `j · stride + word` of `buf`.
#[derive(Clone, Copy, Debug)]
pub struct Slots<'a> {
    pub buf: &'a Tensor,
    pub stride: usize,
    pub word: usize,
}

impl Slots<'_> {
    fn end(&self, crops: usize, len: usize) -> usize {
        (crops - 1) * self.stride + self.word + len
    }
}

/// CPU reference: `clouds[j]` (n × 3 flat, centred on `means[j]`) for every crop j ≠ `own`, in crop order, each
/// point plus (m_j − m_own) (the difference first, in f32, as the kernel takes it).
pub fn neighbour_points_cpu(clouds: &[&[f32]], means: &[[f32; 3]], own: usize) -> Vec<f32> {
    clouds
        .iter()
        .zip(means)
        .enumerate()
        .filter(|&(j, _)| j != own)
        .flat_map(|(_, (c, m))| {
            let d: [f32; 3] = std::array::from_fn(|k| m[k] - means[own][k]);
            c.chunks_exact(3)
                .flat_map(move |p| (0..3).map(move |k| p[k] + d[k]))
        })
        .collect()
}

/// Record crop `own`'s neighbours: `clouds` holds each of the `crops` crops' `[n, 3]` clouds and `means` each
/// one's mean (3 f32, e.g. `transform_points`' mean and scale); returns `[(crops − 1)·n, 3]` f32 (pooled).
pub fn neighbour_points(
    st: &mut Stage,
    clouds: Slots,
    means: Slots,
    n: usize,
    crops: usize,
    own: usize,
) -> Result<Tensor> {
    let fits = |s: &Slots, len: usize| s.end(crops, len) <= s.buf.numel();
    if crops < 2 || own >= crops || n == 0 || !fits(&clouds, 3 * n) || !fits(&means, 3) {
        return Err(Error::shape(
            "neighbour_points",
            format!(
                "crop {own} of {crops} with {n}-point clouds in buffers of {} and {} words: expected at least \
                 two crops, own < crops and every slot inside its buffer",
                clouds.buf.numel(),
                means.buf.numel()
            ),
        ));
    }
    let words = |v: usize| {
        u32::try_from(v).map_err(|_| Error::shape("neighbour_points", "offsets past 2³² words"))
    };
    let p = Params {
        n: words(n)?,
        crops: words(crops)?,
        own: words(own)?,
        cloud_stride: words(clouds.stride)?,
        cloud_word: words(clouds.word)?,
        mean_stride: words(means.stride)?,
        mean_word: words(means.word)?,
        _pad: 0,
    };
    let total = (crops - 1) * n;
    let out = st.alloc_f32(&[total, 3])?;
    let k = st.kernel(&NEIGHBOUR_POINTS, "neighbour_points", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[clouds.buf, means.buf, &out],
        words(total.div_ceil(WG as usize))?,
    )?;
    Ok(out)
}
