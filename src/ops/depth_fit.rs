//! Robust fit of a depth image's metric scale σ and offset δ along the crop centre's ray to a reconstructed cloud,
//! on the GPU (`shaders/depth_fit.wgsl`, recorded into the frame's one submission) with its CPU reference
//! `depth_fit_cpu` (the same algorithm in f64; `pipeline::frames` uses it for `fit_scale`).
//!
//! **The model.** With v = R·p + t1 a cloud point in the camera frame at scale 1 (`DepthFitGeometry`), the
//! metric point is q = σ·(v + e·axis), e = δ/σ. Scaling about the camera centre keeps rays, so the pixel a point
//! lands on depends on e alone: for each e the observed depths are fixed and σ(e) is a 1-D robust fit (the median
//! of the ratios depth / model depth). e is chosen by least median of squares over the visible points (robust to
//! half of them being outliers; a visible point that lands on no valid masked pixel counts as an outlier).
//!
//! **The estimator**, in the order it runs:
//! 1. visibility: a z-buffer over cells sized so about six front-surface points share one (`VIS_CELLS` pixels
//!    of mask per point landing on it); a point is visible within `VIS_TOL` cell widths (metric, at its depth) of
//!    its cell's nearest point — steep faces up to ~70° pass, the far side of the object does not;
//! 2. an observation of a visible point at offset e: q = v + e·axis projected, the depth there sampled from the
//!    3×3 block around the nearest pixel (its valid masked pixels that agree with the block's median to `AGREE`,
//!    a least-squares plane through them evaluated at the point; the median when fewer than 3 agree or they are
//!    collinear);
//! 3. `ROUNDS` rounds of 2K + 1 candidate offsets each, evaluated in parallel (one workgroup per candidate):
//!    `LMEDS` rounds of the LMedS cost (the median absolute residual over the visible points at σ(e), unobserved
//!    = +∞), each round a grid centred on the previous round's best over ±(the previous round's step), the first
//!    over ±(the cloud's largest axis-aligned extent); then two rounds of a truncated quadratic (inliers within
//!    τ = `INLIER_K`·`MAD`·the median absolute residual at the LMedS optimum, floored at `TAU_FLOOR` of the
//!    median depth; the cost Σ min(r², τ²) at the inliers' least-squares σ, τ² per unobserved point), which uses
//!    every inlier's residual where the median is coarse, over ±(the first round's step) and then its step. A
//!    round keeps its centre unless another candidate costs strictly less (the lowest index among equals);
//! 4. σ by `REFITS` least-squares refits over the inliers at the chosen e (threshold as in 3, from the current σ).
//!
//! Without depth relief among the observations at e = 0 (standard deviation of the model depths < `RELIEF` of
//! their mean) e cannot be separated from σ: e = 0, one round. The outcome (`DepthFitOut`) carries a status:
//! too few observations (< `MIN_OBS` at e = 0, or inliers in a refit, with the count) or a failed fit (σ not
//! finite and > 0); the pipeline raises it at collect time.
//!
//! Every median is an exact select (the GPU's: 4 radix passes of 8 bits over the f32 bits of the non-negative
//! keys, inside one workgroup), the upper median of an even count (rank n/2), as the reference's.

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static DEPTH_FIT: Shader<Params> = Shader::new(ShaderSpec {
    name: "depth_fit",
    source: include_str!("../../shaders/depth_fit.wgsl"),
    consts: &[
        ("WG", WG),
        ("K", K),
        ("LMEDS", LMEDS),
        ("ROUNDS", ROUNDS),
        ("REFITS", REFITS),
        ("MIN_OBS", MIN_OBS),
    ],
    floats: &[
        ("TAU_FLOOR", TAU_FLOOR),
        ("MAD", MAD),
        ("INLIER_K", INLIER_K),
        ("AGREE", AGREE),
        ("RELIEF", RELIEF),
        ("VIS_CELLS", VIS_CELLS),
        ("VIS_TOL", VIS_TOL),
        ("BIG", BIG),
    ],
    params: params_layout!(Params {
        r0,
        r1,
        r2,
        axis,
        k,
        w,
        h,
        n,
        area,
        round,
        _p0,
        _p1,
        _p2
    }),
});

const WG: u32 = 256;
/// Candidates per round: 2K + 1, the centre at index K.
pub const K: u32 = 32;
/// Rounds of the LMedS cost, then of the truncated quadratic, `ROUNDS` in all.
pub const LMEDS: u32 = 3;
pub const ROUNDS: u32 = 5;
/// Inlier least-squares refits of σ at the chosen offset.
pub const REFITS: u32 = 5;
/// Fewest observations (and inliers) a fit takes.
pub const MIN_OBS: u32 = 3;
/// Smallest inlier threshold, relative to the median depth (1e-4: 0.05 mm at 0.5 m). Only noiseless depth reaches
/// it (the MAD term rules otherwise); it must stay below the sub-millimetre residuals of the points just behind a
/// silhouette that the z-buffer lets through, which would otherwise flatten the fitted relief.
pub const TAU_FLOOR: f32 = 1e-4;
/// The normal distribution's MAD → standard deviation factor.
pub const MAD: f32 = 1.4826;
/// Inliers lie within this many (MAD-estimated) standard deviations.
pub const INLIER_K: f32 = 3.0;
/// A 3×3 block's pixels agreeing with its median to this fraction are one surface.
pub const AGREE: f32 = 0.01;
/// Least standard deviation of the model depths, relative to their mean, that separates offset from scale.
pub const RELIEF: f32 = 0.01;
/// Mask pixels per point landing on the mask, per visibility cell (about six front-surface points a cell).
pub const VIS_CELLS: f32 = 12.0;
/// A point is visible within this many cell widths (metric, at its depth) of its cell's nearest point.
pub const VIS_TOL: f32 = 3.0;
/// The cost of an invalid candidate (the kernel's +∞).
pub const BIG: f32 = 3.0e38;

/// Words of the fit's outcome (`DepthFitOut::from_words`): what the frame's readback carries.
pub const OUT_WORDS: usize = 16;
/// Where `work` (`depth_fit_with_scratch`) holds the camera points and the chosen offset.
pub const WORK_CAM: usize = 576;
pub const WORK_E_FINAL: usize = 10;
const CAM: usize = WORK_CAM;
const ATOM_HEADER: usize = 16;

/// The outcome's status: the fit holds.
pub const STATUS_OK: u32 = 0;
/// Fewer than `MIN_OBS` observations at e = 0 (or inliers in a refit); `DepthFitOut::count` says how many.
pub const STATUS_TOO_FEW: u32 = 1;
/// σ came out non-finite or ≤ 0.
pub const STATUS_FAILED: u32 = 2;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    axis: [f32; 4],
    k: [f32; 4],
    w: u32,
    h: u32,
    n: u32,
    area: u32,
    round: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

/// The camera the cloud is fitted through: v = R·p + t1 (TGS frame → camera frame at scale 1, offset 0), the
/// unit ray the offset moves along, the intrinsics (OpenCV pixel centres) and the depth image's size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthFitGeometry {
    /// Row-major R.
    pub r: [[f64; 3]; 3],
    pub t1: [f64; 3],
    pub axis: [f64; 3],
    /// fx, fy, cx, cy.
    pub k: [f64; 4],
    pub width: usize,
    pub height: usize,
}

/// The depth image and mask as the fit reads them, one f32 per pixel: the depth where masked and valid (finite,
/// > 0), −1 where masked and invalid, 0 where not masked. Also the masked pixel count.
pub fn encode_depth(metres: &[f32], mask: &[bool]) -> (Vec<f32>, usize) {
    let enc = metres
        .iter()
        .zip(mask)
        .map(|(&z, &m)| match (m, z.is_finite() && z > 0.0) {
            (false, _) => 0.0,
            (true, true) => z,
            (true, false) => -1.0,
        })
        .collect();
    (enc, mask.iter().filter(|&&m| m).count())
}

/// What a fit found: σ, δ, the status and the statistics. The words of `OUT_WORDS` the kernel writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthFitOut {
    pub sigma: f64,
    pub delta: f64,
    /// `STATUS_OK`, `STATUS_TOO_FEW` or `STATUS_FAILED`.
    pub status: u32,
    /// With `STATUS_TOO_FEW`, how many observations (or inliers) there were; with `STATUS_FAILED`, σ.
    pub count: f64,
    pub visible: usize,
    /// Visible points observed at the chosen offset.
    pub observed: usize,
    pub inliers: usize,
    pub rms_m: f64,
    pub threshold_m: f64,
    pub offset_fitted: bool,
    /// Candidate offsets evaluated.
    pub evaluations: usize,
    /// The chosen e = δ/σ.
    pub e: f64,
}

impl DepthFitOut {
    /// The kernel's outcome words (`OUT_WORDS` f32). Errors on another length.
    pub fn from_words(w: &[f32]) -> Result<DepthFitOut> {
        if w.len() != OUT_WORDS {
            return Err(Error::Device(format!(
                "the depth fit's outcome has {} words, expected {OUT_WORDS}",
                w.len()
            )));
        }
        let u = |v: f32| {
            if v.is_finite() && v > 0.0 {
                v as usize
            } else {
                0
            }
        };
        Ok(DepthFitOut {
            sigma: w[0] as f64,
            delta: w[1] as f64,
            status: if w[2].is_finite() {
                w[2] as u32
            } else {
                STATUS_FAILED
            },
            count: w[3] as f64,
            visible: u(w[4]),
            observed: u(w[5]),
            inliers: u(w[6]),
            rms_m: w[7] as f64,
            threshold_m: w[8] as f64,
            offset_fitted: w[9] != 0.0,
            evaluations: u(w[10]),
            e: w[11] as f64,
        })
    }
}

fn check(cloud: &Tensor, depth: &Tensor, g: &DepthFitGeometry) -> Result<usize> {
    let n = cloud.numel() / 3;
    // per-point dispatches are 1-D
    if n == 0 || cloud.numel() != 3 * n || cloud.dtype != DType::F32 || n > 65535 * WG as usize {
        return Err(Error::shape(
            "depth_fit",
            format!(
                "cloud {:?}: expected [n, 3] f32 with 0 < n ≤ {}",
                cloud.shape,
                65535 * WG as usize
            ),
        ));
    }
    if g.width == 0 || g.height == 0 || depth.numel() != g.width * g.height {
        return Err(Error::shape(
            "depth_fit",
            format!(
                "depth {:?}: expected {}×{} pixels",
                depth.shape, g.width, g.height
            ),
        ));
    }
    Ok(n)
}

/// GPU form: the fit of the `[n, 3]` cloud (TGS frame) to `depth` (`encode_depth`'s layout, `area` masked
/// pixels), recorded into `st`; the outcome's `OUT_WORDS` f32 (`DepthFitOut::from_words`): σ at element 0, δ at 1.
pub fn depth_fit(
    st: &mut Stage,
    cloud: &Tensor,
    depth: &Tensor,
    area: usize,
    g: &DepthFitGeometry,
) -> Result<Tensor> {
    Ok(depth_fit_with_scratch(st, cloud, depth, area, g)?.0)
}

/// `depth_fit` with its scratch, for tests of its stages: (outcome, work, observations). `work` holds the chosen
/// e at `WORK_E_FINAL` and the scale-1 camera points `[n, 4]` (x, y, z, visible 0/1) from `WORK_CAM`; the
/// observations `[2K + 1, n]` (model z, depth; model z 0 = none) hold the chosen offset's in row 0.
pub fn depth_fit_with_scratch(
    st: &mut Stage,
    cloud: &Tensor,
    depth: &Tensor,
    area: usize,
    g: &DepthFitGeometry,
) -> Result<(Tensor, Tensor, Tensor)> {
    let n = check(cloud, depth, g)?;
    let pixels = g.width * g.height;
    let cands = (2 * K + 1) as usize;
    let atoms = st.alloc(&[ATOM_HEADER + pixels], DType::U32)?;
    let work = st.alloc_f32(&[CAM + 4 * n])?;
    let obs = st.alloc_f32(&[cands * n, 2])?;
    let out = st.alloc_f32(&[OUT_WORDS])?;
    let row = |r: usize| {
        let m = g.r[r];
        [m[0] as f32, m[1] as f32, m[2] as f32, g.t1[r] as f32]
    };
    let mut p = Params {
        r0: row(0),
        r1: row(1),
        r2: row(2),
        axis: [g.axis[0] as f32, g.axis[1] as f32, g.axis[2] as f32, 0.0],
        k: g.k.map(|v| v as f32),
        w: g.width as u32,
        h: g.height as u32,
        n: n as u32,
        area: area as u32,
        round: 0,
        _p0: 0,
        _p1: 0,
        _p2: 0,
    };
    let ctx = st.ctx();
    let kern = |e: &str| ctx.kernel(&DEPTH_FIT, e, &[]);
    let t: [&Tensor; 6] = [cloud, depth, &atoms, &work, &obs, &out];
    let per_point = (n as u32).div_ceil(WG);
    st.dispatch_linear(
        &kern("depth_fit_clear")?,
        &p,
        &t,
        ((ATOM_HEADER + pixels) as u32).div_ceil(WG),
    )?;
    for e in [
        "depth_fit_project",
        "depth_fit_zbuffer",
        "depth_fit_visible",
    ] {
        st.dispatch(&kern(e)?, &p, &t, [per_point, 1, 1])?;
    }
    let (observe, cost, pick) = (
        kern("depth_fit_observe")?,
        kern("depth_fit_cost")?,
        kern("depth_fit_pick")?,
    );
    for round in 0..ROUNDS {
        p.round = round;
        st.dispatch(&observe, &p, &t, [per_point, cands as u32, 1])?;
        st.dispatch(&cost, &p, &t, [cands as u32, 1, 1])?;
        st.dispatch(&pick, &p, &t, [1, 1, 1])?;
    }
    p.round = ROUNDS;
    st.dispatch(&observe, &p, &t, [per_point, 1, 1])?;
    st.dispatch(&kern("depth_fit_final")?, &p, &t, [1, 1, 1])?;
    Ok((out, work, obs))
}

// ---------------------------------------------------------------- CPU reference (f64)

/// The rank-th smallest; NaN when rank ≥ len (the kernel's select has no answer there either).
fn nth(v: &mut [f64], rank: usize) -> f64 {
    if rank >= v.len() {
        return f64::NAN;
    }
    let (_, m, _) = v.select_nth_unstable_by(rank, |a, b| a.total_cmp(b));
    *m
}

/// Pixel-edge coordinates of a camera point in front.
fn project(g: &DepthFitGeometry, q: [f64; 3]) -> Option<[f64; 2]> {
    (q[2] > 0.0).then(|| {
        [
            g.k[0] * q[0] / q[2] + g.k[2] + 0.5,
            g.k[1] * q[1] / q[2] + g.k[3] + 0.5,
        ]
    })
}

fn pixel_of(g: &DepthFitGeometry, q: [f64; 3]) -> Option<usize> {
    let x = project(g, q)?;
    let (c, r) = (x[0].floor(), x[1].floor());
    (c >= 0.0 && r >= 0.0 && c < g.width as f64 && r < g.height as f64)
        .then(|| r as usize * g.width + c as usize)
}

/// The kernel's `sample_depth` at pixel-edge coordinates `x` (see the module doc, step 2): None when the block
/// has no valid masked pixel.
pub fn sample_depth(g: &DepthFitGeometry, depth: &[f32], x: [f64; 2]) -> Option<f64> {
    let (u, v) = (x[0] - 0.5, x[1] - 0.5);
    let cf = (u + 0.5).floor().clamp(-2.0, g.width as f64 + 2.0);
    let rf = (v + 0.5).floor().clamp(-2.0, g.height as f64 + 2.0);
    let (c0, r0) = (cf as i64, rf as i64);
    let mut px = [(0.0, 0.0, 0.0); 9];
    let mut n = 0;
    for dr in -1..=1i64 {
        for dc in -1..=1i64 {
            let (r, c) = (r0 + dr, c0 + dc);
            if c < 0 || r < 0 || c >= g.width as i64 || r >= g.height as i64 {
                continue;
            }
            let z = depth[r as usize * g.width + c as usize] as f64;
            if z > 0.0 {
                px[n] = (dc as f64, dr as f64, z);
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let mut zs: Vec<f64> = px[..n].iter().map(|p| p.2).collect();
    let zmed = nth(&mut zs, n / 2);
    let mut m = [[0.0f64; 3]; 3];
    let mut q = [0.0f64; 3];
    let mut kept = 0;
    for &(du, dv, z) in &px[..n] {
        if (z - zmed).abs() <= AGREE as f64 * zmed {
            let f = [1.0, du, dv];
            for i in 0..3 {
                for j in 0..3 {
                    m[i][j] += f[i] * f[j];
                }
                q[i] += f[i] * z;
            }
            kept += 1;
        }
    }
    let mt = glam::DMat3::from_cols_array_2d(&m);
    let det = mt.determinant();
    if kept < 3 || det.abs() < 0.5 {
        return Some(zmed);
    }
    let a = mt.inverse() * glam::DVec3::from_array(q);
    Some(a.x + a.y * (u - cf) + a.z * (v - rf))
}

/// One candidate's numbers: cost, σ, observations, valid, mean and std of the model depths.
struct Cand {
    cost: f64,
    sigma: f64,
    n_obs: usize,
    valid: bool,
    mean: f64,
    sd: f64,
}

/// CPU reference (f64) of `depth_fit`: `cloud` flat `[n, 3]` (TGS frame), `depth` in `encode_depth`'s layout
/// with `area` masked pixels.
pub fn depth_fit_cpu(
    cloud: &[f32],
    depth: &[f32],
    area: usize,
    g: &DepthFitGeometry,
) -> Result<DepthFitOut> {
    let n = cloud.len() / 3;
    if n == 0 || cloud.len() != 3 * n || depth.len() != g.width * g.height || g.width == 0 {
        return Err(Error::shape(
            "depth_fit",
            format!(
                "cloud of {} values, depth of {} for {}×{}: expected [n, 3] and the image's pixels",
                cloud.len(),
                depth.len(),
                g.width,
                g.height
            ),
        ));
    }
    let pts: Vec<[f64; 3]> = cloud
        .chunks_exact(3)
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect();
    let v: Vec<[f64; 3]> = pts
        .iter()
        .map(|p| {
            let r = |i: usize| g.r[i][0] * p[0] + g.r[i][1] * p[1] + g.r[i][2] * p[2] + g.t1[i];
            [r(0), r(1), r(2)]
        })
        .collect();
    let span = (0..3)
        .map(|k| {
            let (lo, hi) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            });
            hi - lo
        })
        .fold(0.0, f64::max);
    // 1. visibility
    let pix: Vec<Option<usize>> = v.iter().map(|&q| pixel_of(g, q)).collect();
    let n_in = pix
        .iter()
        .filter(|p| p.is_some_and(|i| depth[i] != 0.0))
        .count()
        .max(1);
    let cell = (VIS_CELLS as f64 * area as f64 / n_in as f64)
        .sqrt()
        .max(1.0);
    let gw = (g.width as f64 / cell).ceil() as usize;
    let gh = (g.height as f64 / cell).ceil() as usize;
    let cell_of = |i: usize| {
        let (c, r) = (i % g.width, i / g.width);
        ((r as f64 / cell) as usize).min(gh - 1) * gw + ((c as f64 / cell) as usize).min(gw - 1)
    };
    let mut zmin = vec![f64::INFINITY; gw * gh];
    for (i, p) in pix.iter().enumerate() {
        if let Some(p) = p {
            let c = cell_of(*p);
            zmin[c] = zmin[c].min(v[i][2]);
        }
    }
    let f = g.k[0].min(g.k[1]);
    let visible: Vec<usize> = (0..n)
        .filter(|&i| {
            pix[i]
                .is_some_and(|p| v[i][2] <= zmin[cell_of(p)] + VIS_TOL as f64 * cell * v[i][2] / f)
        })
        .collect();
    let n_vis = visible.len();
    // 2. observations at an offset
    let observe = |e: f64| -> Vec<(f64, f64)> {
        visible
            .iter()
            .filter_map(|&i| {
                let q = [0, 1, 2].map(|k| v[i][k] + g.axis[k] * e);
                let x = project(g, q)?;
                sample_depth(g, depth, x).map(|z| (q[2], z))
            })
            .collect()
    };
    let valid = |n_obs: usize| n_obs >= MIN_OBS as usize && 2 * n_obs > n_vis;
    let ratio_median = |obs: &[(f64, f64)]| {
        let mut r: Vec<f64> = obs.iter().map(|&(m, z)| z / m).collect();
        let k = r.len() / 2;
        nth(&mut r, k)
    };
    let resid_median = |obs: &[(f64, f64)], s: f64| {
        let mut r: Vec<f64> = obs.iter().map(|&(m, z)| (z - s * m).abs()).collect();
        let k = r.len() / 2;
        nth(&mut r, k)
    };
    let depth_median = |obs: &[(f64, f64)]| {
        let mut r: Vec<f64> = obs.iter().map(|o| o.1).collect();
        let k = r.len() / 2;
        nth(&mut r, k)
    };
    // 3. one candidate's cost in round `round` (threshold `tau` for the polish)
    let eval = |e: f64, round: u32, tau: f64| -> (Cand, Vec<(f64, f64)>) {
        let obs = observe(e);
        let n_obs = obs.len();
        let mean = obs.iter().map(|o| o.0).sum::<f64>() / n_obs.max(1) as f64;
        let sd =
            (obs.iter().map(|o| (o.0 - mean).powi(2)).sum::<f64>() / n_obs.max(1) as f64).sqrt();
        let sigma = ratio_median(&obs);
        let ok = valid(n_obs);
        let cost = if !ok {
            f64::INFINITY
        } else if round < LMEDS {
            let rank = n_vis / 2;
            if rank < n_obs {
                let mut r: Vec<f64> = obs.iter().map(|&(m, z)| (z - sigma * m).abs()).collect();
                nth(&mut r, rank)
            } else {
                f64::INFINITY
            }
        } else {
            let inl = obs.iter().filter(|&&(m, z)| (z - sigma * m).abs() <= tau);
            let (mut a, mut b, mut ni) = (0.0, 0.0, 0);
            for &(m, z) in inl {
                a += m * z;
                b += m * m;
                ni += 1;
            }
            let s = if ni >= MIN_OBS as usize { a / b } else { sigma };
            let sse: f64 = obs
                .iter()
                .map(|&(m, z)| (z - s * m).powi(2).min(tau * tau))
                .sum();
            sse + tau * tau * (n_vis - n_obs) as f64
        };
        let c = Cand {
            cost,
            sigma,
            n_obs,
            valid: ok,
            mean,
            sd,
        };
        (c, obs)
    };
    let k = K as usize;
    let cand_e =
        |center: f64, half: f64, i: usize| center + half * ((i as f64 - k as f64) / k as f64);
    let (mut center, mut half) = (0.0, span);
    let (mut tau, mut fitted, mut polish) = (0.0, false, false);
    let (mut status, mut count) = (STATUS_OK, 0.0);
    let (mut n_obs0, mut sigma0, mut valid0) = (0, f64::NAN, false);
    let mut e_final = 0.0;
    for round in 0..ROUNDS {
        let live = round == 0 || (fitted && (round < LMEDS || polish));
        if !live {
            continue;
        }
        let cands: Vec<(Cand, Vec<(f64, f64)>)> = (0..=2 * k)
            .map(|i| eval(cand_e(center, half, i), round, tau))
            .collect();
        if round == 0 {
            let c0 = &cands[k].0;
            (n_obs0, sigma0, valid0) = (c0.n_obs, c0.sigma, c0.valid);
            if c0.n_obs < MIN_OBS as usize {
                (status, count) = (STATUS_TOO_FEW, c0.n_obs as f64);
                fitted = false;
            } else {
                fitted = c0.sd >= RELIEF as f64 * c0.mean;
            }
        }
        if fitted && (round < LMEDS || polish) {
            let mut best = k;
            for i in 0..=2 * k {
                if cands[i].0.cost < cands[best].0.cost {
                    best = i;
                }
            }
            let e = cand_e(center, half, best);
            center = e;
            e_final = e;
            if round + 1 == LMEDS {
                half = span / k as f64;
                polish = cands[best].0.valid;
                if polish {
                    let (c, obs) = &cands[best];
                    let mad = resid_median(obs, c.sigma);
                    tau = (INLIER_K as f64 * MAD as f64 * mad)
                        .max(TAU_FLOOR as f64 * depth_median(obs));
                }
            } else {
                half /= k as f64;
            }
        }
    }
    // 4. σ by inlier least squares at the chosen offset
    let obs = observe(e_final);
    let n_obs = obs.len();
    let mut s = ratio_median(&obs);
    if !valid(n_obs) {
        s = sigma0;
        if status == STATUS_OK && !valid0 {
            (status, count) = (STATUS_TOO_FEW, n_obs0 as f64);
        }
    }
    let (mut inliers, mut rms, mut thr) = (0, 0.0, 0.0);
    if status == STATUS_OK {
        let floor = TAU_FLOOR as f64 * depth_median(&obs);
        for _ in 0..REFITS {
            let t = (INLIER_K as f64 * MAD as f64 * resid_median(&obs, s)).max(floor);
            let inl: Vec<(f64, f64)> = obs
                .iter()
                .filter(|&&(m, z)| (z - s * m).abs() <= t)
                .copied()
                .collect();
            if inl.len() < MIN_OBS as usize {
                (status, count) = (STATUS_TOO_FEW, inl.len() as f64);
                break;
            }
            s = inl.iter().map(|o| o.0 * o.1).sum::<f64>()
                / inl.iter().map(|o| o.0 * o.0).sum::<f64>();
            let ss: f64 = inl.iter().map(|&(m, z)| (z - s * m).powi(2)).sum();
            inliers = inl.len();
            rms = (ss / inl.len() as f64).sqrt();
            thr = t;
        }
    }
    if status == STATUS_OK && !(s.is_finite() && s > 0.0 && s < BIG as f64) {
        (status, count) = (STATUS_FAILED, s);
    }
    if status != STATUS_OK {
        s = 1.0;
    }
    let rounds = if !fitted {
        1
    } else if polish {
        ROUNDS
    } else {
        LMEDS
    };
    Ok(DepthFitOut {
        sigma: s,
        delta: s * e_final,
        status,
        count,
        visible: n_vis,
        observed: n_obs,
        inliers,
        rms_m: rms,
        threshold_m: thr,
        offset_fitted: fitted,
        evaluations: (rounds * (2 * K + 1)) as usize,
        e: e_final,
    })
}
