//! A wgpu validation error in the middle of a recorded stage becomes an `Error` naming the stage — never a panic or
//! a hang — and the context stays usable: the next stage runs and matches its CPU reference. The error is provoked
//! by binding, as a storage tensor, a buffer created without STORAGE usage (what a corrupted tensor would be).

mod common;

use std::sync::Arc;

use common::test_context;
use tg_gpu::gpu::{DType, Tensor};
use tg_gpu::ops::elementwise::add;

#[test]
fn validation_error_mid_stage_is_an_error_naming_the_stage() {
    let ctx = test_context();
    let good = ctx.upload_f32(&[1.0, 2.0, 3.0, 4.0], &[4]).unwrap();
    let bad_buf = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("not a storage buffer"),
        size: 16,
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    let bad = Tensor {
        buf: Arc::new(bad_buf),
        shape: [4].into(),
        dtype: DType::F32,
        offset: 0,
    };
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        ctx.run("stage with a broken tensor", |st| {
            let x = add(st, &good, &good)?;
            add(st, &x, &bad).map(drop)
        })
    }));
    let r = r.expect("a validation error must not panic");
    let e = r.expect_err("binding a non-storage buffer must fail");
    let msg = e.to_string();
    assert!(msg.contains("stage with a broken tensor"), "{msg}");
    // The context is still usable afterwards.
    let y = ctx.run("after", |st| add(st, &good, &good)).unwrap();
    assert_eq!(ctx.download_f32(&y).unwrap(), vec![2.0, 4.0, 6.0, 8.0]);
}
