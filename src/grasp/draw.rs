//! Headless PNGs of grasps drawn as gripper wireframes (CPU raster, no GPU or window needed): over a cloud
//! (`render_png`, an orthographic view) or on the image the grasps came from, through its camera (`Pinhole`):
//! the depth image (`render_depth_png`, for a depth-image input) or the input photo (`draw_on` over it, the image
//! path); both draw the segment outlines and grippers with `draw_on`. Over a rendered view (`grasp --png-3d`),
//! `draw_over` also hides each gripper where it passes behind the view's surface depth (`Occluder`).
//!
//! View: orthographic, looking down at 50° elevation from azimuth −60° around the cloud's z axis (z up, the
//! training frame); points shaded by depth, target-mask points orange; each grasp as the outline of the hand `View::hand` (the run's gripper) — stem from
//! the hand base, palm bar, two fingers opened to |w_c| (at least 3 cm) — coloured from green (best) to red.

use glam::{DMat4, DVec3};

use crate::geometry::hand::{HandModel, PANDA};
use crate::pipeline::cloud::Grasp;

pub struct View {
    pub width: u32,
    pub height: u32,
    /// The hand drawn at each grasp (the one the grasps were checked with).
    pub hand: HandModel,
}

impl Default for View {
    fn default() -> Self {
        View {
            width: 900,
            height: 700,
            hand: PANDA,
        }
    }
}

fn project(p: [f64; 3]) -> [f64; 3] {
    let az = (-60f64).to_radians();
    let el = 50f64.to_radians();
    // rotate about z by −az, then tilt about x so the camera looks down at `el`
    let x = p[0] * az.cos() + p[1] * az.sin();
    let y = -p[0] * az.sin() + p[1] * az.cos();
    let z = p[2];
    let sx = x;
    let sy = y * el.sin() + z * el.cos(); // screen up
    let depth = y * el.cos() - z * el.sin(); // larger = farther
    [sx, sy, depth]
}

fn put(img: &mut image::RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

fn line(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    line_behind(img, a, b, c, None)
}

/// What hides the grippers drawn over a rendered view ([`draw_over`]): the view's surface depth per pixel
/// (camera z in the grasps' units, row-major at the image's size, +∞ where nothing covers the pixel) and how far
/// behind that surface a gripper point may lie and still be drawn (the surface's own depth is a blend of
/// splats, not a sharp face).
pub struct Occluder<'a> {
    pub depth: &'a [f32],
    pub tolerance: f64,
}

impl Occluder<'_> {
    /// Is a point at camera depth `z` drawn at pixel (x, y)? Off the image nothing hides it (nor is it drawn).
    fn shows(&self, img: &image::RgbImage, x: i64, y: i64, z: f64) -> bool {
        let (w, h) = (img.width() as i64, img.height() as i64);
        if x < 0 || y < 0 || x >= w || y >= h {
            return true;
        }
        z <= self.depth[(y * w + x) as usize] as f64 + self.tolerance
    }
}

/// `line` with each pixel depth-tested against `occ` (`(occluder, z at a, z at b)`): 1/z is linear along a
/// projected segment.
fn line_behind(
    img: &mut image::RgbImage,
    a: [f64; 2],
    b: [f64; 2],
    c: [u8; 3],
    occ: Option<(&Occluder, f64, f64)>,
) {
    // A point just in front of the camera can project millions of pixels away: such a segment is not drawn
    // (rather than walked pixel by pixel off the image).
    let far = 8.0 * img.width().max(img.height()) as f64;
    if a.iter().chain(&b).any(|v| !v.is_finite() || v.abs() > far) {
        return;
    }
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let x = (a[0] + (b[0] - a[0]) * t).round() as i64;
        let y = (a[1] + (b[1] - a[1]) * t).round() as i64;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let shown = match occ {
                None => true,
                Some((o, za, zb)) => {
                    let z = 1.0 / ((1.0 - t) / za + t / zb);
                    o.shows(img, x + dx, y + dy, z)
                }
            };
            if shown {
                put(img, x + dx, y + dy, c);
            }
        }
    }
}

/// Outline segments of `hand` in the grasp frame for half-opening q: the fingers from where they leave the palm
/// to their tips.
fn gripper_segments(hand: &HandModel, q: f64) -> Vec<([f64; 3], [f64; 3])> {
    let palm = hand.finger.z0 as f64;
    let tip = hand.finger.z1 as f64;
    vec![
        ([0.0, 0.0, 0.0], [0.0, 0.0, palm]),
        ([-q, 0.0, palm], [q, 0.0, palm]),
        ([-q, 0.0, palm], [-q, 0.0, tip]),
        ([q, 0.0, palm], [q, 0.0, tip]),
    ]
}

/// Render to PNG bytes. `cloud` n×3 (input frame), `mask` optional per point.
pub fn render_png(
    cloud: &[f32],
    mask: Option<&[bool]>,
    grasps: &[Grasp],
    v: &View,
) -> crate::Result<Vec<u8>> {
    let proj: Vec<[f64; 3]> = cloud
        .chunks_exact(3)
        .map(|p| project([p[0] as f64, p[1] as f64, p[2] as f64]))
        .collect();
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in &proj {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let margin = 40.0;
    let sx = (v.width as f64 - 2.0 * margin) / (hi[0] - lo[0]).max(1e-6);
    let sy = (v.height as f64 - 2.0 * margin) / (hi[1] - lo[1]).max(1e-6);
    let s = sx.min(sy);
    let cx = (lo[0] + hi[0]) / 2.0;
    let cy = (lo[1] + hi[1]) / 2.0;
    let to_px = |p: [f64; 3]| {
        [
            v.width as f64 / 2.0 + (p[0] - cx) * s,
            v.height as f64 / 2.0 - (p[1] - cy) * s,
        ]
    };
    let mut img = image::RgbImage::from_pixel(v.width, v.height, image::Rgb([250, 250, 250]));
    // Far points first so near ones overwrite them.
    let mut order: Vec<usize> = (0..proj.len()).collect();
    order.sort_by(|&a, &b| proj[b][2].total_cmp(&proj[a][2]));
    for i in order {
        let p = proj[i];
        let shade = ((p[2] - lo[2]) / (hi[2] - lo[2]).max(1e-6) * 120.0) as u8;
        let c = if mask.map(|m| m[i]).unwrap_or(false) {
            [235, 140, 40]
        } else {
            [60 + shade, 70 + shade, 90 + shade]
        };
        let q = to_px(p);
        put(&mut img, q[0].round() as i64, q[1].round() as i64, c);
        put(&mut img, q[0].round() as i64 + 1, q[1].round() as i64, c);
    }
    for (rank, g) in grasps.iter().enumerate().rev() {
        let c = rank_colour(rank, grasps.len());
        // Drawn at least 3 cm open so the outline reads at this scale (the widths are often a few mm, spec §1.7).
        let q = (g.signed_width.abs() as f64 / 2.0).max(0.015);
        // The pose is row-major; glam's matrices are column-major.
        let m = DMat4::from_cols_array_2d(&g.pose).transpose();
        for (a, b) in gripper_segments(&v.hand, q) {
            let tf = |p: [f64; 3]| m.transform_point3(DVec3::from_array(p)).to_array();
            line(&mut img, to_px(project(tf(a))), to_px(project(tf(b))), c);
        }
    }
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| crate::Error::input(format!("PNG encoding failed: {e}")))?;
    Ok(out.into_inner())
}

/// Colour of the grasp ranked `rank` of `k`: green (best) to red. Blue is always 40, so no rank colour is a grey
/// of the depth background nor a segment colour.
pub fn rank_colour(rank: usize, k: usize) -> [u8; 3] {
    let f = rank as f64 / k.max(1) as f64;
    [(40.0 + 200.0 * f) as u8, (200.0 - 150.0 * f) as u8, 40]
}

/// Outline colour of segment `id` (cycled): saturated blues, magentas and yellows, never grey and never with the
/// rank colours' blue of 40.
pub fn segment_colour(id: u32) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 6] = [
        [70, 130, 255],
        [255, 80, 200],
        [0, 200, 220],
        [180, 90, 255],
        [255, 200, 0],
        [0, 60, 160],
    ];
    PALETTE[(id.max(1) as usize - 1) % PALETTE.len()]
}

/// Colour of a depth pixel: grey, brighter nearer (`near`..`far` metres); pixels without depth near-black blue.
fn depth_grey(z: f32, near: f32, far: f32) -> [u8; 3] {
    if !(z.is_finite() && z > 0.0) {
        return [20, 20, 30];
    }
    let t = ((z - near) / (far - near).max(1e-6)).clamp(0.0, 1.0);
    let g = (230.0 - 170.0 * t) as u8;
    [g, g, g]
}

/// A pinhole camera that took the image the grasps are drawn on: its intrinsics and the camera-to-world pose
/// (row-major 4×4, OpenCV camera axes) that took its points to the grasps' frame (None: the grasps are in the
/// camera frame).
#[derive(Clone, Copy, Debug)]
pub struct Pinhole {
    pub intrinsics: crate::io::depth::Intrinsics,
    pub cam_to_world: Option<[f64; 16]>,
}

impl Pinhole {
    /// Pixel (u, v) (OpenCV pixel centres) and camera depth of a point in the grasps' frame: the pinhole model
    /// `depth_to_cloud` inverts.
    pub fn project(&self, p: [f64; 3]) -> ([f64; 2], f64) {
        let c = match &self.cam_to_world {
            Some(m) => {
                let w = DMat4::from_cols_array(m).transpose();
                w.inverse().transform_point3(DVec3::from_array(p))
            }
            None => DVec3::from_array(p),
        };
        let k = &self.intrinsics;
        ([k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy], c.z)
    }
}

/// A depth image to draw on: its size, the depth in metres (row-major), the intrinsics and the camera-to-world pose
/// (row-major 4×4, OpenCV camera axes) that took its cloud to the grasps' frame (None: the grasps are in the camera
/// frame).
pub struct DepthCanvas<'a> {
    pub width: usize,
    pub height: usize,
    pub metres: &'a [f32],
    pub intrinsics: crate::io::depth::Intrinsics,
    pub cam_to_world: Option<[f64; 16]>,
}

impl DepthCanvas<'_> {
    /// The camera of the depth image.
    pub fn camera(&self) -> Pinhole {
        Pinhole {
            intrinsics: self.intrinsics,
            cam_to_world: self.cam_to_world,
        }
    }

    /// Pixel (u, v) and camera depth of a point in the grasps' frame (`Pinhole::project`).
    pub fn project(&self, p: [f64; 3]) -> ([f64; 2], f64) {
        self.camera().project(p)
    }
}

/// The grasps drawn on the depth image they came from, at its own resolution: the depth as grey (nearer brighter,
/// shaded by the surface's angle to the view ray), then `draw_on` (outlines and grippers).
pub fn render_depth_png(
    canvas: &DepthCanvas,
    outline: Option<&[u32]>,
    groups: &[&[Grasp]],
    hand: &HandModel,
) -> crate::Result<Vec<u8>> {
    let (w, h) = (canvas.width, canvas.height);
    if canvas.metres.len() != w * h {
        return Err(crate::Error::input(format!(
            "drawing: a {w}×{h} depth image needs {} depth values",
            w * h
        )));
    }
    let mut valid: Vec<f32> = canvas
        .metres
        .iter()
        .copied()
        .filter(|z| z.is_finite() && *z > 0.0)
        .collect();
    valid.sort_by(f32::total_cmp);
    // 1st and 99th percentiles, so a few far pixels do not wash the scene out.
    let (near, far) = match valid.len() {
        0 => (0.0, 1.0),
        n => (valid[n / 100], valid[(n - 1) - n / 100]),
    };
    let k = canvas.intrinsics;
    let z_at = |u: usize, v: usize| canvas.metres[v * w + u] as f64;
    let cam = |u: usize, v: usize| {
        let z = z_at(u, v);
        DVec3::new(
            (u as f64 - k.cx) * z / k.fx,
            (v as f64 - k.cy) * z / k.fy,
            z,
        )
    };
    let img = image::RgbImage::from_fn(w as u32, h as u32, |u, v| {
        let (u, v) = (u as usize, v as usize);
        let mut c = depth_grey(z_at(u, v) as f32, near, far);
        // Headlight shading from the depth image's own normals (central differences, where all four neighbours
        // have depth): faces turned away darken, so the shapes read, not only their distance.
        if u > 0 && v > 0 && u + 1 < w && v + 1 < h {
            let ok = [(u - 1, v), (u + 1, v), (u, v - 1), (u, v + 1), (u, v)]
                .iter()
                .all(|&(x, y)| z_at(x, y).is_finite() && z_at(x, y) > 0.0);
            if ok {
                let n = (cam(u + 1, v) - cam(u - 1, v)).cross(cam(u, v + 1) - cam(u, v - 1));
                let lit = n
                    .normalize_or_zero()
                    .dot(cam(u, v).normalize_or_zero())
                    .abs();
                let g = (c[0] as f64 * (0.45 + 0.55 * lit)).round() as u8;
                c = [g, g, g];
            }
        }
        image::Rgb(c)
    });
    draw_on(img, &canvas.camera(), outline, groups, hand)
}

/// The grasps drawn over `background`, an image taken by `camera` (a depth image's shading, or the input photo):
/// the outline of each segment of `outline` (per-pixel ids, row-major at the background's size, 0 = none: a
/// segmentation map, or an object mask as id 1) in its `segment_colour`, and each grasp of each group projected
/// through `camera`: the hand's outline (`gripper_segments`, at least 3 cm open) and a 5×5 mark on its contact
/// point, coloured by its rank within its group (`rank_colour`). Worse ranks are drawn first, so every group's
/// best grasp lies on top. Returns the PNG's bytes.
pub fn draw_on(
    img: image::RgbImage,
    camera: &Pinhole,
    outline: Option<&[u32]>,
    groups: &[&[Grasp]],
    hand: &HandModel,
) -> crate::Result<Vec<u8>> {
    draw_over(img, camera, outline, groups, hand, None)
}

/// [`draw_on`] over a rendered view whose surface depth is `occluder`: a gripper's outline is drawn only where it
/// lies in front of the surface (within the occluder's tolerance). The contact marks are drawn whatever is in
/// front: they mark where each grasp touches, which is on the surface itself.
pub fn draw_over(
    mut img: image::RgbImage,
    camera: &Pinhole,
    outline: Option<&[u32]>,
    groups: &[&[Grasp]],
    hand: &HandModel,
    occluder: Option<&Occluder>,
) -> crate::Result<Vec<u8>> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if let Some(o) = occluder {
        if o.depth.len() != w * h {
            return Err(crate::Error::input(format!(
                "drawing: a {w}×{h} image needs {} depth values, got {}",
                w * h,
                o.depth.len()
            )));
        }
    }
    if let Some(ids) = outline {
        if ids.len() != w * h {
            return Err(crate::Error::input(format!(
                "drawing: a {w}×{h} image needs {} outline ids, got {}",
                w * h,
                ids.len()
            )));
        }
        for v in 0..h {
            for u in 0..w {
                let id = ids[v * w + u];
                let edge = id != 0
                    && [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                        .iter()
                        .any(|&(du, dv)| {
                            let (x, y) = (u as i64 + du, v as i64 + dv);
                            x < 0
                                || y < 0
                                || x >= w as i64
                                || y >= h as i64
                                || ids[y as usize * w + x as usize] != id
                        });
                if edge {
                    img.put_pixel(u as u32, v as u32, image::Rgb(segment_colour(id)));
                }
            }
        }
    }
    let worst = groups.iter().map(|g| g.len()).max().unwrap_or(0);
    for rank in (0..worst).rev() {
        for group in groups {
            let Some(g) = group.get(rank) else { continue };
            let c = rank_colour(rank, group.len());
            let q = (g.signed_width.abs() as f64 / 2.0).max(0.015);
            let m = DMat4::from_cols_array_2d(&g.pose).transpose();
            for (a, b) in gripper_segments(hand, q) {
                let (pa, za) = camera.project(m.transform_point3(DVec3::from_array(a)).to_array());
                let (pb, zb) = camera.project(m.transform_point3(DVec3::from_array(b)).to_array());
                if za > 1e-3 && zb > 1e-3 {
                    line_behind(&mut img, pa, pb, c, occluder.map(|o| (o, za, zb)));
                }
            }
            let (pc, zc) = camera.project(g.contact);
            if zc > 1e-3 {
                let (x, y) = (pc[0].round() as i64, pc[1].round() as i64);
                for dy in -2..=2 {
                    for dx in -2..=2 {
                        put(&mut img, x + dx, y + dy, c);
                    }
                }
            }
        }
    }
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| crate::Error::input(format!("PNG encoding failed: {e}")))?;
    Ok(out.into_inner())
}
