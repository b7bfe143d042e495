//! Observed clouds: voxel-grid downsampling and local normals.

use std::collections::HashMap;

use glam::Vec3;

use super::plane::pca_normal;

/// Integer cell of `p` in a grid of `cell`-sized voxels.
#[inline]
fn cell_of(p: [f32; 3], cell: f32) -> [i32; 3] {
    (Vec3::from_array(p) / cell).floor().as_ivec3().to_array()
}

/// Voxel-grid downsampling: the first point of each occupied cell (keeps the order, deterministic).
pub fn voxel_downsample(points: &[[f32; 3]], cell: f32) -> Vec<[f32; 3]> {
    let mut seen: HashMap<[i32; 3], ()> = HashMap::with_capacity(points.len() / 2);
    let mut out = Vec::new();
    for &p in points {
        if seen.insert(cell_of(p, cell), ()).is_none() {
            out.push(p);
        }
    }
    out
}

/// Unsigned unit normal of each point from the PCA of its neighbours within `radius` (zero vector when fewer
/// than 5 neighbours). A uniform grid of `radius` cells keeps this linear in the point count.
pub fn local_normals(points: &[[f32; 3]], radius: f32) -> Vec<[f32; 3]> {
    let mut grid: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
    for (i, &p) in points.iter().enumerate() {
        grid.entry(cell_of(p, radius)).or_default().push(i as u32);
    }
    let r2 = radius * radius;
    let mut nb = Vec::new();
    points
        .iter()
        .map(|&p| {
            nb.clear();
            let k = cell_of(p, radius);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(v) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &j in v {
                                let q = points[j as usize];
                                let d = Vec3::from_array(q) - Vec3::from_array(p);
                                if d.dot(d) <= r2 {
                                    nb.push(q);
                                }
                            }
                        }
                    }
                }
            }
            if nb.len() < 5 {
                return [0.0; 3];
            }
            pca_normal(&nb).map_or([0.0; 3], |(_, n)| n)
        })
        .collect()
}
