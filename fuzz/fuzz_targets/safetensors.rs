#![no_main]
mod common;
use libfuzzer_sys::fuzz_target;
use tg_gpu::weights::SafeTensors;

fuzz_target!(|data: &[u8]| {
    common::with_file(data, "safetensors", |p| {
        if let Ok(st) = SafeTensors::open(p) {
            let names: Vec<String> = st.names().map(String::from).collect();
            for n in names {
                if let Ok(s) = st.shape(&n) {
                    let _ = st.get_f32(&n, &s);
                }
            }
        }
    });
});
