//! Matmul with bias, fused activation and an optional residual: y = act(x · Wᵀ + b) + r, W in PyTorch's
//! `[out, in]` layout, x of shape `[..., k]` flattened to rows. The residual folds a model's `x + proj(h)` into
//! the projection's epilogue: the same f32 add after the same rounded product, so one dispatch fewer and the same
//! bits as the separate add. Two kernels, chosen per adapter by `MatmulKernel::auto`:
//! - `shaders/matmul.wgsl`, tiled through workgroup memory, for GPUs (tile sizes are a parameter per call);
//! - `shaders/matmul_blocked.wgsl`, register-blocked without workgroup memory, for software adapters, where
//!   every load is a gather and the tiled kernel is load-bound.
//!
//! The CPU reference sits beside the host op.

use crate::gpu::{Context, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static MATMUL: Shader<Params> = Shader::new(ShaderSpec {
    name: "matmul",
    source: include_str!("../../shaders/matmul.wgsl"),
    consts: &[("BM", 64), ("BN", 64), ("BK", 16), ("TM", 4), ("TN", 4)],
    floats: &[],
    params: params_layout!(Params {
        m,
        n,
        k,
        act,
        has_bias,
        ldx,
        ldy,
        has_res
    }),
});

pub static MATMUL_BLOCKED: Shader<Params> = Shader::new(ShaderSpec {
    name: "matmul_blocked",
    source: include_str!("../../shaders/matmul_blocked.wgsl"),
    consts: &[
        ("RM", 16),
        ("RN4", 4),
        ("LANES", BLOCKED_LANES),
        ("LC", BLOCKED_LANES),
    ],
    floats: &[],
    params: params_layout!(Params {
        m,
        n,
        k,
        act,
        has_bias,
        ldx,
        ldy,
        has_res
    }),
});

/// Workgroup size of the blocked kernel: one 256-bit SIMD vector of f32 on lavapipe.
pub const BLOCKED_LANES: u32 = 8;
/// Largest register block (RM·RN accumulators) accepted: beyond 256, lavapipe's compile time passes 5 s and the
/// speed stops growing (measured: 16×16 9.9, 32×16 11.4 GFLOP/s at 1024³, but 16 s to compile).
pub const BLOCKED_MAX_REGS: u32 = 256;

/// Activation fused into the matmul epilogue (and used by the elementwise kernels).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Act {
    #[default]
    None = 0,
    /// Exact (erf) GELU, as PyTorch's default `nn.GELU()`.
    Gelu = 1,
    Silu = 2,
    Relu = 3,
}

impl Act {
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Act::None => v,
            Act::Gelu => 0.5 * v * (1.0 + erf(v as f64 * std::f64::consts::FRAC_1_SQRT_2) as f32),
            Act::Silu => v / (1.0 + (-v).exp()),
            Act::Relu => v.max(0.0),
        }
    }
}

/// erf in f64 (Abramowitz–Stegun 7.1.26 refined by one Newton step is overkill; use the series/continued fraction
/// split, accurate to ~1e-15) for the CPU references.
pub fn erf(x: f64) -> f64 {
    let a = x.abs();
    let r = if a < 2.5 {
        // Maclaurin series: erf(x) = 2/√π Σ (-1)^n x^(2n+1) / (n! (2n+1)).
        let mut term = a;
        let mut sum = a;
        let x2 = a * a;
        let mut n = 0.0;
        loop {
            n += 1.0;
            term *= -x2 / n;
            let add = term / (2.0 * n + 1.0);
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum * std::f64::consts::FRAC_2_SQRT_PI
    } else {
        // Continued fraction for erfc (Lentz), converges fast for large x.
        let x2 = a * a;
        let mut f = a;
        let mut c = a;
        let mut d = 0.0;
        let tiny = 1e-300;
        for k in 1..200 {
            let an = k as f64 * 0.5;
            d = a + an * d;
            d = if d.abs() < tiny { tiny } else { d };
            c = a + an / c;
            c = if c.abs() < tiny { tiny } else { c };
            d = 1.0 / d;
            let delta = c * d;
            f *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (-x2).exp() / (f * std::f64::consts::PI.sqrt())
    };
    if x < 0.0 {
        -r
    } else {
        r
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    m: u32,
    n: u32,
    k: u32,
    act: u32,
    has_bias: u32,
    ldx: u32,
    ldy: u32,
    has_res: u32,
}

/// Tile shape for one call. `Default` is sized for discrete GPUs; lavapipe is fine with it too.
#[derive(Clone, Copy, Debug)]
pub struct MatmulTiles {
    pub bm: u32,
    pub bn: u32,
    pub bk: u32,
    pub tm: u32,
    pub tn: u32,
}

impl Default for MatmulTiles {
    fn default() -> Self {
        MatmulTiles {
            bm: 64,
            bn: 64,
            bk: 16,
            tm: 4,
            tn: 4,
        }
    }
}

/// Register block of the software-adapter kernel: each invocation owns `rm` rows × `rn` columns of y (`rn` a
/// multiple of 4); `lc` of a workgroup's `BLOCKED_LANES` lanes sit side by side along n and the rest stack along m.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatmulBlock {
    pub rm: u32,
    pub rn: u32,
    pub lc: u32,
}

impl MatmulBlock {
    /// Lanes side by side along n, the rest stacked along m.
    pub fn new(rm: u32, rn: u32) -> MatmulBlock {
        MatmulBlock {
            rm,
            rn,
            lc: BLOCKED_LANES,
        }
    }

    /// 16 × 16 per lane where the product is big enough; a narrow y (n < 128) stacks lanes along m instead of
    /// shrinking the block, and small m or n shrink it by powers of two (few compiled variants), so little work
    /// goes to clamped edge rows. Measured at 1024³: 16×16 9.9, 16×8 7.5, 16×4 5.7 GFLOP/s.
    pub fn fit(m: usize, n: usize) -> MatmulBlock {
        let pow2 = |v: usize, cap: u32| (v.max(1).next_power_of_two() as u32).min(cap);
        let rn = pow2(n, 16).max(4);
        let lc = pow2(n.div_ceil(rn as usize), BLOCKED_LANES);
        let lr = (BLOCKED_LANES / lc) as usize;
        MatmulBlock {
            rm: pow2(m.div_ceil(lr), 16),
            rn,
            lc,
        }
    }
}

/// Which matmul kernel a call runs.
#[derive(Clone, Copy, Debug)]
pub enum MatmulKernel {
    Tiled(MatmulTiles),
    Blocked(MatmulBlock),
}

impl From<MatmulTiles> for MatmulKernel {
    fn from(t: MatmulTiles) -> Self {
        MatmulKernel::Tiled(t)
    }
}

impl From<MatmulBlock> for MatmulKernel {
    fn from(b: MatmulBlock) -> Self {
        MatmulKernel::Blocked(b)
    }
}

impl MatmulKernel {
    /// The kernel `matmul` runs on `ctx` for an m×n×k product: register-blocked on software adapters when k and
    /// n are multiples of 4 (it reads vec4 along k and writes vec4 along n), tiled otherwise.
    pub fn auto(ctx: &Context, m: usize, n: usize, k: usize) -> MatmulKernel {
        if ctx.software_forms() && k.is_multiple_of(4) && n.is_multiple_of(4) {
            MatmulKernel::Blocked(MatmulBlock::fit(m, n))
        } else {
            MatmulKernel::Tiled(MatmulTiles::default())
        }
    }

    pub fn describe(&self) -> String {
        match self {
            MatmulKernel::Tiled(t) => format!(
                "tiled {}x{}x{} ({}x{}/thread)",
                t.bm, t.bn, t.bk, t.tm, t.tn
            ),
            MatmulKernel::Blocked(b) => format!(
                "blocked {}x{}/lane, {}x{} lanes",
                b.rm,
                b.rn,
                BLOCKED_LANES / b.lc.max(1),
                b.lc
            ),
        }
    }
}

/// y = act(x · Wᵀ + b) into a new pooled tensor of shape `[..x.shape[..-1], n]`.
pub fn matmul(
    st: &mut Stage,
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    act: Act,
) -> Result<Tensor> {
    let ep = Epilogue {
        bias: b,
        act,
        residual: None,
    };
    matmul_epilogue(st, x, w, ep)
}

/// y = act(x · Wᵀ + b) + r (r: as many elements as y, laid out alike): a model's residual connection
/// `r + linear(x)` in the one dispatch.
pub fn matmul_add(
    st: &mut Stage,
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    act: Act,
    r: &Tensor,
) -> Result<Tensor> {
    let ep = Epilogue {
        bias: b,
        act,
        residual: Some(r),
    };
    matmul_epilogue(st, x, w, ep)
}

/// y = act(x · Wᵀ + bias) + residual into a new pooled tensor of shape `[..x.shape[..-1], n]`, with the kernel
/// `MatmulKernel::auto` picks.
pub fn matmul_epilogue(st: &mut Stage, x: &Tensor, w: &Tensor, ep: Epilogue) -> Result<Tensor> {
    let mut shape = x.shape;
    let n = *w.shape.first().unwrap_or(&0);
    if let Some(last) = shape.last_mut() {
        *last = n;
    }
    let y = st.alloc_f32(&shape)?;
    let k = x.dim_back(0);
    let kernel = MatmulKernel::auto(st.ctx(), x.numel() / k.max(1), n, k);
    matmul_epilogue_into(st, x, w, ep, &y, kernel)?;
    Ok(y)
}

/// What the matmul epilogue does to x · Wᵀ: y = act(x · Wᵀ + bias) + residual, the residual `[m, n]` laid out
/// like y.
#[derive(Clone, Copy, Default)]
pub struct Epilogue<'a> {
    pub bias: Option<&'a Tensor>,
    pub act: Act,
    pub residual: Option<&'a Tensor>,
}

/// As `matmul`, writing into `y` with an explicit kernel (`MatmulTiles` or `MatmulBlock`).
pub fn matmul_into(
    st: &mut Stage,
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    act: Act,
    y: &Tensor,
    kernel: impl Into<MatmulKernel>,
) -> Result<()> {
    let ep = Epilogue {
        bias: b,
        act,
        residual: None,
    };
    matmul_epilogue_into(st, x, w, ep, y, kernel)
}

/// y = act(x · Wᵀ + bias) + residual into `y` with an explicit kernel.
pub fn matmul_epilogue_into(
    st: &mut Stage,
    x: &Tensor,
    w: &Tensor,
    ep: Epilogue,
    y: &Tensor,
    kernel: impl Into<MatmulKernel>,
) -> Result<()> {
    let Epilogue {
        bias: b,
        act,
        residual,
    } = ep;
    if w.shape.len() != 2 || x.shape.is_empty() {
        return Err(Error::shape(
            "matmul",
            format!("x {:?} · W {:?}: W must be [out, in]", x.shape, w.shape),
        ));
    }
    let (n, k) = (w.shape[0], w.shape[1]);
    if x.dim_back(0) != k {
        return Err(Error::shape(
            "matmul",
            format!(
                "x {:?} has last dim {}, W {:?} expects {k}",
                x.shape,
                x.dim_back(0),
                w.shape
            ),
        ));
    }
    let m = x.numel() / k.max(1);
    if y.numel() != m * n {
        return Err(Error::shape(
            "matmul",
            format!("output {:?} cannot hold {m}×{n}", y.shape),
        ));
    }
    if let Some(b) = b {
        if b.numel() != n {
            return Err(Error::shape(
                "matmul",
                format!("bias {:?} for {n} outputs", b.shape),
            ));
        }
    }
    if let Some(r) = residual {
        if r.numel() != m * n || r.dtype != y.dtype {
            return Err(Error::shape(
                "matmul",
                format!("residual {:?} for a {m}×{n} output", r.shape),
            ));
        }
        if std::sync::Arc::ptr_eq(&r.buf, &y.buf) {
            return Err(Error::shape(
                "matmul",
                "the residual must not share a buffer with the output",
            ));
        }
    }
    let p = Params {
        m: m as u32,
        n: n as u32,
        k: k as u32,
        act: act as u32,
        has_bias: b.is_some() as u32,
        ldx: k as u32,
        ldy: n as u32,
        has_res: residual.is_some() as u32,
    };
    // Absent operands bind a tensor the kernel then never reads.
    let bias = b.unwrap_or(w);
    let res = residual.unwrap_or(x);
    match kernel.into() {
        MatmulKernel::Tiled(tiles) => dispatch_tiled(st, &p, [x, w, bias, y, res], tiles),
        MatmulKernel::Blocked(block) => dispatch_blocked(st, &p, [x, w, bias, y, res], block),
    }
}

/// Row tiles `rows` as (y, z) workgroups: the shaders map (y, z) to row tile y + z·gy, and skip tiles past the
/// last row.
fn row_groups(rows: u32) -> (u32, u32) {
    let gy = rows.clamp(1, crate::gpu::MAX_GROUPS_PER_DIM);
    (gy, rows.div_ceil(gy))
}

fn dispatch_tiled(st: &mut Stage, p: &Params, t: [&Tensor; 5], tiles: MatmulTiles) -> Result<()> {
    if tiles.tm == 0
        || tiles.tn == 0
        || tiles.bk == 0
        || !tiles.bm.is_multiple_of(tiles.tm)
        || !tiles.bn.is_multiple_of(tiles.tn)
    {
        return Err(Error::shape(
            "matmul",
            format!("tiles {tiles:?}: BM must divide by TM and BN by TN, all non-zero"),
        ));
    }
    // TM = TN = 4 runs the vec4-register variant; other micro-tiles the generic one. On lavapipe (AVX2, 8 lanes)
    // 8x4 named-register and array-of-vec4 variants measured 1.8-4x slower than 4x4: a vec4 per lane is four ymm
    // registers, so more accumulators spill.
    let entry = if tiles.tm == 4 && tiles.tn == 4 {
        "main_v4"
    } else {
        "main"
    };
    let k_ = st.kernel(
        &MATMUL,
        entry,
        &[
            ("BM", tiles.bm),
            ("BN", tiles.bn),
            ("BK", tiles.bk),
            ("TM", tiles.tm),
            ("TN", tiles.tn),
        ],
    )?;
    let gx = p.n.div_ceil(tiles.bn);
    let (gy, gz) = row_groups(p.m.div_ceil(tiles.bm));
    st.dispatch(&k_, p, &t, [gx, gy, gz])
}

fn dispatch_blocked(st: &mut Stage, p: &Params, t: [&Tensor; 5], block: MatmulBlock) -> Result<()> {
    if block.rm == 0
        || block.rn == 0
        || !block.rn.is_multiple_of(4)
        || block.rm * block.rn > BLOCKED_MAX_REGS
        || block.lc == 0
        || !BLOCKED_LANES.is_multiple_of(block.lc)
    {
        return Err(Error::shape(
            "matmul",
            format!(
                "register block {block:?}: need rn a multiple of 4, 1 ≤ rm·rn ≤ {BLOCKED_MAX_REGS}, lc dividing {BLOCKED_LANES}"
            ),
        ));
    }
    // vec4 loads along k and stores along n: k (the row stride of x and w) and n (that of y) must be multiples of
    // 4 and the views 16-byte aligned.
    let aligned = t.iter().all(|v| v.offset.is_multiple_of(16));
    if !p.k.is_multiple_of(4) || !p.n.is_multiple_of(4) || !aligned {
        return Err(Error::shape(
            "matmul",
            format!(
                "the blocked kernel reads and writes vec4: k = {} and n = {} must be multiples of 4 and views \
                 16-byte aligned (use the tiled kernel)",
                p.k, p.n
            ),
        ));
    }
    let k_ = st.kernel(
        &MATMUL_BLOCKED,
        "main",
        &[("RM", block.rm), ("RN4", block.rn / 4), ("LC", block.lc)],
    )?;
    let gx = p.n.div_ceil(block.rn * block.lc);
    let (gy, gz) = row_groups(p.m.div_ceil(block.rm * (BLOCKED_LANES / block.lc)));
    st.dispatch(&k_, p, &t, [gx, gy, gz])
}

/// CPU reference of the residual epilogue: `matmul_cpu`, then r added in f32 (as the kernels and the models' own
/// `r + y` do). `mnk` is (m, n, k).
pub fn matmul_add_cpu(
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    act: Act,
    r: &[f32],
    (m, n, k): (usize, usize, usize),
) -> Vec<f32> {
    let mut y = matmul_cpu(x, w, b, m, n, k, act);
    for (y, r) in y.iter_mut().zip(r) {
        *y += r;
    }
    y
}

/// CPU reference: y\[m, n\] = act(Σ_k x\[m, k\]·w\[n, k\] + b\[n\]), accumulated in f64.
pub fn matmul_cpu(
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    m: usize,
    n: usize,
    k: usize,
    act: Act,
) -> Vec<f32> {
    let mut y = vec![0f32; m * n];
    for i in 0..m {
        let xr = &x[i * k..(i + 1) * k];
        for j in 0..n {
            let wr = &w[j * k..(j + 1) * k];
            let mut s = 0f64;
            for t in 0..k {
                s += xr[t] as f64 * wr[t] as f64;
            }
            if let Some(b) = b {
                s += b[j] as f64;
            }
            y[i * n + j] = act.apply(s as f32);
        }
    }
    y
}
