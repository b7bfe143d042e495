//! Whether an input is geometry a parallel-jaw gripper can act on, decided before any network runs: a cloud with
//! enough distinct points, spanning what a scene in metres spans (neither millimetres nor micrometres), not
//! collapsed onto a line; depths a depth sensor measures; the object sizes and camera distances a metric scale may
//! take; a target mask that selects something. Every cloud source (`.npy`, `.npz`, PLY, a depth image, the
//! library's and the Python package's `Scene`) passes [`check_cloud`] (`pipeline::cloud::check_physical`), every
//! depth image [`check_depth_range`], every target mask [`check_target`]. Errors are `Error::Input` saying what
//! was wrong; the callers add the file or flag.

use crate::{Error, Result};

/// Nearest depth accepted, metres. RGB-D sensors start measuring at about 7 cm (RealSense D405) to 20–50 cm
/// (D435, Azure Kinect), and Contact-GraspNet's own inference keeps 0.2–1.8 m (its `z_range`); 1 cm is below
/// every one of them, so a smaller depth is a unit or `--depth-scale` error (1e-40 m), never a measurement.
pub const MIN_DEPTH_M: f64 = 0.01;
/// Farthest depth accepted, metres: 20 m, the longest stated range of common depth cameras (long-range stereo
/// such as the ZED 2); a float depth `.npy` in millimetres (800 for 0.8 m) is far beyond it.
pub const MAX_DEPTH_M: f64 = 20.0;
/// Largest extent of a scene, metres: what `MAX_DEPTH_M` of range spans across a 90° field of view
/// (2 × 20 m × tan 45°). A tabletop scene spans about a metre; the same scene in millimetres spans hundreds to
/// thousands of units (a ±600 mm table is 1200), in centimetres about a hundred.
pub const MAX_SCENE_EXTENT_M: f64 = 2.0 * MAX_DEPTH_M;
/// Smallest extent of a scene, metres: a cloud smaller than 1 cm in every direction is smaller than a gripper's
/// finger pad (the Panda's is 2 cm wide, `hand::PANDA`) and than the smallest objects one picks (a 1.6 cm die); a
/// scene in metres ×1e-6 (micrometres) is refused here.
pub const MIN_SCENE_EXTENT_M: f64 = 0.01;
/// Smallest spread across the cloud's main axis (the root of the covariance's two smaller eigenvalues), metres:
/// a sensor sees surfaces, so a cloud thinner than this lies on a line and holds nothing to close on.
pub const MIN_THICKNESS_M: f64 = 5e-4;
/// Share of the points left out at each end of every axis when the extent is measured, so that a few stray
/// returns (flying pixels, a reflection) do not decide it.
pub const EXTENT_TRIM: f64 = 0.005;
/// Object sizes (`--object-size`, the object's largest extent) accepted, metres: from `MIN_SCENE_EXTENT_M` to
/// 3 m. TGS reconstructs single tabletop objects (2–30 cm in the grasp benchmark); a parallel-jaw hand lifts
/// nothing the size of a room.
pub const OBJECT_SIZE_M: (f64, f64) = (MIN_SCENE_EXTENT_M, 3.0);
/// Camera–object distances (`--camera-distance`) accepted, metres: the depth range a camera measures.
pub const CAMERA_DISTANCE_M: (f64, f64) = (MIN_DEPTH_M, MAX_DEPTH_M);

/// What [`check_cloud`] measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudSpan {
    /// Largest per-axis extent (trimmed by `EXTENT_TRIM` at each end), metres.
    pub extent: f64,
    /// Spread across the main axis, metres (`MIN_THICKNESS_M`).
    pub thickness: f64,
}

/// A flat N×3 cloud (finite coordinates: `validate_cloud`'s) checked as one a gripper can act on: at least
/// `min_distinct` distinct points (the network's first sampling level: fewer means repeated samples, and all-zero
/// clouds or copies of one point are refused), an extent in [`MIN_SCENE_EXTENT_M`, `MAX_SCENE_EXTENT_M`] (a cloud
/// in millimetres or micrometres is named as such), and a spread off its main axis of at least
/// `MIN_THICKNESS_M`.
pub fn check_cloud(points: &[f32], min_distinct: usize) -> Result<CloudSpan> {
    let n = points.len() / 3;
    let distinct = distinct_points(points, min_distinct);
    if distinct < min_distinct {
        return Err(Error::input(if distinct <= 1 {
            format!(
                "all {n} points are the same point ({}, {}, {}): there is no surface to grasp",
                points.first().copied().unwrap_or(0.0),
                points.get(1).copied().unwrap_or(0.0),
                points.get(2).copied().unwrap_or(0.0)
            )
        } else {
            format!(
                "only {distinct} distinct points among {n}; Contact-GraspNet samples {min_distinct} distinct \
                 points at its first level (repeated points are one point)"
            )
        }));
    }
    let extent = (0..3).map(|k| trimmed_span(points, k)).fold(0.0, f64::max);
    if extent > MAX_SCENE_EXTENT_M {
        let unit = if extent > 100.0 * MAX_SCENE_EXTENT_M {
            "it looks like millimetres (divide by 1000)"
        } else {
            "it looks like millimetres or centimetres (divide by 1000 or 100)"
        };
        return Err(Error::input(format!(
            "the cloud spans {extent:.4} units across; in metres a scene spans at most \
             {MAX_SCENE_EXTENT_M} m (a tabletop about 1 m): {unit} — the cloud must be in metres"
        )));
    }
    if extent < MIN_SCENE_EXTENT_M {
        return Err(Error::input(format!(
            "the cloud spans only {extent:e} m across, below the {MIN_SCENE_EXTENT_M} m of a gripper's finger \
             pad: too small for any gripper (micrometres? the cloud must be in metres)"
        )));
    }
    let thickness = thickness(points);
    if thickness < MIN_THICKNESS_M {
        return Err(Error::input(format!(
            "the cloud lies on a line (it spreads {thickness:e} m across its main axis, below \
             {MIN_THICKNESS_M} m): a depth sensor sees surfaces, and a gripper has nothing to close on"
        )));
    }
    Ok(CloudSpan { extent, thickness })
}

/// Distinct xyz triples (−0 and +0 the same), counted up to `enough`.
fn distinct_points(points: &[f32], enough: usize) -> usize {
    let mut seen = std::collections::HashSet::new();
    let bits = |v: f32| if v == 0.0 { 0 } else { v.to_bits() };
    for p in points.chunks_exact(3) {
        seen.insert([bits(p[0]), bits(p[1]), bits(p[2])]);
        if seen.len() >= enough.max(2) {
            break;
        }
    }
    seen.len()
}

/// The span of axis `k` between the `EXTENT_TRIM` and 1 − `EXTENT_TRIM` quantiles.
fn trimmed_span(points: &[f32], k: usize) -> f64 {
    let mut v: Vec<f32> = points.iter().skip(k).step_by(3).copied().collect();
    if v.is_empty() {
        return 0.0;
    }
    let cut = ((v.len() as f64 * EXTENT_TRIM) as usize).min((v.len() - 1) / 2);
    let hi_i = v.len() - 1 - cut;
    let hi = *v.select_nth_unstable_by(hi_i, f32::total_cmp).1 as f64;
    let lo = *v.select_nth_unstable_by(cut, f32::total_cmp).1 as f64;
    hi - lo
}

/// sqrt(λ₂ + λ₃) of the points' covariance: the spread left once the main axis (λ₁, by power iteration) is
/// taken out.
fn thickness(points: &[f32]) -> f64 {
    let n = (points.len() / 3) as f64;
    let mut mean = [0f64; 3];
    for p in points.chunks_exact(3) {
        (0..3).for_each(|k| mean[k] += p[k] as f64 / n);
    }
    let mut c = [[0f64; 3]; 3];
    for p in points.chunks_exact(3) {
        let d = [0, 1, 2].map(|k| p[k] as f64 - mean[k]);
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] += d[i] * d[j] / n;
            }
        }
    }
    let trace = c[0][0] + c[1][1] + c[2][2];
    let cm = glam::DMat3::from_cols_array_2d(&c);
    // Power iteration from each axis (one of them is never orthogonal to the main axis); the largest Rayleigh
    // quotient is λ₁ (an underestimate only makes the cloud look thicker, never refuses a good one).
    let mut l1 = 0f64;
    for start in [glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z] {
        let mut v = start;
        for _ in 0..100 {
            let w = cm * v;
            let l = w.length();
            if !(l > 0.0 && l.is_finite()) {
                break;
            }
            l1 = l1.max(v.dot(w) / v.length_squared());
            v = w / l;
        }
    }
    (trace - l1).max(0.0).sqrt()
}

/// Depths (metres, row-major, `width` wide; non-finite or ≤ 0 = no measurement) checked as a depth sensor's: at
/// least one measured pixel, and every measured one in [`MIN_DEPTH_M`, `MAX_DEPTH_M`]. Returns the number of
/// measured pixels.
pub fn check_depth_range(metres: &[f32], width: usize) -> Result<usize> {
    let measured = |z: f32| z.is_finite() && z > 0.0;
    let n = metres.iter().filter(|&&z| measured(z)).count();
    if n == 0 {
        return Err(Error::input(format!(
            "the depth image has no valid pixel: all {} are zero, negative or not finite; expected depths in \
             metres (16-bit PNG: millimetres)",
            metres.len()
        )));
    }
    let out = |z: f32| measured(z) && !(MIN_DEPTH_M..=MAX_DEPTH_M).contains(&(z as f64));
    if let Some(i) = metres.iter().position(|&z| out(z)) {
        let z = metres[i];
        let bad = metres.iter().filter(|&&z| out(z)).count();
        let w = width.max(1);
        let why = if (z as f64) < MIN_DEPTH_M {
            format!("below the {MIN_DEPTH_M} m any depth sensor measures (a unit or --depth-scale error?)")
        } else {
            format!(
                "beyond the {MAX_DEPTH_M} m any depth sensor measures (a float .npy is read as metres: millimetres? \
                 divide by 1000 or save integer millimetres)"
            )
        };
        return Err(Error::input(format!(
            "pixel (u {}, v {}) has depth {z:e} m, {why}; {bad} of the {n} valid pixels are outside \
             [{MIN_DEPTH_M}, {MAX_DEPTH_M}] m",
            i % w,
            i / w
        )));
    }
    Ok(n)
}

/// A metric scale given as a number (`what` = the flag) within `range` (metres).
pub fn check_scale(what: &str, v: f64, range: (f64, f64), meaning: &str) -> Result<()> {
    if !(v.is_finite() && (range.0..=range.1).contains(&v)) {
        return Err(Error::input(format!(
            "{what} {v}: expected {meaning} in metres in [{}, {}]",
            range.0, range.1
        )));
    }
    Ok(())
}

/// A target mask must select something: `unit` names what it is over ("point", "pixel"). Returns the count.
/// (An empty mask used to fall back to the whole scene and grasp other objects with exit 0.)
pub fn check_target(mask: &[bool], unit: &str) -> Result<usize> {
    let n = mask.iter().filter(|&&m| m).count();
    if n == 0 {
        return Err(Error::input(format!(
            "the target mask selects no {unit} (all {} are 0/false); expected at least one target {unit}",
            mask.len()
        )));
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(n: usize, scale: f32) -> Vec<f32> {
        let mut r = crate::rng::Rng::new(7);
        (0..n)
            .flat_map(|_| {
                let (x, y) = (r.uniform() - 0.5, r.uniform() - 0.5);
                let z = if x.abs() < 0.05 && y.abs() < 0.05 {
                    0.1 * r.uniform()
                } else {
                    0.0
                };
                [x * scale, y * scale, z * scale]
            })
            .collect()
    }

    #[test]
    fn a_metre_table_passes_and_its_unit_errors_do_not() {
        let ok = check_cloud(&table(5000, 1.0), 2048).unwrap();
        assert!((0.9..1.0).contains(&ok.extent), "{ok:?}");
        let mm = check_cloud(&table(5000, 1000.0), 2048)
            .unwrap_err()
            .to_string();
        assert!(mm.contains("millimetres"), "{mm}");
        let um = check_cloud(&table(5000, 1e-6), 2048)
            .unwrap_err()
            .to_string();
        assert!(um.contains("too small"), "{um}");
        let one = check_cloud(&[0.1, 0.2, 0.3].repeat(5000), 2048)
            .unwrap_err()
            .to_string();
        assert!(one.contains("same point"), "{one}");
        let few = table(100, 1.0).repeat(50);
        let m = check_cloud(&few, 2048).unwrap_err().to_string();
        assert!(m.contains("only 100 distinct"), "{m}");
        // Lines along an axis and along diagonals.
        for d in [[1.0f32, 0.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.6, -0.8]] {
            let line: Vec<f32> = (0..5000)
                .flat_map(|i| d.map(|c| c * i as f32 * 1e-4 + 0.5))
                .collect();
            let m = check_cloud(&line, 2048).unwrap_err().to_string();
            assert!(m.contains("line"), "{d:?}: {m}");
        }
    }

    #[test]
    fn depth_range_and_targets() {
        assert_eq!(check_depth_range(&[0.0, 0.8, f32::NAN, 1.2], 2).unwrap(), 2);
        assert!(check_depth_range(&[f32::NAN; 4], 2)
            .unwrap_err()
            .to_string()
            .contains("no valid"));
        let m = check_depth_range(&[0.8, 1e-40], 2).unwrap_err().to_string();
        assert!(m.contains("u 1, v 0") && m.contains("below"), "{m}");
        let m = check_depth_range(&[800.0, 0.8], 2).unwrap_err().to_string();
        assert!(m.contains("millimetres"), "{m}");
        assert!(check_target(&[false; 3], "point").is_err());
        assert_eq!(check_target(&[false, true], "point").unwrap(), 1);
        assert!(check_scale("--object-size", 1e-300, OBJECT_SIZE_M, "x").is_err());
        assert!(check_scale("--object-size", f64::NAN, OBJECT_SIZE_M, "x").is_err());
        assert!(check_scale("--object-size", 0.1, OBJECT_SIZE_M, "x").is_ok());
    }
}
