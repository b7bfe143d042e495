#!/usr/bin/env bash
# The adapters a real GPU differs from lavapipe by, on this machine's CPU: a chosen subset of the kernel and model
# tests on
#   1. lavapipe with 4-wide subgroups (LP_NATIVE_VECTOR_WIDTH=128; the default is 8), so a kernel that assumes a
#      subgroup width cannot land;
#   2. the GL backend (WGPU_BACKEND=gl: no subgroups, no f16, 128 MiB storage bindings), one test at a time because
#      llvmpipe's GL deadlocks under parallel tests;
#   3. the kernel forms a hardware GPU gets (TG_GPU_KERNEL_FORMS=hardware: tiled matmul and attention, tree rows,
#      GPU workgroup sizes), end to end through the golden tests.
# Each run starts with tests/adapter_choice.rs, which fails if the environment did not reach the adapter it names.
# Part of the README's test command, after `cargo test --release` (which built everything this runs).
set -euo pipefail
cd "$(dirname "$0")/.."

kernels=(--test core_kernels --test kernels_attention --test kernels_conv --test kernels_knn --test kernels_layernorm
  --test kernels_projection --test kernels_resample --test kernels_scatter_pool --test kernels_softmax
  --test kernels_transform_points --test kernels_grasp_score --test kernels_grasp_rank --test kernels_depth_fit
  --test kernels_neighbour_points --test kernels_gather_rows --test kernels_cloud_geometry --test render_gpu)

run() {
  local label=$1
  shift
  local start=$SECONDS
  echo "== adapters: $label"
  "$@"
  echo "== adapters: $label passed in $((SECONDS - start)) s"
}

run "lavapipe, 4-wide subgroups" env LP_NATIVE_VECTOR_WIDTH=128 \
  cargo test --release --test adapter_choice "${kernels[@]}" --test tgs_coarse --test cgn_gpu
# GL through llvmpipe runs a kernel several times slower than lavapipe, one test at a time: the tests that only
# repeat a covered kernel at other tile shapes or sizes past 65535 workgroups stay on Vulkan.
gl_skip=(--skip other_tile --skip other_tile_and_block --skip attention_4096 --skip past_65535 --skip workgroup_sizes_agree
  --skip real_scene --skip pipeline_run_gpu_scoring --skip turntable --skip tgs_scene --skip bench_library)
run "GL backend, one test at a time" env WGPU_BACKEND=gl \
  cargo test --release --test adapter_choice "${kernels[@]}" --test cgn_gpu -- --test-threads=1 "${gl_skip[@]}"
run "hardware kernel forms" env TG_GPU_KERNEL_FORMS=hardware \
  cargo test --release --test adapter_choice --test tgs_coarse --test cgn_gpu --test tgs_reconstruct \
  --test kernels_grasp_score --test kernels_grasp_rank --test kernels_depth_fit --test pipeline_frames
