//! Pinhole cameras in the OpenCV convention and the orbit helper that reproduces TGS's render cameras.
//!
//! Conventions (one set, used by the CPU reference and the GPU renderer alike):
//! - Camera frame: x right, y down, z forward (OpenCV). `w2c` maps world points to camera points.
//! - Intrinsics `fx, fy, cx, cy` in pixels, with the image spanning [0, W] × [0, H] and pixel (i, j)'s centre at
//!   (i + 0.5, j + 0.5). This is how TGS writes K (c = 256 for 512 px) and equals 3DGS's `((ndc + 1)·W − 1)/2` with a
//!   centred principal point. An OpenCV calibration that puts pixel centres at integers needs +0.5 on cx and cy.
//! - TGS render cameras (§1.4 of the spec): position on a sphere around the target, z up, azimuth 0 on +x, look at
//!   the target; built OpenGL-style [right, up, −look | pos] and flipped to OpenCV by negating columns 1 and 2.

use glam::{DVec3, Mat3, Vec3};

use crate::{Error, Result};

/// A camera: image size, intrinsics (see the module doc for the pixel convention) and world-to-camera rigid motion.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// World → camera rotation (row-major), OpenCV axes.
    pub rot: [[f32; 3]; 3],
    /// World → camera translation: p_cam = rot · p_world + trans.
    pub trans: [f32; 3],
}

/// Orbit parameters: angles in degrees; azimuth 0 puts the camera on the target's +x side, elevation lifts it toward
/// +z; `fov_y_deg` is the vertical field of view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    pub distance: f32,
    pub target: [f32; 3],
    pub fov_y_deg: f32,
}

impl Default for Orbit {
    /// TGS's defaults: view 0 at distance 1.9 with a 40° field of view.
    fn default() -> Self {
        Orbit {
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            distance: 1.9,
            target: [0.0; 3],
            fov_y_deg: 40.0,
        }
    }
}

/// `a / |a|` (a division, as TGS's reference does; glam's `normalize` multiplies by the reciprocal).
fn unit(a: DVec3) -> DVec3 {
    a / a.length()
}

/// The row-major 3×3 `rot` as glam's (column-major) matrix.
fn mat3(rot: &[[f32; 3]; 3]) -> Mat3 {
    Mat3::from_cols_array_2d(rot).transpose()
}

impl Camera {
    /// A camera from intrinsics `k` (3×3, row-major, pixel convention of the module doc) and an OpenCV
    /// camera-to-world matrix (top 3 rows of the 4×4, row-major; rotation orthonormal).
    pub fn from_k_c2w(
        width: u32,
        height: u32,
        k: [[f32; 3]; 3],
        c2w: [[f32; 4]; 3],
    ) -> Result<Camera> {
        // rows of Rᵀ = columns of R; t = −Rᵀ·c
        let rt = Mat3::from_cols_array_2d(&[0, 1, 2].map(|i| [c2w[i][0], c2w[i][1], c2w[i][2]]));
        let c = Vec3::new(c2w[0][3], c2w[1][3], c2w[2][3]);
        let rot = rt.transpose().to_cols_array_2d();
        let trans = (-(rt * c)).to_array();
        let cam = Camera {
            width,
            height,
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
            rot,
            trans,
        };
        cam.validate()?;
        Ok(cam)
    }

    /// The TGS render camera for an orbit position (§1.4): look-at the target with +z up, centred principal point,
    /// f = H / (2·tan(fov_y/2)) for both axes (square pixels).
    pub fn orbit(width: u32, height: u32, o: &Orbit) -> Result<Camera> {
        if !(o.distance.is_finite() && o.distance > 0.0) {
            return Err(Error::input(format!(
                "orbit distance must be positive and finite, got {}",
                o.distance
            )));
        }
        if !(o.fov_y_deg > 0.0 && o.fov_y_deg < 180.0) {
            return Err(Error::input(format!(
                "field of view must be in (0, 180) degrees, got {}",
                o.fov_y_deg
            )));
        }
        if !(o.azimuth_deg.is_finite()
            && o.elevation_deg.is_finite()
            && o.target.iter().all(|v| v.is_finite()))
        {
            return Err(Error::input("orbit angles and target must be finite"));
        }
        if o.elevation_deg.abs() >= 90.0 {
            // Looking straight down the up axis leaves `right` undefined.
            return Err(Error::input(format!(
                "orbit elevation must be in (−90, 90) degrees, got {}",
                o.elevation_deg
            )));
        }
        let (az, el) = (
            (o.azimuth_deg as f64).to_radians(),
            (o.elevation_deg as f64).to_radians(),
        );
        let t = Vec3::from_array(o.target).as_dvec3();
        let d = o.distance as f64;
        let pos = t + DVec3::new(
            d * el.cos() * az.cos(),
            d * el.cos() * az.sin(),
            d * el.sin(),
        );
        let look = unit(t - pos);
        let right = unit(look.cross(DVec3::Z));
        let up = right.cross(look);
        // OpenCV c2w columns: right, −up (y down), look (z forward).
        let cols = [right, -up, look];
        let mut c2w = [[0f32; 4]; 3];
        for r in 0..3 {
            for (c, col) in cols.iter().enumerate() {
                c2w[r][c] = col[r] as f32;
            }
            c2w[r][3] = pos[r] as f32;
        }
        let f = (height as f64 / (2.0 * ((o.fov_y_deg as f64).to_radians() / 2.0).tan())) as f32;
        let k = [
            [f, 0.0, width as f32 / 2.0],
            [0.0, f, height as f32 / 2.0],
            [0.0, 0.0, 1.0],
        ];
        Camera::from_k_c2w(width, height, k, c2w)
    }

    /// Checks the image size and intrinsics; a zero-sized image is an error.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(Error::input(format!(
                "image size must be non-zero, got {}×{}",
                self.width, self.height
            )));
        }
        if self.width > 16384 || self.height > 16384 {
            return Err(Error::input(format!(
                "image size {}×{} exceeds 16384",
                self.width, self.height
            )));
        }
        let k = [self.fx, self.fy, self.cx, self.cy];
        if !k.iter().all(|v| v.is_finite()) || self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(Error::input(format!(
                "camera intrinsics must be finite with fx, fy > 0, got {k:?}"
            )));
        }
        if !self
            .rot
            .iter()
            .flatten()
            .chain(self.trans.iter())
            .all(|v| v.is_finite())
        {
            return Err(Error::input("camera extrinsics contain NaN or infinity"));
        }
        Ok(())
    }

    /// Camera centre in world coordinates: −Rᵀ·t.
    pub fn position(&self) -> [f32; 3] {
        (-(mat3(&self.rot).transpose() * Vec3::from_array(self.trans))).to_array()
    }

    /// World → camera.
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        (mat3(&self.rot) * Vec3::from_array(p) + Vec3::from_array(self.trans)).to_array()
    }

    /// The 4×4 w2c, row-major.
    pub fn w2c(&self) -> [[f32; 4]; 4] {
        let mut m = [[0f32; 4]; 4];
        for (i, row) in m.iter_mut().take(3).enumerate() {
            row[..3].copy_from_slice(&self.rot[i]);
            row[3] = self.trans[i];
        }
        m[3][3] = 1.0;
        m
    }

    /// tan of the half fields of view, (W / 2fx, H / 2fy), as 3DGS passes them.
    pub fn tan_half_fov(&self) -> (f32, f32) {
        (
            self.width as f32 / (2.0 * self.fx),
            self.height as f32 / (2.0 * self.fy),
        )
    }

    /// The 3DGS projection matrix P (row-major; znear/zfar only shape the unused z row), so that the 3DGS
    /// `full_proj_transform` is (P·w2c)ᵀ. Exposed to check conventions against TGS's recorded matrices.
    pub fn projection_3dgs(&self, znear: f32, zfar: f32) -> [[f32; 4]; 4] {
        let (tx, ty) = self.tan_half_fov();
        let mut p = [[0f32; 4]; 4];
        p[0][0] = 1.0 / tx;
        p[1][1] = 1.0 / ty;
        p[2][2] = zfar / (zfar - znear);
        p[2][3] = -zfar * znear / (zfar - znear);
        p[3][2] = 1.0;
        p
    }

    /// The turntable of `n` frames TGS renders (azimuth 0, 360/n, …), starting from `base`.
    pub fn turntable(width: u32, height: u32, base: &Orbit, n: usize) -> Result<Vec<Camera>> {
        (0..n)
            .map(|i| {
                let o = Orbit {
                    azimuth_deg: base.azimuth_deg + 360.0 * i as f32 / n as f32,
                    ..*base
                };
                Camera::orbit(width, height, &o)
            })
            .collect()
    }
}
