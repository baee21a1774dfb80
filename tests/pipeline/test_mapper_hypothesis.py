"""Random frames through the real Mapper: nothing escapes, no map holds NaN/inf, every frame is
counted, and a frame that failed in a map leaves both maps bit-identical to their state before it."""

from __future__ import annotations

import math
import os

import numpy as np
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from state_compare import assert_same_state as same

from octosplat.core.interfaces import BuildContext
from octosplat.core.types import FOCAL_RATIO_RANGE, MAX_TRANSLATION_M, CameraIntrinsics, Frame
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.pipeline.build import Components
from octosplat.pipeline.mapper import Mapper, MappingLog
from octosplat.pipeline.timing import ViewpointTiming
from octosplat.plugins import get_registry

BAD_DEPTHS = [
    float(np.float32(v))  # float32 values: NaN, inf, subnormal, zero, negative, huge, the range's ends
    for v in (math.nan, math.inf, -math.inf, 1e-45, 1e-40, 0.0, -0.0, -1.0, 1e30, 3e38, 1e-3, 100.0, 150.0)
]
FAULTS = [
    "occupancy.raise",  # integrate ran, then raised
    "occupancy.kernel",  # the voxel kernel wrote, then raised
    "occupancy.nan",  # a voxel the frame updated became inf
    "splats.add",  # add_frame added Gaussians and a keyframe, then raised
    "splats.optimize",  # optimize stepped Adam, then raised
    "splats.nan",  # a Gaussian centre became NaN after optimize
    "segmentation.raise",  # the segmenter raised
]


# ----------------------------------------------------------------------------- strategies


@st.composite
def intrinsics(draw) -> CameraIntrinsics:
    w, h = draw(st.integers(2, 10)), draw(st.integers(2, 8))
    lo, hi = (math.log10(r) for r in FOCAL_RATIO_RANGE)
    fx = 10 ** draw(st.floats(lo, hi)) * w
    fy = draw(st.one_of(st.just(fx * h / w), st.floats(lo, hi).map(lambda e: 10**e * h)))
    cx = draw(st.one_of(st.just(w / 2), st.floats(0.0, float(w))))
    cy = draw(st.one_of(st.just(h / 2), st.floats(0.0, float(h))))
    low, top = FOCAL_RATIO_RANGE
    fx, fy = min(max(fx, low * w), top * w), min(max(fy, low * h), top * h)
    return CameraIntrinsics(w, h, fx, fy, cx, cy)


@st.composite
def poses(draw) -> np.ndarray:
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    w, x, y, z = q / np.linalg.norm(q)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    if draw(st.booleans()):  # nearly, not quite, orthonormal: within the accepted tolerance
        R = R + 1e-5 * np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9))).reshape(3, 3)
    far = st.sampled_from([MAX_TRANSLATION_M, -MAX_TRANSLATION_M, 0.999 * MAX_TRANSLATION_M])
    coordinate = st.one_of(st.floats(-2.0, 2.0), st.floats(-MAX_TRANSLATION_M, MAX_TRANSLATION_M), far)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = draw(st.lists(coordinate, min_size=3, max_size=3))
    return T


@st.composite
def frames(draw, frame_id: int) -> Frame:
    k = draw(intrinsics())
    shape = (k.height, k.width)
    depth_value = st.one_of(st.floats(0.0625, 2.0, width=32), st.sampled_from(BAD_DEPTHS))
    depth = draw(hnp.arrays(np.float32, shape, elements=depth_value))
    rgb = draw(hnp.arrays(np.uint8, (*shape, 3)))
    labels = confidence = None
    if draw(st.booleans()):  # recorded segmentation; otherwise the segmenter runs
        labels = draw(hnp.arrays(np.int64, shape, elements=st.integers(0, 2)))
        confidence = draw(hnp.arrays(np.float32, shape, elements=st.floats(0.0, 1.0, width=32)))
    T = draw(poses())
    return Frame(rgb, depth, k, T, labels=labels, confidence=confidence, frame_id=frame_id)


@st.composite
def missions(draw) -> list[tuple[Frame, str | None]]:
    n = draw(st.integers(1, 3))
    fault = st.one_of(st.none(), st.none(), st.sampled_from(FAULTS))
    return [(draw(frames(i)), draw(fault)) for i in range(n)]


# ----------------------------------------------------------------------------- the parts


class Faults:
    """Wraps the real parts' methods so that an armed fault fires after the real work was done."""

    def __init__(self, c: Components) -> None:
        self.c = c
        self.armed: str | None = None
        self.fired = False
        occ, bb = c.occupancy, c.backbone
        self._wrap(occ, "integrate", "occupancy.raise", raise_=True)
        self._wrap(occ.kernels, "apply_frame", "occupancy.kernel", raise_=True)
        self._wrap(occ, "integrate", "occupancy.nan", poison=self._poison_voxel)
        self._wrap(bb, "add_frame", "splats.add", raise_=True)
        self._wrap(bb, "optimize", "splats.optimize", raise_=True)
        self._wrap(bb, "optimize", "splats.nan", poison=self._poison_gaussian)
        self._wrap(c.segmenter, "segment", "segmentation.raise", raise_=True)

    def _wrap(self, obj, method: str, fault: str, raise_: bool = False, poison=None) -> None:
        real = getattr(obj, method)

        def wrapped(*args, **kwargs):
            out = real(*args, **kwargs)
            if self.armed == fault:
                if raise_:
                    self.fired = True
                    raise RuntimeError(f"injected {fault}")
                self.fired = poison() or self.fired
            return out

        setattr(obj, method, wrapped)

    def arm(self, fault: str | None) -> None:
        self.armed, self.fired = fault, False
        self.frames_before = self.c.occupancy.frames

    def _poison_voxel(self) -> bool:
        occ = self.c.occupancy
        g = occ.grid
        if occ.frames == self.frames_before:  # the frame reached no voxel (clipped away)
            return False
        touched = np.flatnonzero(g.stamp[: g.used] == occ.frames)
        g.logodds[touched[-1], 1] = np.inf
        return True

    def _poison_gaussian(self) -> bool:
        store = self.c.backbone.store
        if len(store) == 0:
            return False
        with torch.no_grad():
            store["means"][-1, 2] = math.nan
        return True


def components() -> Components:
    reg = get_registry()
    backbone_cfg = reg.get("backbone", "sgs").Config(downscale=1, iterations=2, keyframe_window=3)
    return Components(
        scene=None,
        intrinsics=None,
        segmenter=reg.build("segmenter", reg.get("segmenter", "color").Config()),
        occupancy=SemanticVoxelMap(SemanticVoxelConfig(resolution=0.1)),
        backbone=reg.build("backbone", backbone_cfg),
        gains={},
        planner=None,
        executor=None,
        transport=None,
        arm=None,
        context=BuildContext(),
    )


# ----------------------------------------------------------------------------- checks


def assert_all_finite(c: Components) -> None:
    g = c.occupancy.grid
    assert np.isfinite(g.logodds[: g.used]).all(), "occupancy log-odds"
    store = c.backbone.store.state_dict()
    for name, t in store["fields"].items():
        assert not t.is_floating_point() or bool(torch.isfinite(t).all()), f"Gaussian field {name}"
    for name, adam in store["adam"].items():
        for key, v in adam.items():
            assert not torch.is_tensor(v) or bool(torch.isfinite(v).all()), f"Adam {key} of {name}"


def handled(record: MappingLog) -> int:
    return record.viewpoints + record.counters.get("rejected_frames", 0) + sum(record.frames_dropped.values())


@settings(
    max_examples=int(os.environ.get("OCTOSPLAT_HYPOTHESIS_EXAMPLES", "50")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(mission=missions(), parallel=st.booleans())
def test_random_frames_and_faults_never_escape_and_never_half_map(mission, parallel) -> None:
    c = components()
    faults = Faults(c)
    record = MappingLog()
    viewpoints = 0
    with Mapper(c, parallel=parallel, segment="missing") as mapper:
        for i, (frame, fault) in enumerate(mission):
            before = (c.occupancy.state_dict(), c.backbone.state_dict())
            dropped_before = dict(record.frames_dropped)
            faults.arm(fault)
            out = mapper.process(frame, record, ViewpointTiming(index=i, waypoint=-1))
            faults.armed = None
            event(f"fault {fault} {'fired' if faults.fired else 'did not fire'}" if fault else "no fault")
            event("mapped" if out is not None else f"not mapped: {sorted(record.counters)}")
            assert handled(record) == i + 1
            assert_all_finite(c)
            if faults.fired:
                assert out is None
                new = {k for k, v in record.frames_dropped.items() if v != dropped_before.get(k, 0)}
                stage = fault.split(".")[0]
                assert len(new) == 1 and new.pop().startswith(stage + "."), (fault, record.frames_dropped)
            if out is None:  # rejected or dropped: neither map changed at all
                same(before[0], c.occupancy.state_dict(), "occupancy")
                same(before[1], c.backbone.state_dict(), "splats")
            else:
                assert record.viewpoints == viewpoints + 1 and out.labels is not None
            viewpoints = record.viewpoints
