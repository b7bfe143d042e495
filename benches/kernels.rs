//! `cargo bench --bench kernels`: the same table as `tg-gpu bench kernels` (adapter named, CPU reference in the
//! same run). Pass `--full` after `--` for the full sizes.

fn main() {
    let full = std::env::args().any(|a| a == "--full");
    let ctx = match tg_gpu::gpu::Context::from_env() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    match tg_gpu::bench::bench_kernels(&ctx, !full) {
        Ok(rows) => tg_gpu::bench::print_table(&ctx, "cargo bench --bench kernels", &rows),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
