//! `cargo bench --bench kernels`: the same table as `tg-gpu bench kernels` (adapter named, CPU reference in the
//! same run). Pass `--full` after `--` for the full sizes.

// The bench code lives beside the binary (it is not library API); this target builds the same module.
#[path = "../src/bin/tg-gpu/bench/mod.rs"]
#[allow(dead_code)]
mod bench;

fn main() {
    let full = std::env::args().any(|a| a == "--full");
    let ctx = match tg_gpu::gpu::Context::from_env() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    match bench::bench_kernels(&ctx, !full) {
        Ok(rows) => bench::print_table(&ctx, "cargo bench --bench kernels", &rows),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
