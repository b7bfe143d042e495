//! The headless render-to-PNG job behind `tg-gpu render` (and its library form); its bench is `bench::render`.
//!
//! Defined results and errors:
//! - every option is checked before anything is read or written (zero-sized image, field of view outside (0, 180),
//!   non-positive distance, non-finite background, an output path not ending in `.png` → `Error::Input`);
//! - the PLY is read fully and validated (malformed/truncated file, missing property, NaN/inf → `Error::File`
//!   naming the file); a scene with no Gaussians is an error;
//! - a camera inside a Gaussian, or any Gaussian whose centre is not at least 0.2 in front of the camera, renders
//!   without that Gaussian (3DGS's near cull) — not an error;
//! - every output path is checked before any work (`outputs::OutputPlan`: directory exists and is writable, no
//!   output is the input PLY or another output, only regular files are replaced);
//! - each PNG is staged in a temporary file beside its target as it is rendered, and all are renamed into place only
//!   when every frame succeeded, so a failure leaves no new or partial PNG.
//!   With `turntable = Some(n)`, frame k goes to `<stem>_<k:03>.png` at azimuth `azimuth + 360·k/n`.

use crate::gpu::Context;
use crate::outputs::OutputPlan;
use crate::render::camera::{Camera, Orbit};
use crate::render::cpu::{render_cpu, RenderImage, RenderOptions};
use crate::render::gaussian_ply::{Gaussians, ShLayout};
use crate::render::gpu::{render_gpu, GpuScene};
use crate::render::png::{depth_to_mm16, encode_png};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Everything `tg-gpu render` takes.
#[derive(Clone, Debug)]
pub struct RenderJob {
    pub input: PathBuf,
    pub layout: ShLayout,
    pub out: PathBuf,
    pub width: u32,
    pub height: u32,
    pub orbit: Orbit,
    pub background: [f32; 3],
    pub turntable: Option<usize>,
    /// Write RGBA with the alpha image.
    pub alpha: bool,
    /// Use the CPU reference renderer instead of the GPU.
    pub cpu: bool,
    /// Also write the depth image (16-bit millimetres, see `png::depth_to_mm16`); turntable frames get `_<k:03>`.
    pub depth_out: Option<PathBuf>,
}

impl RenderJob {
    /// TGS's defaults: 512², 40°, distance 1.9, white background, 3DGS PLY layout.
    pub fn new(input: impl Into<PathBuf>, out: impl Into<PathBuf>) -> RenderJob {
        RenderJob {
            input: input.into(),
            layout: ShLayout::ChannelMajor,
            out: out.into(),
            width: 512,
            height: 512,
            orbit: Orbit::default(),
            background: [1.0; 3],
            turntable: None,
            alpha: false,
            cpu: false,
            depth_out: None,
        }
    }

    /// The cameras and output paths (colour, depth), after checking every option, and the checked output plan the
    /// run writes them through.
    pub fn plan(&self) -> Result<(Vec<View>, OutputPlan)> {
        let is_png = |p: &Path| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        };
        for p in std::iter::once(&self.out).chain(self.depth_out.as_ref()) {
            if !is_png(p) {
                return Err(Error::input(format!(
                    "output `{}` must end in .png",
                    p.display()
                )));
            }
        }
        if !self.background.iter().all(|v| v.is_finite()) {
            return Err(Error::input(format!(
                "background must be finite, got {:?}",
                self.background
            )));
        }
        let frame = |p: &Path, k: usize| {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let dir = p.parent().map(Path::to_path_buf).unwrap_or_default();
            dir.join(format!("{stem}_{k:03}.png"))
        };
        let frames = self.frames(&frame)?;
        let mut outputs = OutputPlan::new();
        outputs.input(&self.input);
        for (_, p, d) in &frames {
            outputs.output("--out", p);
            if let Some(d) = d {
                outputs.output("--depth", d);
            }
        }
        outputs.check()?;
        Ok((frames, outputs))
    }

    fn frames(&self, frame: &dyn Fn(&Path, usize) -> PathBuf) -> Result<Vec<View>> {
        match self.turntable {
            None => Ok(vec![(
                Camera::orbit(self.width, self.height, &self.orbit)?,
                self.out.clone(),
                self.depth_out.clone(),
            )]),
            Some(0) => Err(Error::input("--turntable needs at least 1 frame")),
            Some(n) if n > 100_000 => Err(Error::input(format!(
                "--turntable {n} is more than 100000 frames"
            ))),
            Some(n) => {
                let cams = Camera::turntable(self.width, self.height, &self.orbit, n)?;
                Ok(cams
                    .into_iter()
                    .enumerate()
                    .map(|(k, c)| {
                        let d = self.depth_out.as_ref().map(|d| frame(d, k));
                        (c, frame(&self.out, k), d)
                    })
                    .collect())
            }
        }
    }

    /// Runs the job; returns the PNG paths written. `ctx` is needed unless `cpu` is set.
    pub fn run(&self, ctx: Option<&Context>) -> Result<Vec<PathBuf>> {
        self.run_planned(self.plan()?, ctx)
    }

    /// Runs the job on what `plan` returned (its output set stays claimed from the check to the commit, so a
    /// second writer is refused before either does any work); returns the PNG paths written.
    pub fn run_planned(
        &self,
        (plan, mut outputs): (Vec<View>, OutputPlan),
        ctx: Option<&Context>,
    ) -> Result<Vec<PathBuf>> {
        if self.cpu {
            // The CPU image (RGB, alpha, depth as f32: 20 bytes a pixel) and its 8-bit PNG form with the encoder's
            // buffers (about 12 bytes a pixel more): checked before the scene is even read.
            let px = (self.width as usize).saturating_mul(self.height as usize);
            crate::io::input::check_budget(
                px.saturating_mul(32),
                &self.out,
                &format!("{}×{} CPU render", self.width, self.height),
            )?;
        }
        let g = Gaussians::read_ply(&self.input, self.layout)?;
        if g.is_empty() {
            return Err(Error::file(&self.input, "the PLY contains no Gaussians"));
        }
        let opts = RenderOptions {
            background: self.background,
        };
        if let (false, Some(ctx)) = (self.cpu, ctx) {
            check_gpu_size(ctx, self.width, self.height)?;
        }
        let scene = match (self.cpu, ctx) {
            (true, _) => None,
            (false, Some(ctx)) => Some((ctx, GpuScene::upload(ctx, &g)?)),
            (false, None) => return Err(Error::input("GPU rendering needs a device context")),
        };
        for (cam, path, depth_path) in plan {
            let img = match &scene {
                Some((ctx, s)) => render_gpu(ctx, s, &cam, &opts)?,
                None => render_cpu(&g, &cam, &opts)?,
            };
            let bytes =
                encode_png(&img, self.alpha).map_err(|e| Error::file(&path, e.to_string()))?;
            outputs.put(&path, &bytes)?;
            if let Some(d) = depth_path {
                outputs.put(&d, &depth_png_bytes(&img, &d)?)?;
            }
        }
        outputs.commit()
    }
}

/// One rendered view: its camera, the colour PNG's path and the depth PNG's (with `--depth`).
pub type View = (Camera, PathBuf, Option<PathBuf>);

/// The GPU renderer keeps the RGBA f32 image in one storage binding (16 bytes a pixel): refuse a size over the
/// adapter's limit up front, saying what the real maximum is, instead of failing on an internal buffer.
pub fn check_gpu_size(ctx: &Context, width: u32, height: u32) -> Result<()> {
    let max_px = ctx.limits.max_storage_buffer_binding_size / 16;
    let px = width as u64 * height as u64;
    if px > max_px {
        let side = (max_px as f64).sqrt() as u64;
        return Err(Error::input(format!(
            "--width {width} --height {height} is {px} pixels; this adapter renders at most {max_px} pixels on the \
             GPU (about {side}×{side}): render smaller, or use --cpu"
        )));
    }
    Ok(())
}

/// The depth image as a 16-bit grayscale PNG (see `png::depth_to_mm16`).
fn depth_png_bytes(img: &RenderImage, path: &Path) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    // The encoder takes 16-bit samples in native byte order (it writes them big endian itself).
    let raw: Vec<u8> = depth_to_mm16(img)
        .iter()
        .flat_map(|v| v.to_ne_bytes())
        .collect();
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(&raw, img.width, img.height, image::ExtendedColorType::L16)
        .map_err(|e| Error::file(path, format!("PNG encoding failed: {e}")))?;
    Ok(bytes)
}
