//! The scene geometry of a cloud on the device (`shaders/cloud_geometry.wgsl`): what
//! `geometry::grasp::SceneGeometry::with_neighbours(points, None, neighbours)` builds on the host (no mask, so
//! no support plane), recorded into the caller's `Stage` with nothing read back, for `grasp::score_gpu` to score
//! against in the same submission. The CPU reference is that function itself (`cloud_geometry_cpu`).
//!
//! The steps, each the CPU's in order and membership:
//! 1. the finite rows of `points` (a flag, an exclusive scan, a compaction: input order kept);
//! 2. `voxel_downsample` at `TARGET_VOXEL`: the cells relative to the set's least cell (one u32 word per axis,
//!    exact for any finite cloud), three stable radix sorts (x, then y, then z word) with the row index as value
//!    (one sort of a packed word when the three extents fit 32 bits, decided on the device),
//!    the first row of each run marked (stability makes it the lowest input index of its cell) and compacted in
//!    input order;
//! 3. `drop_sparse` at `NORMAL_RADIUS`: the same sort at the radius' cells, the points and their cells gathered in
//!    cell order, per point the 27 neighbour cells (9 runs of three in (z, y, x) order) found by binary search and
//!    their points within the radius counted (itself included); the median count
//!    from a histogram of the counts (exact: counts are small integers; past `HIST_LEN` a status bit), the
//!    threshold rule in f32 as the CPU's, compaction;
//! 4. the centroid (each point / n summed; the order of the sum differs from the CPU's);
//! 5. the obstacles: the finite neighbours voxel-downsampled at `OBSTACLE_VOXEL`, after the downsampled target
//!    (step 2's points), then `drop_isolated` at `NORMAL_RADIUS`;
//! 6. the normals of the kept target: the PCA of each 6 mm neighbourhood (`geometry::plane::pca_normal`'s power
//!    iteration, in f32 about the query point where the CPU works in f64 about the centroid).
//!
//! Every buffer is sized by the input rows (n, n + m); the counts live in a control buffer on the device and each
//! dispatch covers the capacity and exits past its count. `SceneTensors::header` carries what the scorer needs
//! of them (`SceneHeader`).
//!
//! Exactness rests on the cell of a point, floor(x / cell), being the CPU's: the division must round correctly.
//! Lavapipe and llvmpipe's GL do (every membership test here matches bit for bit); WGSL allows 2.5 ulp, so on an
//! adapter that divides approximately a point within a few ulp of a cell face may land in the next cell.
//!
//! Measured (llvmpipe, LLVM 15.0.6, 256 bits, Vulkan, 2 shared cores, `tests/kernels_cloud_geometry.rs`
//! `timing_16384`): 16384 points, 70–90 ms recorded, submitted and waited for against the CPU's 25–30 ms.

use crate::geometry::cloud::{
    NORMAL_MIN_NEIGHBOURS, OBSTACLE_MIN_NEIGHBOURS, SURFACE_MIN_NEIGHBOURS, SURFACE_MIN_SHARE,
};
use crate::geometry::grasp::{SceneGeometry, NORMAL_RADIUS, OBSTACLE_VOXEL, TARGET_VOXEL};
use crate::gpu::{Context, DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::prefix_sum::exclusive_scan;
use crate::ops::radix_sort::{sort_pairs_counted, SortConfig};
use crate::params_layout;
use crate::{Error, Result};

const WG: u32 = 64;
/// Bins of the neighbour-count histogram the median is read from. The counted points are the target voxelised
/// at 2 mm (one per cell), and a 6 mm ball meets at most 7–9 cells per axis of them, so a count stays under 729;
/// a median in the last bin (which holds every larger count) sets `STATUS_HIST` all the same.
pub const HIST_LEN: u32 = 1024;
/// Status bit: the median neighbour count fell in the histogram's last bin (the threshold would be wrong).
pub const STATUS_HIST: u32 = 1;
/// u32 words of `SceneTensors::header`: n_target, n_obst, status, 0, centroid (3 × f32 bits), 0.
pub const HEADER_LEN: usize = 8;

// Control-buffer slots: the status, the keep threshold, the centroid, the live counts, the least and the greatest
// cells of the five cell sorts (three words each), the key plan, the histogram.
const STATUS: u32 = 0;
const THR: u32 = 1;
const CENT: u32 = 2;
const N_VALID: u32 = 5;
const N_SEEN: u32 = 6;
const N_TARGET: u32 = 7;
const N_RVALID: u32 = 8;
const N_RVOX: u32 = 9;
const N_OALL: u32 = 10;
const N_OBST: u32 = 11;
const MINS: u32 = 12;
/// A grid's greatest-cell words, this far past its least-cell words (slots 27..42).
const MAX_OFF: u32 = 15;
/// The key plan of the sort being recorded (reused by each: the stream runs in order).
const PLAN: u32 = 42;
const HIST: u32 = 48;
const CTL_LEN: usize = (HIST + HIST_LEN) as usize;

/// The five cell sorts (each its own least-cell words).
#[derive(Clone, Copy)]
enum Grid {
    TargetVoxel = 0,
    Sparse = 1,
    Normals = 2,
    RestVoxel = 3,
    Isolated = 4,
}

impl Grid {
    fn mins(self) -> u32 {
        MINS + 3 * self as u32
    }
}

pub static CLOUD_GEOMETRY: Shader<Params> = Shader::new(ShaderSpec {
    name: "cloud_geometry",
    source: include_str!("../../shaders/cloud_geometry.wgsl"),
    consts: &[
        ("WG", WG),
        ("HIST", HIST),
        ("HIST_LEN", HIST_LEN),
        ("STATUS", STATUS),
        ("THR", THR),
        ("CENT", CENT),
        ("STATUS_HIST", STATUS_HIST),
        ("MIN_PCA", NORMAL_MIN_NEIGHBOURS as u32),
        ("MAX_OFF", MAX_OFF),
        ("PLAN", PLAN),
    ],
    floats: &[
        ("SURFACE_MIN_NEIGHBOURS", SURFACE_MIN_NEIGHBOURS as f32),
        ("SURFACE_MIN_SHARE", SURFACE_MIN_SHARE),
    ],
    params: params_layout!(Params {
        cap,
        cnt,
        cnt2,
        mn,
        cell,
        r2,
        thr,
        mode,
        out,
        _p0,
        _p1,
        _p2
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    cap: u32,
    cnt: u32,
    cnt2: u32,
    mn: u32,
    cell: f32,
    r2: f32,
    thr: f32,
    mode: u32,
    out: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

fn params(cap: usize, cnt: u32) -> Params {
    Params {
        cap: cap as u32,
        cnt,
        cnt2: 0,
        mn: 0,
        cell: 1.0,
        r2: 0.0,
        thr: 0.0,
        mode: 0,
        out: 0,
        _p0: 0,
        _p1: 0,
        _p2: 0,
    }
}

/// What `cloud_geometry` leaves on the device. Rows past the header's counts are unspecified.
#[derive(Clone, Debug)]
pub struct SceneTensors {
    /// [n, 3] the target points, [n, 3] their unsigned unit normals (zero where the neighbourhood is too small),
    /// [n + m, 3] the obstacle points (n, m: the input rows, at least 1).
    pub target: Tensor,
    pub normals: Tensor,
    pub obstacles: Tensor,
    /// \[HEADER_LEN\] u32: n_target, n_obst, status, 0, the centroid's f32 bits, 0 (`SceneHeader::from_words`).
    pub header: Tensor,
}

/// `SceneTensors::header` on the host.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneHeader {
    pub n_target: usize,
    pub n_obst: usize,
    pub centroid: [f32; 3],
}

impl SceneHeader {
    /// The header's words; a status the geometry could not handle is an error naming it.
    pub fn from_words(w: &[u32]) -> Result<SceneHeader> {
        if w.len() != HEADER_LEN {
            return Err(Error::shape(
                "cloud_geometry header",
                format!("{} words, expected {HEADER_LEN}", w.len()),
            ));
        }
        if w[2] != 0 {
            let why = if w[2] & STATUS_HIST != 0 {
                format!(
                    "the median neighbour count is {} or more (a histogram of {HIST_LEN} bins)",
                    HIST_LEN - 1
                )
            } else {
                "an unknown status".to_string()
            };
            return Err(Error::kernel(
                "cloud_geometry",
                format!("status {:#x}: {why}", w[2]),
            ));
        }
        Ok(SceneHeader {
            n_target: w[0] as usize,
            n_obst: w[1] as usize,
            centroid: [
                f32::from_bits(w[4]),
                f32::from_bits(w[5]),
                f32::from_bits(w[6]),
            ],
        })
    }
}

/// The control buffer and one distinct stand-in per binding for the slots an entry point does not use (a
/// writable buffer may be bound once per dispatch).
struct Rec {
    ctl: Tensor,
    dummy: Vec<Tensor>,
    cfg: SortConfig,
}

impl Rec {
    /// Dispatch `entry` over `groups` workgroups with the storage bindings 1..=7 (`None`: a stand-in) and `ctl`.
    fn run(
        &self,
        st: &mut Stage,
        entry: &str,
        p: &Params,
        slots: [Option<&Tensor>; 7],
        groups: u32,
    ) -> Result<()> {
        let k = st.kernel(&CLOUD_GEOMETRY, entry, &[])?;
        // A fixed array, not a Vec: several hundred dispatches a frame allocate nothing here.
        let ts: [&Tensor; 8] = std::array::from_fn(|i| {
            if i < 7 {
                slots[i].unwrap_or(&self.dummy[i])
            } else {
                &self.ctl
            }
        });
        st.dispatch_linear(&k, p, &ts, groups)
    }

    fn rows(
        &self,
        st: &mut Stage,
        entry: &str,
        p: &Params,
        slots: [Option<&Tensor>; 7],
    ) -> Result<()> {
        let g = p.cap.div_ceil(WG).max(1);
        self.run(st, entry, p, slots, g)
    }

    /// A [1] view of control slot `s`.
    fn slot(&self, s: u32) -> Tensor {
        Tensor {
            shape: [1].into(),
            dtype: DType::U32,
            offset: self.ctl.offset + 4 * s as u64,
            buf: self.ctl.buf.clone(),
        }
    }

    /// Rows with `flags` set, compacted in input order; the count goes to slot `out`.
    fn compact(
        &self,
        st: &mut Stage,
        pts: &Tensor,
        flags: &Tensor,
        cap: usize,
        out: u32,
    ) -> Result<Set> {
        let (pos, total) = exclusive_scan(st, flags, cap, self.cfg)?;
        let dst = st.alloc(&[cap, 3], DType::F32)?;
        let p = params(cap, 0);
        let slots = [
            Some(pts),
            None,
            Some(flags),
            Some(&pos),
            None,
            None,
            Some(&dst),
        ];
        self.rows(st, "compact", &p, slots)?;
        st.copy(&total.reshape(&[1])?, &self.slot(out))?;
        Ok(Set {
            pts: dst,
            slot: out,
            cap,
        })
    }

    /// The finite rows of `pts` (its first `rows`; `cap` ≥ 1 ≥ rows).
    fn finite(
        &self,
        st: &mut Stage,
        pts: &Tensor,
        rows: usize,
        cap: usize,
        out: u32,
    ) -> Result<Set> {
        let flags = st.alloc(&[cap], DType::U32)?;
        st.zero(&flags);
        if rows > 0 {
            let p = params(rows, 0);
            let slots = [Some(pts), None, Some(&flags), None, None, None, None];
            self.rows(st, "finite_rows", &p, slots)?;
        }
        self.compact(st, pts, &flags, cap, out)
    }

    /// The stable (z, y, x) order of the live rows of `s` by their cells of size `cell`: one sort of the packed
    /// key when the extents fit 32 bits, else three (x, y, z words); both are recorded, the plan on the device
    /// gives the other a count of 0 (its dispatches empty) and `pick` takes the order of the one that ran.
    fn cell_order(&self, st: &mut Stage, s: &Set, cell: f32, grid: Grid) -> Result<Tensor> {
        let mut p = params(s.cap, s.slot);
        p.cell = cell;
        p.mn = grid.mins();
        let slots = [Some(&s.pts), None, None, None, None, None, None];
        self.rows(st, "min_cells", &p, slots)?;
        self.run(st, "plan_key", &p, [None; 7], 1)?;
        let packed_n = st.alloc(&[1], DType::U32)?;
        let wide_n = st.alloc(&[1], DType::U32)?;
        st.copy(&self.slot(PLAN + 1), &packed_n)?;
        st.copy(&self.slot(PLAN + 2), &wide_n)?;
        let k: Vec<Tensor> = (0..5)
            .map(|_| st.alloc(&[s.cap], DType::U32))
            .collect::<Result<_>>()?;
        let slots = [
            Some(&s.pts),
            None,
            Some(&k[0]),
            Some(&k[1]),
            Some(&k[2]),
            Some(&k[3]),
            None,
        ];
        self.rows(st, "cell_keys", &p, slots)?;
        let slots = [
            None,
            None,
            Some(&k[4]),
            Some(&k[0]),
            Some(&k[1]),
            Some(&k[2]),
            None,
        ];
        self.rows(st, "pack_keys", &p, slots)?;
        let sort = |st: &mut Stage, keys: &Tensor, vals: &Tensor, n: &Tensor| {
            sort_pairs_counted(st, keys, vals, n, s.cap, 32, self.cfg).map(|r| r.1)
        };
        let packed = sort(st, &k[4], &k[3], &packed_n)?;
        let mut wide = sort(st, &k[0], &k[3], &wide_n)?;
        // The next words in the last sort's order; these run over the wide sort's count (0 when packed).
        let mut pw = p;
        pw.cnt = PLAN + 2;
        for word in &k[1..3] {
            let next = st.alloc(&[s.cap], DType::U32)?;
            let slots = [None, None, Some(&next), Some(word), Some(&wide), None, None];
            self.rows(st, "gather", &pw, slots)?;
            wide = sort(st, &next, &wide, &wide_n)?;
        }
        let order = st.alloc(&[s.cap], DType::U32)?;
        let slots = [
            None,
            None,
            Some(&order),
            Some(&packed),
            Some(&wide),
            None,
            None,
        ];
        self.rows(st, "pick", &p, slots)?;
        Ok(order)
    }

    /// `voxel_downsample(s, cell)`; the count goes to slot `out`.
    fn voxel(&self, st: &mut Stage, s: &Set, cell: f32, grid: Grid, out: u32) -> Result<Set> {
        let order = self.cell_order(st, s, cell, grid)?;
        let flags = st.alloc(&[s.cap], DType::U32)?;
        st.zero(&flags);
        let mut p = params(s.cap, s.slot);
        p.cell = cell;
        let slots = [
            Some(&s.pts),
            None,
            Some(&order),
            Some(&flags),
            None,
            None,
            None,
        ];
        self.rows(st, "mark_first", &p, slots)?;
        self.compact(st, &s.pts, &flags, s.cap, out)
    }

    /// The live rows of `s` in the cell order of `NORMAL_RADIUS` cells and their relative cells ([cap, 3] u32),
    /// for the neighbourhood queries.
    fn grid_points(&self, st: &mut Stage, s: &Set, grid: Grid) -> Result<(Tensor, Tensor)> {
        let order = self.cell_order(st, s, NORMAL_RADIUS, grid)?;
        let sorted = st.alloc(&[s.cap, 3], DType::F32)?;
        let keys = st.alloc(&[s.cap, 3], DType::U32)?;
        let mut p = params(s.cap, s.slot);
        p.cell = NORMAL_RADIUS;
        p.mn = grid.mins();
        let slots = [
            Some(&s.pts),
            None,
            Some(&order),
            Some(&keys),
            None,
            None,
            Some(&sorted),
        ];
        self.rows(st, "gather_points", &p, slots)?;
        Ok((sorted, keys))
    }

    /// `drop_sparse` (`fixed` None: the median rule) or `drop_isolated` (`fixed`: the least count) at
    /// `NORMAL_RADIUS` of `s`; the count goes to slot `out`.
    fn drop_counted(
        &self,
        st: &mut Stage,
        s: &Set,
        grid: Grid,
        fixed: Option<f32>,
        out: u32,
    ) -> Result<Set> {
        let (sorted, keys) = self.grid_points(st, s, grid)?;
        let counts = st.alloc(&[s.cap], DType::U32)?;
        let mut p = params(s.cap, s.slot);
        p.cell = NORMAL_RADIUS;
        p.r2 = NORMAL_RADIUS * NORMAL_RADIUS;
        p.mn = grid.mins();
        p.mode = fixed.is_none() as u32;
        let slots = [
            Some(&s.pts),
            Some(&sorted),
            Some(&counts),
            Some(&keys),
            None,
            None,
            None,
        ];
        self.rows(st, "count_nb", &p, slots)?;
        p.mode = fixed.is_some() as u32;
        p.thr = fixed.unwrap_or(0.0);
        self.run(st, "threshold", &p, [None; 7], 1)?;
        let flags = st.alloc(&[s.cap], DType::U32)?;
        let slots = [None, None, Some(&counts), Some(&flags), None, None, None];
        self.rows(st, "keep", &p, slots)?;
        self.compact(st, &s.pts, &flags, s.cap, out)
    }
}

/// A point set on the device: its rows, the control slot of its live count and the rows its buffers hold.
struct Set {
    pts: Tensor,
    slot: u32,
    cap: usize,
}

fn check_cloud(name: &str, t: &Tensor) -> Result<usize> {
    if t.dtype != DType::F32 || t.shape.len() != 2 || t.shape[1] != 3 {
        return Err(Error::shape(
            "cloud_geometry",
            format!(
                "{name}: expected [n, 3] f32, got {:?} {:?}",
                t.shape, t.dtype
            ),
        ));
    }
    Ok(t.shape[0])
}

/// Records `SceneGeometry::with_neighbours(points, None, neighbours)` (module doc) into `st`: `points` [n, 3] and
/// `neighbours` [m, 3] f32 in one frame (non-finite rows are skipped, as the CPU skips them). Nothing is read back;
/// the counts and the centroid are in the returned header.
pub fn cloud_geometry(
    st: &mut Stage,
    points: &Tensor,
    neighbours: Option<&Tensor>,
) -> Result<SceneTensors> {
    let n = check_cloud("points", points)?;
    let m = neighbours
        .map(|t| check_cloud("neighbours", t))
        .transpose()?
        .unwrap_or(0);
    if n + m > (u32::MAX / 4) as usize {
        return Err(Error::shape(
            "cloud_geometry",
            format!("{n} points and {m} neighbours: the row indices need fewer than 2^30"),
        ));
    }
    let cap = n.max(1);
    let ctl = st.alloc(&[CTL_LEN], DType::U32)?;
    st.zero(&ctl);
    let dummy = (0..7)
        .map(|_| st.alloc(&[4], DType::U32))
        .collect::<Result<_>>()?;
    let r = Rec {
        ctl,
        dummy,
        cfg: SortConfig::for_adapter(st.ctx()),
    };
    let valid = r.finite(st, points, n, cap, N_VALID)?;
    let seen = r.voxel(st, &valid, TARGET_VOXEL, Grid::TargetVoxel, N_SEEN)?;
    let target = r.drop_counted(st, &seen, Grid::Sparse, None, N_TARGET)?;
    let p = params(cap, N_TARGET);
    r.run(
        st,
        "centroid",
        &p,
        [Some(&target.pts), None, None, None, None, None, None],
        1,
    )?;

    // Obstacles: the downsampled target, then the finite neighbours downsampled, isolated points dropped.
    let all = match neighbours.filter(|_| m > 0) {
        Some(nb) => {
            let rest = r.finite(st, nb, m, m, N_RVALID)?;
            let rv = r.voxel(st, &rest, OBSTACLE_VOXEL, Grid::RestVoxel, N_RVOX)?;
            let all = st.alloc(&[n + m, 3], DType::F32)?;
            let mut p = params(n + m, N_SEEN);
            p.cnt2 = N_RVOX;
            p.out = N_OALL;
            let slots = [
                Some(&seen.pts),
                Some(&rv.pts),
                None,
                None,
                None,
                None,
                Some(&all),
            ];
            r.rows(st, "concat", &p, slots)?;
            Set {
                pts: all,
                slot: N_OALL,
                cap: n + m,
            }
        }
        None => seen,
    };
    let obst_min = Some(OBSTACLE_MIN_NEIGHBOURS as f32);
    let obstacles = r.drop_counted(st, &all, Grid::Isolated, obst_min, N_OBST)?;

    let (sorted, keys) = r.grid_points(st, &target, Grid::Normals)?;
    let normals = st.alloc(&[cap, 3], DType::F32)?;
    let mut p = params(cap, N_TARGET);
    p.cell = NORMAL_RADIUS;
    p.r2 = NORMAL_RADIUS * NORMAL_RADIUS;
    p.mn = Grid::Normals.mins();
    let slots = [
        Some(&target.pts),
        Some(&sorted),
        None,
        Some(&keys),
        None,
        None,
        Some(&normals),
    ];
    r.rows(st, "normals", &p, slots)?;

    let header = st.alloc(&[HEADER_LEN], DType::U32)?;
    let mut p = params(1, N_TARGET);
    p.cnt2 = N_OBST;
    r.run(
        st,
        "header",
        &p,
        [None, None, Some(&header), None, None, None, None],
        1,
    )?;
    Ok(SceneTensors {
        target: target.pts,
        normals,
        obstacles: obstacles.pts,
        header,
    })
}

/// The scene of a submitted `cloud_geometry` on the host (three transfers and the header's; waits for the GPU):
/// the `SceneGeometry` the CPU builds, without plane or view. A status the geometry could not handle is an error.
pub fn download_scene(ctx: &Context, s: &SceneTensors) -> Result<SceneGeometry> {
    let h = SceneHeader::from_words(&ctx.download_u32(&s.header)?)?;
    let rows = |t: &Tensor, k: usize| -> Result<Vec<[f32; 3]>> {
        if k > t.shape[0] {
            return Err(Error::kernel(
                "cloud_geometry",
                format!(
                    "header count {k} over the {} rows of {:?}",
                    t.shape[0], t.shape
                ),
            ));
        }
        let v = ctx.download_f32(t)?;
        Ok(v.chunks_exact(3)
            .take(k)
            .map(|p| [p[0], p[1], p[2]])
            .collect())
    };
    Ok(SceneGeometry {
        target: rows(&s.target, h.n_target)?,
        normals: rows(&s.normals, h.n_target)?,
        obstacles: rows(&s.obstacles, h.n_obst)?,
        plane: None,
        centroid: h.centroid,
        view: None,
    })
}

/// CPU reference: `SceneGeometry::with_neighbours(points, None, neighbours)` (flat N×3, M×3).
pub fn cloud_geometry_cpu(points: &[f32], neighbours: &[f32]) -> SceneGeometry {
    SceneGeometry::with_neighbours(points, None, neighbours)
}
