#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;
use tg_gpu::render::gaussian_ply::{Gaussians, ShLayout};

fuzz_target!(|data: &[u8]| {
    common::with_file(data, "ply", |p| {
        let _ = Gaussians::read_ply(p, ShLayout::ChannelMajor);
        // The cloud path reads PLY through its own loader.
        let _ = tg_gpu::pipeline::cloud::load_input(p, &Default::default());
    });
});
