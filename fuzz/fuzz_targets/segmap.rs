#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;

// The first byte picks the format (PNG image or .npy array); the size asked for is 4×4 / 16 labels.
fuzz_target!(|data: &[u8]| {
    let Some((&k, rest)) = data.split_first() else {
        return;
    };
    let ext = if k % 2 == 0 { "png" } else { "npy" };
    common::with_file(rest, ext, |p| {
        let _ = tg_gpu::io::segmap::read_segmap(p, 4, 4);
        let _ = tg_gpu::io::segmap::read_labels(p, 16);
    });
});
