//! The plane-cell kernels of `ops::scatter_pool` against their CPU references: cell thresholds against torch's
//! f32 formula, GPU cells / bucket order / pooled concat / plane means on random clouds with odd sizes, points
//! outside the ±0.6 box, coordinates exactly on cell boundaries, empty cells and one crowded cell; and
//! determinism (two runs byte-identical).

mod common;

use common::{test_context, Rng};
use tg_gpu::gpu::{Context, Tensor};
use tg_gpu::ops::scatter_pool::{
    cell_coord, cell_slots_cpu, cell_thresholds, plane_cells, plane_mean, plane_mean_cpu,
    pool_concat, pool_concat_cpu, MAX_RES,
};

fn next_down(x: f32) -> f32 {
    let b = x.to_bits();
    f32::from_bits(if x > 0.0 {
        b - 1
    } else if x == 0.0 {
        0x8000_0001
    } else {
        b + 1
    })
}

#[test]
fn thresholds_reproduce_the_f32_formula() {
    let mut rng = Rng::fresh("thresholds");
    for res in [1usize, 2, 7, 32, 33, 64, MAX_RES] {
        let t = cell_thresholds(res).unwrap();
        assert_eq!(t.len(), res - 1);
        for (k, &x) in t.iter().enumerate() {
            let k = k as u32 + 1;
            assert!(cell_coord(x, res) >= k, "res {res}: t{k} = {x}");
            assert!(cell_coord(next_down(x), res) < k, "res {res}: below t{k}");
        }
        let count = |x: f32| t.iter().filter(|&&v| x >= v).count() as u32;
        for _ in 0..20000 {
            let x = rng.range(-0.7, 0.7);
            assert_eq!(count(x), cell_coord(x, res), "res {res}, x {x}");
        }
        for x in [
            -1e9f32,
            -0.6,
            0.6,
            1e9,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ] {
            assert_eq!(count(x), cell_coord(x, res), "res {res}, x {x}");
        }
    }
    assert!(cell_thresholds(0).is_err());
    assert!(cell_thresholds(MAX_RES + 1).is_err());
}

/// n points: uniform in ±0.8 (some clamped), a crowded cell (`crowd` copies of one point), and coordinates on
/// cell boundaries (each threshold and the float just below it).
fn cloud(rng: &mut Rng, n: usize, crowd: usize, res: usize) -> Vec<f32> {
    let mut p = rng.vec_uniform(3 * n, -0.8, 0.8);
    let c = [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.61];
    for i in 0..crowd.min(n) {
        p[3 * i..3 * i + 3].copy_from_slice(&c);
    }
    let t = cell_thresholds(res).unwrap();
    let mut j = 3 * crowd.min(n);
    for &x in &t {
        for v in [x, next_down(x)] {
            if j < p.len() {
                p[j] = v;
                j += 1;
            }
        }
    }
    p
}

struct Outs {
    slots: Vec<u32>,
    counts: Vec<u32>,
    order: Vec<u32>,
    pooled: Vec<f32>,
    mean: Vec<f32>,
}

fn run_gpu(ctx: &Context, pts: &Tensor, feat: &Tensor, c: usize, res: usize) -> Outs {
    let (cells, pooled, mean) = ctx
        .run("scatter_pool", |st| {
            let cells = plane_cells(st, pts, res)?;
            let pooled = pool_concat(st, &cells, feat, c)?;
            let mean = plane_mean(st, &cells, feat, c)?;
            Ok((cells, pooled, mean))
        })
        .unwrap();
    assert_eq!(pooled.shape, vec![cells.n, 2 * c]);
    assert_eq!(mean.shape, vec![3, c, res, res]);
    Outs {
        slots: ctx.download_u32(&cells.slots).unwrap(),
        counts: ctx.download_u32(&cells.counts).unwrap(),
        order: ctx.download_u32(&cells.order).unwrap(),
        pooled: ctx.download_f32(&pooled).unwrap(),
        mean: ctx.download_f32(&mean).unwrap(),
    }
}

#[test]
fn gpu_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("scatter_pool");
    let mut total_empty = 0;
    for (n, c, res, crowd) in [
        (1001usize, 13usize, 7usize, 300usize),
        (2049, 8, 32, 700),
        (1, 3, 5, 0),
    ] {
        let p = cloud(&mut rng, n, crowd, res);
        let f = rng.vec_normal(n * c, 1.0);
        let pts = ctx.upload_f32(&p, &[n, 3]).unwrap();
        let feat = ctx.upload_f32(&f, &[n, c]).unwrap();
        let g = run_gpu(&ctx, &pts, &feat, c, res);

        let slots = cell_slots_cpu(&p, res);
        assert_eq!(g.slots, slots, "slots (n {n}, res {res})");
        let ns = 3 * res * res;
        let mut counts = vec![0u32; ns];
        for &s in &slots {
            counts[s as usize] += 1;
        }
        assert_eq!(g.counts, counts);
        let empty = counts.iter().filter(|&&k| k == 0).count();
        total_empty += empty;
        // Bucket order: slot-major, ascending point index within a slot.
        let mut want: Vec<(u32, u32)> = slots
            .iter()
            .enumerate()
            .map(|(k, &s)| (s, (k % n) as u32))
            .collect();
        want.sort();
        assert_eq!(g.order, want.iter().map(|w| w.1).collect::<Vec<_>>());

        // Max is a selection and the 3-plane sum runs in the same order with correctly rounded f32 adds
        // (WGSL), so the pooled concat is bit-exact.
        let pc = pool_concat_cpu(&slots, &f, c, res);
        assert_eq!(g.pooled, pc, "pool_concat (n {n}, c {c}, res {res})");

        // Same summation order; only the final division may differ: WGSL allows 2.5 ulp for f32 division.
        let mc = plane_mean_cpu(&slots, &f, c, res);
        let mut worst = 0f32;
        for (a, b) in g.mean.iter().zip(&mc) {
            assert!(a.is_finite(), "non-finite (poison) mean");
            let ulp = b.abs() * f32::EPSILON;
            let e = (a - b).abs() / ulp.max(f32::MIN_POSITIVE);
            worst = worst.max(e);
            assert!((a - b).abs() <= 3.0 * ulp, "mean {a} vs {b}");
        }
        eprintln!("n {n} c {c} res {res}: {empty} empty slots, plane mean worst {worst} ulp");
    }
    assert!(total_empty > 0, "the test wants empty cells");
}

#[test]
fn runs_are_byte_identical() {
    let ctx = test_context();
    let mut rng = Rng::fresh("scatter_pool determinism");
    let (n, c, res) = (3001, 16, 32);
    let p = cloud(&mut rng, n, 900, res);
    let f = rng.vec_normal(n * c, 1.0);
    let pts = ctx.upload_f32(&p, &[n, 3]).unwrap();
    let feat = ctx.upload_f32(&f, &[n, c]).unwrap();
    let a = run_gpu(&ctx, &pts, &feat, c, res);
    let b = run_gpu(&ctx, &pts, &feat, c, res);
    assert_eq!(a.order, b.order);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.pooled), bits(&b.pooled));
    assert_eq!(bits(&a.mean), bits(&b.mean));
}

#[test]
fn bad_shapes_are_errors() {
    let ctx = test_context();
    let pts = ctx.upload_f32(&[0.0; 12], &[4, 3]).unwrap();
    let feat = ctx.upload_f32(&[0.0; 10], &[5, 2]).unwrap();
    let r = ctx.run("bad", |st| {
        let cells = plane_cells(st, &pts, 8)?;
        pool_concat(st, &cells, &feat, 2)
    });
    assert!(r.is_err());
    let r = ctx.run("bad res", |st| {
        plane_cells(st, &pts, MAX_RES + 1).map(|_| ())
    });
    assert!(r.is_err());
}
