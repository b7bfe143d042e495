//! Point-wise MLPs: the feature-propagation stacks (Linear → ReLU, hidden BN folded forward, last BN as an explicit
//! per-channel affine) and the four Contact-GraspNet heads collapsed into one 131 → 8 affine map (no ReLU in the
//! heads, so Conv1d → BN → Conv1d is a single affine map; folded in f64 at load time).
//!
//! Head output columns: 0 contact logit, 1..4 z1 (baseline), 4..7 z2 (approach), 7 width.

use crate::ops::sa_mlp::Dense;

/// A point-wise MLP stack after folding.
#[derive(Clone, Debug)]
pub struct PointMlp {
    pub layers: Vec<Dense>,
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl PointMlp {
    pub fn inp(&self) -> usize {
        self.layers[0].inp
    }
    pub fn out(&self) -> usize {
        self.scale.len()
    }
}

/// CPU reference: rows of `x` (n × inp) through the stack.
pub fn point_mlp_cpu(mlp: &PointMlp, x: &[f32]) -> Vec<f32> {
    let inp = mlp.inp();
    let n = x.len() / inp;
    let out = mlp.out();
    let widest = mlp.layers.iter().map(|d| d.out).max().unwrap_or(0);
    let mut res = vec![0f32; n * out];
    let mut a = vec![0f32; widest];
    let mut b = vec![0f32; widest];
    for r in 0..n {
        let x = &x[r * inp..(r + 1) * inp];
        let mut w = inp;
        for (li, d) in mlp.layers.iter().enumerate() {
            // ping-pong between a and b; layer 0 reads the input row
            let (src, dst): (&[f32], &mut [f32]) = if li == 0 {
                (x, &mut a[..])
            } else if li % 2 == 1 {
                (&a[..w], &mut b[..])
            } else {
                (&b[..w], &mut a[..])
            };
            d.apply(&src[..w], &mut dst[..d.out]);
            dst[..d.out].iter_mut().for_each(|v| *v = v.max(0.0));
            w = d.out;
        }
        let cur = if mlp.layers.len() % 2 == 1 { &a } else { &b };
        for o in 0..out {
            res[r * out + o] = mlp.scale[o] * cur[o] + mlp.shift[o];
        }
    }
    res
}

/// CPU reference for the collapsed heads: rows [xyz (3), feature (inp − 3)] → 8 outputs, no activation.
pub fn heads_cpu(heads: &Dense, pts: &[f32], feat: &[f32]) -> Vec<f32> {
    let c = heads.inp - 3;
    let n = pts.len() / 3;
    let mut out = vec![0f32; n * heads.out];
    let mut row = vec![0f32; heads.inp];
    for r in 0..n {
        row[..3].copy_from_slice(&pts[3 * r..3 * r + 3]);
        row[3..].copy_from_slice(&feat[r * c..(r + 1) * c]);
        // Heads are not post-ReLU: no zero skipping matters, `apply` is exact either way.
        heads.apply(&row, &mut out[r * heads.out..(r + 1) * heads.out]);
    }
    out
}

use crate::gpu::{Context, DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static GRASP_HEADS: Shader<PlParams> = Shader::new(ShaderSpec {
    name: "grasp_heads",
    source: include_str!("../../shaders/grasp_heads.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(PlParams {
        rows,
        c1,
        c2,
        out,
        w,
        b,
        s,
        t,
        relu,
        _a,
        _b,
        _c
    }),
});

/// "None" marker for optional offsets in `LayerSpec`.
pub const NONE: u32 = u32::MAX;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PlParams {
    rows: u32,
    c1: u32,
    c2: u32,
    out: u32,
    w: u32,
    b: u32,
    s: u32,
    t: u32,
    relu: u32,
    _a: u32,
    _b: u32,
    _c: u32,
}

/// Where one layer's pieces sit in a packed weight buffer.
#[derive(Clone, Copy, Debug)]
pub struct LayerSpec {
    pub out: usize,
    pub w: usize,
    pub b: Option<usize>,
    /// (scale, shift) offsets of a final affine
    pub affine: Option<(usize, usize)>,
    pub relu: bool,
}

/// GPU point-wise layer on [x1 (c1 cols), x2 (c2 cols)] rows → rows × out. `x2` may be None (c2 = 0).
pub fn point_layer(
    st: &mut Stage,
    wts: &Tensor,
    l: &LayerSpec,
    x1: &Tensor,
    c1: usize,
    x2: Option<(&Tensor, usize)>,
) -> Result<Tensor> {
    let rows = x1.numel() / c1.max(1);
    let (x2t, c2) = x2.unwrap_or((x1, 0));
    if x1.numel() != rows * c1 || (c2 > 0 && x2t.numel() != rows * c2) {
        return Err(Error::shape(
            "point_layer",
            format!(
                "x1 {:?} ({c1} cols), x2 {:?} ({c2} cols)",
                x1.shape, x2t.shape
            ),
        ));
    }
    let k = st.kernel(&GRASP_HEADS, "point_layer", &[])?;
    let y = st.alloc(&[rows, l.out], DType::F32)?;
    let p = PlParams {
        rows: rows as u32,
        c1: c1 as u32,
        c2: c2 as u32,
        out: l.out as u32,
        w: l.w as u32,
        b: l.b.map(|v| v as u32).unwrap_or(NONE),
        s: l.affine.map(|a| a.0 as u32).unwrap_or(NONE),
        t: l.affine.map(|a| a.1 as u32).unwrap_or(NONE),
        relu: l.relu as u32,
        _a: 0,
        _b: 0,
        _c: 0,
    };
    st.dispatch_linear(
        &k,
        &p,
        &[x1, x2t, wts, &y],
        ((rows * l.out) as u32).div_ceil(256),
    )?;
    Ok(y)
}

/// A point MLP (FP stack) or the heads packed in one buffer: per layer [Wᵀ, b], then [scale, shift] if any.
pub struct PackedMlp {
    pub wts: Tensor,
    pub layers: Vec<LayerSpec>,
    pub inp: usize,
}

impl PackedMlp {
    pub fn upload_mlp(ctx: &Context, mlp: &PointMlp) -> Result<PackedMlp> {
        let mut blob = Vec::new();
        let mut layers = Vec::new();
        for d in &mlp.layers {
            let w = blob.len();
            blob.extend_from_slice(&d.wt);
            let b = blob.len();
            blob.extend_from_slice(&d.b);
            layers.push(LayerSpec {
                out: d.out,
                w,
                b: Some(b),
                affine: None,
                relu: true,
            });
        }
        let s = blob.len();
        blob.extend_from_slice(&mlp.scale);
        let t = blob.len();
        blob.extend_from_slice(&mlp.shift);
        if let Some(last) = layers.last_mut() {
            last.affine = Some((s, t));
        }
        Ok(PackedMlp {
            wts: ctx.upload(&blob, &[blob.len()], DType::F32)?,
            layers,
            inp: mlp.inp(),
        })
    }

    pub fn upload_heads(ctx: &Context, heads: &Dense) -> Result<PackedMlp> {
        let mut blob = heads.wt.clone();
        let b = blob.len();
        blob.extend_from_slice(&heads.b);
        let layers = vec![LayerSpec {
            out: heads.out,
            w: 0,
            b: Some(b),
            affine: None,
            relu: false,
        }];
        Ok(PackedMlp {
            wts: ctx.upload(&blob, &[blob.len()], DType::F32)?,
            layers,
            inp: heads.inp,
        })
    }

    /// Run the stack: the first layer takes [x1 (c1), x2 (c2)], later layers the previous output.
    pub fn run(
        &self,
        st: &mut Stage,
        x1: &Tensor,
        c1: usize,
        x2: Option<(&Tensor, usize)>,
    ) -> Result<Tensor> {
        run_mlp(self, st, x1, c1, x2).map(|(h, _)| h)
    }
}

/// The two GPU forms of a point MLP (fused point layers, or concat + tiled matmul + affine) differ only in how one
/// layer is recorded; [`run_mlp`] is the one runner that checks the input widths and chains the layers.
trait MlpForm {
    /// Input width of the first layer (c1 + c2).
    fn inp(&self) -> usize;
    fn depth(&self) -> usize;
    /// Layer 0 on the rows [x1 (c1), x2 (c2)]; returns its output and the dispatches recorded.
    fn first(
        &self,
        st: &mut Stage,
        x1: &Tensor,
        c1: usize,
        x2: Option<(&Tensor, usize)>,
    ) -> Result<(Tensor, usize)>;
    /// Layer `i` ≥ 1 on the previous output (one dispatch).
    fn layer(&self, st: &mut Stage, i: usize, h: &Tensor) -> Result<Tensor>;
    /// Whatever follows the last layer (the matmul form's separate affine); returns the dispatches recorded.
    fn finish(&self, _st: &mut Stage, h: Tensor) -> Result<(Tensor, usize)> {
        Ok((h, 0))
    }
}

/// Rows of [x1 (c1), x2 (c2)] through every layer of `m`; returns (output, number of dispatches recorded).
fn run_mlp(
    m: &impl MlpForm,
    st: &mut Stage,
    x1: &Tensor,
    c1: usize,
    x2: Option<(&Tensor, usize)>,
) -> Result<(Tensor, usize)> {
    let c2 = x2.map(|x| x.1).unwrap_or(0);
    if c1 + c2 != m.inp() {
        return Err(Error::shape(
            "point_mlp",
            format!("inputs {c1} + {c2} columns, the MLP takes {}", m.inp()),
        ));
    }
    let (mut h, mut disp) = m.first(st, x1, c1, x2)?;
    for i in 1..m.depth() {
        h = m.layer(st, i, &h)?;
        disp += 1;
    }
    let (h, d) = m.finish(st, h)?;
    Ok((h, disp + d))
}

impl MlpForm for PackedMlp {
    fn inp(&self) -> usize {
        self.inp
    }
    fn depth(&self) -> usize {
        self.layers.len()
    }
    fn first(
        &self,
        st: &mut Stage,
        x1: &Tensor,
        c1: usize,
        x2: Option<(&Tensor, usize)>,
    ) -> Result<(Tensor, usize)> {
        Ok((point_layer(st, &self.wts, &self.layers[0], x1, c1, x2)?, 1))
    }
    fn layer(&self, st: &mut Stage, i: usize, h: &Tensor) -> Result<Tensor> {
        point_layer(
            st,
            &self.wts,
            &self.layers[i],
            h,
            self.layers[i - 1].out,
            None,
        )
    }
}

// ---- matmul path: concat + the engine's tiled matmul + affine (used by the engine's default mode) ----

fn pl_params(rows: usize, c1: usize, c2: usize, out: usize, s: u32, t: u32) -> PlParams {
    PlParams {
        rows: rows as u32,
        c1: c1 as u32,
        c2: c2 as u32,
        out: out as u32,
        w: 0,
        b: NONE,
        s,
        t,
        relu: 0,
        _a: 0,
        _b: 0,
        _c: 0,
    }
}

/// Row width `c` rounded up to a multiple of 4: matmul inputs are padded with zero columns (and their weights
/// with zero input columns) so the vec4 matmul takes them; zeros add nothing to the sums.
pub fn pad4(c: usize) -> usize {
    c.div_ceil(4) * 4
}

/// GPU row concatenation [x1 (c1), x2 (c2), zeros] → rows × pad4(c1 + c2).
pub fn concat_gpu(
    st: &mut Stage,
    x1: &Tensor,
    c1: usize,
    x2: &Tensor,
    c2: usize,
) -> Result<Tensor> {
    let rows = x1.numel() / c1.max(1);
    if x1.numel() != rows * c1 || x2.numel() != rows * c2 {
        return Err(Error::shape(
            "concat",
            format!("{:?} ({c1} cols) and {:?} ({c2} cols)", x1.shape, x2.shape),
        ));
    }
    let k = st.kernel(&GRASP_HEADS, "concat", &[])?;
    let w = pad4(c1 + c2);
    let y = st.alloc(&[rows, w], DType::F32)?;
    let p = pl_params(rows, c1, c2, w, NONE, NONE);
    st.dispatch_linear(&k, &p, &[x1, x2, x1, &y], ((rows * w) as u32).div_ceil(256))?;
    Ok(y)
}

/// A point MLP for the matmul path: [out, in] weights, biases, and the final affine as one [scale | shift] buffer.
pub struct MatmulMlp {
    pub layers: Vec<(Tensor, Tensor)>,
    pub relu: bool,
    pub affine: Option<Tensor>,
    pub inp: usize,
    pub out: usize,
}

/// `d`'s weights in [out, in] layout with the input padded by zero columns to `inp` ≥ d.inp.
pub fn out_in_padded(d: &Dense, inp: usize) -> Vec<f32> {
    let mut w = vec![0f32; d.out * inp];
    for o in 0..d.out {
        for k in 0..d.inp {
            w[o * inp + k] = d.wt[k * d.out + o];
        }
    }
    w
}

impl MatmulMlp {
    /// The first layer takes the zero-padded row `run` builds (pad4 of its input width).
    fn upload_layers(ctx: &Context, ls: &[Dense]) -> Result<Vec<(Tensor, Tensor)>> {
        ls.iter()
            .enumerate()
            .map(|(i, d)| {
                let inp = if i == 0 { pad4(d.inp) } else { d.inp };
                Ok((
                    ctx.upload(&out_in_padded(d, inp), &[d.out, inp], DType::F32)?,
                    ctx.upload(&d.b, &[d.out], DType::F32)?,
                ))
            })
            .collect()
    }
    pub fn upload_mlp(ctx: &Context, m: &PointMlp) -> Result<MatmulMlp> {
        let mut st = m.scale.clone();
        st.extend_from_slice(&m.shift);
        Ok(MatmulMlp {
            layers: Self::upload_layers(ctx, &m.layers)?,
            relu: true,
            affine: Some(ctx.upload(&st, &[st.len()], DType::F32)?),
            inp: m.inp(),
            out: m.out(),
        })
    }
    pub fn upload_heads(ctx: &Context, h: &Dense) -> Result<MatmulMlp> {
        Ok(MatmulMlp {
            layers: Self::upload_layers(ctx, std::slice::from_ref(h))?,
            relu: false,
            affine: None,
            inp: h.inp,
            out: h.out,
        })
    }

    /// Rows of [x1 (c1), x2 (c2)] through the stack (concat, matmuls, affine): the same maths as `point_mlp_cpu` /
    /// `heads_cpu`, summed in the matmul's order. Returns (output, number of dispatches recorded).
    pub fn run(
        &self,
        st: &mut Stage,
        x1: &Tensor,
        c1: usize,
        x2: Option<(&Tensor, usize)>,
    ) -> Result<(Tensor, usize)> {
        run_mlp(self, st, x1, c1, x2)
    }

    fn act(&self) -> crate::ops::matmul::Act {
        use crate::ops::matmul::Act;
        if self.relu {
            Act::Relu
        } else {
            Act::None
        }
    }
}

impl MlpForm for MatmulMlp {
    fn inp(&self) -> usize {
        self.inp
    }
    fn depth(&self) -> usize {
        self.layers.len()
    }
    fn first(
        &self,
        st: &mut Stage,
        x1: &Tensor,
        c1: usize,
        x2: Option<(&Tensor, usize)>,
    ) -> Result<(Tensor, usize)> {
        use crate::ops::matmul::matmul;
        // The first matmul takes one zero-padded row of pad4(c1 + c2) columns.
        let (x, disp) = match x2 {
            Some((t, c)) if c > 0 => (concat_gpu(st, x1, c1, t, c)?, 1),
            _ if c1 != pad4(c1) => (concat_gpu(st, x1, c1, x1, 0)?, 1),
            _ => (x1.clone(), 0),
        };
        let (w, b) = &self.layers[0];
        Ok((matmul(st, &x, w, Some(b), self.act())?, disp + 1))
    }
    fn layer(&self, st: &mut Stage, i: usize, h: &Tensor) -> Result<Tensor> {
        let (w, b) = &self.layers[i];
        crate::ops::matmul::matmul(st, h, w, Some(b), self.act())
    }
    fn finish(&self, st: &mut Stage, h: Tensor) -> Result<(Tensor, usize)> {
        let Some(a) = &self.affine else {
            return Ok((h, 0));
        };
        let rows = h.numel() / self.out;
        let k = st.kernel(&GRASP_HEADS, "affine", &[])?;
        let y = st.alloc(&[rows, self.out], DType::F32)?;
        let p = pl_params(rows, 0, 0, self.out, 0, self.out as u32);
        st.dispatch_linear(
            &k,
            &p,
            &[&h, &h, a, &y],
            ((rows * self.out) as u32).div_ceil(256),
        )?;
        Ok((y, 1))
    }
}
