#![no_main]
use libfuzzer_sys::fuzz_target;
use tg_gpu::io::ply::Ply;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = Ply::parse(data, std::path::Path::new("f.ply")) {
        let _ = p.to_bytes();
    }
});
