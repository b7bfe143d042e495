"""Shared fixtures: the repository's files, one device context per session, the CLI binary."""

import os
import pathlib

import numpy as np
import pytest

import tg_gpu

REPO = pathlib.Path(__file__).resolve().parents[2]
SCENE = REPO / "examples" / "cgn_005274"
TINY = REPO / "tests" / "data" / "tgs-tiny"


def cli_path() -> pathlib.Path:
    """The `tg-gpu` binary: $TG_GPU_CLI, else the checkout's target/release/tg-gpu (built by `cargo build
    --release`, which python/ci.sh runs first)."""
    p = pathlib.Path(os.environ.get("TG_GPU_CLI", REPO / "target" / "release" / "tg-gpu"))
    if not p.exists():
        pytest.fail(f"the tg-gpu CLI is not built at {p}: run `cargo build --release` (or set TG_GPU_CLI)")
    return p


@pytest.fixture(scope="session")
def ctx():
    return tg_gpu.Context()


@pytest.fixture(scope="session")
def scene():
    return np.load(SCENE / "cloud.npy"), np.load(SCENE / "mask.npy")


@pytest.fixture(scope="session")
def grasp_cloud(ctx):
    return tg_gpu.GraspCloud(ctx, quiet=True)


@pytest.fixture(scope="session")
def cpu_cloud():
    return tg_gpu.GraspCloud(backend="cpu")


def small_cloud(n=2048, seed=0):
    """A tabletop-like cloud of n points: a 40 cm table at z = 0 and a 6 cm box on it (the mask), metres."""
    rng = np.random.default_rng(seed)
    nb = n // 4
    table = np.column_stack([rng.uniform(-0.2, 0.2, n - nb), rng.uniform(-0.2, 0.2, n - nb), np.zeros(n - nb)])
    face = rng.integers(0, 5, nb)
    u, v = rng.uniform(-0.03, 0.03, nb), rng.uniform(-0.03, 0.03, nb)
    box = np.empty((nb, 3))
    box[:, 0] = np.where(face == 0, 0.03, np.where(face == 1, -0.03, u))
    box[:, 1] = np.where(face == 2, 0.03, np.where(face == 3, -0.03, v))
    box[:, 2] = np.where(face == 4, 0.06, rng.uniform(0.0, 0.06, nb))
    box[face == 4, 0], box[face == 4, 1] = u[face == 4], v[face == 4]
    pts = np.vstack([table, box]).astype(np.float32)
    mask = np.zeros(n, dtype=bool)
    mask[n - nb:] = True
    return np.ascontiguousarray(pts), mask
