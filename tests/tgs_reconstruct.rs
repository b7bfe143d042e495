//! The whole TGS forward chained on the GPU with nothing injected, from the golden 252×252 RGBA input to the
//! Gaussians, against the official code's goldens (tests/data/tgs-tiny). Discrete decisions (kNN sets, z-buffer
//! winners, cell indices) can flip on 1e-7 differences and spread (fixture README §9.2), so the chained check uses
//! the README's robust statistics per Gaussian attribute — median |Δ| < 3e-4, p95 < 3e-3, p99 < 1e-2 — and the
//! coarse points, which precede every discrete step, keep the stage floor (2e-5). A repeated forward allocates
//! nothing and gives the same bytes; an image with no foreground is refused.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, test_context};
use tg_gpu::models::tgs::camera::CondCamera;
use tg_gpu::models::tgs::image::{cond_from_rgba, COND_SIZE};
use tg_gpu::models::tgs::model::TgsWeights;
use tg_gpu::weights::SafeTensors;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

/// (median, p95, p99, max) of |a − b|.
fn robust(a: &[f32], b: &[f32]) -> (f64, f64, f64, f64) {
    assert_eq!(a.len(), b.len());
    let mut d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(x, y)| {
            if x.is_finite() {
                (*x as f64 - *y as f64).abs()
            } else {
                f64::INFINITY
            }
        })
        .collect();
    d.sort_by(|x, y| x.total_cmp(y));
    let q = |p: f64| d[((d.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.95), q(0.99), d[d.len() - 1])
}

#[test]
fn chained_forward_matches_goldens_robustly() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = TgsWeights::load(&tgs, &dino).unwrap();
    let model = w.upload(&ctx, COND_SIZE).unwrap();
    let image = cond_from_rgba(g.raw("input_rgba_252_u8").unwrap().data, COND_SIZE).unwrap();
    let out = model.run(&ctx, &image, &CondCamera::default()).unwrap();

    let gold = |n: &str| g.get_f32(n, &g.shape(n).unwrap()).unwrap();
    let coarse = ctx.download_f32(&out.points_coarse).unwrap();
    let e = max_abs(&coarse, &gold("points_coarse"));
    assert!(e < 2e-5, "points_coarse max |Δ| {e}");

    let ints = |t: &tg_gpu::gpu::Tensor| ctx.download_i32(t).unwrap();
    let gold_i =
        |n: &str| -> Vec<i32> { bytemuck::cast_slice::<u8, i32>(g.raw(n).unwrap().data).to_vec() };
    let differ = |a: Vec<i32>, b: Vec<i32>| a.iter().zip(&b).filter(|(x, y)| x != y).count();
    // Stage 0 projects the coarse points, which match to ~3e-7; README §9.2 counts 14 coverage tests within 1e-3
    // relative of r² but none within 4 ulp, so a flip is possible but must stay rare.
    let spd0 = differ(ints(&out.spd0_pix_to_point), gold_i("spd0_pix_to_point"));
    let src0 = differ(ints(&out.spd0_src_pixel), gold_i("spd0_src_pixel"));
    let main = differ(ints(&out.main_pix_to_point), gold_i("main_pix_to_point"));
    eprintln!(
        "z-buffer pixels differing: stage 0 {spd0}, main {main}; stage-0 source pixels {src0}"
    );
    assert!(
        spd0 <= 4 && src0 <= 4,
        "stage-0 projection: {spd0} pixels / {src0} points differ"
    );
    // Run A of README §9.2 (two kNN flips upstream) changed 5 main pixels; allow that order of magnitude.
    assert!(main <= 64, "{main} main z-buffer pixels differ");

    for (name, t) in [
        ("points_up2", out.points()),
        ("planes_encoded", &out.planes_encoded),
        ("triplane_up", &out.triplane_up),
        ("gs_xyz", &out.gaussians.xyz),
        ("gs_opacity", &out.gaussians.opacity),
        ("gs_scaling", &out.gaussians.scaling),
        ("gs_rotation", &out.gaussians.rotation),
        ("gs_shs", &out.gaussians.shs),
    ] {
        let got = ctx.download_f32(t).unwrap();
        let (med, p95, p99, max) = robust(&got, &gold(name));
        eprintln!("{name}: median {med:.2e} p95 {p95:.2e} p99 {p99:.2e} max {max:.2e}");
        assert!(
            med < 3e-4 && p95 < 3e-3 && p99 < 1e-2,
            "{name}: median {med:.2e} p95 {p95:.2e} p99 {p99:.2e} exceed README §9.2"
        );
    }
}

#[test]
fn repeated_forward_allocates_nothing_and_is_deterministic() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let model = TgsWeights::load(&tgs, &dino)
        .unwrap()
        .upload(&ctx, COND_SIZE)
        .unwrap();
    let image = cond_from_rgba(g.raw("input_rgba_252_u8").unwrap().data, COND_SIZE).unwrap();
    let cam = CondCamera::default();
    let first = {
        let out = model.run(&ctx, &image, &cam).unwrap();
        ctx.download_bytes(&out.gaussians.shs).unwrap()
    };
    let warm = ctx.pool_allocations();
    let out = model.run(&ctx, &image, &cam).unwrap();
    let second = ctx.download_bytes(&out.gaussians.shs).unwrap();
    assert_eq!(ctx.pool_allocations(), warm, "a repeated forward allocated");
    assert!(first == second, "two forwards of one image differ");
}

#[test]
fn image_without_foreground_is_refused() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let model = TgsWeights::load(&tgs, &dino)
        .unwrap()
        .upload(&ctx, COND_SIZE)
        .unwrap();
    // Alpha 100/255 everywhere: not fully transparent, but no pixel passes TGS's α > 0.5 mask.
    let faint: Vec<u8> = (0..COND_SIZE * COND_SIZE)
        .flat_map(|i| [(i % 251) as u8, 40, 200, 100])
        .collect();
    let image = cond_from_rgba(&faint, COND_SIZE).unwrap();
    let e = model
        .run(&ctx, &image, &CondCamera::default())
        .err()
        .expect("an all-transparent image must be refused");
    assert!(e.to_string().contains("foreground"), "{e}");
}

/// A grasps-only frame records the point branch alone: the same dense cloud, bit for bit, as the whole forward
/// (the same dispatches in the same order up to SPD++), with far fewer dispatches and without the feature planes.
#[test]
fn point_branch_gives_the_whole_forwards_cloud_with_fewer_dispatches() {
    use tg_gpu::models::tgs::model::Record;
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let dino = SafeTensors::open(data("tiny_dinov2_pg.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let model = TgsWeights::load(&tgs, &dino)
        .unwrap()
        .upload(&ctx, COND_SIZE)
        .unwrap();
    let image = cond_from_rgba(g.raw("input_rgba_252_u8").unwrap().data, COND_SIZE).unwrap();
    let cam = CondCamera::default();

    model.write_inputs(&ctx, &image, &cam).unwrap();
    let c0 = ctx.counts();
    let whole = ctx.run("whole", |st| model.forward(st)).unwrap();
    let d_whole = ctx.counts().dispatches - c0.dispatches;
    let cloud_whole = ctx.download_f32(whole.points()).unwrap();
    let coarse_whole = ctx.download_f32(&whole.points_coarse).unwrap();
    drop(whole);

    model
        .write_inputs_for(&ctx, &image, &cam, Record::Points)
        .unwrap();
    let c1 = ctx.counts();
    let pts = ctx.run("points", |st| model.forward_points(st)).unwrap();
    let d_points = ctx.counts().dispatches - c1.dispatches;
    let cloud = ctx.download_f32(pts.points()).unwrap();
    assert_eq!(cloud.len(), cloud_whole.len());
    assert!(
        cloud
            .iter()
            .zip(&cloud_whole)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "the point branch's dense cloud differs from the whole forward's"
    );
    let coarse = ctx.download_f32(&pts.points_coarse).unwrap();
    assert_eq!(coarse, coarse_whole);
    let e = max_abs(
        &coarse,
        &g.get_f32("points_coarse", &g.shape("points_coarse").unwrap())
            .unwrap(),
    );
    assert!(e < 2e-5, "points_coarse max |Δ| {e}");
    eprintln!("dispatches: whole forward {d_whole}, point branch {d_points}");
    assert!(
        d_points > 0 && d_points < d_whole,
        "{d_points} vs {d_whole}"
    );
}
