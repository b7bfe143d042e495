//! `grasp::score_gpu::grasp_rank` (the `ops::grasp_rank` kernel) against its CPU reference
//! `score_gpu::postprocess_scored` on the same downloaded scores: the same grasps in the same order with the same
//! counts. Inputs are fresh random (seed printed) and every output is poisoned before the run (`test_context`).
//!
//! Two kinds of input: the real `GraspScorer` on random network-style grasps around a box standing on a plane
//! (realistic statuses and terms), and synthetic scorer outputs (random statuses, frames and terms uploaded as
//! `ScoredTensors`) that reach each branch: every check failing (unchecked fallback), nothing above the threshold
//! (below-threshold fallback), the fallback off, NMS off, top-k 0, duplicated grasps (NMS must suppress the copies,
//! ties in row order), a mask that excludes everything (the pool is every finite row), NaN / inf rows, row counts
//! that are no multiple of the workgroup, rows past the scored ones.
//!
//! Tolerance: the GPU's `pow` is a few ulps from Rust's `powf`, so scores are compared relatively within
//! `SCORE_TOL` (1e-5; measured differences are printed), the order only up to swaps among scores within that bound
//! of each other, and a best variant within it of the CPU's may stand for it. Everything else is copied or
//! computed in the CPU's operation order and compared exactly, but the contact (a fused multiply-add may round
//! differently: 1e-6 m). The NMS angle bound is exact by construction (`cos_bound`, checked here); a pair within
//! an ulp of the distance bound could still flip a decision where the adapter fuses a multiply-add (none in 80
//! repeated runs of these tests on lavapipe).

mod common;

use common::{random_rotation, test_context, Rng};
use tg_gpu::geometry::grasp::SceneGeometry;
use tg_gpu::geometry::plane::Plane;
use tg_gpu::gpu::{Context, Tensor};
use tg_gpu::grasp::postprocess::{combined_score, GeoOptions, Kept, PostOptions, PostStats};
use tg_gpu::grasp::score_gpu::{
    finish_ranked, grasp_rank, postprocess_scored, unpack_ranked, GraspScorer, ScoredTensors,
};
use tg_gpu::ops::build_grasps::GRASP_STRIDE;
use tg_gpu::ops::grasp_candidates::{variants_of, CAND_STRIDE};
use tg_gpu::ops::grasp_rank::{RANK_HEADER, RANK_STRIDE};
use tg_gpu::ops::grasp_score::{unpack_scores, CandidateScore, Status, SCORE_STRIDE};

const SCORE_TOL: f32 = 1e-5;
const CONTACT_TOL: f32 = 1e-6;

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn unit(v: [f32; 3]) -> [f32; 3] {
    let l = dot(v, v).sqrt();
    [v[0] / l, v[1] / l, v[2] / l]
}
fn rand_dir(rng: &mut Rng) -> [f32; 3] {
    unit([rng.normal(), rng.normal(), rng.normal()])
}
fn rot_f32(rng: &mut Rng) -> [f32; 9] {
    let r = random_rotation(rng);
    std::array::from_fn(|k| r[k / 3][k % 3] as f32)
}

fn mul(a: &[f32; 9], b: &[f32; 9]) -> [f32; 9] {
    std::array::from_fn(|k| (0..3).map(|j| a[k / 3 * 3 + j] * b[j * 3 + k % 3]).sum())
}
/// A rotation about a random axis by a normal angle of deviation `sigma` rad (Rodrigues).
fn small_rot(rng: &mut Rng, sigma: f32) -> [f32; 9] {
    let [x, y, z] = rand_dir(rng);
    let (s, c) = (sigma * rng.normal()).sin_cos();
    let t = 1.0 - c;
    [
        c + x * x * t,
        x * y * t - z * s,
        x * z * t + y * s,
        y * x * t + z * s,
        c + y * y * t,
        y * z * t - x * s,
        z * x * t - y * s,
        z * y * t + x * s,
        c + z * z * t,
    ]
}

/// A network grasp row (`build_grasps` layout) for the Panda from a contact, approach, closing direction.
fn grasp_row(
    tcp_depth: f32,
    c: [f32; 3],
    approach: [f32; 3],
    baseline: [f32; 3],
    w: f32,
    conf: f32,
) -> Vec<f32> {
    let a = unit(approach);
    let d = dot(baseline, a);
    let b = unit([
        baseline[0] - d * a[0],
        baseline[1] - d * a[1],
        baseline[2] - d * a[2],
    ]);
    let y = unit(cross(a, b));
    let mut row = vec![0f32; GRASP_STRIDE];
    row[1] = conf;
    row[2] = w;
    row[3] = w;
    row[4..7].copy_from_slice(&b);
    row[7..10].copy_from_slice(&a);
    row[10..13].copy_from_slice(&c);
    for r in 0..3 {
        row[16 + r * 4] = b[r];
        row[16 + r * 4 + 1] = y[r];
        row[16 + r * 4 + 2] = a[r];
        row[16 + r * 4 + 3] = c[r] - tcp_depth * a[r] + 0.5 * w * b[r];
    }
    row[28..32].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    row
}

/// A box (half sizes h, bottom on z = 0) on the plane z = 0: points of its five visible faces with normals.
fn box_scene(rng: &mut Rng, n_points: usize) -> (SceneGeometry, [f32; 3]) {
    let h = [
        rng.range(0.015, 0.025),
        rng.range(0.045, 0.06),
        rng.range(0.02, 0.04),
    ];
    let mut target = Vec::new();
    let mut normals = Vec::new();
    for _ in 0..n_points {
        let f = rng.below(5);
        let mut p = [
            rng.range(-h[0], h[0]),
            rng.range(-h[1], h[1]),
            rng.range(0.0, 2.0 * h[2]),
        ];
        let mut n = [0.0; 3];
        match f {
            0 | 1 => {
                p[0] = if f == 0 { h[0] } else { -h[0] };
                n[0] = 1.0;
            }
            2 | 3 => {
                p[1] = if f == 2 { h[1] } else { -h[1] };
                n[1] = 1.0;
            }
            _ => {
                p[2] = 2.0 * h[2];
                n[2] = 1.0;
            }
        }
        target.push(p);
        normals.push(n);
    }
    let mut centroid = [0f32; 3];
    for p in &target {
        for k in 0..3 {
            centroid[k] += p[k] / target.len() as f32;
        }
    }
    let mut obstacles = target.clone();
    for _ in 0..n_points / 8 {
        obstacles.push([
            rng.range(-0.2, 0.2),
            rng.range(-0.2, 0.2),
            rng.range(0.003, 0.008),
        ]);
    }
    let view = unit([rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 1.0]);
    (
        SceneGeometry {
            target,
            normals,
            obstacles,
            plane: Some(Plane {
                n: [0.0, 0.0, 1.0],
                d: 0.0,
            }),
            centroid,
            view: Some(view),
        },
        h,
    )
}

/// Network-style grasps around the box: from above across the narrow side (most pass), from above at random,
/// from the side low down (many collide), in empty space (no opening).
fn box_grasps(rng: &mut Rng, geo: &SceneGeometry, h: [f32; 3], n: usize, tcp: f32) -> Vec<f32> {
    let mut out = Vec::new();
    for i in 0..n {
        let conf = rng.range(0.05, 1.0);
        let w = rng.range(0.0, 0.085);
        let row = match i % 4 {
            0 => {
                let c = [-h[0], rng.range(-0.4, 0.4) * h[1], 2.0 * h[2]];
                let a = unit([0.05 * rng.normal(), 0.05 * rng.normal(), -1.0]);
                let w = 2.0 * h[0] + rng.range(-0.003, 0.003);
                grasp_row(tcp, c, a, [1.0, 0.05 * rng.normal(), 0.0], w, conf)
            }
            1 => {
                let c = geo.target[rng.below(geo.target.len())];
                let c = [c[0], c[1], c[2].max(1.5 * h[2])];
                let a = unit([0.35 * rng.normal(), 0.35 * rng.normal(), -1.0]);
                grasp_row(tcp, c, a, rand_dir(rng), w, conf)
            }
            2 => {
                let c = geo.target[rng.below(geo.target.len())];
                let c = [c[0], c[1], rng.range(0.0, 0.015)];
                let a = unit([-c[0], -c[1], 0.2 * rng.normal()]);
                grasp_row(tcp, c, a, rand_dir(rng), w, conf)
            }
            _ => {
                let d = rand_dir(rng);
                let c = [0.4 * d[0], 0.4 * d[1], 0.3 + 0.1 * d[2].abs()];
                grasp_row(tcp, c, rand_dir(rng), rand_dir(rng), w, conf)
            }
        };
        out.extend(row);
    }
    out
}

/// Synthetic scorer output: `rows` grasp rows, the first `n_scored` with `nv` candidates each.
struct Synthetic {
    grasps: Vec<f32>,
    cand: Vec<f32>,
    status: Vec<u32>,
    values: Vec<f32>,
    rows: usize,
    n_scored: usize,
    nv: usize,
}

/// Random rows and candidates. Poses lie within a few centimetres and most near one rotation so NMS has work;
/// `p_ok` is the chance a candidate passed; widths reach past the Panda's 0.08 m opening.
fn synthetic(rng: &mut Rng, rows: usize, n_scored: usize, nv: usize, p_ok: f32) -> Synthetic {
    let base = rot_f32(rng);
    let near_rot = |rng: &mut Rng| -> [f32; 9] {
        if rng.uniform() < 0.3 {
            rot_f32(rng)
        } else {
            mul(&base, &small_rot(rng, 0.3))
        }
    };
    let mut grasps = Vec::new();
    for _ in 0..rows {
        let mut g = vec![0f32; GRASP_STRIDE];
        g[1] = rng.uniform();
        g[2] = rng.range(-0.1, 0.1);
        g[3] = g[2].abs();
        for v in &mut g[4..16] {
            *v = rng.normal() * 0.05;
        }
        let r = near_rot(rng);
        for row in 0..3 {
            for col in 0..3 {
                g[16 + row * 4 + col] = r[row * 3 + col];
            }
            g[16 + row * 4 + 3] = rng.range(-0.02, 0.02);
        }
        g[28..32].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
        grasps.extend(g);
    }
    let nc = n_scored * nv;
    let mut cand = Vec::new();
    let mut status = Vec::new();
    let mut values = Vec::new();
    for _ in 0..nc {
        let r = near_rot(rng);
        cand.extend_from_slice(&r);
        cand.extend((0..4).map(|_| rng.range(-0.02, 0.02)));
        cand.extend([0.0; CAND_STRIDE - 13]);
        status.push(if rng.uniform() < p_ok {
            Status::Ok as u32
        } else {
            rng.below(3) as u32
        });
        let x_min = rng.range(-0.045, 0.0);
        let x_max = rng.range(0.0, 0.045);
        let mut v = vec![0f32; SCORE_STRIDE];
        for t in &mut v[..3] {
            *t = rng.range(-0.02, 0.02);
        }
        v[3] = x_max - x_min;
        v[4] = x_min;
        v[5] = x_max;
        for k in [6, 7, 8, 9, 11] {
            // Some terms at 0 reach weighted's floor.
            v[k] = if rng.uniform() < 0.05 {
                0.0
            } else {
                rng.uniform()
            };
        }
        v[10] = if rng.uniform() < 0.5 { x_min } else { x_max };
        values.extend(v);
    }
    Synthetic {
        grasps,
        cand,
        status,
        values,
        rows,
        n_scored,
        nv,
    }
}

impl Synthetic {
    /// Row `dst` becomes a copy of row `src`, candidates and scores included (both scored).
    fn duplicate(&mut self, src: usize, dst: usize) {
        let g: Vec<f32> = self.grasps[src * GRASP_STRIDE..(src + 1) * GRASP_STRIDE].to_vec();
        self.grasps[dst * GRASP_STRIDE..(dst + 1) * GRASP_STRIDE].copy_from_slice(&g);
        for v in 0..self.nv {
            let (a, b) = (src * self.nv + v, dst * self.nv + v);
            let c: Vec<f32> = self.cand[a * CAND_STRIDE..(a + 1) * CAND_STRIDE].to_vec();
            self.cand[b * CAND_STRIDE..(b + 1) * CAND_STRIDE].copy_from_slice(&c);
            self.status[b] = self.status[a];
            let s: Vec<f32> = self.values[a * SCORE_STRIDE..(a + 1) * SCORE_STRIDE].to_vec();
            self.values[b * SCORE_STRIDE..(b + 1) * SCORE_STRIDE].copy_from_slice(&s);
        }
    }
    fn scores(&self) -> Vec<CandidateScore> {
        unpack_scores(&self.cand, &self.status, &self.values).unwrap()
    }
}

/// The GPU ranking of `grasps` with `scored` (recorded earlier) in a stage of its own, downloaded; also the bytes.
fn run_gpu(
    ctx: &Context,
    grasps: &Tensor,
    scored: &ScoredTensors,
    mask: Option<&[bool]>,
    view: Option<[f32; 3]>,
    o: &PostOptions,
    go: &GeoOptions,
) -> (Vec<Kept>, PostStats, usize) {
    let mask_t = mask.map(|m| {
        let m: Vec<u32> = m.iter().map(|&b| b as u32).collect();
        ctx.upload_u32(&m, &[m.len()]).unwrap()
    });
    let mut st = ctx.stage("grasp_rank test");
    let r = grasp_rank(&mut st, grasps, scored, mask_t.as_ref(), view, o, go).unwrap();
    st.submit().unwrap();
    let words = ctx.download_u32(&r.out).unwrap();
    assert_eq!(words.len(), RANK_HEADER + r.capacity * RANK_STRIDE);
    let (k, s) = unpack_ranked(&words).unwrap();
    (k, s, words.len() * 4)
}

/// The GPU ranking of a synthetic scorer output against `postprocess_scored` on it; the CPU's result (for the
/// branch checks) and the largest relative score difference.
fn run_synthetic(
    ctx: &Context,
    s: &Synthetic,
    mask: Option<&[bool]>,
    view: Option<[f32; 3]>,
    o: &PostOptions,
    go: &GeoOptions,
) -> ((Vec<Kept>, PostStats), f32) {
    let grasps = ctx.upload_f32(&s.grasps, &[s.rows, GRASP_STRIDE]).unwrap();
    let scored = upload_scored(ctx, s);
    let (gk, gs, _) = run_gpu(ctx, &grasps, &scored, mask, view, o, go);
    let scores = s.scores();
    let cpu = postprocess_scored(&scores, s.nv, &s.grasps, view, mask, o, go);
    let worst = compare(&(gk, gs), &cpu, &scores, s.nv, &s.grasps, view, go);
    (cpu, worst)
}

/// A synthetic scorer output on the device (at least one candidate row, so that no buffer is empty).
fn upload_scored(ctx: &Context, s: &Synthetic) -> ScoredTensors {
    let nc = (s.n_scored * s.nv).max(1);
    let pad = |v: &[f32], w: usize| {
        let mut v = v.to_vec();
        v.resize(nc * w, 0.0);
        v
    };
    let mut status = s.status.clone();
    status.resize(nc, 0);
    ScoredTensors {
        candidates: ctx
            .upload_f32(&pad(&s.cand, CAND_STRIDE), &[nc, CAND_STRIDE])
            .unwrap(),
        status: ctx.upload_u32(&status, &[nc]).unwrap(),
        values: ctx
            .upload_f32(&pad(&s.values, SCORE_STRIDE), &[nc, SCORE_STRIDE])
            .unwrap(),
        n_grasps: s.n_scored,
        n_variants: s.nv,
    }
}

/// |a − b| relative to the larger magnitude.
fn rel(a: f32, b: f32) -> f32 {
    (a - b).abs() / a.abs().max(b.abs()).max(f32::MIN_POSITIVE)
}

/// Whether a Kept of the GPU equals the CPU's, up to the tolerances; a different best variant passes when the
/// GPU's pose is another passing variant of the same grasp whose CPU score is within SCORE_TOL of the best.
fn same_kept(
    g: &Kept,
    c: &Kept,
    scores: &[CandidateScore],
    nv: usize,
    grasps: &[f32],
    view: Option<[f32; 3]>,
    go: &GeoOptions,
) -> Result<(), String> {
    if g.index != c.index || g.fallback != c.fallback || g.confidence != c.confidence {
        return Err(format!("{g:?}\n vs {c:?}"));
    }
    if rel(g.score, c.score) > SCORE_TOL {
        return Err(format!("score {} vs {}", g.score, c.score));
    }
    if g.pose != c.pose {
        // Another variant of a near tie?
        let conf = grasps[c.index * GRASP_STRIDE + 1];
        let alt = scores[c.index * nv..(c.index + 1) * nv]
            .iter()
            .filter_map(CandidateScore::evaluated)
            .find(|f| {
                let r = &f.frame.r;
                let t = &f.frame.t;
                let p = [
                    r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2],
                ];
                p[..] == g.pose[..12]
            });
        match alt {
            Some(f) if rel(combined_score(conf, &f, view, go), c.score) <= SCORE_TOL => {
                return Ok(())
            }
            _ => return Err(format!("pose {:?} vs {:?}", g.pose, c.pose)),
        }
    }
    if g.width != c.width || g.terms != c.terms {
        return Err(format!("width/terms {g:?}\n vs {c:?}"));
    }
    match (g.contact, c.contact) {
        (None, None) => {}
        (Some(a), Some(b)) if (0..3).all(|k| (a[k] - b[k]).abs() <= CONTACT_TOL) => {}
        _ => return Err(format!("contact {:?} vs {:?}", g.contact, c.contact)),
    }
    Ok(())
}

/// The GPU's list against the CPU's: same counts, same length, the same grasps position by position except that
/// runs of CPU scores within SCORE_TOL of each other (same fallback kind) may come in any order.
fn compare(
    gpu: &(Vec<Kept>, PostStats),
    cpu: &(Vec<Kept>, PostStats),
    scores: &[CandidateScore],
    nv: usize,
    grasps: &[f32],
    view: Option<[f32; 3]>,
    go: &GeoOptions,
) -> f32 {
    assert_eq!(
        format!("{:?}", gpu.1),
        format!("{:?}", cpu.1),
        "stats differ"
    );
    let (g, c) = (&gpu.0, &cpu.0);
    assert_eq!(g.len(), c.len(), "list lengths");
    // Exact ties (the GPU's own scores bit for bit equal, e.g. duplicated rows) keep row order: the sort is stable.
    for w in g.windows(2) {
        if w[0].fallback == w[1].fallback && w[0].score.to_bits() == w[1].score.to_bits() {
            assert!(
                w[0].index < w[1].index,
                "tie out of row order: {} before {}",
                w[0].index,
                w[1].index
            );
        }
    }
    let mut worst = 0f32;
    let mut start = 0;
    while start < c.len() {
        let mut end = start + 1;
        while end < c.len()
            && c[end].fallback == c[start].fallback
            && rel(c[end].score, c[end - 1].score) <= SCORE_TOL
        {
            end += 1;
        }
        for gk in &g[start..end] {
            let ck = c[start..end]
                .iter()
                .find(|ck| ck.index == gk.index)
                .unwrap_or_else(|| {
                    panic!(
                        "GPU grasp {} at {start}..{end} is not among the CPU's there: {:?}",
                        gk.index,
                        &c[start..end]
                    )
                });
            if let Err(e) = same_kept(gk, ck, scores, nv, grasps, view, go) {
                panic!("grasp {}: {e}", gk.index);
            }
            worst = worst.max(rel(gk.score, ck.score));
        }
        start = end;
    }
    worst
}

#[test]
fn matches_cpu_on_a_box_scene_with_the_real_scorer() {
    let ctx = test_context();
    let mut rng = Rng::fresh("grasp_rank box scene");
    let go = GeoOptions::default();
    let variants = variants_of(&go);
    let (geo, h) = box_scene(&mut rng, 1500);
    let n = 203;
    let mut grasps = box_grasps(&mut rng, &geo, h, n, go.hand.tcp_depth);
    // Two rows past the scored ones, one NaN row among the scored.
    grasps.extend(vec![0.5f32; 2 * GRASP_STRIDE]);
    grasps[7 * GRASP_STRIDE + 20] = f32::NAN;
    let rows = n + 2;
    let mask: Vec<bool> = (0..rows).map(|_| rng.uniform() < 0.8).collect();
    let gt = ctx.upload_f32(&grasps, &[rows, GRASP_STRIDE]).unwrap();
    let mut scorer = GraspScorer::new(&ctx).unwrap();
    scorer.set_scene(&ctx, &geo).unwrap();
    let mut worst = 0f32;
    for (o, m) in [
        (PostOptions::default(), None),
        (
            PostOptions {
                threshold: Some(0.3),
                top_k: 0,
                ..PostOptions::default()
            },
            Some(&mask[..]),
        ),
        (
            PostOptions {
                threshold: None,
                top_k: 25,
                nms_dist: 0.03,
                ..PostOptions::default()
            },
            Some(&mask[..]),
        ),
    ] {
        // Scorer, ranking and the readback in one stage, as a frame records them.
        let mask_t = m.map(|m| {
            let m: Vec<u32> = m.iter().map(|&b| b as u32).collect();
            ctx.upload_u32(&m, &[m.len()]).unwrap()
        });
        let frame = || {
            let mut st = ctx.stage("grasp_rank box");
            let scored = scorer.record(&mut st, &gt, n, &variants, &go).unwrap();
            let r = grasp_rank(&mut st, &gt, &scored, mask_t.as_ref(), geo.view, &o, &go).unwrap();
            let rb = st.read_back(&r.out);
            // The same buffer through the convenience pair.
            let rb2 = r.read_back(&mut st);
            st.submit().unwrap();
            let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb).unwrap());
            let again = finish_ranked(&ctx, rb2).unwrap();
            assert_eq!(
                format!("{again:?}"),
                format!("{:?}", unpack_ranked(&words).unwrap())
            );
            (scored, words)
        };
        let (_, first) = frame();
        let allocs = ctx.pool_allocations();
        let (scored, words) = frame();
        assert_eq!(ctx.pool_allocations(), allocs, "a repeated frame allocated");
        assert_eq!(first, words, "the same frame twice gave different rankings");
        let bytes = words.len() * 4;
        let (gk, gs) = unpack_ranked(&words).unwrap();
        let scores = GraspScorer::download(&ctx, &scored).unwrap();
        let cpu = postprocess_scored(&scores, variants.len(), &grasps, geo.view, m, &o, &go);
        assert!(
            cpu.1.geometric_ok > 10 && cpu.1.after_nms < cpu.1.geometric_ok,
            "the scene should pass some grasps and NMS some of them: {:?}",
            cpu.1
        );
        worst = worst.max(compare(
            &(gk, gs),
            &cpu,
            &scores,
            variants.len(),
            &grasps,
            geo.view,
            &go,
        ));
        println!(
            "{:?}: {} kept, {bytes} bytes read back",
            o.top_k, cpu.1.kept
        );
    }
    println!("largest relative score difference {worst:e}");
}

#[test]
fn synthetic_branches_match_cpu() {
    use tg_gpu::grasp::postprocess::Fallback;
    let ctx = test_context();
    let mut rng = Rng::fresh("grasp_rank synthetic");
    let go = GeoOptions::default();
    let view = Some(rand_dir(&mut rng));
    let d = PostOptions::default();
    let mut worst = 0f32;
    // 300 rows (no multiple of the workgroup), the last 10 unscored.
    let mut s = synthetic(&mut rng, 300, 290, 3, 0.4);
    // NaN / inf rows.
    s.grasps[5 * GRASP_STRIDE + 3] = f32::NAN;
    s.grasps[11 * GRASP_STRIDE + 17] = f32::INFINITY;
    s.grasps[12 * GRASP_STRIDE + 1] = f32::NAN;
    // Duplicates: the copies tie exactly and sit on each other.
    let pairs = [(20, 21), (20, 150), (40, 41), (60, 289)];
    for (a, b) in pairs {
        s.duplicate(a, b);
    }
    let mask: Vec<bool> = (0..s.rows).map(|_| rng.uniform() < 0.7).collect();
    let nothing = vec![false; s.rows];
    let all = PostOptions {
        threshold: None,
        top_k: 0,
        ..d.clone()
    };
    type Case<'a> = (&'a str, PostOptions, Option<&'a [bool]>, Option<[f32; 3]>);
    let cases: Vec<Case> = vec![
        ("default", d.clone(), Some(&mask), view),
        (
            "top_k 0, no view",
            PostOptions {
                top_k: 0,
                ..d.clone()
            },
            None,
            None,
        ),
        (
            "nms off",
            PostOptions {
                nms: false,
                top_k: 0,
                ..d.clone()
            },
            Some(&mask),
            view,
        ),
        ("no threshold", all.clone(), Some(&mask), view),
        (
            "fallback off",
            PostOptions {
                fallback: false,
                threshold: Some(0.6),
                top_k: 0,
                ..d.clone()
            },
            Some(&mask),
            view,
        ),
        ("mask excludes all", all.clone(), Some(&nothing), view),
        (
            "mask filter off",
            PostOptions {
                mask_filter: false,
                ..all.clone()
            },
            Some(&mask),
            view,
        ),
        (
            "wide nms",
            PostOptions {
                nms_dist: 0.03,
                nms_angle_deg: 40.0,
                ..all.clone()
            },
            None,
            view,
        ),
    ];
    for (name, o, m, v) in &cases {
        let ((kept, st), w) = run_synthetic(&ctx, &s, *m, *v, o, &go);
        println!("{name}: {st:?}");
        worst = worst.max(w);
        assert!(!kept.is_empty(), "{name}");
        for k in &kept {
            assert!(
                ![5, 11, 12].contains(&k.index),
                "{name}: a non-finite row came back"
            );
        }
        if o.nms {
            for (a, b) in pairs {
                let has = |i| kept.iter().any(|k| k.index == i);
                assert!(
                    !(has(a) && has(b)),
                    "{name}: duplicates {a} and {b} both kept"
                );
            }
        }
    }
    let ((_, st), _) = run_synthetic(&ctx, &s, Some(&nothing), view, &all, &go);
    assert_eq!(st.after_mask, 0);
    assert!(
        st.geometric_ok > 0,
        "the empty mask's pool is every finite row"
    );
    let ((k, st), _) = run_synthetic(&ctx, &s, None, view, &all, &go);
    assert!(
        st.after_nms < st.geometric_ok,
        "NMS suppressed nothing: {st:?}"
    );
    assert!(k.iter().all(|k| k.fallback.is_none()));

    // Nothing above the threshold: the checked grasps below it, flagged.
    let o = PostOptions {
        threshold: Some(1.5),
        top_k: 0,
        ..d.clone()
    };
    let ((k, st), w) = run_synthetic(&ctx, &s, Some(&mask), view, &o, &go);
    worst = worst.max(w);
    assert!(st.none_above_threshold && !st.none_collision_free && !k.is_empty());
    assert!(k
        .iter()
        .all(|k| k.fallback == Some(Fallback::BelowThreshold)));
    let o = PostOptions {
        fallback: false,
        ..o
    };
    let ((k, _), _) = run_synthetic(&ctx, &s, Some(&mask), view, &o, &go);
    assert!(k.is_empty());

    // Every check failed: the network's grasps by confidence, the too-wide ones dropped.
    let mut f = synthetic(&mut rng, 257, 257, 2, 0.0);
    f.duplicate(3, 4);
    for (name, o) in [("unchecked", d.clone()), ("unchecked all", all.clone())] {
        let ((k, st), _) = run_synthetic(&ctx, &f, Some(&mask[..257]), view, &o, &go);
        assert!(st.none_collision_free && !k.is_empty(), "{name}");
        assert!(k
            .iter()
            .all(|k| k.fallback == Some(Fallback::Unchecked) && k.width <= 0.08));
        assert!(k.iter().all(|k| k.contact.is_none() && k.terms.is_none()));
    }
    let ((k, _), _) = run_synthetic(
        &ctx,
        &f,
        None,
        view,
        &PostOptions {
            fallback: false,
            ..d.clone()
        },
        &go,
    );
    assert!(k.is_empty());

    // One row; no row scored; other weights (zero ones and a fractional one).
    let go2 = GeoOptions {
        w_conf: 0.0,
        w_view: 0.0,
        w_narrow: 1.5,
        w_support: 0.3,
        ..go.clone()
    };
    for (rows, scored, nv) in [(1, 1, 1), (70, 0, 3), (513, 500, 9)] {
        let s = synthetic(&mut rng, rows, scored, nv, 0.5);
        for g in [&go, &go2] {
            let (_, w) = run_synthetic(&ctx, &s, None, view, &all, g);
            worst = worst.max(w);
        }
    }
    println!("largest relative score difference {worst:e}");
}

#[test]
fn bad_outputs_are_refused() {
    let ctx = test_context();
    let mut rng = Rng::fresh("grasp_rank unpack");
    let s = synthetic(&mut rng, 40, 40, 2, 0.5);
    let grasps = ctx.upload_f32(&s.grasps, &[s.rows, GRASP_STRIDE]).unwrap();
    let scored = upload_scored(&ctx, &s);
    let o = PostOptions::default();
    let go = GeoOptions::default();
    let mut st = ctx.stage("grasp_rank unpack");
    let r = grasp_rank(&mut st, &grasps, &scored, None, None, &o, &go).unwrap();
    st.submit().unwrap();
    let words = ctx.download_u32(&r.out).unwrap();
    assert!(unpack_ranked(&words).is_ok());
    // A poisoned (never written) buffer, a short one, a row count past the capacity, a bad code, an index past
    // the grasps, counts that disagree.
    assert!(unpack_ranked(&vec![u32::MAX; words.len()]).is_err());
    assert!(unpack_ranked(&words[..RANK_HEADER - 1]).is_err());
    assert!(unpack_ranked(&words[..RANK_HEADER + RANK_STRIDE]).is_err());
    let mut w = words.clone();
    w[0] = w[11] + 1;
    assert!(unpack_ranked(&w).is_err());
    let mut w = words.clone();
    w[RANK_HEADER + 1] = 3;
    assert!(unpack_ranked(&w).is_err());
    let mut w = words.clone();
    w[RANK_HEADER] = 40;
    assert!(unpack_ranked(&w).is_err());
    let mut w = words.clone();
    w[10] += 1;
    assert!(unpack_ranked(&w).is_err());
    // Wrong inputs: a mask shorter than the rows, scorer outputs shorter than n_grasps × n_variants.
    let short = ctx.upload_u32(&[1; 10], &[10]).unwrap();
    let mut st = ctx.stage("grasp_rank errors");
    let e = grasp_rank(&mut st, &grasps, &scored, Some(&short), None, &o, &go).unwrap_err();
    assert!(e.to_string().contains("sample mask"), "{e}");
    let bad = ScoredTensors {
        n_variants: 3,
        ..scored.clone()
    };
    let e = grasp_rank(&mut st, &grasps, &bad, None, None, &o, &go).unwrap_err();
    assert!(e.to_string().contains("candidates"), "{e}");
}

/// The time of the GPU tail against the CPU path it replaces (download of every candidate + `postprocess_scored`)
/// at full size (2048 rows × 9 variants), printed, not asserted.
#[test]
fn full_size_timing() {
    let ctx = test_context();
    let mut rng = Rng::fresh("grasp_rank timing");
    let s = synthetic(&mut rng, 2048, 2048, 9, 0.3);
    let grasps = ctx.upload_f32(&s.grasps, &[s.rows, GRASP_STRIDE]).unwrap();
    let scored = upload_scored(&ctx, &s);
    let o = PostOptions::default();
    let go = GeoOptions::default();
    let view = Some(rand_dir(&mut rng));
    let gpu = || {
        let t = std::time::Instant::now();
        let mut st = ctx.stage("grasp_rank timing");
        let r = grasp_rank(&mut st, &grasps, &scored, None, view, &o, &go).unwrap();
        let rb = st.read_back(&r.out);
        st.submit().unwrap();
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb).unwrap());
        let out = unpack_ranked(&words).unwrap();
        (t.elapsed().as_secs_f64(), out, words.len() * 4)
    };
    let cpu = || {
        let t = std::time::Instant::now();
        let scores = GraspScorer::download(&ctx, &scored).unwrap();
        let out = postprocess_scored(&scores, s.nv, &s.grasps, view, None, &o, &go);
        (t.elapsed().as_secs_f64(), out, scores)
    };
    let _ = gpu();
    let _ = cpu();
    let (tg, g, bytes) = gpu();
    let (tc, c, scores) = cpu();
    for o in [
        o.clone(),
        PostOptions {
            nms: false,
            ..o.clone()
        },
    ] {
        if !ctx.has_timestamps() {
            break;
        }
        let mut st = ctx.stage_profiled("grasp_rank profile", 64);
        grasp_rank(&mut st, &grasps, &scored, None, view, &o, &go).unwrap();
        let mut per: Vec<(String, f64)> = Vec::new();
        for (k, ms) in st.submit_profiled().unwrap() {
            match per.iter_mut().find(|(n, _)| *n == k) {
                Some(e) => e.1 += ms,
                None => per.push((k, ms)),
            }
        }
        println!("NMS {}: per kernel (ms): {per:?}", o.nms);
    }
    let before = scored.candidates.bytes() + scored.status.bytes() + scored.values.bytes();
    compare(&g, &c, &scores, s.nv, &s.grasps, view, &go);
    println!(
        "{}: GPU tail + readback {:.1} ms ({bytes} B read back); CPU download + postprocess_scored {:.1} ms ({before} B read back)",
        ctx.describe(),
        tg * 1e3,
        tc * 1e3
    );
}

/// `cos_bound` is the exact edge of the CPU's angle test: the bound passes it and the next f32 cosine below
/// fails it (no device needed).
#[test]
fn cos_bound_is_the_cpu_angle_edge() {
    use tg_gpu::ops::grasp_rank::cos_bound;
    let within = |c: f32, a: f32| c.acos().to_degrees() < a;
    let below = |c: f32| {
        f32::from_bits(if c > 0.0 {
            c.to_bits() - 1
        } else {
            c.to_bits() + 1
        })
    };
    let mut rng = Rng::fresh("cos_bound");
    let mut angles = vec![1e-3, 0.5, 20.0, 45.0, 90.0, 135.0, 179.9];
    angles.extend((0..50).map(|_| rng.range(0.01, 179.0)));
    for a in angles {
        let c = cos_bound(a);
        assert!(within(c, a) && !within(below(c), a), "{a}° -> {c}");
    }
    assert_eq!(cos_bound(0.0), 2.0, "nothing is within 0°");
    assert_eq!(cos_bound(-5.0), 2.0);
    assert_eq!(cos_bound(181.0), -1.0, "everything is within 181°");
}
