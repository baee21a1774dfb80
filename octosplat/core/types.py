"""Shared data types: camera intrinsics, RGB-D frames, viewpoints and targets.

Every array documents its shape, dtype, unit and frame. Frames validate themselves on
construction so that malformed data is rejected at the boundary, not deep inside a map.

Conventions:
    * Camera axes are OpenCV's: x right, y down, z forward (optical axis).
    * ``T_world_cam`` [4, 4] float64 maps camera coordinates to world coordinates.
    * Depth is metric z-depth along the optical axis, in metres. A pixel has a measurement when
      its depth is finite and in [MIN_DEPTH_M, MAX_DEPTH_M] (:func:`valid_depth`); anything else
      (0, negative, subnormal, NaN, inf, farther than any RGB-D sensor) is a pixel without one.
      Bad pixels never make a frame invalid; every consumer picks pixels with :func:`valid_depth`.
    * Pixel ``(u, v)`` has its centre at continuous image coordinates ``(u + 0.5, v + 0.5)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from octosplat.core.errors import FrameError, ValidationError


class SemanticClass(IntEnum):
    """The semantic classes of the method: fruit is the target, background is pruned."""

    BACKGROUND = 0
    FRUIT = 1
    LEAF = 2


NUM_CLASSES = len(SemanticClass)
CLASS_NAMES = tuple(c.name.lower() for c in SemanticClass)

ROTATION_TOLERANCE = 1e-4

MIN_DEPTH_M = 1e-3
"""Nearest depth (m) counted as a measurement; nearer (subnormal, zero) is a missing pixel."""
MAX_DEPTH_M = 100.0
"""Farthest depth (m) counted as a measurement; no RGB-D sensor reads beyond it."""
MAX_TRANSLATION_M = 1e4
"""Largest |translation| (m, per axis) of a pose; a farther one is corrupt, not a place to map."""
MAX_IMAGE_SIDE_PX = 8192
"""Largest image width or height (pixels) a camera may have."""
FOCAL_RATIO_RANGE = (1e-3, 1e3)
"""Accepted ``fx / width`` and ``fy / height``: fields of view of about 0.06 to 179.9 degrees."""


def valid_depth(depth: np.ndarray, max_range: float | None = None) -> np.ndarray:
    """[H, W] bool: which depth pixels are measurements (the one rule every map uses).

    Args:
        depth: [H, W] (or any shape) z-depth in metres.
        max_range: when given, also drop pixels farther than this, metres.

    Returns:
        True where the depth is finite and in ``[MIN_DEPTH_M, min(MAX_DEPTH_M, max_range)]``.
    """
    d = np.asarray(depth)
    upper = MAX_DEPTH_M if max_range is None else min(MAX_DEPTH_M, float(max_range))
    with np.errstate(invalid="ignore"):
        return (d >= MIN_DEPTH_M) & (d <= upper)  # NaN compares False on both sides


def measured_depth(depth: np.ndarray, fill: float = float("nan")) -> np.ndarray:
    """``depth`` as contiguous float32 with every pixel that is not a measurement set to ``fill``.

    Returns the input itself (no copy) when it is float32, contiguous and fully valid.
    """
    d = np.ascontiguousarray(depth, dtype=np.float32)
    ok = valid_depth(d)
    if ok.all():
        return d
    return np.where(ok, d, np.float32(fill)).astype(np.float32, copy=False)


@dataclass(frozen=True)
class CameraIntrinsics:
    """A pinhole camera without distortion.

    Attributes:
        width: image width in pixels.
        height: image height in pixels.
        fx: focal length along x, pixels.
        fy: focal length along y, pixels.
        cx: principal point x, pixels, in continuous image coordinates where pixel ``u``
            covers ``[u, u + 1)`` and has its centre at ``u + 0.5`` (gsplat's convention):
            a camera point projects to ``u = fx * x / z + cx``.
        cy: principal point y, pixels, same convention.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 < v <= MAX_IMAGE_SIDE_PX:
                raise ValidationError(f"intrinsics.{name}", v, f"an integer in [1, {MAX_IMAGE_SIDE_PX}] px")
            object.__setattr__(self, name, int(v))
        lo, hi = FOCAL_RATIO_RANGE
        for name, side in (("fx", self.width), ("fy", self.height)):
            v = _real(f"intrinsics.{name}", getattr(self, name))
            if not (math.isfinite(v) and lo * side <= v <= hi * side):
                raise ValidationError(
                    f"intrinsics.{name}", v, f"a focal length in [{lo * side:g}, {hi * side:g}] pixels"
                )
            object.__setattr__(self, name, v)
        for name, limit in (("cx", self.width), ("cy", self.height)):
            v = _real(f"intrinsics.{name}", getattr(self, name))
            if not (math.isfinite(v) and 0.0 <= v <= limit):
                raise ValidationError(f"intrinsics.{name}", v, f"a principal point in [0, {limit}] pixels")
            object.__setattr__(self, name, v)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Intrinsics with square pixels, the principal point at the centre and a horizontal FOV."""
        f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2.0)
        return cls(width, height, float(f), float(f), width / 2.0, height / 2.0)

    @property
    def K(self) -> np.ndarray:
        """The [3, 3] float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera resampled to another resolution."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


def _real(field_name: str, value: object) -> float:
    """``value`` as a float if it is a real number (Python or numpy, not bool), else raise."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValidationError(field_name, value, "a real number")
    return float(value)


def check_rigid(T: np.ndarray, field_name: str, max_translation: float = MAX_TRANSLATION_M) -> np.ndarray:
    """Return ``T`` as [4, 4] float64 if it is a finite rigid transform, else raise.

    Args:
        T: [4, 4] candidate transform.
        field_name: dotted name used in the error.
        max_translation: largest accepted |translation| per axis, metres.

    Raises:
        ValidationError: naming ``field_name`` when ``T`` is not a numeric array, the shape is
            wrong, a value is not finite, the translation exceeds ``max_translation``, the last
            row is not ``[0, 0, 0, 1]`` or the rotation is not orthonormal with det +1.
    """
    try:
        T = np.asarray(T)
    except (TypeError, ValueError) as e:
        raise ValidationError(field_name, type(T).__name__, f"a [4, 4] rigid transform ({e})") from None
    if T.shape != (4, 4):
        raise ValidationError(field_name, f"shape {T.shape}", "a [4, 4] rigid transform")
    if not np.issubdtype(T.dtype, np.floating):
        raise ValidationError(field_name, f"dtype {T.dtype}", "a floating-point matrix")
    T = T.astype(np.float64)
    if not np.all(np.isfinite(T)):
        raise ValidationError(field_name, "non-finite entries", "finite values")
    if np.abs(T[:3, 3]).max() > max_translation:
        raise ValidationError(
            field_name, f"translation {T[:3, 3].tolist()}", f"|translation| <= {max_translation:g} m per axis"
        )
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValidationError(field_name, f"last row {T[3].tolist()}", "[0, 0, 0, 1]")
    R = T[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):
        err = float(np.abs(R.T @ R - np.eye(3)).max())
    if not math.isfinite(err):
        err = math.inf
    if err > ROTATION_TOLERANCE:
        raise ValidationError(field_name, f"rotation with |R^T R - I| = {err:.2e}", "an orthonormal rotation")
    det = float(np.linalg.det(R))
    if det < 0:
        raise ValidationError(field_name, f"rotation with det {det:.3f}", "det +1 (no reflection)")
    return T


@dataclass(frozen=True)
class GroundTruth:
    """Noise-free annotations a simulator attaches to a frame (never used for mapping).

    Attributes:
        labels: [H, W] int64 true semantic class per pixel.
        instances: [H, W] int64 object instance id per pixel, -1 where nothing was hit.
        depth: [H, W] float32 noise-free depth in metres, 0 where nothing was hit.
        stuff: [H, W] bool pixels of amorphous surfaces (ground, walls) for which a segmenter
            outputs no object mask, or None when the source does not say.
        rgb: [H, W, 3] uint8 noise-free colour (what stereo depth holes depend on), or None.
    """

    labels: np.ndarray
    instances: np.ndarray
    depth: np.ndarray
    stuff: np.ndarray | None = None
    rgb: np.ndarray | None = None


@dataclass(frozen=True)
class Frame:
    """One RGB-D observation with its pose, optionally with segmentation.

    Attributes:
        rgb: [H, W, 3] uint8 colour image.
        depth: [H, W] float32 z-depth in metres; pixels outside :func:`valid_depth` (0, negative,
            subnormal, NaN, inf, beyond MAX_DEPTH_M) have no measurement and are kept as given.
        intrinsics: the pinhole camera; its width and height must equal W and H.
        T_world_cam: [4, 4] float64 rigid transform, OpenCV camera axes to world.
        timestamp: seconds.
        labels: [H, W] int64 semantic class per pixel (:class:`SemanticClass`) or None.
        confidence: [H, W] float32 segmentation confidence in [0, 1] or None.
        ground_truth: simulator annotations or None.
        frame_id: running index of the frame in its source.

    Raises:
        FrameError: on construction, naming the field, when shapes disagree, a dtype is wrong,
            labels are out of range, confidence is outside [0, 1], the pose is not rigid or lies
            beyond MAX_TRANSLATION_M, or the timestamp or frame id is not a number. Bad depth
            pixels are not errors.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray
    timestamp: float = 0.0
    labels: np.ndarray | None = None
    confidence: np.ndarray | None = None
    ground_truth: GroundTruth | None = None
    frame_id: int = 0
    extras: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        rgb = _as_array(self.rgb, "frame.rgb")
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise FrameError("frame.rgb", f"shape {rgb.shape}", "[H, W, 3]")
        if rgb.dtype != np.uint8:
            raise FrameError("frame.rgb", f"dtype {rgb.dtype}", "uint8")
        H, W = rgb.shape[:2]
        if H == 0 or W == 0:
            raise FrameError("frame.rgb", f"shape {rgb.shape}", "a non-empty image")
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise FrameError("frame.intrinsics", type(self.intrinsics).__name__, "CameraIntrinsics")
        if (self.intrinsics.width, self.intrinsics.height) != (W, H):
            raise FrameError(
                "frame.intrinsics",
                f"{self.intrinsics.width}x{self.intrinsics.height}",
                f"the image size {W}x{H}",
            )
        depth = _as_array(self.depth, "frame.depth")
        if depth.shape != (H, W):
            raise FrameError("frame.depth", f"shape {depth.shape}", f"[{H}, {W}] like frame.rgb")
        if not np.issubdtype(depth.dtype, np.floating):
            raise FrameError("frame.depth", f"dtype {depth.dtype}", "float32 metres")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth.astype(np.float32, copy=False))
        try:
            T = check_rigid(self.T_world_cam, "frame.T_world_cam")
        except ValidationError as e:
            raise FrameError(e.field, e.value, e.expected) from None
        object.__setattr__(self, "T_world_cam", T)
        try:
            timestamp = _real("frame.timestamp", self.timestamp)
        except ValidationError:
            timestamp = math.nan
        if not math.isfinite(timestamp):
            raise FrameError("frame.timestamp", self.timestamp, "a finite number of seconds")
        object.__setattr__(self, "timestamp", timestamp)
        if isinstance(self.frame_id, bool) or not isinstance(self.frame_id, (int, np.integer)):
            raise FrameError("frame.frame_id", self.frame_id, "an integer index")
        object.__setattr__(self, "frame_id", int(self.frame_id))
        if self.labels is not None:
            object.__setattr__(self, "labels", _check_labels(self.labels, (H, W), "frame.labels"))
        if self.confidence is not None:
            conf = _as_array(self.confidence, "frame.confidence")
            if conf.shape != (H, W):
                raise FrameError("frame.confidence", f"shape {conf.shape}", f"[{H}, {W}]")
            if not np.issubdtype(conf.dtype, np.floating):
                raise FrameError("frame.confidence", f"dtype {conf.dtype}", "float32 in [0, 1]")
            if not np.all(np.isfinite(conf)) or conf.min() < 0.0 or conf.max() > 1.0:
                raise FrameError("frame.confidence", "values outside [0, 1]", "finite values in [0, 1]")
            object.__setattr__(self, "confidence", conf.astype(np.float32, copy=False))
        if (self.labels is None) != (self.confidence is None):
            raise FrameError(
                "frame.confidence", "labels without confidence (or the reverse)", "both or neither"
            )

    @property
    def height(self) -> int:
        """Image height H in pixels."""
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        """Image width W in pixels."""
        return int(self.rgb.shape[1])

    @property
    def camera_center(self) -> np.ndarray:
        """[3] float64 camera position in world coordinates, metres."""
        return self.T_world_cam[:3, 3].copy()

    def valid_depth_mask(self, max_range: float | None = None) -> np.ndarray:
        """[H, W] bool: :func:`valid_depth` of this frame (and, when given, <= ``max_range`` m)."""
        return valid_depth(self.depth, max_range)

    def with_segmentation(self, labels: np.ndarray, confidence: np.ndarray) -> Frame:
        """A copy of this frame carrying ``labels`` [H, W] and ``confidence`` [H, W]."""
        return dataclasses.replace(self, labels=labels, confidence=confidence)

    def backproject(self, mask: np.ndarray | None = None) -> np.ndarray:
        """World points [N, 3] float64 of the pixels in ``mask`` (default: valid depth)."""
        if mask is None:
            mask = self.valid_depth_mask()
        v, u = np.nonzero(mask)
        z = self.depth[v, u].astype(np.float64)
        k = self.intrinsics
        x = (u + 0.5 - k.cx) / k.fx * z
        y = (v + 0.5 - k.cy) / k.fy * z
        pts = np.stack([x, y, z], axis=1)
        return pts @ self.T_world_cam[:3, :3].T + self.T_world_cam[:3, 3]


def _as_array(value: object, name: str) -> np.ndarray:
    """``np.asarray(value)``, with a FrameError naming ``name`` for ragged or unconvertible input."""
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as e:
        raise FrameError(name, type(value).__name__, f"an array ({e})") from None


def _check_labels(labels: np.ndarray, shape: tuple[int, int], name: str) -> np.ndarray:
    labels = _as_array(labels, name)
    if labels.shape != shape:
        raise FrameError(name, f"shape {labels.shape}", f"[{shape[0]}, {shape[1]}]")
    if not np.issubdtype(labels.dtype, np.integer):
        raise FrameError(name, f"dtype {labels.dtype}", "an integer class id per pixel")
    if labels.size and (labels.min() < 0 or labels.max() >= NUM_CLASSES):
        raise FrameError(
            name, f"values in [{labels.min()}, {labels.max()}]", f"class ids in [0, {NUM_CLASSES - 1}]"
        )
    return labels.astype(np.int64, copy=False)


@dataclass
class Viewpoint:
    """A candidate or executed camera pose.

    Attributes:
        T_world_cam: [4, 4] float64 camera pose (OpenCV axes to world).
        kind: ``"exploitation"`` (around a fruit target), ``"exploration"`` (around a frontier),
            ``"bootstrap"`` (row-prior plane) or ``"current"``.
        target_id: index of the target it looks at, or None.
        joints: [6] float64 arm joint configuration in radians, relative to the mobile base,
            or None until reachability has projected it.
        gain: information gain (normalised within its kind once scored).
        T_world_base: [4, 4] float64 pose of the mobile base the joints refer to, or None.
    """

    T_world_cam: np.ndarray
    kind: str = "exploration"
    target_id: int | None = None
    joints: np.ndarray | None = None
    gain: float = 0.0
    T_world_base: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        """[3] camera position in world coordinates, metres."""
        return np.asarray(self.T_world_cam)[:3, 3]

    @property
    def direction(self) -> np.ndarray:
        """[3] unit optical axis (camera +z) in world coordinates."""
        return np.asarray(self.T_world_cam)[:3, 2]


@dataclass
class Target:
    """A region worth looking at: a fruit cluster or a frontier centroid.

    Attributes:
        centroid: [3] float64 world position, metres.
        extent: [3] float64 axis-aligned bounding-box size, metres.
        num_points: number of Gaussians or voxels in the cluster.
        kind: ``"fruit"`` or ``"frontier"``.
    """

    centroid: np.ndarray
    extent: np.ndarray = field(default_factory=lambda: np.zeros(3))
    num_points: int = 0
    kind: str = "fruit"
