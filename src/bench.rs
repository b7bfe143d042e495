//! `tg-gpu bench kernels`: every core kernel at a few sizes, median wall-clock milliseconds of N runs (submit +
//! wait), GFLOP/s or GB/s, and the CPU reference's time on the same inputs in the same run.

use std::time::Instant;

use crate::gpu::Context;
use crate::ops::elementwise;
use crate::ops::matmul::{matmul_cpu, matmul_into, Act, MatmulTiles};
use crate::testutil::Rng;
use crate::Result;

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
    println!(
        "{:<22} {:<26} {:>10} {:>12} {:>12} {:>12}",
        "kernel", "size", "gpu ms", "gpu rate", "cpu ms", "cpu rate"
    );
    for r in rows {
        let (cms, crate_) = match r.cpu_ms {
            Some(c) => (format!("{c:.3}"), format!("{:.2} {}", r.rate(c), r.unit)),
            None => ("-".into(), "-".into()),
        };
        println!(
            "{:<22} {:<26} {:>10.3} {:>12} {:>12} {:>12}",
            r.kernel,
            r.size,
            r.gpu_ms,
            format!("{:.2} {}", r.rate(r.gpu_ms), r.unit),
            cms,
            crate_
        );
    }
}

/// Bench the matmul at `m×n×k` with tiles `tiles`; the CPU reference is timed once when `cpu` is set.
pub fn bench_matmul(
    ctx: &Context,
    m: usize,
    n: usize,
    k: usize,
    tiles: MatmulTiles,
    reps: usize,
    cpu: bool,
) -> Result<Row> {
    let mut rng = Rng::new(7);
    let x = rng.vec_normal(m * k, 1.0);
    let w = rng.vec_normal(n * k, 1.0);
    let xt = ctx.upload_f32(&x, &[m, k])?;
    let wt = ctx.upload_f32(&w, &[n, k])?;
    let yt = ctx.run("alloc", |st| st.alloc_f32(&[m, n]))?;
    let gpu_ms = time_ms(reps, || {
        ctx.run("bench matmul", |st| {
            matmul_into(st, &xt, &wt, None, Act::None, &yt, tiles)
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
        kernel: format!("matmul {}x{}x{}", tiles.bm, tiles.bn, tiles.bk),
        size: format!("{m}x{n}x{k}"),
        gpu_ms,
        work: 2.0 * (m * n * k) as f64,
        unit: "GFLOP/s",
        cpu_ms,
    })
}

fn bench_elementwise(ctx: &Context, n: usize, reps: usize) -> Result<Vec<Row>> {
    let mut rng = Rng::new(9);
    let a = rng.vec_normal(n, 1.0);
    let b = rng.vec_normal(n, 1.0);
    let at = ctx.upload_f32(&a, &[n])?;
    let bt = ctx.upload_f32(&b, &[n])?;
    let mut rows = Vec::new();
    let gpu_ms = time_ms(reps, || {
        ctx.run("bench add", |st| elementwise::add(st, &at, &bt).map(drop))?;
        ctx.wait()
    })?;
    let s = Instant::now();
    std::hint::black_box(elementwise::add_act_cpu(&a, &b, Act::None));
    let cpu = s.elapsed().as_secs_f64() * 1e3;
    rows.push(Row {
        kernel: "add".into(),
        size: format!("{n}"),
        gpu_ms,
        work: 12.0 * n as f64,
        unit: "GB/s",
        cpu_ms: Some(cpu),
    });
    let gpu_ms = time_ms(reps, || {
        ctx.run("bench gelu", |st| elementwise::gelu(st, &at).map(drop))?;
        ctx.wait()
    })?;
    let s = Instant::now();
    std::hint::black_box(a.iter().map(|&v| Act::Gelu.apply(v)).collect::<Vec<_>>());
    let cpu = s.elapsed().as_secs_f64() * 1e3;
    rows.push(Row {
        kernel: "gelu".into(),
        size: format!("{n}"),
        gpu_ms,
        work: 8.0 * n as f64,
        unit: "GB/s",
        cpu_ms: Some(cpu),
    });
    Ok(rows)
}

/// The whole kernel bench; `quick` uses smaller sizes and fewer repetitions.
pub fn bench_kernels(ctx: &Context, quick: bool) -> Result<Vec<Row>> {
    let reps = if quick { 3 } else { 10 };
    let mut rows = Vec::new();
    let sizes: &[usize] = if quick {
        &[256, 512]
    } else {
        &[256, 1024, 2048]
    };
    for &s in sizes {
        // The CPU reference is f64-accumulated and single-threaded: time it only where it takes seconds at most.
        rows.push(bench_matmul(
            ctx,
            s,
            s,
            s,
            MatmulTiles::default(),
            reps,
            s <= 1024,
        )?);
    }
    rows.push(bench_matmul(
        ctx,
        325,
        2304,
        768,
        MatmulTiles::default(),
        reps,
        true,
    )?);
    rows.extend(bench_elementwise(
        ctx,
        if quick { 1 << 20 } else { 1 << 24 },
        reps,
    )?);
    Ok(rows)
}
