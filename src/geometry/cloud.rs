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

/// A uniform grid of `radius` cells over a point set: the neighbours of a point within `radius` are in the 27
/// cells around its own, which keeps the neighbourhood queries linear in the point count. The points are sorted
/// by cell once (stable: ascending index within a cell) and each cell holds its range of that order, so building
/// the grid takes a few allocations, not one per cell.
struct Grid<'a> {
    points: &'a [[f32; 3]],
    /// Point indices grouped by cell.
    order: Vec<u32>,
    /// Cell → range of `order`.
    cells: HashMap<[i32; 3], (u32, u32)>,
    radius: f32,
}

impl<'a> Grid<'a> {
    fn new(points: &'a [[f32; 3]], radius: f32) -> Grid<'a> {
        let mut keyed: Vec<([i32; 3], u32)> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| (cell_of(p, radius), i as u32))
            .collect();
        keyed.sort_by_key(|&(k, _)| k);
        let n_cells = keyed.windows(2).filter(|w| w[0].0 != w[1].0).count() + 1;
        let mut cells = HashMap::with_capacity(n_cells);
        let mut start = 0;
        for i in 1..=keyed.len() {
            if i == keyed.len() || keyed[i].0 != keyed[start].0 {
                cells.insert(keyed[start].0, (start as u32, i as u32));
                start = i;
            }
        }
        Grid {
            points,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            cells,
            radius,
        }
    }

    /// The points within `radius` of `p` (itself included when it is one of them), into `out`.
    fn neighbours(&self, p: [f32; 3], out: &mut Vec<[f32; 3]>) {
        out.clear();
        let r2 = self.radius * self.radius;
        let k = cell_of(p, self.radius);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&(a, b)) = self.cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for &j in &self.order[a as usize..b as usize] {
                            let q = self.points[j as usize];
                            let d = Vec3::from_array(q) - Vec3::from_array(p);
                            if d.dot(d) <= r2 {
                                out.push(q);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Least number of neighbours (itself included) within the normal radius that a point needs to count as part of
/// a surface, and the share of the cloud's median count it needs at least. A depth camera's flying pixels (depth
/// mixed between the near and the far surface at a depth edge) are scattered along the viewing rays, so each has
/// one or two neighbours where a surface point seen at 2 mm voxels has tens; a point on a surface's rim keeps
/// about half of its neighbours and stays.
pub const SURFACE_MIN_NEIGHBOURS: usize = 5;
pub const SURFACE_MIN_SHARE: f32 = 0.2;

/// The points that lie on a surface: those with at least `max(SURFACE_MIN_NEIGHBOURS, SURFACE_MIN_SHARE ×
/// median count)` points within `radius` (order kept). Removes isolated returns (flying pixels, speckle) before
/// they become phantom contacts or phantom obstacles.
pub fn drop_sparse(points: &[[f32; 3]], radius: f32) -> Vec<[f32; 3]> {
    if points.is_empty() {
        return Vec::new();
    }
    let counts = neighbour_counts(points, radius);
    let mut sorted = counts.clone();
    sorted.sort_unstable();
    let median = sorted[sorted.len() / 2] as f32;
    let min = (SURFACE_MIN_NEIGHBOURS as f32).max(SURFACE_MIN_SHARE * median);
    keep_counted(points, &counts, min)
}

/// `f(point, its neighbours within radius, itself included)` for each point, in order.
fn per_neighbourhood<T>(
    points: &[[f32; 3]],
    radius: f32,
    mut f: impl FnMut([f32; 3], &[[f32; 3]]) -> T,
) -> Vec<T> {
    let grid = Grid::new(points, radius);
    let mut nb = Vec::new();
    points
        .iter()
        .map(|&p| {
            grid.neighbours(p, &mut nb);
            f(p, &nb)
        })
        .collect()
}

/// How many points (itself included) lie within `radius` of each point.
fn neighbour_counts(points: &[[f32; 3]], radius: f32) -> Vec<usize> {
    per_neighbourhood(points, radius, |_, nb| nb.len())
}

/// The least number of points (itself included) within the radius that keeps an obstacle point
/// (`drop_isolated`).
pub const OBSTACLE_MIN_NEIGHBOURS: usize = 3;

/// The points with at least `OBSTACLE_MIN_NEIGHBOURS` points within `radius`: only truly isolated returns go. A
/// looser rule than `drop_sparse` because a dropped obstacle can cost a collision: a surface seen at a grazing
/// angle is sparse but never isolated, while a flying pixel has one or two others near it.
pub fn drop_isolated(points: &[[f32; 3]], radius: f32) -> Vec<[f32; 3]> {
    let counts = neighbour_counts(points, radius);
    keep_counted(points, &counts, OBSTACLE_MIN_NEIGHBOURS as f32)
}

fn keep_counted(points: &[[f32; 3]], counts: &[usize], min: f32) -> Vec<[f32; 3]> {
    points
        .iter()
        .zip(counts)
        .filter(|&(_, &c)| c as f32 >= min)
        .map(|(&p, _)| p)
        .collect()
}

/// The least neighbourhood (itself included) a local normal is fitted to (`local_normals`).
pub const NORMAL_MIN_NEIGHBOURS: usize = 5;

/// Unsigned unit normal of each point from the PCA of its neighbours within `radius` (zero vector when fewer
/// than `NORMAL_MIN_NEIGHBOURS` neighbours). The caller drops isolated returns first (`drop_sparse`): a flying pixel inside a
/// neighbourhood is what tilts a normal at a depth edge.
pub fn local_normals(points: &[[f32; 3]], radius: f32) -> Vec<[f32; 3]> {
    per_neighbourhood(points, radius, |_, nb| {
        if nb.len() < NORMAL_MIN_NEIGHBOURS {
            return [0.0; 3];
        }
        pca_normal(nb).map_or([0.0; 3], |(_, n)| n)
    })
}

/// Distance from each point to its nearest other point, or `radius` when none is within `radius` (a duplicate
/// point counts as a neighbour at distance 0): the local point spacing, linear in the point count.
pub fn nearest_distances(points: &[[f32; 3]], radius: f32) -> Vec<f32> {
    per_neighbourhood(points, radius, |p, nb| {
        let mut best = radius;
        let mut own = false;
        for &q in nb {
            let d = Vec3::from_array(q).distance(Vec3::from_array(p));
            // The point itself is in its own neighbourhood once; any other copy is a real neighbour.
            if d == 0.0 && !own {
                own = true;
                continue;
            }
            best = best.min(d);
        }
        best
    })
}
