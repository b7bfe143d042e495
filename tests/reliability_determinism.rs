//! Issue 13 item 12: the same input gives byte-identical outputs across processes on the same adapter.
//! `grasp-cloud --deterministic` (CPU reference: the GPU forward takes several times longer on lavapipe, `bench grasp`; the
//! soak test repeats GPU forwards where a hardware adapter is present) → JSON, graspnet `.npy`, `--dump`, PNG;
//! `render` on the GPU adapter and on the CPU → colour and depth PNGs; `grasp --png-3d` → its views.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_rel_det_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run_ok(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Run `make(dir)` twice, each in its own process and output directory; every file must be byte-identical.
fn twice(tag: &str, names: &[&str], make: impl Fn(&Path) -> Vec<String>) {
    let a = tmp(&format!("{tag}_a"));
    let b = tmp(&format!("{tag}_b"));
    for d in [&a, &b] {
        let args = make(d);
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        run_ok(&args);
    }
    for n in names {
        let (x, y) = (
            std::fs::read(a.join(n)).unwrap(),
            std::fs::read(b.join(n)).unwrap(),
        );
        assert!(!x.is_empty(), "{tag}: {n} is empty");
        assert!(
            x == y,
            "{tag}: {n} differs between two runs ({} vs {} bytes)",
            x.len(),
            y.len()
        );
    }
    eprintln!(
        "{tag}: {} outputs byte-identical across two processes",
        names.len()
    );
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}

#[test]
fn grasp_cloud_outputs_are_byte_identical() {
    let cloud = root().join("examples/cgn_005274/cloud.npy");
    let mask = root().join("examples/cgn_005274/mask.npy");
    twice(
        "grasp",
        &["g.json", "g.npy", "d.safetensors", "v.png"],
        |d| {
            [
                "grasp-cloud",
                cloud.to_str().unwrap(),
                "--mask",
                mask.to_str().unwrap(),
                "--cpu",
                "--deterministic",
                "--out",
                d.join("g.json").to_str().unwrap(),
                "--npy",
                d.join("g.npy").to_str().unwrap(),
                "--dump",
                d.join("d.safetensors").to_str().unwrap(),
                "--png",
                d.join("v.png").to_str().unwrap(),
            ]
            .iter()
            .map(|s| s.to_string())
            .collect()
        },
    );
}

#[test]
fn render_pngs_are_byte_identical() {
    let scene = root().join("tests/data/render/tgs_subset4096.ply");
    for cpu in [false, true] {
        twice(
            if cpu { "render_cpu" } else { "render_gpu" },
            &["r_000.png", "r_001.png", "z_000.png", "z_001.png"],
            |d| {
                let mut a: Vec<String> = [
                    "render",
                    scene.to_str().unwrap(),
                    "--tgs-layout",
                    "--width",
                    "72",
                    "--height",
                    "56",
                    "--turntable",
                    "2",
                    "--out",
                    d.join("r.png").to_str().unwrap(),
                    "--depth",
                    d.join("z.png").to_str().unwrap(),
                ]
                .iter()
                .map(|s| s.to_string())
                .collect();
                if cpu {
                    a.push("--cpu".into());
                }
                a
            },
        );
    }
}

/// `grasp IMAGE --png-3d --turntable 2` on the tiny fixture: both views byte-identical across two processes (the
/// views are drawn on the CPU from the frame's readback, here its Gaussians, the default source; the JSON holds
/// timings, so it is not compared).
#[test]
fn grasp_png_3d_views_are_byte_identical() {
    let tiny = root().join("tests/data/tgs-tiny");
    twice("grasp_png3d", &["v_000.png", "v_001.png"], |d| {
        [
            "grasp",
            tiny.join("input.png").to_str().unwrap(),
            "--weights",
            tiny.join("tiny_tgs.safetensors").to_str().unwrap(),
            "--dinov2",
            tiny.join("tiny_dinov2_pg.safetensors").to_str().unwrap(),
            "--camera-distance",
            "0.5",
            "--out",
            d.join("g.json").to_str().unwrap(),
            "--png-3d",
            d.join("v.png").to_str().unwrap(),
            "--turntable",
            "2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    });
}
