//! The Gaussian decoder against the TGS tiny goldens, golden inputs injected: `triplane_up` + `points_up2` →
//! `point_triplane_feats_subset` (every 32nd point; floor 4.3e-6, atol 1e-4), and with the dense projected
//! features (zeros with `proj_feats_rows` = `proj_feats_values`) → `gs_xyz` (atol 2e-5) and `gs_opacity`,
//! `gs_scaling`, `gs_rotation`, `gs_shs` (atol 1e-4; fixture README §9.1), on the GPU and on the CPU reference;
//! a second forward allocates nothing; missing weights and bad shapes are errors.

mod common;

use std::path::{Path, PathBuf};

use common::{max_abs, test_context};
use tg_gpu::models::gaussian_decoder::GaussianDecoderWeights;
use tg_gpu::ops::gaussian_mlp::GaussianMlpKernel;
use tg_gpu::weights::{SafeTensors, VarBuilder};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/tgs-tiny")
        .join(name)
}

#[test]
fn gaussians_match_goldens() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let g = SafeTensors::open(data("goldens.safetensors")).unwrap();
    let w = GaussianDecoderWeights::load(&VarBuilder::new(&tgs).pp("renderer")).unwrap();
    let f = w.feat_dim();
    assert_eq!((f, w.sh_coefs()), (133, 16));
    let n = 16384;
    let tri = g.get_f32("triplane_up", &[3, 80, 64, 64]).unwrap();
    let pts = g.get_f32("points_up2", &[n, 3]).unwrap();
    let rows = g.get_f32("proj_feats_rows", &[7520]).unwrap();
    let vals = g.get_f32("proj_feats_values", &[7520, f]).unwrap();
    let mut feats = vec![0f32; n * f];
    for (i, &r) in rows.iter().enumerate() {
        feats[r as usize * f..][..f].copy_from_slice(&vals[i * f..][..f]);
    }
    let sub_idx = g
        .get_f32("point_triplane_feats_subset_idx", &[512])
        .unwrap();
    let want_sub = g
        .get_f32("point_triplane_feats_subset", &[512, 240])
        .unwrap();
    let want = [
        ("gs_xyz", g.get_f32("gs_xyz", &[n, 3]).unwrap(), 2e-5),
        (
            "gs_opacity",
            g.get_f32("gs_opacity", &[n, 1]).unwrap(),
            1e-4,
        ),
        (
            "gs_scaling",
            g.get_f32("gs_scaling", &[n, 3]).unwrap(),
            1e-4,
        ),
        (
            "gs_rotation",
            g.get_f32("gs_rotation", &[n, 4]).unwrap(),
            1e-4,
        ),
        ("gs_shs", g.get_f32("gs_shs", &[n, 16, 3]).unwrap(), 1e-4),
    ];
    let subset = |all: &[f32]| -> Vec<f32> {
        sub_idx
            .iter()
            .flat_map(|&i| all[i as usize * 240..][..240].iter().copied())
            .collect()
    };

    let m = w.upload(&ctx).unwrap();
    let tt = ctx.upload_f32(&tri, &[3, 80, 64, 64]).unwrap();
    let pt = ctx.upload_f32(&pts, &[n, 3]).unwrap();
    let ft = ctx.upload_f32(&feats, &[n, f]).unwrap();

    let q = ctx
        .run("query_triplane", |st| m.query_triplane(st, &tt, &pt))
        .unwrap();
    assert_eq!(q.shape, vec![n, 240]);
    let es = max_abs(&subset(&ctx.download_f32(&q).unwrap()), &want_sub);
    eprintln!("gpu triplane features (subset): max abs {es:.2e}");
    assert!(es < 1e-4, "triplane features {es}");

    for kernel in [GaussianMlpKernel::Fused, GaussianMlpKernel::FirstMatmul] {
        let t0 = std::time::Instant::now();
        let out = ctx
            .run("gaussian decoder", |st| {
                let tri = m.query_triplane(st, &tt, &pt)?;
                m.mlp.forward_with(st, &tri, &ft, &pt, kernel)
            })
            .unwrap();
        let got = [
            &out.xyz,
            &out.opacity,
            &out.scaling,
            &out.rotation,
            &out.shs,
        ];
        for ((name, want, tol), t) in want.iter().zip(got) {
            let e = max_abs(&ctx.download_f32(t).unwrap(), want);
            eprintln!("gpu {kernel:?} {name}: max abs {e:.2e}");
            assert!(e < *tol, "{kernel:?} {name}: {e}");
        }
        eprintln!("{kernel:?}: {:.0} ms", t0.elapsed().as_secs_f64() * 1e3);
    }

    // The public forward (the adapter's kernel choice); a repeated one recycles every buffer.
    let out = ctx
        .run("gaussian decoder", |st| m.forward(st, &tt, &pt, &ft))
        .unwrap();
    assert_eq!(out.shs.shape, vec![n, 16, 3]);
    assert_eq!(out.opacity.shape, vec![n, 1]);
    let shs = ctx.download_f32(&out.shs).unwrap();
    assert!(max_abs(&shs, &want[4].1) < 1e-4);
    drop(out);
    let before = ctx.pool_allocations();
    let out = ctx
        .run("gaussian decoder", |st| m.forward(st, &tt, &pt, &ft))
        .unwrap();
    assert_eq!(ctx.pool_allocations(), before, "second forward allocated");
    assert_eq!(max_abs(&ctx.download_f32(&out.shs).unwrap(), &shs), 0.0);

    let (ctri, cg) = w.forward_cpu(&tri, 64, 64, &pts, &feats);
    let ecs = max_abs(&subset(&ctri), &want_sub);
    eprintln!("cpu triplane features (subset): max abs {ecs:.2e}");
    assert!(ecs < 1e-4);
    let cpu = [&cg.xyz, &cg.opacity, &cg.scaling, &cg.rotation, &cg.shs];
    for ((name, want, tol), c) in want.iter().zip(cpu) {
        let e = max_abs(c, want);
        eprintln!("cpu {name}: max abs {e:.2e}");
        assert!(e < *tol, "cpu {name}: {e}");
    }
}

#[test]
fn bad_weights_and_inputs_are_errors() {
    let ctx = test_context();
    let tgs = SafeTensors::open(data("tiny_tgs.safetensors")).unwrap();
    let e = GaussianDecoderWeights::load(&VarBuilder::new(&tgs).pp("renderer.gs_net"))
        .err()
        .expect("must fail");
    assert!(
        e.to_string()
            .contains("renderer.gs_net.mlp_net.layers.0.weight"),
        "{e}"
    );
    let w = GaussianDecoderWeights::load(&VarBuilder::new(&tgs).pp("renderer")).unwrap();
    let m = w.upload(&ctx).unwrap();
    let tt = ctx
        .upload_f32(&vec![0.0; 3 * 40 * 8 * 8], &[3, 40, 8, 8])
        .unwrap();
    let pt = ctx.upload_f32(&[0.0; 6], &[2, 3]).unwrap();
    let ft = ctx.upload_f32(&vec![0.0; 2 * 133], &[2, 133]).unwrap();
    let e = ctx
        .run("gd", |st| m.forward(st, &tt, &pt, &ft).map(|_| ()))
        .expect_err("must fail");
    assert!(e.to_string().contains("[3, 80, H, W]"), "{e}");
    let tt = ctx
        .upload_f32(&vec![0.0; 3 * 80 * 8 * 8], &[3, 80, 8, 8])
        .unwrap();
    let ft = ctx.upload_f32(&vec![0.0; 2 * 132], &[2, 132]).unwrap();
    let e = ctx
        .run("gd", |st| m.forward(st, &tt, &pt, &ft).map(|_| ()))
        .expect_err("must fail");
    assert!(e.to_string().contains("[N, 133]"), "{e}");
}
