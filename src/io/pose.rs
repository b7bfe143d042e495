//! Camera poses: the one reader and validator of a camera-to-world 4×4 (`.npy`, row-major, OpenCV camera axes,
//! metres) that `grasp` and `grasp-cloud` share, so one file gets one answer from both.
//!
//! A pose is accepted when it is finite, its last row is (0 0 0 1), its rotation part R is orthonormal
//! (max |RᵀR − I| entry) and det R = +1, each within `RIGID_TOL`. It is returned as given (not
//! re-orthonormalised).

use std::path::Path;

use glam::{DMat3, DMat4};

use crate::io::npy::read_npy_capped;
use crate::{Error, Result};

/// Tolerance of every rigidity check (RᵀR − I entries, det − 1, the last row): 1e-3 accepts poses stored in
/// float32 or printed to four decimals, and still refuses a 0.1 % scale or shear.
pub const RIGID_TOL: f64 = 1e-3;

/// What a pose check names in its messages.
pub const WHAT: &str = "camera pose (camera-to-world 4×4)";

/// A row-major 4×4 as glam's (column-major) matrix.
pub fn from_rows(m: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(m).transpose()
}

/// A glam matrix as row-major rows.
pub fn to_rows(m: &DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// Why `m` (row-major) is not a rigid camera-to-world pose, or Ok: the message says what was found and what was
/// expected.
pub fn check_rigid(m: &[[f64; 4]; 4]) -> std::result::Result<(), String> {
    let fail = |why: String| Err(format!("{WHAT} is not a rigid transform: {why}"));
    for (i, row) in m.iter().enumerate() {
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return fail(format!(
                "entry ({i}, {j}) is {}, a non-finite entry; expected a finite 4×4",
                m[i][j]
            ));
        }
    }
    let last = m[3];
    if (0..3).any(|j| last[j].abs() > RIGID_TOL) || (last[3] - 1.0).abs() > RIGID_TOL {
        return fail(format!(
            "last row is {last:?}; expected [0, 0, 0, 1] (within {RIGID_TOL:e})"
        ));
    }
    let r = DMat3::from_mat4(from_rows(m));
    let rtr = r.transpose() * r;
    let dev = (rtr - DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0f64, |a, &x| a.max(x.abs()));
    if dev > RIGID_TOL {
        return fail(format!(
            "rotation part is not orthonormal (max |RᵀR − I| = {dev:.3e} > {RIGID_TOL:e}); expected a rotation \
             (no scale or shear)"
        ));
    }
    let d = r.determinant();
    if (d - 1.0).abs() > RIGID_TOL {
        return fail(format!(
            "rotation determinant is {d:.6}; expected +1 within {RIGID_TOL:e} (a reflection is not a pose)"
        ));
    }
    Ok(())
}

/// `check_rigid` of 16 row-major numbers (a `.npy` of shape 4×4): the pose as a glam matrix.
pub fn camera_pose_from_flat(v: &[f64]) -> std::result::Result<DMat4, String> {
    if v.len() != 16 {
        return Err(format!(
            "{WHAT}: {} numbers, expected 16 (a 4×4 matrix)",
            v.len()
        ));
    }
    let mut m = [[0.0; 4]; 4];
    for (i, x) in v.iter().enumerate() {
        m[i / 4][i % 4] = *x;
    }
    check_rigid(&m)?;
    Ok(from_rows(&m))
}

/// Read and validate a camera-to-world pose `.npy` (shape 4×4, any numeric dtype); errors name the file.
pub fn read_camera_pose(path: &Path) -> Result<DMat4> {
    let a = read_npy_capped(path, "camera pose", crate::io::input::caps::POSE)?;
    if a.shape != [4, 4] {
        return Err(Error::file(
            path,
            format!("{WHAT} must be a 4×4 array, found shape {:?}", a.shape),
        ));
    }
    camera_pose_from_flat(&a.to_f64()).map_err(|e| Error::file(path, e))
}
