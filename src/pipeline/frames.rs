//! Frames and metric scale: the map from TGS's normalised object frame to the real camera (OpenCV axes, metres)
//! and on to the world. Pure CPU, f64.
//!
//! **TGS frame** (spec §1.3): world z up, the condition camera at C = (d_t, 0, 0) (d_t = `--camera-distance`,
//! default 1.9) looking at the origin, OpenCV c2w `CondCamera::c2w_cv()`, intrinsics f_t = 126/tan(20°), c = 126 at
//! 252 px. A TGS point with condition-camera coordinates (x, y, z) projects to condition pixel-edge coordinates
//! p_t = (f_t·x/z + 126, f_t·y/z + 126) (spec §6.2; pixel (r, c) spans [c, c+1)×[r, r+1)).
//!
//! **Real camera**: OpenCV axes (x right, y down, z forward), metres. Its intrinsics `Intrinsics { fx, fy, cx, cy }`
//! (pixels of the ORIGINAL image) use OpenCV's pixel-centre convention as `io::depth` does: pixel (r, c) has its
//! centre at u = c, v = r, so the pixel-edge coordinate x corresponds to u = x − 0.5. Condition coordinate p_t
//! corresponds to original edge coordinate x0 + p_t·side/252 (`CropBox`).
//!
//! **The map.** The crop seen through K is modelled as a virtual pinhole camera at the real camera's centre whose
//! optical axis is the ray `axis` through the crop centre and whose roll and angular pixel size are the
//! least-squares (polar-decomposition) fit of the real crop's pixel → ray Jacobian at that centre (this handles
//! fx ≠ fy and off-axis crops to first order). Its focal length in condition pixels is f_r
//! (`FrameMap::cond_focal_real`, ≈ √(fx·fy)·252/side up to the tilt's cos θ factors). `FrameMap::apply(p) = scale·R·p + t` with R = R_v·R_cvᵀ (TGS camera axes → virtual
//! camera axes) and t = (scale·d_eff + offset)·axis, where d_eff = d_t·f_r/f_t (`distance_per_scale`): the TGS
//! origin lands at DISTANCE scale·d_eff (+ offset, from a depth fit) along the crop centre's ray. With the default
//! intrinsics (`default_intrinsics`: the TGS camera scaled to the crop) f_r = f_t, d_eff = d_t, R_v = I, and the
//! map is exact for every point: the real camera is the TGS camera scaled by `scale`.
//!
//! **The condition image** (`FrameMap::view`, `CondView`). Cropped (`CondView::Crop`, the official crop + resize):
//! condition p ↔ original `CropBox::cond_to_original(p)`, a scale and a translation, which the virtual camera
//! matches to first order only (below). Warped (`CondView::Warp`, what `pipeline::image` does when the intrinsics
//! are given): the original is resampled through `FrameMap::homography`, H = K_real·R_v·K_v⁻¹, so the condition
//! image IS the virtual camera's view and `plane_error_px` is 0 to rounding; `warp_view` first re-centres that
//! camera on the object (its box centred and 3/4 of the square in the virtual camera's own pixels). With the
//! default intrinsics R_v = I and H is the crop, so that case is always cropped.
//!
//! Exactness otherwise (cropped): points on the TGS optical axis land exactly on the crop centre's ray (any scale,
//! offset 0 or not). Points on the TGS "object plane" (through the origin, ⊥ the TGS axis, whose image the
//! condition view is) land on the right ray up to `plane_error_px` (measured over the whole crop square at
//! construction, in original pixels): first-order anisotropy of the oblique crop (angular pixel size ∝ cos²θ along
//! the tilt, cos θ across it, and fx/fy) plus the keystone; warped, both are gone. A point Δ in front of / behind
//! that plane (along the TGS axis) has an extra relative lateral error |Δ|·|1/d_t − 1/d_eff| (a similarity cannot
//! change TGS's 40° perspective into the crop's), cropped or warped. A user-supplied offset (depth fit) shifts
//! along `axis`, not along each point's ray.
//!
//! Note on the brief's "origin at depth scale·d_t": that holds with the default intrinsics; with other intrinsics
//! placing it at scale·d_t would put every off-axis point on the wrong ray whenever the crop's field of view is not
//! TGS's 40°, so the ray correspondence wins and the distance is scale·d_eff.
//!
//! Scale sources (`fit_scale`): depth (robust fit of scale and an offset along the ray), object size (largest
//! axis-aligned extent of the cloud in the TGS frame), the real camera distance, or nominal (scale 1, flagged).
//! Grasp poses: `FrameMap::apply_pose` (TGS → camera) then `Rigid::apply_pose` (camera → world).

use crate::io::depth::{DepthImage, Intrinsics};
use crate::io::image::RgbaView;
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::COND_SIZE;
use crate::ops::warp::Homography;
use crate::pipeline::preprocess::{CropBox, Cut, FILL_RATIO_DEN, FILL_RATIO_NUM};
use crate::{Error, Result};
use glam::{DMat3, DMat4, DVec3};

pub type Mat3 = [[f64; 3]; 3];
pub type Mat4 = [[f64; 4]; 4];
pub type Vec3 = [f64; 3];

/// Smallest inlier threshold of the depth fit, relative to the depth (1e-4: 0.05 mm at 0.5 m). Only noiseless
/// depth reaches it (the MAD term rules otherwise); it must stay below the sub-millimetre residuals of the points
/// just behind a silhouette that the z-buffer lets through, which would otherwise flatten the fitted relief.
pub const DEPTH_TAU_FLOOR: f64 = 1e-4;
/// Tolerance for `camera_to_world`: max |RᵀR − I| entry, |det − 1| and the last row (`io::pose`'s, shared with
/// `grasp-cloud`).
pub use crate::io::pose::RIGID_TOL;

// ---------------------------------------------------------------- glam at the boundary

// The public types stay row-major arrays (the JSON outputs and the callers' poses); the arithmetic is glam's
// (`DMat3 * DVec3` sums each row left to right, as the hand-written products did).

/// Row-major 3×3 → glam.
fn mat3(m: &Mat3) -> DMat3 {
    DMat3::from_cols_array_2d(m).transpose()
}
/// glam → row-major 3×3.
fn rows3(m: DMat3) -> Mat3 {
    m.transpose().to_cols_array_2d()
}
fn vec3(a: Vec3) -> DVec3 {
    DVec3::from_array(a)
}
/// The rotation part of a row-major 4×4.
fn rot_of(m: &Mat4) -> DMat3 {
    DMat3::from_mat4(crate::io::pose::from_rows(m))
}
/// The translation column of a row-major 4×4.
fn trans_of(m: &Mat4) -> DVec3 {
    DVec3::new(m[0][3], m[1][3], m[2][3])
}
/// [R | t; 0 0 0 1] row-major.
fn compose(r: DMat3, t: DVec3) -> Mat4 {
    crate::io::pose::to_rows(&DMat4::from_cols(
        r.x_axis.extend(0.0),
        r.y_axis.extend(0.0),
        r.z_axis.extend(0.0),
        t.extend(1.0),
    ))
}
/// Determinant of a row-major 3×3 as r₀·(r₁ × r₂).
fn det_rows(m: &Mat3) -> f64 {
    vec3(m[0]).dot(vec3(m[1]).cross(vec3(m[2])))
}

fn points_of(cloud: &[f32], what: &str) -> Result<Vec<Vec3>> {
    if cloud.is_empty() || !cloud.len().is_multiple_of(3) {
        return Err(Error::input(format!(
            "{what}: {} values, expected a non-empty N×3 xyz array",
            cloud.len()
        )));
    }
    if let Some(i) = cloud.iter().position(|v| !v.is_finite()) {
        return Err(Error::input(format!(
            "{what}: point {} has a non-finite coordinate; expected finite xyz",
            i / 3
        )));
    }
    Ok(cloud
        .chunks(3)
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect())
}

// ---------------------------------------------------------------- TGS condition camera in f64

// The f64 a user meant by an f32 option (1.9f32 → 1.9, not 1.899999976): the shortest decimal that round-trips.
fn meant(x: f32) -> f64 {
    // Formatted on the stack: this runs per grid point of every frame's map (no allocation per call).
    struct Buf([u8; 64], usize);
    impl std::fmt::Write for Buf {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            let end = self.1 + s.len();
            let dst = self.0.get_mut(self.1..end).ok_or(std::fmt::Error)?;
            dst.copy_from_slice(s.as_bytes());
            self.1 = end;
            Ok(())
        }
    }
    let mut b = Buf([0; 64], 0);
    if std::fmt::Write::write_fmt(&mut b, format_args!("{x}")).is_err() {
        return x as f64;
    }
    std::str::from_utf8(&b.0[..b.1])
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(x as f64)
}

/// f_t in condition pixels, in f64 (`CondCamera::intrinsics` rounds the same value to f32).
pub fn cond_focal(cam: &CondCamera) -> f64 {
    0.5 * cam.size as f64 / (0.5 * meant(cam.fov_deg).to_radians()).tan()
}

/// d_t in f64: `cam.distance` as the decimal it was given (1.9, not 1.899999976).
pub fn cond_distance(cam: &CondCamera) -> f64 {
    meant(cam.distance)
}

/// TGS world → condition-camera rotation R_cvᵀ and the camera centre C = (d_t, 0, 0).
fn cond_extrinsics(cam: &CondCamera) -> (DMat3, DVec3) {
    let c2w = cam.c2w_cv();
    let r = DMat3::from_cols_array_2d(&[0, 1, 2].map(|i| [0, 1, 2].map(|j| c2w[i][j] as f64)));
    // c2w_cv's rotation entries are 0 and ±1 (exact in f32); its translation is (d_t, 0, 0). `r` holds the rows
    // of c2w as columns: it is Rᵀ.
    (r, DVec3::new(cond_distance(cam), 0.0, 0.0))
}

fn check_cond_camera(cam: &CondCamera) -> Result<()> {
    let d = cond_distance(cam);
    let fov = meant(cam.fov_deg);
    if !(d.is_finite() && d > 0.0 && fov.is_finite() && fov > 0.0 && fov < 180.0 && cam.size > 0) {
        return Err(Error::input(format!(
            "condition camera {cam:?}: expected distance > 0, FoV in (0°, 180°), size > 0"
        )));
    }
    Ok(())
}

/// Condition pixel-edge coordinates of a TGS-frame point, or None when it is not in front of the camera.
pub fn cond_project(cam: &CondCamera, p: Vec3) -> Option<[f64; 2]> {
    let (w2c, c) = cond_extrinsics(cam);
    let x = w2c * (vec3(p) - c);
    if x[2] <= 0.0 {
        return None;
    }
    let f = cond_focal(cam);
    let c0 = 0.5 * cam.size as f64;
    Some([f * x[0] / x[2] + c0, f * x[1] / x[2] + c0])
}

/// The TGS-frame point at condition pixel-edge coordinates `p` and condition-camera depth `z` (along its axis).
pub fn cond_unproject(cam: &CondCamera, p: [f64; 2], z: f64) -> Vec3 {
    let (w2c, c) = cond_extrinsics(cam);
    let f = cond_focal(cam);
    let c0 = 0.5 * cam.size as f64;
    let x = DVec3::new((p[0] - c0) * z / f, (p[1] - c0) * z / f, z);
    (w2c.transpose() * x + c).to_array()
}

/// The intrinsics used when the user gives none: the TGS condition camera scaled to the crop, i.e. the original
/// image is treated as if the crop square were the whole condition view: fx = fy = f_t·side/252, principal point at
/// the crop centre (cx = x0 + side/2 − 0.5 in OpenCV pixel-centre coordinates, same for cy).
pub fn default_intrinsics(crop: &CropBox, cam: &CondCamera) -> Intrinsics {
    let f = cond_focal(cam) * crop.side / cam.size as f64;
    let c = crop.centre();
    Intrinsics {
        fx: f,
        fy: f,
        cx: c[0] - 0.5,
        cy: c[1] - 0.5,
    }
}

/// Intrinsics must be finite, fx, fy > 0, and put the principal point inside the `width`×`height` image
/// (cx ∈ [−0.5, width − 0.5], cy ∈ [−0.5, height − 0.5], OpenCV pixel centres).
pub fn check_intrinsics(k: &Intrinsics, width: usize, height: usize) -> Result<()> {
    let all = [k.fx, k.fy, k.cx, k.cy];
    if all.iter().any(|v| !v.is_finite()) {
        return Err(Error::input(format!(
            "intrinsics {k:?}: a value is not finite; expected finite fx, fy, cx, cy in pixels"
        )));
    }
    if k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(Error::input(format!(
            "intrinsics {k:?}: focal lengths must be > 0 pixels"
        )));
    }
    let (w, h) = (width as f64, height as f64);
    if !(-0.5..=w - 0.5).contains(&k.cx) || !(-0.5..=h - 0.5).contains(&k.cy) {
        return Err(Error::input(format!(
            "intrinsics {k:?}: principal point ({}, {}) is outside the {width}×{height} image; expected \
             cx in [-0.5, {}] and cy in [-0.5, {}] (OpenCV pixel centres)",
            k.cx,
            k.cy,
            w - 0.5,
            h - 0.5
        )));
    }
    Ok(())
}

// ---------------------------------------------------------------- FrameMap

/// TGS frame → real camera frame (OpenCV axes, metres): `apply(p) = scale·R·p + t`. See the module doc.
#[derive(Clone, Debug)]
pub struct FrameMap {
    /// Rotation TGS world axes → real camera axes (R_v·R_cvᵀ).
    pub r: Mat3,
    /// Where the TGS origin lands, in the real camera frame (metres): (scale·d_eff + offset)·axis.
    pub t: Vec3,
    /// Metres per TGS unit.
    pub scale: f64,
    /// Unit ray through the crop centre, real camera frame.
    pub axis: Vec3,
    /// d_eff = d_t·f_r/f_t: the TGS origin's distance from the real camera per unit scale.
    pub distance_per_scale: f64,
    /// Extra shift along `axis` in metres (depth fit), 0 otherwise.
    pub offset: f64,
    /// The virtual camera's rotation (its axes as columns, in the real camera frame).
    pub virtual_rotation: Mat3,
    /// The real crop's focal length in condition pixels, f_r (= f_t with the default intrinsics).
    pub cond_focal_real: f64,
    /// Largest ray error, in original pixels, of object-plane points over the crop square (see module doc).
    pub plane_error_px: f64,
    pub intrinsics: Intrinsics,
    pub crop: CropBox,
    /// The TGS camera distance d_t.
    pub cond_distance: f64,
    /// How the condition image was cut from the original: cropped (`cond_to_original` linear) or warped into the
    /// virtual camera (`homography`).
    pub view: CondView,
}

/// How condition pixels relate to original pixels (what the condition image was made with, `pipeline::preprocess`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CondView {
    /// Cropped and resized (`preprocess::preprocess`): condition p ↔ `CropBox::cond_to_original(p)`, a scale and a
    /// translation. The virtual camera then matches the pixels to first order only (`plane_error_px`).
    Crop,
    /// Warped into the virtual camera through `FrameMap::homography` (`preprocess::Cut::warp`): the condition
    /// image is that pinhole camera's view, exactly. The pipeline's default for frames with intrinsics.
    #[default]
    Warp,
}

impl FrameMap {
    /// The scale-1, offset-0 map for this crop, real intrinsics and TGS condition camera. Errors: a bad crop box,
    /// intrinsics that do not fit the image (`crop.width`×`crop.height`), a bad condition camera.
    pub fn new(crop: &CropBox, k: &Intrinsics, cam: &CondCamera) -> Result<FrameMap> {
        FrameMap::new_with(crop, k, cam, CondView::Crop)
    }

    /// As `new`, for a condition image made as `view` says (`plane_error_px` is measured through it).
    pub fn new_with(
        crop: &CropBox,
        k: &Intrinsics,
        cam: &CondCamera,
        view: CondView,
    ) -> Result<FrameMap> {
        crop.validate()?;
        check_intrinsics(k, crop.width, crop.height)?;
        check_cond_camera(cam)?;
        let f_t = cond_focal(cam);
        let d_t = cond_distance(cam);
        let ctr = crop.centre();
        let ray = DVec3::new(
            (ctr[0] - 0.5 - k.cx) / k.fx,
            (ctr[1] - 0.5 - k.cy) / k.fy,
            1.0,
        );
        let n = ray.length();
        let a = ray * (1.0 / n);
        // d(unit ray)/d(condition pixel) at the crop centre: the projector I − aaᵀ of the image-plane step.
        let s = crop.side / cam.size as f64;
        let proj = |v: DVec3| v - a * a.dot(v);
        let jx = proj(DVec3::X) * (s / (k.fx * n));
        let jy = proj(DVec3::Y) * (s / (k.fy * n));
        let t1 = {
            let p = proj(DVec3::X);
            p * (1.0 / p.length())
        };
        let t2 = a.cross(t1);
        let m = [[t1.dot(jx), t1.dot(jy)], [t2.dot(jx), t2.dot(jy)]];
        // Nearest scaled rotation λ·Q(φ) to the 2×2 Jacobian (polar decomposition): roll φ, radians per pixel λ.
        let (sx, sy) = (m[0][0] + m[1][1], m[1][0] - m[0][1]);
        let phi = sy.atan2(sx);
        let lambda = 0.5 * sx.hypot(sy);
        let (c, sn) = (phi.cos(), phi.sin());
        let vx = t1 * c + t2 * sn;
        let vy = t1 * -sn + t2 * c;
        let rv = DMat3::from_cols(vx, vy, a);
        let f_r = 1.0 / lambda;
        let (w2c, _) = cond_extrinsics(cam);
        let mut map = FrameMap {
            r: rows3(rv * w2c),
            t: [0.0; 3],
            scale: 1.0,
            axis: a.to_array(),
            distance_per_scale: d_t * f_r / f_t,
            offset: 0.0,
            virtual_rotation: rows3(rv),
            cond_focal_real: f_r,
            plane_error_px: 0.0,
            intrinsics: *k,
            crop: *crop,
            cond_distance: d_t,
            view,
        };
        map.t = (a * map.distance_per_scale).to_array();
        if !(map.r.iter().flatten().chain(&map.t).all(|v| v.is_finite())
            && map.distance_per_scale > 0.0)
        {
            return Err(Error::input(format!(
                "crop box {crop:?} with intrinsics {k:?}: degenerate geometry"
            )));
        }
        map.plane_error_px = map.measure_plane_error(cam);
        Ok(map)
    }

    // Max ray error over a 17×17 grid of the condition square, object-plane points, in original pixels.
    fn measure_plane_error(&self, cam: &CondCamera) -> f64 {
        const N: usize = 16;
        let size = cam.size as f64;
        let mut worst: f64 = 0.0;
        for i in 0..=N {
            for j in 0..=N {
                let p = [size * j as f64 / N as f64, size * i as f64 / N as f64];
                let x = cond_unproject(cam, p, self.cond_distance);
                worst = worst.max(
                    match (self.project(self.apply(x)), self.cond_to_original(p)) {
                        (Some(u), Some(want)) => (u[0] - want[0]).hypot(u[1] - want[1]),
                        _ => f64::INFINITY,
                    },
                );
            }
        }
        worst
    }

    /// The virtual camera's pixels → the original image's, both pixel-edge coordinates: H = K_real·R_v·K_v⁻¹ with
    /// K_v = [f_r 0 c; 0 f_r c; 0 0 1] (c = 126, the condition square's centre), R_v = `virtual_rotation` and
    /// K_real = [fx 0 cx + ½; 0 fy cy + ½; 0 0 1] (OpenCV's pixel centres moved to edges). Warping the original
    /// through it makes the condition image the virtual camera's own view. With the default intrinsics R_v = I,
    /// f_r = f_t and H is the crop's scale and translation (`CropBox::cond_to_original`).
    pub fn homography(&self) -> Homography {
        let k = &self.intrinsics;
        let kr = DMat3::from_cols(
            DVec3::new(k.fx, 0.0, 0.0),
            DVec3::new(0.0, k.fy, 0.0),
            DVec3::new(k.cx + 0.5, k.cy + 0.5, 1.0),
        );
        let c = 0.5 * COND_SIZE as f64;
        let f = self.cond_focal_real;
        let kv_inv = DMat3::from_cols(
            DVec3::new(1.0 / f, 0.0, 0.0),
            DVec3::new(0.0, 1.0 / f, 0.0),
            DVec3::new(-c / f, -c / f, 1.0),
        );
        Homography {
            m: rows3(kr * mat3(&self.virtual_rotation) * kv_inv),
        }
    }

    /// Original-image pixel-edge coordinates of condition pixel-edge coordinates `p`, through `view`.
    pub fn cond_to_original(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        match self.view {
            CondView::Crop => Some(self.crop.cond_to_original(p)),
            CondView::Warp => self.homography().apply(p),
        }
    }

    /// The same geometry with another scale (metres per TGS unit, > 0) and offset along `axis` (metres).
    pub fn with_scale(&self, scale: f64, offset: f64) -> Result<FrameMap> {
        if !(scale.is_finite() && scale > 0.0 && offset.is_finite()) {
            return Err(Error::input(format!(
                "scale {scale}, offset {offset}: expected a finite scale > 0 and a finite offset"
            )));
        }
        let mut m = self.clone();
        m.scale = scale;
        m.offset = offset;
        m.t = (vec3(self.axis) * (scale * self.distance_per_scale + offset)).to_array();
        Ok(m)
    }

    /// TGS point → real camera frame (metres).
    pub fn apply(&self, p: Vec3) -> Vec3 {
        (mat3(&self.r) * vec3(p) * self.scale + vec3(self.t)).to_array()
    }

    /// Real camera point (metres) → TGS frame.
    pub fn inverse_apply(&self, q: Vec3) -> Vec3 {
        (mat3(&self.r).transpose() * (vec3(q) - vec3(self.t)) * (1.0 / self.scale)).to_array()
    }

    /// Flat xyz (N×3) TGS points → real camera frame. Errors on a malformed or non-finite cloud.
    pub fn apply_points(&self, cloud: &[f32]) -> Result<Vec<f32>> {
        Ok(points_of(cloud, "cloud")?
            .into_iter()
            .flat_map(|p| self.apply(p).map(|v| v as f32))
            .collect())
    }

    /// A 4×4 pose in the TGS frame (e.g. a grasp) → real camera frame: rotation R·R_g, translation
    /// scale·R·t_g + t. The gripper itself is not scaled, only positions.
    pub fn apply_pose(&self, g: &Mat4) -> Mat4 {
        let rg = mat3(&self.r) * rot_of(g);
        compose(rg, vec3(self.apply(trans_of(g).to_array())))
    }

    /// The inverse of `apply_pose`: a camera-frame pose → TGS frame.
    pub fn inverse_pose(&self, g: &Mat4) -> Mat4 {
        let rg = mat3(&self.r).transpose() * rot_of(g);
        compose(rg, vec3(self.inverse_apply(trans_of(g).to_array())))
    }

    /// Original-image pixel-edge coordinates of a real camera point, None when it is not in front.
    pub fn project(&self, q: Vec3) -> Option<[f64; 2]> {
        if q[2] <= 0.0 {
            return None;
        }
        let k = &self.intrinsics;
        Some([
            k.fx * q[0] / q[2] + k.cx + 0.5,
            k.fy * q[1] / q[2] + k.cy + 0.5,
        ])
    }
}

/// Fixed-point steps of `warp_view` at most (it converges in 3–5: the keystone's effect on the box is second
/// order in the box's angular size).
const VIEW_STEPS: usize = 10;

/// The map for a condition image warped into the virtual camera (`CondView::Warp`), with that camera re-centred
/// on the object: the official rule (the object's box centred, its larger side 3/4 of the square) applied in the
/// virtual camera's pixels rather than the original's, where the keystone moves the box of an off-centre object
/// off its centre. Start from the cut's crop box (its centre's ray and its side); then, until the box stops
/// moving (1e-6 condition px and 1e-9 relative size), map the box pixels' corners through H⁻¹ (per row the first
/// and last pixel: a homography maps the row's segment to a segment), aim the axis at the ray through the box's
/// centre and scale the crop side by (larger side / 189). The result's `crop` is that last square (fractional
/// coordinates), whose centre's ray is the axis. Unlike the official integer rule, the side is not floored, so a
/// centred object fills 189 condition pixels exactly. Errors: as `FrameMap::new`, or a box that maps behind the
/// virtual camera.
pub fn warp_view<'i>(
    cut: &Cut,
    img: impl Into<RgbaView<'i>>,
    k: &Intrinsics,
    cam: &CondCamera,
) -> Result<FrameMap> {
    let rows = cut.box_rows(img);
    let target = (COND_SIZE * FILL_RATIO_NUM) as f64 / FILL_RATIO_DEN as f64;
    let mut map = FrameMap::new_with(&cut.crop, k, cam, CondView::Warp)?;
    for _ in 0..VIEW_STEPS {
        let h = map.homography();
        let behind = || {
            Error::input(format!(
                "crop box {:?} with intrinsics {k:?}: the object maps behind the virtual camera",
                map.crop
            ))
        };
        let hinv = h.inverse().ok_or_else(behind)?;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for &(r, a, b) in &rows {
            for (x, y) in [(a, r), (a, r + 1), (b + 1, r), (b + 1, r + 1)] {
                let p = hinv.apply([x as f64, y as f64]).ok_or_else(behind)?;
                for i in 0..2 {
                    lo[i] = lo[i].min(p[i]);
                    hi[i] = hi[i].max(p[i]);
                }
            }
        }
        let c = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
        let ext = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let half = 0.5 * COND_SIZE as f64;
        if (c[0] - half).hypot(c[1] - half) < 1e-6 && (ext / target - 1.0).abs() < 1e-9 {
            break;
        }
        let centre = h.apply(c).ok_or_else(behind)?;
        let side = map.crop.side * ext / target;
        let crop = CropBox {
            x0: centre[0] - 0.5 * side,
            y0: centre[1] - 0.5 * side,
            side,
            ..map.crop
        };
        map = FrameMap::new_with(&crop, k, cam, CondView::Warp)?;
    }
    Ok(map)
}

// ---------------------------------------------------------------- scale sources

/// Where the metric scale comes from.
pub enum ScaleSource<'a> {
    /// A depth image (metres, the original image's resolution; ≤ 0 or non-finite = no depth) and the object mask
    /// (`Preprocessed::mask`, same resolution): robust fit of scale and an offset along the crop centre's ray.
    Depth {
        depth: &'a DepthImage<'a>,
        mask: &'a [bool],
    },
    /// The object's largest extent in metres: scale = size / max over TGS world axes x, y, z of (max − min) of the
    /// reconstructed cloud (an axis-aligned box in TGS's frame: x towards the condition camera, z up).
    ObjectSize(f64),
    /// The real distance in metres from the camera centre to the object centre (TGS origin) along the crop
    /// centre's ray: scale = d_real / d_eff (= d_real / d_t with the default intrinsics).
    CameraDistance(f64),
    /// No metric information: scale 1 (TGS units), flagged nominal.
    Nominal,
}

impl ScaleSource<'_> {
    /// The name reported in outputs.
    pub fn label(&self) -> &'static str {
        match self {
            ScaleSource::Depth { .. } => "depth",
            ScaleSource::ObjectSize(_) => "object-size",
            ScaleSource::CameraDistance(_) => "camera-distance",
            ScaleSource::Nominal => "nominal",
        }
    }
}

/// Diagnostics of a depth fit.
#[derive(Clone, Debug)]
pub struct DepthFit {
    /// Cloud points judged visible from the camera (z-buffer).
    pub visible: usize,
    /// Visible points that fall on a masked pixel with valid depth.
    pub observed: usize,
    /// Observations kept by the final robust threshold.
    pub inliers: usize,
    /// RMS depth residual of the inliers (metres).
    pub rms_m: f64,
    /// The final inlier threshold (metres).
    pub threshold_m: f64,
    /// False when the visible depth relief was too small to separate scale from offset (offset fixed at 0).
    pub offset_fitted: bool,
    /// Cost evaluations of the offset search.
    pub evaluations: usize,
}

/// The chosen scale.
#[derive(Clone, Debug)]
pub struct ScaleFit {
    /// The map with the fitted scale (and offset).
    pub map: FrameMap,
    /// `ScaleSource::label`.
    pub source: &'static str,
    /// True for `Nominal`: positions are in TGS units, not metres.
    pub nominal: bool,
    pub depth: Option<DepthFit>,
}

/// Choose the metric scale of `map` (its own scale/offset are ignored) from `source`, given the reconstructed cloud
/// in the TGS frame (flat N×3 xyz).
pub fn fit_scale(map: &FrameMap, cloud: &[f32], source: &ScaleSource) -> Result<ScaleFit> {
    let pts = points_of(cloud, "reconstructed cloud")?;
    let label = source.label();
    let done = |m: FrameMap, depth| ScaleFit {
        map: m,
        source: label,
        nominal: matches!(source, ScaleSource::Nominal),
        depth,
    };
    match *source {
        ScaleSource::Nominal => Ok(done(map.with_scale(1.0, 0.0)?, None)),
        ScaleSource::CameraDistance(d) => {
            if !(d.is_finite() && d > 0.0) {
                return Err(Error::input(format!(
                    "camera distance {d}: expected a finite distance > 0 in metres"
                )));
            }
            Ok(done(map.with_scale(d / map.distance_per_scale, 0.0)?, None))
        }
        ScaleSource::ObjectSize(size) => {
            if !(size.is_finite() && size > 0.0) {
                return Err(Error::input(format!(
                    "object size {size}: expected a finite size > 0 in metres"
                )));
            }
            let ext = largest_extent(&pts);
            if ext <= 0.0 || !ext.is_finite() {
                return Err(Error::input(
                    "reconstructed cloud: all points coincide, its extent is 0; cannot scale to an object size",
                ));
            }
            Ok(done(map.with_scale(size / ext, 0.0)?, None))
        }
        ScaleSource::Depth { depth, mask } => {
            let (s, off, stats) = fit_depth(map, &pts, depth, mask)?;
            Ok(done(map.with_scale(s, off)?, Some(stats)))
        }
    }
}

/// Largest axis-aligned extent (max − min over x, y and z of the TGS frame) of a cloud.
pub fn largest_extent(pts: &[Vec3]) -> f64 {
    (0..3)
        .map(|k| {
            let (lo, hi) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            });
            hi - lo
        })
        .fold(0.0, f64::max)
}

fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    let (_, m, _) = v.select_nth_unstable_by(n / 2, |a, b| a.total_cmp(b));
    *m
}

/// Depth at original pixel-edge coordinates `x`: a least-squares plane through the valid, masked pixels of the 3×3
/// block around the nearest pixel that agree with the block's median to 1 % (one surface: outlier pixels and the
/// background across a silhouette drop out), evaluated at `x`; the median itself when the agreeing pixels are
/// collinear or fewer than 3; None when the block has no valid masked pixel.
fn sample_depth(depth: &DepthImage, mask: &[bool], x: [f64; 2]) -> Option<f64> {
    let (w, h) = (depth.width as isize, depth.height as isize);
    let (u, v) = (x[0] - 0.5, x[1] - 0.5);
    let (c0, r0) = (u.round() as isize, v.round() as isize);
    let mut px: [(f64, f64, f64); 9] = [(0.0, 0.0, 0.0); 9];
    let mut n = 0;
    for r in r0 - 1..=r0 + 1 {
        for c in c0 - 1..=c0 + 1 {
            if c < 0 || r < 0 || c >= w || r >= h {
                continue;
            }
            let i = (r * w + c) as usize;
            let z = depth.metres[i] as f64;
            if mask[i] && z.is_finite() && z > 0.0 {
                px[n] = (c as f64 - u, r as f64 - v, z);
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let mut zs: Vec<f64> = px[..n].iter().map(|p| p.2).collect();
    let zmed = median(&mut zs);
    let keep: Vec<(f64, f64, f64)> = px[..n]
        .iter()
        .filter(|p| (p.2 - zmed).abs() <= 0.01 * zmed)
        .copied()
        .collect();
    if keep.len() < 3 {
        return Some(zmed);
    }
    // normal equations of z = a + b·du + c·dv; a is the depth at x (du = dv = 0)
    let mut m = [[0.0; 3]; 3];
    let mut rhs = [0.0; 3];
    for &(du, dv, z) in &keep {
        let f = [1.0, du, dv];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += f[i] * f[j];
            }
            rhs[i] += f[i] * z;
        }
    }
    let d = det_rows(&m);
    if d.abs() < 1e-9 * keep.len() as f64 {
        return Some(zmed);
    }
    // Cramer's rule for the first unknown
    let ma = [
        [rhs[0], m[0][1], m[0][2]],
        [rhs[1], m[1][1], m[1][2]],
        [rhs[2], m[2][1], m[2][2]],
    ];
    Some(det_rows(&ma) / d)
}

/// Robust fit of scale σ and offset δ along `axis` to the masked depth. Write the metric point as
/// q = σ·(v + e·axis) with v the scale-1 camera coordinates and e = δ/σ: the pixel a point lands on depends on e
/// only (scaling about the camera centre keeps rays), so for each e the observed depths are fixed and σ(e) is a
/// 1-D robust fit (median ratio). e is chosen by minimising the median absolute depth residual over the visible
/// points (least median of squares: robust to half the points being outliers; a visible point that lands on no
/// valid masked pixel counts as an outlier) on a grid over ±(the cloud's largest extent), refined by golden
/// section, then polished on a truncated quadratic (inliers: 3·1.4826·MAD, floored at `DEPTH_TAU_FLOOR` of the depth); then σ
/// is refitted by least squares over the inliers.
/// Without enough depth relief among the seen points (std < 1 % of their depth) e cannot be separated from σ and
/// is fixed at 0.
fn fit_depth(
    map: &FrameMap,
    pts: &[Vec3],
    depth: &DepthImage,
    mask: &[bool],
) -> Result<(f64, f64, DepthFit)> {
    let (w, h) = (map.crop.width, map.crop.height);
    if (depth.width, depth.height) != (w, h) || depth.metres.len() != w * h {
        return Err(Error::input(format!(
            "depth image is {}×{} ({} values), expected the image's size {w}×{h}",
            depth.width,
            depth.height,
            depth.metres.len()
        )));
    }
    if mask.len() != w * h {
        return Err(Error::input(format!(
            "depth fit: object mask has {} pixels, expected {w}×{h} = {}",
            mask.len(),
            w * h
        )));
    }
    let valid = (0..w * h)
        .filter(|&i| mask[i] && depth.metres[i].is_finite() && depth.metres[i] > 0.0)
        .count();
    if valid == 0 {
        return Err(Error::input(
            "depth image: no valid depth pixel (finite, > 0) under the object mask; expected at least one",
        ));
    }
    let m1 = map.with_scale(1.0, 0.0)?;
    let v: Vec<Vec3> = pts.iter().map(|&p| m1.apply(p)).collect();
    let visible = visible_points(&m1, &v, mask);
    let a = map.axis;
    // (model depth at scale 1, observed depth) per visible point that lands on a valid masked pixel
    let observe = |e: f64| -> Vec<(f64, f64)> {
        visible
            .iter()
            .filter_map(|&i| {
                let q = (vec3(v[i]) + vec3(a) * e).to_array();
                let px = m1.project(q)?;
                sample_depth(depth, mask, px).map(|z| (q[2], z))
            })
            .collect()
    };
    const MIN_OBS: usize = 3;
    let too_few = |n: usize| {
        Error::input(format!(
            "depth fit: only {n} visible reconstruction points fall on valid depth pixels under the mask \
             ({valid} such pixels); expected at least {MIN_OBS} — is the depth registered to the image?"
        ))
    };
    let n_vis = visible.len();
    // σ(e) by median ratio and the LMedS cost over all visible points (unobserved = +∞)
    let calls = std::cell::Cell::new(0usize);
    let eval = |e: f64| -> Option<(f64, f64, usize)> {
        calls.set(calls.get() + 1);
        let obs = observe(e);
        if obs.len() < MIN_OBS || obs.len() * 2 <= n_vis {
            return None;
        }
        let mut ratios: Vec<f64> = obs.iter().map(|&(m, z)| z / m).collect();
        let s = median(&mut ratios);
        let mut res: Vec<f64> = obs.iter().map(|&(m, z)| (z - s * m).abs()).collect();
        res.resize(n_vis, f64::INFINITY);
        Some((median(&mut res), s, obs.len()))
    };
    let obs0 = observe(0.0);
    if obs0.len() < MIN_OBS {
        return Err(too_few(obs0.len()));
    }
    let n0 = obs0.len() as f64;
    let mean0 = obs0.iter().map(|o| o.0).sum::<f64>() / n0;
    let std0 = (obs0.iter().map(|o| (o.0 - mean0).powi(2)).sum::<f64>() / n0).sqrt();
    let offset_fitted = std0 >= 0.01 * mean0;
    let mut e = 0.0;
    if offset_fitted {
        let span = largest_extent(pts);
        const GRID: usize = 64;
        let step = 2.0 * span / GRID as f64;
        let cost = |e: f64| eval(e).map_or(f64::INFINITY, |c| c.0);
        let mut best = (cost(0.0), 0.0);
        for k in 0..=GRID {
            let x = -span + step * k as f64;
            let c = cost(x);
            if c < best.0 {
                best = (c, x);
            }
        }
        let (x, c) = golden(&cost, best.1 - step, best.1 + step, 1e-6 * span);
        e = if c <= best.0 { x } else { best.1 };
        // The median is robust but coarse; polish e on a truncated quadratic (inliers by the MAD at the LMedS
        // optimum) over the same bracket, which uses every inlier's residual.
        if let Some((_, s_e, _)) = eval(e) {
            let mut absr: Vec<f64> = observe(e)
                .iter()
                .map(|&(m, z)| (z - s_e * m).abs())
                .collect();
            let mut zs: Vec<f64> = observe(e).iter().map(|o| o.1).collect();
            let tau = (3.0 * 1.4826 * median(&mut absr)).max(DEPTH_TAU_FLOOR * median(&mut zs));
            let trunc = |x: f64| -> f64 {
                let Some((_, s_x, _)) = eval(x) else {
                    return f64::INFINITY;
                };
                let obs = observe(x);
                let s_ls = ls_scale(&obs, s_x, tau).unwrap_or(s_x);
                let sse: f64 = obs
                    .iter()
                    .map(|&(m, z)| (z - s_ls * m).powi(2).min(tau * tau))
                    .sum();
                sse + tau * tau * (n_vis - obs.len()) as f64
            };
            let (x, c) = golden(&trunc, e - step, e + step, 1e-6 * span);
            if c <= trunc(e) {
                e = x;
            }
        }
    }
    let (_, s0, _) = eval(e)
        .or_else(|| eval(0.0))
        .ok_or_else(|| too_few(obs0.len()))?;
    let obs = observe(e);
    // least squares on the inliers for σ (e fixed)
    let mut s = s0;
    let mut stats = DepthFit {
        visible: n_vis,
        observed: obs.len(),
        inliers: 0,
        rms_m: 0.0,
        threshold_m: 0.0,
        offset_fitted,
        evaluations: calls.get(),
    };
    let mut zs: Vec<f64> = obs.iter().map(|o| o.1).collect();
    let z_med = median(&mut zs);
    let floor = DEPTH_TAU_FLOOR * z_med;
    for _ in 0..5 {
        let mut absr: Vec<f64> = obs.iter().map(|&(m, z)| (z - s * m).abs()).collect();
        let tau = (3.0 * 1.4826 * median(&mut absr)).max(floor);
        let inl: Vec<(f64, f64)> = obs
            .iter()
            .filter(|&&(m, z)| (z - s * m).abs() <= tau)
            .copied()
            .collect();
        if inl.len() < MIN_OBS {
            return Err(too_few(inl.len()));
        }
        s = inl.iter().map(|o| o.0 * o.1).sum::<f64>() / inl.iter().map(|o| o.0 * o.0).sum::<f64>();
        let ss: f64 = inl.iter().map(|&(m, z)| (z - s * m).powi(2)).sum();
        stats.inliers = inl.len();
        stats.rms_m = (ss / inl.len() as f64).sqrt();
        stats.threshold_m = tau;
    }
    if !(s.is_finite() && s > 0.0) {
        return Err(Error::input(format!(
            "depth fit failed (scale {s}); the depth does not match the reconstruction"
        )));
    }
    Ok((s, s * e, stats))
}

/// Least squares σ for z ≈ σ·m over the observations within `tau` of the guess `s`; None with fewer than 3.
fn ls_scale(obs: &[(f64, f64)], s: f64, tau: f64) -> Option<f64> {
    let inl = obs.iter().filter(|&&(m, z)| (z - s * m).abs() <= tau);
    let (mut zm, mut mm, mut n) = (0.0, 0.0, 0);
    for &(m, z) in inl {
        zm += z * m;
        mm += m * m;
        n += 1;
    }
    (n >= 3).then(|| zm / mm)
}

/// Golden-section minimum of `f` on [lo, hi] to `tol`: (argmin, min) among the probes.
fn golden(f: &dyn Fn(f64) -> f64, mut lo: f64, mut hi: f64, tol: f64) -> (f64, f64) {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut c1, mut c2) = (f(x1), f(x2));
    while hi - lo > tol.max(1e-12) {
        if c1 <= c2 {
            hi = x2;
            (x2, c2) = (x1, c1);
            x1 = hi - g * (hi - lo);
            c1 = f(x1);
        } else {
            lo = x1;
            (x1, c1) = (x2, c2);
            x2 = lo + g * (hi - lo);
            c2 = f(x2);
        }
    }
    if c1 <= c2 {
        (x1, c1)
    } else {
        (x2, c2)
    }
}

/// Indices of the points (scale-1 camera coordinates) visible from the camera: a z-buffer over cells sized so that
/// about six front-surface points share a cell; a point is visible when within 3 cell widths (metric, at its depth)
/// of its cell's nearest point — steep faces up to ~70° pass, the far side of the object does not.
fn visible_points(m1: &FrameMap, v: &[Vec3], mask: &[bool]) -> Vec<usize> {
    let (w, h) = (m1.crop.width, m1.crop.height);
    let proj: Vec<Option<(usize, usize)>> = v
        .iter()
        .map(|&q| {
            let p = m1.project(q)?;
            let (c, r) = (p[0].floor(), p[1].floor());
            (c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h)
                .then_some((c as usize, r as usize))
        })
        .collect();
    let n_in = proj
        .iter()
        .filter(|p| p.is_some_and(|(c, r)| mask[r * w + c]))
        .count()
        .max(1);
    let area = mask.iter().filter(|&&m| m).count() as f64;
    let cell = (12.0 * area / n_in as f64).sqrt().max(1.0);
    let (gw, gh) = (
        (w as f64 / cell).ceil() as usize,
        (h as f64 / cell).ceil() as usize,
    );
    let cell_of = |(c, r): (usize, usize)| {
        ((r as f64 / cell) as usize).min(gh - 1) * gw + ((c as f64 / cell) as usize).min(gw - 1)
    };
    let mut zmin = vec![f64::INFINITY; gw * gh];
    for (i, p) in proj.iter().enumerate() {
        if let Some(p) = p {
            let k = cell_of(*p);
            zmin[k] = zmin[k].min(v[i][2]);
        }
    }
    let f = m1.intrinsics.fx.min(m1.intrinsics.fy);
    proj.iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let z = v[i][2];
            let tol = 3.0 * cell * z / f;
            p.filter(|_| z <= zmin[cell_of(p.unwrap())] + tol)
                .map(|_| i)
        })
        .collect()
}

// ---------------------------------------------------------------- rigid transforms (camera → world)

/// A rigid transform: `apply(p) = R·p + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid {
    pub r: Mat3,
    pub t: Vec3,
}

/// A camera-to-world pose (4×4, row-major, OpenCV camera axes, metres), validated rigid by the one check both
/// commands use (`io::pose::check_rigid`, tolerance `RIGID_TOL`): finite, rotation orthonormal (max |RᵀR − I|),
/// det +1, last row 0 0 0 1.
pub fn camera_to_world(pose: Mat4) -> Result<Rigid> {
    crate::io::pose::check_rigid(&pose).map_err(Error::input)?;
    Ok(Rigid {
        r: rows3(rot_of(&pose)),
        t: [pose[0][3], pose[1][3], pose[2][3]],
    })
}

/// `camera_to_world` from 16 row-major numbers (e.g. a `.npy` of shape 4×4).
pub fn camera_to_world_flat(v: &[f64]) -> Result<Rigid> {
    let m = crate::io::pose::camera_pose_from_flat(v).map_err(Error::input)?;
    camera_to_world(crate::io::pose::to_rows(&m))
}

impl Rigid {
    pub fn identity() -> Rigid {
        Rigid {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [0.0; 3],
        }
    }
    pub fn apply(&self, p: Vec3) -> Vec3 {
        (mat3(&self.r) * vec3(p) + vec3(self.t)).to_array()
    }
    /// R·v (a direction: no translation).
    pub fn rotate(&self, v: Vec3) -> Vec3 {
        (mat3(&self.r) * vec3(v)).to_array()
    }
    /// R·m (e.g. a camera-frame rotation → world).
    pub fn rotate_mat(&self, m: &Mat3) -> Mat3 {
        rows3(mat3(&self.r) * mat3(m))
    }
    /// Flat xyz (N×3) → transformed, f32.
    pub fn apply_points(&self, cloud: &[f32]) -> Result<Vec<f32>> {
        Ok(points_of(cloud, "cloud")?
            .into_iter()
            .flat_map(|p| self.apply(p).map(|v| v as f32))
            .collect())
    }
    /// `T · pose` (e.g. a camera-frame grasp → world frame).
    pub fn apply_pose(&self, pose: &Mat4) -> Mat4 {
        compose(
            mat3(&self.r) * rot_of(pose),
            vec3(self.apply(trans_of(pose).to_array())),
        )
    }
    pub fn inverse(&self) -> Rigid {
        let rt = mat3(&self.r).transpose();
        Rigid {
            r: rows3(rt),
            t: (rt * vec3(self.t) * -1.0).to_array(),
        }
    }
    pub fn matrix(&self) -> Mat4 {
        compose(mat3(&self.r), vec3(self.t))
    }
}
