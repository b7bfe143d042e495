//! The `tg-gpu` command line. Every failure prints one clear error and exits non-zero; nothing panics.

mod alloc_count;
mod bench;
mod bench_cmd;
mod bench_grasp;
mod convert;
mod grasp;
mod grasp_cloud;
mod info;
mod reconstruct;
mod render;
mod signals;

use clap::{Parser, Subcommand};

#[global_allocator]
static ALLOC: alloc_count::Counting = alloc_count::Counting;
use tg_gpu::gpu::Context;

#[derive(Parser)]
#[command(
    name = "tg-gpu",
    version,
    about = "Single-image 6-DoF grasping on wgpu compute"
)]
struct Cli {
    /// Adapter to use: auto (hardware if present), hardware, software. Also TG_GPU_ADAPTER (where an empty value
    /// means unset, i.e. auto).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

// GraspCloud's argument struct is large; the enum is parsed once, so the size difference does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Cmd {
    /// List adapters and show the chosen one's limits and features.
    Info,
    /// Convert a PyTorch zip checkpoint (.pth/.ckpt) to safetensors (restricted unpickler: never runs code).
    Convert(convert::ConvertArgs),
    /// Contact-GraspNet on a point cloud / depth image / cgn-pytorch scene → ranked 6-DoF grasps.
    GraspCloud(grasp_cloud::GraspCloudArgs),
    /// TGS reconstruction: one RGBA/RGB image → coarse points, dense cloud, 3D Gaussians, PNG views, stage dump.
    Reconstruct(reconstruct::ReconstructArgs),
    /// One RGB(A) image → ranked 6-DoF grasps in metres: TGS reconstruction, then Contact-GraspNet on the cloud.
    Grasp(grasp::GraspArgs),
    /// Render a Gaussian-splat PLY to PNG (headless), from an orbit camera around the origin.
    Render(render::RenderArgs),
    /// Benchmarks (median of N runs, CPU reference in the same run, adapter named). Without a subcommand: every
    /// bench briefly, one table (the full-size TGS forward and pipeline only on a hardware adapter).
    Bench {
        #[command(subcommand)]
        what: Option<bench_cmd::BenchWhat>,
    },
}

/// The adapter every command that needs a device opens (`--adapter`, else `TG_GPU_ADAPTER`, else auto).
fn context(adapter: Option<&str>) -> tg_gpu::Result<Context> {
    Context::open(adapter)
}

fn run(cli: Cli) -> tg_gpu::Result<()> {
    // A bad --adapter is an error even for a command or mode that opens no device (`--cpu`).
    if let Some(a) = &cli.adapter {
        a.parse::<tg_gpu::gpu::AdapterChoice>()?;
    }
    match &cli.cmd {
        Cmd::Render(a) => render::run(cli.adapter.as_deref(), a),
        Cmd::Info => info::run(cli.adapter.as_deref()),
        Cmd::Convert(a) => convert::run(a),
        Cmd::GraspCloud(a) => tg_gpu::pipeline::cloud_command::run_grasp_cloud(
            cli.adapter.as_deref(),
            &a.clone().into_options(),
        ),
        Cmd::Reconstruct(a) => reconstruct::run(cli.adapter.as_deref(), a),
        Cmd::Grasp(a) => grasp::run(cli.adapter.as_deref(), a),
        Cmd::Bench { what: None } => bench_cmd::run_all(cli.adapter.as_deref()),
        Cmd::Bench { what: Some(w) } => bench_cmd::run(cli.adapter.as_deref(), w),
    }
}

fn main() {
    quiet_wayland_probe();
    signals::install();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// Mesa's drivers probe for a Wayland display (libwayland-client's `wl_display_connect`), which prints
/// "error: XDG_RUNTIME_DIR is invalid or not set" when that variable is unset (headless CI, containers). A display
/// named by an absolute path needs no runtime directory: point the probe at one that cannot exist, so it fails
/// quietly, without creating any directory (an earlier version made `$TMPDIR/tg-gpu-runtime`) and without
/// depending on TMPDIR at all. Without XDG_RUNTIME_DIR a relative WAYLAND_DISPLAY cannot be reached anyway; an
/// absolute one, or WAYLAND_SOCKET, the user set is kept.
fn quiet_wayland_probe() {
    let absolute =
        std::env::var_os("WAYLAND_DISPLAY").is_some_and(|d| std::path::Path::new(&d).is_absolute());
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("WAYLAND_SOCKET").is_none()
        && !absolute
    {
        // Set first thing in main, before any thread exists.
        std::env::set_var("WAYLAND_DISPLAY", "/nonexistent/tg-gpu-no-wayland-display");
    }
}
