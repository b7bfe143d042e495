//! `tg-gpu bench`, all of it: the shared table and timing helpers and `bench kernels` here, and one module per
//! bench — `grasp` (Contact-GraspNet), `tgs` (reconstruction blocks and the whole forward), `pipeline` (image →
//! grasps frames), `render` (the splatter).
//!
//! `tg-gpu bench kernels`: every core kernel at a few sizes, median wall-clock milliseconds of N runs (submit +
//! wait), GFLOP/s or GB/s, and the CPU reference's time on the same inputs in the same run.

pub mod grasp;
pub mod pipeline;
pub mod render;
pub mod seeded;
pub mod tgs;

use std::time::Instant;

use tg_gpu::gpu::Context;
use tg_gpu::ops::elementwise;
use tg_gpu::ops::matmul::{matmul_cpu, matmul_into, Act, MatmulKernel, MatmulTiles};
use tg_gpu::rng::Rng;
use tg_gpu::Result;

/// The seeded full-size checkpoint written as two files in a private directory under the temp dir
/// (`outputs::ScratchDir`), deleted when the bench is done rather than cached: regenerating takes seconds, and a
/// cache would keep 1.4 GB in the user's home for a bench. Removed with everything in it when dropped (on success
/// or error), by the signal thread on SIGINT/SIGTERM, and, after a SIGKILL, by the next bench (the files are
/// mapped while the weights load; removing a mapped file is safe on unix).
pub struct SeededFiles {
    /// Held for its `Drop`, which removes the files.
    #[allow(dead_code)]
    pub dir: tg_gpu::outputs::ScratchDir,
    pub tgs: std::path::PathBuf,
    pub dinov2: std::path::PathBuf,
}

impl SeededFiles {
    /// Write the seeded checkpoint (seed 7, the one every bench uses) under `<temp>/.<tag>-<pid>.tg-gpu-staging`.
    pub fn write(tag: &str) -> Result<SeededFiles> {
        let dir = tg_gpu::outputs::ScratchDir::create(&std::env::temp_dir(), tag)?;
        let files = SeededFiles {
            tgs: dir.path().join("tgs.safetensors"),
            dinov2: dir.path().join("dinov2.safetensors"),
            dir,
        };
        let (tgs, dino) = crate::bench::seeded::seeded_checkpoint(7)?;
        tg_gpu::outputs::write_atomic(&files.tgs, &tgs)?;
        tg_gpu::outputs::write_atomic(&files.dinov2, &dino)?;
        Ok(files)
    }
}

/// One row of a bench table.
pub struct Row {
    pub kernel: String,
    pub size: String,
    pub gpu_ms: f64,
    pub work: f64,
    /// "GFLOP/s" or "GB/s"
    pub unit: &'static str,
    pub cpu_ms: Option<f64>,
}

impl Row {
    pub fn rate(&self, ms: f64) -> f64 {
        self.work / (ms * 1e-3) / 1e9
    }
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    v[v.len() / 2]
}

/// `--reps` must be at least 1 (a median of nothing is NaN).
pub fn check_reps(reps: usize) -> Result<()> {
    if reps == 0 {
        return Err(tg_gpu::Error::input(
            "--reps 0: need at least one timed run",
        ));
    }
    Ok(())
}

/// Host memory the system reports as available (`MemAvailable`), bytes; `None` where unknown.
pub fn host_available_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = s.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Refuse a matmul bench that cannot fit before allocating anything: every operand within the adapter's buffer
/// limits, and the host copies (inputs, plus the CPU reference's output with `cpu`) within available memory.
pub fn check_matmul_size(ctx: &Context, m: usize, n: usize, k: usize, cpu: bool) -> Result<()> {
    let e =
        |msg: String| tg_gpu::Error::input(format!("bench matmul --m {m} --n {n} --k {k}: {msg}"));
    if m == 0 || n == 0 || k == 0 {
        return Err(e("sizes must be at least 1".into()));
    }
    let bytes = |a: usize, b: usize| a.checked_mul(b).and_then(|x| x.checked_mul(4));
    let lim = ctx.limits.max_storage_buffer_binding_size;
    let lim = lim.min(ctx.limits.max_buffer_size);
    let mut host = 0u64;
    for (what, r, c) in [("X (m×k)", m, k), ("W (n×k)", n, k), ("Y (m×n)", m, n)] {
        let b = bytes(r, c).ok_or_else(|| e(format!("{what} overflows")))? as u64;
        if b > lim {
            return Err(e(format!(
                "{what} needs {:.2} GB, the adapter binds at most {:.2} GB per buffer",
                b as f64 / 1e9,
                lim as f64 / 1e9
            )));
        }
        if what != "Y (m×n)" || cpu {
            host += b;
        }
    }
    if let Some(avail) = host_available_bytes() {
        if host > avail / 2 {
            return Err(e(format!(
                "needs {:.2} GB of host memory, {:.2} GB available",
                host as f64 / 1e9,
                avail as f64 / 1e9
            )));
        }
    }
    Ok(())
}

/// Median milliseconds of `reps` calls of `f` (after one warm-up call).
pub fn time_ms(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut t = Vec::with_capacity(reps);
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(t))
}

pub fn print_table(ctx: &Context, title: &str, rows: &[Row]) {
    println!("# {title}");
    println!("# adapter: {}", ctx.describe());
    // Columns as wide as their longest entry, so long kernel names keep the table aligned.
    let kw = rows
        .iter()
        .map(|r| r.kernel.len())
        .max()
        .unwrap_or(0)
        .max(6);
    let sw = rows.iter().map(|r| r.size.len()).max().unwrap_or(0).max(4);
    println!(
        "{:<kw$}  {:<sw$} {:>10} {:>15} {:>12} {:>15}",
        "kernel", "size", "gpu ms", "gpu rate", "cpu ms", "cpu rate"
    );
    for r in rows {
        let (cms, crate_) = match r.cpu_ms {
            Some(c) => (format!("{c:.3}"), format!("{:.2} {}", r.rate(c), r.unit)),
            None => ("-".into(), "-".into()),
        };
        println!(
            "{:<kw$}  {:<sw$} {:>10.3} {:>15} {:>12} {:>15}",
            r.kernel,
            r.size,
            r.gpu_ms,
            format!("{:.2} {}", r.rate(r.gpu_ms), r.unit),
            cms,
            crate_
        );
    }
}

/// Bench the matmul at `m×n×k` with `kernel`; the CPU reference is timed once when `cpu` is set.
pub fn bench_matmul(
    ctx: &Context,
    m: usize,
    n: usize,
    k: usize,
    kernel: MatmulKernel,
    reps: usize,
    cpu: bool,
) -> Result<Row> {
    check_reps(reps)?;
    check_matmul_size(ctx, m, n, k, cpu)?;
    let mut rng = Rng::new(7);
    let x = rng.vec_normal(m * k, 1.0);
    let w = rng.vec_normal(n * k, 1.0);
    let xt = ctx.upload_f32(&x, &[m, k])?;
    let wt = ctx.upload_f32(&w, &[n, k])?;
    let yt = ctx.run("alloc", |st| st.alloc_f32(&[m, n]))?;
    let gpu_ms = time_ms(reps, || {
        ctx.run("bench matmul", |st| {
            matmul_into(st, &xt, &wt, None, Act::None, &yt, kernel)
        })?;
        ctx.wait()
    })?;
    let cpu_ms = if cpu {
        let s = Instant::now();
        std::hint::black_box(matmul_cpu(&x, &w, None, m, n, k, Act::None));
        Some(s.elapsed().as_secs_f64() * 1e3)
    } else {
        None
    };
    Ok(Row {
        kernel: format!("matmul {}", kernel.describe()),
        size: format!("{m}x{n}x{k}"),
        gpu_ms,
        work: 2.0 * (m * n * k) as f64,
        unit: "GFLOP/s",
        cpu_ms,
    })
}

/// Add, GELU and GEGLU over `n` elements: the adapter's kernel with the CPU reference, and where that is a vec4
/// form, the scalar kernel beside it as the peer it replaced.
fn bench_elementwise(ctx: &Context, n: usize, reps: usize) -> Result<Vec<Row>> {
    use elementwise::EwKernel;
    let mut rng = Rng::new(9);
    let a = rng.vec_normal(n, 1.0);
    let b = rng.vec_normal(n, 1.0);
    let at = ctx.upload_f32(&a, &[n])?;
    let bt = ctx.upload_f32(&b, &[n])?;
    // GEGLU on rows of 2·1024 (the TGS feed-forward width is 2·4·768; any multiple of 8 fits vec4).
    let gt = at.reshape(&[n / 2048, 2048])?;
    let auto = EwKernel::auto(ctx, n.is_multiple_of(8));
    let mut kernels = vec![auto];
    if auto != EwKernel::Scalar {
        kernels.push(EwKernel::Scalar);
    }
    let add_cpu = || {
        drop(std::hint::black_box(elementwise::add_act_cpu(
            &a,
            &b,
            Act::None,
        )))
    };
    let gelu_cpu = || {
        drop(std::hint::black_box(
            a.iter().map(|&v| Act::Gelu.apply(v)).collect::<Vec<_>>(),
        ))
    };
    let geglu_cpu = || drop(std::hint::black_box(elementwise::geglu_cpu(&a, 1024)));
    let mut rows = Vec::new();
    for (i, k) in kernels.into_iter().enumerate() {
        let first = i == 0;
        let d = k.describe();
        rows.push(gpu_cpu_row(
            ctx,
            &format!("add {d}"),
            format!("{n}"),
            12.0 * n as f64,
            "GB/s",
            reps,
            |st| elementwise::add_act_with(st, &at, &bt, Act::None, k).map(drop),
            first.then_some(&add_cpu as &dyn Fn()),
        )?);
        rows.push(gpu_cpu_row(
            ctx,
            &format!("gelu {d}"),
            format!("{n}"),
            8.0 * n as f64,
            "GB/s",
            reps,
            |st| elementwise::activation_with(st, &at, Act::Gelu, k).map(drop),
            first.then_some(&gelu_cpu as &dyn Fn()),
        )?);
        rows.push(gpu_cpu_row(
            ctx,
            &format!("geglu {d}"),
            format!("{}x2048", n / 2048),
            6.0 * n as f64,
            "GB/s",
            reps,
            |st| elementwise::geglu_with(st, &gt, k).map(drop),
            first.then_some(&geglu_cpu as &dyn Fn()),
        )?);
    }
    Ok(rows)
}

/// The whole kernel bench; `quick` uses smaller sizes and fewer repetitions.
pub fn bench_kernels(ctx: &Context, quick: bool) -> Result<Vec<Row>> {
    let reps = if quick { 3 } else { 10 };
    let mut rows = Vec::new();
    let sizes: &[usize] = if quick {
        &[256, 1024]
    } else {
        &[256, 1024, 2048]
    };
    for (m, n, k) in sizes.iter().map(|&s| (s, s, s)).chain([(325, 2304, 768)]) {
        // The CPU reference is f64-accumulated and single-threaded: time it only where it takes seconds at most.
        let cpu = m * n * k <= 1 << 30;
        let auto = MatmulKernel::auto(ctx, m, n, k);
        rows.push(bench_matmul(ctx, m, n, k, auto, reps, cpu)?);
        // Where the adapter gets the blocked kernel, the tiled one runs beside it as the peer it replaced.
        if matches!(auto, MatmulKernel::Blocked(_)) {
            let tiled = MatmulKernel::Tiled(MatmulTiles::default());
            rows.push(bench_matmul(ctx, m, n, k, tiled, reps, false)?);
        }
    }
    rows.extend(bench_elementwise(
        ctx,
        if quick { 1 << 20 } else { 1 << 24 },
        reps,
    )?);
    rows.extend(bench_transformer_kernels(ctx, quick, reps)?);
    Ok(rows)
}

/// Time `f` on the GPU (median of `reps`, submit + wait) and `cpu` once; one bench row.
#[allow(clippy::too_many_arguments)]
fn gpu_cpu_row(
    ctx: &Context,
    kernel: &str,
    size: String,
    work: f64,
    unit: &'static str,
    reps: usize,
    f: impl Fn(&mut tg_gpu::gpu::Stage) -> Result<()>,
    cpu: Option<&dyn Fn()>,
) -> Result<Row> {
    let gpu_ms = time_ms(reps, || {
        ctx.run(kernel, |st| f(st))?;
        ctx.wait()
    })?;
    let cpu_ms = cpu.map(|c| {
        let s = Instant::now();
        c();
        s.elapsed().as_secs_f64() * 1e3
    });
    Ok(Row {
        kernel: kernel.into(),
        size,
        gpu_ms,
        work,
        unit,
        cpu_ms,
    })
}

/// Rows for one row-reduction op: the adapter's pick (with the CPU reference) and, where that is the subgroup
/// kernel, the tree with `tree_wg` it replaced beside it (no CPU time). `elems` elements, ≈ 8 B each.
#[allow(clippy::too_many_arguments)]
fn row_kernel_rows(
    ctx: &Context,
    name: &str,
    size: String,
    elems: usize,
    tree_wg: u32,
    reps: usize,
    f: impl Fn(&mut tg_gpu::gpu::Stage, tg_gpu::ops::layernorm::RowKernel) -> Result<()>,
    cpu: &dyn Fn(),
) -> Result<Vec<Row>> {
    use tg_gpu::ops::layernorm::RowKernel;
    let auto = RowKernel::auto(ctx, true, tree_wg);
    let mut kernels = vec![auto];
    if matches!(auto, RowKernel::Subgroup { .. }) {
        kernels.push(RowKernel::Tree { wg: tree_wg });
    }
    let mut rows = Vec::new();
    for (i, k) in kernels.into_iter().enumerate() {
        rows.push(gpu_cpu_row(
            ctx,
            &format!("{name} {}", k.describe()),
            size.clone(),
            8.0 * elems as f64,
            "GB/s",
            reps,
            |st| f(st, k),
            (i == 0).then_some(cpu),
        )?);
    }
    Ok(rows)
}

/// LayerNorm, GroupNorm, softmax, attention, convolutions and resampling at the sizes TGS runs them.
fn bench_transformer_kernels(ctx: &Context, quick: bool, reps: usize) -> Result<Vec<Row>> {
    use tg_gpu::ops::{attention, conv, layernorm, resample, softmax};
    let mut rng = Rng::new(11);
    let mut rows = Vec::new();

    // Adaptive LayerNorm over DINOv2's 325 tokens × 768 (read x, write y, ≈ 8 B per element).
    let (n, d) = (325, 768);
    let x = rng.vec_normal(n * d, 1.0);
    let w = rng.vec_normal(d, 1.0);
    let m = rng.vec_normal(2 * d, 0.1);
    let (xt, wt, mt) = (
        ctx.upload_f32(&x, &[n, d])?,
        ctx.upload_f32(&w, &[d])?,
        ctx.upload_f32(&m, &[1, 2 * d])?,
    );
    let aff = layernorm::Affine {
        weight: &wt,
        bias: &wt,
    };
    let row_wg = layernorm::row_workgroup(ctx);
    let yt = ctx.run("alloc", |st| st.alloc_f32(&[n, d]))?;
    rows.extend(row_kernel_rows(
        ctx,
        "layernorm+mod",
        format!("{n}x{d}"),
        n * d,
        row_wg,
        reps,
        |st, k| layernorm::layernorm_into_with(st, &xt, 1e-6, Some(aff), Some(&mt), &yt, k),
        &|| {
            drop(std::hint::black_box(layernorm::layernorm_cpu(
                &x,
                d,
                1e-6,
                Some((&w, &w)),
                Some(&m),
            )))
        },
    )?);
    // GroupNorm of the 2048 point tokens × 512, 32 groups.
    let (n, d) = (2048, 512);
    let x = rng.vec_normal(n * d, 1.0);
    let xt = ctx.upload_f32(&x, &[1, n, d])?;
    rows.extend(row_kernel_rows(
        ctx,
        "groupnorm/32",
        format!("{n}x{d}"),
        n * d,
        256,
        reps,
        |st, k| layernorm::groupnorm_with(st, &xt, 32, 1e-6, None, k).map(drop),
        &|| {
            drop(std::hint::black_box(layernorm::groupnorm_cpu(
                &x, n, d, 32, 1e-6, None,
            )))
        },
    )?);
    // Softmax rows of 2048.
    let (r, d) = (2048, 2048);
    let x = rng.vec_normal(r * d, 2.0);
    let xt = ctx.upload_f32(&x, &[r, d])?;
    rows.extend(row_kernel_rows(
        ctx,
        "softmax",
        format!("{r}x{d}"),
        r * d,
        row_wg,
        reps,
        |st, k| softmax::softmax_with(st, &xt, k).map(drop),
        &|| drop(std::hint::black_box(softmax::softmax_cpu(&x, d))),
    )?);
    // Attention: FLOPs = 4·Nq·Nk·d·heads (q·kᵀ and p·v).
    let hd = attention::HEAD_DIM;
    // 4096 × 4096 only on hardware: it takes about 10 s per run on lavapipe.
    let shapes: &[(usize, usize, usize)] = if quick {
        &[(325, 325, 12), (2048, 2048, 8)]
    } else if ctx.is_software() {
        &[(325, 325, 12), (2048, 325, 8), (2048, 2048, 8)]
    } else {
        &[
            (325, 325, 12),
            (2048, 325, 8),
            (2048, 2048, 8),
            (4096, 4096, 8),
        ]
    };
    for &(nq, nk, heads) in shapes {
        let wd = heads * hd;
        let q = rng.vec_normal(nq * wd, 1.0);
        let k = rng.vec_normal(nk * wd, 1.0);
        let v = rng.vec_normal(nk * wd, 1.0);
        let (qt, kt, vt) = (
            ctx.upload_f32(&q, &[nq, wd])?,
            ctx.upload_f32(&k, &[nk, wd])?,
            ctx.upload_f32(&v, &[nk, wd])?,
        );
        let ot = ctx.run("alloc", |st| st.alloc_f32(&[nq, wd]))?;
        let (qa, ka, va) = (
            attention::AttnInput::whole(&qt),
            attention::AttnInput::whole(&kt),
            attention::AttnInput::whole(&vt),
        );
        let auto = attention::AttnKernel::auto(ctx, &qa, &ka, &va);
        // Where the adapter gets the blocked kernel, the tiled one runs beside it as the peer it replaced.
        let mut kernels = vec![auto];
        if matches!(auto, attention::AttnKernel::Blocked(_)) {
            kernels.push(attention::AttnTiles::default().into());
        }
        // The f64 CPU reference runs at well under 1 GFLOP/s: time it up to 2048 × 2048 × 8 (≈ 4.3 GFLOP), once.
        let cpu_fn = || {
            drop(std::hint::black_box(attention::attention_cpu(
                &q, &k, &v, nq, nk, heads, 0.125,
            )))
        };
        for (i, kern) in kernels.into_iter().enumerate() {
            let cpu: Option<&dyn Fn()> = if i == 0 && nq * nk <= 2048 * 2048 {
                Some(&cpu_fn)
            } else {
                None
            };
            rows.push(gpu_cpu_row(
                ctx,
                &format!("attention {}", kern.describe()),
                format!("{nq}x{nk}x{heads}x{hd}"),
                4.0 * (nq * nk * hd * heads) as f64,
                "GFLOP/s",
                reps,
                |st| attention::attention_into(st, qa, ka, va, heads, 0.125, &ot, kern),
                cpu,
            )?);
        }
    }
    // Patch embedding: 3×252×252 → 324 tokens × 768 (14×14 stride 14), FLOPs of the matmul.
    let (c, h, o, k) = (3, 252, 768, 14);
    let x = rng.vec_normal(c * h * h, 1.0);
    let w = rng.vec_normal(o * c * k * k, 0.05);
    let b = rng.vec_normal(o, 0.1);
    let (xt, wt, bt) = (
        ctx.upload_f32(&x, &[1, c, h, h])?,
        ctx.upload_f32(&w, &[o, c, k, k])?,
        ctx.upload_f32(&b, &[o])?,
    );
    let p = (h / k) * (h / k);
    rows.push(gpu_cpu_row(
        ctx,
        "conv2d patch14",
        format!("{c}x{h}x{h}->{o}"),
        2.0 * (p * o * c * k * k) as f64,
        "GFLOP/s",
        reps,
        |st| conv::conv2d(st, &xt, &wt, Some(&bt), k, 0).map(drop),
        Some(&|| {
            drop(std::hint::black_box(conv::conv2d_cpu(
                &x,
                1,
                c,
                h,
                h,
                &w,
                o,
                k,
                k,
                Some(&b),
                k,
                0,
            )))
        }),
    )?);
    // ConvTranspose2d k = s = 2: 3 planes × 512 × 32×32 → 80 × 64×64 (spec §8).
    let (bn, cin, hh, cout) = (3, 512, 32, 80);
    let x = rng.vec_normal(bn * cin * hh * hh, 1.0);
    let w = rng.vec_normal(cin * cout * 4, 0.05);
    let (xt, wt) = (
        ctx.upload_f32(&x, &[bn, cin, hh, hh])?,
        ctx.upload_f32(&w, &[cin, cout, 2, 2])?,
    );
    rows.push(gpu_cpu_row(
        ctx,
        "conv_transpose2d k2s2",
        format!("{bn}x{cin}x{hh}x{hh}->{cout}"),
        2.0 * (bn * cout * 4 * hh * hh * cin) as f64,
        "GFLOP/s",
        reps,
        |st| conv::conv_transpose2d(st, &xt, conv::Layout::Nchw, hh, hh, &wt, None, 2, 0).map(drop),
        Some(&|| {
            drop(std::hint::black_box(conv::conv_transpose2d_cpu(
                &x, bn, cin, hh, hh, &w, cout, 2, 2, None, 2, 0,
            )))
        }),
    )?);
    // Resampling: the position-embedding bicubic (768 × 37×37 → 18×18 by scale factor) and a bilinear upsampling
    // of 256 × 18×18 patch features to 252×252 (bytes written dominate; 768 channels at 252² exceed lavapipe's
    // 128 MiB binding limit).
    let f = 18.1 / 37.0;
    let cases = [
        (
            "bicubic (factor)",
            768,
            37,
            resample::Size::Factor(f, f),
            (18, 18),
            resample::Filter::Bicubic,
        ),
        (
            "bilinear",
            256,
            18,
            resample::Size::To(252, 252),
            (252, 252),
            resample::Filter::Bilinear,
        ),
    ];
    for (name, planes, hw, size, (ho, wo), filter) in cases {
        let x = rng.vec_normal(planes * hw * hw, 1.0);
        let xt = ctx.upload_f32(&x, &[planes, hw, hw])?;
        let cpu = || {
            drop(std::hint::black_box(resample::resample_cpu(
                &x, hw, hw, size, filter,
            )))
        };
        // The adapter's pick, and the other form beside it as a peer.
        let auto = resample::ResampleKernel::auto(ctx, filter);
        let peer = match auto {
            resample::ResampleKernel::PerElement => resample::ResampleKernel::Rows { rows: 16 },
            resample::ResampleKernel::Rows { .. } => resample::ResampleKernel::PerElement,
        };
        for (i, k) in [auto, peer].into_iter().enumerate() {
            rows.push(gpu_cpu_row(
                ctx,
                &format!("{name} {}", k.describe()),
                format!("{planes}x{hw}x{hw}->{ho}x{wo}"),
                4.0 * (planes * (hw * hw + ho * wo)) as f64,
                "GB/s",
                reps,
                |st| {
                    resample::resample_with(
                        st,
                        &xt,
                        resample::ImageLayout::Planes,
                        hw,
                        hw,
                        size,
                        filter,
                        k,
                    )
                    .map(drop)
                },
                (i == 0).then_some(&cpu as &dyn Fn()),
            )?);
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod seeded_files_tests {
    /// The benches' seeded checkpoint leaves nothing in the temp dir once dropped.
    #[test]
    fn seeded_files_are_removed_when_dropped() {
        let f = super::SeededFiles::write("tg-gpu-test-seeded-files").unwrap();
        let dir = f.dir.path().to_path_buf();
        assert!(f.tgs.is_file() && f.dinov2.is_file());
        assert!(std::fs::metadata(&f.tgs).unwrap().len() > 100 << 20);
        drop(f);
        assert!(!dir.exists(), "{} was left behind", dir.display());
    }
}
