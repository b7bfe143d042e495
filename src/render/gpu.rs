//! The GPU tile renderer: host side of `shaders/splat_*.wgsl`.
//!
//! A frame is one submission and one readback: the intersection total never comes to the host mid-frame.
//! 1. `project` (per Gaussian: cull, Σ₂D, conic, radius, tile rectangle, SH colour, depth key and tile count);
//!    radix sort of (depth bits, index) over all 32 bits (culled Gaussians carry 0xFFFFFFFF and sort last; positive
//!    f32 depths order like their bit patterns); `gather_counts` in depth order; exclusive scan → each Gaussian's
//!    first intersection slot and the total, which stays on the device: `ops::indirect_args` writes the dispatch
//!    sizes of the stages sized by it (all empty when it overflows the capacity).
//! 2. `emit` (tile id, index) pairs in depth order into capacity-sized lists (per Gaussian; slots past the capacity
//!    are dropped); a *stable* radix sort by tile id over only ⌈log₂(tiles + 1)⌉ bits of the live count
//!    (`sort_pairs_counted`, indirect); `clear_ranges` + `tile_ranges` (indirect over the live count);
//!    `rasterize` (one 16×16 workgroup per tile); the total is copied beside the image and both come back together.
//!
//! Why two 32-bit sorts rather than one packed key: a packed (tile | depth) key has only 32 − 13 = 19 bits of depth
//! at 1080p, so nearby splats would tie and blend in index order rather than depth order, which the CPU reference and
//! 3DGS (64-bit keys) do not do. The stable tile sort of a depth-sorted list gives exact (tile, depth, index) order,
//! the same order the CPU reference uses, and the tile pass needs only 3–4 digit passes.
//!
//! Capacity: the scene ([`GpuScene`], uploaded once) carries the number of intersection slots its frames are
//! recorded with. Every buffer comes from the context's pool and every size depends only on the scene, the image
//! size and that capacity, so frames that fit create no buffers, whatever their totals. A frame whose total
//! overflows the capacity is detected from its own readback; the capacity grows to the next power of two of the
//! total ([`grown_capacity`]) and the frame is recorded again. A turntable or a moving camera therefore creates
//! buffers O(log) times, and the pool, which keeps every size it made, holds under twice the largest capacity's
//! buffers.

use super::camera::Camera;
use super::cpu::{self, tile_grid, RenderImage, RenderOptions};
use super::gaussian_ply::Gaussians;
use crate::gpu::{Context, DType, Shader, ShaderSpec, Tensor};
use crate::ops::indirect_args::{indirect_args, IndirectArgs, OnOverflow};
use crate::ops::prefix_sum::exclusive_scan;
use crate::ops::radix_sort::{sort_pairs, sort_pairs_counted, SortConfig};
use crate::params_layout;
use crate::{Error, Result};
use std::sync::atomic::{AtomicU32, Ordering};

pub static SPLAT_PROJECT: Shader<ProjectParams> = Shader::new(ShaderSpec {
    name: "splat_project",
    source: include_str!("../../shaders/splat_project.wgsl"),
    consts: &[("WG", 256), ("TILE", cpu::TILE)],
    floats: &[
        ("NEAR_CULL", cpu::NEAR_CULL),
        ("LOW_PASS", cpu::LOW_PASS),
        ("SH_C0", cpu::SH_C0),
        ("SH_C1", cpu::SH_C1),
        ("SH_C2_0", cpu::SH_C2[0]),
        ("SH_C2_1", cpu::SH_C2[1]),
        ("SH_C2_2", cpu::SH_C2[2]),
        ("SH_C2_3", cpu::SH_C2[3]),
        ("SH_C2_4", cpu::SH_C2[4]),
        ("SH_C3_0", cpu::SH_C3[0]),
        ("SH_C3_1", cpu::SH_C3[1]),
        ("SH_C3_2", cpu::SH_C3[2]),
        ("SH_C3_3", cpu::SH_C3[3]),
        ("SH_C3_4", cpu::SH_C3[4]),
        ("SH_C3_5", cpu::SH_C3[5]),
        ("SH_C3_6", cpu::SH_C3[6]),
    ],
    params: params_layout!(ProjectParams {
        r0,
        r1,
        r2,
        campos,
        focal,
        lim,
        n,
        sh_deg,
        width,
        height,
        grid_x,
        grid_y,
        base,
        _p
    }),
});
pub static SPLAT_GATHER: Shader<EmitParams> = Shader::new(ShaderSpec {
    name: "splat_gather",
    source: include_str!("../../shaders/splat_gather.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(EmitParams {
        n,
        capacity,
        num_tiles,
        grid_x
    }),
});
pub static SPLAT_EMIT: Shader<EmitParams> = Shader::new(ShaderSpec {
    name: "splat_emit",
    source: include_str!("../../shaders/splat_emit.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(EmitParams {
        n,
        capacity,
        num_tiles,
        grid_x
    }),
});
pub static SPLAT_TILE_RANGES: Shader<RangeParams> = Shader::new(ShaderSpec {
    name: "splat_tile_ranges",
    source: include_str!("../../shaders/splat_tile_ranges.wgsl"),
    consts: &[("WG", 256)],
    floats: &[],
    params: params_layout!(RangeParams { n, num_tiles, _p }),
});
pub static SPLAT_RASTERIZE: Shader<RasterParams> = Shader::new(ShaderSpec {
    name: "splat_rasterize",
    source: include_str!("../../shaders/splat_rasterize.wgsl"),
    consts: &[("TILE", cpu::TILE)],
    floats: &[
        ("ALPHA_MIN", cpu::ALPHA_MIN),
        ("ALPHA_MAX", cpu::ALPHA_MAX),
        ("T_MIN", cpu::T_MIN),
    ],
    params: params_layout!(RasterParams {
        bg,
        width,
        height,
        grid_x,
        _p
    }),
});

/// The splatting shaders (the ops layer lists its own in `ops::SHADERS`).
pub static SHADERS: &[&ShaderSpec] = &[
    SPLAT_GATHER.spec(),
    SPLAT_PROJECT.spec(),
    SPLAT_EMIT.spec(),
    SPLAT_TILE_RANGES.spec(),
    SPLAT_RASTERIZE.spec(),
];

const WG: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ProjectParams {
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    campos: [f32; 4],
    focal: [f32; 4],
    lim: [f32; 4],
    n: u32,
    sh_deg: u32,
    width: u32,
    height: u32,
    grid_x: u32,
    grid_y: u32,
    base: u32,
    _p: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct EmitParams {
    pub n: u32,
    pub capacity: u32,
    pub num_tiles: u32,
    pub grid_x: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RangeParams {
    n: u32,
    num_tiles: u32,
    _p: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RasterParams {
    bg: [f32; 4],
    width: u32,
    height: u32,
    grid_x: u32,
    _p: u32,
}

/// One uploaded range of Gaussians: 3 vec4 each (\[mean, opacity\], \[scale, 0\], \[q\]) and their SH coefficients.
pub struct SceneChunk {
    pub start: usize,
    pub len: usize,
    pub gauss: Tensor,
    pub sh: Tensor,
}

/// A scene uploaded once, in chunks that each fit the adapter's storage-binding limit (1M degree-3 Gaussians have
/// 192 MB of SH, over WebGPU's default 128 MiB binding).
pub struct GpuScene {
    pub chunks: Vec<SceneChunk>,
    pub n: usize,
    pub sh_degree: u32,
    /// Intersection slots the next frame is recorded with: grows (never shrinks) when a frame overflows it.
    pub capacity: AtomicU32,
}

impl GpuScene {
    /// Validates (NaN, sizes) and uploads.
    pub fn upload(ctx: &Context, g: &Gaussians) -> Result<GpuScene> {
        g.validate()?;
        let n = g.len();
        if n >= (u32::MAX / 64) as usize {
            return Err(Error::input(format!(
                "{n} Gaussians is more than the renderer indexes"
            )));
        }
        let k3 = g.sh_coeffs() * 3;
        let per = (k3 * 4).max(48) as u64;
        let chunk = ((ctx.limits.max_storage_buffer_binding_size / per) as usize).clamp(1, 1 << 24);
        GpuScene::upload_chunked(ctx, g, chunk)
    }

    /// [`GpuScene::upload`] with at most `chunk` Gaussians per uploaded range (tests use small chunks).
    pub fn upload_chunked(ctx: &Context, g: &Gaussians, chunk: usize) -> Result<GpuScene> {
        g.validate()?;
        let n = g.len();
        let chunk = chunk.max(1);
        let k3 = g.sh_coeffs() * 3;
        let mut chunks = Vec::new();
        let mut start = 0;
        loop {
            let len = chunk.min(n - start);
            let mut packed = Vec::with_capacity(len.max(1) * 12);
            for i in start..start + len {
                let (m, s, q) = (g.means[i], g.scales[i], g.rotations[i]);
                packed.extend_from_slice(&[
                    m[0],
                    m[1],
                    m[2],
                    g.opacities[i],
                    s[0],
                    s[1],
                    s[2],
                    0.0,
                ]);
                packed.extend_from_slice(&q);
            }
            // Bindings are never empty.
            packed.resize(packed.len().max(12), 0.0);
            let mut sh = g.sh[start * k3..(start + len) * k3].to_vec();
            sh.resize(sh.len().max(1), 0.0);
            chunks.push(SceneChunk {
                start,
                len,
                gauss: ctx.upload_f32(&packed, &[len.max(1), 12])?,
                sh: ctx.upload_f32(&sh, &[sh.len()])?,
            });
            start += len;
            if start >= n {
                break;
            }
        }
        // A first guess of 4 tiles per Gaussian; a scene that needs more pays one retry on its first frame.
        let capacity = grown_capacity(n.saturating_mul(4).min(1 << 30) as u32);
        Ok(GpuScene {
            chunks,
            n,
            sh_degree: g.sh_degree,
            capacity: AtomicU32::new(capacity),
        })
    }
}

/// GPU milliseconds per kernel name.
pub type StageTimes = Vec<(String, f64)>;

/// Per-frame counters, for tests and the bench.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Tile–Gaussian intersections of the frame (the prefix sum's total, read back with the image).
    pub intersections: u32,
    pub tiles: u32,
    /// Intersection slots of the buffers the frame was rendered with (the scene's capacity after the frame).
    pub capacity: u32,
    /// Times the frame was recorded again because its intersections overflowed the capacity (0 in steady state).
    pub retries: u32,
}

/// Smallest intersection capacity: below it the buffers' size is noise and a retry would cost more than it saves.
pub const MIN_CAPACITY: u32 = 1 << 12;

/// The capacity that holds `total` intersections: the next power of two (at least [`MIN_CAPACITY`]), so a run whose
/// totals grow to T grows ⌈log₂(T / first capacity)⌉ times at most and holds under 2·T slots per buffer.
pub fn grown_capacity(total: u32) -> u32 {
    total
        .max(MIN_CAPACITY)
        .checked_next_power_of_two()
        .unwrap_or(1 << 31)
}

/// Renders `scene` from `cam` on the GPU.
pub fn render_gpu(
    ctx: &Context,
    scene: &GpuScene,
    cam: &Camera,
    opts: &RenderOptions,
) -> Result<RenderImage> {
    Ok(render_gpu_ex(ctx, scene, cam, opts, false)?.0)
}

/// Like [`render_gpu`]; with `profile`, also returns GPU milliseconds per kernel (summed over its dispatches, where
/// the adapter has timestamps, over both tries of a retried frame; a profiled frame reads its timestamps back in a
/// submission and readback of their own).
///
/// A frame is one submission and one readback. When its intersections exceed the scene's capacity (the first frame
/// of a scene, or a view that covers more of the screen than any before), the image is discarded, the capacity
/// grows to [`grown_capacity`] of the total read back with it, and the frame is recorded again: a second submission
/// and readback, O(log) times over a run (`FrameStats::retries`).
pub fn render_gpu_ex(
    ctx: &Context,
    scene: &GpuScene,
    cam: &Camera,
    opts: &RenderOptions,
    profile: bool,
) -> Result<(RenderImage, FrameStats, StageTimes)> {
    cam.validate()?;
    if !opts.background.iter().all(|v| v.is_finite()) {
        return Err(Error::input(format!(
            "background colour must be finite, got {:?}",
            opts.background
        )));
    }
    let max_elems = (ctx.limits.max_storage_buffer_binding_size / 4).min(u32::MAX as u64) as u32;
    let mut times: StageTimes = Vec::new();
    let mut retries = 0;
    loop {
        let capacity = scene.capacity.load(Ordering::Relaxed).clamp(1, max_elems);
        let (img, n_isect, t) = record_frame(ctx, scene, cam, opts, profile, capacity)?;
        for (name, ms) in t {
            match times.iter_mut().find(|(k, _)| *k == name) {
                Some(e) => e.1 += ms,
                None => times.push((name, ms)),
            }
        }
        if n_isect <= capacity {
            let (gx, gy) = tile_grid(cam.width, cam.height);
            let stats = FrameStats {
                intersections: n_isect,
                tiles: gx * gy,
                capacity,
                retries,
            };
            return Ok((img, stats, times));
        }
        // (A saturated scan reads u32::MAX and lands here too.)
        if n_isect > max_elems {
            return Err(Error::input(format!(
                "{n_isect} tile intersections exceed the adapter's buffer limit ({max_elems} elements); render \
                 smaller or with fewer/smaller Gaussians"
            )));
        }
        // After one growth the capacity holds this camera's total: a second retry would mean the GPU counted
        // differently for the same input.
        if retries > 0 {
            return Err(Error::Device(format!(
                "the renderer counted {n_isect} intersections after growing to {capacity}"
            )));
        }
        scene
            .capacity
            .fetch_max(grown_capacity(n_isect).min(max_elems), Ordering::Relaxed);
        retries += 1;
    }
}

/// Records and submits one frame over intersection buffers of `capacity` slots; returns the image, the frame's
/// intersection total (which may exceed `capacity`: then the tile stages were skipped, the image is the background
/// and the caller renders again) and the profile.
fn record_frame(
    ctx: &Context,
    scene: &GpuScene,
    cam: &Camera,
    opts: &RenderOptions,
    profile: bool,
    capacity: u32,
) -> Result<(RenderImage, u32, StageTimes)> {
    let (gx, gy) = tile_grid(cam.width, cam.height);
    let num_tiles = gx * gy;
    let n = scene.n as u32;
    let cfg = SortConfig::for_adapter(ctx);
    // Every dispatch of the frame: about 60 for the depth sort, 30 for the tile sort, a dozen others.
    let mut st = if profile {
        ctx.stage_profiled("render", 512)
    } else {
        ctx.stage("render")
    };

    // ---- project, depth sort, intersection offsets
    let nn = scene.n.max(1);
    let splats = st.alloc(&[nn, 12], DType::F32)?;
    let rects = st.alloc(&[nn, 4], DType::U32)?;
    let keys = st.alloc(&[nn], DType::U32)?;
    let vals = st.alloc(&[nn], DType::U32)?;
    let counts = st.alloc(&[nn], DType::U32)?;
    let w = cam.width as f32;
    let h = cam.height as f32;
    let pos = cam.position();
    let row = |i: usize| [cam.rot[i][0], cam.rot[i][1], cam.rot[i][2], cam.trans[i]];
    let pp = ProjectParams {
        r0: row(0),
        r1: row(1),
        r2: row(2),
        campos: [pos[0], pos[1], pos[2], 0.0],
        focal: [cam.fx, cam.fy, cam.cx, cam.cy],
        lim: [
            -1.3 * cam.cx / cam.fx,
            1.3 * (w - cam.cx) / cam.fx,
            -1.3 * cam.cy / cam.fy,
            1.3 * (h - cam.cy) / cam.fy,
        ],
        n,
        sh_deg: scene.sh_degree,
        width: cam.width,
        height: cam.height,
        grid_x: gx,
        grid_y: gy,
        base: 0,
        _p: 0,
    };
    let k = st.kernel(&SPLAT_PROJECT, "project", &[("WG", WG)])?;
    for c in &scene.chunks {
        let pc = ProjectParams {
            n: c.len as u32,
            base: c.start as u32,
            ..pp
        };
        let bufs = [&c.gauss, &c.sh, &splats, &rects, &keys, &vals, &counts];
        st.dispatch_linear(&k, &pc, &bufs, (c.len as u32).div_ceil(WG))?;
    }
    let (_, sorted_vals) = sort_pairs(&mut st, &keys, &vals, scene.n, 32, cfg)?;
    let sorted_counts = st.alloc(&[nn], DType::U32)?;
    let ep = EmitParams {
        n,
        capacity: 0,
        num_tiles,
        grid_x: gx,
    };
    let k = st.kernel(&SPLAT_GATHER, "gather_counts", &[("WG", WG)])?;
    st.dispatch_linear(
        &k,
        &ep,
        &[&sorted_vals, &counts, &sorted_counts],
        n.div_ceil(WG),
    )?;
    let (offsets, total) = exclusive_scan(&mut st, &sorted_counts, scene.n, cfg)?;
    // The total stays on the device and sizes the tile sort and the tile ranges. Over the capacity it becomes 0:
    // this frame will be recorded again, so it sorts nothing and rasterises empty tiles (the background) rather
    // than a clipped list.
    let live = indirect_args(&mut st, &total, capacity, OnOverflow::Empty, &[WG])?;

    // ---- emit (per Gaussian, writes past the capacity dropped), tile sort of the live count, ranges, rasterize
    let cap = capacity as usize;
    let isect_keys = st.alloc(&[cap], DType::U32)?;
    let isect_vals = st.alloc(&[cap], DType::U32)?;
    let ep = EmitParams {
        n,
        capacity,
        num_tiles,
        grid_x: gx,
    };
    let k = st.kernel(&SPLAT_EMIT, "emit", &[("WG", WG)])?;
    st.dispatch_linear(
        &k,
        &ep,
        &[
            &sorted_vals,
            &rects,
            &counts,
            &offsets,
            &isect_keys,
            &isect_vals,
        ],
        n.div_ceil(WG),
    )?;
    // Tile ids go up to num_tiles (the sentinel).
    let tile_bits = 32 - num_tiles.leading_zeros();
    let (tile_keys, tile_vals) = sort_pairs_counted(
        &mut st,
        &isect_keys,
        &isect_vals,
        &live.count,
        cap,
        tile_bits,
        cfg,
    )?;
    let ranges = st.alloc(&[num_tiles as usize, 2], DType::U32)?;
    let rp = RangeParams {
        n: capacity,
        num_tiles,
        _p: [0; 2],
    };
    let bufs = [&tile_keys, &ranges, &live.count];
    let k = st.kernel(&SPLAT_TILE_RANGES, "clear_ranges", &[("WG", WG)])?;
    st.dispatch_linear(&k, &rp, &bufs, num_tiles.div_ceil(WG))?;
    let k = st.kernel(&SPLAT_TILE_RANGES, "tile_ranges", &[("WG", WG)])?;
    st.dispatch_indirect(&k, &rp, &bufs, &live.args, IndirectArgs::at(0))?;
    let npx = (cam.width * cam.height) as usize;
    // Colour, depth and the intersection total in one allocation, so the frame comes back in one transfer; depth
    // starts at the adapter's storage-offset alignment, the total is the last word.
    let align = (ctx.limits.min_storage_buffer_offset_alignment as usize).max(4) / 4;
    let depth_at = (4 * npx).div_ceil(align) * align;
    let total_at = depth_at + npx;
    let image = st.alloc(&[total_at + 1], DType::F32)?;
    let rgba = Tensor {
        shape: [npx, 4].into(),
        ..image.clone()
    };
    let depth = Tensor {
        shape: [npx].into(),
        offset: image.offset + 4 * depth_at as u64,
        ..image.clone()
    };
    let bg = opts.background;
    let rp = RasterParams {
        bg: [bg[0], bg[1], bg[2], 0.0],
        width: cam.width,
        height: cam.height,
        grid_x: gx,
        _p: 0,
    };
    let k = st.kernel(&SPLAT_RASTERIZE, "rasterize", &[])?;
    st.dispatch(
        &k,
        &rp,
        &[&tile_vals, &ranges, &splats, &rgba, &depth],
        [gx, gy, 1],
    )?;
    let total_slot = Tensor {
        shape: [1].into(),
        dtype: DType::U32,
        offset: image.offset + 4 * total_at as u64,
        ..image.clone()
    };
    st.copy(&total, &total_slot)?;
    // The frame's one readback rides in its one submission.
    let rb = st.read_back(&image);
    let times = if profile {
        st.submit_profiled()?
    } else {
        st.submit()?;
        Vec::new()
    };

    let words: Vec<f32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb)?);
    let n_isect = words[total_at].to_bits();
    let rgba = &words[..4 * npx];
    let depth = words[depth_at..depth_at + npx].to_vec();
    let mut img = RenderImage {
        width: cam.width,
        height: cam.height,
        rgb: Vec::with_capacity(npx * 3),
        alpha: Vec::with_capacity(npx),
        depth,
    };
    for px in rgba.chunks_exact(4) {
        img.rgb.extend_from_slice(&px[..3]);
        img.alpha.push(px[3]);
    }
    Ok((img, n_isect, times))
}
