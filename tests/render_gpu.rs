//! GPU splatting against the CPU reference: radix sort and scan (incl. a 2-D dispatch size), the indirect arguments
//! and the counted (indirect) sort, random scenes with degenerate and culled Gaussians (PSNR ≥ 45 dB), the TGS
//! fixture scene, determinism and buffer reuse, and a 36-view turntable's capacity growth, counters and memory.
//! Every test runs with pool poisoning on (fresh buffers are NaN-filled), so unwritten outputs fail.

// `common` and the bench module below both include the seeded-checkpoint source file; two copies in one test
// binary are harmless.
#![allow(clippy::duplicate_mod)]

mod common;

// The bench code sits beside the binary, not in the library; this test builds the same module.
#[path = "../src/bin/tg-gpu/bench/mod.rs"]
#[allow(dead_code)]
mod bench;

use common::{test_context, Rng};
use tg_gpu::gpu::DType;
use tg_gpu::ops::prefix_sum::{exclusive_scan, exclusive_scan_cpu};
use tg_gpu::ops::radix_sort::{sort_pairs, sort_pairs_cpu, SortConfig};
use tg_gpu::render::cpu::SH_C0;
use tg_gpu::render::gpu::render_gpu_ex;
use tg_gpu::render::{
    render_cpu, render_gpu, Camera, Gaussians, GpuScene, Orbit, RenderImage, RenderOptions,
    ShLayout,
};

/// PSNR (peak 1) over the clipped colours and the alpha; any non-finite GPU value gives −∞.
fn psnr(a: &RenderImage, b: &RenderImage) -> f64 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let mut se = 0f64;
    let mut n = 0usize;
    let pairs = a.rgb.iter().zip(&b.rgb).chain(a.alpha.iter().zip(&b.alpha));
    for (x, y) in pairs {
        if !x.is_finite() {
            return f64::NEG_INFINITY;
        }
        let d = x.clamp(0.0, 1.0) as f64 - y.clamp(0.0, 1.0) as f64;
        se += d * d;
        n += 1;
    }
    let mse = se / n as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * mse.log10()
    }
}

fn random_scene(rng: &mut Rng, n: usize) -> Gaussians {
    let deg = rng.below(4) as u32;
    let k = ((deg + 1) * (deg + 1)) as usize;
    let mut g = Gaussians {
        sh_degree: deg,
        ..Default::default()
    };
    for i in 0..n {
        // Mostly in front of the camera (at +1.9 x looking at the origin); some behind it, some off-screen.
        let m = match i % 10 {
            7 => [
                rng.range(1.9, 4.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ],
            8 => [
                rng.range(-1.0, 1.0),
                rng.range(2.0, 6.0),
                rng.range(-6.0, 6.0),
            ],
            _ => [
                rng.range(-0.8, 0.8),
                rng.range(-0.6, 0.6),
                rng.range(-0.6, 0.6),
            ],
        };
        g.means.push(m);
        let mut s = [0f32; 3];
        for v in &mut s {
            *v = (rng.range(-7.0, -1.5)).exp();
        }
        match i % 17 {
            3 => s = [0.0, 0.0, 0.0],
            5 => s[1] = 0.0,
            7 => s = [0.4, 1e-4, 1e-4], // needle
            _ => {}
        }
        g.scales.push(s);
        let q = match i % 13 {
            4 => [0.0; 4],
            6 => [1e-20, 0.0, 0.0, 0.0],
            _ => [rng.normal(), rng.normal(), rng.normal(), rng.normal()],
        };
        g.rotations.push(q);
        g.opacities
            .push(if i % 11 == 2 { 1.0 } else { rng.uniform() });
        for _ in 0..k * 3 {
            g.sh.push(rng.normal() * 0.6);
        }
    }
    g
}

fn cam(w: u32, h: u32, az: f32, el: f32) -> Camera {
    Camera::orbit(
        w,
        h,
        &Orbit {
            azimuth_deg: az,
            elevation_deg: el,
            ..Orbit::default()
        },
    )
    .unwrap()
}

/// Exact equality, reporting the first difference instead of printing a million elements.
fn same(got: &[u32], want: &[u32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    if let Some(i) = got.iter().zip(want).position(|(a, b)| a != b) {
        panic!(
            "{what}: first difference at {i}: got {} want {}",
            got[i], want[i]
        );
    }
}

#[test]
fn render_gpu_radix_sort_and_scan_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("render_gpu_radix_sort");
    let cases: &[(usize, u32, SortConfig)] = &[
        (1, 32, SortConfig::default()),
        (1023, 32, SortConfig::default()),
        (5000, 32, SortConfig::default()),
        (40_000, 11, SortConfig::default()),
        (3000, 7, SortConfig { wg: 32, ept: 3 }),
        // The shape the renderer picks on software adapters.
        (70_000, 32, SortConfig { wg: 64, ept: 32 }),
        // A workgroup narrower than the radix (16 digits).
        (5000, 12, SortConfig { wg: 8, ept: 2 }),
        // 65 536 blocks of 16: the histogram, scatter and scan dispatches all need the 2-D split.
        (65_535 * 16 + 777, 8, SortConfig { wg: 8, ept: 2 }),
    ];
    for &(n, bits, cfg) in cases {
        // Few distinct low digits so stability is exercised by many ties.
        let keys: Vec<u32> = (0..n)
            .map(|_| rng.next_u64() as u32 & if bits < 12 { 0xF0F } else { u32::MAX })
            .collect();
        let vals: Vec<u32> = (0..n as u32).collect();
        let tk = ctx.upload_u32(&keys, &[n]).unwrap();
        let tv = ctx.upload_u32(&vals, &[n]).unwrap();
        let (sk, sv, scan, total) = ctx
            .run("sort test", |st| {
                let (a, b) = sort_pairs(st, &tk, &tv, n, bits, cfg)?;
                let (c, d) = exclusive_scan(st, &tk, n, cfg)?;
                Ok((a, b, c, d))
            })
            .unwrap();
        let (ck, cv) = sort_pairs_cpu(&keys, &vals, bits);
        same(
            &ctx.download_u32(&sk).unwrap()[..n],
            &ck,
            &format!("keys n={n} bits={bits} {cfg:?}"),
        );
        same(
            &ctx.download_u32(&sv).unwrap()[..n],
            &cv,
            &format!("values (stability) n={n} bits={bits}"),
        );
        let (cs, ct) = exclusive_scan_cpu(&keys);
        same(
            &ctx.download_u32(&scan).unwrap()[..n],
            &cs,
            &format!("scan n={n} {cfg:?}"),
        );
        assert_eq!(ctx.download_u32(&total).unwrap()[0], ct, "scan total n={n}");
    }
    // The scan saturates instead of wrapping: 3 × 2³¹ sticks at u32::MAX, the prefix before it stays exact.
    let big = ctx
        .upload_u32(&[1u32 << 31, 5, 1 << 31, 1 << 31], &[4])
        .unwrap();
    let (sc, tot) = ctx
        .run("sat", |st| {
            exclusive_scan(st, &big, 4, SortConfig { wg: 8, ept: 1 })
        })
        .unwrap();
    same(
        &ctx.download_u32(&sc).unwrap(),
        &[0, 1 << 31, (1 << 31) + 5, u32::MAX],
        "saturating scan",
    );
    assert_eq!(ctx.download_u32(&tot).unwrap()[0], u32::MAX);
    // Bad input is an error, not a panic.
    let t = ctx.upload_f32(&[1.0], &[1]).unwrap();
    assert!(ctx
        .run("bad", |st| sort_pairs(
            st,
            &t,
            &t,
            1,
            32,
            SortConfig::default()
        )
        .map(|_| ()))
        .is_err());
    let _ = DType::U32;
}

#[test]
fn render_gpu_matches_cpu_on_random_scenes() {
    let ctx = test_context();
    let mut rng = Rng::fresh("render_gpu_random_scenes");
    // (Gaussians, width, height): odd sizes leave partial tiles.
    let cases = [
        (1usize, 40u32, 30u32),
        (9, 64, 64),
        (300, 67, 45),
        (2500, 128, 96),
        (20_000, 160, 120),
    ];
    for (n, w, h) in cases {
        let g = random_scene(&mut rng, n);
        let c = cam(w, h, rng.range(0.0, 360.0), rng.range(-40.0, 40.0));
        let opts = RenderOptions {
            background: [rng.uniform(), rng.uniform(), rng.uniform()],
        };
        let want = render_cpu(&g, &c, &opts).unwrap();
        let scene = GpuScene::upload(&ctx, &g).unwrap();
        let (got, stats, _) = render_gpu_ex(&ctx, &scene, &c, &opts, false).unwrap();
        let p = psnr(&got, &want);
        let covered = want.alpha.iter().filter(|&&a| a > 0.1).count();
        eprintln!(
            "n={n} {w}x{h} deg={} isect={} covered={covered} PSNR {p:.1} dB",
            g.sh_degree, stats.intersections
        );
        // Same operations in f32 on both sides; differences are exp/sqrt ulps and the rare threshold flip.
        assert!(p >= 45.0, "n={n}: PSNR {p:.2} dB < 45");
        let dd = common::rel_l2(&got.depth, &want.depth);
        assert!(dd < 1e-2 || covered == 0, "depth rel-L2 {dd}");
        if n >= 300 {
            assert!(
                covered > 0,
                "scene does not cover the image; the test would be vacuous"
            );
        }
    }
}

#[test]
fn render_gpu_hand_built_cases_are_exact() {
    let ctx = test_context();
    let one = |m: [f32; 3], s: f32, o: f32, rgb: [f32; 3]| Gaussians {
        means: vec![m],
        scales: vec![[s; 3]],
        rotations: vec![[1.0, 0.0, 0.0, 0.0]],
        opacities: vec![o],
        sh: rgb.iter().map(|&c| (c - 0.5) / SH_C0).collect(),
        sh_degree: 0,
    };
    let a = one([0.3, 0.0, 0.0], 0.05, 0.6, [1.0, 0.0, 0.0]);
    let b = one([-0.3, 0.0, 0.02], 0.08, 0.5, [0.0, 0.0, 1.0]);
    let mut both = a.clone();
    both.means.extend(&b.means);
    both.scales.extend(&b.scales);
    both.rotations.extend(&b.rotations);
    both.opacities.extend(&b.opacities);
    both.sh.extend(&b.sh);
    // Back-to-front index order: the depth sort must reorder.
    let mut rev = b.clone();
    rev.means.extend(&a.means);
    rev.scales.extend(&a.scales);
    rev.rotations.extend(&a.rotations);
    rev.opacities.extend(&a.opacities);
    rev.sh.extend(&a.sh);
    let c = cam(48, 40, 0.0, 0.0);
    let opts = RenderOptions {
        background: [0.0, 1.0, 0.0],
    };
    for g in [a, both, rev] {
        let want = render_cpu(&g, &c, &opts).unwrap();
        let got = render_gpu(&ctx, &GpuScene::upload(&ctx, &g).unwrap(), &c, &opts).unwrap();
        let err =
            common::max_abs(&got.rgb, &want.rgb).max(common::max_abs(&got.alpha, &want.alpha));
        assert!(err < 1e-5, "max abs error {err}");
    }
    // Empty scene: background everywhere.
    let got = render_gpu(
        &ctx,
        &GpuScene::upload(&ctx, &Gaussians::default()).unwrap(),
        &c,
        &opts,
    )
    .unwrap();
    assert!(got.rgb.chunks(3).all(|p| p == [0.0, 1.0, 0.0]) && got.alpha.iter().all(|&a| a == 0.0));
}

#[test]
fn render_gpu_tgs_scene_deterministic_and_allocation_free() {
    let ctx = test_context();
    let g = Gaussians::read_ply(
        "tests/data/render/tgs_subset4096.ply",
        ShLayout::CoefficientMajor,
    )
    .unwrap();
    let scene = GpuScene::upload(&ctx, &g).unwrap();
    let opts = RenderOptions::default();
    for (az, el) in [(0.0, 0.0), (93.0, 20.0)] {
        let c = cam(128, 128, az, el);
        let want = render_cpu(&g, &c, &opts).unwrap();
        let got = render_gpu(&ctx, &scene, &c, &opts).unwrap();
        let p = psnr(&got, &want);
        let covered = want.alpha.iter().filter(|&&a| a > 0.5).count();
        eprintln!("TGS subset az={az} el={el}: PSNR {p:.1} dB, {covered} covered pixels");
        assert!(covered > 500, "the object should fill part of the view");
        assert!(p >= 45.0, "PSNR {p:.2}");
    }
    // Same input → identical bytes, and the second frame creates no buffers.
    let c = cam(96, 80, 30.0, 10.0);
    let first = render_gpu(&ctx, &scene, &c, &opts).unwrap();
    let before = ctx.pool_allocations();
    let second = render_gpu(&ctx, &scene, &c, &opts).unwrap();
    assert_eq!(
        ctx.pool_allocations(),
        before,
        "rendering the same scene again allocated buffers"
    );
    let bytes = |i: &RenderImage| -> Vec<u32> {
        i.rgb
            .iter()
            .chain(&i.alpha)
            .chain(&i.depth)
            .map(|v| v.to_bits())
            .collect()
    };
    // Uploading in chunks (as 1M-Gaussian scenes are, to stay under the binding limit) changes nothing.
    let chunked = GpuScene::upload_chunked(&ctx, &g, 777).unwrap();
    assert_eq!(chunked.chunks.len(), 4096usize.div_ceil(777));
    let third = render_gpu(&ctx, &chunked, &c, &opts).unwrap();
    assert!(
        bytes(&first) == bytes(&third),
        "chunked upload renders differently"
    );
    assert!(
        bytes(&first) == bytes(&second),
        "two renders of the same input differ"
    );
}

#[test]
fn render_gpu_emit_writes_sentinels_on_shortfall_and_respects_capacity() {
    // Drive the emit kernel directly with counts that disagree with the rectangles: slots past a rectangle's area
    // get the sentinel tile id, and nothing is written past the capacity.
    let ctx = test_context();
    let (gx, gy) = (4u32, 3u32);
    let num_tiles = gx * gy;
    // Gaussian 0: rect x 1..3, y 0..2 (4 tiles) but counted 6; Gaussian 1: rect x 0..1, y 2..3 (1 tile), counted 1;
    // Gaussian 2: culled (count 0).
    let rects: Vec<u32> = vec![1, 0, 3, 2, 0, 2, 1, 3, 0, 0, 0, 0];
    let counts = [6u32, 1, 0];
    let order = [1u32, 0, 2]; // depth order
    let offsets = [0u32, 1, 7]; // exclusive scan of counts in depth order
    let t_rects = ctx.upload_u32(&rects, &[3, 4]).unwrap();
    let t_counts = ctx.upload_u32(&counts, &[3]).unwrap();
    let t_order = ctx.upload_u32(&order, &[3]).unwrap();
    let t_off = ctx.upload_u32(&offsets, &[3]).unwrap();
    for capacity in [7u32, 5] {
        let (k_out, v_out) = ctx
            .run("emit test", |st| {
                let ko = st.alloc(&[8], tg_gpu::gpu::DType::U32)?;
                let vo = st.alloc(&[8], tg_gpu::gpu::DType::U32)?;
                let k = st
                    .ctx()
                    .kernel(&tg_gpu::render::gpu::SPLAT_EMIT, "emit", &[])?;
                let p = tg_gpu::render::gpu::EmitParams {
                    n: 3,
                    capacity,
                    num_tiles,
                    grid_x: gx,
                };
                st.dispatch_linear(
                    &k,
                    &p,
                    &[&t_order, &t_rects, &t_counts, &t_off, &ko, &vo],
                    1,
                )?;
                Ok((ko, vo))
            })
            .unwrap();
        let keys = ctx.download_u32(&k_out).unwrap();
        let vals = ctx.download_u32(&v_out).unwrap();
        let s = num_tiles;
        let want_k = [2 * gx, 1, 2, gx + 1, gx + 2, s, s];
        let want_v = [1u32, 0, 0, 0, 0, 0, 0];
        let c = capacity as usize;
        same(
            &keys[..c],
            &want_k[..c],
            &format!("tile ids, capacity {capacity}"),
        );
        same(
            &vals[..c],
            &want_v[..c],
            &format!("indices, capacity {capacity}"),
        );
        // Past the capacity the poison (0xFFFFFFFF) is untouched.
        assert!(keys[c..].iter().all(|&k| k == u32::MAX), "{keys:?}");
    }
}

#[test]
fn render_gpu_bench_library_function_reports_rows() {
    // The bench's library entry point on a tiny case: one row per (size, resolution), CPU time on the first
    // resolution only, stage names from the kernels. (No timing is asserted; speed is measured by the bench.)
    let ctx = test_context();
    let mut seen = 0;
    let rows =
        bench::render::bench_render(&ctx, &[300], &[(32, 32), (48, 16)], 1, 1000, &mut |_| {
            seen += 1
        })
        .unwrap();
    assert_eq!((rows.len(), seen), (2, 2));
    assert!(rows[0].cpu_ms.is_some() && rows[1].cpu_ms.is_none());
    assert!(rows.iter().all(|r| r.frame_ms > 0.0 && r.intersections > 0));
    // The timed lap of the moving camera: one submission and one readback a frame, no buffer created.
    for r in &rows {
        assert_eq!(r.frames, 2);
        assert_eq!(
            (r.lap.submissions, r.lap.readbacks, r.lap.buffers),
            (2, 2, 0),
            "{r:?}"
        );
        assert!(r.max_intersections >= r.intersections && r.capacity >= r.max_intersections);
    }
    if ctx.has_timestamps() {
        assert!(
            rows[0].stages.iter().any(|(k, _)| k.contains("rasterize")),
            "{:?}",
            rows[0].stages
        );
    }
}

#[test]
fn indirect_args_match_cpu() {
    // Counts written on the device (here uploaded) → clamped count and workgroup counts, against the CPU reference;
    // outputs are poisoned (pool poisoning), so an unwritten word fails.
    use tg_gpu::ops::indirect_args::{indirect_args, indirect_args_cpu, OnOverflow};
    let ctx = test_context();
    let mut rng = Rng::fresh("indirect_args");
    let mut cases: Vec<(u32, u32, Vec<u32>)> = vec![
        (0, 100, vec![256]),
        (1, 1, vec![1, 2048]),
        (u32::MAX, 1 << 30, vec![1, 256, 2048, 7]),
        // Over 65535 groups of 1: the 2-D split.
        (200_000, 300_000, vec![1, 3]),
        (70_000, 65_535, vec![1]),
    ];
    for _ in 0..6 {
        let cap = rng.below(1 << 24) as u32 + 1;
        let total = rng.below(1 << 25) as u32;
        let groups = (0..1 + rng.below(4))
            .map(|_| rng.below(4096) as u32 + 1)
            .collect();
        cases.push((total, cap, groups));
    }
    let both = cases
        .into_iter()
        .flat_map(|c| [(c.clone(), OnOverflow::Clamp), (c, OnOverflow::Empty)]);
    for ((total, cap, groups), overflow) in both {
        let t = ctx.upload_u32(&[total], &[1]).unwrap();
        let ia = ctx
            .run("indirect args test", |st| {
                indirect_args(st, &t, cap, overflow, &groups)
            })
            .unwrap();
        let (live, args) = indirect_args_cpu(total, cap, overflow, &groups);
        // Over the capacity: the capacity, or nothing at all.
        let want_live = match overflow {
            OnOverflow::Empty if total > cap => 0,
            _ => total.min(cap),
        };
        assert_eq!(live, want_live, "the reference itself");
        assert_eq!(
            ctx.download_u32(&ia.count).unwrap(),
            [live],
            "count {total} cap {cap} {overflow:?}"
        );
        let want: Vec<u32> = args.concat();
        same(
            &ctx.download_u32(&ia.args).unwrap(),
            &want,
            &format!("args total {total} cap {cap} groups {groups:?}"),
        );
        // The split never exceeds the per-dimension limit and covers every group.
        for (a, &g) in args.iter().zip(&groups) {
            assert!(a[0] <= 65535 && a[1] <= 65535);
            assert!(a[0] as u64 * a[1] as u64 >= live.div_ceil(g) as u64);
        }
    }
    // Bad arguments are errors, not panics.
    let t = ctx.upload_u32(&[1], &[1]).unwrap();
    assert!(ctx
        .run("bad", |st| indirect_args(st, &t, 1, OnOverflow::Clamp, &[])
            .map(|_| ()))
        .is_err());
    assert!(ctx
        .run("bad", |st| indirect_args(
            st,
            &t,
            1,
            OnOverflow::Clamp,
            &[0]
        )
        .map(|_| ()))
        .is_err());
}

#[test]
fn sort_pairs_counted_matches_the_live_sized_sort() {
    // The indirect sort over capacity buffers sorts exactly the first min(count, capacity) pairs, as the live-sized
    // sort and the CPU reference do; the pairs past the count (random, non-zero) must not leak in.
    use tg_gpu::ops::radix_sort::sort_pairs_counted;
    let ctx = test_context();
    let mut rng = Rng::fresh("sort_pairs_counted");
    let cases: &[(usize, u32, u32, SortConfig)] = &[
        // (capacity, count, bits, config)
        (4096, 0, 12, SortConfig::default()),
        (4096, 1, 12, SortConfig::default()),
        (4096, 4096, 32, SortConfig::default()),
        (50_000, 31_337, 11, SortConfig::default()),
        // A count over the capacity is clamped to it.
        (5000, 9000, 8, SortConfig { wg: 32, ept: 3 }),
        (70_000, 40_000, 32, SortConfig { wg: 64, ept: 32 }),
        (5000, 2999, 12, SortConfig { wg: 8, ept: 2 }),
        // Over 65535 live blocks of 8: the indirect dispatch goes 2-D.
        (600_000, 590_001, 8, SortConfig { wg: 8, ept: 1 }),
    ];
    for &(cap, count, bits, cfg) in cases {
        let keys: Vec<u32> = (0..cap)
            .map(|_| rng.next_u64() as u32 & if bits < 12 { 0xF0F } else { u32::MAX })
            .collect();
        let vals: Vec<u32> = (0..cap).map(|_| rng.next_u64() as u32 | 1).collect();
        let tk = ctx.upload_u32(&keys, &[cap]).unwrap();
        let tv = ctx.upload_u32(&vals, &[cap]).unwrap();
        let tc = ctx.upload_u32(&[count], &[1]).unwrap();
        let live = (count as usize).min(cap);
        let (ck, cv, dk, dv) = ctx
            .run("counted sort test", |st| {
                let (a, b) = sort_pairs_counted(st, &tk, &tv, &tc, cap, bits, cfg)?;
                let (c, d) = sort_pairs(st, &tk, &tv, live, bits, cfg)?;
                Ok((a, b, c, d))
            })
            .unwrap();
        let (wk, wv) = sort_pairs_cpu(&keys[..live], &vals[..live], bits);
        let what = format!("cap {cap} count {count} bits {bits} {cfg:?}");
        let got_k = ctx.download_u32(&ck).unwrap();
        let got_v = ctx.download_u32(&cv).unwrap();
        same(&got_k[..live], &wk, &format!("keys {what}"));
        same(&got_v[..live], &wv, &format!("values {what}"));
        if live > 0 {
            same(
                &got_k[..live],
                &ctx.download_u32(&dk).unwrap()[..live],
                "vs sort_pairs keys",
            );
            same(
                &got_v[..live],
                &ctx.download_u32(&dv).unwrap()[..live],
                "vs sort_pairs values",
            );
        }
    }
}

#[test]
fn render_gpu_turntable_grows_capacity_log_times_one_submission_per_frame() {
    // A 36-view turntable that zooms in (the intersection total grows about 4× over the run, and varies with the
    // azimuth), from a capacity forced down to the minimum: frames that fit are 1 submission, 1 readback and no
    // buffer; a frame that overflows is detected from its own readback and rendered again after one geometric
    // growth, so buffers are created O(log) times; the pool's memory stays under twice the final capacity's; every
    // image matches the CPU reference, retried frames included. Pool poisoning is on.
    use tg_gpu::render::gpu::{grown_capacity, MIN_CAPACITY};
    let ctx = test_context();
    let g = Gaussians::read_ply(
        "tests/data/render/tgs_subset4096.ply",
        ShLayout::CoefficientMajor,
    )
    .unwrap();
    let scene = GpuScene::upload(&ctx, &g).unwrap();
    scene
        .capacity
        .store(MIN_CAPACITY, std::sync::atomic::Ordering::Relaxed);
    let opts = RenderOptions {
        background: [0.2, 0.3, 0.1],
    };
    let views: Vec<Camera> = (0..36)
        .map(|k| {
            let o = Orbit {
                azimuth_deg: 10.0 * k as f32,
                elevation_deg: 15.0,
                distance: 3.2 - 1.8 * k as f32 / 35.0,
                ..Orbit::default()
            };
            Camera::orbit(96, 80, &o).unwrap()
        })
        .collect();
    let mut first_frame_buffers = 0;
    let mut growths = 0u32;
    let mut max_total = 0u32;
    let mut totals = Vec::new();
    let bytes0 = ctx.pool_bytes();
    let start = ctx.counts();
    for (k, c) in views.iter().enumerate() {
        let before = ctx.counts();
        let (got, stats, _) = render_gpu_ex(&ctx, &scene, c, &opts, false).unwrap();
        let d = ctx.counts() - before;
        let want = render_cpu(&g, c, &opts).unwrap();
        let p = psnr(&got, &want);
        assert!(p >= 45.0, "view {k}: PSNR {p:.2} dB < 45");
        let dd = common::rel_l2(&got.depth, &want.depth);
        assert!(dd < 1e-2, "view {k}: depth rel-L2 {dd}");
        assert!(stats.intersections <= stats.capacity);
        let r = stats.retries as usize;
        assert!(r <= 1, "view {k}: {r} retries");
        assert_eq!(
            (d.submissions, d.readbacks),
            (1 + r, 1 + r),
            "view {k}: submissions/readbacks ({} retries)",
            r
        );
        if k == 0 {
            first_frame_buffers = d.buffers;
        } else if r == 0 {
            assert_eq!(
                d.buffers, 0,
                "view {k} fits its capacity but created buffers"
            );
        }
        growths += stats.retries;
        max_total = max_total.max(stats.intersections);
        totals.push(stats.intersections);
    }
    let run = ctx.counts() - start;
    let cap = scene.capacity.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "turntable: totals {}..{max_total}, {growths} growths to {cap}, {} buffers ({first_frame_buffers} on the \
         first frame), {} pool bytes",
        totals.iter().min().unwrap(),
        run.buffers,
        ctx.pool_bytes() - bytes0
    );
    // The camera really changed the count, past the forced minimum: the test exercises growth.
    assert!(max_total > 2 * totals.iter().min().unwrap() && max_total > MIN_CAPACITY);
    assert!(growths >= 1);
    // Growth is geometric: at most one per doubling from the minimum, and the capacity stays under twice the need.
    let doublings = 32 - (max_total.div_ceil(MIN_CAPACITY)).leading_zeros();
    assert!(
        growths <= doublings,
        "{growths} growths for {doublings} doublings"
    );
    assert_eq!(cap, grown_capacity(max_total));
    // Buffers: the first frame's set, then only what each growth adds (at most the first frame's count again).
    assert!(
        run.buffers <= first_frame_buffers * (1 + growths as usize),
        "{} buffers over the run",
        run.buffers
    );
    // Memory: every intersection-sized buffer (2 lists, 4 sort buffers, the histogram and its scan, a few words a
    // slot at most) over all capacities, a geometric series under twice the last, plus the frame-sized rest.
    let per_slot = 4 * 8;
    let frame_sized = 4 * (96 * 80 * 6 + 4096 * 40) as u64;
    let held = ctx.pool_bytes() - bytes0;
    assert!(
        held <= 2 * per_slot * cap as u64 + 4 * frame_sized,
        "the pool holds {held} bytes"
    );
    // A second lap: every frame 1 submission, 1 readback, no buffer.
    let before = ctx.counts();
    for c in &views {
        let (_, stats, _) = render_gpu_ex(&ctx, &scene, c, &opts, false).unwrap();
        assert_eq!(stats.retries, 0);
    }
    let d = ctx.counts() - before;
    assert_eq!(
        (d.submissions, d.readbacks, d.buffers),
        (36, 36, 0),
        "second lap"
    );
    assert_eq!(ctx.pool_bytes() - bytes0, held);
}
