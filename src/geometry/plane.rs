//! The support plane: `Plane`, its RANSAC fit (`fit_plane`) and the least-squares normal of a point set
//! (`pca_normal`).

use glam::{DMat3, DVec3, Vec3};

use super::unit;

/// A plane n·p + d = 0 with n pointing to the free side (towards the target).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub n: [f32; 3],
    pub d: f32,
}

impl Plane {
    #[inline]
    pub fn height(&self, p: [f32; 3]) -> f32 {
        Vec3::from_array(self.n).dot(Vec3::from_array(p)) + self.d
    }
}

/// Small deterministic RNG for the plane fit (splitmix64).
struct Mix(u64);
impl Mix {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) % n.max(1) as u64) as usize
    }
}

/// The dominant plane of `points` (RANSAC, 200 fixed-seed hypotheses, inlier band `tol`), if it holds at least
/// `min_frac` of them; oriented so that `towards` lies on its positive side. The plane is refined by a
/// least-squares fit (PCA) of its inliers.
pub fn fit_plane(points: &[[f32; 3]], tol: f32, min_frac: f32, towards: [f32; 3]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    // Hypotheses are scored on at most 2000 points (spread over the array) to bound the cost.
    let step = (points.len() / 2000).max(1);
    let probe: Vec<[f32; 3]> = points.iter().step_by(step).copied().collect();
    let mut rng = Mix(0x5eed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..200 {
        let (a, b, c) = (
            Vec3::from_array(probe[rng.below(probe.len())]),
            Vec3::from_array(probe[rng.below(probe.len())]),
            Vec3::from_array(probe[rng.below(probe.len())]),
        );
        let Some(n) = unit((b - a).cross(c - a)) else {
            continue;
        };
        let pl = Plane {
            n: n.to_array(),
            d: -n.dot(a),
        };
        let count = probe.iter().filter(|&&p| pl.height(p).abs() < tol).count();
        if best.is_none_or(|(k, _)| count > k) {
            best = Some((count, pl));
        }
    }
    let (count, pl) = best?;
    if (count as f32) < min_frac * probe.len() as f32 {
        return None;
    }
    let inl: Vec<[f32; 3]> = points
        .iter()
        .copied()
        .filter(|&p| pl.height(p).abs() < tol)
        .collect();
    let (c, n) = pca_normal(&inl)?;
    let nv = Vec3::from_array(n);
    let mut pl = Plane {
        n,
        d: -nv.dot(Vec3::from_array(c)),
    };
    if pl.height(towards) < 0.0 {
        pl = Plane {
            n: (-nv).to_array(),
            d: -pl.d,
        };
    }
    Some(pl)
}

/// Centroid and the least-variance direction (unit) of a point set (power iteration on the shifted covariance).
pub fn pca_normal(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mut c = DVec3::ZERO;
    for p in points {
        c += Vec3::from_array(*p).as_dvec3();
    }
    c /= n;
    let mut m = DMat3::ZERO;
    for p in points {
        let d = Vec3::from_array(*p).as_dvec3() - c;
        // outer product d·dᵀ (column j = d·d_j)
        m += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    smallest_eigvec(m).map(|v| (c.as_vec3().to_array(), v))
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 (power iteration on trace·I − M).
fn smallest_eigvec(m: DMat3) -> Option<[f32; 3]> {
    let diag = DVec3::new(m.x_axis.x, m.y_axis.y, m.z_axis.z);
    let tr = diag.x + diag.y + diag.z;
    if tr.is_nan() || tr <= 0.0 {
        return None;
    }
    let s = DMat3::from_diagonal(DVec3::splat(tr)) - m;
    // Start from the axis with the least variance.
    let k = (0..3)
        .min_by(|&a, &b| diag[a].total_cmp(&diag[b]))
        .unwrap_or(0);
    let mut v = DVec3::ZERO;
    v[k] = 1.0;
    v[(k + 1) % 3] = 0.1;
    for _ in 0..40 {
        let w = s * v;
        let l = w.length();
        if l.is_nan() || l <= 0.0 {
            return None;
        }
        v = w / l;
    }
    Some(v.as_vec3().to_array())
}
