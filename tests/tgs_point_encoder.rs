//! TGS's `LocalPoolPointnet` against the tiny goldens (golden `points_up2` and the dense projected features in,
//! `planes_encoded` out; fixture §9.1 floor 1.1e-6, suggested atol 1e-4), on the GPU and the CPU reference; GPU
//! vs CPU on fresh random clouds (odd N, points outside the box, a crowded cell, odd R); a synthetic configuration
//! with an identity shortcut and widths that are not multiples of 4; determinism; no allocation on a second
//! forward; errors naming missing or mis-shaped tensors.

mod common;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{max_abs, rel_l2, test_context, Rng};
use tg_gpu::gpu::Context;
use tg_gpu::models::point_encoder::{PointEncoder, PointEncoderWeights};
use tg_gpu::weights::{write_safetensors, SafeTensors, VarBuilder, WDType, WriteTensor};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

/// The triplane embedding's spatial size in the tiny (and full) configuration.
const RES: usize = 32;

fn run(ctx: &Context, m: &PointEncoder, p: &[f32], f: &[f32], res: usize) -> Vec<f32> {
    let n = p.len() / 3;
    let pt = ctx.upload_f32(p, &[n, 3]).unwrap();
    let ft = ctx.upload_f32(f, &[n, m.feat_dim]).unwrap();
    let y = ctx
        .run("point encoder", |st| m.forward(st, &pt, &ft, res))
        .unwrap();
    assert_eq!(y.shape, vec![3, m.c_dim, res, res]);
    ctx.download_f32(&y).unwrap()
}

#[test]
fn planes_match_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = PointEncoderWeights::load(&VarBuilder::new(&tgs).pp("point_encoder")).unwrap();
    assert_eq!((w.feat_dim(), w.c_dim(), w.blocks.len()), (133, 128, 5));
    let n = 16384;
    let f = w.feat_dim();
    let points = g.get_f32("points_up2", &[n, 3]).unwrap();
    let rows = g.raw("proj_feats_rows").unwrap();
    let rows: Vec<i32> = rows
        .data
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let vals = g.get_f32("proj_feats_values", &[rows.len(), f]).unwrap();
    let mut feats = vec![0f32; n * f];
    for (k, &r) in rows.iter().enumerate() {
        feats[r as usize * f..(r as usize + 1) * f].copy_from_slice(&vals[k * f..(k + 1) * f]);
    }
    let want = g.get_f32("planes_encoded", &[3, 128, RES, RES]).unwrap();
    let m = w.upload(&ctx).unwrap();
    let gpu = run(&ctx, &m, &points, &feats, RES);
    let cpu = w.forward_cpu(&points, &feats, RES);
    let (eg, ec) = (max_abs(&gpu, &want), max_abs(&cpu, &want));
    eprintln!(
        "planes: gpu max abs {eg:.3e}, cpu max abs {ec:.3e}, gpu-vs-cpu rel L2 {:.3e}",
        rel_l2(&gpu, &cpu)
    );
    // Fixture §9.1: stage floor 1.1e-6, suggested atol 1e-4 (a flipped cell would show as O(0.1)).
    assert!(eg < 1e-4, "gpu max abs {eg}");
    assert!(ec < 1e-4, "cpu max abs {ec}");
}

/// A cloud with points outside the ±0.6 box (clamped into the border cells) and a crowded cell.
fn cloud(rng: &mut Rng, n: usize, f: usize) -> (Vec<f32>, Vec<f32>) {
    let mut p = rng.vec_uniform(3 * n, -0.75, 0.75);
    let c = [
        rng.range(-0.5, 0.5),
        rng.range(-0.5, 0.5),
        rng.range(-0.5, 0.5),
    ];
    for i in 0..n / 4 {
        p[3 * i..3 * i + 3].copy_from_slice(&c);
    }
    (p, rng.vec_normal(n * f, 1.0))
}

/// Relative L2 bound for GPU vs CPU: the CPU accumulates in f64, the GPU in f32 over ≤ 256-term dot products
/// through ~12 layers (≈1e-6 each); the scatter-max selections agree unless two features are within that
/// rounding, which random inputs make negligible. 1e-4 leaves two orders of margin.
const REL: f64 = 1e-4;

#[test]
fn gpu_matches_cpu_and_is_deterministic() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let w = PointEncoderWeights::load(&VarBuilder::new(&tgs).pp("point_encoder")).unwrap();
    let m = w.upload(&ctx).unwrap();
    let mut rng = Rng::fresh("point encoder");
    for (n, res) in [(777usize, 7usize), (1999, RES)] {
        let (p, f) = cloud(&mut rng, n, w.feat_dim());
        let a = run(&ctx, &m, &p, &f, res);
        let before = ctx.pool_allocations();
        let b = run(&ctx, &m, &p, &f, res);
        assert_eq!(
            ctx.pool_allocations(),
            before,
            "a second forward allocated new buffers"
        );
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "two runs differ"
        );
        let cpu = w.forward_cpu(&p, &f, res);
        let e = rel_l2(&a, &cpu);
        let empty = (0..3 * res * res)
            .filter(|&s| {
                let (pl, cell) = (s / (res * res), s % (res * res));
                (0..w.c_dim()).all(|c| cpu[(pl * w.c_dim() + c) * res * res + cell] == 0.0)
            })
            .count();
        eprintln!("n {n} res {res}: gpu-vs-cpu rel L2 {e:.3e}, {empty} empty cells");
        assert!(e < REL, "rel L2 {e}");
    }
}

fn tensor(name: &str, shape: &[usize], v: Vec<f32>) -> WriteTensor<'static> {
    WriteTensor {
        name: name.to_string(),
        dtype: WDType::F32,
        shape: shape.to_vec(),
        data: Cow::Owned(bytemuck::cast_slice(&v).to_vec()),
    }
}

/// fc_pos 3+5 → 6; block 0 6 → 6 with no shortcut (identity); block 1 12 → 5 (h 3) with a shortcut; fc_c 5 → 7.
fn synthetic(rng: &mut Rng, with_block0_fc1: bool) -> PathBuf {
    let mut ts = vec![
        tensor("enc.fc_pos.weight", &[6, 8], rng.vec_normal(48, 0.5)),
        tensor("enc.fc_pos.bias", &[6], rng.vec_normal(6, 0.5)),
        tensor("enc.blocks.0.fc_0.weight", &[4, 6], rng.vec_normal(24, 0.5)),
        tensor("enc.blocks.0.fc_0.bias", &[4], rng.vec_normal(4, 0.5)),
        tensor(
            "enc.blocks.1.fc_0.weight",
            &[3, 12],
            rng.vec_normal(36, 0.5),
        ),
        tensor("enc.blocks.1.fc_0.bias", &[3], rng.vec_normal(3, 0.5)),
        tensor("enc.blocks.1.fc_1.weight", &[5, 3], rng.vec_normal(15, 0.5)),
        tensor("enc.blocks.1.fc_1.bias", &[5], rng.vec_normal(5, 0.5)),
        tensor(
            "enc.blocks.1.shortcut.weight",
            &[5, 12],
            rng.vec_normal(60, 0.5),
        ),
        tensor("enc.fc_c.weight", &[7, 5], rng.vec_normal(35, 0.5)),
        tensor("enc.fc_c.bias", &[7], rng.vec_normal(7, 0.5)),
    ];
    if with_block0_fc1 {
        ts.push(tensor(
            "enc.blocks.0.fc_1.weight",
            &[6, 4],
            rng.vec_normal(24, 0.5),
        ));
        ts.push(tensor(
            "enc.blocks.0.fc_1.bias",
            &[6],
            rng.vec_normal(6, 0.5),
        ));
    } else {
        // Wrong shape on purpose: the loader must name it.
        ts.push(tensor(
            "enc.blocks.0.fc_1.weight",
            &[6, 5],
            rng.vec_normal(30, 0.5),
        ));
        ts.push(tensor(
            "enc.blocks.0.fc_1.bias",
            &[6],
            rng.vec_normal(6, 0.5),
        ));
    }
    let p = std::env::temp_dir().join(format!(
        "tg-gpu-point-encoder-{}-{with_block0_fc1}.safetensors",
        std::process::id()
    ));
    write_safetensors(&p, &ts, &BTreeMap::new()).unwrap();
    p
}

#[test]
fn general_widths_and_identity_shortcut() {
    let ctx = test_context();
    let mut rng = Rng::fresh("point encoder synthetic");
    let path = synthetic(&mut rng, true);
    let st = SafeTensors::open(&path).unwrap();
    let w = PointEncoderWeights::load(&VarBuilder::new(&st).pp("enc")).unwrap();
    assert_eq!((w.feat_dim(), w.c_dim(), w.blocks.len()), (5, 7, 2));
    assert!(w.blocks[0].shortcut.is_none() && w.blocks[1].shortcut.is_some());
    let m = w.upload(&ctx).unwrap();
    let (p, f) = cloud(&mut rng, 501, 5);
    let gpu = run(&ctx, &m, &p, &f, 9);
    let cpu = w.forward_cpu(&p, &f, 9);
    let e = rel_l2(&gpu, &cpu);
    eprintln!("synthetic: gpu-vs-cpu rel L2 {e:.3e}");
    assert!(e < REL, "rel L2 {e}");
    std::fs::remove_file(&path).ok();

    let path = synthetic(&mut rng, false);
    let st = SafeTensors::open(&path).unwrap();
    let e = PointEncoderWeights::load(&VarBuilder::new(&st).pp("enc"))
        .err()
        .expect("mis-shaped fc_1 must fail")
        .to_string();
    assert!(e.contains("enc.blocks.0.fc_1.weight"), "{e}");
    std::fs::remove_file(&path).ok();
}

#[test]
fn errors_name_the_tensor() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let e = PointEncoderWeights::load(&VarBuilder::new(&tgs).pp("point_encoderX"))
        .err()
        .expect("must fail")
        .to_string();
    assert!(e.contains("point_encoderX.fc_pos.weight"), "{e}");
    let w = PointEncoderWeights::load(&VarBuilder::new(&tgs).pp("point_encoder")).unwrap();
    let m = w.upload(&ctx).unwrap();
    let pt = ctx.upload_f32(&[0.1; 30], &[10, 3]).unwrap();
    let ft = ctx.upload_f32(&[0.0; 10 * 7], &[10, 7]).unwrap();
    let r = ctx.run("bad feats", |st| m.forward(st, &pt, &ft, RES).map(|_| ()));
    assert!(r.is_err());
}
