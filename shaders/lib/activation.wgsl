// Activations shared by kernels with a fused epilogue (included by the registry: `#include "activation.wgsl"`).
// Codes match `ops::matmul::Act`: 0 none, 1 GELU (exact erf), 2 SiLU, 3 ReLU.

// erf with |error| < 1.2e-7 (Numerical Recipes erfc Chebyshev fit), enough for exact-erf GELU in f32.
fn erf_f(v: f32) -> f32 {
    let z = abs(v);
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t * exp(-z * z - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (-0.18628806
        + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))));
    return select(r - 1.0, 1.0 - r, v >= 0.0);
}

fn activate(v: f32, act: u32) -> f32 {
    switch act {
        case 1u: { return 0.5 * v * (1.0 + erf_f(v * 0.70710678118654752)); }
        case 2u: { return v / (1.0 + exp(-v)); }
        case 3u: { return max(v, 0.0); }
        default: { return v; }
    }
}
