//! One camera-pose reader for both commands (`io::pose::read_camera_pose`): a pose file gets the same answer from
//! `grasp` (`GraspJob::frame`, then `frames::camera_to_world` as `Pipeline::run` applies it) and from
//! `grasp-cloud` (`cloud::load_input` of a depth image), and every refusal names the file and what was expected.

use std::path::{Path, PathBuf};

use tg_gpu::io::depth::Intrinsics;
use tg_gpu::io::npy::npy_bytes;
use tg_gpu::io::pose::{read_camera_pose, RIGID_TOL};
use tg_gpu::pipeline::cloud::{load_input, InputOptions};
use tg_gpu::pipeline::frames::camera_to_world;
use tg_gpu::pipeline::image::GraspJob;
use tg_gpu::weights::pth::PtDType;

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_pose_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_f64(path: &Path, shape: &[usize], v: &[f64]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, npy_bytes(PtDType::F64, shape, &bytes).unwrap()).unwrap();
}

/// Rotation about a unit axis by `a` rad (Rodrigues), row-major 4×4 with translation `t`.
fn pose(axis: [f64; 3], a: f64, t: [f64; 3]) -> [[f64; 4]; 4] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|v| v / n);
    let (s, c) = a.sin_cos();
    let k = 1.0 - c;
    [
        [c + x * x * k, x * y * k - z * s, x * z * k + y * s, t[0]],
        [y * x * k + z * s, c + y * y * k, y * z * k - x * s, t[1]],
        [z * x * k - y * s, z * y * k + x * s, c + z * z * k, t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn scaled(m: [[f64; 4]; 4], f: f64) -> [[f64; 4]; 4] {
    let mut m = m;
    for row in m.iter_mut().take(3) {
        for v in row.iter_mut().take(3) {
            *v *= f;
        }
    }
    m
}

/// Both commands' answer for a pose file: Ok or the error text.
fn both(dir: &Path, pose_file: &Path) -> [Result<(), String>; 2] {
    let image = dir.join("image.png");
    let depth = dir.join("depth.npy");
    let grasp = GraspJob {
        image,
        camera_pose: Some(pose_file.to_path_buf()),
        depth_scale: 1.0,
        ..Default::default()
    }
    .frame()
    .and_then(|f| camera_to_world(f.camera_pose.expect("a pose")).map(|_| ()))
    .map_err(|e| e.to_string());
    let cloud = load_input(
        &depth,
        &InputOptions {
            intrinsics: Some(Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 32.0,
                cy: 32.0,
            }),
            camera_pose: Some(pose_file.to_path_buf()),
            ..Default::default()
        },
    )
    .map(|_| ())
    .map_err(|e| e.to_string());
    [grasp, cloud]
}

#[test]
fn one_pose_file_one_answer_on_both_commands() {
    let d = tmp("both");
    image::RgbImage::from_pixel(64, 64, image::Rgb([120, 90, 60]))
        .save(d.join("image.png"))
        .unwrap();
    let depth: Vec<u8> = vec![0.8f32; 64 * 64]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(
        d.join("depth.npy"),
        npy_bytes(PtDType::F32, &[64, 64], &depth).unwrap(),
    )
    .unwrap();
    let good = pose([0.3, -1.0, 0.5], 0.9, [0.1, 0.2, 0.3]);
    let write = |name: &str, m: &[[f64; 4]; 4]| {
        let p = d.join(name);
        let flat: Vec<f64> = m.iter().flatten().copied().collect();
        write_f64(&p, &[4, 4], &flat);
        p
    };

    // A rigid pose: both accept it, and the reader returns it as written.
    let p = write("rigid.npy", &good);
    assert_eq!(both(&d, &p), [Ok(()), Ok(())]);
    let m = read_camera_pose(&p).unwrap();
    assert_eq!(tg_gpu::io::pose::to_rows(&m), good);

    // Rigid within the shared tolerance (1e-3) but not within the one `grasp` used to apply (1e-4): a 0.03 %
    // scale puts max |RᵀR − I| at 6e-4. Both commands now accept it (before, `grasp-cloud` did and `grasp` refused).
    assert_eq!(RIGID_TOL, 1e-3);
    let p = write("between.npy", &scaled(good, 1.0003));
    assert_eq!(both(&d, &p), [Ok(()), Ok(())]);
    // Just outside it (0.1 % scale: 2e-3): both refuse.
    let p = write("outside.npy", &scaled(good, 1.001));
    let [a, b] = both(&d, &p);
    for e in [a.unwrap_err(), b.unwrap_err()] {
        assert!(
            e.contains("outside.npy") && e.contains("not orthonormal"),
            "{e}"
        );
    }

    // Non-rigid files: both refuse, naming the file, what is wrong and what was expected.
    let mut reflect = good;
    for row in reflect.iter_mut().take(3) {
        row[2] = -row[2];
    }
    let mut last = good;
    last[3] = [0.0, 0.0, 0.1, 1.0];
    let mut nan = good;
    nan[1][3] = f64::NAN;
    for (name, m, want) in [
        ("scaled.npy", scaled(good, 1.01), "not orthonormal"),
        ("reflect.npy", reflect, "determinant"),
        ("last.npy", last, "last row"),
        ("nan.npy", nan, "non-finite"),
    ] {
        let p = write(name, &m);
        let [a, b] = both(&d, &p);
        for e in [a.unwrap_err(), b.unwrap_err()] {
            assert!(
                e.contains(name)
                    && e.contains("camera pose")
                    && e.contains("rigid")
                    && e.contains(want)
                    && e.contains("expected"),
                "{name}: {e}"
            );
        }
    }
    // Not a 4×4 array: both refuse, naming the file and the shape expected.
    let p = d.join("shape.npy");
    write_f64(&p, &[3, 4], &[0.0; 12]);
    let [a, b] = both(&d, &p);
    for e in [a.unwrap_err(), b.unwrap_err()] {
        assert!(e.contains("shape.npy") && e.contains("4×4"), "{e}");
    }
    std::fs::remove_dir_all(&d).ok();
}
