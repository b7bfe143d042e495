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
use crate::ops::depth_fit::{self, DepthFitGeometry, DepthFitOut};
use crate::ops::warp::Homography;
use crate::pipeline::preprocess::{CropBox, Cut, FILL_RATIO_DEN, FILL_RATIO_NUM};
use crate::{Error, Result};
use glam::{DMat3, DMat4, DVec3};

pub type Mat3 = [[f64; 3]; 3];
pub type Mat4 = [[f64; 4]; 4];
pub type Vec3 = [f64; 3];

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
    /// Candidate offsets evaluated (2K + 1 per round of `ops::depth_fit`).
    pub evaluations: usize,
    /// The fitted offset δ along the crop centre's ray (metres).
    pub offset_m: f64,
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
            let (s, off, stats) = fit_depth(map, cloud, depth, mask)?;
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

/// The depth fit's camera for `map` at scale 1 and offset 0 (`ops::depth_fit`): v = R·p + d_eff·axis.
pub fn depth_fit_geometry(map: &FrameMap) -> DepthFitGeometry {
    let k = &map.intrinsics;
    DepthFitGeometry {
        r: map.r,
        t1: map.axis.map(|v| v * map.distance_per_scale),
        axis: map.axis,
        k: [k.fx, k.fy, k.cx, k.cy],
        width: map.crop.width,
        height: map.crop.height,
    }
}

/// The error a depth fit's status stands for (`valid`: the valid depth pixels under the mask; `depth_name`
/// names the depth image), or None when it holds.
pub fn depth_fit_error(out: &DepthFitOut, valid: usize, depth_name: &str) -> Option<Error> {
    match out.status {
        depth_fit::STATUS_OK => None,
        depth_fit::STATUS_TOO_FEW => Some(Error::input(format!(
            "{depth_name}: depth fit: only {} visible reconstruction points fall on valid depth pixels under \
             the mask ({valid} such pixels); expected at least {} — is the depth registered to the image?",
            out.count,
            depth_fit::MIN_OBS
        ))),
        _ => Some(Error::input(format!(
            "{depth_name}: depth fit failed (scale {}); the depth does not match the reconstruction",
            out.count
        ))),
    }
}

impl DepthFit {
    /// The statistics of a fit's outcome.
    pub fn of(out: &DepthFitOut) -> DepthFit {
        DepthFit {
            visible: out.visible,
            observed: out.observed,
            inliers: out.inliers,
            rms_m: out.rms_m,
            threshold_m: out.threshold_m,
            offset_fitted: out.offset_fitted,
            evaluations: out.evaluations,
            offset_m: out.delta,
        }
    }
}

/// Robust fit of scale σ and offset δ along `axis` to the masked depth: the CPU reference of the kernel the
/// pipeline records (`ops::depth_fit`, whose module doc is the estimator: LMedS over the visible points,
/// unobserved = outlier, then inlier least squares for σ).
fn fit_depth(
    map: &FrameMap,
    cloud: &[f32],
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
    let (enc, area) = depth_fit::encode_depth(&depth.metres, mask);
    let valid = enc.iter().filter(|&&z| z > 0.0).count();
    if valid == 0 {
        return Err(Error::input(
            "depth image: no valid depth pixel (finite, > 0) under the object mask; expected at least one",
        ));
    }
    let out = depth_fit::depth_fit_cpu(cloud, &enc, area, &depth_fit_geometry(map))?;
    if let Some(e) = depth_fit_error(&out, valid, "depth image") {
        return Err(e);
    }
    Ok((out.sigma, out.delta, DepthFit::of(&out)))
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
