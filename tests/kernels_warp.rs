//! The perspective warp (`shaders/warp.wgsl`, `ops::warp`): the GPU kernel against its f64 CPU reference on fresh
//! random non-zero images through scale + translate (down- and upsampling), a rotated keystone and a map that
//! reaches past the image (padding), outputs poisoned; and the reference against today's crop + Pillow resize when
//! H is the crop box's scale and translation (the centred case).
//!
//! Kernel tolerance: rel L2 ≤ 2e-5. The kernel evaluates q = H(p) in f32: |q| ≤ ~200 px here, so q is off by
//! ~ε·200 ≈ 2.4e-5 px (rms; a few times that at worst) against the f64 reference; a tap's weight moves by
//! |k′| ≤ 1.5 per filter-scaled pixel, ≈ 4e-5, and the moves of the ~16 taps of one output largely cancel (the
//! weights are renormalised and sum to 1): a relative error of order 1e-5 at worst per output, ~1e-6 rms (measured
//! 0.4–1.6e-6); the f32 sums add ~1e-7.

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::models::tgs::image::{premultiply_rgba, Rgba8};
use tg_gpu::ops::warp::{pack_rgba, quantize, warp, warp_cpu, Homography, WarpPlan};
use tg_gpu::pipeline::preprocess::{cut, Mask};

const TOL: f64 = 2e-5;

fn random_rgba(rng: &mut Rng, n: usize) -> Vec<u8> {
    (0..n * 4).map(|_| 1 + rng.below(255) as u8).collect()
}

#[test]
fn warp_matches_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("warp");
    let (w, h) = (97, 61);
    let src = random_rgba(&mut rng, w * h);
    let st = |s: f64, t: [f64; 2]| Homography::scale_translate([s, s * 0.9], t);
    // A keystone: rotate, tilt (row 2) and translate.
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let persp = Homography {
        m: [
            [1.4 * c, -1.4 * s, 20.0],
            [1.3 * s, 1.3 * c, 5.0],
            [0.0015, -0.001, 1.0],
        ],
    };
    for (name, hm, wo, ho) in [
        ("downsample 2.3", st(2.3, [3.0, -1.5]), 41, 29),
        ("upsample 0.4", st(0.4, [30.25, 17.7]), 63, 50),
        ("keystone", persp, 52, 44),
        ("past the image", st(1.7, [-40.0, -25.0]), 90, 70),
    ] {
        let plan = WarpPlan::new(&hm, wo, ho).unwrap();
        let want = warp_cpu(&src, w, h, &plan).unwrap();
        assert!(want.iter().any(|&v| v > 0.0), "{name}: empty reference");
        let x = ctx.upload_u32(&pack_rgba(&src), &[h, w]).unwrap();
        let y = ctx.run("warp", |st| warp(st, &x, w, h, &plan)).unwrap();
        assert_eq!(y.shape, vec![ho, wo, 4]);
        let got = ctx.download_f32(&y).unwrap();
        let e = rel_l2(&got, &want);
        eprintln!("{name}: filter scale {:?}, rel L2 {e:.2e}", plan.fs);
        assert!(e < TOL, "{name}: rel L2 {e}");
    }
}

/// With H the crop box's scale + translation, the warp is today's crop + Pillow resize: Pillow rounds its
/// horizontal pass to 8 bits before the vertical one (±½ LSB, then at most Σ|w_y| ≈ 1.25 of it, so the final
/// rounding is off by ≤ 1) and quantizes its weights to 22 bits (≪ 1 LSB); the outputs are compared premultiplied
/// again (an unpremultiplied u8 round-trips to c or c − 1): |Δ| ≤ 2 LSB. Except where Pillow's horizontal pass
/// overshoots 0..255 and is clipped before the vertical one: bicubic ringing, which the noise here (32..223 inside
/// the mask, so Σ|negative lobes| ≤ 0.125 of the range cannot leave 0..255) allows only at the mask's hard edge.
/// So: ≤ 2 LSB everywhere the filter's support (2·fs + 1 source pixels) does not straddle the mask's edge.
#[test]
fn crop_homography_is_todays_resize() {
    let ctx = test_context();
    let mut rng = Rng::fresh("warp vs crop");
    for (w, h, blob) in [(300, 220, (60.0, 40.0)), (160, 120, (70.0, 50.0))] {
        let data: Vec<u8> = (0..w * h * 4)
            .map(|i| {
                if i % 4 == 3 {
                    255
                } else {
                    32 + rng.below(192) as u8
                }
            })
            .collect();
        let img = Rgba8 {
            width: w,
            height: h,
            data,
        };
        let (cx, cy) = (
            rng.range(0.35, 0.65) as f64 * w as f64,
            rng.range(0.35, 0.65) as f64 * h as f64,
        );
        let object: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                ((x - cx) / blob.0).powi(2) + ((y - cy) / blob.1).powi(2) < 1.0
            })
            .collect();
        let mask = Mask::from_bools(w, h, object, "blob").unwrap();
        let c = cut(&img, Some(&mask)).unwrap();
        let crop = c.crop;
        let s = crop.side / 252.0;
        let hm = Homography::scale_translate([s, s], [crop.x0, crop.y0]);
        let t = std::time::Instant::now();
        let old = c.clone().crop_resize(&img).cond_rgba;
        let crop_ms = t.elapsed().as_secs_f64() * 1e3;
        let new = c.warp(&img, &hm).unwrap().cond_rgba;
        let (po, pn) = (premultiply_rgba(&old), premultiply_rgba(&new));
        // Does the support around output pixel i's source point straddle the mask's edge?
        let r = (2.0 * s.max(1.0) + 1.0).ceil() as i64;
        let at_edge = |i: usize| {
            let q = hm
                .apply([(i % 252) as f64 + 0.5, (i / 252) as f64 + 0.5])
                .unwrap();
            let (qx, qy) = (q[0].floor() as i64, q[1].floor() as i64);
            let mut seen = [false; 2];
            for y in qy - r..=qy + r {
                for x in qx - r..=qx + r {
                    let inside = x >= 0 && y >= 0 && x < w as i64 && y < h as i64;
                    seen[(inside && mask.object[y as usize * w + x as usize]) as usize] = true;
                }
            }
            seen[0] && seen[1]
        };
        let (mut inner, mut edge, mut edge_over) = (0, 0, 0);
        for (j, (a, b)) in po.iter().zip(&pn).enumerate() {
            let d = a.abs_diff(*b);
            if at_edge(j / 4) {
                edge = edge.max(d);
                edge_over += (d > 2) as usize;
            } else {
                inner = inner.max(d);
            }
        }
        eprintln!(
            "{w}×{h}, side {}: |Δ| ≤ {inner} LSB away from the mask's edge; at it max {edge}, {edge_over} values \
             over 2 LSB (Pillow's clipped intermediate)",
            crop.side
        );
        assert!(inner <= 2, "{inner} LSB away from the mask's edge");
        // The kernel gives the same bytes to within its own rounding (a value at a .5 boundary may flip).
        let mut pre = premultiply_rgba(&img.data);
        for (i, px) in pre.chunks_exact_mut(4).enumerate() {
            if !mask.object[i] {
                px.fill(0);
            }
        }
        let plan = WarpPlan::new(&hm, 252, 252).unwrap();
        let x = ctx.upload_u32(&pack_rgba(&pre), &[h, w]).unwrap();
        let y = ctx.run("warp", |st| warp(st, &x, w, h, &plan)).unwrap();
        let gpu = quantize(&ctx.download_f32(&y).unwrap());
        let cpu = quantize(&warp_cpu(&pre, w, h, &plan).unwrap());
        let off = gpu
            .iter()
            .zip(&cpu)
            .filter(|(a, b)| a.abs_diff(**b) > 1)
            .count();
        let flips = gpu.iter().zip(&cpu).filter(|(a, b)| a != b).count();
        // One warm run each (the kernel compiled above): the submission with its readback, the CPU reference, and
        // today's crop + resize on the CPU.
        let time = |f: &mut dyn FnMut()| {
            let t = std::time::Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        };
        let gpu_ms = time(&mut || {
            let y = ctx.run("warp", |st| warp(st, &x, w, h, &plan)).unwrap();
            ctx.download_f32(&y).unwrap();
        });
        let cpu_ms = time(&mut || {
            warp_cpu(&pre, w, h, &plan).unwrap();
        });
        eprintln!(
            "kernel vs reference: {flips} values 1 LSB apart, {off} more; warp to 252² on {}: {gpu_ms:.1} ms (a \
             submission and its readback), its CPU reference {cpu_ms:.1} ms, today's CPU crop + resize {crop_ms:.1} ms",
            ctx.info.name
        );
        assert_eq!(off, 0);
        assert!(flips * 100 <= gpu.len(), "{flips} values flipped");
    }
}
