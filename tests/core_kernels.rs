//! GPU vs CPU reference for the core kernels (matmul with every activation, elementwise, GEGLU), plus the engine
//! properties: poisoned outputs, 2-D dispatch past 65535 workgroups, zero allocations in a repeated run, and
//! validation errors returned (not panics).
//!
//! Tolerance: relative L2 ≤ 1e-5 for sums of ≤ a few hundred f32 products (f32 accumulation error grows like
//! √k·ε ≈ 1e-6 at k = 300; the CPU side accumulates in f64), 2e-6 for elementwise ops (erf fit error 1.2e-7).

mod common;

use common::{rel_l2, test_context, Rng};
use tg_gpu::gpu::{DType, Tensor};
use tg_gpu::ops::elementwise::{self, EwKernel};
use tg_gpu::ops::matmul::{
    matmul, matmul_add, matmul_add_cpu, matmul_cpu, matmul_epilogue_into, matmul_into, Act,
    Epilogue, MatmulBlock, MatmulKernel, MatmulTiles,
};

/// The elementwise shader declared with a `Shader` type parameter (`[u32; 4]`) other than the struct its
/// `ShaderSpec` describes (of the same 16 bytes): `Context::kernel` must refuse to build it.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct OtherParams {
    n: u32,
    act: u32,
    bmod: u32,
    h: u32,
}

static MISLABELLED: tg_gpu::gpu::Shader<[u32; 4]> =
    tg_gpu::gpu::Shader::new(tg_gpu::gpu::ShaderSpec {
        name: "elementwise",
        source: include_str!("../shaders/elementwise.wgsl"),
        consts: &[("WG", 256)],
        floats: &[],
        params: tg_gpu::params_layout!(OtherParams { n, act, bmod, h }),
    });

/// Every matmul kernel explicitly for an m×n×k product: the tiled one, and where k and n are multiples of 4 the
/// blocked one with its fitted block and an odd 3×12 block.
fn matmul_kernels(m: usize, n: usize, k: usize) -> Vec<MatmulKernel> {
    let mut kernels = vec![MatmulKernel::Tiled(MatmulTiles::default())];
    if k.is_multiple_of(4) && n.is_multiple_of(4) {
        kernels.push(MatmulBlock::fit(m, n).into());
        let odd = MatmulBlock {
            rm: 3,
            rn: 12,
            lc: 2,
        };
        kernels.push(odd.into());
    }
    kernels
}

#[test]
fn matmul_matches_cpu_on_odd_sizes_and_all_activations() {
    // Each size runs through `matmul` (the adapter's own choice) and through both kernels explicitly; the
    // blocked kernel needs k and n multiples of 4 and gets its fitted block and an odd 3×12 block.
    let ctx = test_context();
    let mut rng = Rng::fresh("matmul");
    let sizes = [
        (1, 1, 1),
        (1, 4, 4),
        (37, 53, 29),
        (37, 52, 28),
        (65, 130, 68),
        (128, 96, 300),
    ];
    for (i, &(m, n, k)) in sizes.iter().enumerate() {
        let act = [Act::None, Act::Gelu, Act::Silu, Act::Relu][i % 4];
        let kernels: Vec<Option<MatmulKernel>> = std::iter::once(None)
            .chain(matmul_kernels(m, n, k).into_iter().map(Some))
            .collect();
        for bias in [true, false] {
            let x = rng.vec_normal(m * k, 1.0);
            let w = rng.vec_normal(n * k, 0.3);
            let b = rng.vec_normal(n, 0.5);
            let xt = ctx.upload_f32(&x, &[m, k]).unwrap();
            let wt = ctx.upload_f32(&w, &[n, k]).unwrap();
            let bt = ctx.upload_f32(&b, &[n]).unwrap();
            let want = matmul_cpu(&x, &w, bias.then_some(&b[..]), m, n, k, act);
            for kernel in &kernels {
                let y = ctx
                    .run("matmul", |st| match kernel {
                        None => matmul(st, &xt, &wt, bias.then_some(&bt), act),
                        Some(kn) => {
                            let y = st.alloc_f32(&[m, n])?;
                            matmul_into(st, &xt, &wt, bias.then_some(&bt), act, &y, *kn)?;
                            Ok(y)
                        }
                    })
                    .unwrap();
                let got = ctx.download_f32(&y).unwrap();
                let e = rel_l2(&got, &want);
                assert!(
                    e < 1e-5,
                    "{m}x{n}x{k} {act:?} bias={bias} {kernel:?}: rel L2 {e}"
                );
            }
        }
    }
}

#[test]
fn matmul_residual_epilogue_matches_cpu_and_the_separate_add() {
    // y = act(x·Wᵀ + b) + r through `matmul_add` (the adapter's pick) and every kernel explicitly, with and
    // without bias, on the sizes the plain matmul test runs. Besides the CPU reference (f64 sums, then the f32
    // add), each must give the same bits as the unfused pair it replaces in the models: the kernel's own
    // `matmul_into`, then `elementwise::add(r, y)` (one f32 add of the same rounded values).
    let ctx = test_context();
    let mut rng = Rng::fresh("matmul residual");
    let sizes = [(1, 4, 4), (37, 53, 29), (37, 52, 28), (65, 130, 68)];
    for (i, &(m, n, k)) in sizes.iter().enumerate() {
        let act = [Act::Gelu, Act::None, Act::Relu, Act::Silu][i % 4];
        let kernels = matmul_kernels(m, n, k);
        for bias in [true, false] {
            let x = rng.vec_normal(m * k, 1.0);
            let w = rng.vec_normal(n * k, 0.3);
            let b = rng.vec_normal(n, 0.5);
            let r = rng.vec_normal(m * n, 1.0);
            let xt = ctx.upload_f32(&x, &[m, k]).unwrap();
            let wt = ctx.upload_f32(&w, &[n, k]).unwrap();
            let bt = ctx.upload_f32(&b, &[n]).unwrap();
            let rt = ctx.upload_f32(&r, &[m, n]).unwrap();
            let bo = bias.then_some(&bt);
            let want = matmul_add_cpu(&x, &w, bias.then_some(&b[..]), act, &r, (m, n, k));
            let auto = ctx
                .run("matmul_add", |st| matmul_add(st, &xt, &wt, bo, act, &rt))
                .unwrap();
            let e = rel_l2(&ctx.download_f32(&auto).unwrap(), &want);
            assert!(e < 1e-5, "{m}x{n}x{k} {act:?} bias={bias} auto: rel L2 {e}");
            for kernel in &kernels {
                let (fused, pair) = ctx
                    .run("matmul residual", |st| {
                        let fused = st.alloc_f32(&[m, n])?;
                        let ep = Epilogue {
                            bias: bo,
                            act,
                            residual: Some(&rt),
                        };
                        matmul_epilogue_into(st, &xt, &wt, ep, &fused, *kernel)?;
                        let y = st.alloc_f32(&[m, n])?;
                        matmul_into(st, &xt, &wt, bo, act, &y, *kernel)?;
                        Ok((fused, elementwise::add(st, &rt, &y)?))
                    })
                    .unwrap();
                let got = ctx.download_f32(&fused).unwrap();
                let e = rel_l2(&got, &want);
                assert!(
                    e < 1e-5,
                    "{m}x{n}x{k} {act:?} bias={bias} {kernel:?}: rel L2 {e}"
                );
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                let pair = ctx.download_f32(&pair).unwrap();
                assert_eq!(
                    bits(&got),
                    bits(&pair),
                    "{m}x{n}x{k} {kernel:?}: fused ≠ matmul + add"
                );
            }
        }
    }
}

#[test]
fn matmul_residual_refuses_a_wrong_shape_or_the_output_itself() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.0; 8], &[2, 4]).unwrap();
    let w = ctx.upload_f32(&[1.0; 8], &[2, 4]).unwrap();
    let short = ctx.upload_f32(&[1.0; 3], &[3]).unwrap();
    let e = ctx
        .run("residual shape", |st| {
            matmul_add(st, &x, &w, None, Act::None, &short)
        })
        .unwrap_err();
    assert!(e.to_string().contains("residual"), "{e}");
    let e = ctx
        .run("residual alias", |st| {
            let y = st.alloc_f32(&[2, 2])?;
            let ep = Epilogue {
                residual: Some(&y),
                ..Epilogue::default()
            };
            matmul_epilogue_into(st, &x, &w, ep, &y, MatmulTiles::default())
        })
        .unwrap_err();
    assert!(e.to_string().contains("share a buffer"), "{e}");
}

#[test]
fn matmul_blocked_refuses_what_it_cannot_run() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.0; 6], &[2, 3]).unwrap();
    let w = ctx.upload_f32(&[1.0; 6], &[2, 3]).unwrap();
    let e = ctx
        .run("blocked k=3", |st| {
            let y = st.alloc_f32(&[2, 2])?;
            matmul_into(st, &x, &w, None, Act::None, &y, MatmulBlock::new(4, 4))
        })
        .unwrap_err();
    assert!(e.to_string().contains("multiples of 4"), "{e}");
    let x = ctx.upload_f32(&[1.0; 8], &[2, 4]).unwrap();
    let w = ctx.upload_f32(&[1.0; 8], &[2, 4]).unwrap();
    for block in [
        MatmulBlock::new(0, 4),
        MatmulBlock::new(32, 16),
        MatmulBlock::new(4, 6),
        MatmulBlock {
            rm: 2,
            rn: 2,
            lc: 3,
        },
    ] {
        let e = ctx
            .run("blocked block", |st| {
                let y = st.alloc_f32(&[2, 2])?;
                matmul_into(st, &x, &w, None, Act::None, &y, block)
            })
            .unwrap_err();
        assert!(e.to_string().contains("register block"), "{e}");
    }
    // `auto` never hands the blocked kernel a k or n it cannot take.
    for (m, n, k) in [(2, 4, 3), (2, 3, 4)] {
        assert!(matches!(
            MatmulKernel::auto(&ctx, m, n, k),
            MatmulKernel::Tiled(_)
        ));
    }
}

#[test]
fn matmul_other_tile_shapes_agree() {
    let ctx = test_context();
    let mut rng = Rng::fresh("matmul tiles");
    let (m, n, k) = (45, 70, 33);
    let x = rng.vec_normal(m * k, 1.0);
    let w = rng.vec_normal(n * k, 1.0);
    let xt = ctx.upload_f32(&x, &[m, k]).unwrap();
    let wt = ctx.upload_f32(&w, &[n, k]).unwrap();
    let want = matmul_cpu(&x, &w, None, m, n, k, Act::None);
    for tiles in [
        MatmulTiles {
            bm: 32,
            bn: 32,
            bk: 8,
            tm: 2,
            tn: 2,
        },
        MatmulTiles {
            bm: 16,
            bn: 64,
            bk: 32,
            tm: 1,
            tn: 4,
        },
        MatmulTiles {
            bm: 128,
            bn: 64,
            bk: 8,
            tm: 8,
            tn: 4,
        },
    ] {
        let y = ctx
            .run("matmul tiles", |st| {
                let y = st.alloc_f32(&[m, n])?;
                matmul_into(st, &xt, &wt, None, Act::None, &y, tiles)?;
                Ok(y)
            })
            .unwrap();
        let e = rel_l2(&ctx.download_f32(&y).unwrap(), &want);
        assert!(e < 1e-5, "{tiles:?}: {e}");
    }
}

#[test]
fn matmul_row_tiles_past_65535_use_the_z_dimension() {
    // One row per row tile (tiled BM = 1, blocked RM = 1): 70 000 rows need 65535 × 2 row groups.
    let ctx = test_context();
    let mut rng = Rng::fresh("matmul 2d");
    let tiled = MatmulTiles {
        bm: 1,
        bn: 4,
        bk: 4,
        tm: 1,
        tn: 1,
    };
    let blocked = MatmulBlock::new(1, 4);
    for (k, n, kernel) in [(3, 5, MatmulKernel::from(tiled)), (8, 4, blocked.into())] {
        let m = 70_000;
        let x = rng.vec_normal(m * k, 1.0);
        let w = rng.vec_normal(n * k, 1.0);
        let b = rng.vec_normal(n, 1.0);
        let xt = ctx.upload_f32(&x, &[m, k]).unwrap();
        let wt = ctx.upload_f32(&w, &[n, k]).unwrap();
        let bt = ctx.upload_f32(&b, &[n]).unwrap();
        let y = ctx
            .run("matmul z", |st| {
                let y = st.alloc_f32(&[m, n])?;
                matmul_into(st, &xt, &wt, Some(&bt), Act::Relu, &y, kernel)?;
                Ok(y)
            })
            .unwrap();
        let got = ctx.download_f32(&y).unwrap();
        let want = matmul_cpu(&x, &w, Some(&b), m, n, k, Act::Relu);
        let e = rel_l2(&got, &want);
        assert!(e < 1e-5, "{kernel:?}: rel L2 {e}");
    }
}

/// The kernels to compare on sizes that fit vec4 (`fits`), else the scalar one alone: the adapter's pick and
/// both forms explicitly, so lavapipe runs the fast and the fallback path alike.
fn ew_kernels(ctx: &tg_gpu::gpu::Context, fits: bool) -> Vec<EwKernel> {
    let mut k = vec![EwKernel::auto(ctx, fits), EwKernel::Scalar];
    if fits {
        k.extend([
            EwKernel::Vec4 { per_invocation: 1 },
            EwKernel::Vec4 { per_invocation: 4 },
        ]);
    }
    k
}

#[test]
fn elementwise_ops_match_cpu() {
    let ctx = test_context();
    let mut rng = Rng::fresh("elementwise");
    // 33×70: no size a multiple of 4 (scalar only; the vec4 kernel must refuse). 37×72: every size fits vec4,
    // GEGLU's half-width 36 too, and the 666 vec4 end mid-workgroup.
    for &(r, c) in &[(33, 70), (37, 72)] {
        let fits = c % 8 == 0;
        let a = rng.vec_normal(r * c, 2.0);
        let b = rng.vec_normal(r * c, 2.0);
        let row = rng.vec_normal(c, 2.0);
        let at = ctx.upload_f32(&a, &[r, c]).unwrap();
        let bt = ctx.upload_f32(&b, &[r, c]).unwrap();
        let rowt = ctx.upload_f32(&row, &[c]).unwrap();
        let geglu_want = elementwise::geglu_cpu(&a, c / 2);
        for kern in ew_kernels(&ctx, fits) {
            for act in [Act::None, Act::Gelu, Act::Silu, Act::Relu] {
                let (y1, y2, y3) = ctx
                    .run("ew", |st| {
                        Ok((
                            elementwise::activation_with(st, &at, act, kern)?,
                            elementwise::add_act_with(st, &at, &bt, act, kern)?,
                            elementwise::add_act_with(st, &at, &rowt, act, kern)?,
                        ))
                    })
                    .unwrap();
                let want1: Vec<f32> = a.iter().map(|&v| act.apply(v)).collect();
                let want2 = elementwise::add_act_cpu(&a, &b, act);
                let want3 = elementwise::add_act_cpu(&a, &row, act);
                for (got, want, what) in [
                    (y1, want1, "act"),
                    (y2, want2, "add"),
                    (y3, want3, "add row"),
                ] {
                    let e = rel_l2(&ctx.download_f32(&got).unwrap(), &want);
                    assert!(e < 2e-6, "{r}×{c} {kern:?} {act:?} {what}: rel L2 {e}");
                }
            }
            let g = ctx
                .run("geglu", |st| elementwise::geglu_with(st, &at, kern))
                .unwrap();
            assert_eq!(g.shape, vec![r, c / 2]);
            let e = rel_l2(&ctx.download_f32(&g).unwrap(), &geglu_want);
            assert!(e < 2e-6, "{r}×{c} {kern:?} geglu: rel L2 {e}");
        }
        if !fits {
            let v4 = EwKernel::Vec4 { per_invocation: 4 };
            assert!(ctx
                .run("ew", |st| elementwise::activation_with(
                    st,
                    &at,
                    Act::Relu,
                    v4
                ))
                .is_err());
            assert!(ctx
                .run("ew", |st| elementwise::add_act_with(
                    st,
                    &at,
                    &rowt,
                    Act::None,
                    v4
                ))
                .is_err());
            assert!(ctx
                .run("ew", |st| elementwise::geglu_with(st, &at, v4))
                .is_err());
        }
    }
}

#[test]
fn elementwise_dispatch_past_65535_workgroups() {
    // Scalar: 65535 × 256 + 1000 elements need a second row of workgroups; vec4 one per invocation (64-wide
    // workgroups): 65535 × 64 + 1000 vec4 do too.
    let ctx = test_context();
    let mut rng = Rng::fresh("ew 2d");
    for (kern, n) in [
        (EwKernel::Scalar, 65_535 * 256 + 1000),
        (
            EwKernel::Vec4 { per_invocation: 1 },
            4 * (65_535 * 64 + 1000),
        ),
    ] {
        let a: Vec<f32> = (0..n).map(|_| rng.range(-3.0, 3.0)).collect();
        let at = ctx.upload_f32(&a, &[n]).unwrap();
        let y = ctx
            .run("relu big", |st| {
                elementwise::activation_with(st, &at, Act::Relu, kern)
            })
            .unwrap();
        let got = ctx.download_f32(&y).unwrap();
        for i in (0..n).step_by(997).chain(n - 1000..n) {
            assert_eq!(got[i], a[i].max(0.0), "{kern:?} element {i}");
        }
    }
}

#[test]
fn repeated_stage_allocates_nothing() {
    let ctx = test_context();
    let mut rng = Rng::fresh("pool");
    let x = ctx
        .upload_f32(&rng.vec_normal(64 * 32, 1.0), &[64, 32])
        .unwrap();
    let w = ctx
        .upload_f32(&rng.vec_normal(48 * 32, 1.0), &[48, 32])
        .unwrap();
    let run = || -> Vec<f32> {
        let y = ctx
            .run("pool", |st| {
                let h = matmul(st, &x, &w, None, Act::Gelu)?;
                let h2 = elementwise::add(st, &h, &h)?;
                elementwise::activation(st, &h2, Act::Silu)
            })
            .unwrap();
        ctx.download_f32(&y).unwrap()
    };
    let first = run();
    let after_first = ctx.pool_allocations();
    for _ in 0..3 {
        assert_eq!(run(), first, "same input, same bytes");
    }
    assert_eq!(
        ctx.pool_allocations(),
        after_first,
        "a repeated run created new buffers"
    );
}

#[test]
fn shape_and_binding_errors_are_errors_not_panics() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.0; 6], &[2, 3]).unwrap();
    let w = ctx.upload_f32(&[1.0; 8], &[2, 4]).unwrap();
    let e = ctx
        .run("bad matmul", |st| matmul(st, &x, &w, None, Act::None))
        .unwrap_err();
    assert!(e.to_string().contains("matmul"), "{e}");
    // Wrong number of buffers for a kernel.
    let k = ctx
        .kernel(&elementwise::ELEMENTWISE, "unary", &[("WG", 256)])
        .unwrap();
    let e = ctx
        .run("bad bind", |st| {
            st.dispatch(&k, &bytemuck::Zeroable::zeroed(), &[&x], [1, 1, 1])
        })
        .unwrap_err();
    assert!(e.to_string().contains("elementwise::unary"), "{e}");
    // Params of another type do not compile (`Stage::dispatch` takes the kernel's own `P`); a Shader whose
    // ShaderSpec describes another struct, even one of the same size, is refused when its pipeline is built.
    assert!(ctx.kernel(&MISLABELLED, "unary", &[]).is_err());
    // A tensor over the binding limit is refused before it reaches wgpu.
    let huge = ctx.limits.max_storage_buffer_binding_size as usize / 4 + 1;
    let e = ctx
        .run("huge", |st| {
            st.alloc(&[huge], DType::F32).map(|_: Tensor| ())
        })
        .unwrap_err();
    assert!(e.to_string().contains("binding limit"), "{e}");
    // Unknown entry point.
    assert!(ctx.kernel(&elementwise::ELEMENTWISE, "nope", &[]).is_err());
}

#[test]
fn poison_is_visible_when_a_kernel_skips_work() {
    // A dispatch of zero workgroups writes nothing: the poisoned output must read back as NaN.
    let ctx = test_context();
    let y = ctx.run("poison", |st| st.alloc_f32(&[16])).unwrap();
    assert!(ctx.download_f32(&y).unwrap().iter().all(|v| v.is_nan()));
}

#[test]
fn profiled_stage_reports_every_dispatch() {
    let ctx = test_context();
    let x = ctx.upload_f32(&[1.5; 300], &[300]).unwrap();
    let mut allocations = Vec::new();
    for _ in 0..2 {
        let mut st = ctx.stage_profiled("profiled", 8);
        let a = elementwise::gelu(&mut st, &x).unwrap();
        let _b = elementwise::add(&mut st, &a, &x).unwrap();
        let times = st.submit_profiled().unwrap();
        if ctx.has_timestamps() {
            assert_eq!(times.len(), 2);
            // 300 elements fit vec4: the adapter's pick is `elementwise_blocked` (any adapter), `elementwise` if not.
            assert_eq!(times[0].0, "elementwise_blocked::unary");
            assert!(
                times.iter().all(|(_, ms)| ms.is_finite() && *ms >= 0.0),
                "{times:?}"
            );
        } else {
            assert!(times.is_empty());
        }
        allocations.push(ctx.pool_allocations());
    }
    // The query set and the resolve buffer are pooled: a second profiled stage creates no buffer.
    assert_eq!(allocations[0], allocations[1]);
}

#[test]
fn adapter_choice_errors_are_clear() {
    use tg_gpu::gpu::{AdapterChoice, Context};
    assert!("bogus"
        .parse::<AdapterChoice>()
        .unwrap_err()
        .to_string()
        .contains("auto, hardware or software"));
    // Whatever this machine has, asking for a kind it lacks is an error naming what was found, never a panic.
    for choice in [AdapterChoice::Hardware, AdapterChoice::Software] {
        match Context::new(choice) {
            Ok(ctx) => assert_eq!(ctx.is_software(), choice == AdapterChoice::Software),
            Err(e) => assert!(e.to_string().contains("found"), "{e}"),
        }
    }
}
