#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use tg_gpu::weights::pth::{Pickle, UnpickleOptions};

fuzz_target!(|data: &[u8]| {
    for placeholders in [false, true] {
        for allow_numpy in [false, true] {
            let o = UnpickleOptions {
                allow_numpy,
                placeholders,
            };
            if let Ok(p) = Pickle::load(data, "f.pkl", o) {
                let root = p.dict_get(p.root, "state_dict").unwrap_or(p.root);
                let _ = p.tensors(root, Path::new("f.pkl"));
            }
        }
    }
});
