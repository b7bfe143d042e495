//! The ranking tail of the geometric grasp checks on the GPU (`shaders/grasp_rank.wgsl`): from the network's grasp
//! rows and the scorer's per-candidate results (`ops::grasp_candidates` + `ops::grasp_score`), the final ranked
//! grasps and the post-processing counts in one small buffer, so a frame reads back a few KiB instead of every
//! candidate. The CPU reference is `grasp::score_gpu::postprocess_scored` (`best_variants` +
//! `postprocess::postprocess_ranked`); `grasp::score_gpu::grasp_rank` is the domain-level entry (PostOptions in,
//! `Kept` out) on top of this op.
//!
//! Passes, all recorded into the caller's stage:
//! 1. `rank_best`, one thread per grasp row: finiteness, mask, threshold, the best passing variant by
//!    `combined_score` (ties keep the earlier variant), the pose NMS compares, and a sort pair.
//! 2. `ops::radix_sort::sort_pairs` on a 32-bit key: the complement of the f32 `total_cmp` order of the score (the
//!    confidence for a row with no passing variant), so the ascending stable LSD sort is the CPU's stable
//!    descending `sort_by(total_cmp)` bit for bit, ties in row order. A radix sort rather than a workgroup bitonic
//!    sort: the row count is the network's sample count, any size (2048 at full size), and the radix sort is
//!    stable by construction where a bitonic one needs the index folded into the key; 8 passes over 2048 keys are
//!    a few dozen small dispatches.
//! 3. `rank_select`, one workgroup: the counts and the pool (rows on the mask, or every finite row when none is),
//!    the ranked list (the passing grasps, then the fallbacks: the checked ones below the threshold, or when none
//!    passed the checks the unchecked network grasps that fit the hand) compacted in sorted order by a workgroup
//!    scan (each thread a contiguous segment), greedy NMS over the whole list (so `after_nms` counts every
//!    survivor), and the first `cap` rows. The NMS goes 32 entries at a time: the threads test the block against
//!    every survivor so far and against its own earlier entries in parallel, into bit masks, and one thread
//!    resolves the block in order from the bits: the CPU's greedy result with a few barriers per 32 entries
//!    instead of two per entry (llvmpipe, 2048 rows × 9 variants: 54 → 15-20 ms). On llvmpipe the one
//!    workgroup runs on one core, so the tail (~25 ms) stays slower there than the CPU's (~5-10 ms with the 2 MB
//!    download); without NMS it is ~3.5 ms. The gain is the readback (2.1 MB → 1.3 KB at top-k 10).
//!
//! Output: `RANK_HEADER` u32 (row count, the counts, the capacity), then `RANK_STRIDE` words per row (f32 as bits):
//! index, code (`RankCode`), pose row-major 4×4, width, score, confidence, contact (3), terms (antipodal, support,
//! centroid, upright, level). `unpack_rank` checks it.
//!
//! Accuracy: everything but the score is copied or computed with the CPU's operation order (NMS distances and
//! rotation traces, widths, contacts); the NMS angle bound is a cosine found on the host with Rust's own `acos`
//! (`cos_bound`), so the GPU's loose `acos` never decides. The score's `powf` is the GPU's `pow`, a few ulps from
//! Rust's (relative ~1e-6; the tests bound it at 1e-5), so two scores within that bound may come out in either
//! order, and a variant within it of another may be picked instead. An NMS decision within an ulp of the distance
//! or angle bound may still differ where the adapter fuses a multiply-add the CPU rounds twice.

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::ops::build_grasps::GRASP_STRIDE;
use crate::ops::grasp_candidates::{CAND_STRIDE, POSE_OFFSET};
use crate::ops::grasp_score::{Status, SCORE_STRIDE};
use crate::ops::radix_sort::{sort_pairs, SortConfig};
use crate::params_layout;
use crate::{Error, Result};

/// u32 per row of the per-grasp scratch (flags, best candidate, score, TCP, rotation).
pub const INFO_STRIDE: usize = 16;
/// u32 of the output's header (the counts).
pub const RANK_HEADER: usize = 16;
/// u32 per output row.
pub const RANK_STRIDE: usize = 32;
/// Threads of the per-row pass and of the one workgroup of the selection (default; `auto_wg` picks).
pub const WG: u32 = 256;
/// Rows are packed with a 2-bit code into one u32 of the list, and the NMS pairs of a block (32 × survivors) must
/// fit a u32.
pub const MAX_ROWS: usize = 1 << 26;
/// `postprocess::weighted`'s floor.
pub const MIN_TERM: f32 = 1e-6;

/// Why an output row is in the list (`Kept::fallback`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum RankCode {
    /// Passed the checks with a confidence above the threshold.
    Passed = 0,
    /// Passed the checks below the threshold.
    BelowThreshold = 1,
    /// Not checked: the network's own grasp (no grasp of the pool passed the checks).
    Unchecked = 2,
}

/// The ranking's options, as plain numbers (the grasp layer fills them from `PostOptions` / `GeoOptions`).
#[derive(Clone, Debug)]
pub struct RankOptions {
    pub threshold: Option<f32>,
    /// Apply the sample mask (when one is given).
    pub mask_filter: bool,
    pub fallback: bool,
    pub nms: bool,
    pub nms_dist: f32,
    pub nms_angle_deg: f32,
    /// Rows kept (0: all).
    pub top_k: usize,
    /// Exponents of conf, antipodal, support, centroid, upright, level, narrow, view (`combined_score`).
    pub weights: [f32; 8],
    /// The hand's opening and TCP depth.
    pub max_opening: f32,
    pub tcp_depth: f32,
    /// Towards the camera (`SceneGeometry::view`).
    pub view: Option<[f32; 3]>,
}

/// The tensors the ranking reads.
pub struct RankInputs<'a> {
    /// [rows, GRASP_STRIDE] f32: the network's grasp rows.
    pub grasps: &'a Tensor,
    /// The scorer's results for the first `n_scored` rows × `n_variants`, candidate-major: candidates
    /// [·, CAND_STRIDE] f32, status [·] u32, values [·, SCORE_STRIDE] f32.
    pub candidates: &'a Tensor,
    pub status: &'a Tensor,
    pub values: &'a Tensor,
    pub n_scored: usize,
    pub n_variants: usize,
    /// [rows] u32, non-zero = on the target.
    pub mask: Option<&'a Tensor>,
}

/// Output rows for `rows` grasp rows and `top_k` (0: all).
pub fn capacity(rows: usize, top_k: usize) -> usize {
    if top_k > 0 {
        top_k.min(rows)
    } else {
        rows
    }
}

/// Threads of the selection workgroup: fewer on a software adapter, where every barrier is emulated.
pub fn auto_wg(ctx: &crate::gpu::Context) -> u32 {
    if ctx.software_forms() {
        64
    } else {
        WG
    }
}

pub static GRASP_RANK: Shader<RankParams> = Shader::new(ShaderSpec {
    name: "grasp_rank",
    source: include_str!("../../shaders/grasp_rank.wgsl"),
    consts: &[
        ("WG", WG),
        ("SELECT", 0),
        ("GRASP_STRIDE", GRASP_STRIDE as u32),
        ("POSE_OFFSET", POSE_OFFSET as u32),
        ("CAND_STRIDE", CAND_STRIDE as u32),
        ("SCORE_STRIDE", SCORE_STRIDE as u32),
        ("INFO_STRIDE", INFO_STRIDE as u32),
        ("RANK_HEADER", RANK_HEADER as u32),
        ("RANK_STRIDE", RANK_STRIDE as u32),
        ("STATUS_OK", Status::Ok as u32),
    ],
    floats: &[("MIN_TERM", MIN_TERM)],
    params: params_layout!(RankParams {
        rows,
        n_scored,
        nv,
        cap,
        has_thr,
        use_mask,
        fallback,
        nms,
        has_view,
        threshold,
        max_opening,
        tcp_depth,
        nms_dist2,
        nms_cos,
        _a,
        _b,
        view,
        w_lo,
        w_hi
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RankParams {
    rows: u32,
    n_scored: u32,
    nv: u32,
    cap: u32,
    has_thr: u32,
    use_mask: u32,
    fallback: u32,
    nms: u32,
    has_view: u32,
    threshold: f32,
    max_opening: f32,
    tcp_depth: f32,
    nms_dist2: f32,
    nms_cos: f32,
    _a: u32,
    _b: u32,
    view: [f32; 4],
    w_lo: [f32; 4],
    w_hi: [f32; 4],
}

/// The least f32 cosine c in [−1, 1] with `c.acos().to_degrees() < angle_deg` (2 when there is none): the NMS
/// angle test of `postprocess::rotation_angle_deg` as a comparison of the clamped cosine, exact for Rust's f32
/// `acos` (monotonic), so the kernel needs no `acos` of its own (Vulkan bounds it only loosely: llvmpipe's is off by
/// ~1e-4° near 20°). A bisection over the f32 values between −1 and 1 in their order.
pub fn cos_bound(angle_deg: f32) -> f32 {
    let within = |c: f32| c.acos().to_degrees() < angle_deg;
    if !within(1.0) {
        return 2.0;
    }
    if within(-1.0) {
        return -1.0;
    }
    // f32 ↔ u32 in f32 order (total_cmp's).
    let ord = |x: f32| {
        let b = x.to_bits();
        if b >> 31 == 1 {
            !b
        } else {
            b | 0x8000_0000
        }
    };
    let val = |k: u32| f32::from_bits(if k >> 31 == 1 { k & 0x7fff_ffff } else { !k });
    // within(val(lo)) is false, within(val(hi)) true.
    let (mut lo, mut hi) = (ord(-1.0), ord(1.0));
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if within(val(mid)) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    val(hi)
}

fn check(t: &Tensor, what: &str, dtype: DType, numel: usize) -> Result<()> {
    if t.dtype != dtype || t.numel() < numel {
        return Err(Error::shape(
            "grasp_rank",
            format!(
                "{what} {:?} {:?}: expected at least {numel} {dtype:?} elements",
                t.shape, t.dtype
            ),
        ));
    }
    Ok(())
}

/// Record the ranking into `st`; returns the output [RANK_HEADER + capacity·RANK_STRIDE] u32 (nothing is read back).
pub fn grasp_rank(st: &mut Stage, inp: &RankInputs, ro: &RankOptions) -> Result<Tensor> {
    let g = inp.grasps;
    let rows = g.numel() / GRASP_STRIDE;
    if g.dtype != DType::F32 || g.numel() != rows * GRASP_STRIDE || rows >= MAX_ROWS {
        return Err(Error::shape(
            "grasp_rank",
            format!(
                "grasps {:?} {:?}: expected fewer than {MAX_ROWS} f32 rows of {GRASP_STRIDE}",
                g.shape, g.dtype
            ),
        ));
    }
    if inp.n_scored > rows {
        return Err(Error::shape(
            "grasp_rank",
            format!("{} scored rows of {rows} grasp rows", inp.n_scored),
        ));
    }
    let nc = inp.n_scored * inp.n_variants;
    check(inp.candidates, "candidates", DType::F32, nc * CAND_STRIDE)?;
    check(inp.status, "status", DType::U32, nc)?;
    check(inp.values, "values", DType::F32, nc * SCORE_STRIDE)?;
    if let Some(m) = inp.mask {
        check(m, "sample mask", DType::U32, rows)?;
    }
    if !(ro.max_opening.is_finite() && ro.max_opening > 0.0) {
        return Err(Error::kernel(
            "grasp_rank",
            format!(
                "hand opening {} m: expected a positive width",
                ro.max_opening
            ),
        ));
    }
    let cap = capacity(rows, ro.top_k);
    let wg = auto_wg(st.ctx());
    let kb = st.kernel(&GRASP_RANK, "rank_best", &[("WG", wg), ("SELECT", 0)])?;
    let ks = st.kernel(&GRASP_RANK, "rank_select", &[("WG", wg), ("SELECT", 1)])?;
    let w = ro.weights;
    let v = ro.view.unwrap_or([0.0; 3]);
    let p = RankParams {
        rows: rows as u32,
        n_scored: inp.n_scored as u32,
        nv: inp.n_variants as u32,
        cap: cap as u32,
        has_thr: ro.threshold.is_some() as u32,
        use_mask: (ro.mask_filter && inp.mask.is_some()) as u32,
        fallback: ro.fallback as u32,
        nms: ro.nms as u32,
        has_view: ro.view.is_some() as u32,
        threshold: ro.threshold.unwrap_or(0.0),
        max_opening: ro.max_opening,
        tcp_depth: ro.tcp_depth,
        nms_dist2: ro.nms_dist * ro.nms_dist,
        nms_cos: cos_bound(ro.nms_angle_deg),
        _a: 0,
        _b: 0,
        view: [v[0], v[1], v[2], 0.0],
        w_lo: [w[0], w[1], w[2], w[3]],
        w_hi: [w[4], w[5], w[6], w[7]],
    };
    let n1 = rows.max(1);
    let info = st.alloc(&[n1, INFO_STRIDE], DType::U32)?;
    let keys = st.alloc(&[n1], DType::U32)?;
    let vals = st.alloc(&[n1], DType::U32)?;
    let list = st.alloc(&[n1], DType::U32)?;
    let out = st.alloc(&[RANK_HEADER + cap * RANK_STRIDE], DType::U32)?;
    let surv = st.alloc(&[n1, 4], DType::F32)?;
    // Stand-ins that are read by nothing, from buffers the per-row pass does not write: the mask when use_mask
    // is off, and the scorer's outputs when no row is scored (an empty buffer cannot be bound).
    let mask = inp.mask.unwrap_or(&list);
    let cand = if nc > 0 { inp.candidates } else { g };
    let status = if nc > 0 { inp.status } else { &list };
    let values = if nc > 0 { inp.values } else { g };
    let order = if rows > 0 {
        st.dispatch_linear(
            &kb,
            &p,
            &[g, cand, status, values, mask, &info, &keys, &vals],
            (rows as u32).div_ceil(wg),
        )?;
        let cfg = SortConfig::for_adapter(st.ctx());
        sort_pairs(st, &keys, &vals, rows, 32, cfg)?.1
    } else {
        vals.clone()
    };
    st.dispatch(
        &ks,
        &p,
        &[g, cand, values, &info, &order, &list, &out, &surv],
        [1, 1, 1],
    )?;
    Ok(out)
}

/// One output row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RankedRow {
    pub index: usize,
    pub code: RankCode,
    pub pose: [f32; 16],
    pub width: f32,
    pub score: f32,
    pub confidence: f32,
    /// Zero for `RankCode::Unchecked`.
    pub contact: [f32; 3],
    /// antipodal, support, centroid, upright, level; zero for `RankCode::Unchecked`.
    pub terms: [f32; 5],
}

/// The output's counts (`PostStats`' fields).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RankCounts {
    pub candidates: usize,
    pub after_threshold: usize,
    pub after_mask: usize,
    pub after_collision: usize,
    pub after_nms: usize,
    pub kept: usize,
    pub geometric_ok: usize,
    pub none_above_threshold: bool,
    pub none_collision_free: bool,
    pub fallback: usize,
}

fn bad(msg: String) -> Error {
    Error::kernel("grasp_rank", msg)
}

/// The rows and counts of a downloaded `grasp_rank` output, checked: the row count within the buffer and the
/// capacity, the counts consistent with each other and with the rows, every index within the grasp rows, every
/// code known.
pub fn unpack_rank(words: &[u32]) -> Result<(Vec<RankedRow>, RankCounts)> {
    if words.len() < RANK_HEADER {
        return Err(bad(format!(
            "output of {} words: expected a header of {RANK_HEADER}",
            words.len()
        )));
    }
    let h = &words[..RANK_HEADER];
    let count = h[0] as usize;
    let cap = h[11] as usize;
    let room = (words.len() - RANK_HEADER) / RANK_STRIDE;
    if count > cap || cap > room {
        return Err(bad(format!(
            "{count} rows for a capacity of {cap} in a buffer of {room} rows"
        )));
    }
    let flag = |v: u32, what: &str| match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(bad(format!("{what} flag {v:#x}"))),
    };
    let c = RankCounts {
        candidates: h[1] as usize,
        after_threshold: h[2] as usize,
        after_mask: h[3] as usize,
        after_collision: h[4] as usize,
        after_nms: h[5] as usize,
        kept: h[6] as usize,
        geometric_ok: h[7] as usize,
        none_above_threshold: flag(h[8], "none_above_threshold")?,
        none_collision_free: flag(h[9], "none_collision_free")?,
        fallback: h[10] as usize,
    };
    let consistent = c.kept == count
        && c.after_mask <= c.after_threshold
        && c.after_threshold <= c.candidates
        && c.after_collision <= c.geometric_ok
        && c.geometric_ok <= c.candidates
        && c.after_nms <= c.candidates
        && count <= c.after_nms
        && c.fallback <= count
        && c.none_above_threshold == (c.after_collision == 0)
        && c.none_collision_free == (c.geometric_ok == 0);
    if !consistent {
        return Err(bad(format!("inconsistent counts {c:?} for {count} rows")));
    }
    let f = |w: u32| f32::from_bits(w);
    let mut rows = Vec::with_capacity(count);
    let mut fallbacks = 0;
    for r in 0..count {
        let w = &words[RANK_HEADER + r * RANK_STRIDE..RANK_HEADER + (r + 1) * RANK_STRIDE];
        let index = w[0] as usize;
        if index >= c.candidates {
            return Err(bad(format!(
                "row {r}: index {index} of {} grasps",
                c.candidates
            )));
        }
        let code = match w[1] {
            0 => RankCode::Passed,
            1 => RankCode::BelowThreshold,
            2 => RankCode::Unchecked,
            v => return Err(bad(format!("row {r}: code {v:#x}"))),
        };
        fallbacks += (code != RankCode::Passed) as usize;
        let mut pose = [0f32; 16];
        for (k, p) in pose.iter_mut().enumerate() {
            *p = f(w[2 + k]);
        }
        rows.push(RankedRow {
            index,
            code,
            pose,
            width: f(w[18]),
            score: f(w[19]),
            confidence: f(w[20]),
            contact: [f(w[21]), f(w[22]), f(w[23])],
            terms: [f(w[24]), f(w[25]), f(w[26]), f(w[27]), f(w[28])],
        });
    }
    if fallbacks != c.fallback {
        return Err(bad(format!(
            "{fallbacks} fallback rows, the header says {}",
            c.fallback
        )));
    }
    Ok((rows, c))
}
