//! `tg-gpu render`: PNGs from the TGS fixture (GPU and CPU agree), turntables, and bad input → exit ≠ 0, a message
//! naming the problem, and no PNG left behind.

use std::path::{Path, PathBuf};
use std::process::Command;

const SCENE: &str = "tests/data/render/tgs_subset4096.ply";

fn tg() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tg-gpu"));
    c.env(
        "TG_GPU_ADAPTER",
        std::env::var("TG_GPU_ADAPTER").unwrap_or_else(|_| "auto".into()),
    );
    c
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg-gpu-render-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn pngs(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn run_ok(args: &[&str]) -> String {
    let out = tg().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn run_err(args: &[&str]) -> String {
    let out = tg().args(args).output().unwrap();
    let e = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(e.contains("error:") && !e.contains("panicked"), "{e}");
    e
}

#[test]
fn render_cli_writes_pngs_gpu_and_cpu_agree() {
    let d = tmp("ok");
    let gpu = d.join("gpu.png");
    let cpu = d.join("cpu.png");
    let common = [
        "--width",
        "64",
        "--height",
        "48",
        "--tgs-layout",
        "--azimuth",
        "-20",
        "--elevation",
        "10",
    ];
    let mut a = vec!["render", SCENE, "--out", gpu.to_str().unwrap()];
    a.extend(common);
    run_ok(&a);
    let mut b = vec!["render", SCENE, "--out", cpu.to_str().unwrap(), "--cpu"];
    b.extend(common);
    run_ok(&b);
    let ig = image::open(&gpu).unwrap().to_rgb8();
    let ic = image::open(&cpu).unwrap().to_rgb8();
    assert_eq!(ig.dimensions(), (64, 48));
    // 8-bit truncation of nearly identical floats: at most one level apart.
    let maxd = ig
        .as_raw()
        .iter()
        .zip(ic.as_raw())
        .map(|(x, y)| (*x as i32 - *y as i32).abs())
        .max()
        .unwrap();
    assert!(maxd <= 1, "GPU and CPU PNGs differ by {maxd} levels");
    // The object is there: white background, darker object pixels.
    assert!(ig.as_raw().iter().filter(|&&v| v < 200).count() > 100);
    // Turntable with alpha and a black background.
    let tt = d.join("spin.png");
    let s = run_ok(&[
        "render",
        SCENE,
        "--out",
        tt.to_str().unwrap(),
        "--width",
        "32",
        "--height",
        "32",
        "--turntable",
        "3",
        "--alpha",
        "--background",
        "0,0,0",
    ]);
    assert_eq!(s.lines().count(), 3, "{s}");
    let names = pngs(&d);
    let _ = &names;
    for k in 0..3 {
        assert!(names.contains(&format!("spin_{k:03}.png")), "{names:?}");
    }
    let f = image::open(d.join("spin_001.png")).unwrap();
    assert!(f.color().has_alpha());
    // Depth: 16-bit millimetres; the object sits around the 1.9 m orbit radius (it spans about ±1 m).
    let dp = d.join("depth.png");
    run_ok(&[
        "render",
        SCENE,
        "--out",
        d.join("c.png").to_str().unwrap(),
        "--depth",
        dp.to_str().unwrap(),
        "--width",
        "32",
        "--height",
        "32",
        "--tgs-layout",
    ]);
    let dimg = image::open(&dp).unwrap().to_luma16();
    let covered: Vec<u16> = dimg.as_raw().iter().copied().filter(|&v| v > 0).collect();
    assert!(covered.len() > 50, "{} covered depth pixels", covered.len());
    assert!(
        covered.iter().all(|&v| (800..3000).contains(&v)),
        "{:?}",
        &covered[..8]
    );
    // A camera inside the object (distance 0.05): defined result, Gaussians too near are dropped; still succeeds.
    run_ok(&[
        "render",
        SCENE,
        "--out",
        d.join("inside.png").to_str().unwrap(),
        "--width",
        "16",
        "--height",
        "16",
        "--distance",
        "0.05",
    ]);
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
}

#[test]
fn render_cli_bad_input_fails_cleanly_without_partial_png() {
    let d = tmp("bad");
    let out = d.join("x.png");
    let o = out.to_str().unwrap();
    let bytes = std::fs::read(SCENE).unwrap();
    // Truncated binary PLY.
    let trunc = d.join("trunc.ply");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let e = run_err(&[
        "render",
        trunc.to_str().unwrap(),
        "--out",
        o,
        "--width",
        "16",
        "--height",
        "16",
    ]);
    assert!(e.contains("trunc.ply") && e.contains("truncated"), "{e}");
    // Malformed header.
    let junk = d.join("junk.ply");
    std::fs::write(
        &junk,
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flaot x\nend_header\n1\n",
    )
    .unwrap();
    let e = run_err(&["render", junk.to_str().unwrap(), "--out", o]);
    assert!(e.contains("junk.ply") && e.contains("flaot"), "{e}");
    // Missing property and NaN.
    let nop = d.join("noop.ply");
    std::fs::write(&nop, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n").unwrap();
    let e = run_err(&["render", nop.to_str().unwrap(), "--out", o]);
    assert!(e.contains("noop.ply") && e.contains("opacity"), "{e}");
    let hdr = "ply\nformat ascii 1.0\nelement vertex 1\n".to_string()
        + &[
            "x", "y", "z", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2",
            "rot_3",
        ]
        .iter()
        .map(|p| format!("property float {p}\n"))
        .collect::<String>()
        + "end_header\n";
    let nan = d.join("nan.ply");
    std::fs::write(&nan, hdr.clone() + "0 nan 0 0 -3 -3 -3 1 0 0 0\n").unwrap();
    let e = run_err(&["render", nan.to_str().unwrap(), "--out", o]);
    assert!(e.contains("nan.ply") && e.contains("vertex.y"), "{e}");
    // Empty scene.
    let empty = d.join("empty.ply");
    std::fs::write(&empty, hdr.replace("vertex 1", "vertex 0")).unwrap();
    let e = run_err(&["render", empty.to_str().unwrap(), "--out", o]);
    assert!(e.contains("no Gaussians"), "{e}");
    // Missing file, zero-sized image, bad options.
    assert!(run_err(&["render", "does/not/exist.ply", "--out", o]).contains("exist.ply"));
    assert!(run_err(&["render", SCENE, "--out", o, "--width", "0"]).contains("non-zero"));
    assert!(run_err(&["render", SCENE, "--out", o, "--fov", "180"]).contains("field of view"));
    assert!(run_err(&["render", SCENE, "--out", o, "--distance", "-1"]).contains("distance"));
    assert!(
        run_err(&["render", SCENE, "--out", o, "--background", "1,2"]).contains("--background")
    );
    assert!(run_err(&["render", SCENE, "--out", o, "--turntable", "0"]).contains("turntable"));
    assert!(
        run_err(&["render", SCENE, "--out", d.join("x.jpg").to_str().unwrap()]).contains(".png")
    );
    // Output directory that does not exist.
    let e = run_err(&[
        "render",
        SCENE,
        "--out",
        d.join("no/dir/x.png").to_str().unwrap(),
        "--width",
        "8",
        "--height",
        "8",
        "--cpu",
    ]);
    assert!(e.contains("x.png"), "{e}");
    // Nothing was written by any failing run: only the inputs are in the directory.
    let names = pngs(&d);
    assert!(names.iter().all(|n| n.ends_with(".ply")), "{names:?}");
}
