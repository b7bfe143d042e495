//! `tg-gpu reconstruct`: one image → the 2048-point coarse cloud (TGS part 1), written as a PLY. Weights are the
//! converted TGS checkpoint (`tg-gpu convert model_lvis_rel.ckpt weights/tgs.safetensors`) and dinov2-base's
//! `model.safetensors` as Hugging Face ships it (its names are the ones the point generator's backbone uses).
//! Points are in TGS's object frame (the condition camera sits at distance `--camera-distance` on +x, spec §1.3).

use std::path::{Path, PathBuf};

use crate::gpu::Context;
use crate::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::coarse::CoarseWeights;
use crate::models::tgs::image::{load_cond_image, COND_SIZE};
use crate::weights::SafeTensors;
use crate::{Error, Result};

pub const DEFAULT_TGS_WEIGHTS: &str = "weights/tgs.safetensors";
pub const DEFAULT_DINOV2_WEIGHTS: &str = "weights/dinov2-base.safetensors";

/// How a user gets the weights (printed when a file is missing).
pub const HOW_TO_GET_WEIGHTS: &str = "get them with internet access: \
(1) huggingface-cli download VAST-AI/TriplaneGaussian model_lvis_rel.ckpt, then \
`tg-gpu convert model_lvis_rel.ckpt weights/tgs.safetensors`; \
(2) huggingface-cli download facebook/dinov2-base model.safetensors, then copy it to \
weights/dinov2-base.safetensors (no conversion needed). See weights/README.md";

fn open_weights(path: &Path, what: &str) -> Result<SafeTensors> {
    if !path.exists() {
        return Err(Error::file(
            path,
            format!("{what} weights not found; {HOW_TO_GET_WEIGHTS}"),
        ));
    }
    SafeTensors::open(path)
}

/// What one reconstruction did.
pub struct ReconstructReport {
    pub points: Vec<f32>,
    pub ms_load: f64,
    pub ms_gpu: f64,
}

/// Run the coarse reconstruction of `image` and write the 2048 points to `out` (binary PLY, atomically).
pub fn reconstruct_points(
    ctx: &Context,
    image: &Path,
    tgs: &Path,
    dinov2: &Path,
    distance: f32,
    fov_deg: f32,
    out: &Path,
) -> Result<ReconstructReport> {
    let t0 = std::time::Instant::now();
    // Read the input first: a bad image fails before any weights are touched.
    let img = load_cond_image(image)?;
    let cam = CondCamera::new(distance, fov_deg, COND_SIZE)?;
    let w = CoarseWeights::load(&open_weights(tgs, "TGS")?, &open_weights(dinov2, "DINOv2")?)?;
    let model = w.upload(ctx, COND_SIZE)?;
    let ms_load = t0.elapsed().as_secs_f64() * 1e3;
    let t1 = std::time::Instant::now();
    let res = model.run(ctx, &img, &cam)?;
    let points = ctx.download_f32(&res.points)?;
    let ms_gpu = t1.elapsed().as_secs_f64() * 1e3;
    if points.iter().any(|v| !v.is_finite()) {
        return Err(Error::input(
            "the network produced non-finite points; check the weights",
        ));
    }
    let n = points.len() / 3;
    let mut el = PlyElement::new("vertex", n);
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        let v: Vec<f32> = (0..n).map(|i| points[3 * i + c]).collect();
        el.push(PlyProperty::scalar_f32(name, &v))?;
    }
    let ply = Ply {
        format: PlyFormat::BinaryLittleEndian,
        comments: vec![format!(
            "tg-gpu coarse reconstruction of {}",
            image.display()
        )],
        elements: vec![el],
    };
    ply.write(out)?;
    Ok(ReconstructReport {
        points,
        ms_load,
        ms_gpu,
    })
}

/// Defaults relative to the working directory.
pub fn default_paths() -> (PathBuf, PathBuf) {
    (
        PathBuf::from(DEFAULT_TGS_WEIGHTS),
        PathBuf::from(DEFAULT_DINOV2_WEIGHTS),
    )
}
