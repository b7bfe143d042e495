//! Issue 20 class 2: device out-of-memory and device loss, provoked, come back as errors — never a panic or an
//! abort — with a message that says what happened.
//!
//! * Over the limits: a tensor whose shape overflows, or that is larger than the adapter's binding or buffer
//!   limit, is refused by the pool and by `upload` before wgpu sees it; a raw buffer over `max_buffer_size` inside
//!   `Context::scoped` comes back as an `Err` from the error scope.
//! * Real out-of-memory: in a child process (this test binary re-run with `TG_GPU_OOM_CHILD`), the address space
//!   is capped 768 MiB above what the open context uses (`RLIMIT_AS`), and 128 MiB pooled tensors are allocated
//!   stage by stage until the device runs out (lavapipe's device memory is host memory). The child must get an
//!   `Err` naming the stage and out-of-memory, and exit normally; the parent checks it did (exit 0, not 134).
//! * Device loss: after `Device::destroy`, every later stage, upload and download returns an error that says the
//!   device was lost.

mod common;

use std::process::Command;

use tg_gpu::gpu::{Context, DType};
use tg_gpu::ops::elementwise::add;

fn context() -> Context {
    Context::from_env().unwrap_or_else(|e| panic!("test needs a wgpu adapter: {e}"))
}

#[test]
fn over_the_limits_is_an_error_before_wgpu() {
    let ctx = context();
    let max = ctx.limits.max_storage_buffer_binding_size;
    // Shapes whose element count overflows usize, and one just over the binding limit.
    for shape in [
        vec![1usize << 40, 1 << 40],
        vec![usize::MAX, 2],
        vec![max as usize / 4 + 1],
    ] {
        let e = ctx
            .run("oversized", |st| st.alloc(&shape, DType::F32).map(drop))
            .expect_err("an oversized tensor must be refused");
        let m = e.to_string();
        assert!(
            m.contains("oversized") && m.contains("limit"),
            "{shape:?}: {m}"
        );
    }
    // A raw buffer over max_buffer_size: wgpu's validation, caught by the scope.
    let big = ctx.limits.max_buffer_size.saturating_add(4);
    let r = ctx.scoped("raw buffer", || {
        ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("too big"),
            size: big,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        })
    });
    let m = r.expect_err("a buffer over max_buffer_size").to_string();
    assert!(m.contains("raw buffer"), "{m}");
    // The context is still usable.
    let a = ctx.upload_f32(&[1.0, 2.0], &[2]).unwrap();
    let y = ctx.run("after", |st| add(st, &a, &a)).unwrap();
    assert_eq!(ctx.download_f32(&y).unwrap(), vec![2.0, 4.0]);
}

/// Virtual memory of this process now, bytes (Linux `/proc/self/status`).
fn vm_size() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let kb: u64 = s
        .lines()
        .find_map(|l| l.strip_prefix("VmSize:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    kb * 1024
}

const CHILD_ENV: &str = "TG_GPU_OOM_CHILD";
const HEADROOM: u64 = 768 << 20;

/// The child's half: cap the address space, then allocate until the device runs out.
#[test]
fn oom_child() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return;
    }
    let ctx = context();
    // Warm the kernel path first, so the JIT's own memory is in the baseline.
    let a = ctx.upload_f32(&[1.0, 2.0], &[2]).unwrap();
    ctx.run("warm", |st| add(st, &a, &a)).unwrap();
    let cap = vm_size() + HEADROOM;
    let lim = libc::rlimit {
        rlim_cur: cap,
        rlim_max: cap,
    };
    // SAFETY: setrlimit with a valid struct.
    assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_AS, &lim) }, 0);
    let n = (ctx.limits.max_storage_buffer_binding_size.min(128 << 20) / 4) as usize;
    let mut held = Vec::new();
    for i in 0..64 {
        match ctx.run(&format!("alloc {i}"), |st| st.alloc(&[n], DType::F32)) {
            Ok(t) => held.push(t),
            Err(e) => {
                println!("OOM-ERROR after {} tensors: {e}", held.len());
                return;
            }
        }
    }
    println!("NO-OOM after {} tensors", held.len());
}

#[test]
fn device_out_of_memory_is_an_error_not_an_abort() {
    let exe = std::env::current_exe().unwrap();
    let o = Command::new(exe)
        .args(["--exact", "oom_child", "--nocapture", "--test-threads", "1"])
        .env(CHILD_ENV, "1")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(0),
        "the child died ({:?}):\n{out}\n{err}",
        o.status
    );
    // The harness prints `test oom_child ... ` on the same line.
    let line = out
        .lines()
        .find(|l| l.contains("OOM-ERROR") || l.contains("NO-OOM"))
        .unwrap_or_else(|| panic!("no verdict from the child:\n{out}\n{err}"));
    assert!(line.contains("OOM-ERROR"), "{line}");
    let l = line.to_ascii_lowercase();
    assert!(
        l.contains("alloc ") && l.contains("ran out of memory"),
        "{line}"
    );
}

#[test]
fn device_loss_is_an_error_on_every_later_call() {
    let ctx = context();
    let a = ctx.upload_f32(&[1.0, 2.0, 3.0, 4.0], &[4]).unwrap();
    let y = ctx.run("before", |st| add(st, &a, &a)).unwrap();
    assert_eq!(ctx.download_f32(&y).unwrap(), vec![2.0, 4.0, 6.0, 8.0]);
    ctx.device.destroy();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let stage = ctx.run("after loss", |st| add(st, &a, &a).map(drop));
        let down = ctx.download_f32(&y);
        let up = ctx
            .upload_f32(&[1.0], &[1])
            .and_then(|t| ctx.download_f32(&t));
        (stage, down, up)
    }));
    let (stage, down, up) = r.expect("work on a lost device must not panic");
    for (what, r) in [
        ("stage", stage.map(drop)),
        ("download", down.map(drop)),
        ("upload", up.map(drop)),
    ] {
        let m = r
            .expect_err(&format!("{what} on a lost device must fail"))
            .to_string();
        assert!(m.contains("lost"), "{what}: {m}");
    }
}
