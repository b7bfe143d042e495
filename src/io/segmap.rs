//! Instance segmentation maps and per-point labels: integer ids, 0 = background, k = object k (Contact-GraspNet's
//! `segmap` convention).
//!
//! * A segmentation map (`read_segmap`) is an image the size of its depth image: a single-channel 8- or 16-bit
//!   PNG, or a 2-D `.npy` (H×W).
//! * Per-point labels (`read_labels`) are a `.npy` of N values (shape (N,) or (N, 1)), one per cloud point.
//!
//! Element types: any integer dtype; bool (false/true = ids 0/1, a one-object map); float only when every value is
//! integral (a segmenter's output saved through a float array), so a probability map or a resampled (blended)
//! segmap is an error naming the first fractional value. Ids must lie in [0, `MAX_SEGMENT_ID`]. A colour PNG is
//! refused: a palette image's colours are not ids.

use std::path::Path;

use crate::io::npy::read_npy_capped;
use crate::{Error, Result};

/// Largest id accepted (ids are stored as u32 and written as f64 into graspnetAPI's object-id column, exact).
pub const MAX_SEGMENT_ID: u32 = u32::MAX;

/// Values → ids, refusing negative, fractional, non-finite or too large values. `what` names the input and `at`
/// turns an element index into words ("pixel (u, v)", "point i").
fn ids_from_values(
    values: &[f64],
    path: &Path,
    what: &str,
    at: impl Fn(usize) -> String,
) -> Result<Vec<u32>> {
    values
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v <= MAX_SEGMENT_ID as f64 {
                Ok(v as u32)
            } else {
                Err(Error::file(
                    path,
                    format!(
                        "{what}: value {v} at {}; ids are integers in [0, {MAX_SEGMENT_ID}] (0 = background, k = \
                         object k), not fractions or probabilities",
                        at(i)
                    ),
                ))
            }
        })
        .collect()
}

/// Read a segmentation map of `width`×`height` (the depth image's size): row-major ids.
pub fn read_segmap(path: &Path, width: usize, height: usize) -> Result<Vec<u32>> {
    read_segmap_of(path, width, height, "the depth image")
}

/// [`read_segmap`] for the image `of` (named in the size error: "the depth image", "the image `x.png`").
pub fn read_segmap_of(path: &Path, width: usize, height: usize, of: &str) -> Result<Vec<u32>> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let (w, h, values) = if ext == "npy" {
        let a = read_npy_capped(path, "segmentation map", crate::io::input::caps::NPY)?;
        if a.shape.len() != 2 {
            return Err(Error::file(
                path,
                format!(
                    "segmentation map .npy must be 2-D (H×W, the depth image's size {height}×{width}), found shape {:?}",
                    a.shape
                ),
            ));
        }
        (a.shape[1], a.shape[0], a.to_f64())
    } else {
        let img = crate::io::image::read_image_file(path, "segmentation map")?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        let values: Vec<f64> = match img.color() {
            image::ColorType::L8 => img.to_luma8().as_raw().iter().map(|&v| v as f64).collect(),
            image::ColorType::L16 => img.to_luma16().as_raw().iter().map(|&v| v as f64).collect(),
            c => {
                return Err(Error::file(
                    path,
                    format!(
                        "segmentation map PNG is {c:?}; expected a single-channel 8- or 16-bit image of ids \
                         (0 = background, k = object k), not a colour rendering"
                    ),
                ))
            }
        };
        (w, h, values)
    };
    if (w, h) != (width, height) {
        return Err(Error::file(
            path,
            format!(
                "segmentation map is {w}×{h}, {of} is {width}×{height}; they must be the same size"
            ),
        ));
    }
    ids_from_values(&values, path, "segmentation map", |i| {
        format!("pixel (u={}, v={})", i % w.max(1), i / w.max(1))
    })
}

/// Read per-point labels for a cloud of `n` points.
pub fn read_labels(path: &Path, n: usize) -> Result<Vec<u32>> {
    let a = read_npy_capped(path, "labels", crate::io::input::caps::NPY)?;
    let shape_ok = a.shape.len() == 1 || (a.shape.len() == 2 && a.shape[1] == 1);
    if !shape_ok || a.numel() != n {
        return Err(Error::file(
            path,
            format!(
                "labels have shape {:?}; expected {n} integer ids, one per point of the cloud (shape ({n},))",
                a.shape
            ),
        ));
    }
    ids_from_values(&a.to_f64(), path, "labels", |i| format!("point {i}"))
}
