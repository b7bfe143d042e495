#!/usr/bin/env python3
"""The Python side of the per-call overhead measurement (overhead.rs beside it is the Rust side): the shipped
scene through GraspCloud.run with the same backend and options, timed per call, and the binding's own share of
each call (the call's wall time minus the library's time inside it: `run`'s stages, the scene copy excluded).

    python python/examples/overhead.py [cpu|gpu] [N]       # with the wheel installed
"""

import pathlib
import statistics
import sys
import time

import numpy as np

import tg_gpu

SCENE = pathlib.Path(__file__).resolve().parents[2] / "examples" / "cgn_005274"


def main():
    backend = sys.argv[1] if len(sys.argv) > 1 else "cpu"
    n = max(int(sys.argv[2]) if len(sys.argv) > 2 else 5, 1)
    points, mask = np.load(SCENE / "cloud.npy"), np.load(SCENE / "mask.npy")
    net = tg_gpu.GraspCloud(backend=backend, quiet=True)
    wall, binding = [], []
    for _ in range(n):
        t = time.perf_counter()
        g = net.run(points, mask=mask, seed=0)
        ms = (time.perf_counter() - t) * 1e3
        lib = sum(v for k, v in g.timings.items() if k != "load input")
        wall.append(ms)
        binding.append(ms - lib)
        assert len(g) > 0
    print(f"python run backend={backend} n={n} median_ms={statistics.median(wall):.3f} min_ms={min(wall):.3f} "
          f"outside_stages_median_ms={statistics.median(binding):.3f}")


if __name__ == "__main__":
    main()
