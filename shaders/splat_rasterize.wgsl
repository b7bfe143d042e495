// Gaussian splatting, stage 4: one 16×16 workgroup per tile, one thread per pixel, front to back over the tile's
// depth-sorted range. Splats are staged through workgroup memory in batches of TILE² (one per thread); the workgroup stops once every
// pixel is saturated (T would fall below 1e-4) or out of range. Mirrors `blend_pixel` in src/render/cpu.rs.
// Outputs: rgba (rgb composited over the background, alpha = 1 − T) and depth (Σ zαT).

struct Params {
    bg: vec4<f32>,
    width: u32,
    height: u32,
    grid_x: u32,
    _p: u32,
}

struct ProjSplat {
    xy: vec2<f32>,
    depth: f32,
    opacity: f32,
    conic: vec4<f32>,
    color: vec4<f32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> isect_vals: array<u32>;
@group(0) @binding(2) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> splats: array<ProjSplat>;
@group(0) @binding(4) var<storage, read_write> out_rgba: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_depth: array<f32>;

const BATCH: u32 = TILE * TILE; // one splat per thread and batch
// TILE, ALPHA_MIN, ALPHA_MAX and T_MIN come from Rust (render::cpu), the CPU reference's own values.

var<workgroup> batch: array<ProjSplat, BATCH>;
var<workgroup> n_done: atomic<u32>;
var<workgroup> tile_range: vec2<u32>;

@compute @workgroup_size(TILE, TILE)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let tile = wid.y * p.grid_x + wid.x;
    let px = wid.x * TILE + lid3.x;
    let py = wid.y * TILE + lid3.y;
    let inside = px < p.width && py < p.height;
    let pixf = vec2<f32>(f32(px), f32(py));
    var t = 1.0;
    var c = vec3<f32>(0.0);
    var depth = 0.0;
    var done = !inside;
    if (lid == 0u) {
        atomicStore(&n_done, 0u);
        tile_range = ranges[tile];
    }
    // Through workgroup memory so the loop bounds are provably uniform (storage reads are not, to WGSL).
    let range = workgroupUniformLoad(&tile_range);
    if (done) {
        atomicAdd(&n_done, 1u);
    }
    var start = range.x;
    loop {
        // Uniform exit: every thread reads the same count after the barrier inside workgroupUniformLoad.
        let finished = workgroupUniformLoad(&n_done);
        if (start >= range.y || finished >= BATCH) {
            break;
        }
        let idx = start + lid;
        if (idx < range.y) {
            batch[lid] = splats[isect_vals[idx]];
        }
        workgroupBarrier();
        let cnt = min(BATCH, range.y - start);
        if (!done) {
            for (var j = 0u; j < cnt; j++) {
                let s = batch[j];
                let d = s.xy - pixf;
                let power = -0.5 * (s.conic.x * d.x * d.x + s.conic.z * d.y * d.y) - s.conic.y * d.x * d.y;
                if (power > 0.0) {
                    continue;
                }
                let alpha = min(ALPHA_MAX, s.opacity * exp(power));
                if (alpha < ALPHA_MIN) {
                    continue;
                }
                let test_t = t * (1.0 - alpha);
                if (test_t < T_MIN) {
                    done = true;
                    atomicAdd(&n_done, 1u);
                    break;
                }
                let w = alpha * t;
                c += s.color.xyz * w;
                depth += s.depth * w;
                t = test_t;
            }
        }
        start += BATCH;
        // The batch is reused next iteration: wait until everyone has finished reading it.
        workgroupBarrier();
    }
    if (inside) {
        let o = py * p.width + px;
        out_rgba[o] = vec4<f32>(c + t * p.bg.xyz, 1.0 - t);
        out_depth[o] = depth;
    }
}
