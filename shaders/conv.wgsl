// Convolutions. `im2col` unfolds an NCHW image [B, C, H, W] into rows [B·Ho·Wo, C·KH·KW] (column order
// c·KH·KW + ky·KW + kx, the flattening of PyTorch's Conv2d weight [out, in, kh, kw]); a matmul with that weight
// then gives channels-last output tokens (the patch embedding). Zero padding outside the image.
// `conv_transpose2d` is a gather form of PyTorch's ConvTranspose2d (weight [in, out, kh, kw], no output padding):
// out[b, o, oy, ox] = bias[o] + Σ_{i, ky, kx} x[b, i, iy, ix] · w[i, o, ky, kx] where oy = iy·s − pad + ky.
// Input strides are parameters so it can read NCHW or channels-last tokens; output is NCHW.
// One invocation per output element; linear workgroup index wid.x + wid.y·nwg.x. Host constant: WG.

struct Params {
    b: u32,
    cin: u32,
    h: u32,
    w: u32,
    cout: u32,
    ho: u32,
    wo: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    pad: u32,
    has_bias: u32,
    x_bs: u32,   // input batch stride (elements)
    x_cs: u32,   // input channel stride
    x_ps: u32,   // input pixel stride (pixel = iy·W + ix)
    _p0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid.x;
}

// (ox, oy, o, b) of element i of an NCHW output [B, Cout, Ho, Wo].
fn out_coords(i: u32) -> vec4<u32> {
    return vec4<u32>(i % p.wo, (i / p.wo) % p.ho, (i / (p.wo * p.ho)) % p.cout, i / (p.wo * p.ho * p.cout));
}

// im2col: binds x, wt and bias (unused by this entry; the host binds x there), y = cols.
@compute @workgroup_size(WG)
fn im2col(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_id(wid, nwg, lid);
    let kk = p.kh * p.kw;
    let ncol = p.cin * kk;
    let total = p.b * p.ho * p.wo * ncol;
    if (i >= total) { return; }
    let col = i % ncol;
    let row = i / ncol;
    let c = col / kk;
    let ky = (col % kk) / p.kw;
    let kx = col % p.kw;
    let ox = row % p.wo;
    let oy = (row / p.wo) % p.ho;
    let bi = row / (p.wo * p.ho);
    // Signed arithmetic for the padded border.
    let iy = i32(oy * p.stride + ky) - i32(p.pad);
    let ix = i32(ox * p.stride + kx) - i32(p.pad);
    var v = 0.0;
    if (iy >= 0 && ix >= 0 && iy < i32(p.h) && ix < i32(p.w)) {
        v = x[bi * p.x_bs + c * p.x_cs + (u32(iy) * p.w + u32(ix)) * p.x_ps];
    }
    y[i] = v;
}

@compute @workgroup_size(WG)
fn conv_transpose2d(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_id(wid, nwg, lid);
    if (i >= p.b * p.cout * p.ho * p.wo) { return; }
    let at = out_coords(i);
    let ox = at.x;
    let oy = at.y;
    let o = at.z;
    let bi = at.w;
    var acc = 0.0;
    if (p.has_bias != 0u) { acc = bias[o]; }
    // Only taps with ky ≡ oy + pad (mod stride) contribute: start at that phase and step by the stride, so every
    // invocation runs the same short loop (no per-tap divergent skips; k = s gives exactly one tap per axis).
    let ty0 = oy + p.pad;
    let tx0 = ox + p.pad;
    let wcs = p.cout * p.kh * p.kw;
    for (var ky = ty0 % p.stride; ky < p.kh && ky <= ty0; ky += p.stride) {
        let iy = (ty0 - ky) / p.stride;
        if (iy >= p.h) { continue; }
        for (var kx = tx0 % p.stride; kx < p.kw && kx <= tx0; kx += p.stride) {
            let ix = (tx0 - kx) / p.stride;
            if (ix >= p.w) { continue; }
            let xb = bi * p.x_bs + (iy * p.w + ix) * p.x_ps;
            let wb = (o * p.kh + ky) * p.kw + kx;
            for (var c = 0u; c < p.cin; c++) {
                acc = fma(x[xb + c * p.x_cs], wt[c * wcs + wb], acc);
            }
        }
    }
    y[i] = acc;
}

// pixel_shuffle: the scatter half of ConvTranspose2d with kernel = stride and no padding, after the matmul
// cols [B·H·W, Cin] · W'ᵀ gave every input pixel its own kh×kw output patch: binds x = that product
// [B·H·W, Cout·kh·kw] (column (o·kh + dy)·kw + dx) and writes y[b, o, iy·kh + dy, ix·kw + dx] (+ bias[o]).
@compute @workgroup_size(WG)
fn pixel_shuffle(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = linear_id(wid, nwg, lid);
    if (i >= p.b * p.cout * p.ho * p.wo) { return; }
    let at = out_coords(i);
    let ox = at.x;
    let oy = at.y;
    let o = at.z;
    let bi = at.w;
    let row = (bi * p.h + oy / p.kh) * p.w + ox / p.kw;
    let col = (o * p.kh + oy % p.kh) * p.kw + ox % p.kw;
    var v = x[row * (p.cout * p.kh * p.kw) + col];
    if (p.has_bias != 0u) { v += bias[o]; }
    y[i] = v;
}
