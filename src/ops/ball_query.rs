//! Ball query (torch_cluster `radius` with the CUDA kernel's semantics): for each centre, the sources j with
//! ‖p_j − c‖² < r² (strict, f32, `fps::d2`), scanned in ascending index order, keeping the first `cap` (= the `cap`
//! lowest indices). No duplicate padding: a centre with fewer hits has fewer edges. Unused slots hold `PAD`.

use crate::ops::fps::d2;

/// Marks an unused neighbour slot.
pub const PAD: u32 = u32::MAX;

/// CPU reference: returns (indices m×cap, padded with `PAD`; counts m).
pub fn ball_query_cpu(src: &[f32], centres: &[f32], r2: f32, cap: usize) -> (Vec<u32>, Vec<u32>) {
    let n = src.len() / 3;
    let m = centres.len() / 3;
    let mut idx = vec![PAD; m * cap];
    let mut cnt = vec![0u32; m];
    for i in 0..m {
        let c = &centres[3 * i..3 * i + 3];
        let mut k = 0usize;
        for j in 0..n {
            if k == cap {
                break;
            }
            if d2(&src[3 * j..3 * j + 3], c) < r2 {
                idx[i * cap + k] = j as u32;
                k += 1;
            }
        }
        cnt[i] = k as u32;
    }
    (idx, cnt)
}

/// CPU reference of the padded edge list the GPU ball query writes: `edges_with_self_loop`, then source #i
/// repeated up to cap + 1 entries.
pub fn edges_padded_cpu(idx: &[u32], cnt: &[u32], cap: usize) -> Vec<u32> {
    let m = cnt.len();
    let mut out = Vec::with_capacity(m * (cap + 1));
    let mut e = Vec::new();
    for i in 0..m {
        edges_with_self_loop(idx, cnt, cap, i, &mut e);
        e.resize(cap + 1, i as u32);
        out.extend_from_slice(&e);
    }
    out
}

/// The edge set torch_geometric's PointNetConv uses with `add_self_loops=True` on this bipartite graph: the capped
/// ball set plus source #i for centre #i (the self-loop quirk: delete edges j == i, then add (i → i)).
pub fn edges_with_self_loop(idx: &[u32], cnt: &[u32], cap: usize, i: usize, out: &mut Vec<u32>) {
    out.clear();
    let row = &idx[i * cap..i * cap + cnt[i] as usize];
    out.extend(row.iter().copied().filter(|&j| j as usize != i));
    out.push(i as u32);
}

use crate::gpu::{DType, Shader, ShaderSpec, Stage, Tensor};
use crate::params_layout;
use crate::{Error, Result};

pub static BALL_QUERY: Shader<BqParams> = Shader::new(ShaderSpec {
    name: "ball_query",
    source: include_str!("../../shaders/ball_query.wgsl"),
    consts: &[("WG", 64)],
    floats: &[],
    params: params_layout!(BqParams {
        n,
        m,
        cap,
        _pad,
        r2
    }),
});

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BqParams {
    n: u32,
    m: u32,
    cap: u32,
    _pad: u32,
    r2: [f32; 4],
}

/// GPU ball query for three squared radii at once: (neighbours [3, m, cap] u32 padded with `PAD`, counts [3, m],
/// self-loop edge lists [3, m, cap + 1] padded by repeating source #i — see `edges_padded_cpu`).
pub fn ball_query3(
    st: &mut Stage,
    src: &Tensor,
    n: usize,
    centres: &Tensor,
    m: usize,
    r2: [f32; 3],
    cap: usize,
) -> Result<(Tensor, Tensor, Tensor)> {
    if src.numel() < 3 * n || centres.numel() < 3 * m || cap == 0 || m > n {
        return Err(Error::shape(
            "ball_query",
            format!("{n} sources, {m} centres, cap {cap}"),
        ));
    }
    let k = st.kernel(&BALL_QUERY, "ball_query", &[])?;
    let nbr = st.alloc(&[3, m, cap], DType::U32)?;
    let cnt = st.alloc(&[3, m], DType::U32)?;
    let edges = st.alloc(&[3, m, cap + 1], DType::U32)?;
    let p = BqParams {
        n: n as u32,
        m: m as u32,
        cap: cap as u32,
        _pad: 0,
        r2: [r2[0], r2[1], r2[2], 0.0],
    };
    st.dispatch_linear(
        &k,
        &p,
        &[src, centres, &nbr, &cnt, &edges, src],
        (m as u32).div_ceil(64),
    )?;
    Ok((nbr, cnt, edges))
}
