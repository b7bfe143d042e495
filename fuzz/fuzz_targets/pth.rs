#![no_main]
use libfuzzer_sys::fuzz_target;
use tg_gpu::weights::pth::Checkpoint;

fuzz_target!(|data: &[u8]| {
    if let Ok(c) = Checkpoint::from_bytes(data, std::path::Path::new("f.pth")) {
        if let Ok(r) = c.weights_root(None) {
            let _ = c.tensors_dedup(r);
        }
    }
});
