//! Issue 20, classes 3 and 6, against the built binary and the library: an input that is not geometry a
//! parallel-jaw gripper can act on is refused before the network with a message naming the input and the problem
//! (a cloud in millimetres or micrometres, all-zero or repeated points, a line; depths no sensor measures; absurd
//! object sizes and camera distances; target masks that select nothing or hold values other than 0/1; `.npz`
//! members of the wrong dtype or corrupt), nothing is written and no input is touched. Every `tg-gpu grasp` input
//! is validated before the weights are opened: the runs here give a weights path that does not exist, so an error
//! that names the input and not the weights proves the order.

mod common;

use common::cli::{fails, s, tg_code as tg};

use std::io::Write;
use std::path::{Path, PathBuf};

use tg_gpu::io::npy::npy_bytes;
use tg_gpu::weights::pth::PtDType;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_rel_geo_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn npy(dtype: PtDType, shape: &[usize], data: &[u8]) -> Vec<u8> {
    npy_bytes(dtype, shape, data).unwrap()
}

fn f32_npy(shape: &[usize], v: &[f32]) -> Vec<u8> {
    npy(PtDType::F32, shape, bytemuck::cast_slice(v))
}

fn write_npy(path: &Path, shape: &[usize], v: &[f32]) {
    std::fs::write(path, f32_npy(shape, v)).unwrap();
}

/// An `.npz` of the given members (name without `.npy`, bytes).
fn write_npz(path: &Path, members: &[(&str, Vec<u8>)]) {
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    for (name, b) in members {
        z.start_file(
            format!("{name}.npy"),
            zip::write::SimpleFileOptions::default(),
        )
        .unwrap();
        z.write_all(b).unwrap();
    }
    z.finish().unwrap();
}

/// A binary PLY of the points, with optional extra scalar vertex properties.
fn write_ply(path: &Path, pts: &[f32], extra: &[(&str, Vec<f32>)]) {
    use tg_gpu::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty};
    let n = pts.len() / 3;
    let mut el = PlyElement::new("vertex", n);
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        let v: Vec<f32> = (0..n).map(|i| pts[3 * i + c]).collect();
        el.push(PlyProperty::scalar_f32(name, &v)).unwrap();
    }
    for (name, v) in extra {
        el.push(PlyProperty::scalar_f32(name, v)).unwrap();
    }
    let ply = Ply {
        format: PlyFormat::BinaryLittleEndian,
        comments: vec![],
        elements: vec![el],
    };
    std::fs::write(path, ply.to_bytes().unwrap()).unwrap();
}

/// The shipped real scene (a tabletop in metres, 20000 points) and its target mask.
fn cloud() -> Vec<f32> {
    tg_gpu::io::npy::read_npy(&root().join("examples/cgn_005274/cloud.npy"))
        .unwrap()
        .to_f32()
}

fn example_mask() -> PathBuf {
    root().join("examples/cgn_005274/mask.npy")
}

fn scaled(k: f32) -> Vec<f32> {
    cloud().iter().map(|v| v * k).collect()
}

/// `grasp-cloud INPUT EXTRA... --cpu --out OUT` fails naming the input file and `names`.
fn cloud_fails(d: &Path, input: &Path, extra: &[&str], names: &[&str]) -> String {
    let out = d.join("g.json");
    let mut a = vec!["grasp-cloud", s(input), "--cpu", "--out", s(&out)];
    a.extend_from_slice(extra);
    let mut named = vec![input.file_name().unwrap().to_str().unwrap()];
    named.extend_from_slice(names);
    fails(&a, &named, &[&out], &[input])
}

#[test]
fn clouds_in_the_wrong_unit_or_without_a_surface_are_refused_for_every_format() {
    let d = tmp("units");
    let n = cloud().len() / 3;
    // The real scene in millimetres (±600 mm: inside the old ±1000 m bound) and centimetres, and ×1e-6.
    for (tag, k, want) in [
        ("mm", 1000.0, "millimetres"),
        ("cm", 100.0, "centimetres"),
        ("um", 1e-6, "too small"),
    ] {
        let p = d.join(format!("{tag}.npy"));
        write_npy(&p, &[n, 3], &scaled(k));
        cloud_fails(&d, &p, &[], &[want]);
    }
    // All zeros; 20000 copies of one point; 20000 rows of only 500 distinct points; a line.
    let p = d.join("zeros.npy");
    write_npy(&p, &[n, 3], &vec![0.0; 3 * n]);
    cloud_fails(&d, &p, &[], &["same point"]);
    let p = d.join("one.npy");
    write_npy(&p, &[n, 3], &[0.1, -0.2, 0.7].repeat(n));
    cloud_fails(&d, &p, &[], &["same point"]);
    let few: Vec<f32> = cloud()[..1500].repeat(n / 500);
    let p = d.join("few.npy");
    write_npy(&p, &[few.len() / 3, 3], &few);
    cloud_fails(&d, &p, &[], &["500 distinct", "2048"]);
    let line: Vec<f32> = (0..n)
        .flat_map(|i| {
            let t = i as f32 / n as f32;
            [0.3 * t, -0.2 * t, 0.6 + 0.1 * t]
        })
        .collect();
    let p = d.join("line.npy");
    write_npy(&p, &[n, 3], &line);
    cloud_fails(&d, &p, &[], &["line"]);
    // The same rule through PLY and the .npz scene.
    let p = d.join("mm.ply");
    write_ply(&p, &scaled(1000.0), &[]);
    cloud_fails(&d, &p, &[], &["millimetres"]);
    let p = d.join("mm.npz");
    write_npz(&p, &[("arr_0", f32_npy(&[1, n, 3], &scaled(1000.0)))]);
    cloud_fails(&d, &p, &[], &["millimetres"]);
    let p = d.join("zeros.npz");
    write_npz(&p, &[("arr_0", f32_npy(&[n, 3], &vec![0.0; 3 * n]))]);
    cloud_fails(&d, &p, &[], &["same point"]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn depths_no_sensor_measures_are_refused() {
    let d = tmp("depth");
    let k = ["--intrinsics", "50,50,32,32"];
    // 1e-40 m (an f32 subnormal: positive and finite, so it used to be a point).
    let p = d.join("d40.npy");
    write_npy(&p, &[64, 64], &vec![1e-40; 64 * 64]);
    cloud_fails(&d, &p, &k, &["1e-40", "below"]);
    // 1 mm everywhere in a 16-bit PNG.
    let p = d.join("d1mm.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(64, 64, image::Luma([1]))
        .save(&p)
        .unwrap();
    cloud_fails(&d, &p, &k, &["below"]);
    // A float .npy in millimetres (read as metres: 800 m).
    let p = d.join("dmm.npy");
    write_npy(&p, &[64, 64], &vec![800.0; 64 * 64]);
    cloud_fails(&d, &p, &k, &["millimetres"]);
    // A plausible depth through focal lengths that shrink the scene to micrometres: blamed on both.
    let p = d.join("d08.npy");
    write_npy(&p, &[64, 64], &vec![0.8; 64 * 64]);
    cloud_fails(
        &d,
        &p,
        &["--intrinsics", "1e8,1e8,32,32"],
        &["too small", "--intrinsics"],
    );
    // All NaN.
    let p = d.join("dnan.npy");
    write_npy(&p, &[64, 64], &vec![f32::NAN; 64 * 64]);
    cloud_fails(&d, &p, &k, &["no valid pixel"]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn target_masks_that_select_nothing_are_errors_on_every_source() {
    let d = tmp("masks");
    let n = cloud().len() / 3;
    let input = d.join("cloud.npy");
    write_npy(&input, &[n, 3], &cloud());
    // An all-false --mask.
    let m = d.join("none.npy");
    std::fs::write(&m, npy(PtDType::Bool, &[n], &vec![0u8; n])).unwrap();
    let out = d.join("g.json");
    fails(
        &[
            "grasp-cloud",
            s(&input),
            "--mask",
            s(&m),
            "--cpu",
            "--out",
            s(&out),
        ],
        &["none.npy", "selects no point"],
        &[&out],
        &[&input, &m],
    );
    // An all-zero --mask-property of a PLY.
    let p = d.join("cloud.ply");
    write_ply(&p, &cloud(), &[("target", vec![0.0; n])]);
    cloud_fails(
        &d,
        &p,
        &["--mask-property", "target"],
        &["target", "selects no point"],
    );
    // An all-zero --mask-image, and one whose target pixels all lack depth.
    let depth = d.join("depth.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(64, 64, |u, _| {
        image::Luma([if u < 32 { 0 } else { 800 }])
    })
    .save(&depth)
    .unwrap();
    let zero = d.join("zero.png");
    image::GrayImage::new(64, 64).save(&zero).unwrap();
    let left = d.join("left.png");
    image::GrayImage::from_fn(64, 64, |u, _| image::Luma([if u < 16 { 255 } else { 0 }]))
        .save(&left)
        .unwrap();
    for (mask, want) in [(&zero, "selects no pixel"), (&left, "valid depth")] {
        let msg = fails(
            &[
                "grasp-cloud",
                s(&depth),
                "--intrinsics",
                "50,50,32,32",
                "--mask-image",
                s(mask),
                "--cpu",
                "--out",
                s(&out),
            ],
            &[mask.file_name().unwrap().to_str().unwrap(), want],
            &[&out],
            &[&depth, mask],
        );
        assert!(!msg.contains("wrote"), "{msg}");
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn npz_members_follow_the_npy_rules_and_are_never_dropped() {
    let d = tmp("npz");
    let c = cloud();
    let n = c.len() / 3;
    let arr0 = f32_npy(&[1, n, 3], &c);
    let bool_mask: Vec<u8> = std::fs::read(example_mask()).unwrap();
    // arr_2 of object dtype (a pickled None), corrupt bytes, all false, fractions, NaN, ids.
    let object = {
        let mut h = format!("{{'descr': '|O', 'fortran_order': False, 'shape': ({n}, 1), }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&[0x80, 2, b'N', b'.']);
        b
    };
    let half: Vec<f32> = (0..n).map(|i| if i % 2 == 0 { 0.5 } else { 0.0 }).collect();
    let nan: Vec<f32> = (0..n)
        .map(|i| if i == 7 { f32::NAN } else { 1.0 })
        .collect();
    let ids: Vec<i64> = (0..n as i64).map(|i| i % 8).collect();
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("object", object, &["arr_2", "object"]),
        ("corrupt", b"not a npy at all".to_vec(), &["arr_2", "NUMPY"]),
        (
            "false",
            npy(PtDType::Bool, &[n, 1], &vec![0u8; n]),
            &["arr_2", "selects no point"],
        ),
        ("half", f32_npy(&[n, 1], &half), &["arr_2", "0/1"]),
        ("nan", f32_npy(&[n, 1], &nan), &["arr_2", "0/1"]),
        (
            "ids",
            npy(PtDType::I64, &[n, 1], bytemuck::cast_slice(&ids)),
            &["arr_2", "value 2", "0/1"],
        ),
    ];
    for (tag, arr2, want) in cases {
        let p = d.join(format!("m_{tag}.npz"));
        write_npz(&p, &[("arr_0", arr0.clone()), ("arr_2", arr2)]);
        cloud_fails(&d, &p, &[], want);
    }
    // The example's own bool mask as arr_2 is read (shape (N,) here), and a good scene loads.
    let p = d.join("good.npz");
    let mask_arr = tg_gpu::io::npy::parse_npy(&bool_mask, Path::new("m"));
    assert!(mask_arr.is_ok());
    write_npz(&p, &[("arr_0", arr0.clone()), ("arr_2", bool_mask)]);
    let sc = tg_gpu::pipeline::cloud::load_input(&p, &Default::default()).unwrap();
    assert_eq!(sc.mask.as_ref().map(|m| m.len()), Some(n));
    // arr_0 as int32 or bool: refused as a .npy cloud of that dtype is, with the same words.
    let mm: Vec<i32> = c.iter().map(|v| (v * 1000.0).round() as i32).collect();
    let bits: Vec<u8> = c.iter().map(|&v| (v > 0.0) as u8).collect();
    for (tag, b) in [
        ("i32", npy(PtDType::I32, &[n, 3], bytemuck::cast_slice(&mm))),
        ("bool", npy(PtDType::Bool, &[n, 3], &bits)),
    ] {
        let z = d.join(format!("c_{tag}.npz"));
        write_npz(&z, &[("arr_0", b.clone())]);
        let mz = cloud_fails(&d, &z, &[], &["dtype", "float32"]);
        let y = d.join(format!("c_{tag}.npy"));
        std::fs::write(&y, &b).unwrap();
        let my = cloud_fails(&d, &y, &[], &["dtype", "float32"]);
        let rule = |m: &str| {
            m[m.find("dtype").unwrap()..]
                .lines()
                .next()
                .unwrap()
                .to_string()
        };
        assert_eq!(rule(&mz), rule(&my), "one dtype rule for .npz and .npy");
    }
    // arr_3 (the world offset the scene was centred by, reported in the JSON): non-finite, absurd, misshapen.
    for (tag, v) in [
        ("nan", vec![f64::NAN, 0.0, 0.0]),
        ("huge", vec![1e30, 0.0, 0.0]),
        ("two", vec![0.1, 0.2]),
    ] {
        let p = d.join(format!("o_{tag}.npz"));
        let b = npy(PtDType::F64, &[v.len()], bytemuck::cast_slice(&v));
        write_npz(&p, &[("arr_0", arr0.clone()), ("arr_3", b)]);
        cloud_fails(&d, &p, &[], &["arr_3", "offset"]);
    }
    std::fs::remove_dir_all(&d).ok();
}

/// The library path every caller (the Python package's `GraspCloud.run` among them) goes through checks the
/// same geometry and the same target rule as the file loaders.
#[test]
fn library_scenes_get_the_same_checks() {
    use tg_gpu::pipeline::cloud::{prepare, Region, Scene};
    let scene = |points: Vec<f32>, mask: Option<Vec<bool>>| Scene {
        points: points.into(),
        mask: mask.map(Into::into),
        source: "<memory>".into(),
        world_offset: None,
    };
    let n = cloud().len() / 3;
    let e = prepare(&scene(scaled(1000.0), None), None, Region::Local)
        .expect_err("a cloud in millimetres was prepared");
    assert!(e.to_string().contains("millimetres"), "{e}");
    let e = prepare(&scene(vec![0.0; 3 * n], None), None, Region::Local)
        .expect_err("an all-zero cloud was prepared");
    assert!(e.to_string().contains("same point"), "{e}");
    let e = prepare(&scene(cloud(), Some(vec![false; n])), None, Region::Local)
        .expect_err("an empty target mask was prepared");
    assert!(e.to_string().contains("selects no point"), "{e}");
    // The real scene with its mask still passes.
    let m: Vec<bool> = tg_gpu::io::npy::read_npy(&example_mask())
        .unwrap()
        .to_f64()
        .iter()
        .map(|&v| v != 0.0)
        .collect();
    let p = prepare(&scene(cloud(), Some(m)), None, Region::Local).unwrap();
    assert!(p.points.len() / 3 >= 2048);
}

/// `tg-gpu grasp` with the tiny test image and a weights path that does not exist: every bad input below must
/// be the error (naming its flag or file), not the missing weights, so it was checked before them.
fn grasp_fails_first(d: &Path, extra: &[&str], names: &[&str]) -> String {
    let img = root().join("tests/data/tgs-tiny/input.png");
    let out = d.join("g.json");
    let missing = d.join("no_such_weights.safetensors");
    let mut a = vec![
        "grasp",
        s(&img),
        "--weights",
        s(&missing),
        "--dinov2",
        s(&missing),
        "--out",
        s(&out),
    ];
    a.extend_from_slice(extra);
    let inputs: Vec<PathBuf> = extra
        .iter()
        .map(PathBuf::from)
        .filter(|p| p.is_file())
        .collect();
    let mut ins: Vec<&Path> = inputs.iter().map(|p| p.as_path()).collect();
    ins.push(&img);
    let msg = fails(&a, names, &[&out], &ins);
    assert!(
        !msg.contains("no_such_weights"),
        "{a:?}: the weights were opened before the inputs were checked:\n{msg}"
    );
    msg
}

#[test]
fn grasp_scales_must_be_plausible() {
    let d = tmp("scales");
    for v in ["1e-300", "1e-5", "50", "inf", "NaN", "-0.1"] {
        grasp_fails_first(&d, &["--object-size", v], &["--object-size", "[0.01, 3]"]);
    }
    for v in ["1e-300", "500", "inf"] {
        grasp_fails_first(
            &d,
            &["--camera-distance", v],
            &["--camera-distance", "[0.01, 20]"],
        );
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn every_grasp_input_is_checked_before_the_weights() {
    let d = tmp("early");
    let img = root().join("tests/data/tgs-tiny/input.png");
    let (w, h) = image::image_dimensions(&img).unwrap();
    let (w, h) = (w as usize, h as usize);
    let dnan = d.join("dnan.npy");
    write_npy(&dnan, &[h, w], &vec![f32::NAN; w * h]);
    grasp_fails_first(&d, &["--depth", s(&dnan)], &["dnan.npy", "no valid pixel"]);
    let dzero = d.join("dzero.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(w as u32, h as u32)
        .save(&dzero)
        .unwrap();
    grasp_fails_first(
        &d,
        &["--depth", s(&dzero)],
        &["dzero.png", "no valid pixel"],
    );
    // A plausible depth made 1e-40 m by --depth-scale.
    let dok = d.join("dok.npy");
    write_npy(&dok, &[h, w], &vec![0.8; w * h]);
    grasp_fails_first(
        &d,
        &["--depth", s(&dok), "--depth-scale", "1e-40"],
        &["dok.npy", "--depth-scale", "below"],
    );
    // Depth only outside the object mask.
    let mask = d.join("mask.png");
    image::GrayImage::from_fn(w as u32, h as u32, |u, _| {
        image::Luma([if (u as usize) < w / 2 { 255 } else { 0 }])
    })
    .save(&mask)
    .unwrap();
    let dright = d.join("dright.npy");
    let right: Vec<f32> = (0..w * h)
        .map(|i| if i % w >= w / 2 { 0.8 } else { 0.0 })
        .collect();
    write_npy(&dright, &[h, w], &right);
    grasp_fails_first(
        &d,
        &["--mask", s(&mask), "--depth", s(&dright)],
        &["dright.npy", "under the object mask"],
    );
    // An all-zero object mask.
    let empty = d.join("empty.png");
    image::GrayImage::new(w as u32, h as u32)
        .save(&empty)
        .unwrap();
    grasp_fails_first(&d, &["--mask", s(&empty)], &["empty.png", "empty"]);
    // A camera pose that is not rigid.
    let pose = d.join("pose.npy");
    let mut m = [0f32; 16];
    m[0] = 2.0;
    m[5] = 1.0;
    m[10] = 1.0;
    m[15] = 1.0;
    write_npy(&pose, &[4, 4], &m);
    grasp_fails_first(&d, &["--camera-pose", s(&pose)], &["pose.npy", "rigid"]);
    // A rigid pose 1e6 m from the origin (grasp-cloud refuses it; grasp used to take it).
    let far = d.join("far.npy");
    let mut m = [0f32; 16];
    for i in 0..4 {
        m[5 * i] = 1.0;
    }
    m[3] = 1e6;
    write_npy(&far, &[4, 4], &m);
    grasp_fails_first(&d, &["--camera-pose", s(&far)], &["far.npy", "1000 m"]);
    std::fs::remove_dir_all(&d).ok();
}

/// A JPEG cut anywhere is an error (the decoder would pad the missing rows), as an image and as a mask.
#[test]
fn a_jpeg_cut_anywhere_is_an_error() {
    let d = tmp("jpeg");
    let full = d.join("full.jpg");
    image::RgbImage::from_fn(80, 64, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 4) as u8, 90])
    })
    .save(&full)
    .unwrap();
    tg_gpu::io::image::decode_file(&full).unwrap();
    let b = std::fs::read(&full).unwrap();
    for k in 1..20 {
        let keep = b.len() * k / 20;
        let t = d.join(format!("cut{keep}.jpg"));
        std::fs::write(&t, &b[..keep]).unwrap();
        let e = tg_gpu::io::image::decode_file(&t)
            .err()
            .unwrap_or_else(|| panic!("a JPEG cut to {keep} of {} bytes was accepted", b.len()));
        assert!(e.to_string().contains(s(&t)), "{e}");
    }
    std::fs::remove_dir_all(&d).ok();
}

/// `--no-collision` does what its help says on the geometric path too (it used to change nothing there): the
/// open-hand test refuses some of the shipped scene's grasps, so more pass the checks without it, and the GPU
/// scorer (whose kernels always test the hand) hands the checks to the CPU.
#[test]
fn no_collision_skips_the_open_hand_test_on_every_path() {
    let d = tmp("nocoll");
    let input = root().join("examples/cgn_005274/cloud.npy");
    let mask = example_mask();
    let run = |tag: &str, extra: &[&str]| -> (serde_json::Value, String) {
        let out = d.join(format!("{tag}.json"));
        let mut a = vec![
            "grasp-cloud",
            s(&input),
            "--mask",
            s(&mask),
            "--out",
            s(&out),
            "--deterministic",
        ];
        a.extend_from_slice(extra);
        let (code, msg) = tg(&a);
        assert_eq!(code, Some(0), "{a:?}\n{msg}");
        let doc = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        (doc, msg)
    };
    let ok = |v: &serde_json::Value| v["post"]["geometric_ok"].as_u64().unwrap();
    let (with, _) = run("with", &["--cpu"]);
    let (without, _) = run("without", &["--cpu", "--no-collision"]);
    assert!(
        ok(&without) > ok(&with),
        "--no-collision: {} grasps passed the checks, {} with the collision test",
        ok(&without),
        ok(&with)
    );
    // Forcing the GPU scorer: the checks still skip the hand test (on the CPU), with the same counts as the CPU
    // checks on the same network output up to the network's float differences between the two backends.
    let (gpu, msg) = run("gpu", &["--gpu-scoring", "--no-collision"]);
    assert!(
        msg.contains("without the open-hand collision test"),
        "{msg}"
    );
    let (gpu_with, _) = run("gpu_with", &["--gpu-scoring"]);
    assert!(
        ok(&gpu) > ok(&gpu_with),
        "{} vs {}",
        ok(&gpu),
        ok(&gpu_with)
    );
    std::fs::remove_dir_all(&d).ok();
}
