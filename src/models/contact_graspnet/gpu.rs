//! The GPU forward of Contact-GraspNet: weights uploaded once (`CgnEngine::new`), the whole network recorded into
//! one stage (one submission), every intermediate from the buffer pool so a second run of the same size allocates
//! nothing. Same semantics and summation order as `forward_cpu`.

use crate::gpu::{Context, DType, Stage, Tensor};
use crate::models::contact_graspnet::{
    level_sizes, validate_cloud, CgnOutput, CgnWeights, MAX_POINTS, NSAMPLE,
};
use crate::ops::ball_query::ball_query3;
use crate::ops::build_grasps::{build_grasps, GripperParams, GRASP_STRIDE};
use crate::ops::fps::{fps, fps_dispatches};
use crate::ops::grasp_heads::{concat_gpu, point_layer, LayerSpec, MatmulMlp, PackedMlp};
use crate::ops::sa_mlp::{sa_branch, sa_branch_gemm, SaBranchGpu, SaBranchMatmul};
use crate::ops::three_nn::{interpolate, three_nn};
use crate::{Error, Result};

/// How the SA branches run. `Gemm` (default): grouped edge rows through the engine's tiled matmul, activations
/// in global memory — fastest on lavapipe by far. `Fused`: one workgroup per centre, the MLP in workgroup memory,
/// no edge activations in global memory. Both are tested against the CPU reference; `TG_GPU_CGN_SA=fused` selects
/// the fused one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SaMode {
    Gemm,
    Fused,
}

impl SaMode {
    pub fn from_env() -> SaMode {
        match std::env::var("TG_GPU_CGN_SA").as_deref() {
            Ok("fused") => SaMode::Fused,
            _ => SaMode::Gemm,
        }
    }
}

/// The weight forms that one `SaMode` runs on; only these are uploaded.
enum Forms {
    /// SA branches as grouped matmuls (layer 0 still reads the packed branch), FP stacks and heads on the matmul.
    Gemm {
        sa_mm: Vec<Vec<SaBranchMatmul>>,
        fp: Vec<MatmulMlp>,
        heads: MatmulMlp,
    },
    /// Everything on the fused point-MLP kernels.
    Fused {
        fp: Vec<PackedMlp>,
        heads: PackedMlp,
    },
}

/// Device-resident network.
pub struct CgnEngine {
    sa_mode: SaMode,
    /// Packed SA branches: the fused kernel's weights, and the gemm path's first layer.
    sa: Vec<Vec<SaBranchGpu>>,
    forms: Forms,
    radii2: Vec<[f32; 3]>,
    level_ch: [usize; 3],
    /// Persistent input buffer for up to MAX_POINTS points (written per run, never reallocated).
    input: Tensor,
    /// What `forward` reads back, packed so it is one transfer in the forward's own submission: level-0 sample
    /// rows, their points, the 8 head outputs and the grasps (words, for up to `level_sizes(MAX_POINTS)[0]`).
    result: Tensor,
    pub gripper: GripperParams,
}

/// Word offsets of the packed result for `m` samples: (idx0, pos1, heads, grasps, end).
fn result_layout(m: usize) -> [usize; 5] {
    let pos = m;
    let heads = pos + 3 * m;
    let grasps = heads + 8 * m;
    [0, pos, heads, grasps, grasps + GRASP_STRIDE * m]
}

/// The tensors one recorded forward produces (all pooled).
pub struct GpuForward {
    pub idx0: Tensor,
    pub idx1: Tensor,
    pub idx2: Tensor,
    pub pos1: Tensor,
    pub pos2: Tensor,
    pub pos3: Tensor,
    pub l1: Tensor,
    pub l2: Tensor,
    pub l3: Tensor,
    pub fp2: Tensor,
    pub heads: Tensor,
    pub grasps: Tensor,
}

impl CgnEngine {
    /// Upload the network for the SA mode `TG_GPU_CGN_SA` selects (`SaMode::from_env`).
    pub fn new(ctx: &Context, w: &CgnWeights, gripper: GripperParams) -> Result<CgnEngine> {
        Self::with_mode(ctx, w, gripper, SaMode::from_env())
    }

    /// Upload the weights in the form `sa_mode` runs on, once.
    pub fn with_mode(
        ctx: &Context,
        w: &CgnWeights,
        gripper: GripperParams,
        sa_mode: SaMode,
    ) -> Result<CgnEngine> {
        let sa =
            w.sa.iter()
                .map(|lv| {
                    lv.iter()
                        .map(|b| SaBranchGpu::upload(ctx, b))
                        .collect::<Result<Vec<_>>>()
                })
                .collect::<Result<Vec<_>>>()?;
        let radii2 =
            w.sa.iter()
                .map(|lv| {
                    if lv.len() != 3 {
                        return Err(Error::shape(
                            "cgn",
                            format!("{} branches per level, the engine takes 3", lv.len()),
                        ));
                    }
                    Ok([
                        lv[0].radius * lv[0].radius,
                        lv[1].radius * lv[1].radius,
                        lv[2].radius * lv[2].radius,
                    ])
                })
                .collect::<Result<Vec<_>>>()?;
        let forms = match sa_mode {
            SaMode::Gemm => {
                let sa_mm =
                    w.sa.iter()
                        .map(|lv| {
                            lv.iter()
                                .map(|b| SaBranchMatmul::upload(ctx, b))
                                .collect::<Result<Vec<_>>>()
                        })
                        .collect::<Result<Vec<_>>>()?;
                let fp =
                    w.fp.iter()
                        .map(|m| MatmulMlp::upload_mlp(ctx, m))
                        .collect::<Result<Vec<_>>>()?;
                let heads = MatmulMlp::upload_heads(ctx, &w.heads)?;
                Forms::Gemm { sa_mm, fp, heads }
            }
            SaMode::Fused => {
                let fp =
                    w.fp.iter()
                        .map(|m| PackedMlp::upload_mlp(ctx, m))
                        .collect::<Result<Vec<_>>>()?;
                let heads = PackedMlp::upload_heads(ctx, &w.heads)?;
                Forms::Fused { fp, heads }
            }
        };
        let input = ctx.upload(&vec![0f32; MAX_POINTS * 3], &[MAX_POINTS, 3], DType::F32)?;
        let words = result_layout(level_sizes(MAX_POINTS)[0].max(level_sizes(2048)[0]))[4];
        let result = ctx.upload(&vec![0u32; words], &[words], DType::U32)?;
        Ok(CgnEngine {
            sa_mode,
            sa,
            forms,
            radii2,
            level_ch: [
                w.level_channels(0),
                w.level_channels(1),
                w.level_channels(2),
            ],
            input,
            result,
            gripper,
        })
    }

    /// The SA mode the weights were uploaded for.
    pub fn sa_mode(&self) -> SaMode {
        self.sa_mode
    }

    /// The persistent input buffer seen as `[n, 3]`: a stage may write the cloud there itself (the image → grasps
    /// pipeline does, so the reconstruction never leaves the GPU), then `record(st, n)`.
    pub fn input_view(&self, n: usize) -> Tensor {
        Tensor {
            buf: self.input.buf.clone(),
            shape: [n, 3].into(),
            dtype: DType::F32,
            offset: 0,
        }
    }

    /// Copy an n×3 cloud into the input buffer (validated: finite, 2048 ≤ n ≤ MAX_POINTS).
    pub fn set_input(&self, ctx: &Context, points: &[f32]) -> Result<usize> {
        let n = validate_cloud(points)?;
        if n > MAX_POINTS {
            return Err(Error::input(format!(
                "{n} points: subsample to at most {MAX_POINTS} first"
            )));
        }
        ctx.write(&self.input_view(n), points)?;
        Ok(n)
    }

    #[allow(clippy::too_many_arguments)]
    /// One SA level: FPS centres (level 0 gets them from the caller), ball query, three branches into one buffer.
    fn sa_level(
        &self,
        st: &mut Stage,
        l: usize,
        src: &Tensor,
        n: usize,
        feat: Option<&Tensor>,
        centres: &Tensor,
        tags: &mut Vec<&'static str>,
    ) -> Result<Tensor> {
        let m = centres.numel() / 3;
        let (nbr, cnt, edges) = ball_query3(st, src, n, centres, m, self.radii2[l], NSAMPLE)?;
        tags.push("ball_query");
        let y = st.alloc(&[m, self.level_ch[l]], DType::F32)?;
        let mut col = 0;
        let mut xp: Option<Tensor> = None;
        for (b, br) in self.sa[l].iter().enumerate() {
            let mm = match &self.forms {
                Forms::Gemm { sa_mm, .. } => Some(&sa_mm[l][b]),
                Forms::Fused { .. } => None,
            };
            match (feat, mm) {
                (None, Some(mm)) => {
                    sa_branch_gemm(st, br, mm, b, src, centres, &edges, None, &y, col)?;
                    tags.extend(["sa_mlp"; 4]);
                }
                (None, None) => {
                    sa_branch(st, br, b, src, centres, &nbr, &cnt, None, &y, col)?;
                    tags.push("sa_mlp");
                }
                (Some(f), Some(mm)) => {
                    // Factorised first Linear on the matmul: u = [x_j, p_j]·W0ᵀ per source, v = c_i·W_pᵀ.
                    use crate::ops::matmul::{matmul, Act};
                    if xp.is_none() {
                        xp = Some(concat_gpu(st, f, br.c_in, src, 3)?);
                        tags.push("sa_linear");
                    }
                    let x = xp
                        .as_ref()
                        .ok_or_else(|| Error::shape("cgn", "concat missing"))?;
                    let u = matmul(st, x, &mm.w[0], None, Act::None)?;
                    let wp = mm.wp.as_ref().ok_or_else(|| {
                        Error::shape("cgn", "W_p missing for a level with features")
                    })?;
                    let v = matmul(st, centres, wp, None, Act::None)?;
                    tags.extend(["sa_linear", "sa_linear"]);
                    sa_branch_gemm(st, br, mm, b, src, centres, &edges, Some((&u, &v)), &y, col)?;
                    tags.extend(["sa_mlp"; 4]);
                }
                (Some(f), None) => {
                    // Factorised first Linear: u = W_x·x_j + W_p·p_j per source, v = W_p·c_i per centre.
                    let o0 = br.o[0];
                    let lu = LayerSpec {
                        out: o0,
                        w: br.off[0],
                        b: None,
                        affine: None,
                        relu: false,
                    };
                    let u = point_layer(st, &br.wts, &lu, f, br.c_in, Some((src, 3)))?;
                    let lv = LayerSpec {
                        out: o0,
                        w: br.off[0] + br.c_in * o0,
                        b: None,
                        affine: None,
                        relu: false,
                    };
                    let v = point_layer(st, &br.wts, &lv, centres, 3, None)?;
                    tags.extend(["sa_linear", "sa_linear"]);
                    sa_branch(st, br, b, src, centres, &nbr, &cnt, Some((&u, &v)), &y, col)?;
                    tags.push("sa_mlp");
                }
            }
            col += br.o[2];
        }
        Ok(y)
    }

    /// FP module `fp` (None: the heads) on rows [x1 (c1), x2 (c2)], in the engine's mode. Returns (output, width).
    #[allow(clippy::too_many_arguments)]
    fn point_stack(
        &self,
        st: &mut Stage,
        fp: Option<usize>,
        x1: &Tensor,
        c1: usize,
        x2: (&Tensor, usize),
        tag: &'static str,
        tags: &mut Vec<&'static str>,
    ) -> Result<(Tensor, usize)> {
        match &self.forms {
            Forms::Gemm { fp: fps, heads, .. } => {
                let m = fp.map(|i| &fps[i]).unwrap_or(heads);
                let (y, d) = m.run(st, x1, c1, Some(x2))?;
                tags.extend(std::iter::repeat_n(tag, d));
                Ok((y, m.out))
            }
            Forms::Fused { fp: fps, heads } => {
                let m = fp.map(|i| &fps[i]).unwrap_or(heads);
                let y = m.run(st, x1, c1, Some(x2))?;
                tags.extend(std::iter::repeat_n(tag, m.layers.len()));
                Ok((y, m.layers.last().map(|l| l.out).unwrap_or(0)))
            }
        }
    }

    /// Record the whole forward on the n points already in the input buffer.
    pub fn record(&self, st: &mut Stage, n: usize) -> Result<GpuForward> {
        self.record_tagged(st, n, &mut Vec::new())
    }

    /// `record`, also pushing one stage tag per dispatch (fps, ball_query, sa_linear, sa_mlp, fp, heads) so a
    /// profiled stage's timestamps can be grouped by stage.
    pub fn record_tagged(
        &self,
        st: &mut Stage,
        n: usize,
        tags: &mut Vec<&'static str>,
    ) -> Result<GpuForward> {
        let pts = self.input_view(n);
        let [m0, m1, m2] = level_sizes(n);
        let fps_tags = |st: &Stage, tags: &mut Vec<&'static str>, n: usize, m: usize| {
            tags.extend(std::iter::repeat_n("fps", fps_dispatches(st.ctx(), n, m)))
        };
        let (idx0, pos1) = fps(st, &pts, n, m0, 0)?;
        fps_tags(st, tags, n, m0);
        let l1 = self.sa_level(st, 0, &pts, n, None, &pos1, tags)?;
        let (idx1, pos2) = fps(st, &pos1, m0, m1, 0)?;
        fps_tags(st, tags, m0, m1);
        let l2 = self.sa_level(st, 1, &pos1, m0, Some(&l1), &pos2, tags)?;
        let (idx2, pos3) = fps(st, &pos2, m1, m2, 0)?;
        fps_tags(st, tags, m1, m2);
        let l3 = self.sa_level(st, 2, &pos2, m1, Some(&l2), &pos3, tags)?;
        let [c1, c2, c3] = self.level_ch;
        let (i0, w0) = three_nn(st, &pos3, &pos3)?;
        let x0 = interpolate(st, &i0, &w0, &l3, c3)?;
        tags.extend(["fp", "fp"]);
        let (f0, cf0) = self.point_stack(st, Some(0), &x0, c3, (&l3, c3), "fp", tags)?;
        let (i1, w1) = three_nn(st, &pos3, &pos2)?;
        let x1 = interpolate(st, &i1, &w1, &f0, cf0)?;
        tags.extend(["fp", "fp"]);
        let (f1, cf1) = self.point_stack(st, Some(1), &x1, cf0, (&l2, c2), "fp", tags)?;
        let (i2, w2) = three_nn(st, &pos2, &pos1)?;
        let x2 = interpolate(st, &i2, &w2, &f1, cf1)?;
        tags.extend(["fp", "fp"]);
        let (fp2, cf2) = self.point_stack(st, Some(2), &x2, cf1, (&l1, c1), "fp", tags)?;
        let (heads, _) = self.point_stack(st, None, &pos1, 3, (&fp2, cf2), "heads", tags)?;
        let grasps = build_grasps(st, &heads, &pos1, self.gripper)?;
        tags.push("heads");
        Ok(GpuForward {
            idx0,
            idx1,
            idx2,
            pos1,
            pos2,
            pos3,
            l1,
            l2,
            l3,
            fp2,
            heads,
            grasps,
        })
    }

    /// Upload, run in one submission, and read back what the pipeline needs (`full`: every intermediate too).
    /// Without `full`, what the pipeline needs (sample rows, their points, heads, grasps) comes back packed in one
    /// transfer recorded into the forward's own submission; `full` also downloads every intermediate.
    pub fn forward(&self, ctx: &Context, points: &[f32], full: bool) -> Result<CgnOutput> {
        if full {
            let n = self.set_input(ctx, points)?;
            let mut st = ctx.stage("contact-graspnet forward");
            let g = self.record(&mut st, n)?;
            st.submit()?;
            return download(ctx, &g, true);
        }
        Ok(self.forward_with(ctx, points, |_, _| Ok(()))?.0)
    }

    /// `forward` (without `full`) with more work recorded after the network into the same submission: `then`
    /// gets the stage and the recorded forward (e.g. to score the grasps where they lie and record its own
    /// read-backs); its result comes back beside the network's once the submission is done.
    pub fn forward_with<T>(
        &self,
        ctx: &Context,
        points: &[f32],
        then: impl FnOnce(&mut Stage, &GpuForward) -> Result<T>,
    ) -> Result<(CgnOutput, T)> {
        let n = self.set_input(ctx, points)?;
        let mut st = ctx.stage("contact-graspnet forward");
        let g = self.record(&mut st, n)?;
        let m = g.idx0.numel();
        let [i0, p0, h0, g0, end] = result_layout(m);
        if end > self.result.numel() {
            return Err(Error::shape(
                "contact-graspnet forward",
                format!("{m} samples do not fit the packed result"),
            ));
        }
        let view = |word: usize, t: &Tensor| Tensor {
            buf: self.result.buf.clone(),
            shape: t.shape,
            dtype: t.dtype,
            offset: 4 * word as u64,
        };
        st.copy(&g.idx0, &view(i0, &g.idx0))?;
        st.copy(&g.pos1, &view(p0, &g.pos1))?;
        st.copy(&g.heads, &view(h0, &g.heads))?;
        st.copy(&g.grasps, &view(g0, &g.grasps))?;
        let packed = Tensor {
            buf: self.result.buf.clone(),
            shape: [end].into(),
            dtype: DType::U32,
            offset: 0,
        };
        let rb = st.read_back(&packed);
        let extra = then(&mut st, &g)?;
        st.submit()?;
        let words: Vec<u32> = bytemuck::pod_collect_to_vec(&ctx.finish_readback(rb)?);
        let f = |a: usize, b: usize| -> Vec<f32> { bytemuck::cast_slice(&words[a..b]).to_vec() };
        Ok((
            CgnOutput {
                fps_idx0: words[i0..p0].to_vec(),
                pos1: f(p0, h0),
                heads: f(h0, g0),
                grasps: f(g0, end),
                ..Default::default()
            },
            extra,
        ))
    }
}

/// Read a recorded forward back into the CPU struct (`full` = also the per-level features).
pub fn download(ctx: &Context, g: &GpuForward, full: bool) -> Result<CgnOutput> {
    let mut o = CgnOutput {
        fps_idx0: ctx.download_u32(&g.idx0)?,
        pos1: ctx.download_f32(&g.pos1)?,
        heads: ctx.download_f32(&g.heads)?,
        grasps: ctx.download_f32(&g.grasps)?,
        ..Default::default()
    };
    if full {
        o.fps_idx1 = ctx.download_u32(&g.idx1)?;
        o.fps_idx2 = ctx.download_u32(&g.idx2)?;
        o.pos2 = ctx.download_f32(&g.pos2)?;
        o.pos3 = ctx.download_f32(&g.pos3)?;
        o.l1 = ctx.download_f32(&g.l1)?;
        o.l2 = ctx.download_f32(&g.l2)?;
        o.l3 = ctx.download_f32(&g.l3)?;
        o.fp2 = ctx.download_f32(&g.fp2)?;
    }
    Ok(o)
}
