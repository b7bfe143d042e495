//! `ops::cloud_geometry` against its CPU reference `SceneGeometry::with_neighbours(points, None, neighbours)` on
//! fresh random clouds, and `GraspScorer::record_scene` (the scene's counts and centroid read on the device)
//! against `GraspScorer::set_scene` of the CPU's scene.
//!
//! The clouds: dense surface patches (planes and spheres, several points per 2 mm voxel, so `drop_sparse`
//! keeps most), isolated points (dropped), exact duplicates, NaN / ±∞ rows, with and without neighbours, sizes that
//! are not multiples of the workgroup; a few hundred points and the reconstruction's 16384.
//!
//! Exact: target and obstacles (the same points in the same order: every decision is a comparison of the same f32
//! quantities on both sides), the counts and the status. Bounded:
//! - the centroid, a sum of n terms p/n in another order: each side's error is at most (its additions)·u·Σ|p/n|
//!   (u = 2⁻²⁴), the CPU's n − 1 in sequence, the GPU's n/64 per thread + 6 tree levels, plus ≤ 3u|p/n| per term
//!   for a division a GPU may round to 2.5 ulp: |Δ| ≤ (n + n/64 + 10)·u·mean|p| per axis;
//! - the normals (f32 about the query point on the GPU, f64 about the centroid on the CPU, up to sign): zero on
//!   both sides or unit on both; where the neighbourhood's scatter M (f64, here) has a relative gap
//!   (λ₂ − λ₁)/tr ≥ 0.05 and 40 power steps converge to ρ⁴⁰ ≤ 1e-4 (ρ = (tr − λ₂)/(tr − λ₁)), the angle
//!   between them is at most (k + 3)·u/gap + 2ρ⁴⁰ + 4u for k neighbours: M's f32 error is ≲ (k + 3)·u·tr (sums
//!   of k products about a query point within 6 mm), which moves the least eigenvector by ≤ that / (λ₂ − λ₁);
//!   each side's 40-step iterate is within ρ⁴⁰ of the eigenvector; the f32 normalisation adds a few u. At least
//!   half of the target's points must be so conditioned, so the check cannot pass vacuously.

mod common;

use common::{test_context, Rng};
use tg_gpu::geometry::cloud::voxel_downsample;
use tg_gpu::geometry::grasp::{SceneGeometry, NORMAL_RADIUS, OBSTACLE_VOXEL, TARGET_VOXEL};
use tg_gpu::gpu::{Context, Tensor};
use tg_gpu::grasp::postprocess::GeoOptions;
use tg_gpu::grasp::score_gpu::GraspScorer;
use tg_gpu::ops::build_grasps::GRASP_STRIDE;
use tg_gpu::ops::cloud_geometry::{
    cloud_geometry, cloud_geometry_cpu, download_scene, SceneHeader, HEADER_LEN,
};
use tg_gpu::ops::grasp_candidates::variants_of;
use tg_gpu::ops::grasp_score::Status;

const U: f64 = 1.0 / (1u64 << 24) as f64;

fn unit(v: [f32; 3]) -> [f32; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / l, v[1] / l, v[2] / l]
}
fn rand_dir(rng: &mut Rng) -> [f32; 3] {
    unit([rng.normal(), rng.normal(), rng.normal()])
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// A surface patch: centre, two in-plane axes, half size, whether it is a sphere (of that radius) instead.
type Patch = ([f32; 3], [f32; 3], [f32; 3], f32, bool);

/// A random cloud of `n` rows: 80 % on a few surface patches (planar squares and spheres, sized for about one
/// point per mm², 0.2 mm noise), the rest isolated points in a 40 cm box, exact duplicates of earlier rows and non-finite rows.
fn cloud(rng: &mut Rng, n: usize) -> Vec<f32> {
    let patches = 2 + rng.below(3);
    let mut pts: Vec<[f32; 3]> = Vec::with_capacity(n);
    let n_surf = n * 4 / 5;
    // About one point per mm² of patch: several per 2 mm voxel, tens per 6 mm neighbourhood.
    let half = (0.5e-3 * ((n_surf / patches) as f32).sqrt()).clamp(0.004, 0.05);
    let centres: Vec<Patch> = (0..patches)
        .map(|_| {
            let c = [
                rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
            ];
            let nrm = rand_dir(rng);
            let a = unit(cross(nrm, rand_dir(rng)));
            let b = cross(nrm, a);
            (c, a, b, half * rng.range(0.7, 1.0), rng.uniform() < 0.3)
        })
        .collect();
    for k in 0..n_surf {
        let (c, a, b, h, sphere) = centres[k % patches];
        let p = if sphere {
            let d = rand_dir(rng);
            [c[0] + h * d[0], c[1] + h * d[1], c[2] + h * d[2]]
        } else {
            let (u, v) = (rng.range(-h, h), rng.range(-h, h));
            [
                c[0] + u * a[0] + v * b[0],
                c[1] + u * a[1] + v * b[1],
                c[2] + u * a[2] + v * b[2],
            ]
        };
        let e = 0.0002;
        pts.push([
            p[0] + e * rng.normal(),
            p[1] + e * rng.normal(),
            p[2] + e * rng.normal(),
        ]);
    }
    while pts.len() < n {
        let r = rng.uniform();
        if r < 0.5 {
            pts.push([
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
            ]);
        } else if r < 0.8 && !pts.is_empty() {
            let q = pts[rng.below(pts.len())];
            pts.push(q);
        } else {
            let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][rng.below(3)];
            let mut q = [rng.range(-0.1, 0.1), 0.0, rng.range(-0.1, 0.1)];
            q[rng.below(3)] = bad;
            pts.push(q);
        }
    }
    // Shuffle so that duplicates, bad rows and patches interleave (Fisher–Yates).
    for i in (1..pts.len()).rev() {
        pts.swap(i, rng.below(i + 1));
    }
    pts.into_iter().flatten().collect()
}

fn upload(ctx: &Context, v: &[f32]) -> Tensor {
    ctx.upload_f32(v, &[v.len() / 3, 3]).unwrap()
}

/// Eigenvalues (ascending) of a symmetric 3×3 (f64, the trigonometric closed form).
fn eig3(m: [[f64; 3]; 3]) -> [f64; 3] {
    let p1 = m[0][1].powi(2) + m[0][2].powi(2) + m[1][2].powi(2);
    let q = (m[0][0] + m[1][1] + m[2][2]) / 3.0;
    let p2 = (m[0][0] - q).powi(2) + (m[1][1] - q).powi(2) + (m[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if p == 0.0 {
        return [q; 3];
    }
    let b: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            (0..3)
                .map(|j| (m[i][j] - if i == j { q } else { 0.0 }) / p)
                .collect()
        })
        .collect();
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    let l3 = q + 2.0 * p * phi.cos();
    let l1 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    [l1, 3.0 * q - l1 - l3, l3]
}

/// (checked normals, well-conditioned ones) after asserting the normals' bound (module doc).
fn check_normals(label: &str, cpu: &SceneGeometry, gpu: &SceneGeometry) -> (usize, usize) {
    let r2 = NORMAL_RADIUS * NORMAL_RADIUS;
    let t = &cpu.target;
    let mut conditioned = 0;
    let mut worst = 0f64;
    for (i, (nc, ng)) in cpu.normals.iter().zip(&gpu.normals).enumerate() {
        let zero = |v: &[f32; 3]| v.iter().all(|&x| x == 0.0);
        let len = |v: &[f32; 3]| ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) as f64).sqrt();
        assert!(
            ng.iter().all(|x| x.is_finite()),
            "{label}: normal {i} {ng:?} not finite"
        );
        assert_eq!(
            zero(nc),
            zero(ng),
            "{label}: normal {i}: cpu {nc:?}, gpu {ng:?}"
        );
        if zero(nc) {
            continue;
        }
        assert!((len(ng) - 1.0).abs() < 1e-5, "{label}: normal {i} {ng:?}");
        // The neighbourhood's scatter, in f64.
        let p = t[i];
        let nb: Vec<[f64; 3]> = t
            .iter()
            .filter(|q| {
                let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2
            })
            .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64])
            .collect();
        let k = nb.len() as f64;
        let c: Vec<f64> = (0..3)
            .map(|a| nb.iter().map(|q| q[a]).sum::<f64>() / k)
            .collect();
        let mut m = [[0f64; 3]; 3];
        for q in &nb {
            for a in 0..3 {
                for b in 0..3 {
                    m[a][b] += (q[a] - c[a]) * (q[b] - c[b]);
                }
            }
        }
        let [l1, l2, _] = eig3(m);
        let tr = m[0][0] + m[1][1] + m[2][2];
        let rho = (tr - l2) / (tr - l1);
        if (l2 - l1) / tr < 0.05 || rho.powi(40) > 1e-4 {
            continue;
        }
        conditioned += 1;
        // |nc × ng| / (|nc| |ng|) in f64: an f32 dot product would floor the sine at ~5e-4.
        let (a, b) = (nc.map(|v| v as f64), ng.map(|v| v as f64));
        let x = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let nrm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let sin = nrm(x) / (nrm(a) * nrm(b));
        worst = worst.max(sin);
        let gap = (l2 - l1) / tr;
        let bound = (k + 3.0) * U / gap + 2.0 * rho.powi(40) + 4.0 * U;
        assert!(
            sin <= bound,
            "{label}: normal {i}: cpu {nc:?}, gpu {ng:?}: sin {sin:.2e} > {bound:.2e} (gap {gap:.3}, rho {rho:.3})"
        );
    }
    eprintln!(
        "[{label}] normals: {} of {} well-conditioned, worst sin {worst:.2e}",
        conditioned,
        t.len()
    );
    (t.len(), conditioned)
}

fn check_scene(label: &str, points: &[f32], neighbours: &[f32], gpu: &SceneGeometry) {
    let cpu = cloud_geometry_cpu(points, neighbours);
    eprintln!(
        "[{label}] {} points, {} neighbours: target {} of them, obstacles {}",
        points.len() / 3,
        neighbours.len() / 3,
        cpu.target.len(),
        cpu.obstacles.len()
    );
    assert_eq!(gpu.target.len(), cpu.target.len(), "{label}: target count");
    assert!(gpu.target == cpu.target, "{label}: target points differ");
    assert_eq!(
        gpu.obstacles.len(),
        cpu.obstacles.len(),
        "{label}: obstacle count"
    );
    assert!(
        gpu.obstacles == cpu.obstacles,
        "{label}: obstacle points differ"
    );
    let n = cpu.target.len();
    for a in 0..3 {
        let mean_abs = cpu.target.iter().map(|p| p[a].abs() as f64).sum::<f64>() / n.max(1) as f64;
        let bound = (n as f64 + n as f64 / 64.0 + 10.0) * U * mean_abs;
        let d = (gpu.centroid[a] as f64 - cpu.centroid[a] as f64).abs();
        assert!(
            d <= bound,
            "{label}: centroid {:?} vs cpu {:?}: axis {a} off by {d:.2e} > {bound:.2e}",
            gpu.centroid,
            cpu.centroid
        );
    }
    let (all, good) = check_normals(label, &cpu, gpu);
    assert!(
        2 * good >= all,
        "{label}: only {good} of {all} normals conditioned"
    );
}

fn run_geometry(ctx: &Context, points: &[f32], neighbours: Option<&[f32]>) -> SceneGeometry {
    let pt = upload(ctx, points);
    let nt = neighbours.map(|v| upload(ctx, v));
    let s = ctx
        .run("cloud_geometry test", |st| {
            cloud_geometry(st, &pt, nt.as_ref())
        })
        .unwrap();
    download_scene(ctx, &s).unwrap()
}

#[test]
fn matches_cpu_small_and_reconstruction_sized() {
    let ctx = test_context();
    let mut rng = Rng::fresh("cloud_geometry");
    for (n, m) in [
        (333usize, None),
        (451, Some(517usize)),
        (16384, None),
        (16384, Some(3001)),
    ] {
        let points = cloud(&mut rng, n);
        let neighbours = m.map(|m| cloud(&mut rng, m));
        let gpu = run_geometry(&ctx, &points, neighbours.as_deref());
        let label = format!("n {n} m {m:?}");
        check_scene(&label, &points, neighbours.as_deref().unwrap_or(&[]), &gpu);
        // The cloud exercises every step: non-finite rows, several points per voxel, sparse points dropped from
        // the target (most kept), isolated obstacles dropped.
        let cpu = cloud_geometry_cpu(&points, neighbours.as_deref().unwrap_or(&[]));
        let rows = |v: &[f32]| -> Vec<[f32; 3]> {
            v.chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .filter(|p| p.iter().all(|x| x.is_finite()))
                .collect()
        };
        let finite = rows(&points);
        let seen = voxel_downsample(&finite, TARGET_VOXEL);
        let rest = voxel_downsample(&rows(neighbours.as_deref().unwrap_or(&[])), OBSTACLE_VOXEL);
        eprintln!(
            "[{label}] finite {} → voxels {} → target {}; obstacles {} of {}",
            finite.len(),
            seen.len(),
            cpu.target.len(),
            cpu.obstacles.len(),
            seen.len() + rest.len()
        );
        assert!(finite.len() < n && seen.len() < finite.len(), "{label}");
        assert!(
            cpu.target.len() < seen.len() && 2 * cpu.target.len() > seen.len(),
            "{label}"
        );
        assert!(cpu.obstacles.len() < seen.len() + rest.len(), "{label}");
    }
}

/// Clouds whose cell extents need more than 32 bits (a return 5 km away: over 2^21 cells a side at 2 mm) take the
/// three-word sort; the others the packed one.
#[test]
fn wide_extents_take_the_three_word_sort() {
    let ctx = test_context();
    let mut rng = Rng::fresh("cloud_geometry wide");
    let mut points = cloud(&mut rng, 2001);
    points.extend([5000.0, -5000.0, 3000.0]);
    let mut neighbours = cloud(&mut rng, 301);
    neighbours.extend([-4000.0, 2000.0, -100.0]);
    for nb in [None, Some(&neighbours[..])] {
        let gpu = run_geometry(&ctx, &points, nb);
        check_scene("wide", &points, nb.unwrap_or(&[]), &gpu);
    }
}

#[test]
fn edge_inputs() {
    let ctx = test_context();
    let mut rng = Rng::fresh("cloud_geometry edges");
    // Empty (alone and with neighbours: obstacles only), all non-finite, one point, every point on one spot, far from the origin (1 km: large cell indices),
    // and an empty neighbour set.
    let far: Vec<f32> = cloud(&mut rng, 200)
        .iter()
        .enumerate()
        .map(|(i, v)| if i % 3 == 0 { v + 1000.0 } else { v - 700.0 })
        .collect();
    let spot: Vec<f32> = (0..97).flat_map(|_| [0.01f32, -0.02, 0.03]).collect();
    type Case = (&'static str, Vec<f32>, Option<Vec<f32>>);
    let cases: Vec<Case> = vec![
        ("empty", vec![], None),
        ("empty with neighbours", vec![], Some(cloud(&mut rng, 401))),
        ("all NaN", vec![f32::NAN; 3 * 70], Some(cloud(&mut rng, 65))),
        ("one point", vec![0.1, 0.2, 0.3], Some(vec![])),
        ("one spot", spot, None),
        ("far", far, Some(cloud(&mut rng, 90))),
    ];
    for (label, points, neighbours) in cases {
        let gpu = run_geometry(&ctx, &points, neighbours.as_deref());
        let cpu = cloud_geometry_cpu(&points, neighbours.as_deref().unwrap_or(&[]));
        assert!(gpu.target == cpu.target, "{label}: target");
        assert!(gpu.obstacles == cpu.obstacles, "{label}: obstacles");
        // A neighbour cloud (its surface patches) leaves obstacles even where the target leaves none.
        if neighbours.as_ref().is_some_and(|v| v.len() > 3 * 30) {
            assert!(!cpu.obstacles.is_empty(), "{label}: no obstacles");
        }
        check_normals(label, &cpu, &gpu);
        if cpu.target.is_empty() {
            assert_eq!(gpu.centroid, [0.0; 3], "{label}: centroid");
        }
    }
    // Wrong shapes are errors naming the tensor.
    let bad = ctx.upload_f32(&[0.0; 8], &[4, 2]).unwrap();
    let good = ctx.upload_f32(&[0.0; 6], &[2, 3]).unwrap();
    let e = ctx
        .run("cloud_geometry bad", |st| cloud_geometry(st, &bad, None))
        .unwrap_err()
        .to_string();
    assert!(e.contains("points") && e.contains("[n, 3]"), "{e}");
    let e = ctx
        .run("cloud_geometry bad", |st| {
            cloud_geometry(st, &good, Some(&bad))
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("neighbours"), "{e}");
    // A status word is an error that says what it means.
    let mut w = vec![0u32; HEADER_LEN];
    w[2] = 1;
    let e = SceneHeader::from_words(&w).unwrap_err().to_string();
    assert!(e.contains("median"), "{e}");
}

#[test]
fn repeated_frames_allocate_nothing() {
    let ctx = test_context();
    let mut rng = Rng::fresh("cloud_geometry frames");
    let points = cloud(&mut rng, 1500);
    let neighbours = cloud(&mut rng, 300);
    let (pt, nt) = (upload(&ctx, &points), upload(&ctx, &neighbours));
    let frame = || {
        let s = ctx
            .run("cloud_geometry frame", |st| {
                cloud_geometry(st, &pt, Some(&nt))
            })
            .unwrap();
        download_scene(&ctx, &s).unwrap()
    };
    let first = frame();
    let after_first = ctx.pool_allocations();
    let again = frame();
    assert_eq!(
        ctx.pool_allocations(),
        after_first,
        "a repeated frame allocated"
    );
    assert!(first.target == again.target && first.normals == again.normals);
    assert!(first.obstacles == again.obstacles && first.centroid == again.centroid);
    check_scene("frames", &points, &neighbours, &again);
}

/// A network grasp row (the `build_grasps` layout) from a contact, an approach and a closing direction.
fn grasp_row(tcp_depth: f32, c: [f32; 3], a: [f32; 3], b: [f32; 3], w: f32, conf: f32) -> Vec<f32> {
    let a = unit(a);
    let d = b[0] * a[0] + b[1] * a[1] + b[2] * a[2];
    let b = unit([b[0] - d * a[0], b[1] - d * a[1], b[2] - d * a[2]]);
    let y = unit(cross(a, b));
    let t: Vec<f32> = (0..3)
        .map(|k| c[k] - tcp_depth * a[k] + 0.5 * w * b[k])
        .collect();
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
        row[16 + r * 4 + 3] = t[r];
    }
    row[28..32].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    row
}

/// Points on the six faces of a box (half sizes `h`) centred at `c`, 0.2 mm noise, a few flying pixels.
fn box_cloud(rng: &mut Rng, n: usize, h: [f32; 3], c: [f32; 3]) -> Vec<f32> {
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        let mut l = [
            rng.range(-h[0], h[0]),
            rng.range(-h[1], h[1]),
            rng.range(-h[2], h[2]),
        ];
        let f = rng.below(6);
        l[f / 2] = if f.is_multiple_of(2) {
            h[f / 2]
        } else {
            -h[f / 2]
        };
        if i % 97 == 0 {
            l = [3.0 * l[0], 3.0 * l[1], 3.0 * l[2]];
        }
        for k in 0..3 {
            out.push(c[k] + l[k] + 0.0002 * rng.normal());
        }
    }
    out
}

#[test]
fn scorer_on_device_scene_matches_set_scene() {
    let ctx = test_context();
    let mut rng = Rng::fresh("cloud_geometry scorer");
    let o = GeoOptions::default();
    let variants = variants_of(&o);
    let hand = &o.hand;
    let h = [
        rng.range(0.015, 0.025),
        rng.range(0.045, 0.06),
        rng.range(0.02, 0.04),
    ];
    let points = box_cloud(&mut rng, 9001, h, [0.0; 3]);
    let side = if rng.uniform() < 0.5 { 1.0 } else { -1.0 };
    let neighbours = box_cloud(&mut rng, 2001, [0.015; 3], [side * (h[0] + 0.04), 0.0, 0.0]);
    let cpu = SceneGeometry::with_neighbours(&points, None, &neighbours);
    // Grasps: across the narrow side from above and from the side, at random contacts, and in empty space.
    let n_grasps = 61;
    let mut grasps = Vec::new();
    for i in 0..n_grasps {
        let conf = rng.range(0.05, 1.0);
        let row = match i % 4 {
            0 => {
                let c = [
                    -h[0],
                    rng.range(-0.5, 0.5) * h[1],
                    rng.range(0.0, 0.9) * h[2],
                ];
                let a = unit([0.05 * rng.normal(), 0.05 * rng.normal(), -1.0]);
                grasp_row(
                    hand.tcp_depth,
                    c,
                    a,
                    [1.0, 0.05 * rng.normal(), 0.0],
                    2.0 * h[0],
                    conf,
                )
            }
            1 | 2 => {
                let k = rng.below(cpu.target.len());
                let c = cpu.target[k];
                let a = unit([0.4 * rng.normal(), 0.4 * rng.normal(), -1.0]);
                let w = rng.range(0.0, hand.max_opening);
                grasp_row(hand.tcp_depth, c, a, rand_dir(&mut rng), w, conf)
            }
            _ => {
                let d = rand_dir(&mut rng);
                let c = [0.3 * d[0], 0.3 * d[1], 0.3 * d[2]];
                grasp_row(
                    hand.tcp_depth,
                    c,
                    rand_dir(&mut rng),
                    rand_dir(&mut rng),
                    0.05,
                    conf,
                )
            }
        };
        grasps.extend(row);
    }
    let gt = ctx.upload_f32(&grasps, &[n_grasps, GRASP_STRIDE]).unwrap();
    let (pt, nt) = (upload(&ctx, &points), upload(&ctx, &neighbours));
    let mut scorer = GraspScorer::new(&ctx).unwrap();
    // The device path: geometry and scoring in one submission.
    let (scene, scored) = ctx
        .run("cloud_geometry + scorer", |st| {
            let scene = cloud_geometry(st, &pt, Some(&nt))?;
            let s = scorer.record_scene(st, &scene, &gt, n_grasps, &variants, &o)?;
            Ok((scene, s))
        })
        .unwrap();
    let dev = GraspScorer::download(&ctx, &scored).unwrap();
    let gpu_geo = download_scene(&ctx, &scene).unwrap();
    check_scene("scorer scene", &points, &neighbours, &gpu_geo);
    // The host path on the same scene, downloaded: identical results (the header's counts and centroid are read
    // right).
    scorer.set_scene(&ctx, &gpu_geo).unwrap();
    let host_same = ctx
        .run("scorer host", |st| {
            scorer.record(st, &gt, n_grasps, &variants, &o)
        })
        .unwrap();
    assert_eq!(dev, GraspScorer::download(&ctx, &host_same).unwrap());
    // The host path on the CPU's scene: the same points, so every decision and the opening are equal; the
    // antipodal term reads the normals (each ≤ 1e-3 rad apart where conditioned), the centroid term the centroid.
    scorer.set_scene(&ctx, &cpu).unwrap();
    let host = ctx
        .run("scorer cpu scene", |st| {
            scorer.record(st, &gt, n_grasps, &variants, &o)
        })
        .unwrap();
    let host = GraspScorer::download(&ctx, &host).unwrap();
    let mut hist = [0usize; 4];
    let mut worst = [0f32; 2];
    for (k, (d, c)) in dev.iter().zip(&host).enumerate() {
        hist[d.status as usize] += 1;
        assert_eq!(
            (d.status, d.frame, d.width, d.x_min, d.x_max, d.contact_x),
            (c.status, c.frame, c.width, c.x_min, c.x_max, c.contact_x),
            "candidate {k}"
        );
        assert_eq!(
            (d.terms.support, d.terms.upright, d.terms.level),
            (c.terms.support, c.terms.upright, c.terms.level),
            "candidate {k}"
        );
        worst[0] = worst[0].max((d.terms.antipodal - c.terms.antipodal).abs());
        worst[1] = worst[1].max((d.terms.centroid - c.terms.centroid).abs());
    }
    eprintln!(
        "[scorer] statuses {hist:?}, antipodal off by ≤ {:.2e}, centroid term by ≤ {:.2e}",
        worst[0], worst[1]
    );
    assert!(
        hist[Status::Ok as usize] > 0,
        "no candidate passed: {hist:?}"
    );
    assert!(
        hist[Status::Collides as usize] > 0,
        "no candidate collided: {hist:?}"
    );
    // Antipodal: a mean of |n·x| over pad points whose normals differ by ≤ 1e-3 where conditioned; a box's
    // edges hold a few ill-conditioned ones, so 1e-2. Centroid term exp(−d²/σ²): slope ≤ √2/σ·e^(−1/2) ≈ 0.86/σ
    // times the centroid's difference (≤ 1e-5 m here by the bound above), far under 1e-4.
    assert!(worst[0] <= 1e-2, "antipodal terms differ by {}", worst[0]);
    assert!(worst[1] <= 1e-4, "centroid terms differ by {}", worst[1]);
}

/// GPU geometry against the CPU's `with_neighbours` on a reconstruction-sized cloud (prints; no timed assert).
#[test]
#[ignore]
fn timing_16384() {
    let ctx = test_context();
    ctx.set_poison(false);
    let mut rng = Rng::fresh("cloud_geometry timing");
    let points = cloud(&mut rng, 16384);
    let neighbours = cloud(&mut rng, 4096);
    let (pt, nt) = (upload(&ctx, &points), upload(&ctx, &neighbours));
    for (label, nb) in [("no neighbours", None), ("4096 neighbours", Some(&nt))] {
        let mut gpu = Vec::new();
        for _ in 0..4 {
            let t = std::time::Instant::now();
            let s = ctx
                .run("cloud_geometry timing", |st| cloud_geometry(st, &pt, nb))
                .unwrap();
            ctx.download_u32(&s.header).unwrap();
            gpu.push(t.elapsed().as_secs_f64() * 1e3);
        }
        // Where the GPU time goes (per kernel name, summed), when the adapter has timestamps.
        let mut st = ctx.stage_profiled("cloud_geometry profile", 2048);
        cloud_geometry(&mut st, &pt, nb).unwrap();
        let mut per: Vec<(String, f64, usize)> = Vec::new();
        for (k, ms) in st.submit_profiled().unwrap() {
            match per.iter_mut().find(|e| e.0 == k) {
                Some(e) => {
                    e.1 += ms;
                    e.2 += 1
                }
                None => per.push((k, ms, 1)),
            }
        }
        per.sort_by(|a, b| b.1.total_cmp(&a.1));
        let total: f64 = per.iter().map(|e| e.1).sum();
        let dispatches: usize = per.iter().map(|e| e.2).sum();
        eprintln!("[timing] {dispatches} dispatches, {total:.1} ms GPU: {per:.2?}");
        let nbv = if nb.is_some() {
            neighbours.clone()
        } else {
            vec![]
        };
        let mut cpu = Vec::new();
        for _ in 0..4 {
            let t = std::time::Instant::now();
            std::hint::black_box(cloud_geometry_cpu(&points, &nbv));
            cpu.push(t.elapsed().as_secs_f64() * 1e3);
        }
        eprintln!(
            "[timing] {} ({:?}) ({label}): GPU record+submit+wait {:?} ms, CPU {:?} ms",
            ctx.info.name,
            ctx.info.backend,
            gpu.iter()
                .map(|v| (v * 10.0).round() / 10.0)
                .collect::<Vec<_>>(),
            cpu.iter()
                .map(|v| (v * 10.0).round() / 10.0)
                .collect::<Vec<_>>()
        );
    }
}
