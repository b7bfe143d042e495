//! The GPU layer: device and adapter choice (`context`), the kernel registry (`registry`), tensors and the buffer
//! pool, and the per-stage command recording (`stage`).

pub mod context;
pub(crate) mod pool;
pub mod registry;
pub mod stage;
pub mod tensor;

pub use context::{
    list_adapters, AdapterChoice, Context, Counts, KernelForms, ADAPTER_ENV, KERNEL_FORMS_ENV,
};
pub use registry::{CompiledKernel, Kernel, ParamsLayout, Shader, ShaderSpec, Slot};
pub use stage::{split_groups, PendingReadback, Readback, Stage, MAX_GROUPS_PER_DIM};
pub use tensor::{DType, Shape, Tensor, MAX_RANK};
