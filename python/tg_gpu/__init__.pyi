"""Type stubs of tg_gpu (the classes are defined in Rust, tg_gpu._tg_gpu)."""

from os import PathLike
from typing import Dict, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, "PathLike[str]"]

__version__: str
CGN_WEIGHTS: str
PACKAGED_WEIGHTS: str
DATA_DIR: str
FLAG_ABOVE_THRESHOLD: int
FLAG_CHECKED: int

class Error(Exception):
    """Every failure of tg-gpu; str(e) is the library's message."""

class InputError(Error):
    """Bad input: a cloud, image, mask, option or file the library refused."""

class WeightsError(Error):
    """A weight file that is missing, unreadable, or lacks a tensor of the right shape."""

class DeviceError(Error):
    """No usable GPU adapter, a lost device, or a kernel that failed on the device."""

class Context:
    """A GPU device (wgpu adapter + device). adapter: "auto" | "hardware" | "software";
    None: $TG_GPU_ADAPTER, else "auto". Raises DeviceError when no adapter of that kind exists."""

    def __init__(self, adapter: Optional[str] = None) -> None: ...
    @property
    def info(self) -> Dict[str, Union[str, bool]]:
        """name, backend, device_type, driver, driver_info, software (bool), description."""
    @property
    def is_software(self) -> bool: ...
    def counts(self) -> Dict[str, int]:
        """Running totals: submissions, dispatches, readbacks, buffers, bind_groups, pipelines, upload_bytes."""

class Grasps:
    """Ranked grasps, best first (K of them); every pose and point is in `frame`, metres."""

    poses: npt.NDArray[np.float64]
    """(K, 4, 4) float64 [[R, t], [0, 0, 0, 1]]; R columns = baseline, approach x baseline, approach; origin at
    the gripper base, contact 0.1034 m along the approach."""
    scores: npt.NDArray[np.float32]
    """(K,) float32 ranking score."""
    confidences: npt.NDArray[np.float32]
    """(K,) float32 network confidence (sigmoid of the logit)."""
    widths: npt.NDArray[np.float32]
    """(K,) float32 jaw opening, metres."""
    contacts: npt.NDArray[np.float64]
    """(K, 3) float64 contact points, metres."""
    approach: npt.NDArray[np.float32]
    """(K, 3) float32 unit approach directions."""
    baseline: npt.NDArray[np.float32]
    """(K, 3) float32 unit closing directions."""
    flags: npt.NDArray[np.uint8]
    """(K,) uint8: FLAG_ABOVE_THRESHOLD | FLAG_CHECKED bits."""
    input_rows: npt.NDArray[np.int64]
    """(K,) int64 input point (GraspCloud) or cloud row (Pipeline) each grasp was built on."""
    frame: str
    timings: Dict[str, float]
    """stage -> milliseconds."""
    stats: Dict[str, Union[int, bool]]
    seed: Optional[int]
    mean: Tuple[float, float, float]
    n_network_points: int
    counts: Optional[Dict[str, int]]
    """Pipeline: what this frame cost the device (submissions, readbacks, buffers, ...)."""
    scale: Optional[float]
    scale_source: Optional[str]
    cloud: Optional[npt.NDArray[np.float32]]
    """Pipeline: (N, 3) float32 reconstructed cloud in `frame`, metres."""
    crop: Optional[Tuple[float, float, float]]
    def to_graspnet(self) -> npt.NDArray[np.float64]:
        """(K, 17) float64 graspnetAPI GraspGroup array (the CLI's --npy rows)."""
    def to_png(
        self,
        points: Optional[npt.NDArray[np.float32]] = None,
        mask: Optional[npt.NDArray[np.bool_]] = None,
    ) -> bytes:
        """PNG bytes of the cloud (N, 3) float32 (None: the Pipeline's cloud) with these grasps drawn."""
    def __len__(self) -> int: ...

class GraspCloud:
    """Contact-GraspNet on a point cloud (tg-gpu grasp-cloud)."""

    def __init__(
        self,
        ctx: Optional[Context] = None,
        weights: Optional[_Path] = None,
        gripper: str = "panda",
        backend: str = "auto",
        gpu_scoring: Optional[bool] = None,
        whole_cloud: bool = False,
        quiet: bool = False,
    ) -> None: ...
    @property
    def backend(self) -> str: ...
    def run(
        self,
        points: npt.NDArray[np.float32],
        mask: Optional[npt.NDArray[Union[np.bool_, np.uint8]]] = None,
        top_k: int = 10,
        threshold: Optional[float] = None,
        seed: Optional[int] = None,
        *,
        no_threshold: bool = False,
        mask_filter: bool = True,
        collision: bool = True,
        nms: bool = True,
        nms_dist: float = 0.005,
        nms_angle: float = 20.0,
    ) -> Grasps:
        """points: (N, 3) float32 C-contiguous, metres (N >= 2048); mask: (N,) bool. Poses come back in the
        input frame, metres. Raises TypeError/ValueError (dtype/shape/layout, naming the argument) or InputError."""

class Pipeline:
    """One image -> ranked grasps (tg-gpu grasp): TGS reconstruction + Contact-GraspNet."""

    def __init__(
        self,
        ctx: Optional[Context] = None,
        tgs: Optional[_Path] = None,
        dinov2: Optional[_Path] = None,
        cgn: Optional[_Path] = None,
        top_k: int = 10,
        threshold: Optional[float] = None,
        no_threshold: bool = False,
        collision: bool = True,
        keep_cloud: bool = True,
        quiet: bool = False,
    ) -> None: ...
    @property
    def points(self) -> int: ...
    def run(
        self,
        rgb: npt.NDArray[np.uint8],
        mask: Optional[npt.NDArray[Union[np.bool_, np.uint8]]] = None,
        intrinsics: Optional[Tuple[float, float, float, float]] = None,
        depth: Optional[npt.NDArray[np.float32]] = None,
        camera_pose: Optional[npt.NDArray[Union[np.float64, np.float32]]] = None,
        object_size: Optional[float] = None,
        camera_distance: Optional[float] = None,
    ) -> Grasps:
        """rgb: (H, W, 3|4) uint8; mask: (H, W) bool; intrinsics: fx, fy, cx, cy pixels; depth: (H, W) float32
        metres; camera_pose: (4, 4) camera-to-world (OpenCV axes). Poses in the camera or world frame, metres."""
    def submit(
        self,
        rgb: npt.NDArray[np.uint8],
        mask: Optional[npt.NDArray[Union[np.bool_, np.uint8]]] = None,
        intrinsics: Optional[Tuple[float, float, float, float]] = None,
        depth: Optional[npt.NDArray[np.float32]] = None,
        camera_pose: Optional[npt.NDArray[Union[np.float64, np.float32]]] = None,
        object_size: Optional[float] = None,
        camera_distance: Optional[float] = None,
    ) -> Ticket:
        """The same arguments as run; returns at once with the frame in flight (collect gives its Grasps)."""
    def collect(self, ticket: Ticket) -> Grasps:
        """Wait for that frame's own submission and return its Grasps; each ticket is collected once."""

class Ticket:
    """A frame in flight, from Pipeline.submit."""

def read_image(path: _Path) -> npt.NDArray[np.uint8]:
    """PNG / JPEG / WebP file -> (H, W, 4) uint8 RGBA (RGB gets alpha 255)."""
