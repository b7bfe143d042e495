//! Point-wise MLPs: the feature-propagation stacks (Linear → ReLU, hidden BN folded forward, last BN as an explicit
//! per-channel affine) and the four Contact-GraspNet heads collapsed into one 131 → 8 affine map (no ReLU in the
//! heads, so Conv1d → BN → Conv1d is a single affine map; folded in f64 at load time).
//!
//! Head output columns: 0 contact logit, 1..4 z1 (baseline), 4..7 z2 (approach), 7 width.

use crate::ops::sa_mlp::Dense;

/// A point-wise MLP stack after folding.
#[derive(Clone, Debug)]
pub struct PointMlp {
    pub layers: Vec<Dense>,
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl PointMlp {
    pub fn inp(&self) -> usize {
        self.layers[0].inp
    }
    pub fn out(&self) -> usize {
        self.scale.len()
    }
}

/// CPU reference: rows of `x` (n × inp) through the stack.
pub fn point_mlp_cpu(mlp: &PointMlp, x: &[f32]) -> Vec<f32> {
    let inp = mlp.inp();
    let n = x.len() / inp;
    let out = mlp.out();
    let widest = mlp.layers.iter().map(|d| d.out).max().unwrap_or(0);
    let mut res = vec![0f32; n * out];
    let mut a = vec![0f32; widest];
    let mut b = vec![0f32; widest];
    for r in 0..n {
        let x = &x[r * inp..(r + 1) * inp];
        let mut w = inp;
        for (li, d) in mlp.layers.iter().enumerate() {
            // ping-pong between a and b; layer 0 reads the input row
            let (src, dst): (&[f32], &mut [f32]) = if li == 0 {
                (x, &mut a[..])
            } else if li % 2 == 1 {
                (&a[..w], &mut b[..])
            } else {
                (&b[..w], &mut a[..])
            };
            d.apply(&src[..w], &mut dst[..d.out]);
            dst[..d.out].iter_mut().for_each(|v| *v = v.max(0.0));
            w = d.out;
        }
        let cur = if mlp.layers.len() % 2 == 1 { &a } else { &b };
        for o in 0..out {
            res[r * out + o] = mlp.scale[o] * cur[o] + mlp.shift[o];
        }
    }
    res
}

/// CPU reference for the collapsed heads: rows [xyz (3), feature (inp − 3)] → 8 outputs, no activation.
pub fn heads_cpu(heads: &Dense, pts: &[f32], feat: &[f32]) -> Vec<f32> {
    let c = heads.inp - 3;
    let n = pts.len() / 3;
    let mut out = vec![0f32; n * heads.out];
    let mut row = vec![0f32; heads.inp];
    for r in 0..n {
        row[..3].copy_from_slice(&pts[3 * r..3 * r + 3]);
        row[3..].copy_from_slice(&feat[r * c..(r + 1) * c]);
        // Heads are not post-ReLU: no zero skipping matters, `apply` is exact either way.
        heads.apply(&row, &mut out[r * heads.out..(r + 1) * heads.out]);
    }
    out
}
