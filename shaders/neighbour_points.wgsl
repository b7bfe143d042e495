// The obstacles a segmented frame's crop `own` sees besides its own object: every other crop's network cloud,
// moved into crop `own`'s network frame. Each crop's cloud is centred on its own mean m_j, so a point p of crop j
// is p + (m_j − m_own) there; the difference is taken first, in f32, as the CPU reference does.
// The clouds and the means live in per-crop slots of the frame's result (or scratch) buffers: crop j's cloud at
// word j·cloud_stride + cloud_word, its mean (x, y, z) at j·mean_stride + mean_word.
// Output: out[(j' · n + i) · 3 ..] for the j'-th other crop in crop order, point i.
// Host constants: WG.

struct Params {
    n: u32,
    crops: u32,
    own: u32,
    cloud_stride: u32,
    cloud_word: u32,
    mean_stride: u32,
    mean_word: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> clouds: array<f32>;
@group(0) @binding(2) var<storage, read> means: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

fn mean_of(j: u32) -> vec3<f32> {
    let b = j * p.mean_stride + p.mean_word;
    return vec3<f32>(means[b], means[b + 1u], means[b + 2u]);
}

@compute @workgroup_size(WG)
fn neighbour_points(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = gid.x + gid.y * nwg.x * WG;
    if (t >= (p.crops - 1u) * p.n) {
        return;
    }
    let slot = t / p.n;
    let i = t % p.n;
    let j = select(slot, slot + 1u, slot >= p.own);
    let d = mean_of(j) - mean_of(p.own);
    let b = j * p.cloud_stride + p.cloud_word + 3u * i;
    out[3u * t] = clouds[b] + d.x;
    out[3u * t + 1u] = clouds[b + 1u] + d.y;
    out[3u * t + 2u] = clouds[b + 2u] + d.z;
}
