#[derive(clap::Args)]
pub struct BenchGraspArgs {}
pub fn run_bench_grasp(_c: &crate::gpu::Context, _b: &BenchGraspArgs) -> crate::Result<()> {
    Err(crate::Error::input("WIP"))
}
