//! CPU reference renderer and cameras: analytic single-Gaussian pixels, two-Gaussian ordering, SH direction
//! convention, TGS's recorded view-0 camera, and defined results for degenerate input.

use tg_gpu::render::cpu::{self, SH_C0, SH_C1, TILE};
use tg_gpu::render::{render_cpu, Camera, Gaussians, Orbit, RenderOptions};

fn one(mean: [f32; 3], scale: f32, opacity: f32, rgb: [f32; 3]) -> Gaussians {
    Gaussians {
        means: vec![mean],
        scales: vec![[scale; 3]],
        rotations: vec![[1.0, 0.0, 0.0, 0.0]],
        opacities: vec![opacity],
        // DC coefficient chosen so that SH_C0·dc + 0.5 = rgb.
        sh: rgb.iter().map(|&c| (c - 0.5) / SH_C0).collect(),
        sh_degree: 0,
    }
}

fn concat(a: &Gaussians, b: &Gaussians) -> Gaussians {
    let mut g = a.clone();
    g.means.extend(&b.means);
    g.scales.extend(&b.scales);
    g.rotations.extend(&b.rotations);
    g.opacities.extend(&b.opacities);
    g.sh.extend(&b.sh);
    g
}

fn cam(w: u32, h: u32) -> Camera {
    Camera::orbit(w, h, &Orbit::default()).unwrap()
}

#[test]
fn render_cpu_single_centred_gaussian_matches_analytic() {
    let (w, h) = (64u32, 48u32);
    let c = cam(w, h);
    let (s, o, rgb, bg) = (0.08f32, 0.8f32, [0.9f32, 0.2, 0.4], [0.1f32, 0.3, 1.0]);
    let g = one([0.0; 3], s, o, rgb);
    let img = render_cpu(&g, &c, &RenderOptions { background: bg }).unwrap();
    // Analytic: Σ₂D = (f·s/z)² I + 0.3, centre at (W/2 − 0.5, H/2 − 0.5), z = 1.9.
    let f = c.fy as f64;
    let var = (f * s as f64 / 1.9).powi(2) + 0.3;
    let radius = (3.0 * var.sqrt()).ceil();
    let (u0, v0) = (w as f64 / 2.0 - 0.5, h as f64 / 2.0 - 0.5);
    let mut max_err = 0f64;
    let mut covered = 0;
    for y in 0..h {
        for x in 0..w {
            // Which tiles the footprint rectangle covers (3DGS bounds the splat by its tile rectangle).
            let t = TILE as f64;
            let in_rect = (x as f64 / t).floor() >= ((u0 - radius) / t).floor()
                && ((x as f64 / t).floor()) < ((u0 + radius + t - 1.0) / t).floor()
                && (y as f64 / t).floor() >= ((v0 - radius) / t).floor()
                && ((y as f64 / t).floor()) < ((v0 + radius + t - 1.0) / t).floor();
            let d2 = (x as f64 - u0).powi(2) + (y as f64 - v0).powi(2);
            let mut a = (o as f64 * (-0.5 * d2 / var).exp()).min(0.99);
            if a < 1.0 / 255.0 || !in_rect {
                a = 0.0;
            } else {
                covered += 1;
            }
            let i = (y * w + x) as usize;
            for k in 0..3 {
                let want = rgb[k] as f64 * a + (1.0 - a) * bg[k] as f64;
                max_err = max_err.max((img.rgb[i * 3 + k] as f64 - want).abs());
            }
            max_err = max_err.max((img.alpha[i] as f64 - a).abs());
            max_err = max_err.max((img.depth[i] as f64 - 1.9 * a).abs() / 1.9);
        }
    }
    assert!(
        covered > 20,
        "footprint too small to test: {covered} pixels"
    );
    // f32 evaluation of exp and the conic versus f64: a few ulps of 1.
    assert!(max_err < 2e-5, "max error {max_err}");
    // The four centre pixels are 0.5 px from the mean in both axes.
    let i = ((h / 2) * w + w / 2) as usize;
    let a = (o as f64 * (-0.5 * 0.5 / var).exp()).min(0.99);
    assert!((img.alpha[i] as f64 - a).abs() < 1e-6);
}

#[test]
fn render_cpu_two_overlapping_blend_front_to_back() {
    let c = cam(32, 32);
    // The camera is on +x looking at the origin: x = +0.3 is in front.
    let front = one([0.3, 0.0, 0.0], 0.05, 0.6, [1.0, 0.0, 0.0]);
    let back = one([-0.3, 0.0, 0.0], 0.05, 0.5, [0.0, 0.0, 1.0]);
    let bg = [0.0, 1.0, 0.0];
    for g in [concat(&front, &back), concat(&back, &front)] {
        let img = render_cpu(&g, &c, &RenderOptions { background: bg }).unwrap();
        let p = cpu::project_all(&g, &c);
        let i = 16 * 32 + 16;
        let alpha = |pi: &cpu::Projected| {
            let (dx, dy) = (pi.xy[0] - 16.0, pi.xy[1] - 16.0);
            let pw = -0.5 * (pi.conic[0] * dx * dx + pi.conic[2] * dy * dy) - pi.conic[1] * dx * dy;
            (pi.opacity * pw.exp()).min(0.99)
        };
        let (fi, bi) = if p[0].depth < p[1].depth {
            (0, 1)
        } else {
            (1, 0)
        };
        let (af, ab) = (alpha(&p[fi]), alpha(&p[bi]));
        assert!(
            af > 0.5 && ab > 0.4,
            "both splats must be dense at the centre: {af} {ab}"
        );
        let want = [af, (1.0 - af) * (1.0 - ab), (1.0 - af) * ab];
        for (k, &wk) in want.iter().enumerate() {
            assert!(
                (img.rgb[i * 3 + k] - wk).abs() < 1e-6,
                "channel {k}: {} vs {}",
                img.rgb[i * 3 + k],
                wk
            );
        }
        assert!((img.alpha[i] - (1.0 - (1.0 - af) * (1.0 - ab))).abs() < 1e-6);
    }
}

#[test]
fn render_cpu_transmittance_cutoff_stops_blending() {
    // 3 opaque splats: α = 0.99 each, T after two = 1e-4·... → the third would push T below 1e-4 and is not blended.
    let c = cam(16, 16);
    let mut g = one([0.5, 0.0, 0.0], 2.0, 1.0, [1.0, 0.0, 0.0]);
    g = concat(&g, &one([0.0, 0.0, 0.0], 2.0, 1.0, [0.0, 1.0, 0.0]));
    g = concat(&g, &one([-0.5, 0.0, 0.0], 2.0, 1.0, [0.0, 0.0, 1.0]));
    let img = render_cpu(
        &g,
        &c,
        &RenderOptions {
            background: [0.0; 3],
        },
    )
    .unwrap();
    let i = 8 * 16 + 8;
    // Centre pixel α is 0.99 (clamped). After the first T = 0.01, after the second T would be 1e-4 (< 1e-4 in f32?
    // 0.01·0.01 rounds to 9.9999e-5) so the second is dropped too: only red contributes.
    let t2 = 0.01f32 * (1.0 - 0.99f32);
    let expect_green = if t2 < 1e-4 { 0.0 } else { 0.99 * 0.01 };
    assert!(
        (img.rgb[i * 3] - 0.99).abs() < 1e-5,
        "red {}",
        img.rgb[i * 3]
    );
    assert!(
        (img.rgb[i * 3 + 1] - expect_green).abs() < 1e-5,
        "green {}",
        img.rgb[i * 3 + 1]
    );
    assert!(img.rgb[i * 3 + 2] < 1e-4, "blue {}", img.rgb[i * 3 + 2]);
}

#[test]
fn render_cpu_sh_direction_is_world_space_camera_to_mean() {
    // Degree 1: colour = C0·dc − C1·y·sh1 + C1·z·sh2 − C1·x·sh3 with dir = normalize(mean − campos).
    let c = cam(16, 16);
    let mut g = one([0.0; 3], 0.05, 1.0, [0.5, 0.5, 0.5]);
    g.sh_degree = 1;
    g.sh = vec![0.0; 12];
    g.sh[3 * 3] = 0.4; // coefficient 3, red: −C1·x, x = −1 at view 0 → +0.4·C1
    g.sh[2 * 3 + 1] = 0.4; // coefficient 2, green: +C1·z, z = 0
    let p = cpu::project_one(&g, 0, &c);
    assert!(
        (p.color[0] - (0.5 + SH_C1 * 0.4)).abs() < 1e-6,
        "{:?}",
        p.color
    );
    assert!((p.color[1] - 0.5).abs() < 1e-6);
    // From the +y side (azimuth 90°), dir = (0, −1, 0): red loses its term.
    let c90 = Camera::orbit(
        16,
        16,
        &Orbit {
            azimuth_deg: 90.0,
            ..Orbit::default()
        },
    )
    .unwrap();
    let p = cpu::project_one(&g, 0, &c90);
    assert!((p.color[0] - 0.5).abs() < 1e-6, "{:?}", p.color);
}

#[test]
fn render_camera_orbit_matches_tgs_view0() {
    let j: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string("tests/data/render/tgs_view0_camera.json").unwrap(),
    )
    .unwrap();
    let arr = |k: &str| -> Vec<f32> {
        j[k].as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect()
    };
    let (view, proj, campos, tanfov) = (
        arr("viewmatrix"),
        arr("projmatrix"),
        arr("campos"),
        arr("tanfov"),
    );
    let c = Camera::orbit(512, 512, &Orbit::default()).unwrap();
    let w2c = c.w2c();
    for r in 0..4 {
        for col in 0..4 {
            // The stored viewmatrix is w2cᵀ.
            assert!(
                (w2c[r][col] - view[col * 4 + r]).abs() < 1e-6,
                "w2c[{r}][{col}]"
            );
        }
    }
    let p = c.projection_3dgs(0.01, 100.0);
    for r in 0..4 {
        for col in 0..4 {
            let full: f32 = (0..4).map(|k| p[r][k] * w2c[k][col]).sum();
            assert!(
                (full - proj[col * 4 + r]).abs() < 1e-5,
                "full_proj[{r}][{col}] {full} vs {}",
                proj[col * 4 + r]
            );
        }
    }
    let pos = c.position();
    for k in 0..3 {
        assert!((pos[k] - campos[k]).abs() < 1e-6);
    }
    let (tx, ty) = c.tan_half_fov();
    assert!((tx - tanfov[0]).abs() < 1e-6 && (ty - tanfov[1]).abs() < 1e-6);
    // §1.4: f = 256 / tan 20° = 703.35, c = 256.
    assert!((c.fx - 703.35).abs() < 0.01 && c.cx == 256.0 && c.cy == 256.0);
    // Turntable: frame k is at azimuth 360k/n; 90° puts the camera on +y.
    let tt = Camera::turntable(8, 8, &Orbit::default(), 4).unwrap();
    let p1 = tt[1].position();
    assert!(
        p1[0].abs() < 1e-6 && (p1[1] - 1.9).abs() < 1e-6 && p1[2].abs() < 1e-6,
        "{p1:?}"
    );
    // Elevation lifts toward +z and the camera still looks at the target (centre projects to the image centre).
    let ce = Camera::orbit(
        8,
        8,
        &Orbit {
            elevation_deg: 30.0,
            ..Orbit::default()
        },
    )
    .unwrap();
    assert!((ce.position()[2] - 1.9 * 0.5).abs() < 1e-6);
    let t = ce.to_camera([0.0; 3]);
    assert!(t[0].abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 1.9).abs() < 1e-6);
    // World +z (up) appears toward the top of the image (smaller y in OpenCV).
    assert!(ce.to_camera([0.0, 0.0, 0.1])[1] < 0.0);
}

#[test]
fn render_cpu_culls_behind_and_inside_and_rejects_bad_input() {
    let c = cam(16, 16);
    // Behind the camera, at the camera (inside a huge Gaussian), and within 0.2 of it: all dropped (defined result).
    for mean in [[3.0, 0.0, 0.0], [1.9, 0.0, 0.0], [1.75, 0.0, 0.0]] {
        let g = one(mean, 5.0, 1.0, [0.0; 3]);
        let img = render_cpu(&g, &c, &RenderOptions::default()).unwrap();
        assert!(
            img.rgb.iter().all(|&v| v == 1.0) && img.alpha.iter().all(|&a| a == 0.0),
            "{mean:?}"
        );
    }
    // Degenerate scale and zero quaternion: still a finite 0.3-px² splat at the right place.
    let mut g = one([0.0; 3], 0.0, 1.0, [0.0; 3]);
    g.rotations[0] = [0.0; 4];
    let p = cpu::project_one(&g, 0, &c);
    assert!(
        p.n_tiles() > 0 && p.xy == [7.5, 7.5] && (p.conic[0] - 1.0 / 0.3).abs() < 1e-4,
        "{p:?}"
    );
    // NaN anywhere → error naming it; zero-sized image → error.
    let mut bad = one([0.0; 3], 0.1, 1.0, [0.0; 3]);
    bad.opacities[0] = f32::NAN;
    let e = render_cpu(&bad, &c, &RenderOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("opacity"), "{e}");
    assert!(Camera::orbit(0, 16, &Orbit::default()).is_err());
    assert!(Camera::orbit(
        16,
        16,
        &Orbit {
            distance: 0.0,
            ..Orbit::default()
        }
    )
    .is_err());
    // An empty scene renders the background.
    let img = render_cpu(
        &Gaussians::default(),
        &c,
        &RenderOptions {
            background: [0.25; 3],
        },
    )
    .unwrap();
    assert!(img.rgb.iter().all(|&v| v == 0.25));
}
