"""1,000 `run` calls in one process with flat RSS.

A full Contact-GraspNet run costs about 2 s here even on the cheapest path (CPU reference, 2048 points, 2 shared
cores) and longer on a software GPU, so 1,000 of them would take over half an hour. The suite therefore splits the
soak, each part measured with flat RSS:

* 1,000 `GraspCloud.run` calls through the binding's whole per-call path — argument checks, the copy of the
  cloud and mask into the library's scene, the GIL released around the library's `run`, the error mapped back —
  on a cloud the library rejects at its input validation (one coordinate beyond 1000 m), so the network is not run;
* 1,000 reads of a full result's arrays and `to_graspnet()` (the result side of the binding);
* `TG_GPU_SOAK_RUNS` full runs (default 20, CPU reference on 2048 points) with the RSS of the last half compared
  with the first half; set TG_GPU_SOAK_RUNS=1000 for the whole soak of full runs (a few seconds per hundred on a
  GPU: `TG_GPU_SOAK_BACKEND=gpu`)."""

import gc
import os

import numpy as np
import pytest

import tg_gpu
from conftest import small_cloud

pytestmark = pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="RSS from /proc (Linux)")

MiB = 2**20


def rss():
    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_thousand_rejected_runs_flat_rss(cpu_cloud):
    pts, mask = small_cloud(20000)
    pts[-1, 0] = 5000.0  # beyond ±1000 m: refused by the library's check, after the binding's work
    for _ in range(50):
        with pytest.raises(tg_gpu.InputError):
            cpu_cloud.run(pts, mask=mask)
    start = rss()
    for _ in range(1000):
        try:
            cpu_cloud.run(pts, mask=mask)
        except tg_gpu.InputError:
            pass
        else:
            pytest.fail("expected InputError")
    grown = rss() - start
    print(f"1000 rejected runs (20000 points each): RSS grew {grown / MiB:.2f} MiB")
    assert grown < 4 * MiB


@pytest.fixture(scope="module")
def soak_net(cpu_cloud):
    if os.environ.get("TG_GPU_SOAK_BACKEND", "cpu") == "gpu":
        return tg_gpu.GraspCloud(tg_gpu.Context(), quiet=True)
    return cpu_cloud


def test_full_runs_flat_rss(soak_net):
    pts, mask = small_cloud()
    n = max(int(os.environ.get("TG_GPU_SOAK_RUNS", "20")), 4)
    g = None
    samples = []
    for i in range(n):
        g = soak_net.run(pts, mask=mask)
        _ = g.poses, g.to_graspnet(), g.timings
        samples.append(rss())
    half = n // 2
    grown = max(samples[half:]) - samples[half - 1]
    print(f"{n} full runs ({soak_net.backend}): RSS {samples[0] / MiB:.1f} -> {samples[-1] / MiB:.1f} MiB; "
          f"second half grew {grown / MiB:.2f} MiB")
    assert grown < 8 * MiB

    # The result side, 1,000 times on the last result.
    start = rss()
    for _ in range(1000):
        arrays = (g.poses, g.scores, g.widths, g.contacts, g.approach, g.baseline, g.flags, g.to_graspnet())
        assert np.isfinite(arrays[0]).all()
    grown = rss() - start
    print(f"1000 result reads: RSS grew {grown / MiB:.2f} MiB")
    assert grown < 2 * MiB
