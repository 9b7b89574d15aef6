"""Type stubs of citrus_loc (the names come from the native module citrus_loc._native)."""

from os import PathLike
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union, final

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike]
_Boxes = Union[npt.ArrayLike, Sequence[Sequence[float]]]

__all__ = [
    "SCHEMA",
    "Camera",
    "FrameResult",
    "Fruit",
    "Location",
    "Pipeline",
    "Segment",
    "Tracker",
    "__version__",
    "load_rgb",
    "read_depth",
    "restore",
    "segment",
]

SCHEMA: str
__version__: str

@final
class Camera:
    """Pinhole intrinsics (px) of the depth-aligned colour image, for width x height frames."""

    def __new__(cls, fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> "Camera": ...
    @staticmethod
    def load(path: _Path, width: Optional[int] = None, height: Optional[int] = None) -> "Camera":
        """JSON, ROS CameraInfo YAML or ZED SN*.conf (which needs width and height)."""
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    def to_dict(self) -> Dict[str, Any]: ...

@final
class Location:
    """Algorithm 1 and the shape fit for one fruit, mm and px (the frame JSON's ``location``); None
    where the fruit had no usable depth, or where the fit did not run."""

    @property
    def dx_mm(self) -> Optional[float]: ...
    @property
    def dy_mm(self) -> Optional[float]: ...
    @property
    def dz_mm(self) -> Optional[float]: ...
    @property
    def q0_px(self) -> Optional[List[int]]: ...
    @property
    def q0_mm(self) -> Optional[List[float]]: ...
    @property
    def distance_mm(self) -> Optional[float]: ...
    @property
    def centre_mm(self) -> Optional[List[float]]: ...
    @property
    def centre_on_ray_mm(self) -> Optional[List[float]]: ...
    @property
    def corners_mm(self) -> Optional[List[List[float]]]: ...
    @property
    def corners_px(self) -> Optional[List[List[float]]]: ...
    @property
    def flags(self) -> List[str]:
        """The frame JSON's names: "empty_hull", "missing_depth_a", ..., "size_fit_refused"."""
    @property
    def a(self) -> Optional[Dict[str, Any]]:
        """Leftmost pixel of I_C: u_px, v_px, depth_mm, point_mm."""
    @property
    def b(self) -> Optional[Dict[str, Any]]:
        """Topmost pixel of I_C."""
    @property
    def c(self) -> Optional[Dict[str, Any]]:
        """Rightmost pixel of I_C."""
    @property
    def d(self) -> Optional[Dict[str, Any]]:
        """Bottom-most pixel of I_C."""
    @property
    def size_mode(self) -> str:
        """"algorithm1" or "fit"."""
    @property
    def fit_rms_px(self) -> Optional[float]: ...
    @property
    def fit_rms_mm(self) -> Optional[float]: ...
    @property
    def occluded_share(self) -> Optional[float]: ...
    @property
    def ellipse_px(self) -> Optional[Dict[str, Any]]:
        """centre_px, semi_axes_px (px), angle_rad."""
    @property
    def fit_refused(self) -> Optional[str]: ...
    @property
    def size_source(self) -> Optional[str]:
        """"fit" or "algorithm1"."""
    @property
    def size_uncertainty_mm(self) -> Optional[float]: ...
    @property
    def dz_source(self) -> Optional[str]:
        """"ellipsoid", "sphere" or "regression"."""
    def to_dict(self) -> Dict[str, Any]: ...

@final
class Fruit:
    """One fruit: the frame JSON's fields, plus its crop's masks and restored depth."""

    index: int
    bbox: Tuple[float, float, float, float]
    score: float
    class_name: Optional[str]
    crop: Tuple[int, int, int, int]
    otsu_t: int
    region_area_px: int
    hull_area_px: int
    hull_px: List[List[int]]
    restore: Dict[str, Any]
    location: Location
    region: npt.NDArray[np.bool_]
    hull: npt.NDArray[np.bool_]
    depth_mm: npt.NDArray[np.float32]
    variance_mm2: Optional[npt.NDArray[np.float32]]

@final
class FrameResult:
    @property
    def fruits(self) -> List[Fruit]: ...
    @property
    def backend(self) -> str: ...
    @property
    def restore_backend(self) -> str: ...
    @property
    def adapter(self) -> str: ...
    @property
    def times(self) -> Dict[str, float]: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def skipped(self) -> List[Tuple[int, str]]: ...
    def to_dict(self) -> Dict[str, Any]:
        """Exactly the frame JSON that `citrus-loc run` writes (schema citrus-loc.frame/1)."""
    def to_json(self) -> str: ...

@final
class Pipeline:
    """The whole chain; keeps its GPU pipelines and the ONNX session between calls."""

    def __new__(
        cls,
        backend: str = "auto",
        model: Optional[_Path] = None,
        *,
        format: Optional[str] = None,
        names: Optional[_Path] = None,
        class_name: Union[None, str, Sequence[str]] = None,
        runtime: str = "tract",
        ort_lib: Optional[_Path] = None,
        ep: str = "cpu",
        imgsz: Union[None, int, Tuple[int, int]] = None,
        conf: float = 0.25,
        iou: float = 0.45,
        max_det: int = 300,
        agnostic_nms: bool = False,
        tile: int = 1,
        tile_overlap: float = 0.2,
        threads: Optional[int] = None,
        k: int = 16,
        width_mode: Optional[str] = None,
        diameter_mode: Optional[str] = None,
        size_mode: Optional[str] = None,
        q0_depth: Optional[str] = None,
        dz_model: Optional[_Path] = None,
        margin: float = 0.10,
        allow_odd_depth: bool = False,
    ) -> "Pipeline": ...
    @property
    def backend(self) -> str: ...
    @property
    def adapter(self) -> str: ...
    @property
    def detector(self) -> str:
        """"colour proposals" or "model (<runtime>)"."""
    def run(
        self,
        rgb: npt.NDArray[np.uint8],
        depth: Union[npt.NDArray[np.uint16], npt.NDArray[np.float32]],
        camera: Camera,
        boxes: Optional[_Boxes] = None,
    ) -> FrameResult: ...
    def run_batch(self, frames: Sequence[Tuple[Any, ...]]) -> List[FrameResult]: ...
    def detect(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """N x 6 float32: x, y, w, h, score, class (px)."""

@final
class Segment:
    index: int
    bbox: Tuple[float, float, float, float]
    crop: Tuple[int, int, int, int]
    t: int
    crcb: npt.NDArray[np.uint8]
    region: npt.NDArray[np.bool_]
    hull: npt.NDArray[np.bool_]
    region_area: int
    hull_area: int
    hull_px: List[List[int]]
    backend: str

@final
class Tracker:
    """Tracks fruit across frames and counts them (docs/tracking.md)."""

    def __new__(
        cls,
        max_age: int = 10,
        min_hits: int = 3,
        high_score: float = 0.5,
        low_score: float = 0.1,
        min_iou: float = 0.2,
    ) -> "Tracker": ...
    def update(self, result: Union[FrameResult, Dict[str, Any]]) -> List[Optional[int]]: ...
    def counted(self) -> List[Dict[str, Any]]: ...
    @property
    def frames(self) -> int: ...

def segment(
    rgb: npt.NDArray[np.uint8],
    boxes: _Boxes,
    backend: str = "auto",
    margin: float = 0.10,
    keep_all: bool = False,
    fill_holes: bool = True,
) -> List[Segment]: ...
def restore(
    depth: Union[npt.NDArray[np.uint16], npt.NDArray[np.float32]],
    region: Union[npt.NDArray[np.bool_], npt.NDArray[np.uint8]],
    observed: Union[None, npt.NDArray[np.bool_], npt.NDArray[np.uint8]] = None,
    method: str = "kriging",
    k: int = 16,
    *,
    radius_px: Optional[float] = None,
    outlier_mm: Optional[float] = ...,  # 60.0 mm
    variogram: str = "spherical",
    variogram_params: Optional[Sequence[float]] = None,
    backend: str = "auto",
) -> Tuple[npt.NDArray[np.float32], Optional[npt.NDArray[np.float32]]]: ...
def load_rgb(path: _Path) -> npt.NDArray[np.uint8]: ...
def read_depth(path: _Path, units: str = "mm", scale: float = 1.0) -> npt.NDArray[np.float32]: ...
