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

/// The edge set torch_geometric's PointNetConv uses with `add_self_loops=True` on this bipartite graph: the capped
/// ball set plus source #i for centre #i (the self-loop quirk: delete edges j == i, then add (i → i)).
pub fn edges_with_self_loop(idx: &[u32], cnt: &[u32], cap: usize, i: usize, out: &mut Vec<u32>) {
    out.clear();
    let row = &idx[i * cap..i * cap + cnt[i] as usize];
    out.extend(row.iter().copied().filter(|&j| j as usize != i));
    out.push(i as u32);
}
