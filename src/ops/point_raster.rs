//! Point z-buffer with PyTorch3D's naive point-rasterizer semantics (`bin_size = 0`, `points_per_pixel = 1`), the
//! projection TGS uses to give points image features (spec §6.2, §5.2; fixture README §4 "pytorch3d"):
//! - the camera is an OpenCV c2w and pixel intrinsics K; `cameras_from_opencv_projection` turns w2c = c2w⁻¹ and
//!   K into PyTorch3D's row-vector world→view matrix (R transposed, x and y negated) and an in-NDC projection
//!   (focal length and principal point divided by min(H, W)/2); points go through both by homogeneous row-vector
//!   products with a divide by w, and keep the view z as depth;
//! - pixel (r, c) has NDC centre (1 − (2c+1)/S, 1 − (2r+1)/S); a point is a candidate if z ≥ 0 and
//!   dx² + dy² < r² in f32 (r = 0.0075 NDC);
//! - the winner is the smallest z, ties to the lowest point index → `pix_to_point` [S·S] i32, −1 empty;
//! - TGS's feature assignment `feat[idx] = pixel_feat` on CPU leaves each point the largest pixel index it wins →
//!   `src_pixel` \[N\] i32, −1 when it wins none.
//!
//! CPU references: the literal all-pairs rule (every pixel tests every point) and the per-point window form the
//! kernel uses; they agree exactly (tested).

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

/// `points_projection`'s `raster_point_radius` (NDC units; 0.945 px at S = 252). Architectural, not in weights.
pub const RADIUS_NDC: f32 = 0.0075;

pub static POINT_RASTER: Shader<RasterParams> = Shader::new(ShaderSpec {
    name: "point_raster",
    source: include_str!("../../shaders/point_raster.wgsl"),
    consts: &[("WG", 64)],
    floats: &[],
    params: params_layout!(RasterParams {
        n,
        size,
        _p,
        view,
        proj,
        radius
    }),
});

/// The camera of one projection: an OpenCV-convention c2w (x right, y down, z forward) and K in pixels, both
/// row-major. Changing it per frame only changes the kernel's uniform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterCamera {
    pub c2w: [[f32; 4]; 4],
    pub k: [[f32; 3]; 3],
}

/// The numbers the kernel evaluates, in f32 as PyTorch3D holds them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterTransform {
    /// Row j of the world→view map: view_j = ((p0·m\[j\]\[0\] + p1·m\[j\]\[1\]) + p2·m\[j\]\[2\]) + m\[j\]\[3\], i.e. column j of
    /// PyTorch3D's row-vector matrix [[R_p3d, 0], [T_p3d, 1]] (the w column is (0, 0, 0, 1), so w = 1 exactly).
    pub view: [[f32; 4]; 3],
    /// NDC focal lengths and principal point (fx, fy, px, py).
    pub proj: [f32; 4],
    pub size: usize,
}

/// 4×4 inverse by Gauss–Jordan with partial pivoting in f64 (torch.inverse's f32 LU agrees to rounding; exact for
/// the signed-permutation rotations of the TGS condition camera).
fn inverse4(m: &[[f32; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut a = [[0f64; 8]; 4];
    for i in 0..4 {
        for j in 0..4 {
            a[i][j] = m[i][j] as f64;
        }
        a[i][4 + i] = 1.0;
    }
    for col in 0..4 {
        let piv = (col..4).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        let pv = a[piv][col].abs();
        if pv.is_nan() || pv <= 1e-12 {
            return None;
        }
        a.swap(col, piv);
        let d = a[col][col];
        for v in a[col].iter_mut() {
            *v /= d;
        }
        let prow = a[col];
        for (r, row) in a.iter_mut().enumerate() {
            let f = row[col];
            if r != col && f != 0.0 {
                for (v, pv) in row.iter_mut().zip(prow) {
                    *v -= f * pv;
                }
            }
        }
    }
    let mut out = [[0f64; 4]; 4];
    for i in 0..4 {
        out[i].copy_from_slice(&a[i][4..]);
    }
    Some(out)
}

impl RasterCamera {
    /// PyTorch3D's view and NDC numbers for a `size`×`size` image (`cameras_from_opencv_projection`).
    pub fn transform(&self, size: usize) -> Result<RasterTransform> {
        if size == 0 {
            return Err(Error::shape("point_raster", "image size 0"));
        }
        let finite = self.c2w.iter().flatten().all(|v| v.is_finite())
            && self.k.iter().flatten().all(|v| v.is_finite());
        let w2c = inverse4(&self.c2w).filter(|_| finite).ok_or_else(|| {
            Error::input("projection camera: c2w is not an invertible finite matrix")
        })?;
        // R_p3d = Rᵀ with columns 0, 1 negated, T_p3d = t with entries 0, 1 negated: row j of `view` is
        // s_j·(R[j][0], R[j][1], R[j][2], t[j]).
        let mut view = [[0f32; 4]; 3];
        for (j, row) in view.iter_mut().enumerate() {
            let s = if j < 2 { -1.0f32 } else { 1.0 };
            for (i, v) in row.iter_mut().enumerate() {
                *v = s * (w2c[j][i] as f32);
            }
        }
        let s = size as f32;
        let scale = s / 2.0; // min(H, W) / 2
        let c0 = s / 2.0;
        let proj = [
            self.k[0][0] / scale,
            self.k[1][1] / scale,
            -(self.k[0][2] - c0) / scale,
            -(self.k[1][2] - c0) / scale,
        ];
        Ok(RasterTransform { view, proj, size })
    }
}

impl RasterTransform {
    /// (NDC x, NDC y, view z) of one point, in the kernel's f32 order.
    pub fn project(&self, p: &[f32]) -> (f32, f32, f32) {
        let row = |m: &[f32; 4]| ((p[0] * m[0] + p[1] * m[1]) + p[2] * m[2]) + m[3];
        let (vx, vy, vz) = (row(&self.view[0]), row(&self.view[1]), row(&self.view[2]));
        let x = (vx * self.proj[0] + vz * self.proj[2]) / vz;
        let y = (vy * self.proj[1] + vz * self.proj[3]) / vz;
        (x, y, vz)
    }
}

/// NDC centre of pixel column (or row) `c`.
fn centre(c: usize, size: usize) -> f32 {
    1.0 - (2 * c + 1) as f32 / size as f32
}

fn covers(x: f32, y: f32, r: usize, c: usize, size: usize) -> bool {
    let dx = centre(c, size) - x;
    let dy = centre(r, size) - y;
    dx * dx + dy * dy < RADIUS_NDC * RADIUS_NDC
}

/// The pixels (inclusive range, clamped) along one axis that a disc at NDC `x` can touch (see the shader).
fn window(x: f32, size: usize) -> std::ops::RangeInclusive<usize> {
    let s = size as f32;
    let lo = ((s * (1.0 - x - RADIUS_NDC) - 1.0) * 0.5)
        .floor()
        .clamp(-1.0, s) as i64;
    let hi = ((s * (1.0 - x + RADIUS_NDC) - 1.0) * 0.5)
        .ceil()
        .clamp(-1.0, s) as i64;
    let lo = lo.max(0);
    let hi = hi.min(size as i64 - 1);
    if lo > hi {
        #[allow(clippy::reversed_empty_ranges)]
        return 1..=0;
    }
    lo as usize..=hi as usize
}

/// `src_pixel` from a winner map: the last (largest) pixel each point wins.
fn assign(pix: &[i32], n: usize) -> Vec<i32> {
    let mut src = vec![-1i32; n];
    for (k, &w) in pix.iter().enumerate() {
        if w >= 0 {
            src[w as usize] = k as i32;
        }
    }
    src
}

/// The literal rule: every pixel in row-major order scans every point; a later point replaces the best only on a
/// strictly smaller z. O(S²·N): for small inputs and for validating the window form.
pub fn point_raster_literal_cpu(points: &[f32], t: &RasterTransform) -> (Vec<i32>, Vec<i32>) {
    let size = t.size;
    let n = points.len() / 3;
    let proj: Vec<(f32, f32, f32)> = points.chunks_exact(3).map(|p| t.project(p)).collect();
    let mut pix = vec![-1i32; size * size];
    for r in 0..size {
        for c in 0..size {
            let mut best: Option<(f32, usize)> = None;
            for (i, &(x, y, z)) in proj.iter().enumerate() {
                // PyTorch3D: `if (pz < 0) continue;` (NaN passes this, then fails the radius test)
                if z < 0.0 || !covers(x, y, r, c, size) {
                    continue;
                }
                if best.is_none_or(|(bz, _)| z < bz) {
                    best = Some((z, i));
                }
            }
            pix[r * size + c] = best.map_or(-1, |(_, i)| i as i32);
        }
    }
    let src = assign(&pix, n);
    (pix, src)
}

/// The kernel's form: each point, in index order, visits only its window (`pix_to_point`, `src_pixel`).
pub fn point_raster_cpu(points: &[f32], t: &RasterTransform) -> (Vec<i32>, Vec<i32>) {
    let size = t.size;
    let n = points.len() / 3;
    let mut zbuf = vec![f32::INFINITY; size * size];
    let mut pix = vec![-1i32; size * size];
    for (i, p) in points.chunks_exact(3).enumerate() {
        let (x, y, z) = t.project(p);
        if z < 0.0 || !x.is_finite() || !y.is_finite() {
            continue;
        }
        for r in window(y, size) {
            for c in window(x, size) {
                let k = r * size + c;
                // index order + strict < keeps the lowest index on a depth tie; −0 == +0 here as in the kernel
                if covers(x, y, r, c, size) && (pix[k] < 0 || z < zbuf[k]) {
                    zbuf[k] = z;
                    pix[k] = i as i32;
                }
            }
        }
    }
    let src = assign(&pix, n);
    (pix, src)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RasterParams {
    n: u32,
    size: u32,
    _p: [u32; 2],
    view: [[f32; 4]; 3],
    proj: [f32; 4],
    radius: [f32; 4],
}

/// GPU rasterization of `points` \[N, 3\] f32: (`pix_to_point` \[S·S\] i32 row-major, −1 empty; `src_pixel` \[N\] i32,
/// −1 for points that win no pixel).
pub fn point_raster(
    st: &mut Stage,
    points: &Tensor,
    cam: &RasterCamera,
    size: usize,
) -> Result<(Tensor, Tensor)> {
    if points.shape.len() != 2 || points.shape[1] != 3 || points.dtype != DType::F32 {
        return Err(Error::shape(
            "point_raster",
            format!(
                "points {:?} {:?}, expected [N, 3] f32",
                points.shape, points.dtype
            ),
        ));
    }
    let n = points.shape[0];
    // Indices and pixel numbers must stay below the 0xFFFFFFFF "empty" key and fit an i32.
    if n >= i32::MAX as usize || size * size >= i32::MAX as usize {
        return Err(Error::shape(
            "point_raster",
            format!("{n} points on {size}² pixels exceed the i32 index range"),
        ));
    }
    let t = cam.transform(size)?;
    let k_init = st.kernel(&POINT_RASTER, "init", &[])?;
    let k_depth = st.kernel(&POINT_RASTER, "min_depth", &[])?;
    let k_index = st.kernel(&POINT_RASTER, "min_index", &[])?;
    let k_assign = st.kernel(&POINT_RASTER, "assign", &[])?;
    let zbuf = st.alloc(&[size * size], DType::U32)?;
    let pix = st.alloc(&[size * size], DType::I32)?;
    let src = st.alloc(&[n], DType::I32)?;
    let p = RasterParams {
        n: n as u32,
        size: size as u32,
        _p: [0; 2],
        view: t.view,
        proj: t.proj,
        // 1.0: the kernel's `keep` multiplier, which must be opaque to the shader compiler
        radius: [RADIUS_NDC, RADIUS_NDC * RADIUS_NDC, 1.0, 0.0],
    };
    let bufs = [points, &zbuf, &pix, &src];
    st.dispatch_linear(&k_init, &p, &bufs, ((size * size) as u32).div_ceil(64))?;
    let groups = (n as u32).div_ceil(64);
    st.dispatch_linear(&k_depth, &p, &bufs, groups)?;
    st.dispatch_linear(&k_index, &p, &bufs, groups)?;
    st.dispatch_linear(&k_assign, &p, &bufs, groups)?;
    Ok((pix, src))
}

/// Test hook for the kernel's correctly rounded division: rows (a, b, k) with a/b > 0; the kernel starts k ulps
/// away from the device quotient and returns the corrected quotient's bits [N] (as i32).
#[doc(hidden)]
pub fn div_rn_test(st: &mut Stage, abk: &Tensor) -> Result<Tensor> {
    let n = abk.numel() / 3;
    let k = st.kernel(&POINT_RASTER, "div_test", &[])?;
    let out = st.alloc(&[n], DType::I32)?;
    let scratch = st.alloc(&[1], DType::U32)?;
    let p = RasterParams {
        n: n as u32,
        size: 1,
        _p: [0; 2],
        view: [[0.0; 4]; 3],
        proj: [0.0; 4],
        radius: [RADIUS_NDC, RADIUS_NDC * RADIUS_NDC, 1.0, 0.0],
    };
    st.dispatch_linear(
        &k,
        &p,
        &[abk, &scratch, &scratch, &out],
        (n as u32).div_ceil(64),
    )?;
    Ok(out)
}
