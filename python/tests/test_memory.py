"""1,000 `run` calls in one process with flat RSS.

The cheap path that keeps this to about a minute on 2 cores: GraspCloud with backend="cpu" on a 2048-point
cloud (the network's smallest input), so the loop measures the binding (array checks, copies, result arrays, GIL
release) and the library's run, not a software GPU's speed."""

import gc
import os

import pytest

import tg_gpu
from conftest import small_cloud


def rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="RSS from /proc (Linux)")
def test_thousand_runs_flat_rss(cpu_cloud):
    pts, mask = small_cloud()
    n = int(os.environ.get("TG_GPU_SOAK_RUNS", "1000"))
    warm = 50
    for _ in range(warm):
        g = cpu_cloud.run(pts, mask=mask)
    gc.collect()
    start = rss_bytes()
    for i in range(n - warm):
        g = cpu_cloud.run(pts, mask=mask)
        _ = g.poses, g.to_graspnet(), g.timings
    gc.collect()
    grown = rss_bytes() - start
    print(f"{n} runs: RSS {start / 2**20:.1f} MiB -> {(start + grown) / 2**20:.1f} MiB")
    assert grown < 8 * 2**20, f"RSS grew {grown / 2**20:.1f} MiB over {n - warm} runs"
