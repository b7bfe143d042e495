//! LocalPoolPointnet's plane-cell kernels (`shaders/scatter_pool.wgsl`) and their CPU references: the cell of
//! each point on the planes xy, xz, yz, the per-cell scatter-max gathered back to the points (summed over the
//! planes and concatenated to the features), and the per-cell scatter-mean onto `[3, C, R, R]` planes.
//!
//! Cells follow TGS (`LocalPoolPointnet.forward`, spec §6.3) in f32 as torch computes them:
//! q = clamp(x, −0.6 + 1e-6, 0.6 − 1e-6), n = (q + 0.6) / 1.2, coordinate = trunc(n·R), slot = col + R·row with
//! (col, row) = (x, y), (x, z), (y, z). That map is monotonic in x, so the host turns it into R − 1 thresholds
//! (`cell_thresholds`) and the GPU only counts comparisons: no GPU rounding (divisions are not correctly
//! rounded in WGSL) can move a point across a cell boundary.
//!
//! Everything is deterministic: counts use integer atomics, the (slot, point) pairs are stably radix-sorted so
//! each cell lists its points in ascending index order, max is order-free and the mean sums in that order, as
//! torch's CPU scatter does.

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::prefix_sum::exclusive_scan;
use crate::ops::radix_sort::{sort_pairs, SortConfig};
use crate::params_layout;
use crate::{Error, Result};

/// Half-extent of the encoder's box (TGS `radius`, not in the weights).
pub const RADIUS: f64 = 0.6;
/// Inset of the clamp (TGS clamps to ±(radius − 1e-6)).
pub const CLAMP_EPS: f64 = 1e-6;
/// Thresholds the uniform holds, 4 per vec4: resolutions up to `4·MAXT4 + 1`.
const MAXT4: usize = 64;
const WG: u32 = 64;

pub static SCATTER_POOL: Shader<Params> = Shader::new(ShaderSpec {
    name: "scatter_pool",
    source: include_str!("../../shaders/scatter_pool.wgsl"),
    consts: &[("WG", WG), ("MAXT4", MAXT4 as u32)],
    floats: &[],
    params: params_layout!(Params {
        n,
        res,
        c,
        slots,
        thr
    }),
});

/// Largest plane resolution the kernels take.
pub const MAX_RES: usize = 4 * MAXT4 + 1;

/// Cell coordinate along one axis, exactly as torch computes it in f32 (clamp; (q − (−r)) / (r − (−r)), both
/// scalars rounded to f32; × R; `.long()` truncation, positive here). NaN → 0 (Rust's saturating cast).
pub fn cell_coord(x: f32, res: usize) -> u32 {
    let lo = (-RADIUS + CLAMP_EPS) as f32;
    let hi = (RADIUS - CLAMP_EPS) as f32;
    let q = x.clamp(lo, hi);
    let n = (q - (-RADIUS) as f32) / (2.0 * RADIUS) as f32;
    (n * res as f32) as u32
}

/// Monotonic u32 key of an f32 (total order of non-NaN values), and its inverse.
fn ord_key(x: f32) -> u32 {
    let b = x.to_bits();
    if b >> 31 == 1 {
        !b
    } else {
        b | 0x8000_0000
    }
}
fn from_key(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & 0x7FFF_FFFF } else { !k })
}

/// t[k − 1] = the smallest f32 x with `cell_coord(x) ≥ k`, for k = 1 .. R − 1 (binary search over the f32 order;
/// valid because `cell_coord` is monotonic). The GPU coordinate is #{k : x ≥ t[k − 1]}.
pub fn cell_thresholds(res: usize) -> Result<Vec<f32>> {
    if res == 0 || res > MAX_RES {
        return Err(Error::shape(
            "scatter_pool",
            format!("plane resolution {res}, expected 1 ..= {MAX_RES}"),
        ));
    }
    let lo = ord_key((-RADIUS + CLAMP_EPS) as f32);
    let hi = ord_key((RADIUS - CLAMP_EPS) as f32);
    let mut t = Vec::with_capacity(res - 1);
    for k in 1..res as u32 {
        if cell_coord(from_key(hi), res) < k {
            return Err(Error::shape(
                "scatter_pool",
                format!("plane resolution {res}: cell {k} is unreachable in f32"),
            ));
        }
        // Invariant: cell(lo_k) < k ≤ cell(hi_k).
        let (mut a, mut b) = (lo, hi);
        while b - a > 1 {
            let m = a + (b - a) / 2;
            if cell_coord(from_key(m), res) >= k {
                b = m;
            } else {
                a = m;
            }
        }
        t.push(from_key(b));
    }
    Ok(t)
}

/// CPU reference: slots [3, n] (plane-major; slot = plane·R² + col + R·row) of points [n, 3].
pub fn cell_slots_cpu(points: &[f32], res: usize) -> Vec<u32> {
    let n = points.len() / 3;
    let r2 = (res * res) as u32;
    let r = res as u32;
    let mut s = vec![0u32; 3 * n];
    for i in 0..n {
        let c = [0, 1, 2].map(|a| cell_coord(points[3 * i + a], res));
        s[i] = c[0] + r * c[1];
        s[n + i] = r2 + c[0] + r * c[2];
        s[2 * n + i] = 2 * r2 + c[1] + r * c[2];
    }
    s
}

/// CPU reference of `pool_concat`: [n, 2c] = [feat | Σ_planes scatter-max(feat by cell) at the point's cell].
pub fn pool_concat_cpu(slots: &[u32], feat: &[f32], c: usize, res: usize) -> Vec<f32> {
    let n = slots.len() / 3;
    let ns = 3 * res * res;
    let mut pooled = vec![0f32; ns * c];
    let mut seen = vec![false; ns];
    for (k, &s) in slots.iter().enumerate() {
        let (i, s) = (k % n, s as usize);
        let row = &feat[i * c..(i + 1) * c];
        let dst = &mut pooled[s * c..(s + 1) * c];
        if seen[s] {
            for (d, &v) in dst.iter_mut().zip(row) {
                *d = d.max(v);
            }
        } else {
            dst.copy_from_slice(row);
            seen[s] = true;
        }
    }
    let mut out = vec![0f32; n * 2 * c];
    for i in 0..n {
        let o = &mut out[i * 2 * c..(i + 1) * 2 * c];
        o[..c].copy_from_slice(&feat[i * c..(i + 1) * c]);
        let [a, b, d] = [0, 1, 2].map(|p| slots[p * n + i] as usize * c);
        for ch in 0..c {
            o[c + ch] = (pooled[a + ch] + pooled[b + ch]) + pooled[d + ch];
        }
    }
    out
}

/// CPU reference of `plane_mean`: [3, c, R, R], each cell the mean of its points' features summed in ascending
/// point index (f32), empty cells 0.
pub fn plane_mean_cpu(slots: &[u32], feat: &[f32], c: usize, res: usize) -> Vec<f32> {
    let n = slots.len() / 3;
    let r2 = res * res;
    let mut sum = vec![0f32; 3 * r2 * c];
    let mut cnt = vec![0u32; 3 * r2];
    // Plane-major then ascending point index: each cell's sum runs in index order.
    for (k, &s) in slots.iter().enumerate() {
        let (i, s) = (k % n, s as usize);
        cnt[s] += 1;
        for ch in 0..c {
            sum[s * c + ch] += feat[i * c + ch];
        }
    }
    let mut out = vec![0f32; 3 * c * r2];
    for s in 0..3 * r2 {
        let (plane, cell) = (s / r2, s % r2);
        for ch in 0..c {
            out[(plane * c + ch) * r2 + cell] = sum[s * c + ch] / cnt[s].max(1) as f32;
        }
    }
    out
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    n: u32,
    res: u32,
    c: u32,
    slots: u32,
    thr: [[f32; 4]; MAXT4],
}

/// Cells of one point cloud on the three planes, sorted: what the pooling kernels read.
pub struct PlaneCells {
    pub n: usize,
    pub res: usize,
    /// [3, n] slots (plane-major), u32.
    pub slots: Tensor,
    /// \[3R²\] points per slot, u32.
    pub counts: Tensor,
    /// \[3R²\] exclusive prefix sum of `counts`, u32.
    pub offsets: Tensor,
    /// \[3n\] point indices sorted by slot, ascending within a slot, u32.
    pub order: Tensor,
    params: Params,
}

impl PlaneCells {
    fn params(&self, c: usize) -> Params {
        Params {
            c: c as u32,
            ..self.params
        }
    }
}

fn check_rows(op: &str, t: &Tensor, n: usize, c: usize) -> Result<()> {
    if t.dtype != DType::F32 || t.numel() != n * c {
        return Err(Error::shape(
            op,
            format!(
                "tensor {:?} {:?}, expected [{n}, {c}] f32",
                t.shape, t.dtype
            ),
        ));
    }
    Ok(())
}

/// Cells of `points` [n, 3] on planes of resolution `res`, bucketed by slot (counting + stable radix sort).
pub fn plane_cells(st: &mut Stage, points: &Tensor, res: usize) -> Result<PlaneCells> {
    let n = points.numel() / 3;
    check_rows("plane_cells points", points, n, 3)?;
    if n == 0 || 3 * n > u32::MAX as usize {
        return Err(Error::shape(
            "plane_cells",
            format!("{n} points, expected at least 1"),
        ));
    }
    let thr = cell_thresholds(res)?;
    let mut params = Params {
        n: n as u32,
        res: res as u32,
        c: 0,
        slots: (3 * res * res) as u32,
        thr: [[0.0; 4]; MAXT4],
    };
    for (k, &t) in thr.iter().enumerate() {
        params.thr[k / 4][k % 4] = t;
    }
    let ns = 3 * res * res;
    let keys = st.alloc(&[3, n], DType::U32)?;
    let vals = st.alloc(&[3 * n], DType::U32)?;
    let counts = st.alloc(&[ns], DType::U32)?;
    st.zero(&counts);
    let f1 = st.alloc(&[1], DType::F32)?;
    let f2 = st.alloc(&[1], DType::F32)?;
    let k = st.kernel(&SCATTER_POOL, "cells", &[])?;
    st.dispatch_linear(
        &k,
        &params,
        &[
            points, &keys, &vals, &counts, points, points, points, &f1, &f2,
        ],
        (n as u32).div_ceil(WG),
    )?;
    let cfg = SortConfig::for_adapter(st.ctx());
    let (offsets, _) = exclusive_scan(st, &counts, ns, cfg)?;
    let bits = u32::BITS - (ns as u32 - 1).max(1).leading_zeros();
    let (_, order) = sort_pairs(st, &keys, &vals, 3 * n, bits, cfg)?;
    Ok(PlaneCells {
        n,
        res,
        slots: keys,
        counts,
        offsets,
        order,
        params,
    })
}

/// [n, 2c] = [feat | Σ over the planes of the scatter-max of `feat` [n, c] at the point's cell] (empty cells are
/// 0, but a point's own cells never are).
pub fn pool_concat(st: &mut Stage, cells: &PlaneCells, feat: &Tensor, c: usize) -> Result<Tensor> {
    let n = cells.n;
    check_rows("pool_concat features", feat, n, c)?;
    let ns = 3 * cells.res * cells.res;
    let p = cells.params(c);
    let pooled = st.alloc(&[ns, c], DType::F32)?;
    let out = st.alloc(&[n, 2 * c], DType::F32)?;
    let u1 = st.alloc(&[1], DType::U32)?;
    let u2 = st.alloc(&[1], DType::U32)?;
    let f1 = st.alloc(&[1], DType::F32)?;
    let km = st.kernel(&SCATTER_POOL, "pool_max", &[])?;
    let c_ = &cells;
    st.dispatch_linear(
        &km,
        &p,
        &[
            feat,
            &u1,
            &u2,
            &c_.counts,
            &c_.offsets,
            &c_.order,
            feat,
            &pooled,
            &f1,
        ],
        ((ns * c) as u32).div_ceil(WG),
    )?;
    let kg = st.kernel(&SCATTER_POOL, "pool_gather", &[])?;
    st.dispatch_linear(
        &kg,
        &p,
        &[
            feat,
            &c_.slots,
            &u1,
            &c_.counts,
            &c_.offsets,
            &c_.order,
            feat,
            &pooled,
            &out,
        ],
        ((n * 2 * c) as u32).div_ceil(WG),
    )?;
    Ok(out)
}

/// Scatter-mean of `feat` [n, c] onto the planes: [3, c, R, R] ([plane, channel, row, col]), empty cells 0.
pub fn plane_mean(st: &mut Stage, cells: &PlaneCells, feat: &Tensor, c: usize) -> Result<Tensor> {
    check_rows("plane_mean features", feat, cells.n, c)?;
    let (r, ns) = (cells.res, 3 * cells.res * cells.res);
    let p = cells.params(c);
    let out = st.alloc(&[3, c, r, r], DType::F32)?;
    let u1 = st.alloc(&[1], DType::U32)?;
    let u2 = st.alloc(&[1], DType::U32)?;
    let f1 = st.alloc(&[1], DType::F32)?;
    let k = st.kernel(&SCATTER_POOL, "plane_mean", &[])?;
    st.dispatch_linear(
        &k,
        &p,
        &[
            feat,
            &u1,
            &u2,
            &cells.counts,
            &cells.offsets,
            &cells.order,
            feat,
            &f1,
            &out,
        ],
        ((ns * c) as u32).div_ceil(WG),
    )?;
    Ok(out)
}
