//! The two 25-number condition-camera vectors and the intrinsics against the goldens (spec §1.3).

use std::path::Path;

use tg_gpu::models::tgs::camera::CondCamera;
use tg_gpu::weights::SafeTensors;

fn goldens() -> SafeTensors {
    SafeTensors::open(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tgs-tiny/goldens.safetensors"),
    )
    .unwrap()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max)
}

#[test]
fn camera_vectors_match_goldens() {
    let g = goldens();
    let cam = CondCamera::default();
    // f32 rounding of f = 126/tan 20° and of f/252: allow 1 ulp-ish.
    let k: Vec<f32> = cam.intrinsics().iter().flatten().copied().collect();
    assert!(max_abs(&k, &g.get_f32("intrinsic_cond", &[3, 3]).unwrap()) < 1e-4);
    let kn: Vec<f32> = cam.intrinsics_normed().iter().flatten().copied().collect();
    assert!(max_abs(&kn, &g.get_f32("intrinsic_normed_cond", &[3, 3]).unwrap()) < 1e-6);
    let c2w: Vec<f32> = cam.c2w_cv().iter().flatten().copied().collect();
    assert_eq!(max_abs(&c2w, &g.get_f32("c2w_cond", &[4, 4]).unwrap()), 0.0);
    let e_main = max_abs(&cam.vec_main(), &g.get_f32("cam_vec_main", &[25]).unwrap());
    let e_pg = max_abs(&cam.vec_pg(), &g.get_f32("cam_vec_pg", &[25]).unwrap());
    assert!(e_main < 1e-6 && e_pg < 1e-6, "main {e_main}, pg {e_pg}");
    // Spec values.
    assert!((cam.intrinsics()[0][0] - 346.1822).abs() < 1e-3);
    assert!((cam.intrinsics_normed()[0][0] - 1.3737387).abs() < 1e-6);
    assert_eq!(&cam.vec_pg()[9..13], &[0.0, 0.0, 1.0, 1.9]);
    assert_eq!(&cam.vec_main()[9..13], &[0.0, 0.0, -1.0, 1.9]);
}

#[test]
fn options_change_the_vectors_and_bad_values_are_errors() {
    let cam = CondCamera::new(2.5, 30.0, 252).unwrap();
    assert_eq!(cam.vec_main()[12], 2.5);
    let want = 0.5 / (15f64.to_radians()).tan();
    assert!((cam.vec_main()[0] as f64 - want).abs() < 1e-6);
    assert!(CondCamera::new(-1.0, 40.0, 252).is_err());
    assert!(CondCamera::new(1.9, 180.0, 252).is_err());
    assert!(CondCamera::new(f32::NAN, 40.0, 252).is_err());
}
