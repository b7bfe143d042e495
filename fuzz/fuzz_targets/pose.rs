#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    common::with_file(data, "npy", |p| {
        let _ = tg_gpu::io::pose::read_camera_pose(p);
    });
});
