"""Every bad input raises the right exception (TypeError / ValueError for numpy layout, tg_gpu.Error subclasses for
what the library refuses), with a message naming the argument, and the interpreter lives on."""

import numpy as np
import pytest

import tg_gpu
from conftest import TINY, small_cloud


def test_exception_hierarchy():
    for e in [tg_gpu.InputError, tg_gpu.WeightsError, tg_gpu.DeviceError]:
        assert issubclass(e, tg_gpu.Error)
    assert issubclass(tg_gpu.Error, Exception)


@pytest.mark.parametrize(
    "points, exc, words",
    [
        ([[0.0, 0.0, 0.0]] * 3000, TypeError, ["points", "numpy.ndarray"]),
        (np.zeros((3000, 3), np.float64), TypeError, ["points", "float32", "astype"]),
        (np.zeros((3000, 3), np.int32), TypeError, ["points", "float32"]),
        (np.zeros((3, 3000), np.float32).T, ValueError, ["points", "C-contiguous"]),
        (np.zeros((3000, 6), np.float32)[:, ::2], ValueError, ["points", "C-contiguous"]),
        (np.zeros((3000, 4), np.float32), ValueError, ["points", "(N, 3)"]),
        (np.zeros(9000, np.float32), ValueError, ["points", "(N, 3)"]),
        (np.zeros((0, 3), np.float32), tg_gpu.InputError, []),
        (np.zeros((100, 3), np.float32), tg_gpu.InputError, []),
        (np.full((3000, 3), np.nan, np.float32), tg_gpu.InputError, []),
        (np.full((3000, 3), 5000.0, np.float32), tg_gpu.InputError, ["metres"]),
    ],
)
def test_bad_points(cpu_cloud, points, exc, words):
    with pytest.raises(exc) as e:
        cpu_cloud.run(points)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_bad_mask(cpu_cloud):
    pts, mask = small_cloud()
    with pytest.raises(ValueError, match="mask"):
        cpu_cloud.run(pts, mask=mask[:-1])
    with pytest.raises(TypeError, match="mask"):
        cpu_cloud.run(pts, mask=mask.astype(np.float32))
    with pytest.raises(TypeError, match="mask"):
        cpu_cloud.run(pts, mask=list(mask))
    with pytest.raises(ValueError, match="mask"):
        cpu_cloud.run(pts, mask=np.repeat(mask, 2)[::2])


@pytest.mark.parametrize("kw", [dict(threshold=1.5), dict(threshold=-0.1), dict(threshold=float("nan")),
                                dict(nms_dist=-1.0), dict(nms_angle=400.0)])
def test_bad_options(cpu_cloud, kw):
    pts, mask = small_cloud()
    with pytest.raises(tg_gpu.InputError):
        cpu_cloud.run(pts, mask=mask, **kw)


def test_bad_option_types(cpu_cloud):
    pts, _ = small_cloud()
    with pytest.raises(TypeError):
        cpu_cloud.run(pts, top_k="ten")
    with pytest.raises((TypeError, OverflowError)):
        cpu_cloud.run(pts, top_k=-1)


def test_bad_construction(tmp_path):
    with pytest.raises(tg_gpu.WeightsError, match="nope.safetensors"):
        tg_gpu.GraspCloud(backend="cpu", weights=str(tmp_path / "nope.safetensors"))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(tg_gpu.WeightsError):
        tg_gpu.GraspCloud(backend="cpu", weights=bad)
    with pytest.raises(tg_gpu.WeightsError):  # a real file of another model: tensors missing
        tg_gpu.GraspCloud(backend="cpu", weights=TINY / "tiny_dinov2_pg.safetensors")
    with pytest.raises(tg_gpu.InputError, match="gripper"):
        tg_gpu.GraspCloud(backend="cpu", gripper="robotiq")
    with pytest.raises(tg_gpu.InputError, match="backend"):
        tg_gpu.GraspCloud(backend="tpu")
    with pytest.raises(tg_gpu.InputError, match="adapter"):
        tg_gpu.Context("quantum")
    with pytest.raises(TypeError):
        tg_gpu.GraspCloud(ctx="not a context", backend="gpu")


@pytest.fixture(scope="module")
def tiny_pipe(ctx):
    return tg_gpu.Pipeline(ctx, tgs=TINY / "tiny_tgs.safetensors", dinov2=TINY / "tiny_dinov2_pg.safetensors",
                           quiet=True)


def test_bad_pipeline_inputs(tiny_pipe, tmp_path):
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[10:30, 20:40] = 200
    cases = [
        (dict(rgb=rgb.astype(np.float32)), TypeError, "rgb"),
        (dict(rgb=rgb.tolist()), TypeError, "rgb"),
        (dict(rgb=rgb[:, :, :2]), ValueError, "rgb"),
        (dict(rgb=np.zeros((48, 64), np.uint8)), ValueError, "rgb"),
        (dict(rgb=rgb[:, ::2]), ValueError, "rgb"),
        (dict(rgb=rgb, mask=np.ones((10, 10), bool)), ValueError, "mask"),
        (dict(rgb=rgb, mask=np.ones((48, 64), np.float64)), TypeError, "mask"),
        (dict(rgb=rgb, mask=np.zeros((48, 64), bool)), tg_gpu.InputError, ""),
        (dict(rgb=rgb, depth=np.ones((48, 64), np.float64)), TypeError, "depth"),
        (dict(rgb=rgb, depth=np.ones((4, 4), np.float32)), ValueError, "depth"),
        (dict(rgb=rgb, camera_pose=np.eye(3)), ValueError, "camera_pose"),
        (dict(rgb=rgb, camera_pose=2 * np.eye(4)), tg_gpu.InputError, "camera_pose"),
        (dict(rgb=rgb, camera_pose=np.full((4, 4), np.nan)), tg_gpu.InputError, "camera_pose"),
        (dict(rgb=rgb, intrinsics=(0.0, 500.0, 32.0, 24.0)), tg_gpu.InputError, "intrinsics"),
        (dict(rgb=rgb, intrinsics=(1.0, 2.0)), ValueError, "intrinsics"),
        (dict(rgb=rgb, object_size=-1.0), tg_gpu.InputError, "object_size"),
        (dict(rgb=rgb, object_size=0.1, camera_distance=0.5), tg_gpu.InputError, "at most one"),
        (dict(rgb=rgb, camera_distance=float("inf")), tg_gpu.InputError, "camera_distance"),
    ]
    for kw, exc, word in cases:
        with pytest.raises(exc) as e:
            tiny_pipe.run(**kw)
        assert word in str(e.value), (kw.keys(), str(e.value))


def test_bad_pipeline_construction(ctx, tmp_path):
    with pytest.raises(tg_gpu.WeightsError):
        tg_gpu.Pipeline(ctx, tgs=tmp_path / "missing.safetensors", dinov2=TINY / "tiny_dinov2_pg.safetensors")
    with pytest.raises(tg_gpu.InputError, match="threshold"):
        tg_gpu.Pipeline(ctx, tgs=TINY / "tiny_tgs.safetensors", dinov2=TINY / "tiny_dinov2_pg.safetensors",
                        threshold=2.0)
    with pytest.raises(tg_gpu.InputError):
        tg_gpu.read_image(tmp_path / "missing.png")
