//! `tg-gpu bench grasp` flags; the bench itself is `crate::bench::grasp::bench_grasp`.

use std::path::PathBuf;

use crate::bench::grasp::BenchGraspOptions;

#[derive(clap::Args, Debug, Clone)]
pub struct BenchGraspArgs {
    /// Timed repetitions (after one warm-up).
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Input cloud (default: the bundled scene examples/cgn_005274/cloud.npy, 20000 points).
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Skip the CPU reference run.
    #[arg(long)]
    pub no_cpu: bool,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Also list GPU time per kernel (summed over its dispatches), largest first.
    #[arg(long)]
    pub kernels: bool,
}

impl BenchGraspArgs {
    /// The library's options: the same fields, parsed.
    pub fn into_options(self) -> BenchGraspOptions {
        BenchGraspOptions {
            reps: self.reps,
            input: self.input,
            no_cpu: self.no_cpu,
            weights: self.weights,
            kernels: self.kernels,
        }
    }
}
