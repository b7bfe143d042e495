//! `Tensor`: a GPU storage buffer with a shape and an element type. Compute is f32 throughout; f16/bf16 weights
//! are widened on the host at load time (see `weights`).

use std::sync::Arc;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    F16,
    U32,
    I32,
}

impl DType {
    pub fn size(self) -> usize {
        match self {
            DType::F16 => 2,
            _ => 4,
        }
    }
}

#[derive(Clone, Debug)]
pub struct Tensor {
    pub buf: Arc<wgpu::Buffer>,
    pub shape: Vec<usize>,
    pub dtype: DType,
    /// Byte offset into `buf` (views of one buffer; 0 for ordinary tensors).
    pub offset: u64,
}

impl Tensor {
    pub const USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
        .union(wgpu::BufferUsages::COPY_SRC)
        .union(wgpu::BufferUsages::COPY_DST)
        .union(wgpu::BufferUsages::INDIRECT);

    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn bytes(&self) -> u64 {
        (self.numel() * self.dtype.size()) as u64
    }
    /// Size as bound: whole 4-byte words, never zero.
    pub fn binding_size(&self) -> u64 {
        self.bytes().max(4).div_ceil(4) * 4
    }
    /// Same buffer, another shape of the same element count.
    pub fn reshape(&self, shape: &[usize]) -> crate::Result<Tensor> {
        let n: usize = shape.iter().product();
        if n != self.numel() {
            return Err(crate::Error::shape(
                "reshape",
                format!(
                    "{:?} ({} elements) to {shape:?} ({n} elements)",
                    self.shape,
                    self.numel()
                ),
            ));
        }
        Ok(Tensor {
            shape: shape.to_vec(),
            ..self.clone()
        })
    }
    /// Size of dimension `i` counted from the end (`dim_back(0)` is the last).
    pub fn dim_back(&self, i: usize) -> usize {
        if i < self.shape.len() {
            self.shape[self.shape.len() - 1 - i]
        } else {
            1
        }
    }
}
