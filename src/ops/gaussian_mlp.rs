//! TGS's Gaussian MLP and heads (`shaders/gaussian_mlp.wgsl`, spec §9.2–§9.3): per point
//! h = [tri (T); feat (F)] → `mlp_net` Linears (SiLU between them, none after the last) → the five `gs_net` heads
//! with their activations → xyz `[N,3]`, opacity `[N,1]`, scaling `[N,3]`, rotation `[N,4]` (w,x,y,z),
//! shs `[N,S/3,3]` (coef-major). Widths and depth come from the host weights; the CPU reference sits beside the
//! host op.
//!
//! Two forms (`GaussianMlpKernel`): the whole network in one fused kernel (the default, measured faster on
//! lavapipe), or the wide first Linear (T + F inputs, 1013 at full size) as the tiled/blocked matmul (two matmuls,
//! one per input, and a SiLU add, so the concatenation is never built) followed by the fused kernel for the rest.

use crate::gpu::{Context, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::elementwise::add_act;
use crate::ops::matmul::{matmul, Act};
use crate::params_layout;
use crate::{Error, Result};

pub static GAUSSIAN_MLP: Shader<Params> = Shader::new(ShaderSpec {
    name: "gaussian_mlp",
    source: include_str!("../../shaders/gaussian_mlp.wgsl"),
    consts: &[("WG", WG), ("PB", PB), ("HMAX", 128), ("MAXL", MAXL as u32)],
    floats: &[],
    params: params_layout!(Params {
        n,
        t,
        f,
        first,
        nl,
        sh,
        _a,
        _b,
        step,
        smax,
        eps,
        _c,
        layers
    }),
});

/// Lanes per workgroup: one lane per output vec4 of a 128-wide layer.
const WG: u32 = 32;
/// Points per workgroup (named registers per lane: PB vec4 accumulators).
const PB: u32 = 16;
/// Longest layer table (MLP Linears + the packed heads) the uniform holds.
pub const MAXL: usize = 8;

/// `restrict_offset`: the xyz offset is (sigmoid − 0.5)·1.2/32, half a cell of a 32-grid over the ±0.6 box;
/// TGS hard-codes this constant independently of the radius (spec §13 item 21).
pub const XYZ_STEP: f32 = 1.2 / 32.0;
/// `clip_scaling`: scales are clamped at 0.2 after exp.
pub const SCALE_MAX: f32 = 0.2;
/// `F.normalize`'s eps for the quaternion.
pub const ROT_EPS: f32 = 1e-12;
/// Widths of the xyz, scaling, rotation and opacity heads (fixed by their activations); shs follows.
pub const HEAD_WIDTHS: [usize; 4] = [3, 3, 4, 1];

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    t: u32,
    f: u32,
    first: u32,
    nl: u32,
    sh: u32,
    _a: u32,
    _b: u32,
    step: f32,
    smax: f32,
    eps: f32,
    _c: u32,
    layers: [[u32; 4]; MAXL],
}

/// A Linear in PyTorch's layout: `w` `[out, inp]`, `b` `[out]`.
#[derive(Clone, Debug)]
pub struct Linear {
    pub out: usize,
    pub inp: usize,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl Linear {
    /// y = b + Σ_k W[:, k]·x[k] in f64, rounded once.
    fn apply(&self, x: &[f32]) -> Vec<f32> {
        (0..self.out)
            .map(|o| {
                let row = &self.w[o * self.inp..(o + 1) * self.inp];
                let s: f64 = row.iter().zip(x).map(|(&w, &v)| w as f64 * v as f64).sum();
                (s + self.b[o] as f64) as f32
            })
            .collect()
    }
}

/// Host weights: the MLP Linears and the five heads packed into one Linear (rows xyz, scaling, rotation,
/// opacity, shs).
#[derive(Clone, Debug)]
pub struct GaussianMlpWeights {
    /// Triplane feature width T (the first `t` inputs of layer 0).
    pub t: usize,
    pub layers: Vec<Linear>,
    pub heads: Linear,
    /// shs head width (coefficients · 3).
    pub sh: usize,
}

/// Host-side Gaussian attributes (row-major, shapes as the GPU tensors).
#[derive(Clone, Debug)]
pub struct GaussiansCpu {
    pub xyz: Vec<f32>,
    pub opacity: Vec<f32>,
    pub scaling: Vec<f32>,
    pub rotation: Vec<f32>,
    pub shs: Vec<f32>,
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

impl GaussianMlpWeights {
    /// Feature width F (layer-0 inputs after the T triplane features).
    pub fn feat_dim(&self) -> usize {
        self.layers[0].inp - self.t
    }

    /// Checks the chain of widths (each Linear's input is the previous output; heads 11 + shs wide).
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::shape("gaussian_mlp", m));
        if self.layers.is_empty() || self.layers.len() + 1 > MAXL {
            return bad(format!(
                "{} MLP Linears: need 1 to {}",
                self.layers.len(),
                MAXL - 1
            ));
        }
        if self.layers[0].inp < self.t {
            return bad(format!(
                "first Linear has {} inputs, fewer than the {} triplane features",
                self.layers[0].inp, self.t
            ));
        }
        for (i, pair) in self.layers.windows(2).enumerate() {
            if pair[1].inp != pair[0].out {
                return bad(format!(
                    "Linear {} takes {} inputs after {} outputs",
                    i + 1,
                    pair[1].inp,
                    pair[0].out
                ));
            }
        }
        let last = self.layers.last().map(|l| l.out).unwrap_or(0);
        let fixed: usize = HEAD_WIDTHS.iter().sum();
        if self.heads.inp != last || self.heads.out != fixed + self.sh || !self.sh.is_multiple_of(3)
        {
            return bad(format!(
                "heads [{}, {}] after a {last}-wide MLP: expected [{} + shs (multiple of 3), {last}]",
                self.heads.out, self.heads.inp, fixed
            ));
        }
        Ok(())
    }

    /// CPU reference for `n` points: tri `[n, t]`, feat `[n, F]`, points `[n, 3]`.
    pub fn forward_cpu(&self, tri: &[f32], feat: &[f32], points: &[f32]) -> GaussiansCpu {
        let n = points.len() / 3;
        let f = self.feat_dim();
        let mut g = GaussiansCpu {
            xyz: Vec::with_capacity(n * 3),
            opacity: Vec::with_capacity(n),
            scaling: Vec::with_capacity(n * 3),
            rotation: Vec::with_capacity(n * 4),
            shs: Vec::with_capacity(n * self.sh),
        };
        for i in 0..n {
            let mut h: Vec<f32> = tri[i * self.t..(i + 1) * self.t].to_vec();
            h.extend_from_slice(&feat[i * f..(i + 1) * f]);
            for (li, l) in self.layers.iter().enumerate() {
                h = l.apply(&h);
                if li + 1 < self.layers.len() {
                    h.iter_mut().for_each(|v| *v = Act::Silu.apply(*v));
                }
            }
            let o = self.heads.apply(&h);
            for a in 0..3 {
                g.xyz
                    .push(points[3 * i + a] + (sigmoid(o[a]) - 0.5) * XYZ_STEP);
                g.scaling.push(o[3 + a].exp().min(SCALE_MAX));
            }
            let q = &o[6..10];
            let nrm = (((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3]).sqrt();
            g.rotation.extend(q.iter().map(|v| v / nrm.max(ROT_EPS)));
            g.opacity.push(sigmoid(o[10]));
            g.shs.extend_from_slice(&o[11..]);
        }
        g
    }

    pub fn upload(&self, ctx: &Context) -> Result<GaussianMlp> {
        self.validate()?;
        // Packed vec4 weights: per layer (MLP Linears, then the heads) W transposed to [in4·4, out4·4] with zero
        // padding rows and columns (the kernel reads hidden inputs four at a time), then the bias padded alike.
        let mut packed: Vec<f32> = Vec::new();
        let mut table = [[0u32; 4]; MAXL];
        let mut hmax = 0;
        for (i, l) in self.layers.iter().chain([&self.heads]).enumerate() {
            let out4 = l.out.div_ceil(4);
            hmax = hmax.max(out4 * 4);
            let w_off = packed.len() / 4;
            for k in 0..l.inp.div_ceil(4) * 4 {
                for o in 0..out4 * 4 {
                    let real = o < l.out && k < l.inp;
                    packed.push(if real { l.w[o * l.inp + k] } else { 0.0 });
                }
            }
            let b_off = packed.len() / 4;
            packed.extend((0..out4 * 4).map(|o| if o < l.out { l.b[o] } else { 0.0 }));
            table[i] = [l.inp as u32, out4 as u32, w_off as u32, b_off as u32];
        }
        let bytes = 2 * PB as usize * hmax * 4;
        let limit = ctx.limits.max_compute_workgroup_storage_size as usize;
        if bytes > limit {
            return Err(Error::shape(
                "gaussian_mlp",
                format!("layers {hmax} wide need {bytes} B of workgroup memory, over the adapter's {limit} B"),
            ));
        }
        let l0 = &self.layers[0];
        let f = self.feat_dim();
        let split = |lo: usize, hi: usize| -> Vec<f32> {
            (0..l0.out)
                .flat_map(|o| l0.w[o * l0.inp + lo..o * l0.inp + hi].iter().copied())
                .collect()
        };
        let n4 = packed.len() / 4;
        Ok(GaussianMlp {
            t: self.t,
            f,
            hidden0: l0.out,
            nl: self.layers.len(),
            sh: self.sh,
            hmax: hmax as u32,
            table,
            packed: ctx.upload_f32(&packed, &[n4, 4])?,
            w0_tri: ctx.upload_f32(&split(0, self.t), &[l0.out, self.t])?,
            w0_feat: if f > 0 {
                Some(ctx.upload_f32(&split(self.t, l0.inp), &[l0.out, f])?)
            } else {
                None
            },
            b0: ctx.upload_f32(&l0.b, &[l0.out])?,
        })
    }
}

/// How the first (widest) Linear runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GaussianMlpKernel {
    /// Every layer in the fused kernel.
    Fused,
    /// Layer 0 as matmuls (+ SiLU add), the rest fused.
    FirstMatmul,
}

impl GaussianMlpKernel {
    /// The fused form. Measured on lavapipe (llvmpipe, 256-bit; 2 shared cores under load ~9, so best of 5
    /// alternating runs, `gaussian_mlp_forms_timing` in `tests/kernels_triplane.rs`) at the tiny TGS shape,
    /// 16384 points, 373 → 128 → 128 → 128 → heads 59: fused 0.80–1.8 s, first-layer-as-matmul 0.89–1.9 s, the
    /// fused form ahead in 3 of 4 runs. Once the fused kernel stages its first-layer inputs through workgroup
    /// memory and reads them four at a time (4 + PB vec4 loads per 16·PB FMAs, like the blocked matmul's
    /// register blocking), the matmul route's extra costs (two `[N, 128]` intermediates written and re-read, three
    /// more dispatches) outweigh its faster first layer. Before the staging, the matmul route won (0.98 vs 1.19 s).
    /// Not measured on a discrete GPU (no device for this task); `FirstMatmul` stays available and tested.
    pub fn auto(_ctx: &Context) -> GaussianMlpKernel {
        GaussianMlpKernel::Fused
    }
}

/// Uploaded Gaussian MLP.
pub struct GaussianMlp {
    pub t: usize,
    pub f: usize,
    hidden0: usize,
    nl: usize,
    pub sh: usize,
    hmax: u32,
    table: [[u32; 4]; MAXL],
    packed: Tensor,
    w0_tri: Tensor,
    w0_feat: Option<Tensor>,
    b0: Tensor,
}

/// GPU Gaussian attributes: xyz `[N,3]`, opacity `[N,1]`, scaling `[N,3]`, rotation `[N,4]`, shs `[N,S/3,3]`.
pub struct GaussianTensors {
    pub xyz: Tensor,
    pub opacity: Tensor,
    pub scaling: Tensor,
    pub rotation: Tensor,
    pub shs: Tensor,
}

impl GaussianMlp {
    /// tri `[N, T]`, feat `[N, F]`, points `[N, 3]` → the Gaussian attributes, with the adapter's kernel choice.
    pub fn forward(
        &self,
        st: &mut Stage,
        tri: &Tensor,
        feat: &Tensor,
        points: &Tensor,
    ) -> Result<GaussianTensors> {
        self.forward_with(st, tri, feat, points, GaussianMlpKernel::auto(st.ctx()))
    }

    pub fn forward_with(
        &self,
        st: &mut Stage,
        tri: &Tensor,
        feat: &Tensor,
        points: &Tensor,
        kernel: GaussianMlpKernel,
    ) -> Result<GaussianTensors> {
        let n = points.numel() / 3;
        if points.dim_back(0) != 3
            || n == 0
            || tri.numel() != n * self.t
            || feat.numel() != n * self.f
        {
            return Err(Error::shape(
                "gaussian_mlp",
                format!(
                    "tri {:?}, feat {:?}, points {:?}: expected [N, {}], [N, {}], [N, 3]",
                    tri.shape, feat.shape, points.shape, self.t, self.f
                ),
            ));
        }
        // With a single Linear there is no SiLU after layer 0 to fuse into the matmul: run it all fused.
        let kernel = if self.nl == 1 {
            GaussianMlpKernel::Fused
        } else {
            kernel
        };
        let h1;
        let (first, a, b, ta, tb) = match kernel {
            GaussianMlpKernel::Fused => {
                (0, tri, if self.f > 0 { feat } else { tri }, self.t, self.f)
            }
            GaussianMlpKernel::FirstMatmul => {
                let tri2 = tri.reshape(&[n, self.t])?;
                h1 = match &self.w0_feat {
                    Some(wf) => {
                        let x = matmul(st, &tri2, &self.w0_tri, Some(&self.b0), Act::None)?;
                        let y = matmul(st, &feat.reshape(&[n, self.f])?, wf, None, Act::None)?;
                        add_act(st, &x, &y, Act::Silu)?
                    }
                    None => matmul(st, &tri2, &self.w0_tri, Some(&self.b0), Act::Silu)?,
                };
                (1, &h1, &h1, self.hidden0, 0)
            }
        };
        let out = GaussianTensors {
            xyz: st.alloc_f32(&[n, 3])?,
            opacity: st.alloc_f32(&[n, 1])?,
            scaling: st.alloc_f32(&[n, 3])?,
            rotation: st.alloc_f32(&[n, 4])?,
            shs: st.alloc_f32(&[n, self.sh / 3, 3])?,
        };
        let p = Params {
            n: n as u32,
            t: ta as u32,
            f: tb as u32,
            first,
            nl: self.nl as u32,
            sh: self.sh as u32,
            _a: 0,
            _b: 0,
            step: XYZ_STEP,
            smax: SCALE_MAX,
            eps: ROT_EPS,
            _c: 0,
            layers: self.table,
        };
        let k = st.kernel(&GAUSSIAN_MLP, "gaussian_mlp", &[("HMAX", self.hmax)])?;
        st.dispatch_linear(
            &k,
            &p,
            &[
                a,
                b,
                points,
                &self.packed,
                &out.xyz,
                &out.opacity,
                &out.scaling,
                &out.rotation,
                &out.shs,
            ],
            (n as u32).div_ceil(PB),
        )?;
        Ok(out)
    }
}
