//! Point cloud → grasp-network frame on the GPU, in one workgroup: p' = s·(A·p + t0) with A, t0 from the frame map
//! (TGS object frame → camera or world frame) and s either given or fitted so the largest axis-aligned extent of
//! the input equals a known object size; then the cloud is centred on its mean, which the network expects. The
//! mean and the scale used come back beside the points so the caller can restore the frame without a readback
//! of its own. `transform_points_scaled` reads s from a device buffer instead (a depth fit's σ, recorded before
//! it in the same submission: `ops::depth_fit`).

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static TRANSFORM_POINTS: Shader<Params> = Shader::new(ShaderSpec {
    name: "transform_points",
    source: include_str!("../../shaders/transform_points.wgsl"),
    consts: &[("WG", WG), ("SCALE_BUFFER", 0)],
    floats: &[],
    params: params_layout!(Params {
        a0,
        a1,
        a2,
        n,
        fit_extent,
        scale,
        fit_to
    }),
});

const WG: u32 = 256;

/// The affine part and how the scale is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMap {
    /// Row-major 3×3 A.
    pub a: [[f32; 3]; 3],
    pub t0: [f32; 3],
    pub scale: MapScale,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MapScale {
    /// s as given.
    Fixed(f32),
    /// s = extent / (largest axis-aligned extent of the input).
    FitExtent(f32),
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    a0: [f32; 4],
    a1: [f32; 4],
    a2: [f32; 4],
    n: u32,
    fit_extent: u32,
    scale: f32,
    fit_to: f32,
}

/// CPU reference (f64): (centred points, [mean, s]).
pub fn transform_points_cpu(points: &[f32], m: &PointMap) -> (Vec<f32>, [f32; 4]) {
    let n = points.len() / 3;
    let s = match m.scale {
        MapScale::Fixed(s) => s as f64,
        MapScale::FitExtent(target) => {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for q in points.chunks_exact(3) {
                for k in 0..3 {
                    lo[k] = lo[k].min(q[k] as f64);
                    hi[k] = hi[k].max(q[k] as f64);
                }
            }
            let e = (0..3).map(|k| hi[k] - lo[k]).fold(1e-30, f64::max);
            target as f64 / e
        }
    };
    let map = |q: &[f32]| -> [f64; 3] {
        let mut v = [0f64; 3];
        for (r, vr) in v.iter_mut().enumerate() {
            *vr =
                s * ((0..3).map(|c| m.a[r][c] as f64 * q[c] as f64).sum::<f64>() + m.t0[r] as f64);
        }
        v
    };
    let mut mean = [0f64; 3];
    for q in points.chunks_exact(3) {
        let v = map(q);
        for k in 0..3 {
            mean[k] += v[k] / n.max(1) as f64;
        }
    }
    let out = points
        .chunks_exact(3)
        .flat_map(|q| {
            let v = map(q);
            (0..3).map(move |k| (v[k] - mean[k]) as f32)
        })
        .collect();
    (
        out,
        [mean[0] as f32, mean[1] as f32, mean[2] as f32, s as f32],
    )
}

/// As `transform_points` with s = `scale[0]` (f32), read on the device when the dispatch runs; `m.scale` is
/// ignored.
pub fn transform_points_scaled(
    st: &mut Stage,
    points: &Tensor,
    m: &PointMap,
    scale: &Tensor,
    out: &Tensor,
    meta: &Tensor,
) -> Result<()> {
    if scale.dtype != DType::F32 || scale.numel() == 0 {
        return Err(Error::shape(
            "transform_points",
            format!("scale {:?}: expected f32 with s at element 0", scale.shape),
        ));
    }
    record(st, points, m, Some(scale), out, meta)
}

/// GPU form: writes the centred points into `out` (`[n, 3]`, may be a view of a larger buffer) and
/// (mean, s) into `meta` (4 floats).
pub fn transform_points(
    st: &mut Stage,
    points: &Tensor,
    m: &PointMap,
    out: &Tensor,
    meta: &Tensor,
) -> Result<()> {
    record(st, points, m, None, out, meta)
}

fn record(
    st: &mut Stage,
    points: &Tensor,
    m: &PointMap,
    scale_src: Option<&Tensor>,
    out: &Tensor,
    meta: &Tensor,
) -> Result<()> {
    let n = points.numel() / 3;
    if points.numel() != 3 * n || n == 0 || out.numel() != points.numel() || meta.numel() != 4 {
        return Err(Error::shape(
            "transform_points",
            format!(
                "points {:?}, out {:?}, meta {:?}: expected [n, 3], [n, 3], [4] with n > 0",
                points.shape, out.shape, meta.shape
            ),
        ));
    }
    if points.dtype != DType::F32 {
        return Err(Error::shape("transform_points", "points must be f32"));
    }
    let (fit, scale, fit_to) = match m.scale {
        MapScale::Fixed(s) => (0, s, 0.0),
        MapScale::FitExtent(e) => (1, 1.0, e),
    };
    let row = |r: usize| [m.a[r][0], m.a[r][1], m.a[r][2], m.t0[r]];
    let p = Params {
        a0: row(0),
        a1: row(1),
        a2: row(2),
        n: n as u32,
        fit_extent: fit,
        scale,
        fit_to,
    };
    match scale_src {
        None => {
            let k = st.kernel(&TRANSFORM_POINTS, "transform_points", &[])?;
            st.dispatch(&k, &p, &[points, out, meta], [1, 1, 1])
        }
        Some(s) => {
            let k = st.kernel(
                &TRANSFORM_POINTS,
                "transform_points",
                &[("SCALE_BUFFER", 1)],
            )?;
            st.dispatch(&k, &p, &[points, out, meta, s], [1, 1, 1])
        }
    }
}
