//! Issue 13 against the built binary: every bad input exits non-zero (never 101, never "panicked"), names the input,
//! leaves no output file and leaves every input byte for byte as it was. Plus the output rules: outputs checked
//! before any work, never an input, only regular files replaced, symlinks written through, all or nothing.

mod common;

use common::cli::s;

use std::path::{Path, PathBuf};
use std::process::Command;

use tg_gpu::io::npy::npy_bytes;
use tg_gpu::weights::pth::PtDType;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_rel_cli_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `common::cli::fails`, and no temp file left in the output directories either.
fn fails(args: &[&str], names: &[&str], outputs: &[&Path], inputs: &[&Path]) -> String {
    let msg = common::cli::fails(args, names, outputs, inputs);
    // No temp file left behind in the output directories either.
    for o in outputs {
        if let Some(d) = o.parent().filter(|d| d.is_dir()) {
            for e in std::fs::read_dir(d).unwrap() {
                let n = e.unwrap().file_name().to_string_lossy().into_owned();
                assert!(
                    !n.ends_with(".tmp"),
                    "{args:?}: temp {n} left in {}",
                    d.display()
                );
            }
        }
    }
    msg
}

fn write_npy(path: &Path, shape: &[usize], v: &[f32]) {
    std::fs::write(
        path,
        npy_bytes(PtDType::F32, shape, bytemuck::cast_slice(v)).unwrap(),
    )
    .unwrap();
}

/// A `.npy` whose header claims `shape` but which holds only `body` bytes.
fn forged_npy(path: &Path, shape: &str, body: usize) {
    let mut h = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    b.extend(std::iter::repeat_n(0u8, body));
    std::fs::write(path, b).unwrap();
}

fn cloud() -> Vec<f32> {
    tg_gpu::io::npy::read_npy(&root().join("examples/cgn_005274/cloud.npy"))
        .unwrap()
        .to_f32()
}

#[test]
fn crashes_1_to_3_are_clean_errors() {
    let d = tmp("crash");
    let out = d.join("g.json");
    let grasp = |input: &Path, extra: &[&str]| {
        let mut a = vec!["grasp-cloud", s(input), "--cpu", "--out", s(&out)];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |input: &Path, extra: &[&str], names: &[&str]| {
        let a = grasp(input, extra);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        fails(&a, names, &[&out], &[input])
    };
    // 1. Huge coordinates: a cloud ×1e30, and tiny focal lengths on a depth image.
    let huge: Vec<f32> = cloud().iter().map(|v| v * 1e30).collect();
    let p = d.join("huge.npy");
    write_npy(&p, &[huge.len() / 3, 3], &huge);
    let m = run(&p, &[], &["huge.npy", "1000 m"]);
    assert!(m.contains("point 0"), "{m}");
    let p = d.join("depth.npy");
    write_npy(&p, &[64, 64], &vec![0.8f32; 64 * 64]);
    // Focal lengths this small are refused as intrinsics when parsed (issue 20); small but plausible ones still
    // lift the depth to points beyond 1000 m, blamed on the depth file.
    run(
        &p,
        &["--intrinsics", "1e-30,1e-30,32,32"],
        &["--intrinsics", "fx,fy > 0"],
    );
    run(
        &p,
        &["--intrinsics", "1e-5,1e-5,32,32"],
        &["depth.npy", "1000 m"],
    );
    // 2. An .npz whose arr_0 has shape (0, N, 3).
    let p = d.join("empty.npz");
    {
        use std::io::Write;
        let mut z = zip::ZipWriter::new(std::fs::File::create(&p).unwrap());
        z.start_file("arr_0.npy", zip::write::SimpleFileOptions::default())
            .unwrap();
        z.write_all(&npy_bytes(PtDType::F32, &[0, 5000, 3], &[]).unwrap())
            .unwrap();
        z.finish().unwrap();
    }
    run(&p, &[], &["empty.npz", "empty"]);
    // 3. Shape products that overflow: (2³¹, 2³¹) as a depth image, (2⁶², 3) as a cloud.
    let p = d.join("wide.npy");
    forged_npy(&p, "(2147483648, 2147483648)", 64);
    run(
        &p,
        &["--intrinsics", "500,500,32,32"],
        &["wide.npy", "too large"],
    );
    let p = d.join("long.npy");
    forged_npy(&p, "(4611686018427387904, 3)", 64);
    run(&p, &[], &["long.npy", "too large"]);
    // Malformed headers that used to slice out of range: ')' before '(' and an empty descr.
    let p = d.join("hdr.npy");
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    let h = "{'descr': '', 'fortran_order': False, 'shape': )3, 2(, }\n";
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    std::fs::write(&p, b).unwrap();
    run(&p, &[], &["hdr.npy"]);
    // An ASCII PLY announcing 10¹⁸ vertices, and a zero-property element with 10¹⁸ rows.
    let p = d.join("count.ply");
    std::fs::write(
        &p,
        "ply\nformat ascii 1.0\nelement vertex 1000000000000000000\nproperty float x\nproperty float y\n\
         property float z\nend_header\n0 0 0\n",
    )
    .unwrap();
    run(&p, &[], &["count.ply"]);
    let p = d.join("empty_el.ply");
    std::fs::write(
        &p,
        "ply\nformat ascii 1.0\nelement junk 1000000000000000000\nelement vertex 1\nproperty float x\n\
         property float y\nproperty float z\nend_header\n0 0 0\n",
    )
    .unwrap();
    run(&p, &[], &["empty_el.ply"]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bench_sizes_and_reps_are_checked_first() {
    fails(
        &[
            "bench", "matmul", "--m", "100000", "--n", "100000", "--k", "100000",
        ],
        &["--m 100000", "GB"],
        &[],
        &[],
    );
    fails(&["bench", "matmul", "--reps", "0"], &["--reps"], &[], &[]);
}

#[test]
fn camera_pose_must_be_rigid() {
    let d = tmp("pose");
    let depth = d.join("depth.npy");
    write_npy(&depth, &[64, 64], &vec![0.8f32; 64 * 64]);
    let out = d.join("g.json");
    let mut flip = [0f32; 16];
    for (i, v) in [1.0, 1.0, -1.0, 1.0].iter().enumerate() {
        flip[5 * i] = *v;
    }
    let mut nan = flip;
    nan[0] = 1.0;
    nan[10] = 1.0;
    nan[3] = f32::NAN;
    for (tag, m) in [("zero", [0f32; 16]), ("flip", flip), ("nan", nan)] {
        let pose = d.join(format!("{tag}.npy"));
        write_npy(&pose, &[4, 4], &m);
        fails(
            &[
                "grasp-cloud",
                s(&depth),
                "--intrinsics",
                "500,500,32,32",
                "--camera-pose",
                s(&pose),
                "--cpu",
                "--out",
                s(&out),
            ],
            &[&format!("{tag}.npy"), "rigid"],
            &[&out],
            &[&depth, &pose],
        );
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn outputs_are_checked_before_any_work() {
    let d = tmp("plan");
    let input = d.join("cloud.npy");
    std::fs::copy(root().join("examples/cgn_005274/cloud.npy"), &input).unwrap();
    let out = d.join("g.json");
    let base = ["grasp-cloud", s(&input), "--cpu", "--out", s(&out)];
    let with = |extra: &[&str]| -> Vec<String> {
        base.iter().chain(extra).map(|x| x.to_string()).collect()
    };
    let check = |extra: &[&str], names: &[&str], outs: &[&Path]| {
        let a = with(extra);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        let t = std::time::Instant::now();
        let m = fails(&a, names, outs, &[&input]);
        // Refused before the network: well under the seconds a CPU forward takes.
        assert!(
            t.elapsed().as_secs_f64() < 5.0,
            "{a:?} took {:?}",
            t.elapsed()
        );
        m
    };
    let nodir = d.join("nodir/x.png");
    check(
        &["--png", s(&nodir)],
        &["nodir", "--png", "does not exist"],
        &[&out],
    );
    // An output that is the input, directly, through a symlink and through a hard link.
    check(
        &["--npy", s(&input)],
        &["--npy", "cloud.npy", "input"],
        &[&out],
    );
    let link = d.join("link.npy");
    std::os::unix::fs::symlink(&input, &link).unwrap();
    check(&["--npy", s(&link)], &["link.npy", "input"], &[&out]);
    let hard = d.join("hard.npy");
    std::fs::hard_link(&input, &hard).unwrap();
    check(&["--dump", s(&hard)], &["hard.npy", "input"], &[&out]);
    // Two outputs that are the same file.
    let png = d.join("v.png");
    check(
        &["--png", s(&png), "--dump", s(&png)],
        &["v.png", "another output"],
        &[&out, &png],
    );
    // Targets that are not regular files are refused, never replaced.
    let dir_out = d.join("adir.png");
    std::fs::create_dir(&dir_out).unwrap();
    check(&["--png", s(&dir_out)], &["adir.png", "directory"], &[&out]);
    let fifo = d.join("fifo.png");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    check(&["--png", s(&fifo)], &["fifo.png", "FIFO"], &[&out]);
    let ro = d.join("ro.png");
    std::fs::write(&ro, b"keep").unwrap();
    let mut perm = std::fs::metadata(&ro).unwrap().permissions();
    perm.set_readonly(true);
    std::fs::set_permissions(&ro, perm).unwrap();
    check(&["--png", s(&ro)], &["ro.png", "read-only"], &[&out]);
    assert_eq!(std::fs::read(&ro).unwrap(), b"keep");
    // render and convert: the input as the output.
    let ply = d.join("scene.ply");
    std::fs::write(&ply, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    let ply_png = d.join("scene.png");
    std::os::unix::fs::symlink(&ply, &ply_png).unwrap();
    fails(
        &["render", s(&ply), "--out", s(&ply_png), "--cpu"],
        &["scene.png", "input"],
        &[],
        &[&ply],
    );
    let nodir_depth = d.join("nodir/depth.png");
    let r_out = d.join("r.png");
    fails(
        &[
            "render",
            s(&ply),
            "--out",
            s(&r_out),
            "--depth",
            s(&nodir_depth),
            "--cpu",
        ],
        &["nodir", "--depth"],
        &[&r_out],
        &[&ply],
    );
    let pth = d.join("x.pth");
    std::fs::write(&pth, b"not a zip").unwrap();
    fails(
        &["convert", s(&pth), s(&pth)],
        &["x.pth", "input"],
        &[],
        &[&pth],
    );
    let pth_link = d.join("y.safetensors");
    std::os::unix::fs::symlink(&pth, &pth_link).unwrap();
    fails(
        &["convert", s(&pth), s(&pth_link)],
        &["y.safetensors", "input"],
        &[],
        &[&pth],
    );
    std::fs::remove_dir_all(&d).ok();
}

/// `grasp --png-3d [--turntable N] [--png-3d-source S]`: every bad output or flag is refused by the plan, before the weights are read or a
/// GPU opened, naming the flag or file, with nothing written (no frame of a turntable either).
#[test]
fn grasp_png_3d_outputs_are_checked_before_any_work() {
    let d = tmp("png3d");
    let tiny = root().join("tests/data/tgs-tiny");
    let (img, tgs, dino) = (
        tiny.join("input.png"),
        tiny.join("tiny_tgs.safetensors"),
        tiny.join("tiny_dinov2_pg.safetensors"),
    );
    let out = d.join("g.json");
    let v = d.join("v.png");
    let frames: Vec<PathBuf> = (0..3).map(|k| d.join(format!("v_{k:03}.png"))).collect();
    let base = [
        "grasp",
        s(&img),
        "--weights",
        s(&tgs),
        "--dinov2",
        s(&dino),
        "--out",
        s(&out),
    ];
    let check = |extra: &[&str], names: &[&str]| {
        let a: Vec<&str> = base.iter().chain(extra).copied().collect();
        let t = std::time::Instant::now();
        let mut outs: Vec<&Path> = vec![&out, &v];
        outs.extend(frames.iter().map(|p| p.as_path()));
        let m = fails(&a, names, &outs, &[&img]);
        assert!(!m.contains("adapter:"), "{a:?} reached the GPU: {m}");
        assert!(
            t.elapsed().as_secs_f64() < 5.0,
            "{a:?} took {:?}",
            t.elapsed()
        );
    };
    check(
        &["--png-3d", s(&v), "--turntable", "0"],
        &["--turntable 0", "at least 1"],
    );
    check(
        &["--png-3d", s(&v), "--turntable", "100000"],
        &["--turntable 100000", "at most 3600"],
    );
    check(&["--turntable", "3"], &["--turntable", "no --png-3d"]);
    check(
        &["--png-3d-source", "cloud"],
        &["--png-3d-source", "no --png-3d"],
    );
    check(
        &["--png-3d", s(&v), "--png-3d-source", "mesh"],
        &["--png-3d-source", "mesh"],
    );
    check(
        &["--png-3d", s(&d.join("v.jpg"))],
        &["--png-3d", "v.jpg", ".png"],
    );
    check(
        &["--png-3d", s(&d.join("nodir/v.png"))],
        &["nodir", "--png-3d", "does not exist"],
    );
    check(
        &["--png-3d", s(&v), "--png", s(&v)],
        &["v.png", "another output"],
    );
    // A turntable frame is the --png picture.
    check(
        &[
            "--png-3d",
            s(&v),
            "--turntable",
            "3",
            "--png",
            s(&frames[1]),
        ],
        &["v_001.png", "another output"],
    );
    // The last frame's path is a directory: refused, and no earlier frame is written.
    std::fs::create_dir(&frames[2]).unwrap();
    let a: Vec<&str> = base
        .iter()
        .chain(&["--png-3d", s(&v), "--turntable", "3"])
        .copied()
        .collect();
    fails(
        &a,
        &["v_002.png", "directory"],
        &[&out, &frames[0], &frames[1]],
        &[&img],
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn atomic_writer_rules() {
    use tg_gpu::outputs::{write_atomic, OutputPlan};
    let d = tmp("atomic");
    // A symlink target: the file it points to is replaced, the link stays a link.
    let real = d.join("real.json");
    std::fs::write(&real, b"old").unwrap();
    let link = d.join("link.json");
    std::os::unix::fs::symlink("real.json", &link).unwrap();
    write_atomic(&link, b"new").unwrap();
    assert_eq!(std::fs::read(&real).unwrap(), b"new");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    // A dangling symlink: the file is created where it points.
    let dangling = d.join("dangling.json");
    std::os::unix::fs::symlink("made.json", &dangling).unwrap();
    write_atomic(&dangling, b"x").unwrap();
    assert_eq!(std::fs::read(d.join("made.json")).unwrap(), b"x");
    // A planted file at a predictable temp name is not followed: the old `.NAME.tmp<PID>` scheme is gone, and any
    // temp is created with O_EXCL under a random name.
    let victim = d.join("victim");
    std::fs::write(&victim, b"safe").unwrap();
    let target = d.join("out.bin");
    std::os::unix::fs::symlink(
        &victim,
        d.join(format!(".out.bin.tmp{}", std::process::id())),
    )
    .unwrap();
    write_atomic(&target, b"data").unwrap();
    assert_eq!(std::fs::read(&victim).unwrap(), b"safe");
    assert_eq!(std::fs::read(&target).unwrap(), b"data");
    // Errors name the user's path.
    let e = write_atomic(&d.join("nodir/f.bin"), b"x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("nodir/f.bin") && !e.contains(".tmp"), "{e}");
    let e = write_atomic(Path::new("/dev/null"), b"x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("/dev/null") && e.contains("device"), "{e}");
    // All or nothing: the second output fails to stage, the first is not written.
    let a = d.join("a.json");
    let b = d.join("nodir/b.json");
    let mut plan = OutputPlan::new();
    plan.output("--a", &a).output("--b", &b);
    assert!(plan.check().is_err());
    plan.put(&a, b"1").unwrap();
    assert!(plan.put(&b, b"2").is_err());
    drop(plan);
    assert!(!a.exists());
    // Committing with an output never produced writes nothing either.
    let mut plan = OutputPlan::new();
    plan.output("--a", &a).output("--c", d.join("c.json"));
    plan.check().unwrap();
    plan.put(&a, b"1").unwrap();
    assert!(plan.commit().is_err());
    assert!(!a.exists());
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_input_is_refused_not_accepted_silently() {
    let d = tmp("silent");
    let out = d.join("g.json");
    let cloud_p = d.join("cloud.npy");
    std::fs::copy(root().join("examples/cgn_005274/cloud.npy"), &cloud_p).unwrap();
    let run = |input: &Path, extra: &[&str], names: &[&str], inputs: &[&Path]| {
        let mut a = vec!["grasp-cloud", s(input), "--cpu", "--out", s(&out)];
        a.extend_from_slice(extra);
        let mut ins = vec![input];
        ins.extend_from_slice(inputs);
        fails(&a, names, &[&out], &ins)
    };
    // --intrinsics on an N×3 cloud; depth-only options on a cloud.
    run(
        &cloud_p,
        &["--intrinsics", "500,500,32,32"],
        &["cloud.npy", "N×3"],
        &[],
    );
    let pose = d.join("pose.npy");
    write_npy(
        &pose,
        &[4, 4],
        &[
            1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ],
    );
    run(
        &cloud_p,
        &["--camera-pose", s(&pose)],
        &["--camera-pose", "depth"],
        &[&pose],
    );
    run(
        &cloud_p,
        &["--mask-image", s(&pose)],
        &["--mask-image", "depth"],
        &[],
    );
    // An int8 cloud.
    let i8p = d.join("int8.npy");
    std::fs::write(
        &i8p,
        npy_bytes(PtDType::I8, &[3000, 3], &vec![1u8; 9000]).unwrap(),
    )
    .unwrap();
    run(&i8p, &[], &["int8.npy", "dtype"], &[]);
    // Float masks and a mask of value 7.
    let fm = d.join("fmask.npy");
    write_npy(&fm, &[20000], &vec![1.0; 20000]);
    run(
        &cloud_p,
        &["--mask", s(&fm)],
        &["fmask.npy", "bool"],
        &[&fm],
    );
    let m7 = d.join("mask7.npy");
    std::fs::write(
        &m7,
        npy_bytes(PtDType::U8, &[20000], &vec![7u8; 20000]).unwrap(),
    )
    .unwrap();
    run(
        &cloud_p,
        &["--mask", s(&m7)],
        &["mask7.npy", "value 7"],
        &[&m7],
    );
    // NaN in a --mask-property.
    let ply = d.join("nanmask.ply");
    let pts = cloud();
    let mut body = String::from(
        "ply\nformat ascii 1.0\nelement vertex 3000\nproperty float x\nproperty float y\nproperty float z\n\
         property float target\nend_header\n",
    );
    for i in 0..3000 {
        let m = if i == 5 {
            "nan".to_string()
        } else {
            "1".to_string()
        };
        body += &format!("{} {} {} {m}\n", pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]);
    }
    std::fs::write(&ply, body).unwrap();
    run(
        &ply,
        &["--mask-property", "target"],
        &["nanmask.ply", "target", "NaN"],
        &[],
    );
    // Options: each message names its option.
    run(&cloud_p, &["--threshold", "2"], &["--threshold 2"], &[]);
    run(&cloud_p, &["--threshold", "nan"], &["--threshold NaN"], &[]);
    run(
        &cloud_p,
        &["--threshold", "0.3", "--no-threshold"],
        &["--threshold", "--no-threshold"],
        &[],
    );
    run(&cloud_p, &["--nms-dist", "nan"], &["--nms-dist"], &[]);
    // Depth images: a wrong intrinsics count is a count error; a negative value is taken as a value, not a flag.
    let depth = d.join("depth.npy");
    write_npy(&depth, &[64, 64], &vec![0.8f32; 64 * 64]);
    run(
        &depth,
        &["--intrinsics", "500,500,32"],
        &["--intrinsics", "3 values"],
        &[],
    );
    run(
        &depth,
        &["--intrinsics", "-60,500,32,32"],
        &["--intrinsics", "fx,fy > 0"],
        &[],
    );
    let zero = d.join("zero.npy");
    write_npy(&zero, &[64, 64], &vec![0.0f32; 64 * 64]);
    run(
        &zero,
        &["--intrinsics", "500,500,32,32"],
        &["zero.npy", "no valid"],
        &[],
    );
    run(&d, &[], &["is a directory"], &[]);
    let noext = d.join("cloudfile");
    std::fs::copy(&cloud_p, &noext).unwrap();
    run(&noext, &[], &["cloudfile", "extension"], &[]);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn ascii_ply_short_row_is_reported_at_that_row() {
    use tg_gpu::io::ply::Ply;
    let body = "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n\
                end_header\n0 0 0\n1 1 1\n2 2\n3 3 3\n4 4 4\n";
    let e = Ply::parse(body.as_bytes(), Path::new("short.ply"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("short.ply") && e.contains("row 2 of 5") && e.contains("`z`"),
        "{e}"
    );
    let long = body.replace("2 2\n", "2 2 2 2\n");
    let e = Ply::parse(long.as_bytes(), Path::new("long.ply"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 2 of 5") && e.contains("extra"), "{e}");
    let ok = body.replace("2 2\n", "2 2 2\n");
    assert_eq!(
        Ply::parse(ok.as_bytes(), Path::new("ok.ply"))
            .unwrap()
            .elements[0]
            .count,
        5
    );
}

#[test]
fn gpu_render_size_limit_names_the_real_maximum() {
    let d = tmp("rsize");
    let out = d.join("big.png");
    let scene = root().join("tests/data/render/tgs_subset4096.ply");
    // 16000² pixels × 16 bytes is over any adapter's storage-binding limit (lavapipe: 128 MiB).
    let m = fails(
        &[
            "render",
            s(&scene),
            "--tgs-layout",
            "--width",
            "16000",
            "--height",
            "16000",
            "--out",
            s(&out),
        ],
        &["--width 16000", "pixels", "--cpu"],
        &[&out],
        &[&scene],
    );
    assert!(!m.contains("buffer"), "{m}");
    std::fs::remove_dir_all(&d).ok();
}
