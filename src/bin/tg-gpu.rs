//! The tg-gpu command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "tg-gpu", about = "Single-image 6-DoF grasping on wgpu compute")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Convert a PyTorch zip checkpoint (.pth/.ckpt) to safetensors (restricted unpickler, no code execution).
    Convert {
        input: PathBuf,
        output: PathBuf,
        /// Top-level checkpoint key holding the weights (default: `state_dict` when present, else the whole file).
        #[arg(long)]
        key: Option<String>,
    },
}

fn run(cli: Cli) -> tg_gpu::Result<()> {
    match cli.cmd {
        Cmd::Convert { input, output, key } => {
            let r = tg_gpu::weights::pth::convert_pth(&input, &output, key.as_deref())?;
            println!(
                "{} → {}: {} tensors, {} bytes (key `{}`)",
                input.display(),
                output.display(),
                r.tensors,
                r.bytes,
                r.source_key
            );
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    env_logger::init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
