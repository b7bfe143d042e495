// Bilinear and bicubic resampling with PyTorch's align_corners=False semantics (no antialiasing).
// Source coordinate of output index i: src = (i + 0.5)·scale − 0.5, where scale = in/out for a size-based resize and
// 1/scale_factor when PyTorch is given a scale factor (the DINOv2 position-embedding interpolation, spec §3.2).
// Bilinear clamps src at 0 and uses taps floor(src), floor(src)+1 (clamped to the last index); bicubic
// (upsample_bicubic2d, A = −0.75) uses taps floor(src)−1 .. floor(src)+2 clamped to [0, n − 1], no src clamp.
// Layout: planes [P, H, W] or channels-last [B, H, W, C] (P = B·C), the output in the input's layout.
// Entry `resample`: one invocation per output element; linear workgroup index wid.x + wid.y·nwg.x. Host
// constant: WG (and R, rows per invocation, for `resample_rows` at the end of the file).

struct Params {
    planes: u32,
    channels: u32,  // C of the channels-last layout (1 for planes)
    h: u32,
    w: u32,
    ho: u32,
    wo: u32,
    sy: f32,
    sx: f32,
    mode: u32,      // 0 bilinear, 1 bicubic
    chlast: u32,    // 0 planes, 1 channels-last
    _p: vec2<u32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// A, the bicubic coefficient, comes from Rust (ops::resample::CUBIC_A).
fn cc1(t: f32) -> f32 { return ((A + 2.0) * t - (A + 3.0)) * t * t + 1.0; }
fn cc2(t: f32) -> f32 { return ((A * t - 5.0 * A) * t + 8.0 * A) * t - 4.0 * A; }

// Input element at (iy, ix) of the plane starting at `base` (row stride rs, column stride cs), indices clamped to
// the image as PyTorch does. Offsets are computed once per output so this has no division and no layout branch.
fn at(base: u32, rs: u32, cs: u32, iy: i32, ix: i32) -> f32 {
    let yy = u32(clamp(iy, 0, i32(p.h) - 1));
    let xx = u32(clamp(ix, 0, i32(p.w) - 1));
    return x[base + yy * rs + xx * cs];
}

fn cubic_w(t: f32) -> vec4<f32> {
    return vec4<f32>(cc2(t + 1.0), cc1(t), cc1(1.0 - t), cc2(2.0 - t));
}

@compute @workgroup_size(WG)
fn resample(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_id) lid: vec3<u32>) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid.x;
    let total = p.planes * p.ho * p.wo;
    if (i >= total) { return; }
    // Output index in the chosen layout.
    var oy: u32;
    var ox: u32;
    var base: u32;
    var rs: u32;
    var cs: u32;
    if (p.chlast == 0u) {
        ox = i % p.wo;
        oy = (i / p.wo) % p.ho;
        base = (i / (p.wo * p.ho)) * p.h * p.w;
        rs = p.w;
        cs = 1u;
    } else {
        let c = i % p.channels;
        let pix = i / p.channels;
        ox = pix % p.wo;
        oy = (pix / p.wo) % p.ho;
        base = (pix / (p.wo * p.ho)) * p.h * p.w * p.channels + c;
        rs = p.w * p.channels;
        cs = p.channels;
    }
    var fy = (f32(oy) + 0.5) * p.sy - 0.5;
    var fx = (f32(ox) + 0.5) * p.sx - 0.5;
    var v = 0.0;
    if (p.mode == 0u) {
        fy = max(fy, 0.0);
        fx = max(fx, 0.0);
        let y0 = i32(floor(fy));
        let x0 = i32(floor(fx));
        let ly = fy - f32(y0);
        let lx = fx - f32(x0);
        // at() clamps y0 + 1 / x0 + 1 to the last row/column, as PyTorch does.
        v = (1.0 - ly) * ((1.0 - lx) * at(base, rs, cs, y0, x0) + lx * at(base, rs, cs, y0, x0 + 1))
            + ly * ((1.0 - lx) * at(base, rs, cs, y0 + 1, x0) + lx * at(base, rs, cs, y0 + 1, x0 + 1));
    } else {
        let y0 = i32(floor(fy));
        let x0 = i32(floor(fx));
        let wy = cubic_w(fy - f32(y0));
        let wx = cubic_w(fx - f32(x0));
        for (var a = 0; a < 4; a++) {
            let r = wx.x * at(base, rs, cs, y0 - 1 + a, x0 - 1) + wx.y * at(base, rs, cs, y0 - 1 + a, x0)
                + wx.z * at(base, rs, cs, y0 - 1 + a, x0 + 1) + wx.w * at(base, rs, cs, y0 - 1 + a, x0 + 2);
            v += wy[a] * r;
        }
    }
    y[i] = v;
}

// ---- Row form for software adapters (entry `resample_rows`) ----
// Dispatch [ceil(wo·C / WG), ceil(ho / R), images]: the output row and the image are uniform per workgroup, so the
// y taps and weights are computed once per row for the whole SIMD vector and no lane divides by the output size;
// each lane owns one column (x·C + c) for R consecutive rows, with its x taps and weights computed once. The
// horizontally filtered input rows are kept in named registers and shifted as the y window slides (2 rows for
// bilinear, 4 for bicubic): upsampling rereads nothing while y0 stays put, 2× downsampling reads half the rows.
// Host constants: WG, R.

// Horizontal filter of input row iy at this lane's taps (xa..xd, weights wx; bilinear uses xa, xb and wx.xy).
fn hrow(base: u32, rs: u32, iy: i32, xa: u32, xb: u32, xc: u32, xd: u32, wx: vec4<f32>) -> f32 {
    let r = base + u32(clamp(iy, 0, i32(p.h) - 1)) * rs;
    if (p.mode == 0u) { return wx.x * x[r + xa] + wx.y * x[r + xb]; }
    return wx.x * x[r + xa] + wx.y * x[r + xb] + wx.z * x[r + xc] + wx.w * x[r + xd];
}

@compute @workgroup_size(WG)
fn resample_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let q = wid.x * WG + lid.x;
    if (q >= p.wo * p.channels) { return; }
    let ox = q / p.channels;
    let c = q - ox * p.channels;
    let cs = p.channels;
    let rs = p.w * cs;
    let base = wid.z * p.h * rs + c;
    var fx = (f32(ox) + 0.5) * p.sx - 0.5;
    var wx: vec4<f32>;
    var x0: i32;
    if (p.mode == 0u) {
        fx = max(fx, 0.0);
        x0 = i32(floor(fx));
        let lx = fx - f32(x0);
        wx = vec4<f32>(1.0 - lx, lx, 0.0, 0.0);
    } else {
        x0 = i32(floor(fx)) - 1;
        wx = cubic_w(fx - f32(x0 + 1));
    }
    let last = i32(p.w) - 1;
    let xa = u32(clamp(x0, 0, last)) * cs;
    let xb = u32(clamp(x0 + 1, 0, last)) * cs;
    let xc = u32(clamp(x0 + 2, 0, last)) * cs;
    let xd = u32(clamp(x0 + 3, 0, last)) * cs;
    // h0..h3: filtered input rows cy, cy + 1, ... (clamped when read); cy far below any row at first.
    var cy = -1000000;
    var h0 = 0.0;
    var h1 = 0.0;
    var h2 = 0.0;
    var h3 = 0.0;
    let ostride = p.wo * cs;
    let obase = wid.z * p.ho * ostride + q;
    for (var r = 0u; r < R; r++) {
        let oy = wid.y * R + r;
        if (oy >= p.ho) { break; }
        var fy = (f32(oy) + 0.5) * p.sy - 0.5;
        var y0: i32;
        var wy: vec4<f32>;
        if (p.mode == 0u) {
            fy = max(fy, 0.0);
            y0 = i32(floor(fy));
            let ly = fy - f32(y0);
            wy = vec4<f32>(1.0 - ly, ly, 0.0, 0.0);
        } else {
            y0 = i32(floor(fy)) - 1;
            wy = cubic_w(fy - f32(y0 + 1));
        }
        // Uniform across the workgroup: slide the window by d rows, filtering only the rows that enter it.
        let d = y0 - cy;
        let taps = select(4, 2, p.mode == 0u);
        if (d != 0) {
            if (d == 1) {
                h0 = h1; h1 = h2; h2 = h3;
            } else if (d == 2) {
                h0 = h2; h1 = h3;
            } else if (d == 3) {
                h0 = h3;
            }
            let keep = select(max(taps - d, 0), 0, d < 0);
            if (keep <= 0) { h0 = hrow(base, rs, y0, xa, xb, xc, xd, wx); }
            if (keep <= 1) { h1 = hrow(base, rs, y0 + 1, xa, xb, xc, xd, wx); }
            if (keep <= 2 && taps == 4) { h2 = hrow(base, rs, y0 + 2, xa, xb, xc, xd, wx); }
            if (keep <= 3 && taps == 4) { h3 = hrow(base, rs, y0 + 3, xa, xb, xc, xd, wx); }
            cy = y0;
        }
        y[obase + oy * ostride] = wy.x * h0 + wy.y * h1 + wy.z * h2 + wy.w * h3;
    }
}
