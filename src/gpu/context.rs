//! The wgpu device: adapter choice (hardware first, Mesa's software Vulkan otherwise), the features tg-gpu uses
//! gated on what the adapter offers, error scopes that turn wgpu validation errors into `Error::Kernel`, and the
//! upload/download helpers. One `Context` owns the kernel registry and the buffer pool.

use std::sync::{Arc, Mutex};

use crate::gpu::pool::BufferPool;
use crate::gpu::registry::Registry;
use crate::gpu::tensor::{DType, Tensor};
use crate::{Error, Result};

/// Which kind of adapter to use. `Auto` takes a hardware GPU when one exists, the software (CPU) adapter otherwise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    Auto,
    Hardware,
    Software,
}

impl std::str::FromStr for AdapterChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(AdapterChoice::Auto),
            "" => Err(Error::input(
                "empty adapter choice: expected auto, hardware or software",
            )),
            "hardware" | "hw" | "gpu" => Ok(AdapterChoice::Hardware),
            "software" | "sw" | "cpu" => Ok(AdapterChoice::Software),
            other => Err(Error::input(format!(
                "unknown adapter choice `{other}`: expected auto, hardware or software"
            ))),
        }
    }
}

/// Environment variable that forces the adapter choice (same values as `--adapter`).
pub const ADAPTER_ENV: &str = "TG_GPU_ADAPTER";

/// Environment variable that chooses the kernel forms (same values as [`KernelForms`]): `hardware` makes a
/// software adapter compile and run the forms a GPU gets, so CI exercises them end to end on lavapipe.
pub const KERNEL_FORMS_ENV: &str = "TG_GPU_KERNEL_FORMS";

/// Which shapes of kernels a context picks where a kernel has a software-adapter form (register-blocked matmul
/// and attention, subgroup rows, smaller workgroups) and a GPU form. `Auto` follows the adapter. Forcing the other
/// one changes speed, never results beyond each kernel's tested tolerance.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelForms {
    Auto,
    Hardware,
    Software,
}

impl std::str::FromStr for KernelForms {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "auto" | "" => Ok(KernelForms::Auto),
            "hardware" | "gpu" => Ok(KernelForms::Hardware),
            "software" | "cpu" => Ok(KernelForms::Software),
            other => Err(Error::input(format!(
                "{KERNEL_FORMS_ENV}=`{other}`: expected auto, hardware or software"
            ))),
        }
    }
}

impl KernelForms {
    /// Whether this choice means the software forms on this adapter.
    fn software(self, info: &wgpu::AdapterInfo) -> bool {
        match self {
            KernelForms::Auto => is_software(info),
            KernelForms::Hardware => false,
            KernelForms::Software => true,
        }
    }

    /// The choice in `TG_GPU_KERNEL_FORMS` (unset or empty: auto).
    pub fn from_env() -> Result<KernelForms> {
        match std::env::var(KERNEL_FORMS_ENV) {
            Ok(v) => v.parse(),
            Err(std::env::VarError::NotPresent) => Ok(KernelForms::Auto),
            Err(std::env::VarError::NotUnicode(_)) => Err(Error::input(format!(
                "{KERNEL_FORMS_ENV} is not UTF-8: expected auto, hardware or software"
            ))),
        }
    }
}

pub struct Context {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub features: wgpu::Features,
    pub limits: wgpu::Limits,
    pub(crate) registry: Registry,
    pub(crate) pool: BufferPool,
    /// Errors wgpu reported outside any error scope (normally none); surfaced at the next `submit`.
    uncaptured: Arc<Mutex<Vec<String>>>,
    /// Why the device was lost, once it was (set by wgpu's device-lost callback).
    lost: Arc<Mutex<Option<String>>>,
    pub(crate) counters: Counters,
    /// Whether kernels take their software-adapter forms (see [`KernelForms`]).
    software_forms: bool,
}

/// Running totals of the work a context has done, for steady-state checks: a loop that repeats a frame must
/// leave `buffers`, `bind_groups` and `pipelines` unchanged and add the same submissions, dispatches and
/// readbacks per frame.
#[derive(Default)]
pub(crate) struct Counters {
    pub submissions: std::sync::atomic::AtomicUsize,
    pub dispatches: std::sync::atomic::AtomicUsize,
    pub readbacks: std::sync::atomic::AtomicUsize,
    pub uploads: std::sync::atomic::AtomicUsize,
    pub upload_bytes: std::sync::atomic::AtomicUsize,
    pub bind_groups: std::sync::atomic::AtomicUsize,
    pub uniform_writes: std::sync::atomic::AtomicUsize,
    pub readback_bytes: std::sync::atomic::AtomicUsize,
    pub shared_lookups: std::sync::atomic::AtomicUsize,
}

impl Counters {
    pub(crate) fn bump(c: &std::sync::atomic::AtomicUsize) {
        c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

/// A snapshot of [`Context::counts`]; subtract two to get what happened in between.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Queue submissions (recorded stages and the copies of readbacks).
    pub submissions: usize,
    /// Compute dispatches recorded.
    pub dispatches: usize,
    /// GPU → host transfers (each waits for the GPU).
    pub readbacks: usize,
    /// GPU buffers created: pooled, staging and persistent uploads.
    pub buffers: usize,
    pub bind_groups: usize,
    pub pipelines: usize,
    /// Bytes held by persistent uploads (weights and per-engine buffers).
    pub upload_bytes: usize,
    /// Dispatch uniforms written (a stage recorded again with unchanged params writes none: `Stage`'s plan).
    pub uniform_writes: usize,
    /// Bytes brought back to the host by readbacks.
    pub readback_bytes: usize,
    /// Kernel and bind-group lookups a stage's plan could not answer, which went to the context's shared caches
    /// (under their locks). A stage recorded again with the same kernels and buffers makes none.
    pub shared_lookups: usize,
}

impl std::ops::Sub for Counts {
    type Output = Counts;
    fn sub(self, o: Counts) -> Counts {
        Counts {
            submissions: self.submissions - o.submissions,
            dispatches: self.dispatches - o.dispatches,
            readbacks: self.readbacks - o.readbacks,
            buffers: self.buffers - o.buffers,
            bind_groups: self.bind_groups - o.bind_groups,
            pipelines: self.pipelines - o.pipelines,
            upload_bytes: self.upload_bytes - o.upload_bytes,
            uniform_writes: self.uniform_writes - o.uniform_writes,
            readback_bytes: self.readback_bytes - o.readback_bytes,
            shared_lookups: self.shared_lookups - o.shared_lookups,
        }
    }
}

fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
        || info.name.to_ascii_lowercase().contains("llvmpipe")
        || info.name.to_ascii_lowercase().contains("lavapipe")
        || info.name.to_ascii_lowercase().contains("swiftshader")
}

fn backends() -> wgpu::Backends {
    // GL is left out unless asked for through WGPU_BACKEND: llvmpipe's GL deadlocks under parallel tests.
    wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if std::env::var_os("WGPU_BACKEND").is_none() {
        desc.backends = backends();
    }
    wgpu::Instance::new(desc)
}

/// The bytes of a tensor of `shape` and `dtype`, or None when the count overflows.
pub(crate) fn checked_numel(shape: &[usize], dtype: DType) -> Option<usize> {
    shape
        .iter()
        .try_fold(dtype.size(), |acc, &d| acc.checked_mul(d))
}

/// An error from a stage's scope, naming the stage; out-of-memory says so in words and what to do.
pub(crate) fn scope_error(what: &str, e: wgpu::Error) -> Error {
    match e {
        wgpu::Error::OutOfMemory { .. } => Error::kernel(
            what,
            format!(
                "the GPU device ran out of memory ({e}): use smaller inputs, fewer frames at once, or an adapter \
                 with more memory"
            ),
        ),
        e => Error::kernel(what, e.to_string()),
    }
}

/// Every adapter this machine offers on the backends tg-gpu uses.
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let inst = instance();
    pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

fn rank(info: &wgpu::AdapterInfo) -> u32 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl Context {
    /// The one adapter-choice rule of every command: the `--adapter` value when given, else `TG_GPU_ADAPTER`,
    /// else auto.
    pub fn open(adapter: Option<&str>) -> Result<Context> {
        match adapter {
            Some(s) => Context::new(s.parse::<AdapterChoice>()?),
            None => Context::from_env(),
        }
    }

    /// Adapter choice from `TG_GPU_ADAPTER` (default auto).
    pub fn from_env() -> Result<Context> {
        let choice = match std::env::var(ADAPTER_ENV) {
            // An empty variable (`TG_GPU_ADAPTER= cmd`) is unset: auto.
            Ok(v) if v.is_empty() => AdapterChoice::Auto,
            Ok(v) => v.parse()?,
            Err(_) => AdapterChoice::Auto,
        };
        Context::new(choice)
    }

    pub fn new(choice: AdapterChoice) -> Result<Context> {
        let inst = instance();
        let mut adapters: Vec<wgpu::Adapter> =
            pollster::block_on(inst.enumerate_adapters(backends()));
        if std::env::var_os("WGPU_BACKEND").is_some() {
            adapters = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
        }
        let found: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
            })
            .collect();
        adapters.retain(|a| {
            let sw = is_software(&a.get_info());
            match choice {
                AdapterChoice::Auto => true,
                AdapterChoice::Hardware => !sw,
                AdapterChoice::Software => sw,
            }
        });
        adapters.sort_by_key(|a| {
            let i = a.get_info();
            (if is_software(&i) { 10 } else { 0 }) + rank(&i)
        });
        let adapter = adapters.into_iter().next().ok_or_else(|| {
            let what = match choice {
                AdapterChoice::Auto => "any adapter",
                AdapterChoice::Hardware => "a hardware adapter",
                AdapterChoice::Software => {
                    "a software adapter (install mesa-vulkan-drivers for lavapipe)"
                }
            };
            let only_software = !found.is_empty()
                && matches!(choice, AdapterChoice::Hardware)
                && found.iter().all(|f| f.contains("Cpu") || f.to_ascii_lowercase().contains("llvmpipe"));
            if only_software {
                return Error::NoAdapter(format!(
                    "wanted {what}, but only a software adapter was found: [{}]. Use --adapter software (or \
                     auto), or run on a machine with a GPU driver",
                    found.join(", ")
                ));
            }
            Error::NoAdapter(format!(
                "wanted {what}; found: [{}]. Install a Vulkan driver (on Debian: `apt-get install \
                 mesa-vulkan-drivers libvulkan1`) or choose another with --adapter / {ADAPTER_ENV}",
                found.join(", ")
            ))
        })?;
        Self::from_adapter(adapter)
    }

    fn from_adapter(adapter: wgpu::Adapter) -> Result<Context> {
        let info = adapter.get_info();
        let software_forms = KernelForms::from_env()?.software(&info);
        let offered = adapter.features();
        // Only what the kernels use, and only when offered: every user of these has a fallback.
        let wanted = wgpu::Features::SHADER_F16
            | wgpu::Features::SUBGROUP
            | wgpu::Features::TIMESTAMP_QUERY
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS;
        let features = offered & wanted;
        let alimits = adapter.limits();
        // Take the adapter's ceilings for the sizes big models need; keep WebGPU defaults elsewhere.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: alimits.max_storage_buffer_binding_size,
            max_buffer_size: alimits.max_buffer_size,
            max_storage_buffers_per_shader_stage: alimits
                .max_storage_buffers_per_shader_stage
                .min(16),
            max_compute_workgroup_storage_size: alimits.max_compute_workgroup_storage_size,
            max_compute_invocations_per_workgroup: alimits.max_compute_invocations_per_workgroup,
            max_compute_workgroup_size_x: alimits.max_compute_workgroup_size_x,
            max_compute_workgroup_size_y: alimits.max_compute_workgroup_size_y,
            max_compute_workgroup_size_z: alimits.max_compute_workgroup_size_z,
            max_compute_workgroups_per_dimension: alimits.max_compute_workgroups_per_dimension,
            max_bind_groups: alimits.max_bind_groups.min(4),
            ..wgpu::Limits::default()
        };
        let desc = wgpu::DeviceDescriptor {
            label: Some("tg-gpu"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| Error::Device(format!("request_device on {}: {e}", info.name)))?;
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let sink = uncaptured.clone();
        // wgpu's default handler panics; keep the message and report it as an error instead.
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let lost = Arc::new(Mutex::new(None));
        let why = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut w) = why.lock() {
                *w = Some(match reason {
                    wgpu::DeviceLostReason::Destroyed => format!("destroyed: {msg}"),
                    wgpu::DeviceLostReason::Unknown => msg,
                });
            }
        });
        Ok(Context {
            device,
            queue,
            info,
            features,
            limits,
            registry: Registry::default(),
            pool: BufferPool::default(),
            uncaptured,
            lost,
            counters: Counters::default(),
            software_forms,
        })
    }

    pub fn has_subgroups(&self) -> bool {
        self.features.contains(wgpu::Features::SUBGROUP)
    }
    pub fn has_f16(&self) -> bool {
        self.features.contains(wgpu::Features::SHADER_F16)
    }
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }
    /// Whether the adapter runs on the CPU. Decides where stages run and what the banners say; kernel shapes
    /// follow [`Context::software_forms`] instead.
    pub fn is_software(&self) -> bool {
        is_software(&self.info)
    }

    /// Whether kernels pick their software-adapter forms: the adapter's kind unless `TG_GPU_KERNEL_FORMS` or
    /// [`Context::set_kernel_forms`] says otherwise.
    pub fn software_forms(&self) -> bool {
        self.software_forms
    }

    /// Choose the kernel forms for kernels picked from now on (those already built keep theirs).
    pub fn set_kernel_forms(&mut self, forms: KernelForms) {
        self.software_forms = forms.software(&self.info);
    }

    /// One line naming the adapter, for logs and bench headers.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}{}{}){}",
            self.info.name,
            self.info.backend,
            self.info.device_type,
            if self.info.driver.is_empty() {
                String::new()
            } else {
                format!(", {}", self.info.driver)
            },
            if self.info.driver_info.is_empty() {
                String::new()
            } else {
                format!(" {}", self.info.driver_info)
            },
            // Say so when the kernel forms are not the adapter's own, so no bench figure is misread.
            match (self.software_forms, self.is_software()) {
                (false, true) => " [hardware kernel forms]",
                (true, false) => " [software kernel forms]",
                _ => "",
            },
        )
    }

    /// Fill every pooled allocation with 0xFFFFFFFF (NaN as f32) so a kernel that skips an element is caught.
    pub fn set_poison(&self, on: bool) {
        self.pool.set_poison(on);
    }

    /// Number of GPU buffers the pool has created so far (steady-state loops must leave it unchanged).
    pub fn pool_allocations(&self) -> usize {
        self.pool.allocations()
    }

    /// Bytes of GPU memory the pool holds (every pooled and staging buffer it created; it frees none).
    pub fn pool_bytes(&self) -> u64 {
        self.pool.bytes()
    }

    /// The running totals of submissions, dispatches, readbacks and object creations.
    pub fn counts(&self) -> Counts {
        use std::sync::atomic::Ordering::Relaxed;
        let c = &self.counters;
        Counts {
            submissions: c.submissions.load(Relaxed),
            dispatches: c.dispatches.load(Relaxed),
            readbacks: c.readbacks.load(Relaxed),
            buffers: self.pool.allocations() + c.uploads.load(Relaxed),
            bind_groups: c.bind_groups.load(Relaxed),
            pipelines: self.registry.pipelines(),
            upload_bytes: c.upload_bytes.load(Relaxed),
            uniform_writes: c.uniform_writes.load(Relaxed),
            readback_bytes: c.readback_bytes.load(Relaxed),
            shared_lookups: c.shared_lookups.load(Relaxed),
        }
    }

    /// Run `f` inside validation and out-of-memory error scopes; an error caught there names `what`.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let e1 = pollster::block_on(val.pop());
        let e2 = pollster::block_on(oom.pop());
        if let Some(e) = e1.or(e2) {
            // On a lost device every object is invalid, so the scope reports that first: say the loss.
            self.check_lost(what)?;
            return Err(scope_error(what, e));
        }
        self.take_uncaptured(what)?;
        Ok(out)
    }

    /// An error once the device is lost (a driver reset, `Device::destroy`): wgpu then does nothing and reports
    /// nothing, so every submission asks. The non-blocking poll runs wgpu's maintenance, which is where it calls
    /// the lost callback after a `destroy` (a loss the driver reports calls it at once).
    pub fn check_lost(&self, what: &str) -> Result<()> {
        let _ = self.device.poll(wgpu::PollType::Poll);
        let why = self.lost.lock().ok().and_then(|w| w.clone());
        match why {
            Some(why) => Err(Error::Device(format!(
                "{what}: the GPU device was lost ({why}); this and any later work was not done: open a new \
                 context (restart the command)"
            ))),
            None => Ok(()),
        }
    }

    /// Errors reported outside the error scopes since the last call, and device loss, as one error naming `what`.
    pub(crate) fn take_uncaptured(&self, what: &str) -> Result<()> {
        self.check_lost(what)?;
        let mut v = self
            .uncaptured
            .lock()
            .map_err(|_| Error::Device("error sink poisoned".into()))?;
        if v.is_empty() {
            return Ok(());
        }
        let msg = v.join("; ");
        v.clear();
        Err(Error::kernel(what, msg))
    }

    fn check_binding_size(&self, what: &str, bytes: u64) -> Result<()> {
        let max = self.limits.max_storage_buffer_binding_size;
        if bytes > max || bytes > self.limits.max_buffer_size {
            return Err(Error::shape(
                what,
                format!(
                    "{bytes} bytes exceeds this adapter's storage binding limit of {max} bytes ({})",
                    self.info.name
                ),
            ));
        }
        Ok(())
    }

    /// A persistent (not pooled) storage buffer holding `data`: weights and inputs that live for the engine.
    pub fn upload<T: bytemuck::Pod>(
        &self,
        data: &[T],
        shape: &[usize],
        dtype: DType,
    ) -> Result<Tensor> {
        let dims = crate::gpu::tensor::Shape::new(shape)?;
        let numel = checked_numel(shape, dtype).ok_or_else(|| {
            Error::shape(
                "upload",
                format!(
                    "shape {shape:?} of {dtype:?} overflows the address space (over any limit)"
                ),
            )
        })? / dtype.size();
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() != numel * dtype.size() {
            return Err(Error::shape(
                "upload",
                format!(
                    "{} bytes given for shape {shape:?} of {dtype:?}",
                    bytes.len()
                ),
            ));
        }
        let size = (bytes.len().max(4) as u64).div_ceil(4) * 4;
        self.check_binding_size("upload", size)?;
        Counters::bump(&self.counters.uploads);
        self.counters
            .upload_bytes
            .fetch_add(bytes.len(), std::sync::atomic::Ordering::Relaxed);
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("tensor"),
            size,
            usage: Tensor::USAGE,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&buf, 0, &pad4(bytes));
        Ok(Tensor {
            buf: Arc::new(buf),
            shape: dims,
            dtype,
            offset: 0,
        })
    }

    pub fn upload_f32(&self, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        self.upload(data, shape, DType::F32)
    }
    pub fn upload_u32(&self, data: &[u32], shape: &[usize]) -> Result<Tensor> {
        self.upload(data, shape, DType::U32)
    }

    /// Overwrite an existing tensor's contents (the per-frame input path: no allocation).
    pub fn write<T: bytemuck::Pod>(&self, t: &Tensor, data: &[T]) -> Result<()> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() != t.bytes() as usize {
            return Err(Error::shape(
                "write",
                format!(
                    "{} bytes given for a tensor of {} bytes {:?}",
                    bytes.len(),
                    t.bytes(),
                    t.shape
                ),
            ));
        }
        self.queue.write_buffer(&t.buf, t.offset, &pad4(bytes));
        Ok(())
    }

    /// Copy a tensor back to the host (waits for the GPU).
    pub fn download_bytes(&self, t: &Tensor) -> Result<Vec<u8>> {
        let size = t.bytes().div_ceil(4) * 4;
        if size == 0 {
            return Ok(Vec::new());
        }
        let staging = self.pool.staging(&self.device, size);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("download"),
            });
        enc.copy_buffer_to_buffer(&t.buf, t.offset, &staging, 0, size);
        Counters::bump(&self.counters.submissions);
        self.scoped("download", || self.queue.submit(Some(enc.finish())))?;
        self.finish_readback(crate::gpu::stage::Readback {
            staging,
            size,
            bytes: t.bytes() as usize,
        })
    }

    pub fn download_f32(&self, t: &Tensor) -> Result<Vec<f32>> {
        let b = self.download_bytes(t)?;
        Ok(bytemuck::pod_collect_to_vec(&b))
    }
    pub fn download_u32(&self, t: &Tensor) -> Result<Vec<u32>> {
        let b = self.download_bytes(t)?;
        Ok(bytemuck::pod_collect_to_vec(&b))
    }
    pub fn download_i32(&self, t: &Tensor) -> Result<Vec<i32>> {
        let b = self.download_bytes(t)?;
        Ok(bytemuck::pod_collect_to_vec(&b))
    }

    /// Wait for all submitted work.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Device(format!("poll: {e}")))?;
        Ok(())
    }
}

fn pad4(bytes: &[u8]) -> std::borrow::Cow<'_, [u8]> {
    if bytes.len().is_multiple_of(4) && !bytes.is_empty() {
        std::borrow::Cow::Borrowed(bytes)
    } else {
        let mut v = bytes.to_vec();
        v.resize(bytes.len().max(4).div_ceil(4) * 4, 0);
        std::borrow::Cow::Owned(v)
    }
}
