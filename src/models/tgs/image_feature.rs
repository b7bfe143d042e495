//! TGS's per-point image features (spec §6.1, §6.2, §5.2): the projection camera (the OpenCV condition pose C_cv
//! and K from `CondCamera`, converted to the rasterizer's parameters), the per-image planes [rgb (3), mask, dist]
//! built once on the CPU, and the model-level wrappers around `ops::point_raster` and `ops::project_features`.
//! - mask M = (α > 0.5);
//! - dist = OpenCV `distanceTransform(1 − M, DIST_L2, 3)` (the 3×3 chamfer, steps 0.955 / 1.3693, two passes
//!   over a 1-pixel border of "infinity"; see `distance_transform_cpu`), divided by S/2 and clipped to [0, 1];
//!   with no foreground every distance is FLT_MAX and clips to 1.

use super::camera::{CondCamera, Mat3, Mat4};
use super::image::CondImage;
use crate::gpu::{Context, Stage, Tensor};
use crate::ops::point_raster::{point_raster, RasterCamera};
use crate::ops::project_features::{project_features, IMAGE_PLANES};
use crate::{Error, Result};

/// The camera the projections use: an OpenCV-convention c2w and K in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectionCamera {
    pub c2w: Mat4,
    pub intrinsics: Mat3,
}

impl ProjectionCamera {
    /// The main projection and SPD stage 0: C_cv (spec §5.3) with the unnormalised K.
    pub fn from_cond(cam: &CondCamera) -> Self {
        ProjectionCamera {
            c2w: cam.c2w_cv(),
            intrinsics: cam.intrinsics(),
        }
    }

    /// The op-level parameters.
    pub fn raster(&self) -> RasterCamera {
        RasterCamera {
            c2w: self.c2w,
            k: self.intrinsics,
        }
    }
}

/// α threshold of the binary mask.
pub const MASK_THRESHOLD: f32 = 0.5;

/// `getDistanceTransformMask(DIST_L2, 3)`: axial and diagonal step costs.
const STEP_HV: f32 = 0.955;
const STEP_DIAG: f32 = 1.3693;

/// The dist plane from α (or a binary mask) of a `size`×`size` image, row-major: OpenCV's 3×3 chamfer distance of
/// each background pixel to the nearest foreground pixel (α > 0.5), / (size/2), clipped to [0, 1].
///
/// The opencv-python wheels run this through IPP (`ippiDistanceTransform_3x3_8u32f_C1R`), which accumulates the
/// f32 step costs from FLT_MAX; the goldens follow it to ≤ 4e-9 (9 pixels differ by an ulp of path order),
/// whereas OpenCV's own C path (16-bit fixed-point steps, 62587 / 89738 / 2¹⁶) is off by up to 3.1e-6 there.
/// Both share the two-pass structure reproduced here: a 1-pixel border of "infinity", a forward pass taking
/// up-left, up, up-right and left, a backward pass taking down-right, down, down-left and right only where the
/// value exceeds one axial step.
pub fn distance_transform_cpu(mask: &[f32], size: usize) -> Vec<f32> {
    assert_eq!(mask.len(), size * size, "mask is not size×size");
    let (hv, diag) = (STEP_HV, STEP_DIAG);
    let w = size + 2; // one border column each side, one border row above and below
                      // FLT_MAX + a step rounds back to FLT_MAX: an empty mask stays at FLT_MAX and clips to 1.
    let mut t = vec![f32::MAX; w * (size + 2)];
    for i in 0..size {
        for j in 0..size {
            let k = (i + 1) * w + j + 1;
            t[k] = if mask[i * size + j] > MASK_THRESHOLD {
                0.0
            } else {
                (t[k - w - 1] + diag)
                    .min(t[k - w] + hv)
                    .min(t[k - w + 1] + diag)
                    .min(t[k - 1] + hv)
            };
        }
    }
    let half = size as f32 / 2.0;
    let mut out = vec![0f32; size * size];
    for i in (0..size).rev() {
        for j in (0..size).rev() {
            let k = (i + 1) * w + j + 1;
            let mut t0 = t[k];
            if t0 > hv {
                t0 = t0
                    .min(t[k + w + 1] + diag)
                    .min(t[k + w] + hv)
                    .min(t[k + w - 1] + diag)
                    .min(t[k + 1] + hv);
                t[k] = t0;
            }
            // TGS divides the f32 output by S/2 (f32 in numpy) and clips.
            out[i * size + j] = (t0 / half).clamp(0.0, 1.0);
        }
    }
    out
}

/// The image planes [5, S, S]: composited rgb (3), mask (α > 0.5 as 0/1), dist.
pub fn image_planes(img: &CondImage) -> Vec<f32> {
    let s = img.size;
    let n = s * s;
    let mut out = vec![0f32; IMAGE_PLANES * n];
    for i in 0..n {
        for c in 0..3 {
            out[c * n + i] = img.rgb[i * 3 + c];
        }
        out[3 * n + i] = if img.mask[i] > MASK_THRESHOLD {
            1.0
        } else {
            0.0
        };
    }
    out[4 * n..].copy_from_slice(&distance_transform_cpu(&img.mask, s));
    out
}

/// `image_planes` uploaded as a [5, S, S] tensor (once per image).
pub fn upload_image_planes(ctx: &Context, img: &CondImage) -> Result<Tensor> {
    if img.rgb.len() != img.size * img.size * 3 || img.mask.len() != img.size * img.size {
        return Err(Error::shape(
            "image_planes",
            format!(
                "rgb {} / mask {} values for a {}² image",
                img.rgb.len(),
                img.mask.len(),
                img.size
            ),
        ));
    }
    ctx.upload_f32(&image_planes(img), &[IMAGE_PLANES, img.size, img.size])
}

/// Rasterize `points` \[N, 3\] into the `size`² z-buffer: (`pix_to_point` \[S·S\] i32, `src_pixel` \[N\] i32).
pub fn project_points(
    st: &mut Stage,
    points: &Tensor,
    cam: &ProjectionCamera,
    size: usize,
) -> Result<(Tensor, Tensor)> {
    point_raster(st, points, &cam.raster(), size)
}

/// The main projection's per-point features F_proj [N, 3 + C + 2] = [rgb, upsampled main tokens, mask, dist] (spec
/// §6.1): `tokens` [1 + g², C] token-major, `planes` from `upload_image_planes`; also returns `src_pixel`.
pub fn projected_features(
    st: &mut Stage,
    points: &Tensor,
    cam: &ProjectionCamera,
    tokens: &Tensor,
    grid: usize,
    planes: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let size = *planes
        .shape
        .last()
        .ok_or_else(|| Error::shape("projected_features", "planes tensor has no shape"))?;
    let (_pix, src) = project_points(st, points, cam, size)?;
    let feats = project_features(st, &src, tokens, grid, size, Some(planes))?;
    Ok((feats, src))
}
