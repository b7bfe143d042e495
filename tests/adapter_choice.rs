//! Asking for a hardware adapter on a machine that has only a software one (CI: lavapipe alone) says exactly that,
//! instead of telling the user to install a Vulkan driver they already have.

use std::process::Command;

#[test]
fn hardware_wanted_but_only_software_found_says_so() {
    let adapters = tg_gpu::gpu::list_adapters();
    let software_only = !adapters.is_empty()
        && adapters
            .iter()
            .all(|a| a.device_type == wgpu::DeviceType::Cpu);
    let o = Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
        .args([
            "--adapter",
            "hardware",
            "bench",
            "matmul",
            "--m",
            "8",
            "--n",
            "8",
            "--k",
            "8",
            "--reps",
            "1",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    if software_only {
        assert!(!o.status.success());
        assert!(
            e.contains("only a software adapter was found")
                && !e.contains("Install a Vulkan driver"),
            "{e}"
        );
    } else {
        // With a GPU present the request succeeds (or, with none at all, the install hint is right).
        assert!(
            o.status.success() || e.contains("Install a Vulkan driver"),
            "{e}"
        );
    }
}

/// `TG_GPU_KERNEL_FORMS=hardware` makes the software adapter pick the GPU forms (so CI runs them end to end), the
/// banner says so, and a bad value is refused by name before any work.
#[test]
fn kernel_forms_switch_reaches_the_kernels() {
    let Ok(mut ctx) = tg_gpu::gpu::Context::new(tg_gpu::gpu::AdapterChoice::Auto) else {
        panic!("no adapter: CI provides lavapipe");
    };
    ctx.set_kernel_forms(tg_gpu::gpu::KernelForms::Hardware);
    assert!(!ctx.software_forms());
    assert!(matches!(
        tg_gpu::ops::matmul::MatmulKernel::auto(&ctx, 64, 64, 64),
        tg_gpu::ops::matmul::MatmulKernel::Tiled(_)
    ));
    ctx.set_kernel_forms(tg_gpu::gpu::KernelForms::Software);
    assert!(matches!(
        tg_gpu::ops::matmul::MatmulKernel::auto(&ctx, 64, 64, 64),
        tg_gpu::ops::matmul::MatmulKernel::Blocked(_)
    ));

    let run = |v: &str| {
        Command::new(env!("CARGO_BIN_EXE_tg-gpu"))
            .arg("info")
            .env("TG_GPU_KERNEL_FORMS", v)
            .output()
            .unwrap()
    };
    let o = run("hardware");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    if ctx.is_software() {
        assert!(out.contains("[hardware kernel forms]"), "{out}");
    }
    let o = run("fastest");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        e.contains("TG_GPU_KERNEL_FORMS") && e.contains("fastest"),
        "{e}"
    );
}

/// The adapter runs of `tests/adapters.sh` really reach the adapter each one names: the GL backend without
/// subgroups or f16, lavapipe with 4-wide subgroups, the hardware kernel forms. Outside those runs this checks the
/// defaults.
#[test]
fn the_environment_picks_the_adapter_it_names() {
    let ctx = tg_gpu::gpu::Context::new(tg_gpu::gpu::AdapterChoice::Auto)
        .expect("an adapter (CI provides lavapipe)");
    let var = |k: &str| std::env::var(k).unwrap_or_default().to_ascii_lowercase();
    if var("WGPU_BACKEND") == "gl" {
        assert_eq!(ctx.info.backend, wgpu::Backend::Gl, "{}", ctx.describe());
        assert!(!ctx.has_subgroups() && !ctx.has_f16(), "{}", ctx.describe());
    }
    let llvmpipe_vk =
        ctx.info.backend == wgpu::Backend::Vulkan && ctx.info.name.contains("llvmpipe");
    if var("LP_NATIVE_VECTOR_WIDTH") == "128" && llvmpipe_vk {
        assert_eq!(
            (ctx.info.subgroup_min_size, ctx.info.subgroup_max_size),
            (4, 4),
            "{}",
            ctx.describe()
        );
    }
    match var("TG_GPU_KERNEL_FORMS").as_str() {
        "hardware" => assert!(!ctx.software_forms()),
        "software" => assert!(ctx.software_forms()),
        _ => assert_eq!(ctx.software_forms(), ctx.is_software()),
    }
}
