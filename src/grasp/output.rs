//! Output formats, all rendered to bytes first and written atomically (temp + rename), so a failed run leaves no
//! partial file:
//! * JSON: per grasp the 4×4 pose, widths, score, contact point, approach and baseline (input frame, metres);
//! * graspnetAPI's 17-column `GraspGroup` array as `.npy` (f64): score, width, height, depth, rotation (3×3
//!   row-major), translation, object id. graspnetAPI's gripper frame has x = approach, y = closing axis, so
//!   R_gn = [a | b | a×b], the translation is the point between the contacts (contact + w_c/2·b), width = |w_c|,
//!   height = depth = 0.02 (graspnetAPI's defaults), object id −1 (unknown);
//! * `--dump` safetensors: the raw per-point outputs (sampled input rows, points, logits, confidences, approach,
//!   baseline, signed and ReLU'd widths, the 4×4 poses and the 8 head outputs).

use serde_json::json;

use crate::io::npy::npy_bytes;
use crate::ops::build_grasps::GRASP_STRIDE;
use crate::pipeline::cloud::{Grasp, GraspResult};
use crate::weights::pth::{safetensors_bytes, PtDType, PthTensor};
use crate::Result;

fn grasp_json(rank: usize, g: &Grasp) -> serde_json::Value {
    json!({
        "rank": rank,
        "score": g.score,
        "confidence": g.confidence,
        "logit": g.logit,
        "width": g.width,
        "signed_width": g.signed_width,
        "opening": g.signed_width.abs(),
        "pose": g.pose,
        "contact": g.contact,
        "approach": g.approach,
        "baseline": g.baseline,
        "sample_index": g.sample,
        "input_row": g.input_row,
    })
}

pub fn json_bytes(r: &GraspResult) -> Result<Vec<u8>> {
    let timings: serde_json::Map<String, serde_json::Value> = r
        .timings_ms
        .iter()
        .map(|(k, v)| (k.clone(), json!(v)))
        .collect();
    let v = json!({
        "source": r.scene_source,
        "frame": "input frame of the cloud, metres; pose = [[R, t], [0, 0, 0, 1]], R columns = baseline, approach×baseline, approach; origin at the gripper base, contact at 0.1034 m along the approach",
        "n_input_points": r.n_input,
        "n_network_points": r.prepared.points.len() / 3,
        "subsample_seed": r.prepared.seed,
        "mean_subtracted": r.prepared.mean,
        "scene_world_offset": r.world_offset,
        "post": {
            "candidates": r.stats.candidates,
            "after_threshold": r.stats.after_threshold,
            "after_mask": r.stats.after_mask,
            "after_collision": r.stats.after_collision,
            "after_nms": r.stats.after_nms,
            "kept": r.stats.kept,
            "geometric_ok": r.stats.geometric_ok,
            "none_above_threshold": r.stats.none_above_threshold,
            "none_collision_free": r.stats.none_collision_free,
        },
        "timings_ms": timings,
        "grasps": r.grasps.iter().enumerate().map(|(i, g)| grasp_json(i, g)).collect::<Vec<_>>(),
    });
    Ok(serde_json::to_vec_pretty(&v).unwrap_or_default())
}

/// graspnetAPI 17 columns per grasp.
pub fn graspnet_rows(r: &GraspResult) -> Vec<f64> {
    let mut out = Vec::with_capacity(17 * r.grasps.len());
    for g in &r.grasps {
        let a = g.approach.map(|v| v as f64);
        let b = g.baseline.map(|v| v as f64);
        let c = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let half = g.signed_width as f64 / 2.0;
        let t = [
            g.contact[0] + half * b[0],
            g.contact[1] + half * b[1],
            g.contact[2] + half * b[2],
        ];
        out.extend([g.score as f64, g.signed_width.abs() as f64, 0.02, 0.02]);
        for row in 0..3 {
            out.extend([a[row], b[row], c[row]]);
        }
        out.extend(t);
        out.push(-1.0);
    }
    out
}

pub fn graspnet_npy_bytes(r: &GraspResult) -> Result<Vec<u8>> {
    let rows = graspnet_rows(r);
    npy_bytes(
        PtDType::F64,
        &[r.grasps.len(), 17],
        bytemuck::cast_slice(&rows),
    )
}

fn f32t(name: &str, shape: &[usize], v: &[f32]) -> PthTensor {
    PthTensor {
        name: name.into(),
        dtype: PtDType::F32,
        shape: shape.to_vec(),
        data: bytemuck::cast_slice(v).to_vec(),
    }
}

/// The per-point raw outputs (input frame for points and poses).
pub fn dump_bytes(r: &GraspResult) -> Result<Vec<u8>> {
    let net = &r.net;
    let n = net.n();
    let m = r.prepared.mean;
    let col = |off: usize, w: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|i| net.grasps[i * GRASP_STRIDE + off..i * GRASP_STRIDE + off + w].to_vec())
            .collect()
    };
    let rows: Vec<i64> = net
        .fps_idx0
        .iter()
        .map(|&i| r.prepared.rows[i as usize] as i64)
        .collect();
    let pts: Vec<f32> = (0..n * 3)
        .map(|k| (net.pos1[k] as f64 + m[k % 3]) as f32)
        .collect();
    let mut poses = col(16, 16);
    for i in 0..n {
        for rr in 0..3 {
            let v = &mut poses[i * 16 + 4 * rr + 3];
            *v = (*v as f64 + m[rr]) as f32;
        }
    }
    let ts = vec![
        PthTensor {
            name: "sampled_input_rows".into(),
            dtype: PtDType::I64,
            shape: vec![n],
            data: bytemuck::cast_slice(&rows).to_vec(),
        },
        f32t("points", &[n, 3], &pts),
        f32t("logit", &[n], &col(0, 1)),
        f32t("conf", &[n], &col(1, 1)),
        f32t("width_signed", &[n], &col(2, 1)),
        f32t("width", &[n], &col(3, 1)),
        f32t("baseline", &[n, 3], &col(4, 3)),
        f32t("approach", &[n, 3], &col(7, 3)),
        f32t("grasps", &[n, 4, 4], &poses),
        f32t("heads", &[n, 8], &net.heads),
    ];
    let meta = [
        ("source", r.scene_source.clone()),
        ("mean_subtracted", format!("{:?}", r.prepared.mean)),
        ("frame", "input frame, metres".to_string()),
    ];
    safetensors_bytes(&ts, &meta)
}
