//! `Stage`: one command encoder for a whole stage of the pipeline. Ops record dispatches into it; `submit` sends
//! them as one submission and checks the stage's error scope. Nothing is read back inside a stage: a size known only
//! on the device is dispatched indirectly (`dispatch_indirect`, arguments from `ops::indirect_args`).
//! A profiled stage also writes a timestamp pair around every dispatch (where the adapter has timestamp queries).
//! Each stage label keeps a plan of its last recording (`registry::StagePlan`): a stage recorded again looks its
//! kernels up, and finds its dispatches' uniforms and bind groups, in that plan, without the context's locks or
//! any allocation while they match (`Counts::shared_lookups` counts the lookups it could not answer).

use std::sync::Arc;

use crate::gpu::pool::BufferPool;
use crate::gpu::registry::{
    checked_spec, BindCache, BindKey, CompiledKernel, FastEntry, Kernel, PlannedBind,
    PlannedUniform, Shader, Slot, StagePlan, MAX_BIND_SLOTS, STAGE_PLAN_CAP,
};
use crate::gpu::tensor::{DType, Tensor};
use crate::gpu::Context;
use crate::{Error, Result};

/// Most workgroups one dispatch dimension may have (WebGPU's guaranteed limit).
pub const MAX_GROUPS_PER_DIM: u32 = 65535;

/// Split `n` workgroups into a 2-D grid within the per-dimension limit. Kernels recover the linear index as
/// `wid.x + wid.y * nwg.x` and must ignore indices ≥ n (the grid can hold up to `x - 1` extra groups).
pub fn split_groups(n: u32) -> [u32; 3] {
    if n <= MAX_GROUPS_PER_DIM {
        [n.max(1), 1, 1]
    } else {
        let y = n.div_ceil(MAX_GROUPS_PER_DIM);
        let x = n.div_ceil(y);
        [x, y, 1]
    }
}

struct Profile<'a> {
    pool: &'a BufferPool,
    /// From the context's pool (query count, set); handed back when the profile drops, after its timestamps were
    /// read, or unread if the stage is dropped without a submit.
    set: Option<(u32, wgpu::QuerySet)>,
    labels: Vec<String>,
    capacity: u32,
}

impl Drop for Profile<'_> {
    fn drop(&mut self) {
        if let Some(set) = self.set.take() {
            self.pool.return_query_set(set);
        }
    }
}

pub struct Stage<'a> {
    ctx: &'a Context,
    label: String,
    /// The open compute pass: consecutive dispatches share one (each dispatch is its own usage scope, so wgpu
    /// still orders their reads after earlier writes); any other command on the encoder ends it first. Declared
    /// before `enc`, so it ends before the encoder drops.
    pass: Option<wgpu::ComputePass<'static>>,
    enc: wgpu::CommandEncoder,
    /// This stage's plan (taken from the registry under its label, given back at the submit): what the stage
    /// recorded last time, per kernel lookup and per dispatch, reused wherever this recording matches it.
    plan: StagePlan,
    /// Dispatches recorded so far (the index of the next one in `plan.dispatches`).
    planned: usize,
    /// `Stage::kernel` lookups so far (the index of the next one in `plan.kernels`).
    looked_up: usize,
    profile: Option<Profile<'a>>,
    /// (validation, out-of-memory): the tuple drops in field order, which must be the reverse of the pushes.
    scope: Option<(wgpu::ErrorScopeGuard, wgpu::ErrorScopeGuard)>,
}

/// Where a dispatch's workgroup counts come from.
enum Groups {
    Direct([u32; 3]),
    /// (buffer, byte offset) of three u32 written on the device.
    Indirect(Arc<wgpu::Buffer>, u64),
}

/// A copy recorded by [`Stage::read_back`], waiting for its stage's submission.
pub struct Readback {
    pub(crate) staging: wgpu::Buffer,
    /// Bytes copied (whole words) and bytes wanted.
    pub(crate) size: u64,
    pub(crate) bytes: usize,
}

/// A readback whose submission is in flight: its map is requested, and [`Context::wait_readback`] waits for that
/// submission alone (not for later ones), so frames submitted after it keep running.
pub struct PendingReadback {
    r: Readback,
    index: Option<wgpu::SubmissionIndex>,
    mapped: std::sync::mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
}

impl Context {
    /// Ask for `r`'s staging buffer to be mapped once submission `index` (its stage's) completes; no wait.
    pub fn start_readback(&self, r: Readback, index: wgpu::SubmissionIndex) -> PendingReadback {
        self.map_readback(r, Some(index))
    }

    /// Request the map; `index` None: the wait covers every submission so far.
    fn map_readback(&self, r: Readback, index: Option<wgpu::SubmissionIndex>) -> PendingReadback {
        let (tx, rx) = std::sync::mpsc::channel();
        if r.size == 0 {
            let _ = tx.send(Ok(()));
        } else {
            r.staging
                .slice(0..r.size)
                .map_async(wgpu::MapMode::Read, move |res| {
                    let _ = tx.send(res);
                });
        }
        PendingReadback {
            r,
            index,
            mapped: rx,
        }
    }

    /// Wait for a pending readback's submission (only that one) and copy its bytes out; one readback in the
    /// counters.
    pub fn wait_readback(&self, p: PendingReadback) -> Result<Vec<u8>> {
        crate::gpu::context::Counters::bump(&self.counters.readbacks);
        let PendingReadback { r, index, mapped } = p;
        self.counters
            .readback_bytes
            .fetch_add(r.bytes, std::sync::atomic::Ordering::Relaxed);
        if r.size > 0 {
            self.device
                .poll(wgpu::PollType::Wait {
                    submission_index: index,
                    timeout: None,
                })
                .map_err(|e| Error::Device(format!("poll: {e}")))?;
        }
        let out = if r.size == 0 {
            Vec::new()
        } else {
            mapped
                .recv()
                .map_err(|_| Error::Device("map callback dropped".into()))?
                .map_err(|e| Error::Device(format!("map_async: {e}")))?;
            let slice = r.staging.slice(0..r.size);
            let mut v = slice
                .get_mapped_range()
                .map_err(|e| Error::Device(format!("map range: {e:?}")))?
                .to_vec();
            v.truncate(r.bytes);
            v
        };
        r.staging.unmap();
        self.pool.return_staging(r.staging);
        Ok(out)
    }

    /// Map a readback whose stage was submitted (waits for the GPU); one readback in the counters.
    pub fn finish_readback(&self, r: Readback) -> Result<Vec<u8>> {
        self.wait_readback(self.map_readback(r, None))
    }

    pub fn stage(&self, label: &str) -> Stage<'_> {
        self.stage_inner(label, 0)
    }

    /// A stage that records a GPU timestamp pair around each of up to `max_dispatches` dispatches.
    pub fn stage_profiled(&self, label: &str, max_dispatches: u32) -> Stage<'_> {
        self.stage_inner(
            label,
            if self.has_timestamps() {
                max_dispatches
            } else {
                0
            },
        )
    }

    fn stage_inner(&self, label: &str, profile: u32) -> Stage<'_> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        let profile = (profile > 0).then(|| Profile {
            pool: &self.pool,
            set: Some(self.pool.query_set(&self.device, profile * 2)),
            labels: Vec::new(),
            capacity: profile,
        });
        let plan = self
            .registry
            .stage_plans
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(label)
            .unwrap_or_default();
        Stage {
            ctx: self,
            label: label.to_string(),
            pass: None,
            enc,
            plan,
            planned: 0,
            looked_up: 0,
            profile,
            scope: Some((val, oom)),
        }
    }

    /// Record with `f` into a fresh stage and submit it.
    pub fn run<T>(&self, label: &str, f: impl FnOnce(&mut Stage) -> Result<T>) -> Result<T> {
        let mut st = self.stage(label);
        let out = f(&mut st)?;
        st.submit()?;
        Ok(out)
    }
}

impl<'a> Stage<'a> {
    pub fn ctx(&self) -> &'a Context {
        self.ctx
    }

    /// A pooled tensor (poisoned with 0xFF bytes when the context's poison flag is on).
    pub fn alloc(&mut self, shape: &[usize], dtype: DType) -> Result<Tensor> {
        let dims = crate::gpu::tensor::Shape::new(shape)?;
        let max = self.ctx.limits.max_storage_buffer_binding_size;
        let Some(bytes) = crate::gpu::context::checked_numel(shape, dtype) else {
            return Err(Error::shape(
                &self.label,
                format!("tensor {shape:?} of {dtype:?}: its size overflows, far over the adapter's binding limit of {max}"),
            ));
        };
        let bytes = bytes.max(4).div_ceil(4) as u64 * 4;
        if bytes > max {
            return Err(Error::shape(
                &self.label,
                format!("tensor {shape:?} needs {bytes} bytes, over the adapter's binding limit of {max}"),
            ));
        }
        let buf = self
            .ctx
            .pool
            .acquire(&self.ctx.device, bytes, Tensor::USAGE);
        if self.ctx.pool.poison() {
            let src = self
                .ctx
                .pool
                .poison_source(&self.ctx.device, &self.ctx.queue, buf.size());
            self.end_pass();
            self.enc.copy_buffer_to_buffer(&src, 0, &buf, 0, buf.size());
        }
        Ok(Tensor {
            buf,
            shape: dims,
            dtype,
            offset: 0,
        })
    }

    pub fn alloc_f32(&mut self, shape: &[usize]) -> Result<Tensor> {
        self.alloc(shape, DType::F32)
    }

    /// Copy `src` into `dst` (same byte size), in command order.
    pub fn copy(&mut self, src: &Tensor, dst: &Tensor) -> Result<()> {
        if src.bytes() != dst.bytes() {
            return Err(Error::shape(
                "copy",
                format!(
                    "{:?} ({} B) into {:?} ({} B)",
                    src.shape,
                    src.bytes(),
                    dst.shape,
                    dst.bytes()
                ),
            ));
        }
        self.end_pass();
        self.enc.copy_buffer_to_buffer(
            &src.buf,
            src.offset,
            &dst.buf,
            dst.offset,
            src.binding_size(),
        );
        Ok(())
    }

    /// Record a copy of `t` into a staging buffer at the end of what is recorded so far: the readback rides in this
    /// stage's submission (no submission of its own). After `submit`, [`Context::finish_readback`] maps it.
    pub fn read_back(&mut self, t: &Tensor) -> Readback {
        let size = t.bytes().div_ceil(4) * 4;
        let staging = self.ctx.pool.staging(&self.ctx.device, size.max(4));
        if size > 0 {
            self.end_pass();
            self.enc
                .copy_buffer_to_buffer(&t.buf, t.offset, &staging, 0, size);
        }
        Readback {
            staging,
            size,
            bytes: t.bytes() as usize,
        }
    }

    /// Fill `t` with zeros, in command order.
    pub fn zero(&mut self, t: &Tensor) {
        self.end_pass();
        self.enc
            .clear_buffer(&t.buf, t.offset, Some(t.binding_size()));
    }

    /// The kernel for `entry` of `shader` with constants `overrides`, as [`Context::kernel`] gives it; the stage's
    /// plan answers a lookup made in the same place last time without taking the registry's lock.
    pub fn kernel<P: bytemuck::Pod>(
        &mut self,
        shader: &'static Shader<P>,
        entry: &str,
        overrides: &[(&str, u32)],
    ) -> Result<Kernel<P>> {
        let (_, addr) = checked_spec(shader)?;
        let j = self.looked_up;
        self.looked_up += 1;
        if let Some(e) = self.plan.kernels.get(j) {
            if e.is(addr, entry, overrides) {
                return Ok(Kernel::from_compiled(e.kernel.clone()));
            }
        }
        crate::gpu::context::Counters::bump(&self.ctx.counters.shared_lookups);
        let k = self.ctx.kernel(shader, entry, overrides)?;
        let e = FastEntry::new(addr, entry, overrides, k.compiled().clone());
        if j < self.plan.kernels.len() {
            self.plan.kernels[j] = e;
        } else {
            self.plan.kernels.push(e);
        }
        Ok(k)
    }

    /// The uniform of dispatch `i` holding `params`: the plan's buffer, rewritten only when the params changed.
    fn planned_uniform(&mut self, i: usize, params: &[u8]) -> Arc<wgpu::Buffer> {
        let size = params.len().div_ceil(16) as u64 * 16;
        let ctx = self.ctx;
        let d = &mut self.plan.dispatches[i];
        if d.uniform
            .as_ref()
            .is_none_or(|u| u.bytes.len() != params.len())
        {
            d.uniform = None;
        }
        let u = d.uniform.get_or_insert_with(|| PlannedUniform {
            buf: ctx.pool.acquire(
                &ctx.device,
                size,
                wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            ),
            // Never equal to real params of this length on the first comparison below.
            bytes: Vec::new(),
        });
        if u.bytes != params {
            // Only the params' own bytes go up (a queue write needs whole words); the padding up to the binding
            // size is never read by the shader.
            if params.len().is_multiple_of(4) {
                self.ctx.queue.write_buffer(&u.buf, 0, params);
            } else {
                let mut padded = params.to_vec();
                padded.resize(size as usize, 0);
                self.ctx.queue.write_buffer(&u.buf, 0, &padded);
            }
            u.bytes.clear();
            u.bytes.extend_from_slice(params);
            crate::gpu::context::Counters::bump(&self.ctx.counters.uniform_writes);
        }
        u.buf.clone()
    }

    /// The bind group of the next dispatch of `k`: the plan's when its key matches (no lock, no allocation), else
    /// the context's bind cache's (created there when new), kept in the plan for the next recording.
    fn bind_group(
        &mut self,
        k: &CompiledKernel,
        params: &[u8],
        tensors: &[&Tensor],
    ) -> Result<wgpu::BindGroup> {
        let has_uniform = k.slots.first() == Some(&Slot::Uniform);
        let n_storage = k.slots.len() - has_uniform as usize;
        if tensors.len() != n_storage {
            return Err(Error::kernel(
                &k.name,
                format!(
                    "{} storage buffers given, the shader declares {n_storage}",
                    tensors.len()
                ),
            ));
        }
        let i = self.planned;
        self.planned += 1;
        if self.plan.dispatches.len() <= i {
            self.plan.dispatches.push(Default::default());
        }
        let ub = if has_uniform {
            if params.is_empty() {
                return Err(Error::kernel(
                    &k.name,
                    "the shader has a uniform at binding 0 but no params were given",
                ));
            }
            // A Rust struct shorter than the WGSL one would leave the tail reading zeros: refuse any mismatch.
            if let Some(want) = k.uniform_size {
                if params.len() as u64 != want {
                    return Err(Error::kernel(
                        &k.name,
                        format!(
                            "params of {} B given, the shader's uniform Params is {want} B",
                            params.len()
                        ),
                    ));
                }
            }
            Some((
                self.planned_uniform(i, params),
                params.len().div_ceil(16) as u64 * 16,
            ))
        } else {
            None
        };
        // The slots in a fixed array (a kernel has at most MAX_BIND_SLOTS, checked when it was reflected).
        let n = k.slots.len();
        let mut slots: [Option<(&Arc<wgpu::Buffer>, u64, u64)>; MAX_BIND_SLOTS] =
            [None; MAX_BIND_SLOTS];
        let mut at = 0;
        if let Some((b, size)) = &ub {
            slots[0] = Some((b, 0, *size));
            at = 1;
        }
        let max = self.ctx.limits.max_storage_buffer_binding_size;
        for t in tensors {
            if t.binding_size() > max {
                return Err(Error::kernel(
                    &k.name,
                    format!(
                        "binding {:?} of {} B is over the adapter's limit of {max} B",
                        t.shape,
                        t.binding_size()
                    ),
                ));
            }
            slots[at] = Some((&t.buf, t.offset, t.binding_size()));
            at += 1;
        }
        let mut ids = [(0usize, 0u64, 0u64); MAX_BIND_SLOTS];
        for (d, s) in ids.iter_mut().zip(&slots[..n]) {
            if let Some((b, off, size)) = s {
                *d = (Arc::as_ptr(b) as usize, *off, *size);
            }
        }
        let key: BindKey = (k.id, n, ids);
        if let Some(p) = &self.plan.dispatches[i].bind {
            if p.matches(&key) {
                return Ok(p.group.clone());
            }
        }
        let live: Vec<(&Arc<wgpu::Buffer>, u64, u64)> =
            slots[..n].iter().flatten().copied().collect();
        let bg = self.shared_bind_group(k, &live)?;
        self.plan.dispatches[i].bind = Some(PlannedBind {
            key,
            group: bg.clone(),
            buffers: std::array::from_fn(|j| {
                slots[j]
                    .map(|(b, _, _)| Arc::downgrade(b))
                    .unwrap_or_default()
            }),
        });
        Ok(bg)
    }

    /// The bind group for `slots` from the context's cache, created when absent.
    fn shared_bind_group(
        &self,
        k: &CompiledKernel,
        slots: &[(&Arc<wgpu::Buffer>, u64, u64)],
    ) -> Result<wgpu::BindGroup> {
        crate::gpu::context::Counters::bump(&self.ctx.counters.shared_lookups);
        let key = BindCache::key(k.id, slots);
        let mut cache = self
            .ctx
            .registry
            .bind_groups
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(bg) = cache.get(&key) {
            return Ok(bg);
        }
        let entries: Vec<wgpu::BindGroupEntry> = slots
            .iter()
            .enumerate()
            .map(|(i, (b, off, size))| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b,
                    offset: *off,
                    size: wgpu::BufferSize::new(*size),
                }),
            })
            .collect();
        crate::gpu::context::Counters::bump(&self.ctx.counters.bind_groups);
        let bg = self
            .ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(&k.name),
                layout: &k.layout,
                entries: &entries,
            });
        let weak = slots.iter().map(|(b, _, _)| Arc::downgrade(b)).collect();
        cache.insert(key, bg.clone(), weak);
        Ok(bg)
    }

    /// Record one dispatch of `k` over `groups` workgroups. `params` fills the uniform at binding 0 (if the shader
    /// has one): its type is the kernel's, so no other kernel's params fit; `tensors` bind to the following slots
    /// in order.
    ///
    /// ```no_run
    /// # fn f(st: &mut tg_gpu::gpu::Stage, x: &tg_gpu::gpu::Tensor, y: &tg_gpu::gpu::Tensor) -> tg_gpu::Result<()> {
    /// let k = st.ctx().kernel(&tg_gpu::ops::softmax::SOFTMAX, "softmax", &[])?;
    /// let p: tg_gpu::ops::softmax::Params = bytemuck::Zeroable::zeroed();
    /// st.dispatch(&k, &p, &[x, y], [1, 1, 1])
    /// # }
    /// ```
    ///
    /// The elementwise kernels' params are 16 bytes too, but they are not the softmax's:
    ///
    /// ```compile_fail,E0308
    /// # fn f(st: &mut tg_gpu::gpu::Stage, x: &tg_gpu::gpu::Tensor, y: &tg_gpu::gpu::Tensor) -> tg_gpu::Result<()> {
    /// let k = st.ctx().kernel(&tg_gpu::ops::softmax::SOFTMAX, "softmax", &[])?;
    /// let p: tg_gpu::ops::elementwise::Params = bytemuck::Zeroable::zeroed();
    /// st.dispatch(&k, &p, &[x, y], [1, 1, 1])
    /// # }
    /// ```
    pub fn dispatch<P: bytemuck::Pod>(
        &mut self,
        k: &Kernel<P>,
        params: &P,
        tensors: &[&Tensor],
        groups: [u32; 3],
    ) -> Result<()> {
        let lim = self.ctx.limits.max_compute_workgroups_per_dimension;
        if groups.iter().any(|&g| g > lim) {
            return Err(Error::kernel(
                &k.name,
                format!("dispatch {groups:?} exceeds {lim} workgroups per dimension"),
            ));
        }
        if groups.contains(&0) {
            return Ok(());
        }
        self.record(
            k,
            bytemuck::bytes_of(params),
            tensors,
            Groups::Direct(groups),
        )
    }

    /// Record one dispatch of `k` whose workgroup counts the GPU reads, when the dispatch runs, from `args`
    /// (three u32 x, y, z starting at element `at`), as written by an earlier dispatch of this stage: a size known
    /// only on the device (`ops::indirect_args`) needs no readback. The kernel must still bound its own indices.
    pub fn dispatch_indirect<P: bytemuck::Pod>(
        &mut self,
        k: &Kernel<P>,
        params: &P,
        tensors: &[&Tensor],
        args: &Tensor,
        at: usize,
    ) -> Result<()> {
        if args.dtype != DType::U32 || args.numel() < at + 3 {
            return Err(Error::kernel(
                &k.name,
                format!(
                    "indirect args need 3 u32 at element {at}, got {:?} {:?}",
                    args.shape, args.dtype
                ),
            ));
        }
        let offset = args.offset + 4 * at as u64;
        self.record(
            k,
            bytemuck::bytes_of(params),
            tensors,
            Groups::Indirect(args.buf.clone(), offset),
        )
    }

    fn record<P>(
        &mut self,
        k: &Kernel<P>,
        params: &[u8],
        tensors: &[&Tensor],
        groups: Groups,
    ) -> Result<()> {
        let bg = self.bind_group(k, params, tensors)?;
        let ts = match &mut self.profile {
            Some(Profile {
                set: Some((_, set)),
                labels,
                capacity,
                ..
            }) if (labels.len() as u32) < *capacity => {
                let i = labels.len() as u32;
                labels.push(k.name.clone());
                Some(wgpu::ComputePassTimestampWrites {
                    query_set: set,
                    beginning_of_pass_write_index: Some(2 * i),
                    end_of_pass_write_index: Some(2 * i + 1),
                })
            }
            _ => None,
        };
        crate::gpu::context::Counters::bump(&self.ctx.counters.dispatches);
        // A profiled dispatch gets a pass of its own (timestamps are written per pass); the others share the open
        // one.
        let profiled = ts.is_some();
        if profiled || self.pass.is_none() {
            // (the field itself, not `end_pass`: `ts` borrows the profile)
            self.pass = None;
            let pass = self
                .enc
                .begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: ts,
                })
                .forget_lifetime();
            self.pass = Some(pass);
        }
        let Some(pass) = self.pass.as_mut() else {
            return Err(Error::kernel(&k.name, "no compute pass open"));
        };
        pass.set_pipeline(&k.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        match groups {
            Groups::Direct(g) => pass.dispatch_workgroups(g[0], g[1], g[2]),
            Groups::Indirect(buf, offset) => pass.dispatch_workgroups_indirect(&buf, offset),
        }
        if profiled {
            self.end_pass();
        }
        Ok(())
    }

    /// Return this stage's plan to the registry under its label, for the next stage of that label.
    fn give_back_plan(&mut self) {
        let plan = std::mem::take(&mut self.plan);
        let mut plans = self
            .ctx
            .registry
            .stage_plans
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if plans.len() >= STAGE_PLAN_CAP && !plans.contains_key(&self.label) {
            plans.clear();
        }
        match plans.get_mut(&self.label) {
            Some(p) => *p = plan,
            None => {
                plans.insert(self.label.clone(), plan);
            }
        }
    }

    /// End the open compute pass (before any other command on the encoder).
    fn end_pass(&mut self) {
        self.pass = None;
    }

    /// Dispatch `n` workgroups laid out linearly (split into 2-D past 65535; see `split_groups`).
    pub fn dispatch_linear<P: bytemuck::Pod>(
        &mut self,
        k: &Kernel<P>,
        params: &P,
        tensors: &[&Tensor],
        n: u32,
    ) -> Result<()> {
        self.dispatch(k, params, tensors, split_groups(n))
    }

    /// Submit everything recorded, then surface any validation error as `Error::Kernel` naming this stage.
    pub fn submit(self) -> Result<()> {
        self.submit_profiled().map(|_| ())
    }

    /// Submit without waiting and return the submission's index, for a readback collected later
    /// ([`Context::start_readback`]): frames in flight. A profiled stage's timestamps are not read.
    pub fn submit_indexed(mut self) -> Result<wgpu::SubmissionIndex> {
        self.profile = None;
        self.submit_inner().map(|(i, _)| i)
    }

    /// Submit and, for a profiled stage, wait and return (kernel name, GPU milliseconds) per dispatch.
    pub fn submit_profiled(self) -> Result<Vec<(String, f64)>> {
        self.submit_inner().map(|(_, t)| t)
    }

    fn submit_inner(mut self) -> Result<(wgpu::SubmissionIndex, Vec<(String, f64)>)> {
        self.end_pass();
        self.give_back_plan();
        let mut resolve = None;
        if let Some(Profile {
            set: Some((_, set)),
            labels,
            ..
        }) = &self.profile
        {
            let n = labels.len() as u32;
            if n > 0 {
                // The resolve target comes from the pool too (a repeated profiled stage creates nothing).
                let qbuf = self.ctx.pool.acquire(
                    &self.ctx.device,
                    n as u64 * 16,
                    wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                );
                self.enc.resolve_query_set(set, 0..2 * n, &qbuf, 0);
                let t = Tensor {
                    buf: qbuf,
                    shape: [2 * n as usize * 2].into(),
                    dtype: DType::U32,
                    offset: 0,
                };
                resolve = Some(t);
            }
        }
        let cmd = self.enc.finish();
        crate::gpu::context::Counters::bump(&self.ctx.counters.submissions);
        let index = self.ctx.queue.submit(Some(cmd));
        if let Some((val, oom)) = self.scope.take() {
            let e1 = pollster::block_on(val.pop());
            let e2 = pollster::block_on(oom.pop());
            if let Some(e) = e1.or(e2) {
                // On a lost device every object is invalid, so the scope reports that first: say the loss.
                self.ctx.check_lost(&self.label)?;
                return Err(crate::gpu::context::scope_error(&self.label, e));
            }
        }
        self.ctx.take_uncaptured(&self.label)?;
        let Some(t) = resolve else {
            return Ok((index, Vec::new()));
        };
        let raw = self.ctx.download_bytes(&t)?;
        let ticks: Vec<u64> = bytemuck::pod_collect_to_vec(&raw);
        let period = self.ctx.queue.get_timestamp_period() as f64;
        let labels = self
            .profile
            .take()
            .map(|mut p| std::mem::take(&mut p.labels))
            .unwrap_or_default();
        let times = labels
            .into_iter()
            .enumerate()
            .map(|(i, l)| {
                (
                    l,
                    ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period * 1e-6,
                )
            })
            .collect();
        Ok((index, times))
    }
}
