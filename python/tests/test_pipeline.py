"""The image path on the tiny TGS fixture (seeded weights: the geometry is meaningless, but every pose must be a
finite rigid transform) and its steady state: after the first frame, one submission and one readback per frame
and no GPU buffer created (the library's counters)."""

import numpy as np
import pytest

import tg_gpu
from conftest import TINY


def rigid(p):
    r = p[:3, :3]
    return (np.all(np.isfinite(p)) and np.allclose(r.T @ r, np.eye(3), atol=1e-4)
            and np.isclose(np.linalg.det(r), 1.0, atol=1e-4) and np.array_equal(p[3], [0, 0, 0, 1]))


@pytest.fixture(scope="module")
def pipe(ctx):
    return tg_gpu.Pipeline(ctx, tgs=TINY / "tiny_tgs.safetensors", dinov2=TINY / "tiny_dinov2_pg.safetensors",
                           no_threshold=True, quiet=True)


def test_tiny_fixture_frames(pipe):
    """Two frames (each about half a minute on a software adapter): the first warms the pipeline up, the
    second, with another input kind (RGB + mask + pose + object size), must cost one submission and one readback
    and create no GPU buffer, bind group or pipeline."""
    rgba = tg_gpu.read_image(TINY / "input.png")
    assert rgba.dtype == np.uint8 and rgba.ndim == 3 and rgba.shape[2] == 4
    copied = tg_gpu._tg_gpu._input_bytes_copied()
    first = pipe.run(rgba)
    # An RGBA uint8 image is read in place: no byte of it is copied by the binding.
    assert tg_gpu._tg_gpu._input_bytes_copied() == copied
    assert first.frame.startswith("camera")
    assert first.scale_source == "nominal"
    assert first.cloud.shape == (pipe.points, 3) and first.cloud.dtype == np.float32
    assert len(first) > 0 and all(rigid(p) for p in first.poses)

    rgb = np.ascontiguousarray(rgba[:, :, :3])
    mask = rgba[:, :, 3] > 127
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.5]
    copied = tg_gpu._tg_gpu._input_bytes_copied()
    g = pipe.run(rgb, mask=mask, camera_pose=pose, object_size=0.1)
    # RGB gains its alpha in one conversion (H·W·4 bytes); the bool mask is read in place; the 4×4 pose is copied.
    assert tg_gpu._tg_gpu._input_bytes_copied() == copied + rgba.size + 16 * 8
    c = g.counts
    assert c["readbacks"] == 1, c
    assert c["submissions"] == 1, c
    assert c["buffers"] == 0 and c["pipelines"] == 0, c
    assert g.frame.startswith("world")
    assert g.scale_source == "object-size"
    assert len(g) > 0 and g.poses.shape == (len(g), 4, 4) and g.poses.dtype == np.float64
    assert all(rigid(p) for p in g.poses)
    ext = g.cloud.max(0) - g.cloud.min(0)
    assert np.isclose(ext.max(), 0.1, rtol=1e-3)
    assert g.to_graspnet().shape == (len(g), 17)
    png = g.to_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_frames_in_flight_equal_run(pipe):
    """Two frames submitted before either is collected, collected newest first, give the grasps `run` gives; a
    ticket is collected once."""
    rgba = tg_gpu.read_image(TINY / "input.png")
    mirrored = np.ascontiguousarray(rgba[:, ::-1])
    want = [pipe.run(rgba, camera_distance=0.6), pipe.run(mirrored, camera_distance=0.6)]
    tickets = [pipe.submit(rgba, camera_distance=0.6), pipe.submit(mirrored, camera_distance=0.6)]
    assert "in flight" in repr(tickets[0])
    got = [None, None]
    for i in (1, 0):
        got[i] = pipe.collect(tickets[i])
    for g, w in zip(got, want):
        assert len(g) == len(w) and len(g) > 0
        assert np.array_equal(g.poses, w.poses)
        assert np.array_equal(g.scores, w.scores)
    assert not np.array_equal(got[0].poses, got[1].poses)
    with pytest.raises(tg_gpu.InputError, match="already collected"):
        pipe.collect(tickets[0])
