#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;

// The first byte picks the extension the loader is told (the decoder still sniffs the content).
fuzz_target!(|data: &[u8]| {
    let Some((&k, rest)) = data.split_first() else {
        return;
    };
    let ext = ["png", "jpg", "webp"][k as usize % 3];
    common::with_file(rest, ext, |p| {
        let _ = tg_gpu::pipeline::reconstruct::load_cond_image(p);
    });
});
