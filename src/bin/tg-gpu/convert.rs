//! `tg-gpu convert`: a PyTorch zip checkpoint → safetensors (the conversion itself is `tg_gpu::weights::pth`).

use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ConvertArgs {
    pub input: PathBuf,
    pub output: PathBuf,
    /// Top-level checkpoint key holding the weights (default: `state_dict` when present, else the whole file).
    #[arg(long)]
    pub key: Option<String>,
}

pub fn run(a: &ConvertArgs) -> tg_gpu::Result<()> {
    let ConvertArgs { input, output, key } = a;

    let r = tg_gpu::weights::pth::convert_pth(input, output, key.as_deref())?;
    println!(
        "{} -> {}: {} tensors, {} bytes (key `{}`)",
        input.display(),
        output.display(),
        r.tensors,
        r.bytes,
        r.source_key
    );
    Ok(())
}
