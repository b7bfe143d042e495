//! `tg-gpu grasp --png-3d`: the reconstruction drawn through the splatter with the grippers drawn in the same
//! camera, from the input view and, with `--turntable N`, N views orbiting the object about its up axis.
//!
//! CPU only, from what the frame's one readback brought back: nothing is added to the GPU's work unless the
//! picture asks for the Gaussians. Two sources (`--png-3d-source`, [`Source`]):
//! - **The Gaussians** (the default): the frame records the whole TGS forward (`Record::Whole`) and its Gaussians
//!   ride in the one readback (`PipelineOptions::keep_gaussians`). Each object's Gaussians are moved from TGS's
//!   frame into the grasps' frame by the frame's similarity x ↦ s·R·x + t ([`FrameGaussians`]): the scale
//!   multiplies positions and scales, R rotates positions and the quaternions (q ↦ q_R·q). TGS's colours are SH of
//!   degree 3 (`renderer.gs_net.out_layers.4` is 48 wide: 16 coefficients × 3), defined for directions in TGS's
//!   frame, so for each view every Gaussian's colour is evaluated (`render::cpu::eval_sh`) at the direction camera
//!   → Gaussian taken back into TGS's frame (Rᵀ·d) and drawn as that view's degree-0 colour: exactly what the
//!   renderer would compute with the camera moved into TGS's frame instead (tested), without rotating SH bands.
//! - **The dense cloud**: each cloud point becomes a small round splat (`Gaussians::isotropic`) whose size is the
//!   local point spacing (`geometry::cloud::nearest_distances`) and whose colour is a neutral shade (a tint of the
//!   segment's outline colour with a segmentation map), lit per view by a light fixed to the camera through the
//!   point's local normal, so the shape reads and not only its silhouette. A grasps-only frame records nothing
//!   more for it (the cloud rides in the readback anyway). An object without Gaussians (an injected cloud,
//!   `Pipeline::run_with_cloud`) is always drawn this way.
//!
//! Either way the scene goes through the CPU reference renderer (`render::render_cpu`), then
//! `grasp::draw::draw_over` draws every gripper through the same camera (`View3d::camera`) with a depth test against the rendered surface
//! (`surface_depth`: the renderer's blended depth where a pixel is at least half covered), so a finger behind the
//! object is hidden; a gripper point up to [`OCCLUSION_SLACK`] of the object's radius behind that surface still
//! shows (a contact lies on it). The contact marks are drawn on top whatever hides them.
//!
//! The views (`views`): from the input camera's centre, aimed at the clouds' centroid with the up axis up, at the
//! image's aspect with the long side clamped to [`VIEW_MIN_SIDE`, `VIEW_MAX_SIDE`], with the one focal length
//! that frames every cloud point and gripper (`scene_radius`); turntable view k is that camera turned by
//! 360°·k/N about the up axis through the centroid (the same distance and lens; view 0 is the input view). The up
//! axis is the world's +z with a camera pose (tabletop frames are z up), else the image's up, −y of the camera.
//! The photo's own framing (`--png`) is not kept: the grippers reach past the object, and a turntable view would
//! lose the object off its edge.
//!
//! The renderer culls splats less than 0.2 of its units in front of the camera (3DGS's near plane): the scene is
//! rendered scaled so that the centroid lies 2 units deep (a pinhole image does not change under a scaling about
//! the camera centre), so a camera a few centimetres from the object loses nothing.

use glam::{DMat3, DMat4, DQuat, DVec3};

use crate::geometry::cloud::{local_normals, nearest_distances};
use crate::geometry::hand::HandModel;
use crate::grasp::draw::{draw_over, segment_colour, Occluder, Pinhole};
use crate::pipeline::cloud::Grasp;
use crate::render::cpu::{eval_sh, SH_C0};
use crate::render::{render_cpu, Camera, Gaussians, RenderOptions};
use crate::{Error, Result};

/// The shortest and the longest the long side of a view may be (pixels): a small photo is drawn larger so the
/// grippers read, a large one smaller so a view stays cheap on the CPU.
pub const VIEW_MIN_SIDE: usize = 512;
pub const VIEW_MAX_SIDE: usize = 1024;
/// Most turntable views (`--turntable`): ten per degree.
pub const MAX_TURNTABLE: usize = 3600;
/// Depth the clouds' centroid is rendered at, in the renderer's units (see the module doc).
const RENDER_DEPTH: f64 = 2.0;
/// A splat's standard deviation over the local point spacing: neighbouring splats overlap into a surface.
const SPLAT_SIGMA_PER_SPACING: f32 = 0.7;
const SPLAT_OPACITY: f32 = 0.95;
/// The colour of an object without a segmentation map (light warm grey) and the share of a segment's outline
/// colour in its tint.
const NEUTRAL: [f32; 3] = [0.80, 0.78, 0.74];
const TINT: f32 = 0.45;
/// Diffuse lighting from a light above, left of and behind the camera (`LIGHT`, towards the light in camera
/// axes: x right, y down, z forward), so faces of different orientation differ in shade (a light at the camera
/// lights every face turned to it alike): `AMBIENT + (1 − AMBIENT)·|n·l|` (the normals are unsigned); points
/// without a normal get `UNLIT`.
const LIGHT: [f64; 3] = [-0.45, -0.7, -0.55];
const AMBIENT: f32 = 0.3;
const UNLIT: f32 = 0.75;

/// What `--png-3d` draws the reconstruction from (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Source {
    /// The 3D Gaussians (the frame records the whole forward and reads them back).
    #[default]
    Gaussians,
    /// The dense cloud as small splats (no GPU work beyond the grasps').
    Cloud,
}

/// One object to draw: its cloud (flat xyz in the grasps' frame, metres), its grasps best first, its segment id
/// (None: the frame had no segmentation map; drawn in the neutral colour) and its Gaussians (None: drawn as
/// splats of the cloud). The views are framed on the cloud either way (the Gaussians sit on its points).
pub struct Object3d<'a> {
    pub segment: Option<u32>,
    pub cloud: &'a [f32],
    pub grasps: &'a [Grasp],
    pub gaussians: Option<&'a FrameGaussians>,
}

/// An object's Gaussians as TGS decoded them (its own frame) and the similarity that puts them in the grasps'
/// frame: x ↦ `scale`·R·x + `translation` (R = `rotation`, row-major, a rotation: the frame map's and the
/// camera pose's). The same map the frame transform applies to the dense cloud.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameGaussians {
    pub tgs: Gaussians,
    pub rotation: [[f64; 3]; 3],
    pub scale: f64,
    pub translation: [f64; 3],
}

impl FrameGaussians {
    fn rot(&self) -> DMat3 {
        DMat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// A point of TGS's frame in the grasps' frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        (self.scale * (self.rot() * DVec3::from_array(p)) + DVec3::from_array(self.translation))
            .to_array()
    }

    /// The Gaussians in the grasps' frame as a camera at `eye` (grasps' frame) sees them: positions and scales
    /// through the similarity, quaternions rotated by R, and each colour the SH evaluated at the direction eye →
    /// Gaussian taken back into TGS's frame, as a degree-0 colour (see the module doc).
    pub fn seen_from(&self, eye: [f64; 3]) -> Gaussians {
        let g = &self.tgs;
        let r = self.rot();
        // A proper rotation (the frame map's and the camera pose's, both checked rigid): a quaternion exists.
        debug_assert!(r.determinant() > 0.0, "the frame map reflects");
        let qr = DQuat::from_mat3(&r);
        let eye = DVec3::from_array(eye);
        let k = g.sh_coeffs() * 3;
        let mut out = Gaussians {
            means: Vec::with_capacity(g.len()),
            scales: Vec::with_capacity(g.len()),
            rotations: Vec::with_capacity(g.len()),
            opacities: g.opacities.clone(),
            sh: Vec::with_capacity(3 * g.len()),
            sh_degree: 0,
        };
        for i in 0..g.len() {
            let m = DVec3::from_array(self.apply(g.means[i].map(f64::from)));
            out.means.push(m.as_vec3().to_array());
            out.scales
                .push(g.scales[i].map(|v| (v as f64 * self.scale) as f32));
            let [w, x, y, z] = g.rotations[i].map(f64::from);
            let q = DQuat::from_xyzw(x, y, z, w);
            // The renderers take the zero quaternion as the identity rotation; turned, it is R itself.
            let q = if q.length_squared() < 1e-24 {
                qr
            } else {
                qr * q
            };
            out.rotations
                .push([q.w as f32, q.x as f32, q.y as f32, q.z as f32]);
            let d = r.transpose() * (m - eye).normalize_or_zero();
            let c = eval_sh(
                g.sh_degree,
                &g.sh[i * k..(i + 1) * k],
                d.as_vec3().to_array(),
            );
            out.sh.extend(c.map(|v| v / SH_C0));
        }
        out
    }
}

/// One view: its size and camera (intrinsics with OpenCV pixel centres, camera-to-frame pose).
#[derive(Clone, Copy, Debug)]
pub struct View3d {
    pub width: u32,
    pub height: u32,
    pub camera: Pinhole,
}

/// The up axis the turntable turns about, in the grasps' frame (see the module doc).
pub fn up_axis(world_frame: bool) -> [f64; 3] {
    if world_frame {
        [0.0, 0.0, 1.0]
    } else {
        [0.0, -1.0, 0.0]
    }
}

/// The mean of every object's cloud points.
pub fn centroid(objects: &[Object3d]) -> Result<[f64; 3]> {
    let mut sum = DVec3::ZERO;
    let mut n = 0usize;
    for o in objects {
        for p in o.cloud.chunks_exact(3) {
            sum += DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            n += 1;
        }
    }
    if n == 0 {
        return Err(Error::input("--png-3d: no reconstructed point to draw"));
    }
    Ok((sum / n as f64).to_array())
}

/// A pixel hides the grippers behind it when at least this much of it is covered.
pub const COVERED: f32 = 0.5;
/// How far behind the drawn surface a gripper point is still drawn, as a share of the object's radius (the 95th
/// percentile of the cloud's distances from its centroid): a contact lies on the surface, and the blended depth
/// of a surface of splats sits a little in front of or behind it.
pub const OCCLUSION_SLACK: f64 = 0.1;

/// Share of the view's shorter half-side the scene's bounding sphere fills.
const FILL: f64 = 0.9;

/// The input view, then (with `turntable` N) N views: view k the camera at the input camera's centre turned by
/// 360°·k/N about `up` through `centre` (right-handed), aimed at `centre` with `up` up, at the image's aspect
/// (long side clamped to [`VIEW_MIN_SIDE`, `VIEW_MAX_SIDE`]), square pixels, the principal point in the middle
/// and one focal length for every view: the one that puts the sphere about `centre` of radius `radius` (the
/// clouds and grippers) within [`FILL`] of the shorter half-side. `camera` is the frame's camera (its pose, with
/// the world frame); the intrinsics only set the view's aspect through `width`×`height`.
pub fn views(
    camera: &Pinhole,
    width: usize,
    height: usize,
    centre: [f64; 3],
    radius: f64,
    up: [f64; 3],
    turntable: Option<usize>,
) -> Result<Vec<View3d>> {
    let long = width.max(height);
    if long == 0 {
        return Err(Error::input("--png-3d: the image has no pixel"));
    }
    let f = long.clamp(VIEW_MIN_SIDE, VIEW_MAX_SIDE) as f64 / long as f64;
    let (w, h) = (
        ((width as f64 * f).round() as u32).max(1),
        ((height as f64 * f).round() as u32).max(1),
    );
    let eye0 = match &camera.cam_to_world {
        Some(m) => DMat4::from_cols_array(m)
            .transpose()
            .transform_point3(DVec3::ZERO),
        None => DVec3::ZERO,
    };
    let c = DVec3::from_array(centre);
    let up = DVec3::from_array(up).normalize();
    let d = eye0.distance(c);
    if !(d.is_finite() && d > 1e-6 && radius.is_finite()) {
        return Err(Error::input(format!(
            "--png-3d: the reconstruction's centre is {d:.4} m from the camera; expected it in front of the camera"
        )));
    }
    // Inside the sphere the whole scene cannot be framed: the widest sensible lens (about 120°) instead.
    let half = if radius < d { (radius / d).asin() } else { 1.0 };
    let focal = FILL * 0.5 * w.min(h) as f64 / half.tan().max(1e-9);
    let n = match turntable {
        None => 1,
        Some(0) => return Err(Error::input("--turntable 0: expected at least 1 view")),
        Some(n) if n > MAX_TURNTABLE => {
            return Err(Error::input(format!(
                "--turntable {n}: expected at most {MAX_TURNTABLE} views"
            )))
        }
        Some(n) => n,
    };
    Ok((0..n)
        .map(|i| {
            let turn = DMat3::from_axis_angle(up, std::f64::consts::TAU * i as f64 / n as f64);
            let eye = c + turn * (eye0 - c);
            let z = (c - eye).normalize();
            // OpenCV axes: y down, the up axis's opposite with its part along the view taken out; looking along
            // the up axis itself, the input camera's own down instead.
            let mut y = -up + up.dot(z) * z;
            if y.length() < 1e-3 {
                let down0 = match &camera.cam_to_world {
                    Some(m) => DMat4::from_cols_array(m)
                        .transpose()
                        .transform_vector3(DVec3::Y),
                    None => DVec3::Y,
                };
                y = turn * down0 - (turn * down0).dot(z) * z;
            }
            let y = y.normalize();
            let x = y.cross(z);
            let m = DMat4::from_cols(x.extend(0.0), y.extend(0.0), z.extend(0.0), eye.extend(1.0));
            View3d {
                width: w,
                height: h,
                camera: Pinhole {
                    intrinsics: crate::io::depth::Intrinsics {
                        fx: focal,
                        fy: focal,
                        cx: (w as f64 - 1.0) / 2.0,
                        cy: (h as f64 - 1.0) / 2.0,
                    },
                    cam_to_world: Some(m.transpose().to_cols_array()),
                },
            }
        })
        .collect())
}

/// The radius about `centre` a view must hold: the 95th percentile of the cloud points' distances (a
/// reconstruction's few stray points would shrink the object to a speck) plus half the hand's length (the hand
/// base reaches that far past a contact on the surface; a gripper beyond is cut at the edge).
pub fn scene_radius(objects: &[Object3d], centre: [f64; 3], hand: &HandModel) -> f64 {
    let c = DVec3::from_array(centre);
    let mut d: Vec<f64> = objects
        .iter()
        .flat_map(|o| o.cloud.chunks_exact(3))
        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64).distance(c))
        .filter(|x| x.is_finite())
        .collect();
    d.sort_by(f64::total_cmp);
    let p95 = d.get(d.len() * 95 / 100).copied().unwrap_or(0.0);
    p95 + 0.5 * hand.finger.z1 as f64
}

/// An object's points as splats: positions, sizes from the local spacing, normals and base colour.
struct Splats {
    points: Vec<[f32; 3]>,
    sigmas: Vec<f32>,
    normals: Vec<[f32; 3]>,
    colour: [f32; 3],
}

impl Splats {
    fn new(o: &Object3d) -> Splats {
        let points: Vec<[f32; 3]> = o
            .cloud
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        for p in &points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let diag = (0..3)
            .map(|k| (hi[k] - lo[k]).max(0.0).powi(2))
            .sum::<f32>()
            .sqrt()
            .max(1e-6);
        // N points over a surface of about diag² have a spacing near diag/√N; a grid of four times that finds
        // every point's nearest neighbour but the isolated ones (which then take the grid's size).
        let cell = 4.0 * diag / (points.len().max(1) as f32).sqrt();
        let d = nearest_distances(&points, cell);
        let mut sorted = d.clone();
        sorted.sort_by(f32::total_cmp);
        let median = sorted
            .get(sorted.len() / 2)
            .copied()
            .unwrap_or(cell)
            .max(1e-7);
        let sigmas = d
            .iter()
            .map(|&x| SPLAT_SIGMA_PER_SPACING * x.clamp(0.5 * median, 2.0 * median))
            .collect();
        let normals = local_normals(&points, 3.0 * median);
        let colour = match o.segment {
            None => NEUTRAL,
            Some(id) => {
                let s = segment_colour(id);
                std::array::from_fn(|k| (1.0 - TINT) * NEUTRAL[k] + TINT * s[k] as f32 / 255.0)
            }
        };
        Splats {
            points,
            sigmas,
            normals,
            colour,
        }
    }
}

impl Splats {
    /// The splats lit by a light from direction `light` (grasps' frame; see `LIGHT`).
    fn lit(&self, light: glam::Vec3) -> Result<Gaussians> {
        let rgb: Vec<[f32; 3]> = self
            .normals
            .iter()
            .map(|n| {
                let n = glam::Vec3::from_array(*n);
                let lit = if n == glam::Vec3::ZERO {
                    UNLIT
                } else {
                    AMBIENT + (1.0 - AMBIENT) * n.dot(light).abs()
                };
                self.colour.map(|c| c * lit)
            })
            .collect();
        Gaussians::isotropic(self.points.clone(), &self.sigmas, &rgb, SPLAT_OPACITY)
    }
}

/// The surface depth the grippers are tested against (`Occluder`), camera z in the grasps' units: the blended
/// depth over the covered part (`render::cpu`: Σ zᵢαᵢTᵢ / α) of every pixel at least half covered, +∞ elsewhere;
/// `s` is the scale the scene was rendered at.
pub fn surface_depth(depth: &[f32], alpha: &[f32], s: f64) -> Vec<f32> {
    depth
        .iter()
        .zip(alpha)
        .map(|(&d, &a)| {
            if a >= COVERED {
                (d as f64 / a as f64 / s) as f32
            } else {
                f32::INFINITY
            }
        })
        .collect()
}

/// Every view drawn: each object's Gaussians (`FrameGaussians::seen_from` the view's eye), or its cloud's splats,
/// through the CPU renderer on white, then every object's grippers (`draw_over`, ranked within the object),
/// hidden where they pass behind the rendered surface (`surface_depth`, with [`OCCLUSION_SLACK`] of the
/// object's radius to spare). Returns one PNG per view, in order.
pub fn render_views(
    objects: &[Object3d],
    views: &[View3d],
    hand: &HandModel,
) -> Result<Vec<Vec<u8>>> {
    // Splats only for the objects drawn from their cloud (their spacing and normals cost a neighbour search).
    let splats: Vec<Option<Splats>> = objects
        .iter()
        .map(|o| o.gaussians.is_none().then(|| Splats::new(o)))
        .collect();
    let c = centroid(objects)?;
    let centre = DVec3::from_array(c);
    let groups: Vec<&[Grasp]> = objects.iter().map(|o| o.grasps).collect();
    let tolerance =
        OCCLUSION_SLACK * (scene_radius(objects, c, hand) - 0.5 * hand.finger.z1 as f64);
    views
        .iter()
        .map(|v| {
            let c2w = match &v.camera.cam_to_world {
                Some(m) => DMat4::from_cols_array(m).transpose(),
                None => DMat4::IDENTITY,
            };
            let w2c = c2w.inverse();
            let depth = w2c.transform_point3(centre).z;
            if !(depth.is_finite() && depth > 1e-6) {
                return Err(Error::input(format!(
                    "--png-3d: the reconstruction's centre is {depth:.4} m deep in a view; it must lie in \
                     front of the camera"
                )));
            }
            let s = RENDER_DEPTH / depth;
            let eye = c2w.transform_point3(DVec3::ZERO).to_array();
            let light = c2w
                .transform_vector3(DVec3::from_array(LIGHT))
                .normalize()
                .as_vec3();
            let mut scene = Gaussians::default();
            for (o, sp) in objects.iter().zip(&splats) {
                let g = match (o.gaussians, sp) {
                    (Some(fg), _) => fg.seen_from(eye),
                    (None, Some(sp)) => sp.lit(light)?,
                    (None, None) => unreachable!("splats are built for every object without Gaussians"),
                };
                scene.means.extend(g.means);
                scene.scales.extend(g.scales);
                scene.rotations.extend(g.rotations);
                scene.opacities.extend(g.opacities);
                scene.sh.extend(g.sh);
            }
            // Scaled by s about the frame's origin, with the camera's translation scaled alike: the same picture.
            for m in &mut scene.means {
                *m = m.map(|x| (x as f64 * s) as f32);
            }
            for sc in &mut scene.scales {
                *sc = sc.map(|x| (x as f64 * s) as f32);
            }
            let k = v.camera.intrinsics;
            let rot = w2c.to_cols_array_2d();
            let cam = Camera {
                width: v.width,
                height: v.height,
                fx: k.fx as f32,
                fy: k.fy as f32,
                // The renderer puts pixel centres at +0.5 (`render::camera`); the intrinsics put them at integers.
                cx: (k.cx + 0.5) as f32,
                cy: (k.cy + 0.5) as f32,
                rot: std::array::from_fn(|r| std::array::from_fn(|c| rot[c][r] as f32)),
                trans: std::array::from_fn(|r| (rot[3][r] * s) as f32),
            };
            let img = render_cpu(&scene, &cam, &RenderOptions::default())?;
            let rgb8 = crate::render::png::to_8bit(&img, false);
            let canvas = image::RgbImage::from_raw(v.width, v.height, rgb8)
                .ok_or_else(|| Error::input("--png-3d: the rendered view has the wrong size"))?;
            let depth = surface_depth(&img.depth, &img.alpha, s);
            let occluder = Occluder {
                depth: &depth,
                tolerance,
            };
            draw_over(canvas, &v.camera, None, &groups, hand, Some(&occluder))
        })
        .collect()
}
