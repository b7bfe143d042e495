//! The triplane stage (tokenizer + Transformer1D backbone + ConvTranspose2d upsampler) against the TGS tiny
//! goldens: golden `planes_encoded` and `dino_main_tokens` in, `triplane_backbone_out` and `triplane_up` out
//! (fixture README §9.1: floors 1.2e-6 / 2.1e-7, suggested atol 1e-4), on the GPU and on the CPU reference; a
//! second forward allocates nothing; bad shapes are errors.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, test_context};
use tg_gpu::models::triplane::TriplaneWeights;
use tg_gpu::weights::{SafeTensors, VarBuilder};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

#[test]
fn triplane_matches_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = TriplaneWeights::load(&VarBuilder::new(&tgs)).unwrap();
    let (c, r) = (w.channels(), w.res());
    assert_eq!((c, r, w.up_res()), (128, 32, 64));
    let cfg = w.backbone.cfg;
    assert_eq!((cfg.heads, cfg.layers, cfg.cross_dim), (2, 2, 128));
    let planes = g.get_f32("planes_encoded", &[3, c, r, r]).unwrap();
    let tokens = g.get_f32("dino_main_tokens", &[325, 128]).unwrap();
    let want_back = g.get_f32("triplane_backbone_out", &[3, c, r, r]).unwrap();
    let want_up = g.get_f32("triplane_up", &[3, 80, 64, 64]).unwrap();

    let m = w.upload(&ctx).unwrap();
    let pt = ctx.upload_f32(&planes, &[3, c, r, r]).unwrap();
    let tt = ctx.upload_f32(&tokens, &[325, 128]).unwrap();
    let t0 = std::time::Instant::now();
    let out = ctx.run("triplane", |st| m.forward(st, &pt, &tt)).unwrap();
    assert_eq!(out.backbone.shape, vec![3, c, r, r]);
    assert_eq!(out.up.shape, vec![3, 80, 64, 64]);
    let back = ctx.download_f32(&out.backbone).unwrap();
    let up = ctx.download_f32(&out.up).unwrap();
    eprintln!("gpu forward {:.2} s", t0.elapsed().as_secs_f64());
    let (eb, eu) = (max_abs(&back, &want_back), max_abs(&up, &want_up));
    eprintln!("gpu: backbone max abs {eb:.2e}, up max abs {eu:.2e}");
    assert!(eb < 1e-4, "backbone {eb}");
    assert!(eu < 1e-4, "up {eu}");

    // A repeated forward recycles every buffer.
    drop(out);
    let before = ctx.pool_allocations();
    let out = ctx.run("triplane", |st| m.forward(st, &pt, &tt)).unwrap();
    assert_eq!(ctx.pool_allocations(), before, "second forward allocated");
    assert_eq!(max_abs(&ctx.download_f32(&out.up).unwrap(), &up), 0.0);
}

/// The CPU reference (f64 sums; ~10 s of the 2×3072-token Transformer1D on one core), in its own test so it runs
/// beside the GPU one.
#[test]
fn triplane_cpu_reference_matches_goldens() {
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = TriplaneWeights::load(&VarBuilder::new(&tgs)).unwrap();
    let (c, r) = (w.channels(), w.res());
    let planes = g.get_f32("planes_encoded", &[3, c, r, r]).unwrap();
    let tokens = g.get_f32("dino_main_tokens", &[325, 128]).unwrap();
    let want_back = g.get_f32("triplane_backbone_out", &[3, c, r, r]).unwrap();
    let want_up = g.get_f32("triplane_up", &[3, 80, 64, 64]).unwrap();
    let t0 = std::time::Instant::now();
    let (cb, cu) = w.forward_cpu(&planes, &tokens);
    let (ecb, ecu) = (max_abs(&cb, &want_back), max_abs(&cu, &want_up));
    eprintln!(
        "cpu ({:.1} s): backbone max abs {ecb:.2e}, up max abs {ecu:.2e}",
        t0.elapsed().as_secs_f64()
    );
    assert!(ecb < 1e-4 && ecu < 1e-4, "cpu {ecb} {ecu}");
}

#[test]
fn bad_inputs_are_errors() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let e = TriplaneWeights::load(&VarBuilder::new(&tgs).pp("nope"))
        .err()
        .expect("must fail");
    assert!(
        e.to_string().contains("nope.backbone.proj_in.weight"),
        "{e}"
    );
    let w = TriplaneWeights::load(&VarBuilder::new(&tgs)).unwrap();
    let m = w.upload(&ctx).unwrap();
    let pt = ctx
        .upload_f32(&vec![0.0; 3 * 128 * 16 * 16], &[3, 128, 16, 16])
        .unwrap();
    let tt = ctx.upload_f32(&vec![0.0; 325 * 128], &[325, 128]).unwrap();
    let e = ctx
        .run("triplane", |st| m.forward(st, &pt, &tt).map(|_| ()))
        .expect_err("must fail");
    assert!(e.to_string().contains("[3, 128, 32, 32]"), "{e}");
}
