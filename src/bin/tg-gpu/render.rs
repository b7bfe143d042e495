//! `tg-gpu render`: a Gaussian-splat PLY to PNG, headless (the job itself is `tg_gpu::pipeline::render`).

#[allow(unused_imports)]
use tg_gpu::paths::{resolve, CGN_WEIGHTS, DINOV2_WEIGHTS, TGS_WEIGHTS};

use crate::context;

#[derive(clap::Args)]
pub struct RenderArgs {
    /// 3DGS-layout PLY (x y z, f_dc_*, f_rest_*, opacity, scale_*, rot_*).
    pub scene: std::path::PathBuf,
    /// Output PNG (with --turntable N: <stem>_000.png ... <stem>_{N-1}.png).
    #[arg(long)]
    pub out: std::path::PathBuf,
    #[arg(long, default_value_t = 512)]
    pub width: u32,
    #[arg(long, default_value_t = 512)]
    pub height: u32,
    /// Vertical field of view, degrees.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f32,
    /// Degrees around +z; 0 looks from +x (TGS view 0).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub azimuth: f32,
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub elevation: f32,
    #[arg(long, default_value_t = 1.9, allow_negative_numbers = true)]
    pub distance: f32,
    /// r,g,b in [0, 1], or white/black.
    #[arg(long, default_value = "white")]
    pub background: String,
    /// Write N frames at azimuths azimuth + 360·k/N.
    #[arg(long)]
    pub turntable: Option<usize>,
    /// The PLY uses TGS's coefficient-major f_rest order (TGS save_ply) instead of 3DGS's.
    #[arg(long)]
    pub tgs_layout: bool,
    /// Write RGBA (alpha = coverage).
    #[arg(long)]
    pub alpha: bool,
    /// Use the CPU reference renderer (no GPU needed).
    #[arg(long)]
    pub cpu: bool,
    /// Also write the depth image here: 16-bit PNG, mean depth in millimetres, 0 = uncovered.
    #[arg(long)]
    pub depth: Option<std::path::PathBuf>,
}

pub fn run(adapter: Option<&str>, a: &RenderArgs) -> tg_gpu::Result<()> {
    let RenderArgs {
        scene,
        out,
        width,
        height,
        fov,
        azimuth,
        elevation,
        distance,
        background,
        turntable,
        tgs_layout,
        alpha,
        cpu,
        depth,
    } = a;

    let bg = parse_background(background)?;
    let mut job = tg_gpu::pipeline::render::RenderJob::new(scene, out);
    job.width = *width;
    job.height = *height;
    job.orbit = tg_gpu::render::Orbit {
        azimuth_deg: *azimuth,
        elevation_deg: *elevation,
        distance: *distance,
        target: [0.0; 3],
        fov_y_deg: *fov,
    };
    job.background = bg;
    job.turntable = *turntable;
    job.alpha = *alpha;
    job.cpu = *cpu;
    job.depth_out = depth.clone();
    if *tgs_layout {
        job.layout = tg_gpu::render::ShLayout::CoefficientMajor;
    }
    // Check the options before starting a device.
    let planned = job.plan()?;
    let ctx = if *cpu { None } else { Some(context(adapter)?) };
    for p in job.run_planned(planned, ctx.as_ref())? {
        println!("{}", p.display());
    }
    Ok(())
}

/// `r,g,b` with components in [0, 1], or `white` / `black`.
fn parse_background(s: &str) -> tg_gpu::Result<[f32; 3]> {
    match s.trim() {
        "white" => return Ok([1.0; 3]),
        "black" => return Ok([0.0; 3]),
        _ => {}
    }
    let v: Vec<f32> = s
        .split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            tg_gpu::Error::input(format!("--background `{s}`: expected r,g,b or white/black"))
        })?;
    if v.len() != 3 || !v.iter().all(|c| (0.0..=1.0).contains(c)) {
        return Err(tg_gpu::Error::input(format!(
            "--background `{s}`: expected three numbers in [0, 1]"
        )));
    }
    Ok([v[0], v[1], v[2]])
}
