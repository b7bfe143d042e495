//! Helpers shared by the tests and benches: a seeded RNG that prints its seed, relative-L2 error, and a context
//! with poisoning switched on. (Public so integration tests and `tg-gpu bench` can use them.)

use std::sync::atomic::{AtomicU64, Ordering};

/// xorshift64* — small, fast, reproducible from its seed.
pub struct Rng(u64);

static COUNTER: AtomicU64 = AtomicU64::new(0);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.max(1))
    }
    /// A fresh seed per call (time ⊕ counter), printed so a failure can be replayed with `TG_GPU_SEED`.
    pub fn fresh(what: &str) -> Rng {
        let seed = match std::env::var("TG_GPU_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
        {
            Some(s) => s,
            None => {
                let t = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos() as u64)
                    .unwrap_or(1);
                t ^ COUNTER
                    .fetch_add(1, Ordering::Relaxed)
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            }
        };
        eprintln!("[{what}] seed {seed} (replay with TG_GPU_SEED={seed})");
        Rng::new(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = (self.uniform() as f64).max(1e-12);
        let u2 = self.uniform() as f64;
        ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
    }
    pub fn vec_uniform(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.range(lo, hi)).collect()
    }
    pub fn vec_normal(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.normal() * scale).collect()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// ‖a − b‖₂ / ‖b‖₂ (b the reference); NaN anywhere in `a` gives infinity so poisoned outputs always fail.
pub fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    let mut num = 0f64;
    let mut den = 0f64;
    for (x, y) in a.iter().zip(b) {
        if !x.is_finite() {
            return f64::INFINITY;
        }
        num += (*x as f64 - *y as f64).powi(2);
        den += (*y as f64).powi(2);
    }
    (num / den.max(1e-300)).sqrt()
}

/// Max |a − b|.
pub fn max_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            if x.is_finite() {
                (*x as f64 - *y as f64).abs()
            } else {
                f64::INFINITY
            }
        })
        .fold(0.0, f64::max)
}

/// A context for tests: `TG_GPU_ADAPTER` (default auto) with poisoning on.
pub fn test_context() -> crate::gpu::Context {
    let ctx = crate::gpu::Context::from_env()
        .unwrap_or_else(|e| panic!("test needs a wgpu adapter: {e}"));
    ctx.set_poison(true);
    ctx
}
