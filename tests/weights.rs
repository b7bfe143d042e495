//! The safetensors loader and writer: round trip through our writer and the `safetensors` crate's reader, dtype
//! widening (f16/bf16/f64/i64), and errors that name the file, the tensor, the expected and the found shape.

mod common;

use std::borrow::Cow;
use std::collections::BTreeMap;

use tg_gpu::weights::{f16_to_f32, write_safetensors, SafeTensors, WDType, WriteTensor};

fn tmpdir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tg-gpu-test-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn t<'a>(name: &str, dtype: WDType, shape: &[usize], data: Vec<u8>) -> WriteTensor<'a> {
    WriteTensor {
        name: name.into(),
        dtype,
        shape: shape.to_vec(),
        data: Cow::Owned(data),
    }
}

#[test]
fn round_trip_and_widening() {
    let dir = tmpdir("st");
    let path = dir.join("w.safetensors");
    let f32s: Vec<f32> = (0..6).map(|i| i as f32 * 0.5 - 1.0).collect();
    let halfs: Vec<u16> = vec![0x3c00, 0xc000, 0x3555, 0x0001, 0x7c00, 0x0000]; // 1, -2, 0.33325, 2^-24, inf, 0
    let bf16s: Vec<u16> = f32s.iter().map(|v| (v.to_bits() >> 16) as u16).collect();
    let f64s: Vec<f64> = vec![1.5, -2.25];
    let i64s: Vec<i64> = vec![97186];
    let mut meta = BTreeMap::new();
    meta.insert("format".to_string(), "pt".to_string());
    write_safetensors(
        &path,
        &[
            t(
                "enc.layer.0.weight",
                WDType::F32,
                &[2, 3],
                bytemuck::cast_slice(&f32s).to_vec(),
            ),
            t(
                "enc.layer.0.half",
                WDType::F16,
                &[6],
                bytemuck::cast_slice(&halfs).to_vec(),
            ),
            t(
                "enc.bf",
                WDType::BF16,
                &[3, 2],
                bytemuck::cast_slice(&bf16s).to_vec(),
            ),
            t("d", WDType::F64, &[2], bytemuck::cast_slice(&f64s).to_vec()),
            t(
                "bn.num_batches_tracked",
                WDType::I64,
                &[],
                bytemuck::cast_slice(&i64s).to_vec(),
            ),
        ],
        &meta,
    )
    .unwrap();
    // The reference reader accepts our file.
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.len(), 5);
    assert_eq!(st.tensor("enc.layer.0.weight").unwrap().shape(), &[2, 3]);

    let w = SafeTensors::open(&path).unwrap();
    assert_eq!(w.metadata.get("format").map(|s| s.as_str()), Some("pt"));
    let vb = w.var_builder().pp("enc").pp("layer.0");
    assert_eq!(vb.get_f32("weight", &[2, 3]).unwrap(), f32s);
    let h = vb.get_f32("half", &[6]).unwrap();
    assert_eq!(&h[..2], &[1.0, -2.0]);
    assert!((h[2] - 0.333_251_95).abs() < 1e-7);
    assert_eq!(h[3], 2f32.powi(-24));
    assert!(h[4].is_infinite());
    assert_eq!(
        w.get_f32("enc.bf", &[3, 2]).unwrap(),
        f32s,
        "bf16 of these values is exact"
    );
    assert_eq!(w.get_f32("d", &[2]).unwrap(), vec![1.5, -2.25]);
    assert_eq!(
        w.get_f32("bn.num_batches_tracked", &[]).unwrap(),
        vec![97186.0]
    );
    assert_eq!(f16_to_f32(0xfbff), -65504.0);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn errors_name_file_tensor_and_shapes() {
    let dir = tmpdir("st-err");
    let path = dir.join("w.safetensors");
    write_safetensors(
        &path,
        &[t("a.weight", WDType::F32, &[4, 2], vec![0; 32])],
        &BTreeMap::new(),
    )
    .unwrap();
    let w = SafeTensors::open(&path).unwrap();
    let e = w
        .var_builder()
        .pp("a")
        .get_f32("weight", &[2, 4])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("a.weight")
            && e.contains("[2, 4]")
            && e.contains("[4, 2]")
            && e.contains("w.safetensors"),
        "{e}"
    );
    let e = w
        .var_builder()
        .get_f32("missing.bias", &[4])
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.bias") && e.contains("missing"), "{e}");
    // Truncated and non-safetensors files are refused with the path in the message.
    let bad = dir.join("trunc.safetensors");
    let full = std::fs::read(&path).unwrap();
    std::fs::write(&bad, &full[..full.len() - 5]).unwrap();
    let e = SafeTensors::open(&bad)
        .err()
        .expect("truncated file accepted")
        .to_string();
    assert!(e.contains("trunc.safetensors"), "{e}");
    let e = SafeTensors::open(dir.join("nope.safetensors"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("nope.safetensors"), "{e}");
    // A writer given inconsistent bytes refuses and leaves no file behind.
    let out = dir.join("never.safetensors");
    assert!(write_safetensors(
        &out,
        &[t("x", WDType::F32, &[3], vec![0; 8])],
        &BTreeMap::new()
    )
    .is_err());
    assert!(!out.exists());
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn uploaded_weights_read_back_on_the_gpu() {
    let dir = tmpdir("st-gpu");
    let path = dir.join("w.safetensors");
    let v: Vec<f32> = (0..12).map(|i| (i as f32).sin()).collect();
    write_safetensors(
        &path,
        &[t(
            "m.w",
            WDType::F32,
            &[3, 4],
            bytemuck::cast_slice(&v).to_vec(),
        )],
        &BTreeMap::new(),
    )
    .unwrap();
    let w = SafeTensors::open(&path).unwrap();
    let ctx = common::test_context();
    let g = w
        .var_builder()
        .pp("m")
        .get_tensor(&ctx, "w", &[3, 4])
        .unwrap();
    assert_eq!(ctx.download_f32(&g).unwrap(), v);
    std::fs::remove_dir_all(dir).ok();
}
