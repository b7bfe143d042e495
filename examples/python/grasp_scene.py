#!/usr/bin/env python3
"""Grasps for the shipped scene (examples/cgn_005274) through the tg_gpu wheel: prints the best grasps and saves
a picture of the cloud with them drawn.

    pip install <the tg_gpu wheel>          # python/ci.sh builds one; or `maturin develop` in python/
    python examples/python/grasp_scene.py [--adapter software] [--png grasps.png] [--cpu]
"""

import argparse
import pathlib

import numpy as np

import tg_gpu

SCENE = pathlib.Path(__file__).resolve().parents[1] / "cgn_005274"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cloud", default=SCENE / "cloud.npy", help="(N, 3) float32 .npy, metres")
    ap.add_argument("--mask", default=SCENE / "mask.npy", help="(N,) bool .npy, the target object")
    ap.add_argument("--adapter", default=None, help="auto, hardware or software (default: $TG_GPU_ADAPTER, auto)")
    ap.add_argument("--cpu", action="store_true", help="the CPU reference network instead of the GPU")
    ap.add_argument("--top-k", type=int, default=10)
    ap.add_argument("--png", default="grasps.png", help="where to save the picture")
    a = ap.parse_args()

    points = np.load(a.cloud).astype(np.float32, copy=False)
    mask = np.load(a.mask).astype(bool, copy=False)
    if a.cpu:
        net = tg_gpu.GraspCloud(backend="cpu")
        print("backend: CPU reference")
    else:
        ctx = tg_gpu.Context(a.adapter)
        print("adapter:", ctx.info["description"])
        net = tg_gpu.GraspCloud(ctx)

    g = net.run(points, mask=mask, top_k=a.top_k)
    print(f"{len(points)} points -> {g.n_network_points} network points; kept {len(g)} grasps")
    print("timings:")
    for stage, ms in g.timings.items():
        print(f"  {stage:<50} {ms:10.1f} ms")
    print("best grasps (input frame, metres):")
    print("  rank  score   opening  contact                        approach")
    for i in range(len(g)):
        c, ap_ = g.contacts[i], g.approach[i]
        print(f"  {i:>4}  {g.scores[i]:.3f}  {g.widths[i]:.4f}   [{c[0]:+.4f}, {c[1]:+.4f}, {c[2]:+.4f}]"
              f"   [{ap_[0]:+.3f}, {ap_[1]:+.3f}, {ap_[2]:+.3f}]")
    print("pose of the best grasp (4x4, gripper base in the input frame):")
    print(np.array2string(g.poses[0], precision=4, suppress_small=True) if len(g) else "  (none)")
    pathlib.Path(a.png).write_bytes(g.to_png(points, mask))
    print("wrote", a.png)


if __name__ == "__main__":
    main()
