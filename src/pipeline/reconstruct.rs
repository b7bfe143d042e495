//! Image → TGS reconstruction, with its files: `tg-gpu reconstruct`. Reads the image and the two weight files,
//! runs the whole forward in one submission, reads back only what the requested outputs need, and writes the
//! outputs: the coarse points and the dense cloud (PLY), the 3D Gaussians (3DGS PLY; TGS's coefficient-major
//! `f_rest` order on request), PNG views through the tile splatter with TGS's camera conventions, and a
//! safetensors dump of every stage under the official fixture's golden names.
//!
//! All-or-nothing: every output path is checked before any work, every output is built in memory, checked finite,
//! and only then written (each through a temporary file and a rename); a failure in any leaves none behind.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::gpu::{Context, DType, Tensor};
use crate::io::image::decode_file;
use crate::io::ply::{Ply, PlyElement, PlyFormat, PlyProperty};
use crate::models::tgs::camera::CondCamera;
use crate::models::tgs::image::{cond_from_rgba, resize_to_cond, CondImage, COND_SIZE};
use crate::models::tgs::model::{TgsOutput, TgsWeights};
use crate::outputs::OutputPlan;
use crate::render::camera::{Camera, Orbit};
use crate::render::cpu::RenderOptions;
use crate::render::gaussian_ply::{Gaussians, ShLayout};
use crate::render::gpu::{render_gpu, GpuScene};
use crate::render::png::encode_png;
use crate::weights::{safetensors_bytes, SafeTensors, WDType, WriteTensor};
use crate::{Error, Result};

pub use crate::paths::{
    DINOV2_WEIGHTS as DEFAULT_DINOV2_WEIGHTS, TGS_WEIGHTS as DEFAULT_TGS_WEIGHTS,
};

/// How a user gets the weights (printed when a file is missing).
pub const HOW_TO_GET_WEIGHTS: &str = "get them with internet access: \
(1) huggingface-cli download VAST-AI/TriplaneGaussian model_lvis_rel.ckpt, then \
`tg-gpu convert model_lvis_rel.ckpt weights/tgs.safetensors`; \
(2) huggingface-cli download facebook/dinov2-base model.safetensors, then copy it to \
weights/dinov2-base.safetensors (no conversion needed). See weights/README.md";

/// TGS's render settings (spec §1.4, §10): 512², white background.
pub const VIEW_SIZE: u32 = 512;

/// Load an image file as TGS's 252×252 condition image.
pub fn load_cond_image(path: &Path) -> Result<CondImage> {
    let img = decode_file(path)?;
    let r = resize_to_cond(&img);
    cond_from_rgba(&r, COND_SIZE).map_err(|e| match e {
        Error::Input(m) => Error::file(path, m),
        other => other,
    })
}

/// Opens a weight file with an error that says what it is and how to get it.
pub fn open_weights(path: &Path, what: &str) -> Result<SafeTensors> {
    if path.is_dir() {
        return Err(Error::file(
            path,
            format!("is a directory, expected the {what} weights (.safetensors)"),
        ));
    }
    if !path.exists() {
        return Err(Error::file(
            path,
            format!("{what} weights not found; {HOW_TO_GET_WEIGHTS}"),
        ));
    }
    SafeTensors::open(path)
}

/// What `reconstruct` writes; at least one must be set.
#[derive(Clone, Debug, Default)]
pub struct ReconstructOutputs {
    /// The coarse points (PLY, `x y z`).
    pub points: Option<PathBuf>,
    /// The dense cloud the Gaussians sit on (PLY, `x y z red green blue`, colour from the SH DC term).
    pub cloud: Option<PathBuf>,
    /// The 3D Gaussians (3DGS PLY).
    pub gaussians: Option<PathBuf>,
    /// Write `f_rest` in TGS's coefficient-major order instead of the 3DGS channel-major one.
    pub tgs_layout: bool,
    /// A PNG of view 0 (the condition camera's pose), or with `turntable` N frames `<stem>_<k:03>.png`.
    pub png: Option<PathBuf>,
    pub turntable: Option<usize>,
    /// Every stage tensor under the fixture's golden names (safetensors).
    pub dump: Option<PathBuf>,
}

/// Everything `reconstruct` takes.
#[derive(Clone, Debug)]
pub struct ReconstructOptions {
    pub image: PathBuf,
    pub weights: PathBuf,
    pub dinov2: PathBuf,
    pub distance: f32,
    pub fov_deg: f32,
    pub outputs: ReconstructOutputs,
}

/// What one reconstruction did.
#[derive(Debug)]
pub struct ReconstructReport {
    pub coarse_points: usize,
    pub points: usize,
    pub gaussians: usize,
    pub written: Vec<PathBuf>,
    pub ms_load: f64,
    pub ms_gpu: f64,
    pub ms_write: f64,
}

fn ext_is(p: &Path, exts: &[&str]) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| exts.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// The PNG path of turntable frame `k`: `<stem>_<k:03>.png` beside `p` (`reconstruct --turntable`, `grasp
/// --png-3d --turntable`).
pub fn frame_path(p: &Path, k: usize) -> PathBuf {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    p.parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
        .join(format!("{stem}_{k:03}.png"))
}

impl ReconstructOptions {
    /// Every output path the run will write, checked: extensions, parents, no two the same, none an input.
    pub fn plan(&self) -> Result<OutputPlan> {
        let o = &self.outputs;
        if o.points.is_none()
            && o.cloud.is_none()
            && o.gaussians.is_none()
            && o.png.is_none()
            && o.dump.is_none()
        {
            return Err(Error::input(
                "nothing to write: give at least one of --points, --cloud, --gaussians, --png, --dump",
            ));
        }
        let mut set = OutputPlan::new();
        set.input(&self.image)
            .input(&self.weights)
            .input(&self.dinov2);
        for (p, exts, what) in [
            (&o.points, &["ply"][..], "--points"),
            (&o.cloud, &["ply"][..], "--cloud"),
            (&o.gaussians, &["ply"][..], "--gaussians"),
            (&o.dump, &["safetensors"][..], "--dump"),
        ] {
            if let Some(p) = p {
                if !ext_is(p, exts) {
                    return Err(Error::input(format!(
                        "{what} `{}` must end in .{}",
                        p.display(),
                        exts[0]
                    )));
                }
                set.output(what, p);
            }
        }
        if let Some(p) = &o.png {
            if !ext_is(p, &["png"]) {
                return Err(Error::input(format!(
                    "--png `{}` must end in .png",
                    p.display()
                )));
            }
            match o.turntable {
                None => {
                    set.output("--png", p);
                }
                Some(0) => return Err(Error::input("--turntable needs at least 1 frame")),
                Some(n) if n > 3600 => {
                    return Err(Error::input(format!(
                        "--turntable {n}: at most 3600 frames"
                    )))
                }
                Some(n) => {
                    for k in 0..n {
                        set.output("--png (turntable frame)", frame_path(p, k));
                    }
                }
            }
        } else if o.turntable.is_some() {
            return Err(Error::input("--turntable needs --png"));
        }
        set.check()?;
        Ok(set)
    }
}

/// Run the reconstruction and write the requested outputs.
pub fn reconstruct(ctx: &Context, opts: &ReconstructOptions) -> Result<ReconstructReport> {
    let t0 = Instant::now();
    let mut set = opts.plan()?;
    let cam = CondCamera::new(opts.distance, opts.fov_deg, COND_SIZE)?;
    // Read the input first: a bad image fails before any weights are touched.
    let img = load_cond_image(&opts.image)?;
    if !img.mask.iter().any(|&a| a > 0.5) {
        return Err(Error::file(
            &opts.image,
            "has no foreground: no pixel's alpha is above 0.5 (TGS needs the object on a transparent background, \
             or an opaque RGB image)",
        ));
    }
    let tgs = open_weights(&opts.weights, "TGS")?;
    let dino = open_weights(&opts.dinov2, "DINOv2 (point generator)")?;
    let w = TgsWeights::load(&tgs, &dino)?;
    let model = w.upload(ctx, COND_SIZE)?;
    let ms_load = t0.elapsed().as_secs_f64() * 1e3;

    let t1 = Instant::now();
    let out = model.run(ctx, &img, &cam)?;
    let host = HostGaussians::download(ctx, &out)?;
    let o = &opts.outputs;
    let dump = match &o.dump {
        Some(_) => Some(dump_tensors(ctx, &out)?),
        None => None,
    };
    let coarse = ctx.download_f32(&out.points_coarse)?;
    let points = ctx.download_f32(out.points())?;
    let ms_gpu = t1.elapsed().as_secs_f64() * 1e3;
    check_finite("coarse points", &coarse)?;
    check_finite("dense points", &points)?;
    host.g.validate().map_err(|e| {
        Error::input(format!(
            "the network produced invalid Gaussians ({e}); the weights are likely corrupt"
        ))
    })?;

    let t2 = Instant::now();
    if let Some(p) = &o.points {
        set.put(p, xyz_ply(&coarse, None, "TGS coarse points")?.to_bytes()?)?;
    }
    if let Some(p) = &o.cloud {
        let rgb = host.dc_colours();
        set.put(
            p,
            xyz_ply(&points, Some(&rgb), "TGS dense cloud")?.to_bytes()?,
        )?;
    }
    if let Some(p) = &o.gaussians {
        let layout = if o.tgs_layout {
            ShLayout::CoefficientMajor
        } else {
            ShLayout::ChannelMajor
        };
        set.put(p, host.g.to_ply(layout)?.to_bytes()?)?;
    }
    if let Some(p) = &o.png {
        let scene = GpuScene::upload(ctx, &host.g)?;
        let base = Orbit {
            distance: opts.distance,
            fov_y_deg: opts.fov_deg,
            ..Orbit::default()
        };
        let views: Vec<(Camera, PathBuf)> = match o.turntable {
            None => vec![(Camera::orbit(VIEW_SIZE, VIEW_SIZE, &base)?, p.clone())],
            Some(n) => Camera::turntable(VIEW_SIZE, VIEW_SIZE, &base, n)?
                .into_iter()
                .enumerate()
                .map(|(k, c)| (c, frame_path(p, k)))
                .collect(),
        };
        for (camera, path) in views {
            let image = render_gpu(ctx, &scene, &camera, &RenderOptions::default())?;
            set.put(&path, encode_png(&image, false)?)?;
        }
    }
    if let (Some(p), Some(tensors)) = (&o.dump, &dump) {
        let views: Vec<WriteTensor> = tensors
            .iter()
            .map(|(name, dtype, shape, data)| WriteTensor {
                name: name.clone(),
                dtype: *dtype,
                shape: shape.clone(),
                data: Cow::Borrowed(data.as_slice()),
            })
            .collect();
        let meta = [(
            "source",
            format!("tg-gpu reconstruct of {}", opts.image.display()),
        )];
        let bytes = safetensors_bytes(&views, &meta).map_err(|e| Error::file(p, e.to_string()))?;
        set.put(p, bytes)?;
    }
    let written = set.commit()?;
    Ok(ReconstructReport {
        coarse_points: coarse.len() / 3,
        points: points.len() / 3,
        gaussians: host.g.len(),
        written,
        ms_load,
        ms_gpu,
        ms_write: t2.elapsed().as_secs_f64() * 1e3,
    })
}

fn check_finite(what: &str, v: &[f32]) -> Result<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::input(format!(
            "the network produced a non-finite value in the {what} (element {i}); the weights are likely corrupt"
        )));
    }
    Ok(())
}

fn xyz_ply(p: &[f32], rgb: Option<&[[u8; 3]]>, comment: &str) -> Result<Ply> {
    use crate::io::ply::ScalarType;
    let n = p.len() / 3;
    let mut el = PlyElement::new("vertex", n);
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        let v: Vec<f32> = (0..n).map(|i| p[3 * i + c]).collect();
        el.push(PlyProperty::scalar_f32(name, &v))?;
    }
    if let Some(rgb) = rgb {
        for (c, name) in ["red", "green", "blue"].iter().enumerate() {
            let v: Vec<f64> = rgb.iter().map(|px| px[c] as f64).collect();
            el.push(PlyProperty::scalar(name, ScalarType::U8, v))?;
        }
    }
    Ok(Ply {
        format: PlyFormat::BinaryLittleEndian,
        comments: vec![format!("tg-gpu: {comment}")],
        elements: vec![el],
    })
}

/// The Gaussians on the host, in the renderer's / PLY writer's form.
pub struct HostGaussians {
    pub g: Gaussians,
}

impl HostGaussians {
    pub fn download(ctx: &Context, out: &TgsOutput) -> Result<HostGaussians> {
        let gs = &out.gaussians;
        let xyz = ctx.download_f32(&gs.xyz)?;
        let opacity = ctx.download_f32(&gs.opacity)?;
        let scaling = ctx.download_f32(&gs.scaling)?;
        let rotation = ctx.download_f32(&gs.rotation)?;
        let sh = ctx.download_f32(&gs.shs)?;
        let n = xyz.len() / 3;
        let coeffs = sh.len() / (3 * n.max(1));
        let degree = crate::render::gaussian_ply::sh_degree_of(coeffs)?;
        for v in [&xyz, &opacity, &scaling, &rotation, &sh] {
            check_finite("Gaussians", v)?;
        }
        Ok(HostGaussians {
            g: Gaussians {
                means: (0..n)
                    .map(|i| [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]])
                    .collect(),
                scales: (0..n)
                    .map(|i| [scaling[3 * i], scaling[3 * i + 1], scaling[3 * i + 2]])
                    .collect(),
                rotations: (0..n)
                    .map(|i| {
                        [
                            rotation[4 * i],
                            rotation[4 * i + 1],
                            rotation[4 * i + 2],
                            rotation[4 * i + 3],
                        ]
                    })
                    .collect(),
                opacities: opacity,
                sh,
                sh_degree: degree,
            },
        })
    }

    /// Each Gaussian's view-independent colour, SH DC · C0 + 0.5 clamped to [0, 1], as 8-bit.
    pub fn dc_colours(&self) -> Vec<[u8; 3]> {
        const C0: f32 = 0.282_094_8;
        let k = self.g.sh_coeffs() * 3;
        (0..self.g.len())
            .map(|i| {
                let c = |j: usize| {
                    ((self.g.sh[i * k + j] * C0 + 0.5).clamp(0.0, 1.0) * 255.0).round() as u8
                };
                [c(0), c(1), c(2)]
            })
            .collect()
    }
}

type DumpTensor = (String, WDType, Vec<usize>, Vec<u8>);

fn dump_one(ctx: &Context, name: &str, t: &Tensor, shape: &[usize]) -> Result<DumpTensor> {
    let n: usize = shape.iter().product();
    if n != t.numel() {
        return Err(Error::shape(
            "dump",
            format!("{name}: {:?} cannot be shown as {shape:?}", t.shape),
        ));
    }
    let dtype = match t.dtype {
        DType::F32 => WDType::F32,
        // Indices are written as the goldens' int32 (every index here is far below 2³¹).
        DType::I32 | DType::U32 => WDType::I32,
        DType::F16 => WDType::F16,
    };
    Ok((
        name.to_string(),
        dtype,
        shape.to_vec(),
        ctx.download_bytes(t)?,
    ))
}

/// Every stage tensor under the golden names and shapes of the TGS fixture (`tests/data/tgs-tiny/README.md` §7).
pub fn dump_tensors(ctx: &Context, out: &TgsOutput) -> Result<Vec<DumpTensor>> {
    let s = (out.spd0_pix_to_point.numel() as f64).sqrt().round() as usize;
    let mut v = vec![dump_one(
        ctx,
        "points_coarse",
        &out.points_coarse,
        &[out.points_coarse.numel() / 3, 3],
    )?];
    for (i, p) in out.points_up.iter().enumerate() {
        v.push(dump_one(
            ctx,
            &format!("points_up{}", i + 1),
            p,
            &[p.numel() / 3, 3],
        )?);
    }
    for (i, k) in out.knn.iter().enumerate() {
        let cols = *k.shape.last().unwrap_or(&1);
        v.push(dump_one(
            ctx,
            &format!("spd{i}_knn_idx"),
            k,
            &[k.numel() / cols, cols],
        )?);
    }
    v.push(dump_one(
        ctx,
        "spd0_pix_to_point",
        &out.spd0_pix_to_point,
        &[s, s],
    )?);
    v.push(dump_one(
        ctx,
        "spd0_src_pixel",
        &out.spd0_src_pixel,
        &[out.spd0_src_pixel.numel()],
    )?);
    v.push(dump_one(
        ctx,
        "main_pix_to_point",
        &out.main_pix_to_point,
        &[s, s],
    )?);
    v.push(dump_one(
        ctx,
        "proj_src_pixel",
        &out.proj_src_pixel,
        &[out.proj_src_pixel.numel()],
    )?);
    for (name, t) in [
        ("planes_encoded", &out.planes_encoded),
        ("triplane_backbone_out", &out.triplane_backbone_out),
        ("triplane_up", &out.triplane_up),
    ] {
        v.push(dump_one(ctx, name, t, &t.shape.clone())?);
    }
    let g = &out.gaussians;
    let n = g.xyz.numel() / 3;
    v.push(dump_one(ctx, "gs_xyz", &g.xyz, &[n, 3])?);
    v.push(dump_one(ctx, "gs_opacity", &g.opacity, &[n, 1])?);
    v.push(dump_one(ctx, "gs_scaling", &g.scaling, &[n, 3])?);
    v.push(dump_one(ctx, "gs_rotation", &g.rotation, &[n, 4])?);
    let k = g.shs.numel() / (3 * n.max(1));
    v.push(dump_one(ctx, "gs_shs", &g.shs, &[n, k, 3])?);
    Ok(v)
}
