//! Farthest point sampling (torch_cluster `fps` semantics with a fixed start index).
//!
//! dist_j = ‖p_j − p_s‖² for the start s, then repeatedly pick argmax(dist) (ties → lowest index) and lower dist_j to
//! min(dist_j, ‖p_j − p_new‖²). Squared distances are Σ(a−b)² in f32, summed x, y, z left to right — the same
//! formula on CPU and GPU so that picks agree exactly. Output indices are in selection order.

/// Squared distance exactly as every kernel computes it: ((dx·dx + dy·dy) + dz·dz), no fused multiply-add.
#[inline]
pub fn d2(a: &[f32], b: &[f32]) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// Number of FPS samples torch_cluster takes for `ratio`: ceil(f32(n) · f32(ratio)).
pub fn fps_count(n: usize, ratio: f32) -> usize {
    ((n as f32) * ratio).ceil() as usize
}

/// CPU reference. `points` is n×3 row-major; returns `m` indices in selection order.
pub fn fps_cpu(points: &[f32], m: usize, start: usize) -> Vec<u32> {
    let n = points.len() / 3;
    assert!(
        m <= n && start < n,
        "fps_cpu: m {m} / start {start} out of range for {n} points"
    );
    let mut dist: Vec<f32> = (0..n)
        .map(|j| d2(&points[3 * j..3 * j + 3], &points[3 * start..3 * start + 3]))
        .collect();
    let mut out = Vec::with_capacity(m);
    out.push(start as u32);
    for _ in 1..m {
        let mut best = 0usize;
        let mut bv = dist[0];
        for (j, &v) in dist.iter().enumerate().skip(1) {
            if v > bv {
                bv = v;
                best = j;
            }
        }
        out.push(best as u32);
        let c = [points[3 * best], points[3 * best + 1], points[3 * best + 2]];
        for (j, dj) in dist.iter_mut().enumerate() {
            let d = d2(&points[3 * j..3 * j + 3], &c);
            if d < *dj {
                *dj = d;
            }
        }
    }
    out
}

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static FPS: Shader<FpsParams> = Shader::new(ShaderSpec {
    name: "fps",
    source: include_str!("../../shaders/fps.wgsl"),
    consts: &[("WG", FPS_WG), ("R", 8), ("SUBGROUPS", 0)],
    floats: &[],
    params: params_layout!(FpsParams {
        n,
        m,
        start,
        k0,
        k1,
        _a,
        _b,
        _c
    }),
});

/// Threads of the one FPS workgroup (the default per-workgroup invocation limit).
pub const FPS_WG: u32 = 256;

/// How the FPS kernel runs: points cached in registers per thread, and whether the argmax uses subgroup ops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FpsConfig {
    pub cached: u32,
    pub subgroups: bool,
}

impl FpsConfig {
    /// Cache every point when that takes at most 128 per thread on a software adapter (measured on lavapipe at
    /// 20000 points: 5x faster than gathering them every pick; compile ≈ 4 s), at most 16 on a GPU (registers
    /// there are shared by the resident threads); rounded up to a multiple of 8 so few variants compile.
    /// Subgroup argmax wherever the device has subgroups (another 2.5x on lavapipe: 2 barriers per pick, not 9).
    pub fn auto(ctx: &crate::gpu::Context, n: usize) -> FpsConfig {
        let cap = if ctx.software_forms() { 128 } else { 16 };
        let need = n.div_ceil(FPS_WG as usize).div_ceil(8) * 8;
        FpsConfig {
            cached: need.min(cap) as u32,
            subgroups: ctx.has_subgroups(),
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FpsParams {
    n: u32,
    m: u32,
    start: u32,
    k0: u32,
    k1: u32,
    _a: u32,
    _b: u32,
    _c: u32,
}

/// Loop iterations llvmpipe lets one shader invocation run, all its loops together, before it silently ends the
/// loops (`LP_MAX_TGSI_LOOP_ITERATIONS` in Mesa's src/gallium/auxiliary/gallivm/lp_bld_limits.h, "shared between
/// every loop" of a shader; lavapipe and llvmpipe's GL both compile through gallivm). Measured here: a one-dispatch
/// FPS over 20000 points stopped after 729–1009 picks, at 65.5k ± 1 % iterations of its pick, streamed-tail and
/// tree loops together, in every configuration; the register-cached form (no streamed tail) stays far below.
pub const SOFTWARE_LOOP_LIMIT: usize = 65535;

/// How many picks one FPS dispatch makes: all `m` on a hardware adapter; on a software one (see
/// [`SOFTWARE_LOOP_LIMIT`]) as many as keep one invocation's loop iterations within half that limit (the half
/// covers how the count treats loop entries and exits), at least one. Per pick an invocation runs the pick loop
/// once, the streamed tail (the points past R·WG, a stride of WG apart) and, without subgroups, the log2 WG steps
/// of the tree reduction.
pub fn picks_per_dispatch(software: bool, n: usize, m: usize, cfg: FpsConfig) -> usize {
    if !software {
        return m;
    }
    let wg = FPS_WG as usize;
    let streamed = n.saturating_sub(cfg.cached as usize * wg).div_ceil(wg);
    let tree = if cfg.subgroups {
        0
    } else {
        wg.ilog2() as usize + 1
    };
    let per_pick = 2 + streamed + tree;
    (SOFTWARE_LOOP_LIMIT / 2 / per_pick).clamp(1, m)
}

/// Dispatches `fps` records for `m` picks of `n` points on this context.
pub fn fps_dispatches(ctx: &crate::gpu::Context, n: usize, m: usize) -> usize {
    m.div_ceil(picks_per_dispatch(
        ctx.is_software(),
        n,
        m,
        FpsConfig::auto(ctx, n),
    ))
}

/// GPU FPS over the first `n` rows of `pts` (n×3 f32): returns (indices \[m\] u32, picked points \[m, 3\] f32),
/// in one dispatch (on a software adapter, [`picks_per_dispatch`] picks a dispatch).
pub fn fps(
    st: &mut Stage,
    pts: &Tensor,
    n: usize,
    m: usize,
    start: usize,
) -> Result<(Tensor, Tensor)> {
    let cfg = FpsConfig::auto(st.ctx(), n);
    fps_with(st, pts, n, m, start, cfg)
}

/// As `fps` with an explicit kernel configuration (tests run every one).
pub fn fps_with(
    st: &mut Stage,
    pts: &Tensor,
    n: usize,
    m: usize,
    start: usize,
    cfg: FpsConfig,
) -> Result<(Tensor, Tensor)> {
    if m == 0 || m > n || start >= n || pts.numel() < 3 * n {
        return Err(Error::shape(
            "fps",
            format!(
                "m {m}, start {start} for {n} points (tensor {:?})",
                pts.shape
            ),
        ));
    }
    if cfg.subgroups && !st.ctx().has_subgroups() {
        return Err(Error::kernel(
            "fps",
            "subgroup argmax asked for, but the device has no subgroups",
        ));
    }
    let k = st.kernel(
        &FPS,
        "fps",
        &[("R", cfg.cached), ("SUBGROUPS", cfg.subgroups as u32)],
    )?;
    let dist = st.alloc(&[n], DType::F32)?;
    let idx = st.alloc(&[m], DType::U32)?;
    let pos = st.alloc(&[m, 3], DType::F32)?;
    let chunk = picks_per_dispatch(st.ctx().is_software(), n, m, cfg);
    for k0 in (0..m).step_by(chunk) {
        let k1 = (k0 + chunk).min(m);
        let p = FpsParams {
            n: n as u32,
            m: m as u32,
            start: start as u32,
            k0: k0 as u32,
            k1: k1 as u32,
            _a: 0,
            _b: 0,
            _c: 0,
        };
        st.dispatch(&k, &p, &[pts, &dist, &idx, &pos], [1, 1, 1])?;
    }
    Ok((idx, pos))
}
