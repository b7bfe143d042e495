//! A segmented scene → grasps per object: Contact-GraspNet's `predict_scene_grasps` with a segmentation map.
//! The scene is loaded once (`cloud::load_labelled`: a depth image with its segmentation map, or a cloud with
//! per-point labels; 0 = background, k = object k) and the backend (weights, GPU engine and scorer) is made once by
//! the caller; each selected segment k is then a single-mask run with `mask = labels == k`
//! (`cloud::run_masked`): its contacts filtered to segment k, and the open hand checked against the **whole**
//! scene, so the other objects and the table are obstacles. Two regions, as Contact-GraspNet's `local_regions`:
//!
//! * `Region::Local` (the default, `local_regions=True`): the network runs once per segment on the local region
//!   around it; segment k's grasps are exactly those of `run` with that mask.
//! * `Region::Full` (`local_regions=False, filter_grasps=True`): the network runs **once** on the whole scene and
//!   each segment keeps the grasps whose sampled contact lies on it, with its own geometric checks; again each
//!   segment equals the single-mask run with `Region::Full`, since that run's network input does not depend on
//!   the mask. On a GPU with the scorer, each segment's checks run in their own submission on the grasps read
//!   back once (`cloud::score_on_gpu`).

use std::time::Instant;

use crate::grasp::postprocess::{scene_geometry, PostOptions};
use crate::models::contact_graspnet::NPOINT0;
use crate::pipeline::cloud::{
    network, prepare_masked, rank_grasps, run_masked, score_on_gpu, Backend, GraspResult, Region,
    Scene,
};
use crate::{Error, Result};

/// Which segments to grasp.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum SegmentChoice {
    /// Every non-zero id present (`--segments all`, the default with a segmentation map).
    #[default]
    All,
    /// These ids, in this order (`--segment K`, repeatable); each must be present.
    Ids(Vec<u32>),
}

/// One segment's grasps.
pub struct SegmentResult {
    pub id: u32,
    /// Points of the input cloud with this id.
    pub n_points: usize,
    /// Its single-mask run (`mask = labels == id`).
    pub result: GraspResult,
}

/// Every selected segment of a scene, in the order selected (ascending id for `All`).
pub struct SceneResult {
    pub segments: Vec<SegmentResult>,
    pub region: Region,
    /// Network forwards run (one per segment for `Local`, one for `Full`).
    pub forwards: usize,
    /// Stage → ms for the work shared by every segment (`Full`: subsampling and the network).
    pub shared_timings_ms: Vec<(String, f64)>,
}

/// The ids present in `labels` (0 excluded), ascending, with their point counts.
pub fn segment_ids(labels: &[u32]) -> Vec<(u32, usize)> {
    let mut counts = std::collections::BTreeMap::new();
    for &l in labels.iter().filter(|&&l| l != 0) {
        *counts.entry(l).or_insert(0usize) += 1;
    }
    counts.into_iter().collect()
}

fn list(ids: &[(u32, usize)]) -> String {
    ids.iter()
        .map(|(id, n)| format!("{id} ({n} points)"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The segments `choice` selects from `labels` (one per point of a `n_points` cloud), checked: the labels match
/// the cloud, the ids are present, and each selected segment holds at least the network's first sampling level
/// (`NPOINT0` points: fewer cannot give that level's samples on the object). `what` names the label input.
pub fn select_segments(
    labels: &[u32],
    n_points: usize,
    choice: &SegmentChoice,
    what: &str,
) -> Result<Vec<(u32, usize)>> {
    if labels.len() != n_points {
        return Err(Error::input(format!(
            "{what}: {} labels for a cloud of {n_points} points; give one id per point",
            labels.len()
        )));
    }
    let present = segment_ids(labels);
    if present.is_empty() {
        return Err(Error::input(format!(
            "{what}: every id is 0 (background); no object to grasp"
        )));
    }
    let selected: Vec<(u32, usize)> = match choice {
        SegmentChoice::All => present.clone(),
        SegmentChoice::Ids(ids) => {
            let mut out = Vec::new();
            for &id in ids {
                if out.iter().any(|&(k, _)| k == id) {
                    return Err(Error::input(format!("--segment {id} is given twice")));
                }
                match present.iter().find(|&&(k, _)| k == id) {
                    Some(&s) => out.push(s),
                    None => {
                        return Err(Error::input(format!(
                            "--segment {id}: {what} has no point with id {id}{}; the ids present are {}",
                            if id == 0 { " (0 is the background)" } else { "" },
                            list(&present)
                        )))
                    }
                }
            }
            out
        }
    };
    if let Some(&(id, n)) = selected.iter().find(|&&(_, n)| n < NPOINT0) {
        let big: Vec<(u32, usize)> = present
            .iter()
            .copied()
            .filter(|&(_, n)| n >= NPOINT0)
            .collect();
        return Err(Error::input(format!(
            "{what}: segment {id} has {n} points, fewer than the {NPOINT0} of the network's first sampling level; \
             {}",
            if big.is_empty() {
                "no segment is large enough (a closer view or a finer depth image gives more points)".to_string()
            } else {
                format!("pick large enough ones with --segment K: {}", list(&big))
            }
        )));
    }
    Ok(selected)
}

/// Grasps for the selected segments of a labelled scene (`labels` one id per point of `scene`; `scene.mask` is
/// not read). `seed`, `region` and `post` as `cloud::run`.
pub fn run_segments(
    scene: &Scene,
    labels: &[u32],
    choice: &SegmentChoice,
    backend: &Backend,
    seed: Option<u64>,
    region: Region,
    post: &PostOptions,
) -> Result<SceneResult> {
    let selected = select_segments(labels, scene.points.len() / 3, choice, "labels")?;
    let mask_of = |id: u32| -> Vec<bool> { labels.iter().map(|&l| l == id).collect() };
    let mut segments = Vec::with_capacity(selected.len());
    let mut shared = Vec::new();
    let forwards;
    match region {
        Region::Local => {
            for &(id, n_points) in &selected {
                let m = mask_of(id);
                let result = run_masked(scene, Some(&m), backend, seed, region, post)?;
                segments.push(SegmentResult {
                    id,
                    n_points,
                    result,
                });
            }
            forwards = selected.len();
        }
        Region::Full => {
            // The whole scene's network input does not depend on the mask: prepare and run it once.
            let t = Instant::now();
            let base = prepare_masked(&scene.points, None, seed, region)?;
            shared.push((
                "subsample+centre".to_string(),
                t.elapsed().as_secs_f64() * 1e3,
            ));
            let (net, _) = network(backend, &base.points, None, &mut shared)?;
            forwards = 1;
            for &(id, n_points) in &selected {
                let m = mask_of(id);
                let t = Instant::now();
                let geo = post
                    .geometric
                    .as_ref()
                    .map(|_| scene_geometry(&scene.points, Some(&m), base.mean));
                let t_geo = t.elapsed().as_secs_f64() * 1e3;
                let mut timings = Vec::new();
                let scores = match (backend, &geo, &post.geometric) {
                    (
                        Backend::Gpu {
                            ctx,
                            scorer: Some(scorer),
                            ..
                        },
                        Some(geo),
                        Some(go),
                    ) if post.collision => {
                        let t = Instant::now();
                        let s = score_on_gpu(ctx, scorer, &net, geo, go)?;
                        timings.push((
                            "grasp scoring (GPU: one submission)".to_string(),
                            t.elapsed().as_secs_f64() * 1e3,
                        ));
                        Some(s)
                    }
                    _ => None,
                };
                let mut prepared = base.clone();
                prepared.mask = Some(prepared.rows.iter().map(|&r| m[r]).collect());
                let result = rank_grasps(
                    scene,
                    Some(&m),
                    prepared,
                    net.clone(),
                    scores,
                    geo.as_ref(),
                    post,
                    t_geo,
                    timings,
                )?;
                segments.push(SegmentResult {
                    id,
                    n_points,
                    result,
                });
            }
        }
    }
    Ok(SceneResult {
        segments,
        region,
        forwards,
        shared_timings_ms: shared,
    })
}
