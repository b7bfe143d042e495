//! Issue 13 item 10 on stable Rust: a mutation fuzzer over every file parser (`.npy`, `.npz`, PLY ascii and binary,
//! the pickle / `.pth` reader, safetensors, depth images, the image loader, gripper JSON, segmentation maps and
//! labels, camera poses), and a replay of every committed crash or hang input under `tests/data/fuzz/<target>/`
//! (the cargo-fuzz targets in `fuzz/` have the same names and run the same calls). Each input must give `Ok` or
//! `Err` — never a panic — within a time budget: every execution runs in its own thread, and one that has not
//! returned after `TG_GPU_FUZZ_BUDGET_MS` (default 5000; a seed input takes milliseconds) is reported as a hang.
//!
//! The mutations are seeded (the seed is printed), so a failure reproduces; a panicking or hanging input is saved
//! to `target/fuzz-crashes/<target>-<n>.bin` to be committed under `tests/data/fuzz/<target>/`. Iterations per
//! target: `TG_GPU_FUZZ_ITERS` (default 300, a few seconds in all); `TG_GPU_FUZZ_SEED` picks the seed.

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tg_gpu::io::npy::npy_bytes;
use tg_gpu::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty, ScalarType};
use tg_gpu::weights::pth::{Checkpoint, Pickle, PtDType, UnpickleOptions};
use tg_gpu::weights::SafeTensors;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Xs(u64);
impl Xs {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One random mutation of `seed`: byte flips, interesting values, inserts, deletes, truncation, digit blow-ups
/// (text headers), chunk duplication.
fn mutate(seed: &[u8], r: &mut Xs) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + r.below(4) {
        if b.is_empty() {
            b.push(r.next() as u8);
            continue;
        }
        let i = r.below(b.len());
        match r.below(8) {
            0 => b[i] ^= 1 << r.below(8),
            1 => b[i] = [0, 0xff, 0x7f, 0x80, b'9', b'-', b')', b'\n'][r.below(8)],
            2 => b.insert(i, r.next() as u8),
            3 => {
                b.remove(i);
            }
            4 => b.truncate(i),
            5 => {
                // A huge number where a digit was (header counts, shapes, lengths).
                if b[i].is_ascii_digit() {
                    let big = [
                        "99999999999999999999",
                        "4294967296",
                        "0",
                        "-1",
                        "18446744073709551615",
                    ][r.below(5)];
                    b.splice(i..i + 1, big.bytes());
                }
            }
            6 => {
                // Little-endian length fields: write a large u32/u64 at a random offset.
                let v = [u64::MAX, u32::MAX as u64, 1 << 40, 1 << 31][r.below(4)].to_le_bytes();
                let n = if r.below(2) == 0 { 4 } else { 8 };
                for (k, x) in v.iter().take(n).enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *x;
                    }
                }
            }
            _ => {
                let j = r.below(b.len());
                let (a, z) = (i.min(j), i.max(j).min(i.min(j) + 64));
                let chunk = b[a..z].to_vec();
                b.splice(a..a, chunk);
            }
        }
    }
    b
}

type Parser = Arc<dyn Fn(&[u8]) + Send + Sync>;
type Target = (&'static str, Parser);

fn tmpfile(tag: &str, ext: &str) -> PathBuf {
    std::env::temp_dir().join(format!(
        "tg_gpu_fuzz_{tag}_{}_{:?}.{ext}",
        std::process::id(),
        std::thread::current().id()
    ))
}

/// Run a parser that reads a file: write `b` to a temp file with extension `ext` first.
fn via_file(tag: &'static str, ext: &'static str, f: fn(&Path)) -> Parser {
    Arc::new(move |b: &[u8]| {
        let p = tmpfile(tag, ext);
        std::fs::write(&p, b).unwrap();
        f(&p);
        let _ = std::fs::remove_file(&p);
    })
}

fn targets() -> Vec<Target> {
    vec![
        (
            "npy",
            Arc::new(|b: &[u8]| {
                let _ = tg_gpu::io::npy::parse_npy(b, Path::new("f.npy")).map(|n| match n {
                    tg_gpu::io::npy::Npy::Array(a) => {
                        let _ = a.to_f64();
                    }
                    tg_gpu::io::npy::Npy::Object(p) => {
                        let _ = tg_gpu::io::npy::object_dict_array(&p, "x");
                    }
                });
            }),
        ),
        (
            "npz",
            via_file("npz", "npz", |p| {
                let _ = tg_gpu::io::npy::read_npz_array(p, "arr_0");
                let _ = tg_gpu::pipeline::cloud::load_input(p, &Default::default());
            }),
        ),
        (
            "ply",
            Arc::new(|b: &[u8]| {
                if let Ok(p) = Ply::parse(b, Path::new("f.ply")) {
                    let _ = p.to_bytes();
                }
            }),
        ),
        (
            "gaussian_ply",
            via_file("gply", "ply", |p| {
                let _ = tg_gpu::render::gaussian_ply::Gaussians::read_ply(
                    p,
                    tg_gpu::render::gaussian_ply::ShLayout::ChannelMajor,
                );
            }),
        ),
        (
            "pickle",
            Arc::new(|b: &[u8]| {
                for placeholders in [false, true] {
                    for allow_numpy in [false, true] {
                        let o = UnpickleOptions {
                            allow_numpy,
                            placeholders,
                        };
                        if let Ok(p) = Pickle::load(b, "f.pkl", o) {
                            let root = p.dict_get(p.root, "state_dict").unwrap_or(p.root);
                            let _ = p.tensors(root, Path::new("f.pkl"));
                        }
                    }
                }
            }),
        ),
        (
            "pth",
            Arc::new(|b: &[u8]| {
                if let Ok(c) = Checkpoint::from_bytes(b, Path::new("f.pth")) {
                    if let Ok(r) = c.weights_root(None) {
                        let _ = c.tensors_dedup(r);
                    }
                }
            }),
        ),
        (
            "safetensors",
            via_file("st", "safetensors", |p| {
                if let Ok(st) = SafeTensors::open(p) {
                    let names: Vec<String> = st.names().map(String::from).collect();
                    for n in names {
                        if let Ok(s) = st.shape(&n) {
                            let _ = st.get_f32(&n, &s);
                        }
                    }
                }
            }),
        ),
        (
            "depth",
            via_file("depth", "png", |p| {
                if let Ok(d) = tg_gpu::io::depth::read_depth(p) {
                    let _ = tg_gpu::io::depth::read_mask_image(p, d.width, d.height);
                }
            }),
        ),
        (
            "image",
            // The first byte picks the extension the loader is told (the decoder still sniffs the content).
            Arc::new(|b: &[u8]| {
                if let Some((&k, rest)) = b.split_first() {
                    let ext = ["png", "jpg", "webp"][k as usize % 3];
                    let p = tmpfile("img", ext);
                    std::fs::write(&p, rest).unwrap();
                    let _ = tg_gpu::pipeline::reconstruct::load_cond_image(&p);
                    let _ = std::fs::remove_file(&p);
                }
            }),
        ),
        (
            "gripper",
            Arc::new(|b: &[u8]| {
                if let Ok(t) = std::str::from_utf8(b) {
                    let _ = tg_gpu::geometry::hand::Gripper::from_json(t);
                }
            }),
        ),
        (
            "segmap",
            // The first byte picks the format (PNG image or .npy array); 4×4 pixels / 16 labels are asked for.
            Arc::new(|b: &[u8]| {
                if let Some((&k, rest)) = b.split_first() {
                    let p = tmpfile("seg", if k % 2 == 0 { "png" } else { "npy" });
                    std::fs::write(&p, rest).unwrap();
                    let _ = tg_gpu::io::segmap::read_segmap(&p, 4, 4);
                    let _ = tg_gpu::io::segmap::read_labels(&p, 16);
                    let _ = std::fs::remove_file(&p);
                }
            }),
        ),
        (
            "pose",
            via_file("pose", "npy", |p| {
                let _ = tg_gpu::io::pose::read_camera_pose(p);
            }),
        ),
    ]
}

/// Seed inputs per target: small valid files of each format.
fn seeds(name: &str) -> Vec<Vec<u8>> {
    let f32s = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let npy = npy_bytes(PtDType::F32, &[4, 3], &f32s(&[0.5; 12])).unwrap();
    let zip_of = |members: &[(&str, Vec<u8>)]| -> Vec<u8> {
        let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        for (n, b) in members {
            z.start_file(*n, zip::write::SimpleFileOptions::default())
                .unwrap();
            z.write_all(b).unwrap();
        }
        z.finish().unwrap().into_inner()
    };
    // {'w': _rebuild_tensor_v2(storage('0', 6), 0, (2, 3), (3, 1), False, OrderedDict())} with a memo and an
    // off-allow-list instance beside it.
    let mut pkl: Vec<u8> = vec![0x80, 2, b'}', b'q', 0, b'('];
    let s = |v: &mut Vec<u8>, t: &str| {
        v.push(b'X');
        v.extend_from_slice(&(t.len() as u32).to_le_bytes());
        v.extend_from_slice(t.as_bytes());
    };
    s(&mut pkl, "state_dict");
    pkl.extend_from_slice(b"}(");
    s(&mut pkl, "w");
    pkl.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    pkl.push(b'(');
    s(&mut pkl, "storage");
    pkl.extend_from_slice(b"ctorch\nFloatStorage\n");
    s(&mut pkl, "0");
    s(&mut pkl, "cpu");
    pkl.extend_from_slice(&[
        b'K', 6, b't', b'Q', b'K', 0, b'K', 2, b'K', 3, 0x86, b'K', 3, b'K', 1, 0x86, 0x89,
    ]);
    pkl.extend_from_slice(b"ccollections\nOrderedDict\n)R");
    pkl.extend_from_slice(b"tRu");
    s(&mut pkl, "hp");
    pkl.extend_from_slice(b"comegaconf.dictconfig\nDictConfig\n)\x81q\x01}b");
    s(&mut pkl, "me");
    pkl.extend_from_slice(&[b'h', 0]);
    pkl.extend_from_slice(b"u.");
    let pth = zip_of(&[
        ("archive/data.pkl", pkl.clone()),
        ("archive/data/0", f32s(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
        ("archive/version", b"3\n".to_vec()),
    ]);
    let mut ply = Ply {
        format: PlyFormat::Ascii,
        comments: vec![],
        elements: vec![],
    };
    let mut v = PlyElement::new("vertex", 3);
    for n in ["x", "y", "z"] {
        v.push(PlyProperty::scalar(n, ScalarType::F32, vec![0.1, 0.2, 0.3]))
            .unwrap();
    }
    ply.elements.push(v);
    let ascii = ply.to_bytes().unwrap();
    ply.format = PlyFormat::BinaryLittleEndian;
    let binary = ply.to_bytes().unwrap();
    let png16 = {
        let mut b = Vec::new();
        use image::ImageEncoder;
        image::codecs::png::PngEncoder::new(&mut b)
            .write_image(
                &[1u8, 2, 3, 4, 5, 6, 7, 8],
                2,
                2,
                image::ExtendedColorType::L16,
            )
            .unwrap();
        b
    };
    let png_rgba = {
        let mut b = Vec::new();
        use image::ImageEncoder;
        image::codecs::png::PngEncoder::new(&mut b)
            .write_image(&[200u8; 4 * 9], 3, 3, image::ExtendedColorType::Rgba8)
            .unwrap();
        b
    };
    match name {
        "npy" => vec![
            npy.clone(),
            npy_bytes(PtDType::Bool, &[5], &[1, 0, 1, 0, 1]).unwrap(),
        ],
        "npz" => vec![zip_of(&[
            (
                "arr_0.npy",
                npy_bytes(PtDType::F32, &[1, 4, 3], &f32s(&[0.5; 12])).unwrap(),
            ),
            (
                "arr_2.npy",
                npy_bytes(PtDType::Bool, &[4], &[1, 0, 1, 0]).unwrap(),
            ),
        ])],
        "ply" => vec![ascii, binary],
        "gaussian_ply" => {
            let full = std::fs::read(root().join("tests/data/render/tgs_subset4096.ply")).unwrap();
            // The same header and the first two Gaussians (all float properties): a valid small scene.
            let end = full.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
            let head = String::from_utf8(full[..end].to_vec()).unwrap();
            let row = 4 * head.matches("property float").count();
            let mut two = head
                .replace("element vertex 4096", "element vertex 2")
                .into_bytes();
            two.extend_from_slice(&full[end..end + 2 * row]);
            vec![full[..full.len().min(4096)].to_vec(), two]
        }
        "pickle" => vec![pkl],
        "pth" => vec![pth],
        "safetensors" => vec![tg_gpu::weights::pth::safetensors_bytes(
            &[tg_gpu::weights::pth::PthTensor {
                name: "a".into(),
                dtype: PtDType::F16,
                shape: [2, 2].into(),
                data: vec![0, 60, 0, 60, 0, 188, 0, 0],
            }],
            &[("aliases", "{\"b\":\"a\"}".into())],
        )
        .unwrap()],
        "depth" => vec![png16],
        "image" => vec![[&[0u8][..], &png_rgba].concat()],
        "gripper" => ["panda.json", "robotiq-2f85.json"]
            .iter()
            .map(|f| std::fs::read(root().join("grippers").join(f)).unwrap())
            .collect(),
        "segmap" => {
            let mut png8 = Vec::new();
            use image::ImageEncoder;
            image::codecs::png::PngEncoder::new(&mut png8)
                .write_image(
                    &[0u8, 1, 1, 2].repeat(4),
                    4,
                    4,
                    image::ExtendedColorType::L8,
                )
                .unwrap();
            let labels = npy_bytes(PtDType::U8, &[16], &[0, 1, 2, 3].repeat(4)).unwrap();
            vec![[&[0u8][..], &png8].concat(), [&[1u8][..], &labels].concat()]
        }
        "pose" => {
            let eye: Vec<u8> = (0..16)
                .flat_map(|i| if i % 5 == 0 { 1f64 } else { 0f64 }.to_le_bytes())
                .collect();
            vec![npy_bytes(PtDType::F64, &[4, 4], &eye).unwrap()]
        }
        _ => vec![],
    }
}

/// What one execution did.
#[derive(Debug, PartialEq)]
enum Outcome {
    Returned,
    Panicked,
    /// Still running when the budget ran out: an infinite loop, or a read or allocation the format's header does
    /// not bound. Its thread is left behind (a thread cannot be killed); the test process ends with it.
    Hung,
}

/// The per-execution time budget.
fn budget() -> Duration {
    Duration::from_millis(
        std::env::var("TG_GPU_FUZZ_BUDGET_MS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5000),
    )
}

/// Run `f(b)` in its own thread and wait at most `budget` for it.
fn run_one(f: &Parser, b: &[u8], budget: Duration) -> Outcome {
    let (tx, rx) = std::sync::mpsc::channel();
    let (f, b) = (f.clone(), b.to_vec());
    std::thread::spawn(move || {
        let ok = catch_unwind(AssertUnwindSafe(|| f(&b))).is_ok();
        let _ = tx.send(ok);
    });
    match rx.recv_timeout(budget) {
        Ok(true) => Outcome::Returned,
        Ok(false) => Outcome::Panicked,
        // The sender went away without a word only if the thread itself died, which catch_unwind prevents.
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => Outcome::Panicked,
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => Outcome::Hung,
    }
}

/// The harness reports a parser that does not return as a hang, and a panicking one as a panic, without waiting
/// for either.
#[test]
fn the_harness_reports_hangs_and_panics() {
    let spin: Parser = Arc::new(|_: &[u8]| loop {
        std::thread::sleep(Duration::from_millis(50));
    });
    let t = Instant::now();
    assert_eq!(
        run_one(&spin, b"x", Duration::from_millis(200)),
        Outcome::Hung
    );
    assert!(t.elapsed() < Duration::from_secs(2));
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let boom: Parser = Arc::new(|_: &[u8]| panic!("boom"));
    let r = run_one(&boom, b"x", Duration::from_secs(5));
    std::panic::set_hook(hook);
    assert_eq!(r, Outcome::Panicked);
    let fine: Parser = Arc::new(|_: &[u8]| {});
    assert_eq!(
        run_one(&fine, b"x", Duration::from_secs(5)),
        Outcome::Returned
    );
}

#[test]
fn replay_committed_crash_inputs() {
    let dir = root().join("tests/data/fuzz");
    let budget = budget();
    let mut n = 0;
    for (name, f) in targets() {
        let d = dir.join(name);
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            let b = std::fs::read(&p).unwrap();
            let t = Instant::now();
            let r = run_one(&f, &b, budget);
            assert_eq!(
                r,
                Outcome::Returned,
                "{name}: {} ({:?} budget)",
                p.display(),
                budget
            );
            eprintln!(
                "{name}: {} ok in {:.3} s",
                p.display(),
                t.elapsed().as_secs_f64()
            );
            n += 1;
        }
    }
    eprintln!("replayed {n} committed fuzz inputs");
    // A directory no target replays would be a regression input that is never run.
    let names: Vec<&str> = targets().iter().map(|t| t.0).collect();
    for e in std::fs::read_dir(&dir).unwrap() {
        let e = e.unwrap().file_name();
        let e = e.to_string_lossy();
        assert!(
            names.contains(&e.as_ref()),
            "tests/data/fuzz/{e}: no such target"
        );
    }
}

#[test]
fn mutation_fuzz_every_parser() {
    let iters: usize = std::env::var("TG_GPU_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let seed: u64 = std::env::var("TG_GPU_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x7e57_f022);
    eprintln!("fuzz seed {seed} (TG_GPU_FUZZ_SEED), {iters} iterations per target");
    // Panics are expected to be caught here; keep their messages out of the test log.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let crash_dir = root().join("target/fuzz-crashes");
    let budget = budget();
    let mut crashes = Vec::new();
    for (name, f) in targets() {
        let seeds = seeds(name);
        assert!(!seeds.is_empty(), "{name}: no seed");
        let mut r = Xs(seed ^ (name.len() as u64 * 0x9E37_79B9));
        let t = Instant::now();
        let mut ran = 0;
        let mut slowest = Duration::ZERO;
        for s in &seeds {
            let r = run_one(&f, s, budget);
            if r != Outcome::Returned {
                crashes.push(format!("{name}: seed input {r:?}"));
            }
        }
        for i in 0..iters {
            let s = &seeds[r.below(seeds.len())];
            let m = mutate(s, &mut r);
            ran += 1;
            let t1 = Instant::now();
            let out = run_one(&f, &m, budget);
            slowest = slowest.max(t1.elapsed());
            if out != Outcome::Returned {
                std::fs::create_dir_all(&crash_dir).unwrap();
                let p = crash_dir.join(format!("{name}-{i}.bin"));
                std::fs::write(&p, &m).unwrap();
                crashes.push(format!(
                    "{name}: mutation {i} {out:?} (budget {budget:?}), saved to {}",
                    p.display()
                ));
                // A hung thread keeps its core busy: later timings of this target would mean nothing.
                if out == Outcome::Hung {
                    break;
                }
            }
        }
        eprintln!(
            "{name}: {ran} executions in {:.2} s, slowest {:.1} ms",
            t.elapsed().as_secs_f64(),
            slowest.as_secs_f64() * 1e3
        );
    }
    std::panic::set_hook(hook);
    assert!(
        crashes.is_empty(),
        "{} crashes:\n{}",
        crashes.len(),
        crashes.join("\n")
    );
}

/// The seeds must be valid files, or the mutations would only ever exercise the first error path.
#[test]
fn seeds_parse() {
    let p = &seeds("pickle")[0];
    let pk = Pickle::load(
        p,
        "seed",
        UnpickleOptions {
            allow_numpy: false,
            placeholders: true,
        },
    )
    .unwrap();
    let sd = pk.dict_get(pk.root, "state_dict").unwrap();
    assert_eq!(pk.tensors(sd, Path::new("seed")).unwrap().len(), 1);
    let c = Checkpoint::from_bytes(&seeds("pth")[0], Path::new("seed.pth")).unwrap();
    assert_eq!(
        c.tensors_dedup(c.weights_root(None).unwrap())
            .unwrap()
            .0
            .len(),
        1
    );
    for b in seeds("ply") {
        Ply::parse(&b, Path::new("seed.ply")).unwrap();
    }
    for b in seeds("npy") {
        tg_gpu::io::npy::parse_npy(&b, Path::new("seed.npy")).unwrap();
    }
    let d = tmpfile("seedst", "safetensors");
    std::fs::write(&d, &seeds("safetensors")[0]).unwrap();
    assert_eq!(
        SafeTensors::open(&d)
            .unwrap()
            .get_f32("b", &[2, 2])
            .unwrap()[0],
        1.0
    );
    let _ = std::fs::remove_file(&d);
    let d = tmpfile("seedgply", "ply");
    std::fs::write(&d, &seeds("gaussian_ply")[1]).unwrap();
    let g = tg_gpu::render::gaussian_ply::Gaussians::read_ply(
        &d,
        tg_gpu::render::gaussian_ply::ShLayout::ChannelMajor,
    )
    .unwrap();
    assert_eq!(g.len(), 2);
    let _ = std::fs::remove_file(&d);
    let d = tmpfile("seeddepth", "png");
    std::fs::write(&d, &seeds("depth")[0]).unwrap();
    tg_gpu::io::depth::read_depth(&d).unwrap();
    let _ = std::fs::remove_file(&d);
}

/// Writes every target's seeds to `fuzz/seeds/<target>/seed-<k>.bin`, the valid half of the cargo-fuzz corpus
/// (the other half is `tests/data/fuzz/<target>/`): `cargo test --release --test reliability_fuzz -- --ignored
/// write_seed_corpus`.
#[test]
#[ignore]
fn write_seed_corpus() {
    for (name, _) in targets() {
        let d = root().join("fuzz/seeds").join(name);
        std::fs::create_dir_all(&d).unwrap();
        for (k, s) in seeds(name).iter().enumerate() {
            std::fs::write(d.join(format!("seed-{k}.bin")), s).unwrap();
        }
    }
}
