//! PLY reader/writer (all three encodings, typed and list properties, errors for malformed and truncated files) and
//! the 3DGS / TGS Gaussian layouts.

use std::path::Path;
use tg_gpu::io::ply::{Ply, PlyData, PlyElement, PlyFormat, PlyProperty, ScalarType};
use tg_gpu::render::{Gaussians, ShLayout};

fn tmpdir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tg-gpu-render-ply-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sample_ply(format: PlyFormat) -> Ply {
    let mut v = PlyElement::new("vertex", 3);
    v.push(PlyProperty::scalar(
        "x",
        ScalarType::F32,
        vec![0.5, -1.25, 3.0e-7_f32 as f64],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "d",
        ScalarType::F64,
        vec![1.0 / 3.0, -0.0, 1e300],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "r",
        ScalarType::U8,
        vec![0.0, 128.0, 255.0],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "s",
        ScalarType::I16,
        vec![-32768.0, 7.0, 32767.0],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "u",
        ScalarType::U32,
        vec![0.0, 4e9, 17.0],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "c",
        ScalarType::I8,
        vec![-128.0, 0.0, 127.0],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "w",
        ScalarType::U16,
        vec![65535.0, 1.0, 2.0],
    ))
    .unwrap();
    v.push(PlyProperty::scalar(
        "i",
        ScalarType::I32,
        vec![-2147483648.0, 0.0, 2147483647.0],
    ))
    .unwrap();
    let mut f = PlyElement::new("face", 2);
    f.push(PlyProperty::list(
        "vertex_indices",
        ScalarType::U8,
        ScalarType::I32,
        vec![vec![0.0, 1.0, 2.0], vec![2.0, 1.0, 0.0, 1.0]],
    ))
    .unwrap();
    Ply {
        format,
        comments: vec!["made by a test".into()],
        elements: vec![v, f],
    }
}

#[test]
fn render_ply_roundtrip_all_formats() {
    let dir = tmpdir("rt");
    for fmt in [
        PlyFormat::Ascii,
        PlyFormat::BinaryLittleEndian,
        PlyFormat::BinaryBigEndian,
    ] {
        let p = sample_ply(fmt);
        let path = dir.join(format!("{fmt:?}.ply"));
        p.write(&path).unwrap();
        let q = Ply::read(&path).unwrap();
        assert_eq!(p, q, "{fmt:?}");
        assert_eq!(
            q.require("vertex").unwrap().scalar_f32("x").unwrap(),
            vec![0.5, -1.25, 3.0e-7]
        );
        match &q
            .require("face")
            .unwrap()
            .property("vertex_indices")
            .unwrap()
            .data
        {
            PlyData::List { values, .. } => assert_eq!(values[1], vec![2.0, 1.0, 0.0, 1.0]),
            _ => panic!("not a list"),
        }
    }
    // Hand-written ascii with sized type names, CRLF lines and an obj_info line.
    let txt = "ply\r\nformat ascii 1.0\r\nobj_info hi\r\nelement vertex 2\r\nproperty float32 x\r\nproperty uint8 k\r\n\
               end_header\r\n1.5 3\r\n-2 255\r\n";
    let p = Ply::parse(txt.as_bytes(), Path::new("mem.ply")).unwrap();
    let v = p.require("vertex").unwrap();
    assert_eq!(v.scalar_f64("x").unwrap(), &[1.5, -2.0]);
    assert_eq!(v.scalar_f64("k").unwrap(), &[3.0, 255.0]);
    assert!(tg_gpu::outputs::write_atomic(&dir.join("no/such/dir/x.ply"), b"x").is_err());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn render_ply_errors_name_the_problem() {
    let good = sample_ply(PlyFormat::BinaryLittleEndian)
        .to_bytes()
        .unwrap();
    let p = Path::new("scene.ply");
    let err = |b: &[u8]| Ply::parse(b, p).unwrap_err().to_string();
    // Truncated inside the data: names the element, row and property, and the file.
    let e = err(&good[..good.len() - 3]);
    assert!(
        e.contains("scene.ply") && e.contains("truncated") && e.contains("face"),
        "{e}"
    );
    let hdr_len = good.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let e = err(&good[..hdr_len + 10]);
    assert!(e.contains("truncated") && e.contains("vertex"), "{e}");
    // Truncated header, not a PLY, unknown type, bad count, no format.
    assert!(err(&good[..20]).contains("end_header"));
    assert!(err(b"PK\x03\x04 end_header\n").contains("not a PLY"));
    let e = err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flaot x\nend_header\n1\n");
    assert!(e.contains("flaot"), "{e}");
    let e = err(b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n");
    assert!(e.contains("bad count"), "{e}");
    let e = err(b"ply\nelement vertex 1\nproperty float x\nend_header\n1\n");
    assert!(e.contains("format"), "{e}");
    // Ascii: a bad number and a missing value.
    let e = err(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\nabc\n");
    assert!(e.contains("row 1") && e.contains("abc"), "{e}");
    let e = err(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n");
    assert!(e.contains("truncated") && e.contains("row 1"), "{e}");
    let e = err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty uchar x\nend_header\n300\n");
    assert!(e.contains("out of range"), "{e}");
    // A huge declared count does not allocate: it is reported as truncation.
    let e = err(b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nend_header\n");
    assert!(e.contains("truncated"), "{e}");
    // Lookups name what is missing.
    let q = Ply::parse(&good, p).unwrap();
    assert!(q.require("edge").unwrap_err().to_string().contains("edge"));
    let e = q
        .require("vertex")
        .unwrap()
        .scalar_f32("nope")
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope") && e.contains("vertex"), "{e}");
    // Writer refuses values that do not fit their type.
    let mut bad = sample_ply(PlyFormat::Ascii);
    bad.elements[0].properties[2] = PlyProperty::scalar("r", ScalarType::U8, vec![0.0, 256.0, 1.0]);
    assert!(bad.to_bytes().is_err());
}

fn random_gaussians(n: usize, deg: u32, seed: u64) -> Gaussians {
    let mut s = seed;
    let mut r = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    let k = ((deg + 1) * (deg + 1)) as usize;
    Gaussians {
        means: (0..n).map(|_| [r() - 0.5, r() - 0.5, r() - 0.5]).collect(),
        scales: (0..n)
            .map(|_| [r() * 0.1 + 1e-3, r() * 0.1 + 1e-3, r() * 0.1 + 1e-3])
            .collect(),
        rotations: (0..n)
            .map(|_| [r() - 0.5, r() - 0.5, r() - 0.5, r() - 0.5])
            .collect(),
        opacities: (0..n).map(|_| r() * 0.98 + 0.01).collect(),
        sh: (0..n * k * 3).map(|_| r() - 0.5).collect(),
        sh_degree: deg,
    }
}

fn close(a: &Gaussians, b: &Gaussians, tol: f32) {
    assert_eq!(a.sh_degree, b.sh_degree);
    let flat = |g: &Gaussians| -> Vec<f32> {
        let mut v: Vec<f32> = g.means.iter().flatten().copied().collect();
        v.extend(g.scales.iter().flatten());
        v.extend(g.rotations.iter().flatten());
        v.extend(&g.opacities);
        v.extend(&g.sh);
        v
    };
    let (x, y) = (flat(a), flat(b));
    assert_eq!(x.len(), y.len());
    for (i, (p, q)) in x.iter().zip(&y).enumerate() {
        assert!(
            (p - q).abs() <= tol * (1.0 + p.abs()),
            "value {i}: {p} vs {q}"
        );
    }
}

#[test]
fn render_ply_gaussian_layouts_roundtrip() {
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
        | 1;
    println!("seed {seed}");
    let dir = tmpdir("gs");
    for deg in 0..=3 {
        let g = random_gaussians(50, deg, seed + deg as u64);
        for layout in [ShLayout::ChannelMajor, ShLayout::CoefficientMajor] {
            let path = dir.join(format!("g{deg}{layout:?}.ply"));
            g.write_ply(&path, layout).unwrap();
            // exp(log s) and sigmoid(logit o) in f32: a few ulps.
            close(&g, &Gaussians::read_ply(&path, layout).unwrap(), 1e-5);
        }
        // The 3DGS header: x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3, all float.
        let ply = g.to_ply(ShLayout::ChannelMajor).unwrap();
        let names: Vec<&str> = ply.elements[0]
            .properties
            .iter()
            .map(|p| p.name.as_str())
            .collect();
        let k = ((deg + 1) * (deg + 1)) as usize;
        assert_eq!(names.len(), 6 + 3 + 3 * (k - 1) + 1 + 3 + 4);
        assert_eq!(
            &names[..9],
            &["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        );
        assert_eq!(
            &names[names.len() - 8..],
            &["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
        );
        if deg > 0 {
            // Channel-major: f_rest_1 is red coefficient 2; coefficient-major: f_rest_1 is green coefficient 1.
            let v = &ply.elements[0];
            assert_eq!(v.scalar_f32("f_rest_1").unwrap()[0], g.sh[2 * 3]);
            let t = g.to_ply(ShLayout::CoefficientMajor).unwrap();
            assert_eq!(
                t.elements[0].scalar_f32("f_rest_1").unwrap()[0],
                g.sh[3 + 1]
            );
        }
    }
}

#[test]
fn render_ply_reads_tgs_fixture_and_rejects_bad_gaussians() {
    // 4096 of the 16384 Gaussians of the tiny-TGS goldens, in TGS's own (coefficient-major) layout.
    let path = "tests/data/render/tgs_subset4096.ply";
    let g = Gaussians::read_ply(path, ShLayout::CoefficientMajor).unwrap();
    assert_eq!((g.len(), g.sh_degree), (4096, 3));
    // TGS heads: scale ≤ 0.2, opacity a sigmoid, unit quaternions.
    assert!(g
        .scales
        .iter()
        .flatten()
        .all(|&s| s > 0.0 && s <= 0.2 + 1e-6));
    assert!(g.opacities.iter().all(|&o| o > 0.0 && o < 1.0));
    assert!(g
        .rotations
        .iter()
        .all(|q| (q.iter().map(|v| v * v).sum::<f32>().sqrt() - 1.0).abs() < 1e-4));
    // Reading in the wrong layout permutes f_rest but keeps DC.
    let h = Gaussians::read_ply(path, ShLayout::ChannelMajor).unwrap();
    assert_ne!(g.sh, h.sh);
    assert!((0..g.len()).all(|i| g.sh[i * 48..i * 48 + 3] == h.sh[i * 48..i * 48 + 3]));

    let dir = tmpdir("bad");
    let small = random_gaussians(4, 1, 7);
    let mut ply = small.to_ply(ShLayout::ChannelMajor).unwrap();
    // NaN value → error naming the file, property and row.
    let pos = ply.elements[0]
        .properties
        .iter()
        .position(|p| p.name == "scale_1")
        .unwrap();
    if let PlyData::Scalar { values, .. } = &mut ply.elements[0].properties[pos].data {
        values[2] = f64::NAN;
    }
    let p = dir.join("nan.ply");
    ply.write(&p).unwrap();
    let e = Gaussians::read_ply(&p, ShLayout::ChannelMajor)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nan.ply") && e.contains("scale_1") && e.contains("row 2"),
        "{e}"
    );
    // Missing property → error naming it.
    let mut ply = small.to_ply(ShLayout::ChannelMajor).unwrap();
    ply.elements[0].properties.retain(|p| p.name != "opacity");
    let p = dir.join("noop.ply");
    ply.write(&p).unwrap();
    let e = Gaussians::read_ply(&p, ShLayout::ChannelMajor)
        .unwrap_err()
        .to_string();
    assert!(e.contains("noop.ply") && e.contains("opacity"), "{e}");
    // An odd number of f_rest properties.
    let mut ply = small.to_ply(ShLayout::ChannelMajor).unwrap();
    ply.elements[0].properties.retain(|p| p.name != "f_rest_8");
    let e = Gaussians::from_ply(&ply, ShLayout::ChannelMajor)
        .unwrap_err()
        .to_string();
    assert!(e.contains("f_rest"), "{e}");
    // No vertex element.
    let e = Gaussians::from_ply(&Ply::default(), ShLayout::ChannelMajor)
        .unwrap_err()
        .to_string();
    assert!(e.contains("vertex"), "{e}");
    // Overflowing log-scale.
    let mut ply = small.to_ply(ShLayout::ChannelMajor).unwrap();
    if let PlyData::Scalar { values, .. } = &mut ply.elements[0].properties[pos].data {
        values[0] = 1000.0;
    }
    assert!(Gaussians::from_ply(&ply, ShLayout::ChannelMajor).is_err());
}
