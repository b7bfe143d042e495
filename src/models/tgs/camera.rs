//! TGS's condition camera (spec §1.3): intrinsics from the vertical FoV, the camera on the +x axis at distance d
//! looking at the origin (world z up), and the two 25-number conditioning vectors — the 9 normalized-intrinsics
//! entries row-major, then the 16 c2w entries row-major. The main tokenizer gets the OpenCV pose C_cv, the point
//! generator the OpenGL pose C_gl (it flips the c2w columns 1 and 2 back).

use crate::{Error, Result};

/// `infer.py`'s default `--cam_dist`.
pub const DEFAULT_DISTANCE: f32 = 1.9;
/// `cond_fovy_deg`.
pub const DEFAULT_FOV_DEG: f32 = 40.0;

/// The condition camera for one image of `size`×`size` pixels.
#[derive(Clone, Copy, Debug)]
pub struct CondCamera {
    pub distance: f32,
    pub fov_deg: f32,
    pub size: usize,
}

impl Default for CondCamera {
    fn default() -> Self {
        CondCamera {
            distance: DEFAULT_DISTANCE,
            fov_deg: DEFAULT_FOV_DEG,
            size: super::image::COND_SIZE,
        }
    }
}

pub type Mat3 = [[f32; 3]; 3];
pub type Mat4 = [[f32; 4]; 4];

impl CondCamera {
    pub fn new(distance: f32, fov_deg: f32, size: usize) -> Result<CondCamera> {
        if !(distance.is_finite() && distance > 0.0) {
            return Err(Error::input(format!(
                "camera distance {distance} must be a positive number"
            )));
        }
        if !(fov_deg.is_finite() && fov_deg > 0.0 && fov_deg < 180.0) {
            return Err(Error::input(format!(
                "field of view {fov_deg}° must be in (0, 180)"
            )));
        }
        if size == 0 {
            return Err(Error::input("image size 0"));
        }
        Ok(CondCamera {
            distance,
            fov_deg,
            size,
        })
    }

    /// K in pixels: f = 0.5·size / tan(fov/2) (computed in f64 as numpy does, then f32), c = size/2.
    pub fn intrinsics(&self) -> Mat3 {
        let f = (0.5 * self.size as f64 / (0.5 * (self.fov_deg as f64).to_radians()).tan()) as f32;
        let c = self.size as f32 / 2.0;
        [[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]]
    }

    /// K with row 0 divided by W and row 1 by H (entries (0,0), (0,2), (1,1), (1,2)).
    pub fn intrinsics_normed(&self) -> Mat3 {
        let mut k = self.intrinsics();
        let s = self.size as f32;
        k[0][0] /= s;
        k[0][2] /= s;
        k[1][1] /= s;
        k[1][2] /= s;
        k
    }

    /// OpenGL-style c2w (x right = world +y, y up = world +z, z back = world +x), camera at (d, 0, 0).
    pub fn c2w_gl(&self) -> Mat4 {
        let d = self.distance;
        [
            [0.0, 0.0, 1.0, d],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// OpenCV-style c2w: rotation columns 1 and 2 of `c2w_gl` negated (`batch["c2w_cond"]`).
    pub fn c2w_cv(&self) -> Mat4 {
        let mut m = self.c2w_gl();
        for row in m.iter_mut().take(3) {
            row[1] = -row[1];
            row[2] = -row[2];
        }
        m
    }

    /// The main image tokenizer's conditioning vector (OpenCV pose).
    pub fn vec_main(&self) -> [f32; 25] {
        cond_vector(&self.intrinsics_normed(), &self.c2w_cv())
    }

    /// The point generator's conditioning vector (OpenGL pose).
    pub fn vec_pg(&self) -> [f32; 25] {
        cond_vector(&self.intrinsics_normed(), &self.c2w_gl())
    }
}

/// 9 intrinsics entries then 16 c2w entries, both row-major.
pub fn cond_vector(k: &Mat3, c2w: &Mat4) -> [f32; 25] {
    let mut v = [0f32; 25];
    for (i, x) in k.iter().flatten().chain(c2w.iter().flatten()).enumerate() {
        v[i] = *x;
    }
    v
}
