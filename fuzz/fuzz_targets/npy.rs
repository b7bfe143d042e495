#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use tg_gpu::io::npy::{object_dict_array, parse_npy, Npy};

fuzz_target!(|data: &[u8]| {
    if let Ok(n) = parse_npy(data, Path::new("f.npy")) {
        match n {
            Npy::Array(a) => {
                let _ = a.to_f64();
            }
            Npy::Object(p) => {
                let _ = object_dict_array(&p, "x");
            }
        }
    }
});
