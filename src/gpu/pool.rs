//! Buffer pool. Every buffer a stage allocates comes from here and goes back when the last `Tensor` holding it is
//! dropped (the pool keeps one reference, so "free" means a strong count of 1). A loop that runs the same work
//! again therefore finds every buffer it needs and creates none; `allocations()` lets tests prove it.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// Free lists keyed by (rounded size, usage bits).
type Buckets = HashMap<(u64, u32), Vec<Arc<wgpu::Buffer>>>;

#[derive(Default)]
pub(crate) struct BufferPool {
    storage: Mutex<Buckets>,
    staging: Mutex<Vec<wgpu::Buffer>>,
    /// Timestamp query sets of profiled stages, with their query counts, free for the next profiled stage.
    query_sets: Mutex<Vec<(u32, wgpu::QuerySet)>>,
    poison_src: Mutex<Option<wgpu::Buffer>>,
    allocations: AtomicUsize,
    /// Bytes of every pooled and staging buffer created (the pool frees nothing, so this is what it holds).
    bytes: AtomicU64,
    poison: AtomicBool,
}

/// Sizes are rounded up so that nearby shapes share buffers.
fn bucket(size: u64) -> u64 {
    if size <= 256 {
        256
    } else {
        size.div_ceil(256) * 256
    }
}

impl BufferPool {
    pub fn set_poison(&self, on: bool) {
        self.poison.store(on, Ordering::Relaxed);
    }
    pub fn poison(&self) -> bool {
        self.poison.load(Ordering::Relaxed)
    }
    pub fn allocations(&self) -> usize {
        self.allocations.load(Ordering::Relaxed)
    }
    pub fn bytes(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }

    pub fn acquire(
        &self,
        device: &wgpu::Device,
        size: u64,
        usage: wgpu::BufferUsages,
    ) -> Arc<wgpu::Buffer> {
        let size = bucket(size);
        let mut map = self.storage.lock().unwrap_or_else(|e| e.into_inner());
        let list = map.entry((size, usage.bits())).or_default();
        if let Some(b) = list.iter().find(|b| Arc::strong_count(b) == 1) {
            return b.clone();
        }
        self.allocations.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(size, Ordering::Relaxed);
        let b = Arc::new(device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("pooled"),
            size,
            usage,
            mapped_at_creation: false,
        }));
        list.push(b.clone());
        b
    }

    /// A buffer of at least `size` bytes of 0xFF, copied over fresh allocations when poisoning is on.
    pub fn poison_source(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        size: u64,
    ) -> wgpu::Buffer {
        let mut src = self.poison_src.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(b) = src.as_ref() {
            if b.size() >= size {
                return b.clone();
            }
        }
        let size = bucket(size).max(1 << 20);
        let b = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("poison"),
            size,
            usage: wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        queue.write_buffer(&b, 0, &vec![0xFFu8; size as usize]);
        *src = Some(b.clone());
        b
    }

    pub fn staging(&self, device: &wgpu::Device, size: u64) -> wgpu::Buffer {
        let mut v = self.staging.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = v.iter().position(|b| b.size() >= size) {
            return v.swap_remove(i);
        }
        self.allocations.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(bucket(size), Ordering::Relaxed);
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: bucket(size),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub fn return_staging(&self, b: wgpu::Buffer) {
        self.staging
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(b);
    }

    /// A timestamp query set of at least `count` queries (the smallest free one, or a new one of exactly `count`).
    pub fn query_set(&self, device: &wgpu::Device, count: u32) -> (u32, wgpu::QuerySet) {
        let mut v = self.query_sets.lock().unwrap_or_else(|e| e.into_inner());
        let best = v
            .iter()
            .enumerate()
            .filter(|(_, (n, _))| *n >= count)
            .min_by_key(|(_, (n, _))| *n)
            .map(|(i, _)| i);
        if let Some(i) = best {
            return v.swap_remove(i);
        }
        let set = device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("stage timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count,
        });
        (count, set)
    }

    pub fn return_query_set(&self, q: (u32, wgpu::QuerySet)) {
        self.query_sets
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(q);
    }
}
