//! Point cloud → ranked grasps: input loading (`.npy`, PLY ascii/binary with an optional scalar mask property,
//! cgn-pytorch `.npz` scenes, depth images; instance labels from a segmentation map or a per-point array,
//! `load`), the reference's subsampling, centring, the network (GPU engine or the CPU reference), post-processing,
//! and the results in the **input frame**. The steps are public (`prepare_masked`, `network`, `score_on_gpu`,
//! `rank_grasps`) so that `pipeline::scene` runs them per segment with the same code as `run`.
//!
//! Frames:
//! * **Input frame**: whatever frame the cloud file is in, metres. The checkpoint was trained on clouds in a
//!   gravity-aligned world frame (z up, table horizontal); camera-frame clouds are outside its training
//!   distribution (spec §1.1), so give depth images a camera-to-world pose where possible.
//! * **Network frame**: the input frame minus the mean of the kept points (the network expects a mean-centred,
//!   unscaled cloud and does not centre by itself). A cloud whose mean is already below 1 µm (the wheel's scenes,
//!   the bundled example) is used as is, bit for bit.
//! * **Outputs** (poses, contacts): input frame, metres — the mean is added back to translations and contacts.
//!   Pose convention: 4×4 [R t], R = [baseline | approach × baseline | approach] (columns), origin at the gripper
//!   base, contact at the gripper's `tcp_depth` along the approach (0.1034 for the Panda).
//!
//! Region: with a target mask the network sees Contact-GraspNet's local region around the target (`Region`), else
//! the whole cloud. Subsampling: a region with more than 20000 points keeps 20000 drawn without replacement from
//! all its rows but the last (the reference's `random.sample(range(N-1), 20000)`, kept in draw order), with a
//! seeded RNG; the default seed is a hash of the points (the same input gives the same grasps), `deterministic`
//! fixes it to 0.

use std::borrow::Cow;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::geometry::grasp::{GeoOptions, SceneGeometry};
use crate::geometry::hand::Gripper;
use crate::geometry::plausible::{check_cloud, check_depth_range, check_target};
use crate::gpu::Context;
use crate::grasp::postprocess::{
    postprocess_cloud, postprocess_geometry, scene_geometry, Fallback, Kept, PostOptions, PostStats,
};
use crate::grasp::score_gpu::{postprocess_scored, GraspScorer};
use crate::io::depth::{
    depth_to_cloud, read_depth, read_mask_image, valid_pixels, DepthImage, Intrinsics,
};
use crate::io::npy::{read_npy, read_npz_array, read_npz_array_optional, Array};
use crate::io::pose::read_camera_pose;
use crate::io::segmap::{read_labels, read_segmap};
use crate::models::contact_graspnet::gpu::CgnEngine;
use crate::models::contact_graspnet::{
    forward_cpu, validate_cloud, CgnOutput, CgnWeights, MAX_POINTS, NPOINT0,
};
use crate::ops::build_grasps::{GripperParams, GRASP_STRIDE};
use crate::ops::grasp_candidates::variants_of;
use crate::weights::pth::PtDType;
use crate::{Error, Result};
use glam::DMat4;

/// A loaded input: points in the input frame and an optional per-point target mask, owned (a file) or borrowed
/// (a caller's arrays, read in place: the Python package's numpy inputs).
#[derive(Clone, Debug)]
pub struct Scene<'a> {
    pub points: Cow<'a, [f32]>,
    pub mask: Option<Cow<'a, [bool]>>,
    pub source: String,
    /// For the wheel's scenes: the world offset their clouds were centred by (`arr_3`), reported in the JSON.
    pub world_offset: Option<[f64; 3]>,
}

/// How to read an input.
#[derive(Clone, Debug, Default)]
pub struct InputOptions {
    /// Per-point mask `.npy` (bool / integer, length N).
    pub mask: Option<PathBuf>,
    /// PLY inputs: a vertex scalar property holding the mask (non-zero = target).
    pub mask_property: Option<String>,
    /// Depth images: intrinsics, optional mask image, optional camera-to-world 4×4 `.npy` (OpenCV camera axes).
    pub intrinsics: Option<Intrinsics>,
    pub mask_image: Option<PathBuf>,
    pub camera_pose: Option<PathBuf>,
    /// Depth images: instance segmentation map of the same size (`io::segmap`: 0 = background, k = object k).
    pub segmap: Option<PathBuf>,
    /// Clouds: per-point instance labels `.npy` (N integer ids, 0 = background).
    pub labels: Option<PathBuf>,
}

fn mask_from_array(a: &Array, n: usize, path: &Path) -> Result<Vec<bool>> {
    let len = a.numel();
    let shape_ok = a.shape.len() == 1 || (a.shape.len() == 2 && a.shape[1] == 1);
    if !shape_ok || len != n {
        return Err(Error::file(
            path,
            format!(
                "mask has shape {:?}; expected {n} values (one per point)",
                a.shape
            ),
        ));
    }
    Ok(a.to_f64().iter().map(|&v| v != 0.0).collect())
}

/// A user-given mask (`--mask`, `--mask-property`): exactly 0/1 values, so a segmentation map (ids like 7) or a
/// float probability map is an error instead of "everything non-zero is the target". `what` names it in errors.
fn strict_mask(values: &[f64], what: &str, path: &Path) -> Result<()> {
    if let Some((i, v)) = values
        .iter()
        .enumerate()
        .find(|(_, v)| !(**v == 0.0 || **v == 1.0))
    {
        return Err(Error::file(
            path,
            format!(
                "{what}: value {v} at point {i}; a mask holds only 0/1 (false/true) — for a segmentation map, \
                 save `labels == id`"
            ),
        ));
    }
    Ok(())
}

fn user_mask(a: &Array, n: usize, path: &Path) -> Result<Vec<bool>> {
    if matches!(
        a.dtype,
        PtDType::F32 | PtDType::F64 | PtDType::F16 | PtDType::BF16
    ) {
        return Err(Error::file(
            path,
            format!(
                "mask is {:?}, expected bool or integer 0/1 (save `mask.astype(bool)`)",
                a.dtype
            ),
        ));
    }
    strict_mask(&a.to_f64(), "mask", path)?;
    mask_from_array(a, n, path)
}

/// The one rule for a cloud array, `.npy` or a `.npz`'s `arr_0` (`what` names it): float coordinates in metres,
/// N×3, or with `batched` B×N×3 of which the first cloud is taken (the cgn-pytorch scenes).
fn cloud_from_array(a: &Array, path: &Path, what: &str, batched: bool) -> Result<Vec<f32>> {
    if !matches!(a.dtype, PtDType::F32 | PtDType::F64 | PtDType::F16) {
        return Err(Error::file(
            path,
            format!(
                "{what}: point cloud dtype is {:?}; expected float32 or float64 coordinates in metres",
                a.dtype
            ),
        ));
    }
    let n = match a.shape.as_slice() {
        [n, 3] => *n,
        [b, n, 3] if batched && *b > 0 => *n,
        s => {
            return Err(Error::file(
                path,
                format!(
                    "{what}: point cloud must be an N×3 array{} (xyz only; the network takes exactly 3 columns), \
                     found shape {s:?}",
                    if batched { " or B×N×3" } else { "" }
                ),
            ))
        }
    };
    if n == 0 {
        return Err(Error::file(
            path,
            format!("{what} has shape {:?}: the point cloud is empty", a.shape),
        ));
    }
    let mut v = a.to_f32();
    v.truncate(3 * n);
    Ok(v)
}

/// A `.npz`'s `arr_3`: the world offset (3 floats, metres) its cloud was centred by, only reported in the JSON,
/// so it must be a real offset: finite and within the `MAX_COORD_M` every coordinate obeys.
fn world_offset_from(a: &Array, what: &Path) -> Result<[f64; 3]> {
    let v = a.to_f64();
    let float = matches!(a.dtype, PtDType::F32 | PtDType::F64 | PtDType::F16);
    if !float || v.len() != 3 {
        return Err(Error::file(
            what,
            format!(
                "the world offset (arr_3) is {:?} of shape {:?}; expected 3 float coordinates in metres",
                a.dtype, a.shape
            ),
        ));
    }
    if let Some(x) = v
        .iter()
        .find(|x| !(x.is_finite() && x.abs() <= MAX_COORD_M as f64))
    {
        return Err(Error::file(
            what,
            format!(
                "the world offset (arr_3) has coordinate {x}; expected finite metres within ±{MAX_COORD_M} m"
            ),
        ));
    }
    Ok([v[0], v[1], v[2]])
}

/// A target mask read from `what` must select at least one point (`geometry::plausible::check_target`).
fn nonempty_target(mask: Vec<bool>, what: &Path, prefix: &str) -> Result<Vec<bool>> {
    check_target(&mask, "point")
        .map_err(|e| Error::file(what, format!("{prefix}{}", input_msg(e))))?;
    Ok(mask)
}

fn input_msg(e: Error) -> String {
    match e {
        Error::Input(m) => m,
        e => e.to_string(),
    }
}

/// Load `.npy` (N×3), PLY (vertex x, y, z; `mask_property` names a vertex scalar used as the mask), a cgn-pytorch
/// scene `.npz` (cloud `arr_0[0]`, target mask `arr_2`), or a depth image
/// (`.png` 16-bit mm / `.npy` H×W metres, with `intrinsics`). Instance labels (`segmap`, `labels`) are read by
/// `load_labelled`.
pub fn load_input(path: &Path, o: &InputOptions) -> Result<Scene<'static>> {
    Ok(load_labelled(path, o)?.0)
}

/// `load_input` and the per-point instance labels: a depth image's segmentation map (`o.segmap`) sampled at the
/// pixels that became points, or a cloud's label array (`o.labels`); None when neither is given. A label input is
/// exclusive with every target-mask input.
pub fn load_labelled(path: &Path, o: &InputOptions) -> Result<(Scene<'static>, Option<Vec<u32>>)> {
    let l = load(path, o)?;
    Ok((l.scene, l.labels))
}

/// A depth-image input as it was read, for drawing on it.
pub struct LoadedDepth {
    pub image: DepthImage<'static>,
    pub intrinsics: Intrinsics,
    /// Camera-to-world, row-major 4×4 (the pose the cloud went through), if given.
    pub cam_to_world: Option<[f64; 16]>,
    /// Per-pixel ids: the segmentation map, or the mask image as 0 / 1; None without either.
    pub pixel_ids: Option<Vec<u32>>,
}

/// Everything `load` read.
pub struct Loaded {
    pub scene: Scene<'static>,
    /// Per-point instance labels (`load_labelled`).
    pub labels: Option<Vec<u32>>,
    /// The depth image, for a depth-image input.
    pub depth: Option<LoadedDepth>,
}

/// `load_labelled`, keeping a depth-image input's image, intrinsics, pose and per-pixel ids.
pub fn load(path: &Path, o: &InputOptions) -> Result<Loaded> {
    let labelled = if o.segmap.is_some() {
        Some("--segmap")
    } else if o.labels.is_some() {
        Some("--labels")
    } else {
        None
    };
    if let Some(opt) = labelled {
        for (m, set) in [
            ("--mask", o.mask.is_some()),
            ("--mask-image", o.mask_image.is_some()),
            ("--mask-property", o.mask_property.is_some()),
            ("--labels", o.segmap.is_some() && o.labels.is_some()),
        ] {
            if set {
                return Err(Error::input(format!(
                    "{opt} and {m} both say which points are targets; give one (a segment of the map: --segment K)"
                )));
            }
        }
    }
    if o.intrinsics.is_none() && o.segmap.is_some() {
        return Err(Error::file(
            path,
            "--segmap is an image the size of a depth image (with --intrinsics); for a point cloud give per-point ids              with --labels L.npy",
        ));
    }
    if o.intrinsics.is_some() && o.labels.is_some() {
        return Err(Error::file(
            path,
            "--labels is per point of a cloud; for a depth image give its segmentation map with --segmap",
        ));
    }
    let mut labels = None;
    let mut depth = None;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let source = path.display().to_string();
    if path.is_dir() {
        return Err(Error::file(
            path,
            "is a directory; expected a point cloud or depth image file",
        ));
    }
    if ext.is_empty() && o.intrinsics.is_none() {
        return Err(Error::file(
            path,
            "has no file extension: name it .npy, .ply or .npz (or give a depth image with --intrinsics)",
        ));
    }
    if o.intrinsics.is_none() {
        for (opt, set) in [
            ("--camera-pose", o.camera_pose.is_some()),
            ("--mask-image", o.mask_image.is_some()),
        ] {
            if set {
                return Err(Error::file(
                    path,
                    format!("{opt} applies to depth images (with --intrinsics); this input is a point cloud"),
                ));
            }
        }
    }
    let mut scene = if let Some(k) = &o.intrinsics {
        let d = read_depth(path)?;
        check_depth_range(&d.metres, d.width).map_err(|e| Error::file(path, input_msg(e)))?;
        let mimg = match &o.mask_image {
            Some(m) => {
                let mi = read_mask_image(m, d.width, d.height)?;
                check_target(&mi, "pixel").map_err(|e| Error::file(m, input_msg(e)))?;
                Some(mi)
            }
            None => None,
        };
        let pose = match &o.camera_pose {
            Some(p) => {
                let m = read_camera_pose(p)?;
                check_pose_translation(&m, p)?;
                Some(m.transpose().to_cols_array())
            }
            None => None,
        };
        let mut pixel_ids = None;
        if let Some(sp) = &o.segmap {
            let seg = read_segmap(sp, d.width, d.height)?;
            labels = Some(valid_pixels(&d).into_iter().map(|i| seg[i]).collect());
            pixel_ids = Some(seg);
        }
        let (points, mask) =
            depth_to_cloud(&d, k, mimg.as_deref(), pose.as_ref()).map_err(|e| match e {
                Error::Input(msg) => Error::file(path, msg),
                e => e,
            })?;
        if let (Some(m), Some(mp), Some(file)) = (&mimg, &mask, &o.mask_image) {
            if !mp.contains(&true) {
                return Err(Error::file(
                    file,
                    format!(
                        "none of its {} target pixels has a valid depth in {} (every one is 0, negative or not \
                         finite there); expected the mask to cover measured pixels",
                        m.iter().filter(|&&b| b).count(),
                        path.display()
                    ),
                ));
            }
            pixel_ids = Some(m.iter().map(|&b| b as u32).collect());
        }
        depth = Some(LoadedDepth {
            image: d,
            intrinsics: *k,
            cam_to_world: pose,
            pixel_ids,
        });
        Scene {
            points: points.into(),
            mask: mask.map(Into::into),
            source,
            world_offset: None,
        }
    } else {
        match ext.as_str() {
            "npy" => {
                let a = read_npy(path)?;
                Scene { points: cloud_from_array(&a, path, "the cloud", false)?.into(), mask: None, source, world_offset: None }
            }
            "npz" => {
                let a0 = read_npz_array(path, "arr_0")?;
                let points = cloud_from_array(&a0, path, "arr_0", true)?;
                let n = points.len() / 3;
                let member = |m: &str| PathBuf::from(format!("{}:{m}", path.display()));
                // A member that is there is read by the same rules as a file would be: never dropped.
                let mask = match read_npz_array_optional(path, "arr_2")? {
                    Some(m) => {
                        let what = member("arr_2");
                        Some(nonempty_target(user_mask(&m, n, &what)?, &what, "")?)
                    }
                    None => None,
                };
                let world_offset = match read_npz_array_optional(path, "arr_3")? {
                    Some(m) => Some(world_offset_from(&m, &member("arr_3"))?),
                    None => None,
                };
                Scene { points: points.into(), mask: mask.map(Into::into), source, world_offset }
            }
            "png" => return Err(Error::file(path, "a depth PNG needs --intrinsics fx,fy,cx,cy")),
            "ply" => {
                let ply = crate::io::ply::Ply::read(path)?;
                let v = ply.require("vertex").map_err(|e| Error::file(path, e.to_string()))?;
                let named = |e: Error| Error::file(path, e.to_string());
                let (x, y, z) = (
                    v.scalar_f32("x").map_err(named)?,
                    v.scalar_f32("y").map_err(named)?,
                    v.scalar_f32("z").map_err(named)?,
                );
                let points: Vec<f32> = (0..x.len()).flat_map(|i| [x[i], y[i], z[i]]).collect();
                let mask = match &o.mask_property {
                    Some(name) => {
                        let m = v.scalar_f32(name).map_err(named)?;
                        let mv: Vec<f64> = m.iter().map(|&x| x as f64).collect();
                        strict_mask(&mv, &format!("--mask-property `{name}`"), path)?;
                        Some(nonempty_target(
                            m.iter().map(|&m| m != 0.0).collect(),
                            path,
                            &format!("--mask-property `{name}`: "),
                        )?)
                    }
                    None => None,
                };
                Scene { points: points.into(), mask: mask.map(Into::into), source, world_offset: None }
            }
            other => return Err(Error::file(path, format!("unknown input type `.{other}`: expected .npy, .ply, .npz, or a depth image with --intrinsics"))),
        }
    };
    if o.mask_property.is_some() && ext != "ply" {
        return Err(Error::input(
            "--mask-property reads a vertex property of a PLY input; use --mask FILE.npy here",
        ));
    }
    if let Some(m) = &o.mask {
        if o.intrinsics.is_some() {
            return Err(Error::input(
                "--mask is per point; for depth images use --mask-image",
            ));
        }
        let a = read_npy(m)?;
        scene.mask =
            Some(nonempty_target(user_mask(&a, scene.points.len() / 3, m)?, m, "")?.into());
    }
    validate_cloud(&scene.points)
        .and_then(|_| check_physical(&scene.points))
        .map_err(|e| match (e, &o.intrinsics) {
            // The cloud of a depth image is the depth through the intrinsics: name both.
            (Error::Input(msg), Some(k)) => Error::file(
                path,
                format!(
                    "{msg} (the cloud of this depth image through --intrinsics {},{},{},{})",
                    k.fx, k.fy, k.cx, k.cy
                ),
            ),
            (Error::Input(msg), None) => Error::file(path, msg),
            (e, _) => e,
        })?;
    if let Some(l) = &o.labels {
        labels = Some(read_labels(l, scene.points.len() / 3)?);
    }
    Ok(Loaded {
        scene,
        labels,
        depth,
    })
}

/// Largest coordinate magnitude accepted, metres. Contact-GraspNet works on tabletop scenes of about a metre; far
/// beyond this the f32 squared distances of sampling and grouping lose all precision (and overflow to inf past
/// ~1e19), so the network would silently return nothing. The scene's extent has its own, tighter bound
/// (`geometry::plausible::MAX_SCENE_EXTENT_M`): a world frame may sit far from the origin, a scene is not wide.
pub const MAX_COORD_M: f32 = 1000.0;

/// Refuse geometry no gripper can act on, before the network: coordinates within ±`MAX_COORD_M`, and
/// `geometry::plausible::check_cloud` (distinct points, an extent in metres, not a line). Every cloud source goes
/// through here: `load` for the files, `prepare_masked` for every caller of the library (the Python package's).
/// Non-finite coordinates are `validate_cloud`'s.
pub fn check_physical(points: &[f32]) -> Result<()> {
    if let Some(p) = points
        .iter()
        .position(|v| !v.is_finite() || v.abs() > MAX_COORD_M)
    {
        return Err(Error::input(format!(
            "point {} has coordinate {} beyond ±{MAX_COORD_M} m: the cloud must be in metres around a tabletop scene \
             (millimetres? divide by 1000)",
            p / 3,
            points[p]
        )));
    }
    check_cloud(points, NPOINT0)?;
    Ok(())
}

/// A camera pose (already rigid, `io::pose::read_camera_pose`) must also sit within ±`MAX_COORD_M` of the
/// origin, as every cloud coordinate must.
pub fn check_pose_translation(m: &DMat4, path: &Path) -> Result<()> {
    if m.w_axis.truncate().abs().max_element() > MAX_COORD_M as f64 {
        return Err(Error::file(
            path,
            format!("camera pose is not a rigid transform within the scene: translation beyond ±{MAX_COORD_M} m"),
        ));
    }
    Ok(())
}

/// The network's index outputs come back from the device: check them before they index host arrays, so a broken
/// adapter or kernel is an error naming the stage, never an out-of-bounds panic.
fn check_net_indices(net: &CgnOutput, rows: usize) -> Result<()> {
    let n = net.n();
    if net.grasps.len() < n * GRASP_STRIDE || net.pos1.len() < 3 * n {
        return Err(Error::input(format!(
            "network output is inconsistent: {} grasp values and {} centre values for {n} samples",
            net.grasps.len(),
            net.pos1.len()
        )));
    }
    if let Some(&bad) = net.fps_idx0.iter().find(|&&i| i as usize >= rows) {
        return Err(Error::input(format!(
            "network stage 0 sampling returned index {bad} for a {rows}-point input (device error?)"
        )));
    }
    Ok(())
}

/// The network's input: at most 20000 rows, centred.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub points: Vec<f32>,
    /// Input row of each network row.
    pub rows: Vec<usize>,
    pub mean: [f64; 3],
    pub mask: Option<Vec<bool>>,
    pub seed: Option<u64>,
}

/// Which part of the input the network sees.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Region {
    /// Contact-GraspNet's `local_regions` for a segmented target (its `extract_3d_cam_boxes`): the axis-aligned
    /// cube around the target mask (mask points farther than `MEDIAN_OUTLIER` (L1) from the mask's median ignored),
    /// of side 2 × the target's largest extent clamped to [`REGION_MIN`, `REGION_MAX`]. The network then spends its
    /// 20000 points on the target and its surroundings instead of the whole table. Without a mask, or when the
    /// cube holds fewer points than the network's first sampling level, this is `Full` (an empty mask is an error:
    /// `prepare_masked`).
    #[default]
    Local,
    /// The whole cloud (cgn-pytorch's inference).
    Full,
}

/// Side bounds of the local region cube (m), and the median outlier bound, as Contact-GraspNet's inference uses.
pub const REGION_MIN: f32 = 0.3;
pub const REGION_MAX: f32 = 0.6;
pub const MEDIAN_OUTLIER: f32 = 0.4;

/// Input rows inside the local region around the masked points; None when there is no mask or it is empty.
pub fn local_region_rows(points: &[f32], mask: &[bool]) -> Option<Vec<usize>> {
    let target: Vec<[f32; 3]> = points
        .chunks_exact(3)
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|(p, _)| [p[0], p[1], p[2]])
        .collect();
    if target.is_empty() {
        return None;
    }
    let median = |k: usize| {
        let mut v: Vec<f32> = target.iter().map(|p| p[k]).collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let med = [median(0), median(1), median(2)];
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &target {
        let l1: f32 = (0..3).map(|k| (p[k] - med[k]).abs()).sum();
        if l1 < MEDIAN_OUTLIER {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    if lo[0] > hi[0] {
        return None; // every mask point is an outlier of its own median: nothing to centre a region on
    }
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0f32, f32::max);
    let side = (2.0 * extent).clamp(REGION_MIN, REGION_MAX);
    let c = [0, 1, 2].map(|k| lo[k] + 0.5 * (hi[k] - lo[k]));
    let rows: Vec<usize> = points
        .chunks_exact(3)
        .enumerate()
        .filter(|(_, p)| (0..3).all(|k| (p[k] - c[k]).abs() < 0.5 * side))
        .map(|(i, _)| i)
        .collect();
    (!rows.is_empty()).then_some(rows)
}

/// FNV-1a over the bytes of the kept points: the default subsampling seed, so one input always gives the same
/// grasps (a robot replaying a frame gets the same answer) while different inputs draw differently.
fn content_seed(points: &[f32], rows: &[usize]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &r in rows {
        for v in &points[3 * r..3 * r + 3] {
            for b in v.to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
    h
}

/// Crop to the region, subsample (if needed) and centre. `seed`: None = derived from the cloud's content.
pub fn prepare(scene: &Scene, seed: Option<u64>, region: Region) -> Result<Prepared> {
    prepare_masked(&scene.points, scene.mask.as_deref(), seed, region)
}

/// `prepare` of `points` (N×3 flat, input frame) with the target `mask` given apart from a `Scene` (a segment
/// of a labelled scene).
pub fn prepare_masked(
    points: &[f32],
    mask: Option<&[bool]>,
    seed: Option<u64>,
    region: Region,
) -> Result<Prepared> {
    let n = validate_cloud(points)?;
    check_physical(points)?;
    if let Some(m) = mask {
        if m.len() != n {
            return Err(Error::input(format!(
                "the target mask has {} values for {n} points",
                m.len()
            )));
        }
        check_target(m, "point")?;
    }
    let candidates: Vec<usize> = match (region, mask) {
        // A region too sparse for the network's first sampling level falls back to the whole cloud.
        (Region::Local, Some(m)) => local_region_rows(points, m)
            .filter(|r| r.len() >= NPOINT0)
            .unwrap_or_else(|| (0..n).collect()),
        _ => (0..n).collect(),
    };
    let (rows, used_seed) = if candidates.len() > MAX_POINTS {
        let s = seed.unwrap_or_else(|| content_seed(points, &candidates));
        let mut rng = crate::rng::Rng::new(s);
        // Partial Fisher–Yates over all candidates but the last (the reference never draws the last row).
        let mut pool: Vec<usize> = candidates[..candidates.len() - 1].to_vec();
        for i in 0..MAX_POINTS {
            let j = i + rng.below(pool.len() - i);
            pool.swap(i, j);
        }
        pool.truncate(MAX_POINTS);
        (pool, Some(s))
    } else {
        (candidates, None)
    };
    let mut mean = [0f64; 3];
    for &r in &rows {
        for (k, m) in mean.iter_mut().enumerate() {
            *m += points[3 * r + k] as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= rows.len() as f64);
    if mean.iter().all(|m| m.abs() < 1e-6) {
        mean = [0.0; 3]; // already centred: keep the points bit for bit
    }
    let points = rows
        .iter()
        .flat_map(|&r| (0..3).map(move |k| r * 3 + k))
        .map(|i| (points[i] as f64 - mean[i % 3]) as f32)
        .collect();
    let mask = mask.map(|m| rows.iter().map(|&r| m[r]).collect());
    Ok(Prepared {
        points,
        rows,
        mean,
        mask,
        seed: used_seed,
    })
}

/// Where the network runs.
pub enum Backend<'a> {
    Gpu {
        ctx: &'a Context,
        engine: &'a CgnEngine,
        /// The geometric checks on the GPU, in the network's submission; None: on the CPU after it.
        scorer: Option<&'a RefCell<GraspScorer>>,
    },
    Cpu {
        weights: &'a CgnWeights,
        gripper: GripperParams,
    },
}

/// One grasp in the input frame.
#[derive(Clone, Debug)]
pub struct Grasp {
    /// Index among the 2048 sampled points, and the input row of its contact point.
    pub sample: usize,
    pub input_row: usize,
    /// Ranking score (post-processing's combination of the confidence and the geometric terms).
    pub score: f32,
    /// The network's confidence sigmoid(logit).
    pub confidence: f32,
    pub logit: f32,
    /// ReLU(w_c) as the network reports it, the signed clamped width, and |w_c| (use this as the opening).
    pub width: f32,
    pub signed_width: f32,
    pub pose: [[f64; 4]; 4],
    pub contact: [f64; 3],
    pub approach: [f32; 3],
    pub baseline: [f32; 3],
    /// None: passed the checks and the threshold; else why it is only a fallback (`PostOptions::fallback`).
    pub fallback: Option<Fallback>,
}

/// Everything a run produces.
pub struct GraspResult {
    pub scene_source: String,
    pub n_input: usize,
    pub prepared: Prepared,
    pub net: CgnOutput,
    /// per sampled point: on the target mask?
    pub sample_mask: Option<Vec<bool>>,
    pub grasps: Vec<Grasp>,
    pub stats: PostStats,
    pub timings_ms: Vec<(String, f64)>,
    pub world_offset: Option<[f64; 3]>,
    /// The gripper the grasps were built and checked for (`GeoOptions::hand`, named by `Gripper::of_hand`; the
    /// caller may rename it, e.g. after its file); None on the network-only path.
    pub gripper: Option<Gripper>,
    /// Whether failed grasps could come back flagged (`PostOptions::fallback`).
    pub fallback_enabled: bool,
}

/// Grasp `i` of the network output, moved to the input frame.
pub fn grasp_in_input_frame(net: &CgnOutput, prep: &Prepared, i: usize) -> Grasp {
    let g = &net.grasps[i * GRASP_STRIDE..(i + 1) * GRASP_STRIDE];
    let fps = net.fps_idx0[i] as usize;
    grasp_of_row(g, i, prep.rows[fps], prep.mean)
}

/// A network grasp row `g` (`GRASP_STRIDE` values: sample `sample`, whose contact is input row `input_row`),
/// moved to the input frame by adding `mean`.
pub fn grasp_of_row(g: &[f32], sample: usize, input_row: usize, mean: [f64; 3]) -> Grasp {
    let mut pose = [[0f64; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            pose[r][c] = g[16 + 4 * r + c] as f64;
        }
    }
    for (row, m) in pose.iter_mut().zip(mean) {
        row[3] += m;
    }
    Grasp {
        sample,
        input_row,
        score: g[1],
        confidence: g[1],
        logit: g[0],
        width: g[3],
        signed_width: g[2],
        pose,
        contact: [
            g[10] as f64 + mean[0],
            g[11] as f64 + mean[1],
            g[12] as f64 + mean[2],
        ],
        approach: [g[7], g[8], g[9]],
        baseline: [g[4], g[5], g[6]],
        fallback: None,
    }
}

/// A post-processed grasp (re-centred pose, combined score, measured opening) moved to the input frame.
pub fn grasp_from_kept(net: &CgnOutput, prepared: &Prepared, k: &Kept) -> Grasp {
    kept_over(
        grasp_in_input_frame(net, prepared, k.index),
        k,
        prepared.mean,
    )
}

/// The network's grasp `g` (in the input frame) with what post-processing `k` made of it: its pose, score,
/// opening, contact and fallback (`k` in the network frame: `mean` added).
pub fn kept_over(mut g: Grasp, k: &Kept, mean: [f64; 3]) -> Grasp {
    for (r, row) in g.pose.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = k.pose[4 * r + c] as f64 + if c == 3 && r < 3 { mean[r] } else { 0.0 };
        }
    }
    g.score = k.score;
    g.fallback = k.fallback;
    g.width = k.width;
    g.signed_width = k.width;
    if let Some(c) = k.contact {
        g.contact = [0, 1, 2].map(|r| c[r] as f64 + mean[r]);
    }
    g
}

/// Run the network and post-processing on a loaded scene (its own target mask, if any).
pub fn run(
    scene: &Scene,
    backend: &Backend,
    seed: Option<u64>,
    region: Region,
    post: &PostOptions,
) -> Result<GraspResult> {
    run_masked(scene, scene.mask.as_deref(), backend, seed, region, post)
}

/// `run` with the target mask given apart from the scene (`scene.mask` is not read): one segment of a labelled
/// scene is exactly a single-mask run with `mask = labels == id`.
pub fn run_masked(
    scene: &Scene,
    mask: Option<&[bool]>,
    backend: &Backend,
    seed: Option<u64>,
    region: Region,
    post: &PostOptions,
) -> Result<GraspResult> {
    let mut timings = Vec::new();
    let t = Instant::now();
    let prepared = prepare_masked(&scene.points, mask, seed, region)?;
    timings.push((
        "subsample+centre".to_string(),
        t.elapsed().as_secs_f64() * 1e3,
    ));
    // The geometric checks read the whole input cloud, in the network frame.
    let t = Instant::now();
    let geo = post
        .geometric
        .as_ref()
        .map(|_| scene_geometry(&scene.points, mask, prepared.mean));
    let t_geo = t.elapsed().as_secs_f64() * 1e3;
    // The GPU scorer always tests the open hand: without the collision check the CPU checks run instead.
    let (net, scores) = network(
        backend,
        &prepared.points,
        geo.as_ref()
            .zip(post.geometric.as_ref())
            .filter(|_| post.collision),
        &mut timings,
    )?;
    rank_grasps(
        scene,
        mask,
        prepared,
        net,
        scores,
        geo.as_ref(),
        post,
        t_geo,
        timings,
    )
}

/// The GPU scorer's per-candidate results and the variant count per grasp.
pub type GpuScores = (Vec<crate::ops::grasp_score::CandidateScore>, usize);

/// The network on `points` (the prepared, centred rows). With a GPU scorer in `backend` and `checks` (the scene
/// geometry in the network frame and the options), the geometric checks ride in the network's own submission and
/// their results come back too. Appends the stage's time to `timings`.
pub fn network(
    backend: &Backend,
    points: &[f32],
    checks: Option<(&SceneGeometry, &GeoOptions)>,
    timings: &mut Vec<(String, f64)>,
) -> Result<(CgnOutput, Option<GpuScores>)> {
    let t = Instant::now();
    Ok(match (backend, checks) {
        (
            Backend::Gpu {
                ctx,
                engine,
                scorer: Some(scorer),
            },
            Some((geo, go)),
        ) => {
            let variants = variants_of(go);
            let mut scorer = scorer.borrow_mut();
            scorer.set_scene(ctx, geo)?;
            let (net, rb) = engine.forward_with(ctx, points, |st, fwd| {
                let s = scorer.record(st, &fwd.grasps, fwd.grasps.shape[0], &variants, go)?;
                Ok(GraspScorer::read_back(st, &s))
            })?;
            timings.push((
                "network + grasp scoring (GPU: upload, one submission)".to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            let scores = GraspScorer::finish(ctx, rb)?;
            (net, Some((scores, variants.len())))
        }
        (Backend::Gpu { ctx, engine, .. }, _) => {
            let net = engine.forward(ctx, points, false)?;
            timings.push((
                "network (GPU: upload, one submission)".to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            (net, None)
        }
        (Backend::Cpu { weights, gripper }, _) => {
            let net = forward_cpu(weights, points, *gripper)?;
            timings.push((
                "network (CPU reference)".to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            (net, None)
        }
    })
}

/// The GPU scorer on grasps already read back (`net.grasps`, uploaded again): the checks of one more target of a
/// scene whose network ran once. The same kernels on the same grasp values as `network`'s in-submission scoring,
/// so the same results; one upload, one submission, one readback.
pub fn score_on_gpu(
    ctx: &Context,
    scorer: &RefCell<GraspScorer>,
    net: &CgnOutput,
    geo: &SceneGeometry,
    go: &GeoOptions,
) -> Result<GpuScores> {
    let n = net.n();
    let variants = variants_of(go);
    let mut scorer = scorer.borrow_mut();
    scorer.set_scene(ctx, geo)?;
    let grasps = ctx.upload_f32(&net.grasps[..n * GRASP_STRIDE], &[n, GRASP_STRIDE])?;
    let mut st = ctx.stage("grasp scoring");
    let s = scorer.record(&mut st, &grasps, n, &variants, go)?;
    let rb = GraspScorer::read_back(&mut st, &s);
    st.submit()?;
    Ok((GraspScorer::finish(ctx, rb)?, variants.len()))
}

/// Post-processing of a network output for the target `mask` (input rows; `prepared.mask` its rows' values):
/// the GPU scorer's results when given, else the CPU checks on `geo`, else the network-only path. `t_geo` is the
/// time `geo` took, counted with post-processing.
#[allow(clippy::too_many_arguments)]
pub fn rank_grasps(
    scene: &Scene,
    mask: Option<&[bool]>,
    prepared: Prepared,
    net: CgnOutput,
    scores: Option<GpuScores>,
    geo: Option<&SceneGeometry>,
    post: &PostOptions,
    t_geo: f64,
    mut timings: Vec<(String, f64)>,
) -> Result<GraspResult> {
    check_net_indices(&net, prepared.rows.len())?;
    let t = Instant::now();
    let sample_mask: Option<Vec<bool>> = prepared
        .mask
        .as_ref()
        .map(|m| net.fps_idx0.iter().map(|&i| m[i as usize]).collect());
    let sm = sample_mask.as_deref();
    let (keep, stats) = match (&scores, geo, &post.geometric) {
        (Some((scores, nv)), _, Some(go)) if post.collision => postprocess_scored(
            scores,
            *nv,
            &net.grasps,
            geo.and_then(|g| g.view),
            sm,
            post,
            go,
        ),
        (None, Some(geo), Some(go)) => postprocess_geometry(&net.grasps, sm, geo, post, go),
        _ => postprocess_cloud(
            &net.grasps,
            sm,
            &prepared.points,
            &scene.points,
            mask,
            prepared.mean,
            post,
        ),
    };
    let grasps = keep
        .iter()
        .map(|k| grasp_from_kept(&net, &prepared, k))
        .collect();
    timings.push((
        if scores.is_some() {
            "post-processing (ranking, NMS; CPU)"
        } else {
            "post-processing (CPU)"
        }
        .to_string(),
        t_geo + t.elapsed().as_secs_f64() * 1e3,
    ));
    Ok(GraspResult {
        scene_source: scene.source.clone(),
        n_input: scene.points.len() / 3,
        prepared,
        net,
        sample_mask,
        grasps,
        stats,
        timings_ms: timings,
        world_offset: scene.world_offset,
        gripper: post.geometric.as_ref().map(|go| Gripper::of_hand(&go.hand)),
        fallback_enabled: post.fallback && post.geometric.is_some(),
    })
}
