//! The CPU reference renderer: plain per-pixel 3DGS blending, the oracle the GPU renderer is tested against.
//!
//! It follows the published 3DGS method with the constants of spec §10, written in f32 in the same operation order
//! as the WGSL kernels so that the two agree to rounding:
//! - Σ₃D = R·S·Sᵀ·Rᵀ with R from q / max(‖q‖, 1e−12) (w first) and S = diag(scale);
//! - cull when the view-space depth z ≤ 0.2 (this is also the defined result for a camera inside a Gaussian: a
//!   Gaussian whose centre is not at least 0.2 in front of the camera is dropped), when the 2-D covariance is not
//!   positive definite, or when the footprint rectangle covers no tile;
//! - Σ₂D = J·W·Σ₃D·Wᵀ·Jᵀ with x/z and y/z clamped at 1.3× the frustum edges, plus 0.3 px² on the diagonal;
//! - radius = ⌈3·√λ_max⌉ with λ from max(0.1, mid² − det); the footprint is the 16×16 tiles it touches;
//! - colour = SH (degree ≤ 3) for the direction camera → mean in world space, + 0.5, clamped at ≥ 0;
//! - per pixel, in (depth, index) order over the Gaussians whose rectangle covers the pixel's tile:
//!   α = min(0.99, o·exp(power)), skip if power > 0 or α < 1/255, stop before T·(1 − α) < 1e−4;
//!   C = Σ cᵢαᵢTᵢ + T·bg. The alpha image is 1 − T and the depth image the unnormalised Σ zᵢαᵢTᵢ.
//!
//! Pixel (i, j) is sampled at (i, j) in the projected coordinates u = fx·x/z + cx − 0.5 (see `camera`).

use super::camera::Camera;
use super::gaussian_ply::Gaussians;
use crate::{Error, Result};

/// Tile edge in pixels (3DGS's BLOCK_X = BLOCK_Y).
pub const TILE: u32 = 16;
/// View-space depth at or below which a Gaussian is culled.
pub const NEAR_CULL: f32 = 0.2;
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
pub const ALPHA_MAX: f32 = 0.99;
pub const T_MIN: f32 = 1e-4;
pub const LOW_PASS: f32 = 0.3;

pub const SH_C0: f32 = 0.282_094_8;
pub const SH_C1: f32 = 0.488_602_52;
pub const SH_C2: [f32; 5] = [
    1.092_548_4,
    -1.092_548_4,
    0.315_391_57,
    -1.092_548_4,
    0.546_274_2,
];
pub const SH_C3: [f32; 7] = [
    -0.590_043_6,
    2.890_611_4,
    -0.457_045_8,
    0.373_176_33,
    -0.457_045_8,
    1.445_305_7,
    -0.590_043_6,
];

/// Options shared by the CPU and GPU renderers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Background colour (TGS renders on white).
    pub background: [f32; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            background: [1.0, 1.0, 1.0],
        }
    }
}

/// A rendered frame, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderImage {
    pub width: u32,
    pub height: u32,
    /// `[h][w][3]`, linear, not clamped.
    pub rgb: Vec<f32>,
    /// `[h][w]`, 1 − final transmittance.
    pub alpha: Vec<f32>,
    /// `[h][w]`, Σ zᵢαᵢTᵢ (divide by alpha for the mean depth of the covered part).
    pub depth: Vec<f32>,
}

/// One Gaussian after projection; `rect` is empty (`[0, 0, 0, 0]`) for a culled one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projected {
    pub xy: [f32; 2],
    pub depth: f32,
    /// Inverse 2-D covariance (a, b, c) of [[a, b], [b, c]].
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
    pub radius: u32,
    /// Tile rectangle [x0, y0, x1, y1), in tiles.
    pub rect: [u32; 4],
}

impl Projected {
    pub fn n_tiles(&self) -> u32 {
        (self.rect[2] - self.rect[0]) * (self.rect[3] - self.rect[1])
    }
    const CULLED: Projected = Projected {
        xy: [0.0; 2],
        depth: 0.0,
        conic: [0.0; 3],
        opacity: 0.0,
        color: [0.0; 3],
        radius: 0,
        rect: [0; 4],
    };
}

/// Number of tiles across and down.
pub fn tile_grid(width: u32, height: u32) -> (u32, u32) {
    (width.div_ceil(TILE), height.div_ceil(TILE))
}

/// Real SH colour (before the +0.5 offset) for unit direction `d`; `sh` is `[(deg+1)²][3]`.
pub fn eval_sh(deg: u32, sh: &[f32], d: [f32; 3]) -> [f32; 3] {
    let c = |k: usize, ch: usize| sh[k * 3 + ch];
    let [x, y, z] = d;
    let mut out = [0f32; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let mut r = SH_C0 * c(0, ch);
        if deg > 0 {
            r = r - SH_C1 * y * c(1, ch) + SH_C1 * z * c(2, ch) - SH_C1 * x * c(3, ch);
            if deg > 1 {
                let (xx, yy, zz) = (x * x, y * y, z * z);
                let (xy, yz, xz) = (x * y, y * z, x * z);
                r = r
                    + SH_C2[0] * xy * c(4, ch)
                    + SH_C2[1] * yz * c(5, ch)
                    + SH_C2[2] * (2.0 * zz - xx - yy) * c(6, ch)
                    + SH_C2[3] * xz * c(7, ch)
                    + SH_C2[4] * (xx - yy) * c(8, ch);
                if deg > 2 {
                    r = r
                        + SH_C3[0] * y * (3.0 * xx - yy) * c(9, ch)
                        + SH_C3[1] * xy * z * c(10, ch)
                        + SH_C3[2] * y * (4.0 * zz - xx - yy) * c(11, ch)
                        + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * c(12, ch)
                        + SH_C3[4] * x * (4.0 * zz - xx - yy) * c(13, ch)
                        + SH_C3[5] * z * (xx - yy) * c(14, ch)
                        + SH_C3[6] * x * (xx - yy) * c(15, ch);
                }
            }
        }
        *o = r;
    }
    out
}

/// 3-D covariance (upper triangle xx, xy, xz, yy, yz, zz) from scale and quaternion (w, x, y, z).
pub fn covariance_3d(s: [f32; 3], q: [f32; 4]) -> [f32; 6] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        .sqrt()
        .max(1e-12);
    let (r, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    let rot = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - r * z),
            2.0 * (x * z + r * y),
        ],
        [
            2.0 * (x * y + r * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - r * x),
        ],
        [
            2.0 * (x * z - r * y),
            2.0 * (y * z + r * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    // M = R·S; Σ = M·Mᵀ.
    let m: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| rot[i][j] * s[j]));
    let dot = |a: usize, b: usize| m[a][0] * m[b][0] + m[a][1] * m[b][1] + m[a][2] * m[b][2];
    [
        dot(0, 0),
        dot(0, 1),
        dot(0, 2),
        dot(1, 1),
        dot(1, 2),
        dot(2, 2),
    ]
}

/// Projects Gaussian `i` (3DGS's preprocess step).
pub fn project_one(g: &Gaussians, i: usize, cam: &Camera) -> Projected {
    let t = cam.to_camera(g.means[i]);
    // Written so that NaN also culls.
    if t[2].partial_cmp(&NEAR_CULL) != Some(std::cmp::Ordering::Greater) {
        return Projected::CULLED;
    }
    let cov = covariance_3d(g.scales[i], g.rotations[i]);
    // Jacobian of the perspective map at the clamped mean (frustum edges ×1.3, as 3DGS).
    let (fx, fy) = (cam.fx, cam.fy);
    let lim_x0 = -1.3 * cam.cx / fx;
    let lim_x1 = 1.3 * (cam.width as f32 - cam.cx) / fx;
    let lim_y0 = -1.3 * cam.cy / fy;
    let lim_y1 = 1.3 * (cam.height as f32 - cam.cy) / fy;
    let tz = t[2];
    let tx = (t[0] / tz).clamp(lim_x0, lim_x1) * tz;
    let ty = (t[1] / tz).clamp(lim_y0, lim_y1) * tz;
    let j00 = fx / tz;
    let j02 = -fx * tx / (tz * tz);
    let j11 = fy / tz;
    let j12 = -fy * ty / (tz * tz);
    // T = J·W (2×3).
    let w = &cam.rot;
    let t0: [f32; 3] = std::array::from_fn(|k| j00 * w[0][k] + j02 * w[2][k]);
    let t1: [f32; 3] = std::array::from_fn(|k| j11 * w[1][k] + j12 * w[2][k]);
    let sig = [
        [cov[0], cov[1], cov[2]],
        [cov[1], cov[3], cov[4]],
        [cov[2], cov[4], cov[5]],
    ];
    let st = |v: &[f32; 3]| -> [f32; 3] {
        std::array::from_fn(|r| sig[r][0] * v[0] + sig[r][1] * v[1] + sig[r][2] * v[2])
    };
    let (s0, s1) = (st(&t0), st(&t1));
    let a = t0[0] * s0[0] + t0[1] * s0[1] + t0[2] * s0[2] + LOW_PASS;
    let b = t0[0] * s1[0] + t0[1] * s1[1] + t0[2] * s1[2];
    let c = t1[0] * s1[0] + t1[1] * s1[1] + t1[2] * s1[2] + LOW_PASS;
    let det = a * c - b * b;
    if det.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Projected::CULLED;
    }
    let det_inv = 1.0 / det;
    let conic = [c * det_inv, -b * det_inv, a * det_inv];
    let mid = 0.5 * (a + c);
    let disc = (mid * mid - det).max(0.1).sqrt();
    let lambda = (mid + disc).max(mid - disc);
    let radius = (3.0 * lambda.sqrt()).ceil();
    let u = fx * (t[0] / tz) + cam.cx - 0.5;
    let v = fy * (t[1] / tz) + cam.cy - 0.5;
    let (gx, gy) = tile_grid(cam.width, cam.height);
    let rect = tile_rect(u, v, radius, gx, gy);
    if !(radius.is_finite() && u.is_finite() && v.is_finite())
        || rect[2] <= rect[0]
        || rect[3] <= rect[1]
    {
        return Projected::CULLED;
    }
    let k = g.sh_coeffs();
    let pos = cam.position();
    let m = g.means[i];
    let d = [m[0] - pos[0], m[1] - pos[1], m[2] - pos[2]];
    let dn = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let dir = [d[0] / dn, d[1] / dn, d[2] / dn];
    let col = eval_sh(g.sh_degree, &g.sh[i * k * 3..(i + 1) * k * 3], dir);
    Projected {
        xy: [u, v],
        depth: tz,
        conic,
        opacity: g.opacities[i],
        color: col.map(|x| (x + 0.5).max(0.0)),
        radius: radius as u32,
        rect,
    }
}

/// Tile rectangle [x0, y0, x1, y1) of a footprint of `radius` pixels around (u, v), clamped to the grid.
pub fn tile_rect(u: f32, v: f32, radius: f32, gx: u32, gy: u32) -> [u32; 4] {
    let t = TILE as f32;
    let cl = |x: f32, hi: u32| x.clamp(0.0, hi as f32) as u32;
    [
        cl(((u - radius) / t).floor(), gx),
        cl(((v - radius) / t).floor(), gy),
        cl(((u + radius + t - 1.0) / t).floor(), gx),
        cl(((v + radius + t - 1.0) / t).floor(), gy),
    ]
}

/// Projects every Gaussian.
pub fn project_all(g: &Gaussians, cam: &Camera) -> Vec<Projected> {
    (0..g.len()).map(|i| project_one(g, i, cam)).collect()
}

/// Visible Gaussians in blending order: by depth, ties by index (what a stable sort of the index order gives).
pub fn depth_order(p: &[Projected]) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..p.len() as u32)
        .filter(|&i| p[i as usize].n_tiles() > 0)
        .collect();
    idx.sort_by(|&a, &b| {
        p[a as usize]
            .depth
            .total_cmp(&p[b as usize].depth)
            .then(a.cmp(&b))
    });
    idx
}

/// Blends one pixel over `list` (indices into `p`, front to back); returns (rgb, alpha, depth).
pub fn blend_pixel(
    p: &[Projected],
    list: &[u32],
    px: f32,
    py: f32,
    bg: [f32; 3],
) -> ([f32; 3], f32, f32) {
    let mut t = 1.0f32;
    let mut c = [0f32; 3];
    let mut depth = 0f32;
    for &gi in list {
        let g = &p[gi as usize];
        let dx = g.xy[0] - px;
        let dy = g.xy[1] - py;
        let power = -0.5 * (g.conic[0] * dx * dx + g.conic[2] * dy * dy) - g.conic[1] * dx * dy;
        if power > 0.0 {
            continue;
        }
        let alpha = (g.opacity * power.exp()).min(ALPHA_MAX);
        if alpha < ALPHA_MIN {
            continue;
        }
        let test_t = t * (1.0 - alpha);
        if test_t < T_MIN {
            break;
        }
        let w = alpha * t;
        for (ck, gk) in c.iter_mut().zip(g.color) {
            *ck += gk * w;
        }
        depth += g.depth * w;
        t = test_t;
    }
    (
        [c[0] + t * bg[0], c[1] + t * bg[1], c[2] + t * bg[2]],
        1.0 - t,
        depth,
    )
}

/// Renders on the CPU. Checks the camera and the scene first (zero-sized image, NaN values → error).
pub fn render_cpu(g: &Gaussians, cam: &Camera, opts: &RenderOptions) -> Result<RenderImage> {
    cam.validate()?;
    g.validate()?;
    let p = project_all(g, cam);
    let order = depth_order(&p);
    let (gx, gy) = tile_grid(cam.width, cam.height);
    let mut tiles: Vec<Vec<u32>> = vec![Vec::new(); (gx * gy) as usize];
    for &i in &order {
        let r = p[i as usize].rect;
        for ty in r[1]..r[3] {
            for tx in r[0]..r[2] {
                tiles[(ty * gx + tx) as usize].push(i);
            }
        }
    }
    let (w, h) = (cam.width as usize, cam.height as usize);
    let image = |n: usize| -> Result<Vec<f32>> {
        let mut v = Vec::new();
        v.try_reserve_exact(n).map_err(|_| {
            Error::input(format!(
                "out of memory: a {w}×{h} CPU render needs {} bytes for its image",
                n.saturating_mul(4)
            ))
        })?;
        v.resize(n, 0.0);
        Ok(v)
    };
    let mut img = RenderImage {
        width: cam.width,
        height: cam.height,
        rgb: image(w * h * 3)?,
        alpha: image(w * h)?,
        depth: image(w * h)?,
    };
    for y in 0..h {
        for x in 0..w {
            let list = &tiles[(y / TILE as usize) * gx as usize + x / TILE as usize];
            let (c, a, d) = blend_pixel(&p, list, x as f32, y as f32, opts.background);
            img.rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
            img.alpha[y * w + x] = a;
            img.depth[y * w + x] = d;
        }
    }
    Ok(img)
}
