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

/// Most dimensions a tensor has (the widest in the models is 4).
pub const MAX_RANK: usize = 8;

/// A tensor's dimensions, held inline: a `Tensor` is cloned, viewed and reshaped per dispatch, and none of that
/// allocates. Reads as a `&[usize]` (`Deref`).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Shape {
    dims: [usize; MAX_RANK],
    rank: usize,
}

impl Shape {
    /// `dims` as a shape; an error past `MAX_RANK` dimensions.
    pub fn new(dims: &[usize]) -> crate::Result<Shape> {
        if dims.len() > MAX_RANK {
            return Err(crate::Error::shape(
                "tensor",
                format!(
                    "{dims:?} has {} dimensions, more than the {MAX_RANK} a tensor may have",
                    dims.len()
                ),
            ));
        }
        let mut s = Shape {
            dims: [0; MAX_RANK],
            rank: dims.len(),
        };
        s.dims[..dims.len()].copy_from_slice(dims);
        Ok(s)
    }
}

impl<const N: usize> From<[usize; N]> for Shape {
    fn from(dims: [usize; N]) -> Shape {
        const { assert!(N <= MAX_RANK, "more dimensions than MAX_RANK") };
        let mut s = Shape {
            dims: [0; MAX_RANK],
            rank: N,
        };
        s.dims[..N].copy_from_slice(&dims);
        s
    }
}

impl std::ops::Deref for Shape {
    type Target = [usize];
    fn deref(&self) -> &[usize] {
        &self.dims[..self.rank]
    }
}

impl std::ops::DerefMut for Shape {
    fn deref_mut(&mut self) -> &mut [usize] {
        &mut self.dims[..self.rank]
    }
}

impl std::fmt::Debug for Shape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        (**self).fmt(f)
    }
}

impl PartialEq<[usize]> for Shape {
    fn eq(&self, o: &[usize]) -> bool {
        **self == *o
    }
}

impl<const N: usize> PartialEq<[usize; N]> for Shape {
    fn eq(&self, o: &[usize; N]) -> bool {
        **self == o[..]
    }
}

impl PartialEq<Vec<usize>> for Shape {
    fn eq(&self, o: &Vec<usize>) -> bool {
        **self == o[..]
    }
}

impl PartialEq<&[usize]> for Shape {
    fn eq(&self, o: &&[usize]) -> bool {
        **self == **o
    }
}

#[derive(Clone, Debug)]
pub struct Tensor {
    pub buf: Arc<wgpu::Buffer>,
    pub shape: Shape,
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
            shape: Shape::new(shape)?,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_read_as_slices_and_refuse_too_many_dimensions() {
        let s = Shape::new(&[2, 3, 4]).unwrap();
        assert_eq!(&s[..], &[2, 3, 4]);
        assert_eq!(s, [2, 3, 4]);
        assert_eq!(s, vec![2, 3, 4]);
        assert_ne!(s, [2, 3]);
        assert_eq!(s, Shape::from([2, 3, 4]));
        assert_eq!(format!("{s:?}"), "[2, 3, 4]");
        let mut m = s;
        *m.last_mut().unwrap() = 7;
        assert_eq!(m, [2, 3, 7]);
        assert_eq!(s, [2, 3, 4], "a copy, not a view");
        assert!(Shape::new(&[1; MAX_RANK]).is_ok());
        let e = Shape::new(&[1; MAX_RANK + 1]).unwrap_err().to_string();
        assert!(e.contains("9 dimensions"), "{e}");
        assert_eq!(Shape::new(&[]).unwrap().len(), 0);
    }
}
