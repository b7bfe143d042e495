#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    common::with_file(data, "npz", |p| {
        let _ = tg_gpu::io::npy::read_npz_array(p, "arr_0");
        let _ = tg_gpu::pipeline::cloud::load_input(p, &Default::default());
    });
});
