// Perspective warp of a premultiplied RGBA8 image through a homography, with Pillow's antialiased bicubic
// (a = −0.5, support 2·fs, weights divided by their sum): the arithmetic of TGS's condition resize
// (ops::warp has the conventions). Pixel-edge coordinates: output pixel (i, j) samples the source at
// q = H·(j + ½, i + ½, 1) (divided by its w); the taps are the source pixels whose centres lie within 2·fs of q,
// outside the image transparent black with their weight kept. One invocation per output pixel (4 channels);
// linear workgroup index wid.x + wid.y·nwg.x. Host constants: WG, A (ops::warp::PILLOW_A).

struct Params {
    h0: vec4<f32>,  // rows of H (xyz)
    h1: vec4<f32>,
    h2: vec4<f32>,
    w: u32,         // source size
    h: u32,
    wo: u32,        // output size
    ho: u32,
    fs: vec2<f32>,  // filter scale per source axis (≥ 1)
    _p: vec2<u32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<u32>;        // one RGBA8 pixel per word
@group(0) @binding(2) var<storage, read_write> y: array<f32>;    // [ho, wo, 4]

fn cubic(t: f32) -> f32 {
    let x = abs(t);
    if (x < 1.0) { return ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0; }
    if (x < 2.0) { return (((x - 5.0) * x + 8.0) * x - 4.0) * A; }
    return 0.0;
}

fn texel(c: i32, r: i32) -> vec4<f32> {
    if (c < 0 || r < 0 || c >= i32(p.w) || r >= i32(p.h)) { return vec4<f32>(0.0); }
    let v = src[u32(r) * p.w + u32(c)];
    return vec4<f32>(f32(v & 255u), f32((v >> 8u) & 255u), f32((v >> 16u) & 255u), f32(v >> 24u));
}

@compute @workgroup_size(WG)
fn warp(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    if (i >= p.wo * p.ho) { return; }
    let d = vec3<f32>(f32(i % p.wo) + 0.5, f32(i / p.wo) + 0.5, 1.0);
    let hw = dot(p.h2.xyz, d);
    var acc = vec4<f32>(0.0);
    if (hw > 0.0) {
        let q = vec2<f32>(dot(p.h0.xyz, d), dot(p.h1.xyz, d)) / hw;
        let sup = 2.0 * p.fs;
        let lo = vec2<i32>(ceil(q - 0.5 - sup));
        let hi = vec2<i32>(floor(q - 0.5 + sup));
        var sx = 0.0;
        for (var c = lo.x; c <= hi.x; c++) { sx += cubic((f32(c) + 0.5 - q.x) / p.fs.x); }
        var sy = 0.0;
        for (var r = lo.y; r <= hi.y; r++) {
            let wy = cubic((f32(r) + 0.5 - q.y) / p.fs.y);
            sy += wy;
            if (r < 0 || r >= i32(p.h)) { continue; }
            var row = vec4<f32>(0.0);
            for (var c = lo.x; c <= hi.x; c++) {
                row += cubic((f32(c) + 0.5 - q.x) / p.fs.x) * texel(c, r);
            }
            acc += wy * row;
        }
        let norm = sx * sy;
        acc = select(vec4<f32>(0.0), acc / norm, norm != 0.0);
    }
    let o = i * 4u;
    y[o] = acc.x;
    y[o + 1u] = acc.y;
    y[o + 2u] = acc.z;
    y[o + 3u] = acc.w;
}
