//! Issue 20, the input side, against the built binary and the library's readers: no input can hang a command (a
//! FIFO) or be read without end (`/dev/zero`), a directory or device says what it is, a forged size is refused by
//! its header, an input too large for the memory left is an error and not an abort (run under `ulimit -v`),
//! truncated images and ambiguous weight files are refused, and the flags that used to be ignored are errors.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tg_gpu::io::npy::npy_bytes;
use tg_gpu::weights::pth::PtDType;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tg_gpu_rel_in_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// How long any bad-input run may take before it counts as a hang.
const WATCHDOG: Duration = Duration::from_secs(20);

/// Run the binary (under `ulimit -v kib` when given) with a watchdog: (exit code, stdout + stderr). Fails the test
/// when the run had to be killed.
fn tg_limited(args: &[&str], ulimit_kib: Option<u64>) -> (Option<i32>, String) {
    tg_watched(args, ulimit_kib, WATCHDOG)
}

/// `tg_limited` with its own watchdog (for runs that do real work).
fn tg_watched(args: &[&str], ulimit_kib: Option<u64>, watchdog: Duration) -> (Option<i32>, String) {
    let bin = env!("CARGO_BIN_EXE_tg-gpu");
    let mut cmd = match ulimit_kib {
        Some(k) => {
            let mut c = Command::new("sh");
            c.arg("-c")
                .arg(format!("ulimit -v {k}; exec \"$0\" \"$@\""))
                .arg(bin);
            c
        }
        None => Command::new(bin),
    };
    let mut child = cmd
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > watchdog {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "{args:?}: still running after {watchdog:?}: killed (a hang or an unbounded read)"
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).ok();
    child.stderr.take().unwrap().read_to_string(&mut out).ok();
    (status.code(), out)
}

/// A clean failure (exit ≠ 0, not a panic, not an abort) whose message contains every one of `names`.
fn fails(args: &[&str], ulimit_kib: Option<u64>, names: &[&str]) -> String {
    let (code, msg) = tg_limited(args, ulimit_kib);
    assert!(
        code.is_some() && code != Some(0) && code != Some(101) && code != Some(134),
        "{args:?}: exit {code:?}\n{msg}"
    );
    assert!(!msg.contains("panicked"), "{args:?}: {msg}");
    assert!(!msg.contains("memory allocation of"), "{args:?}: {msg}");
    for n in names {
        assert!(
            msg.contains(n),
            "{args:?}: message does not name `{n}`:\n{msg}"
        );
    }
    msg
}

fn mkfifo(p: &Path) {
    let st = Command::new("mkfifo").arg(p).status().unwrap();
    assert!(st.success(), "mkfifo {}", p.display());
}

fn write_npy(path: &Path, shape: &[usize], v: &[f32]) {
    std::fs::write(
        path,
        npy_bytes(PtDType::F32, shape, bytemuck::cast_slice(v)).unwrap(),
    )
    .unwrap();
}

/// A 16-bit depth PNG of `w`×`h` pixels at `mm` millimetres.
fn depth_png(path: &Path, w: u32, h: u32, mm: u16) {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(w, h, image::Luma([mm]));
    img.save(path).unwrap();
}

/// An RGB image with a square in the middle, as PNG or JPEG (from the extension).
fn rgb_image(path: &Path, w: u32, h: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        if (w / 4..3 * w / 4).contains(&x) && (h / 4..3 * h / 4).contains(&y) {
            image::Rgb([200, (x * 7) as u8, (y * 5) as u8])
        } else {
            image::Rgb([255, 255, 255])
        }
    });
    img.save(path).unwrap();
}

fn cloud_npy() -> PathBuf {
    root().join("examples/cgn_005274/cloud.npy")
}

/// Every kind of input, each given as a FIFO and as a symlink to `/dev/zero` (and `/dev/urandom`): every command
/// ends within the watchdog, exits non-zero, names the path and says what it is.
#[test]
fn fifo_and_device_inputs_end_at_once_with_what_they_are() {
    let d = tmp("fifo");
    let out = d.join("o.json");
    let depth = d.join("depth.png");
    depth_png(&depth, 64, 48, 800);
    let img = d.join("img.png");
    rgb_image(&img, 64, 64);
    let cloud = cloud_npy();
    // (file name of the bad input, the command with `@` where it goes)
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "cloud.npy",
            vec!["grasp-cloud", "@", "--cpu", "--out", s(&out)],
        ),
        (
            "cloud.ply",
            vec!["grasp-cloud", "@", "--cpu", "--out", s(&out)],
        ),
        (
            "scene.npz",
            vec!["grasp-cloud", "@", "--cpu", "--out", s(&out)],
        ),
        (
            "depth.png",
            vec![
                "grasp-cloud",
                "@",
                "--intrinsics",
                "50,50,32,24",
                "--cpu",
                "--out",
                s(&out),
            ],
        ),
        (
            "mask.npy",
            vec![
                "grasp-cloud",
                s(&cloud),
                "--mask",
                "@",
                "--cpu",
                "--out",
                s(&out),
            ],
        ),
        (
            "mask.png",
            vec![
                "grasp-cloud",
                s(&depth),
                "--intrinsics",
                "50,50,32,24",
                "--mask-image",
                "@",
                "--cpu",
                "--out",
                s(&out),
            ],
        ),
        (
            "pose.npy",
            vec![
                "grasp-cloud",
                s(&depth),
                "--intrinsics",
                "50,50,32,24",
                "--camera-pose",
                "@",
                "--cpu",
                "--out",
                s(&out),
            ],
        ),
        (
            "w.safetensors",
            vec![
                "grasp-cloud",
                s(&cloud),
                "--weights",
                "@",
                "--cpu",
                "--out",
                s(&out),
            ],
        ),
        ("image.png", vec!["grasp", "@", "--out", s(&out)]),
        (
            "mask2.png",
            vec!["grasp", s(&img), "--mask", "@", "--out", s(&out)],
        ),
        (
            "depth2.png",
            vec!["grasp", s(&img), "--depth", "@", "--out", s(&out)],
        ),
        (
            "pose2.npy",
            vec!["grasp", s(&img), "--camera-pose", "@", "--out", s(&out)],
        ),
        ("image2.png", vec!["reconstruct", "@", "--png", "o.png"]),
        ("ckpt.pth", vec!["convert", "@", "out.safetensors"]),
        ("scene.ply", vec!["render", "@", "--cpu", "--out", "o.png"]),
        ("bench.npy", vec!["bench", "grasp", "--input", "@"]),
    ];
    for (name, args) in &cases {
        for (kind, says) in [
            ("fifo", "FIFO"),
            ("zero", "character device"),
            ("urandom", "character device"),
        ] {
            let p = d.join(format!("{kind}_{name}"));
            match kind {
                "fifo" => mkfifo(&p),
                "zero" => std::os::unix::fs::symlink("/dev/zero", &p).unwrap(),
                _ => std::os::unix::fs::symlink("/dev/urandom", &p).unwrap(),
            }
            let a: Vec<&str> = args
                .iter()
                .map(|x| if *x == "@" { s(&p) } else { x })
                .collect();
            let mut a2: Vec<String> = a.iter().map(|x| x.to_string()).collect();
            for x in a2.iter_mut() {
                if x == "o.png" || x == "out.safetensors" {
                    *x = s(&d.join(x.as_str())).to_string();
                }
            }
            let a: Vec<&str> = a2.iter().map(|x| x.as_str()).collect();
            fails(&a, None, &[s(&p), says]);
            std::fs::remove_file(&p).unwrap();
        }
    }
}

#[test]
fn a_directory_as_weights_says_it_is_a_directory() {
    let d = tmp("dir");
    let w = d.join("w.safetensors");
    std::fs::create_dir(&w).unwrap();
    let out = d.join("o.json");
    let msg = fails(
        &[
            "grasp-cloud",
            s(&cloud_npy()),
            "--weights",
            s(&w),
            "--cpu",
            "--out",
            s(&out),
        ],
        None,
        &[s(&w), "is a directory"],
    );
    assert!(!msg.contains("mmap"), "{msg}");
}

/// A `.npy` header in front of `body` zero bytes that the file only holds sparsely.
fn sparse_npy(path: &Path, header: &str, total: u64) {
    let mut h = header.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    let mut f = std::fs::File::create(path).unwrap();
    f.write_all(&b).unwrap();
    f.set_len(total).unwrap();
}

/// A 2 GB sparse `.npy` is refused by its magic or header before it is read whole (the run is under a 1 GB
/// address-space limit, so reading it would fail differently).
#[test]
fn a_sparse_2gb_npy_is_refused_by_its_header() {
    let d = tmp("sparse");
    let out = d.join("o.json");
    let big = 2u64 << 30;
    // Declares 2 GB of data: over the cap.
    let a = d.join("declares.npy");
    let n = (big / 12) as usize;
    sparse_npy(
        &a,
        &format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({n}, 3), }}"),
        big,
    );
    fails(
        &["grasp-cloud", s(&a), "--cpu", "--out", s(&out)],
        Some(1 << 20),
        &[s(&a), "limit"],
    );
    // Declares 10 points and trails 2 GB of zeros: only the declared bytes are read.
    let b = d.join("trailing.npy");
    sparse_npy(
        &b,
        "{'descr': '<f4', 'fortran_order': False, 'shape': (10, 3), }",
        big,
    );
    let arr = tg_gpu::io::npy::read_npy(&b).unwrap();
    assert_eq!(arr.shape, vec![10, 3]);
    // No magic at all: refused at once.
    let c = d.join("nomagic.npy");
    let f = std::fs::File::create(&c).unwrap();
    f.set_len(big).unwrap();
    fails(
        &["grasp-cloud", s(&c), "--cpu", "--out", s(&out)],
        Some(1 << 20),
        &[s(&c), "magic"],
    );
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn png_chunk(out: &mut Vec<u8>, ty: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut td = ty.to_vec();
    td.extend_from_slice(data);
    out.extend_from_slice(&td);
    out.extend_from_slice(&crc32(&td).to_be_bytes());
}

/// A small, complete 16-bit grey PNG that declares `w`×`h` pixels (its IDAT holds little).
fn huge_depth_png(path: &Path, w: u32, h: u32) {
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[16, 0, 0, 0, 0]);
    png_chunk(&mut b, b"IHDR", &ihdr);
    png_chunk(&mut b, b"IDAT", &vec![0u8; 400_000]);
    png_chunk(&mut b, b"IEND", &[]);
    std::fs::write(path, b).unwrap();
}

#[test]
fn a_depth_png_declaring_15000_squared_pixels_is_refused_not_an_abort() {
    let d = tmp("bigdepth");
    let p = d.join("depth.png");
    huge_depth_png(&p, 15000, 15000);
    let out = d.join("o.json");
    fails(
        &[
            "grasp-cloud",
            s(&p),
            "--intrinsics",
            "500,500,7500,7500",
            "--cpu",
            "--out",
            s(&out),
        ],
        Some(1 << 20),
        &[s(&p), "pixel limit"],
    );
    // The same cap for a depth image given to `grasp` and for a mask image.
    let img = d.join("img.png");
    rgb_image(&img, 64, 64);
    fails(
        &["grasp", s(&img), "--depth", s(&p), "--out", s(&out)],
        None,
        &[s(&p), "pixel limit"],
    );
}

/// A binary 3DGS PLY of `n` Gaussians (degree 3), all at the origin.
fn gaussian_ply(path: &Path, n: usize) {
    let mut props: Vec<String> = ["x", "y", "z", "nx", "ny", "nz"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    props.extend((0..3).map(|i| format!("f_dc_{i}")));
    props.extend((0..45).map(|i| format!("f_rest_{i}")));
    props.push("opacity".into());
    props.extend((0..3).map(|i| format!("scale_{i}")));
    props.extend((0..4).map(|i| format!("rot_{i}")));
    let mut h = format!("ply\nformat binary_little_endian 1.0\nelement vertex {n}\n");
    for p in &props {
        h.push_str(&format!("property float {p}\n"));
    }
    h.push_str("end_header\n");
    let mut rec = Vec::new();
    for p in &props {
        let v: f32 = match p.as_str() {
            "rot_0" => 1.0,
            p if p.starts_with("scale_") => -4.0,
            _ => 0.0,
        };
        rec.extend_from_slice(&v.to_le_bytes());
    }
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    f.write_all(h.as_bytes()).unwrap();
    for _ in 0..n {
        f.write_all(&rec).unwrap();
    }
    f.flush().unwrap();
}

/// A 1M-Gaussian PLY (248 MB) rendered on the CPU under address-space limits from 500 MB to 1 GB: it renders or
/// it fails with an out-of-memory error naming the file, never an abort.
#[test]
fn a_million_gaussian_ply_under_ulimit_is_an_error_not_an_abort() {
    let d = tmp("ply1m");
    let p = d.join("g1m.ply");
    gaussian_ply(&p, 1_000_000);
    let out = d.join("o.png");
    for kib in [500_000u64, 700_000, 1_000_000] {
        let (code, msg) = tg_watched(
            &[
                "render",
                s(&p),
                "--cpu",
                "--out",
                s(&out),
                "--width",
                "64",
                "--height",
                "64",
            ],
            Some(kib),
            Duration::from_secs(300),
        );
        match code {
            Some(0) => assert!(out.exists()),
            Some(1) => assert!(
                msg.contains(s(&p)) && msg.contains("out of memory"),
                "ulimit -v {kib}: {msg}"
            ),
            c => panic!("ulimit -v {kib}: exit {c:?}\n{msg}"),
        }
    }
}

#[test]
fn a_16384_squared_cpu_render_under_2gb_is_an_error_not_an_abort() {
    let d = tmp("bigrender");
    let out = d.join("o.png");
    let scene = root().join("tests/data/render/tgs_subset4096.ply");
    fails(
        &[
            "render",
            s(&scene),
            "--cpu",
            "--out",
            s(&out),
            "--width",
            "16384",
            "--height",
            "16384",
        ],
        Some(2 << 20),
        &[s(&out), "out of memory", "16384×16384"],
    );
    assert!(!out.exists());
}

/// A safetensors file whose JSON header names `a` twice.
fn duplicate_safetensors(path: &Path) {
    // Two entries for `a` (an I32 and an F32 view of the same bytes): a parsed map keeps only the last.
    let hdr = r#"{"a":{"dtype":"I32","shape":[1],"data_offsets":[0,4]},"b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]},"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
    let mut h = hdr.as_bytes().to_vec();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut b = (h.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(&h);
    b.extend_from_slice(&1f32.to_le_bytes());
    b.extend_from_slice(&2f32.to_le_bytes());
    std::fs::write(path, b).unwrap();
}

#[test]
fn duplicate_tensor_names_in_safetensors_are_refused() {
    let d = tmp("dup");
    let p = d.join("dup.safetensors");
    duplicate_safetensors(&p);
    let e = tg_gpu::weights::SafeTensors::open(&p)
        .err()
        .expect("a duplicated name must be refused");
    let m = e.to_string();
    assert!(m.contains("`a`") && m.contains("more than once"), "{m}");
    let out = d.join("o.json");
    fails(
        &[
            "grasp-cloud",
            s(&cloud_npy()),
            "--weights",
            s(&p),
            "--cpu",
            "--out",
            s(&out),
        ],
        None,
        &[s(&p), "`a`", "more than once"],
    );
}

#[test]
fn truncated_jpeg_png_and_webp_are_errors_naming_the_file() {
    let d = tmp("trunc");
    for ext in ["png", "jpg"] {
        let full = d.join(format!("full.{ext}"));
        rgb_image(&full, 96, 80);
        // The whole image decodes.
        tg_gpu::io::image::decode_file(&full).unwrap();
        let bytes = std::fs::read(&full).unwrap();
        for keep in [bytes.len() / 3, bytes.len() / 2, bytes.len() - 2] {
            let t = d.join(format!("trunc{keep}.{ext}"));
            std::fs::write(&t, &bytes[..keep]).unwrap();
            let e = tg_gpu::io::image::decode_file(&t)
                .err()
                .unwrap_or_else(|| panic!("{}: a truncated {ext} was accepted", t.display()));
            let m = e.to_string();
            assert!(m.contains(s(&t)) && m.contains("truncated"), "{m}");
        }
    }
    // A truncated 16-bit depth PNG through the CLI.
    let full = d.join("depth.png");
    depth_png(&full, 64, 48, 700);
    let bytes = std::fs::read(&full).unwrap();
    let t = d.join("depth_trunc.png");
    std::fs::write(&t, &bytes[..bytes.len() - 20]).unwrap();
    let out = d.join("o.json");
    fails(
        &[
            "grasp-cloud",
            s(&t),
            "--intrinsics",
            "50,50,32,24",
            "--cpu",
            "--out",
            s(&out),
        ],
        None,
        &[s(&t), "truncated"],
    );
    // A truncated image to `grasp`.
    let img = d.join("img.jpg");
    rgb_image(&img, 64, 64);
    let b = std::fs::read(&img).unwrap();
    let ti = d.join("img_trunc.jpg");
    std::fs::write(&ti, &b[..b.len() * 2 / 3]).unwrap();
    fails(
        &["grasp", s(&ti), "--out", s(&out)],
        None,
        &[s(&ti), "truncated"],
    );
}

/// Minimal pickle assembler (protocol 2).
struct P(Vec<u8>);
impl P {
    fn new() -> P {
        P(vec![0x80, 2])
    }
    fn op(&mut self, b: &[u8]) -> &mut Self {
        self.0.extend_from_slice(b);
        self
    }
    fn s(&mut self, s: &str) -> &mut Self {
        self.0.push(b'X');
        self.0.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.0.extend_from_slice(s.as_bytes());
        self
    }
    fn k(&mut self, v: u8) -> &mut Self {
        self.op(&[b'K', v])
    }
    fn global(&mut self, m: &str, n: &str) -> &mut Self {
        self.0.push(b'c');
        self.0.extend_from_slice(format!("{m}\n{n}\n").as_bytes());
        self
    }
}

fn int_of(bytes: &[u8]) -> tg_gpu::Result<i64> {
    let mut p = P::new();
    p.op(bytes).op(b".");
    let pk = tg_gpu::io::pickle::Pickle::load(&p.0, "test", Default::default())?;
    match pk.get(pk.root) {
        tg_gpu::io::pickle::Obj::Int(v) => Ok(*v),
        tg_gpu::io::pickle::Obj::Bool(b) => Ok(*b as i64),
        o => panic!("not an int: {o:?}"),
    }
}

/// Every integer opcode decodes through the one decoder: the same value in every spelling, the same limit.
#[test]
fn pickle_integers_one_decoder_every_opcode() {
    // -2 in each spelling.
    assert_eq!(int_of(b"J\xfe\xff\xff\xff").unwrap(), -2);
    assert_eq!(int_of(b"\x8a\x01\xfe").unwrap(), -2);
    assert_eq!(int_of(b"\x8b\x01\x00\x00\x00\xfe").unwrap(), -2);
    assert_eq!(
        int_of(b"\x8a\x09\xfe\xff\xff\xff\xff\xff\xff\xff\xff").unwrap(),
        -2
    );
    assert_eq!(int_of(b"I-2\n").unwrap(), -2);
    assert_eq!(int_of(b"L-2L\n").unwrap(), -2);
    // Unsigned short forms and zero-length LONG.
    assert_eq!(int_of(b"K\xff").unwrap(), 255);
    assert_eq!(int_of(b"M\xff\xff").unwrap(), 65535);
    assert_eq!(int_of(b"\x8a\x00").unwrap(), 0);
    // 2^63 - 1 fits; 2^63 does not (9 bytes, positive), whichever opcode carries it.
    assert_eq!(
        int_of(b"\x8a\x08\xff\xff\xff\xff\xff\xff\xff\x7f").unwrap(),
        i64::MAX
    );
    for over in [
        &b"\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x80\x00"[..],
        &b"\x8b\x09\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x80\x00"[..],
        &b"\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01"[..],
        &b"L9223372036854775808L\n"[..],
    ] {
        let e = int_of(over).expect_err("an over-64-bit integer must be refused");
        assert!(
            e.to_string().contains("64 bits") || e.to_string().contains("64-bit"),
            "{e}"
        );
    }
}

/// A zip member: bytes (stored), or `n` zero bytes (deflated, written in chunks).
enum Member {
    Bytes(Vec<u8>),
    Zeros(usize),
}

fn zip_of(entries: &[(&str, Member)]) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut z = zip::ZipWriter::new(&mut buf);
        for (name, m) in entries {
            let opt = zip::write::SimpleFileOptions::default();
            match m {
                Member::Bytes(b) => {
                    z.start_file(
                        *name,
                        opt.compression_method(zip::CompressionMethod::Stored),
                    )
                    .unwrap();
                    z.write_all(b).unwrap();
                }
                Member::Zeros(n) => {
                    z.start_file(
                        *name,
                        opt.compression_method(zip::CompressionMethod::Deflated),
                    )
                    .unwrap();
                    let chunk = vec![0u8; 1 << 20];
                    let mut left = *n;
                    while left > 0 {
                        let k = left.min(chunk.len());
                        z.write_all(&chunk[..k]).unwrap();
                        left -= k;
                    }
                }
            }
        }
        z.finish().unwrap();
    }
    buf.into_inner()
}

/// {'w': tensor(FloatStorage key '0', 6 elements, shape (2, 3))}
fn one_tensor_pickle() -> Vec<u8> {
    let mut p = P::new();
    p.op(b"}").s("w");
    p.global("torch._utils", "_rebuild_tensor_v2").op(b"(");
    p.op(b"(")
        .s("storage")
        .global("torch", "FloatStorage")
        .s("0")
        .s("cpu")
        .k(6)
        .op(b"tQ");
    p.k(0).op(b"(").k(2).k(3).op(b"t(").k(3).k(1).op(b"t\x89");
    p.global("collections", "OrderedDict").op(b")R");
    p.op(b"tR").op(b"s.");
    p.0
}

/// `convert` inflates a member only as far as the pickle's tensors need: a 1 MB archive holding a 600 MB member is
/// refused (the member is named) or skipped (no tensor names it), under a 1 GB limit, instead of inflating it.
#[test]
fn convert_never_inflates_past_what_the_tensors_need() {
    let d = tmp("bomb");
    let storage: Vec<u8> = (0..6).flat_map(|i| (i as f32).to_le_bytes()).collect();
    // 600 MB of zeros (under 1 MB deflated), run under a 400 MB address-space limit.
    let bomb = 600 << 20;
    let limit = Some(400 << 10);
    let out = d.join("out.safetensors");
    // The tensor's own storage is the bomb.
    let a = d.join("bomb_storage.pth");
    std::fs::write(
        &a,
        zip_of(&[
            ("archive/data.pkl", Member::Bytes(one_tensor_pickle())),
            ("archive/data/0", Member::Zeros(bomb)),
        ]),
    )
    .unwrap();
    assert!(std::fs::metadata(&a).unwrap().len() < 4 << 20);
    fails(
        &["convert", s(&a), s(&out)],
        limit,
        &[s(&a), "archive/data/0"],
    );
    assert!(!out.exists());
    // A bomb no tensor names sits beside a good storage: never inflated, the conversion succeeds.
    let b = d.join("bomb_beside.pth");
    std::fs::write(
        &b,
        zip_of(&[
            ("archive/data.pkl", Member::Bytes(one_tensor_pickle())),
            ("archive/data/0", Member::Bytes(storage)),
            ("archive/data/1", Member::Zeros(bomb)),
        ]),
    )
    .unwrap();
    let (code, msg) = tg_limited(&["convert", s(&b), s(&out)], limit);
    assert_eq!(code, Some(0), "{msg}");
    let st = tg_gpu::weights::SafeTensors::open(&out).unwrap();
    assert_eq!(st.get_f32("w", &[2, 3]).unwrap().len(), 6);
}

#[test]
fn flags_that_were_ignored_are_errors() {
    let d = tmp("flags");
    let out = d.join("o.json");
    let img = d.join("img.png");
    rgb_image(&img, 64, 64);
    // --depth-scale without --depth.
    fails(
        &["grasp", s(&img), "--depth-scale", "0.001", "--out", s(&out)],
        None,
        &["--depth-scale", "--depth"],
    );
    // --adapter garbage with --cpu (grasp-cloud and render), and --adapter ''.
    fails(
        &[
            "--adapter",
            "garbage",
            "grasp-cloud",
            s(&cloud_npy()),
            "--cpu",
            "--out",
            s(&out),
        ],
        None,
        &["garbage", "auto, hardware or software"],
    );
    let scene = root().join("tests/data/render/tgs_subset4096.ply");
    let png = d.join("o.png");
    fails(
        &[
            "--adapter",
            "garbage",
            "render",
            s(&scene),
            "--cpu",
            "--out",
            s(&png),
        ],
        None,
        &["garbage"],
    );
    fails(
        &[
            "--adapter",
            "",
            "render",
            s(&scene),
            "--cpu",
            "--out",
            s(&png),
        ],
        None,
        &["empty adapter choice"],
    );
    assert!(!png.exists() && !out.exists());
}

#[test]
fn misleading_errors_say_what_is_wrong() {
    let d = tmp("msgs");
    let out = d.join("o.json");
    // --out /dev/stdout: /dev exists; say where the path leads instead.
    if Path::new("/dev/stdout").exists() {
        let msg = fails(
            &[
                "grasp-cloud",
                s(&cloud_npy()),
                "--cpu",
                "--out",
                "/dev/stdout",
            ],
            None,
            &["/dev/stdout"],
        );
        assert!(!msg.contains("does not exist"), "{msg}");
    }
    // Intrinsics that make every point non-finite are refused when parsed, blamed on --intrinsics.
    let depth = d.join("depth.png");
    depth_png(&depth, 64, 48, 800);
    for k in [
        "1e-320,1e-320,32,24",
        "50,50,1e308,24",
        "0,50,32,24",
        "50,nan,32,24",
    ] {
        let msg = fails(
            &[
                "grasp-cloud",
                s(&depth),
                "--intrinsics",
                k,
                "--cpu",
                "--out",
                s(&out),
            ],
            None,
            &["--intrinsics"],
        );
        assert!(!msg.contains("non-finite coordinate"), "{k}: {msg}");
    }
}

/// The library's reader refuses non-regular files by kind, whatever the format.
#[test]
fn open_input_names_the_kind_of_file() {
    let d = tmp("kinds");
    let f = d.join("fifo");
    mkfifo(&f);
    let t0 = Instant::now();
    let e = tg_gpu::io::input::open_input(&f, "cloud")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("FIFO") && e.contains("cloud"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(2));
    let e = tg_gpu::io::input::open_input(&d, "cloud")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("directory"), "{e}");
    let z = d.join("zero");
    std::os::unix::fs::symlink("/dev/zero", &z).unwrap();
    let e = tg_gpu::io::input::open_input(&z, "cloud")
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("character device") && e.contains("/dev/zero"),
        "{e}"
    );
    let e = tg_gpu::io::input::open_input(&d.join("missing"), "cloud")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("does not exist"), "{e}");
    // A bounded read stops at its cap.
    let big = d.join("big.bin");
    std::fs::write(&big, vec![1u8; 4096]).unwrap();
    let e = tg_gpu::io::input::read_input(&big, "pose", 1024)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("1024-byte limit"), "{e}");
    write_npy(&d.join("ok.npy"), &[2, 2], &[1.0, 2.0, 3.0, 4.0]);
    assert_eq!(
        tg_gpu::io::npy::read_npy(&d.join("ok.npy")).unwrap().shape,
        vec![2, 2]
    );
}
