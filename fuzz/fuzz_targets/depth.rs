#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    common::with_file(data, "png", |p| {
        if let Ok(d) = tg_gpu::io::depth::read_depth(p) {
            let _ = tg_gpu::io::depth::read_mask_image(p, d.width, d.height);
        }
    });
});
