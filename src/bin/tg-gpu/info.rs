//! `tg-gpu info`: the adapters, and the chosen one's limits and features.

use crate::context;

pub fn run(adapter: Option<&str>) -> tg_gpu::Result<()> {
    println!("adapters:");
    for a in tg_gpu::gpu::list_adapters() {
        println!(
            "  {} ({:?}, {:?}, driver {} {})",
            a.name, a.backend, a.device_type, a.driver, a.driver_info
        );
    }
    let ctx = context(adapter)?;
    println!("chosen: {}", ctx.describe());
    println!("features used: {:?}", ctx.features);
    let l = &ctx.limits;
    println!(
        "max_storage_buffer_binding_size: {}",
        l.max_storage_buffer_binding_size
    );
    println!("max_buffer_size: {}", l.max_buffer_size);
    println!(
        "max_compute_workgroup_storage_size: {}",
        l.max_compute_workgroup_storage_size
    );
    println!(
        "max_compute_invocations_per_workgroup: {}",
        l.max_compute_invocations_per_workgroup
    );
    println!(
        "max_compute_workgroups_per_dimension: {}",
        l.max_compute_workgroups_per_dimension
    );
    println!(
        "max_storage_buffers_per_shader_stage: {}",
        l.max_storage_buffers_per_shader_stage
    );
    Ok(())
}
