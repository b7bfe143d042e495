//! `tg-gpu grasp-cloud` end to end (CPU reference backend, so it runs in seconds on any machine) and its error paths:
//! bad inputs exit non-zero with an error naming the problem and leave no output file. Plus the pipeline pieces that
//! need no network: the reference's subsampling, centring, depth lifting and every post-processing step.

mod common;

use common::cli::tg_ok as tg;

use std::path::{Path, PathBuf};

use tg_gpu::grasp::postprocess::{collides, postprocess, rotation_angle_deg, PostOptions};
use tg_gpu::io::depth::Intrinsics;
use tg_gpu::io::npy::{npy_bytes, read_npy, write_npy_f32};
use tg_gpu::ops::build_grasps::{build_grasps_cpu, GripperParams, GRASP_STRIDE};
use tg_gpu::pipeline::cloud::{load_input, prepare, InputOptions, Region, Scene};
use tg_gpu::weights::pth::PtDType;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_cgn_cli_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scene_points() -> Vec<f32> {
    read_npy(&root().join("examples/cgn_005274/cloud.npy"))
        .unwrap()
        .to_f32()
}

#[test]
fn cgn_cli_bad_inputs_fail_cleanly() {
    let d = tmp("bad");
    let out = d.join("g.json");
    let outs = out.to_str().unwrap().to_string();
    let run = |input: &Path, extra: &[&str]| {
        let mut a = vec![
            "grasp-cloud",
            input.to_str().unwrap(),
            "--cpu",
            "--out",
            &outs,
        ];
        a.extend_from_slice(extra);
        let r = tg(&a);
        assert!(!out.exists(), "no output file after a failure: {}", r.1);
        r
    };
    let cases: Vec<(&str, Vec<f32>, usize, &str)> = vec![
        ("empty.npy", vec![], 3, "empty"),
        (
            "few.npy",
            scene_points()[..3 * 1000].to_vec(),
            3,
            "at least 2048",
        ),
        ("six.npy", scene_points()[..6 * 3000].to_vec(), 6, "N×3"),
        (
            "nan.npy",
            {
                let mut p = scene_points();
                p[3 * 777 + 1] = f32::NAN;
                p
            },
            3,
            "non-finite",
        ),
        (
            "inf.npy",
            {
                let mut p = scene_points();
                p[5] = f32::INFINITY;
                p
            },
            3,
            "non-finite",
        ),
    ];
    for (name, pts, cols, expect) in &cases {
        let p = d.join(name);
        write_npy_f32(&p, &[pts.len() / cols, *cols], pts).unwrap();
        let (ok, msg) = run(&p, &[]);
        assert!(
            !ok && msg.contains(expect),
            "{name}: expected `{expect}` in: {msg}"
        );
    }
    // Truncated .npy.
    let good = d.join("good.npy");
    write_npy_f32(&good, &[20000, 3], &scene_points()).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let tr = d.join("trunc.npy");
    std::fs::write(&tr, &bytes[..bytes.len() - 100]).unwrap();
    let (ok, msg) = run(&tr, &[]);
    assert!(
        !ok && msg.contains("truncated") && msg.contains("trunc.npy"),
        "{msg}"
    );
    // Not a .npy at all.
    let junk = d.join("junk.npy");
    std::fs::write(&junk, b"hello").unwrap();
    let (ok, msg) = run(&junk, &[]);
    assert!(!ok && msg.contains("junk.npy"), "{msg}");
    // Wrong-length mask.
    let m = d.join("mask.npy");
    std::fs::write(
        &m,
        npy_bytes(PtDType::Bool, &[19999], &vec![1u8; 19999]).unwrap(),
    )
    .unwrap();
    let (ok, msg) = run(&good, &["--mask", m.to_str().unwrap()]);
    assert!(
        !ok && msg.contains("mask") && msg.contains("20000"),
        "{msg}"
    );
    // Missing input, unknown type, depth PNG without intrinsics.
    let (ok, msg) = run(&d.join("nope.npy"), &[]);
    assert!(!ok && msg.contains("nope.npy"), "{msg}");
    let (ok, msg) = run(&d.join("x.xyz"), &[]);
    assert!(!ok && msg.contains(".xyz"), "{msg}");
    let png = d.join("depth.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(8, 8, image::Luma([800]))
        .save(&png)
        .unwrap();
    let (ok, msg) = run(&png, &[]);
    assert!(!ok && msg.contains("intrinsics"), "{msg}");
    // Weights with a missing tensor.
    let src = std::fs::read(root().join("weights/cgn_pytorch_0.4.3.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&src).unwrap();
    let ts: Vec<tg_gpu::weights::pth::PthTensor> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n != "set_abstract_msg.2.1.conv.local_nn.1.0.bias")
        .map(|(name, t)| tg_gpu::weights::pth::PthTensor {
            name,
            dtype: if t.dtype() == safetensors::Dtype::F32 {
                PtDType::F32
            } else {
                PtDType::I64
            },
            shape: t.shape().to_vec(),
            data: t.data().to_vec(),
        })
        .collect();
    let bw = d.join("bad_weights.safetensors");
    std::fs::write(
        &bw,
        tg_gpu::weights::pth::safetensors_bytes(&ts, &[]).unwrap(),
    )
    .unwrap();
    let (ok, msg) = run(&good, &["--weights", bw.to_str().unwrap()]);
    assert!(
        !ok && msg.contains("set_abstract_msg.2.1.conv.local_nn.1.0.bias"),
        "{msg}"
    );
    // Bad option values.
    let (ok, msg) = run(&good, &["--threshold", "nan"]);
    assert!(!ok, "{msg}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn cgn_cli_grasp_cloud_on_bundled_scene() {
    let d = tmp("ok");
    let (json, npy, dump, png) = (
        d.join("g.json"),
        d.join("g.npy"),
        d.join("d.safetensors"),
        d.join("v.png"),
    );
    let (ok, msg) = tg(&[
        "grasp-cloud",
        root()
            .join("examples/cgn_005274/cloud.npy")
            .to_str()
            .unwrap(),
        "--mask",
        root()
            .join("examples/cgn_005274/mask.npy")
            .to_str()
            .unwrap(),
        "--cpu",
        "--top-k",
        "5",
        "--out",
        json.to_str().unwrap(),
        "--npy",
        npy.to_str().unwrap(),
        "--dump",
        dump.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ]);
    assert!(ok, "{msg}");
    eprintln!("{msg}");
    assert!(
        msg.contains("best grasps") && msg.contains("timings"),
        "{msg}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let gs = v["grasps"].as_array().unwrap();
    assert!(!gs.is_empty() && gs.len() <= 5, "{} grasps", gs.len());
    let mask = read_npy(&root().join("examples/cgn_005274/mask.npy"))
        .unwrap()
        .to_f64();
    let mut prev = f64::INFINITY;
    for g in gs {
        let s = g["score"].as_f64().unwrap();
        // The score is the ranking score (confidence × geometric terms, grasp::postprocess), sorted best first.
        assert!(s > 0.0 && s <= prev, "sorted by score");
        prev = s;
        assert!(
            mask[g["input_row"].as_u64().unwrap() as usize] != 0.0,
            "contact on the target mask"
        );
        // contact = t + d·a ± (w/2)·b (the near one of the two measured surfaces on the closing line), R
        // orthonormal with columns b, a×b, a.
        let p: Vec<Vec<f64>> = g["pose"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                r.as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect()
            })
            .collect();
        let a: Vec<f64> = (0..3).map(|r| p[r][2]).collect();
        let b: Vec<f64> = (0..3).map(|r| p[r][0]).collect();
        let w = g["signed_width"].as_f64().unwrap();
        let off = |sign: f64| {
            (0..3)
                .map(|r| p[r][3] + 0.1034 * a[r] + sign * w / 2.0 * b[r])
                .zip(0..3)
                .map(|(c, r)| (c - g["contact"][r].as_f64().unwrap()).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            off(-1.0).min(off(1.0)) < 1e-5,
            "contact on the closing line"
        );
        let dot: f64 = (0..3).map(|r| a[r] * b[r]).sum();
        assert!(dot.abs() < 1e-5);
    }
    let n = read_npy(&npy).unwrap();
    assert_eq!(n.shape, vec![gs.len(), 17]);
    let rows = n.to_f64();
    assert!((rows[0] - gs[0]["score"].as_f64().unwrap()).abs() < 1e-6);
    let db = std::fs::read(&dump).unwrap();
    let st = safetensors::SafeTensors::deserialize(&db).unwrap();
    for (name, shape) in [
        ("sampled_input_rows", vec![2048]),
        ("logit", vec![2048]),
        ("approach", vec![2048, 3]),
        ("baseline", vec![2048, 3]),
        ("width_signed", vec![2048]),
        ("grasps", vec![2048, 4, 4]),
    ] {
        assert_eq!(st.tensor(name).unwrap().shape(), &shape[..], "{name}");
    }
    assert!(image::open(&png).unwrap().width() > 100);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn cgn_subsampling_as_reference() {
    let base = scene_points();
    // 25000 points: the scene plus 5000 shifted copies.
    let mut pts = base.clone();
    pts.extend(
        base[..15000]
            .iter()
            .enumerate()
            .map(|(i, v)| v + if i % 3 == 2 { 0.3 } else { 0.0 }),
    );
    let scene = Scene {
        points: pts.clone().into(),
        mask: None,
        source: "t".into(),
        world_offset: None,
    };
    let a = prepare(&scene, Some(7), Region::Full).unwrap();
    let b = prepare(&scene, Some(7), Region::Full).unwrap();
    let c = prepare(&scene, Some(8), Region::Full).unwrap();
    assert_eq!(a.rows.len(), 20000);
    assert_eq!(a.rows, b.rows, "same seed, same choice");
    assert_ne!(a.rows, c.rows, "another seed, another choice");
    assert!(
        !a.rows.contains(&24999),
        "the last row is never drawn (reference's range(N-1))"
    );
    let mut s = a.rows.clone();
    s.sort_unstable();
    s.dedup();
    assert_eq!(s.len(), 20000, "no repeats");
    assert!(
        a.rows.windows(2).any(|w| w[0] > w[1]),
        "kept in draw order, not sorted"
    );
    // Centring: mean of the kept points subtracted (here the copies shift z), and ≤20000 clouds keep their order.
    assert!(a.mean[2].abs() > 0.01);
    let mz: f64 = a.points.chunks(3).map(|p| p[2] as f64).sum::<f64>() / 20000.0;
    assert!(mz.abs() < 1e-5);
    let small = Scene {
        points: base.clone().into(),
        mask: None,
        source: "t".into(),
        world_offset: None,
    };
    let p = prepare(&small, None, Region::Full).unwrap();
    assert_eq!(
        p.points, base,
        "an already-centred cloud is used bit for bit"
    );
    assert_eq!(p.rows, (0..20000).collect::<Vec<_>>());
}

#[test]
fn cgn_depth_image_to_cloud() {
    let d = tmp("depth");
    let (w, h) = (64u32, 48u32);
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        image::Luma([if x == 0 && y == 0 {
            0
        } else {
            800 + (x as u16)
        }])
    });
    let p = d.join("d.png");
    img.save(&p).unwrap();
    let mimg = image::GrayImage::from_fn(w, h, |x, _| image::Luma([if x < 10 { 255 } else { 0 }]));
    let mp = d.join("m.png");
    mimg.save(&mp).unwrap();
    let k: Intrinsics = "100,100,32,24".parse().unwrap();
    let s = load_input(
        &p,
        &InputOptions {
            intrinsics: Some(k),
            mask_image: Some(mp.clone()),
            ..Default::default()
        },
    );
    // 64×48 − 1 invalid pixel = 3071 points ≥ 2048.
    let s = s.unwrap();
    assert_eq!(s.points.len() / 3, 3071);
    // Pixel (u=10, v=24) is point 9 of row 24 after skipping pixel (0,0): z = 0.810, x = (10−32)·z/100, y = 0.
    let i = 24 * 64 - 1 + 10;
    let z = 0.810f64;
    assert!((s.points[3 * i + 2] as f64 - z).abs() < 1e-6);
    assert!((s.points[3 * i] as f64 - (10.0 - 32.0) * z / 100.0).abs() < 1e-6);
    assert!(s.points[3 * i + 1].abs() < 1e-7);
    let m = s.mask.unwrap();
    assert!(!m[i] && m[i - 1], "mask follows the image (x < 10)");
    // Mask image of another size → error naming it.
    let small = image::GrayImage::new(8, 8);
    let sp = d.join("small.png");
    small.save(&sp).unwrap();
    let e = load_input(
        &p,
        &InputOptions {
            intrinsics: Some(k),
            mask_image: Some(sp),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("small.png"), "{e}");
    // 8-bit depth PNG is refused; bad intrinsics string.
    let e = load_input(
        &mp,
        &InputOptions {
            intrinsics: Some(k),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("16-bit"), "{e}");
    assert!("1,2,3".parse::<Intrinsics>().is_err());
    std::fs::remove_dir_all(&d).ok();
}

/// Synthetic head outputs → grasps with chosen approach/baseline, to drive each post-processing step.
/// (contact, baseline, approach, logit)
type SynthGrasp = ([f32; 3], [f32; 3], [f32; 3], f32);

fn synth(items: &[SynthGrasp]) -> (Vec<f32>, Vec<f32>) {
    let mut heads = Vec::new();
    let mut pts = Vec::new();
    for (c, b, a, logit) in items {
        heads.extend([*logit, b[0], b[1], b[2], a[0], a[1], a[2], 0.02]);
        pts.extend(c);
    }
    (
        build_grasps_cpu(&heads, &pts, GripperParams::default()),
        pts,
    )
}

#[test]
fn cgn_postprocess_steps() {
    let down = [0.0, 0.0, -1.0];
    let x = [1.0, 0.0, 0.0];
    let y = [0.0, 1.0, 0.0];
    let (g, _) = synth(&[
        ([0.0, 0.0, 0.0], x, down, 3.0),                 // 0: best
        ([0.003, 0.0, 0.0], x, down, 2.0), // 1: near-duplicate of 0 (3 mm < DEFAULT_NMS_DIST) → NMS
        ([0.003, 0.0, 0.0], y, down, 1.5), // 2: same place, rotated 90° → kept by NMS
        ([0.3, 0.0, 0.0], x, down, 0.0),   // 3: conf 0.5 exactly → fails strict threshold
        ([-0.3, 0.0, 0.0], [-1.0, 0.0, 0.0], down, 1.0), // 4: off-mask
        ([0.6, 0.0, 0.0], x, down, 2.5),   // 5: collides with an obstacle
    ]);
    // Obstacle inside grasp 5's palm: the palm spans z ∈ [−0.026, 0.066] above t = c + 0.1034·(0,0,1) + …
    let t5 = [
        g[5 * GRASP_STRIDE + 19],
        g[5 * GRASP_STRIDE + 23],
        g[5 * GRASP_STRIDE + 27],
    ];
    let cloud = vec![t5[0] + 0.05, t5[1], t5[2] - 0.03]; // palm-local z = +0.03 (approach is −z)
    assert!(collides(&g, 5, &cloud));
    assert!(!collides(&g, 0, &cloud));
    let mask = vec![true, true, true, true, false, true];
    let o = PostOptions {
        top_k: 0,
        ..Default::default()
    };
    let (keep, st) = postprocess(&g, Some(&mask), &cloud, &o);
    assert_eq!(keep, vec![0, 2], "{st:?}");
    assert_eq!(
        (
            st.after_threshold,
            st.after_mask,
            st.after_collision,
            st.after_nms
        ),
        (5, 4, 3, 2)
    );
    // Each step off in turn.
    let (k, _) = postprocess(
        &g,
        Some(&mask),
        &cloud,
        &PostOptions {
            nms: false,
            top_k: 0,
            ..Default::default()
        },
    );
    assert_eq!(k, vec![0, 1, 2]);
    let (k, _) = postprocess(
        &g,
        Some(&mask),
        &cloud,
        &PostOptions {
            collision: false,
            top_k: 0,
            ..Default::default()
        },
    );
    assert_eq!(k, vec![0, 5, 2]);
    let (k, _) = postprocess(
        &g,
        Some(&mask),
        &cloud,
        &PostOptions {
            mask_filter: false,
            top_k: 0,
            ..Default::default()
        },
    );
    assert_eq!(k, vec![0, 2, 4]);
    let (k, _) = postprocess(
        &g,
        None,
        &cloud,
        &PostOptions {
            threshold: None,
            nms: false,
            collision: false,
            top_k: 0,
            ..Default::default()
        },
    );
    assert_eq!(
        k,
        vec![0, 5, 1, 2, 4, 3],
        "sorted by score, nothing filtered"
    );
    let (k, _) = postprocess(
        &g,
        None,
        &cloud,
        &PostOptions {
            top_k: 1,
            ..Default::default()
        },
    );
    assert_eq!(k, vec![0]);
    // Rotation distance: identical 0°, baseline flip (same jaw pose) 0°, 90° about the approach.
    let r = |i: usize| tg_gpu::grasp::postprocess::pose(&g, i).0;
    assert!(rotation_angle_deg(&r(0), &r(1)) < 1e-3);
    assert!(
        rotation_angle_deg(&r(0), &r(4)) < 1e-2,
        "baseline flip is the same parallel-jaw grasp"
    );
    assert!((rotation_angle_deg(&r(0), &r(2)) - 90.0).abs() < 1e-2);
}

/// The wheel's scene files are read directly (cloud `arr_0[0]`, target mask `arr_2`), when the wheel is present.
#[test]
fn cgn_cli_reads_wheel_scene_npz() {
    let Some(wheel) = common::cgn_wheel() else {
        eprintln!("SKIPPED: cgn-pytorch wheel not found (set TG_GPU_CGN_WHEEL)");
        return;
    };
    let d = tmp("npz");
    let npz = d.join("005274.npz");
    {
        let mut z = zip::ZipArchive::new(std::fs::File::open(&wheel).unwrap()).unwrap();
        let mut f = z.by_name("cgn_pytorch/scenes/005274.npz").unwrap();
        std::io::copy(&mut f, &mut std::fs::File::create(&npz).unwrap()).unwrap();
    }
    let s = load_input(&npz, &InputOptions::default()).unwrap();
    assert_eq!(s.points, scene_points());
    let m = s.mask.unwrap();
    assert_eq!(
        m.iter().filter(|&&b| b).count(),
        1940,
        "spec §5: 1940 target points in 005274"
    );
    let off = s.world_offset.unwrap();
    assert!((off[2] - 0.30885).abs() < 1e-4);
    let json = d.join("g.json");
    let (ok, msg) = tg(&[
        "grasp-cloud",
        npz.to_str().unwrap(),
        "--cpu",
        "--out",
        json.to_str().unwrap(),
    ]);
    assert!(ok, "{msg}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert!(
        v["post"]["after_mask"].as_u64() < v["post"]["after_threshold"].as_u64(),
        "the scene's own mask is applied"
    );
    std::fs::remove_dir_all(&d).ok();
}

/// PLY clouds (ascii and binary, through `io::ply`) with the mask as a vertex scalar property.
#[test]
fn cgn_ply_input_with_mask_property() {
    use tg_gpu::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty, ScalarType};
    let d = tmp("ply");
    let pts = scene_points();
    let mask = read_npy(&root().join("examples/cgn_005274/mask.npy"))
        .unwrap()
        .to_f64();
    let n = pts.len() / 3;
    for (fmt, name) in [
        (PlyFormat::Ascii, "a.ply"),
        (PlyFormat::BinaryLittleEndian, "b.ply"),
    ] {
        let mut v = PlyElement::new("vertex", n);
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            let col: Vec<f32> = (0..n).map(|i| pts[3 * i + k]).collect();
            v.push(PlyProperty::scalar_f32(axis, &col)).unwrap();
        }
        v.push(PlyProperty::scalar("target", ScalarType::U8, mask.clone()))
            .unwrap();
        let ply = Ply {
            format: fmt,
            comments: vec![],
            elements: vec![v],
        };
        let p = d.join(name);
        ply.write(&p).unwrap();
        let o = InputOptions {
            mask_property: Some("target".into()),
            ..Default::default()
        };
        let s = load_input(&p, &o).unwrap();
        let worst = s
            .points
            .iter()
            .zip(&pts)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst <= 1e-6, "{name}: max coordinate error {worst}");
        if fmt == PlyFormat::BinaryLittleEndian {
            assert_eq!(s.points, pts, "binary PLY is exact");
        }
        let m = s.mask.unwrap();
        assert_eq!(m.iter().filter(|&&b| b).count(), 1940);
        let e = load_input(
            &p,
            &InputOptions {
                mask_property: Some("nope".into()),
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("nope") && e.to_string().contains(name),
            "{e}"
        );
    }
    // A truncated binary PLY → error naming the file; --mask-property on a .npy input is refused.
    let b = std::fs::read(d.join("b.ply")).unwrap();
    let t = d.join("t.ply");
    std::fs::write(&t, &b[..b.len() / 2]).unwrap();
    assert!(load_input(&t, &InputOptions::default())
        .unwrap_err()
        .to_string()
        .contains("t.ply"));
    let np = root().join("examples/cgn_005274/cloud.npy");
    assert!(load_input(
        &np,
        &InputOptions {
            mask_property: Some("target".into()),
            ..Default::default()
        }
    )
    .is_err());
    std::fs::remove_dir_all(&d).ok();
}

/// A 1.2 m × 1.2 m table (30k points) with a 6 cm box on it (mask), plus one far-away mask outlier.
fn table_scene() -> Scene<'static> {
    let mut r = tg_gpu::rng::Rng::new(11);
    let mut pts = Vec::new();
    let mut mask = Vec::new();
    for _ in 0..30000 {
        pts.extend([r.range(-0.6, 0.6), r.range(-0.6, 0.6), 0.0]);
    }
    mask.resize(30000, false);
    for _ in 0..3000 {
        pts.extend([
            0.2 + r.range(-0.03, 0.03),
            -0.1 + r.range(-0.03, 0.03),
            r.range(0.0, 0.06),
        ]);
    }
    mask.resize(33000, true);
    pts.extend([-0.5, 0.5, 0.0]); // a mislabelled point far from the object
    mask.push(true);
    Scene {
        points: pts.into(),
        mask: Some(mask.into()),
        source: "table".into(),
        world_offset: None,
    }
}

#[test]
fn cgn_local_region_around_the_target() {
    let scene = table_scene();
    let p = prepare(&scene, None, Region::Local).unwrap();
    let pts = &scene.points;
    let m = scene.mask.as_ref().unwrap();
    // The box extent is 0.06 → 2× = 0.12, clamped up to the 0.3 m minimum: the cube is centre ± 0.15.
    let c = [0.2f32, -0.1, 0.03];
    for &row in &p.rows {
        for k in 0..3 {
            assert!(
                (pts[3 * row + k] - c[k]).abs() < 0.15 + 2e-3,
                "row {row} outside the local cube"
            );
        }
    }
    let in_cube = (0..pts.len() / 3)
        .filter(|&i| (0..3).all(|k| (pts[3 * i + k] - c[k]).abs() < 0.145))
        .count();
    assert!(
        p.rows.len() >= in_cube && p.rows.len() < 20000,
        "every point well inside the cube is kept ({} of {in_cube}), no subsampling",
        p.rows.len()
    );
    let on_target = p.rows.iter().filter(|&&r| m[r]).count();
    assert_eq!(on_target, 3000, "every box point kept, the outlier not");
    assert!(p.seed.is_none(), "no subsampling, no seed");
    // Full: the whole cloud, subsampled; the target keeps only its share.
    let f = prepare(&scene, None, Region::Full).unwrap();
    assert_eq!(f.rows.len(), 20000);
    assert!(f.rows.iter().filter(|&&r| m[r]).count() < 2500);
    // Without a mask, Local is Full.
    let mut bare = scene.clone();
    bare.mask = None;
    assert_eq!(
        prepare(&bare, Some(3), Region::Local).unwrap().rows,
        prepare(&bare, Some(3), Region::Full).unwrap().rows
    );
}

#[test]
fn cgn_sparse_local_region_falls_back_to_the_whole_cloud() {
    // Ten target points: the 0.3 m cube around them holds about 1900 table points, fewer than the network's
    // first sampling level (2048), so the network sees the whole cloud rather than failing.
    let mut scene = table_scene();
    scene.points.to_mut().truncate(3 * 30010);
    scene.mask.as_mut().unwrap().to_mut().truncate(30010);
    let p = prepare(&scene, None, Region::Local).unwrap();
    let full = prepare(&scene, None, Region::Full).unwrap();
    assert_eq!(p.rows, full.rows);
    assert_eq!(p.rows.len(), 20000);
}

#[test]
fn cgn_default_seed_follows_the_content() {
    let mut scene = table_scene();
    scene.mask = None;
    let a = prepare(&scene, None, Region::Full).unwrap();
    let b = prepare(&scene, None, Region::Full).unwrap();
    assert_eq!(a.rows, b.rows, "one input, one answer");
    scene.points.to_mut()[0] += 1e-3;
    let c = prepare(&scene, None, Region::Full).unwrap();
    assert_ne!(a.seed, c.seed, "another cloud draws another subset");
}

/// `grasp-cloud` on the GPU: the geometric checks in the network's submission (`--gpu-scoring`; on a software
/// adapter the default runs them on the CPU after the network) give the same grasps — same samples and ranks,
/// poses within 1e-6, scores within 1e-4 (the GPU's terms are within 2e-5 of the CPU's, `kernels_grasp_score`) —
/// and the printout says which ran where.
#[test]
fn cgn_cli_gpu_scoring_equals_cpu_checks() {
    let d = tmp("gpu_scoring");
    let ex = root().join("examples/cgn_005274");
    let (cloud, mask) = (ex.join("cloud.npy"), ex.join("mask.npy"));
    let out = |name: &str| d.join(name).to_str().unwrap().to_string();
    let base = [
        "grasp-cloud",
        cloud.to_str().unwrap(),
        "--mask",
        mask.to_str().unwrap(),
        "--deterministic",
    ];
    let (a_out, b_out) = (out("a.json"), out("b.json"));
    let mut a = base.to_vec();
    a.extend(["--out", &a_out, "--gpu-scoring"]);
    let (ok, msg) = tg(&a);
    assert!(ok, "{msg}");
    assert!(msg.contains("grasp checks: GPU"), "{msg}");
    // The same network (the WGSL kernels, forced where the adapter is a software one) with the checks on the CPU.
    let mut b = base.to_vec();
    b.extend(["--out", &b_out, "--gpu-kernels"]);
    let (ok, msg) = tg(&b);
    assert!(ok, "{msg}");
    assert!(msg.contains("backend: GPU"), "{msg}");
    let read = |p: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
    };
    let (ja, jb) = (read(&a_out), read(&b_out));
    let (ga, gb) = (
        ja["grasps"].as_array().unwrap(),
        jb["grasps"].as_array().unwrap(),
    );
    assert!(!ga.is_empty());
    assert_eq!(ga.len(), gb.len());
    assert_eq!(ja["post"], jb["post"], "the same counts at every step");
    let flat = |g: &serde_json::Value| -> Vec<f64> {
        g["pose"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
            .collect()
    };
    for (x, y) in ga.iter().zip(gb) {
        assert_eq!(x["sample_index"], y["sample_index"]);
        let d = flat(x)
            .iter()
            .zip(flat(y))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(d <= 1e-6, "pose off by {d}");
        let ds = (x["score"].as_f64().unwrap() - y["score"].as_f64().unwrap()).abs();
        assert!(ds <= 1e-4, "score off by {ds}");
    }
    std::fs::remove_dir_all(&d).ok();
}

/// `auto` runs the network where this machine runs it faster: the CPU reference on a software adapter (the banner
/// says so and names the adapter), the kernels on a hardware one; `--gpu-kernels` forces the kernels. The default
/// run on a software adapter gives `--cpu`'s grasps exactly.
#[test]
fn cgn_cli_auto_backend_follows_the_adapter() {
    let d = tmp("auto_backend");
    let ex = root().join("examples/cgn_005274");
    let (cloud, mask) = (ex.join("cloud.npy"), ex.join("mask.npy"));
    let out = |name: &str| d.join(name).to_str().unwrap().to_string();
    let base = [
        "grasp-cloud",
        cloud.to_str().unwrap(),
        "--mask",
        mask.to_str().unwrap(),
        "--deterministic",
    ];
    let (auto_out, cpu_out) = (out("auto.json"), out("cpu.json"));
    let mut a = base.to_vec();
    a.extend(["--out", &auto_out]);
    let (ok, auto_msg) = tg(&a);
    assert!(ok, "{auto_msg}");
    let software = tg_gpu::gpu::Context::from_env().unwrap().is_software();
    if software {
        assert!(
            auto_msg.contains("backend: CPU reference (auto:")
                && auto_msg.contains("--gpu-kernels"),
            "{auto_msg}"
        );
        let mut c = base.to_vec();
        c.extend(["--out", &cpu_out, "--cpu"]);
        let (ok, msg) = tg(&c);
        assert!(ok, "{msg}");
        assert_eq!(
            std::fs::read(&auto_out).unwrap(),
            std::fs::read(&cpu_out).unwrap(),
            "auto on a software adapter is the CPU reference"
        );
    } else {
        assert!(auto_msg.contains("backend: GPU"), "{auto_msg}");
    }
    std::fs::remove_dir_all(&d).ok();
}
