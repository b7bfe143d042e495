//! `tg-gpu reconstruct`: TGS reconstruction of one image (the job itself is `tg_gpu::pipeline::reconstruct`).

#[allow(unused_imports)]
use tg_gpu::paths::{resolve, CGN_WEIGHTS, DINOV2_WEIGHTS, TGS_WEIGHTS};

use crate::context;

#[derive(clap::Args)]
pub struct ReconstructArgs {
    /// PNG, JPEG or WebP; RGBA (object on transparent) or RGB (taken as opaque).
    pub image: std::path::PathBuf,
    /// Converted TGS checkpoint (`tg-gpu convert model_lvis_rel.ckpt ...`; default weights/tgs.safetensors
    /// in the working directory, else in the source tree).
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
    /// facebook/dinov2-base `model.safetensors` (Hugging Face names, used as is; default
    /// weights/dinov2-base.safetensors, found as --weights is).
    #[arg(long)]
    pub dinov2: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = tg_gpu::models::tgs::camera::DEFAULT_DISTANCE)]
    pub camera_distance: f32,
    /// Condition camera vertical field of view, degrees.
    #[arg(long, default_value_t = tg_gpu::models::tgs::camera::DEFAULT_FOV_DEG)]
    pub fov: f32,
    /// Output PLY of the coarse points.
    #[arg(long)]
    pub points: Option<std::path::PathBuf>,
    /// Output PLY of the dense cloud (x y z, colour from each Gaussian's SH DC term).
    #[arg(long)]
    pub cloud: Option<std::path::PathBuf>,
    /// Output 3DGS PLY of the Gaussians (standard channel-major f_rest, what splat viewers open).
    #[arg(long)]
    pub gaussians: Option<std::path::PathBuf>,
    /// Write --gaussians with TGS's coefficient-major f_rest order instead.
    #[arg(long)]
    pub tgs_layout: bool,
    /// Output PNG of view 0 (the condition camera's pose, 512², white background).
    #[arg(long)]
    pub png: Option<std::path::PathBuf>,
    /// With --png: N views orbiting the object, <stem>_000.png ...
    #[arg(long)]
    pub turntable: Option<usize>,
    /// Every stage tensor under the official fixture's golden names (safetensors).
    #[arg(long)]
    pub dump: Option<std::path::PathBuf>,
}

pub fn run(adapter: Option<&str>, a: &ReconstructArgs) -> tg_gpu::Result<()> {
    let ReconstructArgs {
        image,
        weights,
        dinov2,
        camera_distance,
        fov,
        points,
        cloud,
        gaussians,
        tgs_layout,
        png,
        turntable,
        dump,
    } = a;

    use tg_gpu::pipeline::reconstruct::{reconstruct, ReconstructOptions, ReconstructOutputs};
    let opts = ReconstructOptions {
        image: image.clone(),
        weights: resolve(weights.as_deref(), TGS_WEIGHTS),
        dinov2: resolve(dinov2.as_deref(), DINOV2_WEIGHTS),
        distance: *camera_distance,
        fov_deg: *fov,
        outputs: ReconstructOutputs {
            points: points.clone(),
            cloud: cloud.clone(),
            gaussians: gaussians.clone(),
            tgs_layout: *tgs_layout,
            png: png.clone(),
            turntable: *turntable,
            dump: dump.clone(),
        },
    };
    // Outputs are checked before the adapter is even opened.
    opts.plan()?;
    let ctx = context(adapter)?;
    let r = reconstruct(&ctx, &opts)?;
    println!("adapter: {}", ctx.describe());
    println!(
        "{}: {} coarse points → {} points → {} Gaussians (load + upload {:.1} ms, network + readback {:.1} ms, outputs {:.1} ms)",
        image.display(),
        r.coarse_points,
        r.points,
        r.gaussians,
        r.ms_load,
        r.ms_gpu,
        r.ms_write
    );
    for p in &r.written {
        println!("wrote {}", p.display());
    }
    Ok(())
}
