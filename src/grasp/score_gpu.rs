//! The geometric grasp checks on the GPU: `GraspScorer` holds the scene geometry on the device and records,
//! into the caller's `Stage` and with no readback, the candidate frames of every network grasp × variant
//! (`ops::grasp_candidates`) and their scoring (`ops::grasp_score`, `evaluate_frame` per candidate), so the
//! whole check can ride in the network's own submission. The scene is either set from the host (`set_scene`) or
//! built on the device in the same submission (`ops::cloud_geometry`, scored by `record_scene`). `download` brings
//! the per-candidate results back and `best_variants` picks each grasp's best variant exactly as
//! `postprocess::best_variant` does. `grasp_rank` records the rest of the post-processing on the GPU too
//! (`ops::grasp_rank`; reference `postprocess_scored`), so a frame reads back only its ranked grasps
//! (`unpack_ranked`).

use crate::geometry::grasp::{SceneGeometry, Terms};
use crate::geometry::plane::Plane;
use crate::gpu::{Context, Readback, Stage, Tensor};
use crate::grasp::postprocess::{
    combined_score, postprocess_ranked, Fallback, Fitted, GeoOptions, Kept, PostOptions, PostStats,
};
use crate::ops::build_grasps::GRASP_STRIDE;
use crate::ops::cloud_geometry::SceneTensors;
use crate::ops::grasp_candidates::{
    grasp_candidates, grasp_candidates_cpu, Variant, GRASP_CANDIDATES,
};
use crate::ops::grasp_rank::{
    capacity, grasp_rank as rank_op, unpack_rank, RankCode, RankInputs, RankOptions,
};
use crate::ops::grasp_score::{
    auto_wg, grasp_score, grasp_score_cpu, unpack_scores, CandidateScore, ScoreScene, GRASP_SCORE,
};
use crate::{Error, Result};

/// Least point capacity of the scene buffers (they grow by powers of two, never shrink).
const MIN_POINTS: usize = 1024;

/// What `GraspScorer::record` leaves on the GPU, candidate-major (grasp-major, then variant).
#[derive(Clone, Debug)]
pub struct ScoredTensors {
    /// [n, CAND_STRIDE] candidate frames (rotation, uncentred t, x_seed).
    pub candidates: Tensor,
    /// \[n\] u32 `Status`.
    pub status: Tensor,
    /// [n, SCORE_STRIDE] t (centred), width, x_min, x_max, antipodal, support, centroid, upright, contact_x.
    pub values: Tensor,
    pub n_grasps: usize,
    pub n_variants: usize,
}

/// Scene geometry on the device and the two kernels, for scoring grasps frame after frame.
pub struct GraspScorer {
    target: Tensor,
    normals: Tensor,
    obstacles: Tensor,
    n_target: usize,
    n_obst: usize,
    plane: Option<Plane>,
    centroid: [f32; 3],
}

fn points_buffer(ctx: &Context, cap: usize) -> Result<Tensor> {
    ctx.upload_f32(&vec![0.0; cap * 3], &[cap, 3])
}

/// Write `src` into the first rows of `t`: the kernel reads only the first n rows, so the padding never goes up.
fn write_rows(ctx: &Context, t: &Tensor, src: &[[f32; 3]]) -> Result<()> {
    if src.is_empty() {
        return Ok(());
    }
    let rows = Tensor {
        shape: [src.len(), 3].into(),
        ..t.clone()
    };
    ctx.write(&rows, src.as_flattened())
}

impl GraspScorer {
    /// Builds both pipelines and empty scene buffers.
    pub fn new(ctx: &Context) -> Result<GraspScorer> {
        ctx.kernel(&GRASP_CANDIDATES, "grasp_candidates", &[])?;
        ctx.kernel(&GRASP_SCORE, "grasp_score", &[("WG", auto_wg(ctx))])?;
        Ok(GraspScorer {
            target: points_buffer(ctx, MIN_POINTS)?,
            normals: points_buffer(ctx, MIN_POINTS)?,
            obstacles: points_buffer(ctx, MIN_POINTS)?,
            n_target: 0,
            n_obst: 0,
            plane: None,
            centroid: [0.0; 3],
        })
    }

    /// Write the scene (same frame as the grasps). The buffers grow only when a scene needs more points than any
    /// before it. Queue writes land before the next submission: set the scene before submitting the stage that
    /// `record`s with it.
    pub fn set_scene(&mut self, ctx: &Context, g: &SceneGeometry) -> Result<()> {
        if g.normals.len() != g.target.len() {
            return Err(Error::shape(
                "GraspScorer::set_scene",
                format!(
                    "{} normals for {} target points",
                    g.normals.len(),
                    g.target.len()
                ),
            ));
        }
        let grow = |t: &mut Tensor, n: usize| -> Result<()> {
            if t.shape[0] < n {
                *t = points_buffer(ctx, n.next_power_of_two())?;
            }
            Ok(())
        };
        grow(&mut self.target, g.target.len())?;
        grow(&mut self.normals, g.target.len())?;
        grow(&mut self.obstacles, g.obstacles.len())?;
        write_rows(ctx, &self.target, &g.target)?;
        write_rows(ctx, &self.normals, &g.normals)?;
        write_rows(ctx, &self.obstacles, &g.obstacles)?;
        self.n_target = g.target.len();
        self.n_obst = g.obstacles.len();
        self.plane = g.plane;
        self.centroid = g.centroid;
        Ok(())
    }

    /// Record candidates and scoring of the first `n_grasps` rows of `grasps` [≥ n_grasps, GRASP_STRIDE] (the
    /// network's grasp array, e.g. `GpuForward::grasps`) × `variants` into `st`; nothing is read back.
    pub fn record(
        &self,
        st: &mut Stage,
        grasps: &Tensor,
        n_grasps: usize,
        variants: &[Variant],
        o: &GeoOptions,
    ) -> Result<ScoredTensors> {
        let candidates = grasp_candidates(st, grasps, n_grasps, variants, &o.hand)?;
        let scene = ScoreScene {
            target: &self.target,
            normals: &self.normals,
            obstacles: &self.obstacles,
            n_target: self.n_target,
            n_obst: self.n_obst,
            plane: self.plane,
            centroid: self.centroid,
            header: None,
        };
        let (status, values) = grasp_score(st, &candidates, &scene, o)?;
        Ok(ScoredTensors {
            candidates,
            status,
            values,
            n_grasps,
            n_variants: variants.len(),
        })
    }

    /// `record` against a scene built on the device earlier in the same submission (`ops::cloud_geometry`): its
    /// counts and centroid are read from `scene.header` by the kernel, never by the host; no support plane (a
    /// reconstruction alone has none). The scene set with `set_scene` is neither used nor changed. A header whose
    /// status is not 0 still scores (against what was built): `SceneHeader::from_words` of a read-back header
    /// says why.
    pub fn record_scene(
        &self,
        st: &mut Stage,
        scene: &SceneTensors,
        grasps: &Tensor,
        n_grasps: usize,
        variants: &[Variant],
        o: &GeoOptions,
    ) -> Result<ScoredTensors> {
        let candidates = grasp_candidates(st, grasps, n_grasps, variants, &o.hand)?;
        let rows = scene.target.shape[0].min(scene.normals.shape[0]);
        let scene = ScoreScene {
            target: &scene.target,
            normals: &scene.normals,
            obstacles: &scene.obstacles,
            n_target: rows,
            n_obst: scene.obstacles.shape[0],
            plane: None,
            centroid: [0.0; 3],
            header: Some(&scene.header),
        };
        let (status, values) = grasp_score(st, &candidates, &scene, o)?;
        Ok(ScoredTensors {
            candidates,
            status,
            values,
            n_grasps,
            n_variants: variants.len(),
        })
    }

    /// The per-candidate results of a submitted `record` (three transfers of their own; waits for the GPU).
    pub fn download(ctx: &Context, s: &ScoredTensors) -> Result<Vec<CandidateScore>> {
        let cand = ctx.download_f32(&s.candidates)?;
        let status = ctx.download_u32(&s.status)?;
        let values = ctx.download_f32(&s.values)?;
        unpack_scores(&cand, &status, &values)
    }

    /// Record the copies of `record`'s results at the end of `st`, so they ride in its submission (the
    /// network's, when the scorer was recorded after it); `finish` maps them after the submit.
    pub fn read_back(st: &mut Stage, s: &ScoredTensors) -> ScoredReadback {
        ScoredReadback {
            candidates: st.read_back(&s.candidates),
            status: st.read_back(&s.status),
            values: st.read_back(&s.values),
        }
    }

    /// The per-candidate results of a `read_back` whose stage was submitted (waits for the GPU).
    pub fn finish(ctx: &Context, r: ScoredReadback) -> Result<Vec<CandidateScore>> {
        let cand: Vec<f32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(r.candidates)?);
        let status: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(r.status)?);
        let values: Vec<f32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(r.values)?);
        unpack_scores(&cand, &status, &values)
    }
}

/// `GraspScorer::read_back`'s copies, waiting for their stage's submission.
pub struct ScoredReadback {
    candidates: Readback,
    status: Readback,
    values: Readback,
}

/// CPU reference of `record` + `download`: the same candidates and results from the CPU functions.
pub fn score_cpu(
    grasps: &[f32],
    n_grasps: usize,
    variants: &[Variant],
    g: &SceneGeometry,
    o: &GeoOptions,
) -> Vec<CandidateScore> {
    grasp_score_cpu(
        &grasp_candidates_cpu(grasps, n_grasps, variants, &o.hand),
        g,
        o,
    )
}

/// Per grasp, the best-scoring variant that passed (`combined_score` with the grasp's confidence; ties keep the
/// earlier variant, so the network's own pose wins ties) as `postprocess::best_variant` returns it: (the fitted
/// grasp, its score). `scores` are `n_variants` per grasp, grasp-major, for the first rows of `grasps`; `view` is
/// the scene's (`SceneGeometry::view`).
pub fn best_variants(
    scores: &[CandidateScore],
    n_variants: usize,
    grasps: &[f32],
    view: Option<[f32; 3]>,
    o: &GeoOptions,
) -> Vec<Option<(Fitted, f32)>> {
    scores
        .chunks(n_variants.max(1))
        .enumerate()
        .map(|(i, vs)| {
            let conf = grasps[i * GRASP_STRIDE + 1];
            let mut best: Option<(Fitted, f32)> = None;
            for fit in vs.iter().filter_map(CandidateScore::evaluated) {
                let s = combined_score(conf, &fit, view, o);
                if best.as_ref().is_none_or(|b| s > b.1) {
                    best = Some((fit, s));
                }
            }
            best
        })
        .collect()
}

/// `postprocess::postprocess_geometry` from the GPU scorer's results (`download` of a `record` over the first
/// rows of `grasps` with `n_variants` variants each): the best variant per grasp by `best_variants`, then the
/// same mask pool, fallbacks, ranking, NMS and top-k. Rows past the scored ones count as failing every check.
/// `view` is the scored scene's `SceneGeometry::view`.
pub fn postprocess_scored(
    scores: &[CandidateScore],
    n_variants: usize,
    grasps: &[f32],
    view: Option<[f32; 3]>,
    sample_mask: Option<&[bool]>,
    o: &PostOptions,
    go: &GeoOptions,
) -> (Vec<Kept>, PostStats) {
    let best = best_variants(scores, n_variants, grasps, view, go);
    postprocess_ranked(grasps, sample_mask, o, go, |i| {
        best.get(i).copied().flatten()
    })
}

/// What `grasp_rank` leaves on the GPU: the ranked grasps and the counts, `ops::grasp_rank`'s layout
/// ([RANK_HEADER + capacity·RANK_STRIDE] u32; a few KiB at top-k 10). Read it back with `Stage::read_back` or
/// `Context::download_u32` and turn it into `Kept` with `unpack_ranked`.
#[derive(Clone, Debug)]
pub struct RankedTensors {
    pub out: Tensor,
    /// Most rows it holds (top-k, or every grasp row when top-k is 0).
    pub capacity: usize,
}

/// `postprocess_scored` on the GPU, recorded into `st` after the scorer's `record` (`scored`) with nothing read
/// back: the best variant per grasp, the mask pool, the threshold, the fallbacks, the stable sort, NMS and top-k of
/// the rows of `grasps` [rows, GRASP_STRIDE] (the array `scored` was recorded on; rows past the scored ones fail
/// every check). `sample_mask` is [rows] u32 (non-zero = on the target); `view` the scored scene's
/// `SceneGeometry::view`. `o.geometric` is not read: `go` stands for it, as in `postprocess_scored`.
pub fn grasp_rank(
    st: &mut Stage,
    grasps: &Tensor,
    scored: &ScoredTensors,
    sample_mask: Option<&Tensor>,
    view: Option<[f32; 3]>,
    o: &PostOptions,
    go: &GeoOptions,
) -> Result<RankedTensors> {
    let inp = RankInputs {
        grasps,
        candidates: &scored.candidates,
        status: &scored.status,
        values: &scored.values,
        n_scored: scored.n_grasps,
        n_variants: scored.n_variants,
        mask: sample_mask,
    };
    let ro = RankOptions {
        threshold: o.threshold,
        mask_filter: o.mask_filter,
        fallback: o.fallback,
        nms: o.nms,
        nms_dist: o.nms_dist,
        nms_angle_deg: o.nms_angle_deg,
        top_k: o.top_k,
        weights: [
            go.w_conf,
            go.w_antipodal,
            go.w_support,
            go.w_centroid,
            go.w_upright,
            go.w_level,
            go.w_narrow,
            go.w_view,
        ],
        max_opening: go.hand.max_opening,
        tcp_depth: go.hand.tcp_depth,
        view,
    };
    let out = rank_op(st, &inp, &ro)?;
    Ok(RankedTensors {
        out,
        capacity: capacity(grasps.numel() / GRASP_STRIDE, o.top_k),
    })
}

impl RankedTensors {
    /// Record the copy of the output at the end of `st` (a few KiB), so it rides in the stage's submission;
    /// `finish_ranked` maps it after the submit.
    pub fn read_back(&self, st: &mut Stage) -> Readback {
        st.read_back(&self.out)
    }
}

/// The grasps and counts of a `RankedTensors::read_back` whose stage was submitted (waits for the GPU).
pub fn finish_ranked(ctx: &Context, r: Readback) -> Result<(Vec<Kept>, PostStats)> {
    let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(r)?);
    unpack_ranked(&words)
}

/// The grasps and counts of a downloaded `grasp_rank` output (checked by `ops::grasp_rank::unpack_rank`), as
/// `postprocess_scored` returns them.
pub fn unpack_ranked(words: &[u32]) -> Result<(Vec<Kept>, PostStats)> {
    let (rows, c) = unpack_rank(words)?;
    let kept = rows
        .iter()
        .map(|r| {
            let unchecked = r.code == RankCode::Unchecked;
            let [antipodal, support, centroid, upright, level] = r.terms;
            Kept {
                index: r.index,
                pose: r.pose,
                width: r.width,
                score: r.score,
                confidence: r.confidence,
                contact: (!unchecked).then_some(r.contact),
                terms: (!unchecked).then_some(Terms {
                    antipodal,
                    support,
                    centroid,
                    upright,
                    level,
                }),
                fallback: match r.code {
                    RankCode::Passed => None,
                    RankCode::BelowThreshold => Some(Fallback::BelowThreshold),
                    RankCode::Unchecked => Some(Fallback::Unchecked),
                },
            }
        })
        .collect();
    let st = PostStats {
        candidates: c.candidates,
        after_threshold: c.after_threshold,
        after_mask: c.after_mask,
        after_collision: c.after_collision,
        after_nms: c.after_nms,
        kept: c.kept,
        geometric_ok: c.geometric_ok,
        none_above_threshold: c.none_above_threshold,
        none_collision_free: c.none_collision_free,
        fallback: c.fallback,
    };
    Ok((kept, st))
}
