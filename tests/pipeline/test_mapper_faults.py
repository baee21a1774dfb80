"""A frame that fails while it is mapped is dropped and counted, and neither map keeps any of it."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
import torch
from state_compare import assert_same_state, canonical_voxels

from octosplat.core.interfaces import BuildContext
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.pipeline.build import Components
from octosplat.pipeline.mapper import Mapper, MappingLog
from octosplat.pipeline.timing import ViewpointTiming
from octosplat.plugins import get_registry
from octosplat.splat.backbone import GaussianBackbone
from octosplat.splat.toy_scene import toy_frames

W, H = 32, 24


def components(iterations: int = 3) -> Components:
    """The mapping parts of a run, built through the registry (nothing that plans or moves)."""
    reg = get_registry()
    backbone = reg.build("backbone", reg.get("backbone", "sgs").Config(downscale=1, iterations=iterations))
    return Components(
        scene=None,
        intrinsics=None,
        segmenter=reg.build("segmenter", reg.get("segmenter", "color").Config()),
        occupancy=SemanticVoxelMap(SemanticVoxelConfig()),
        backbone=backbone,
        gains={},
        planner=None,
        executor=None,
        transport=None,
        arm=None,
        context=BuildContext(),
    )


def states(c: Components) -> tuple[dict, dict]:
    return canonical_voxels(c.occupancy.state_dict()), c.backbone.state_dict()


def map_frames(c: Components, frames, *, parallel: bool = True, record: MappingLog | None = None):
    record = MappingLog() if record is None else record
    with Mapper(c, parallel=parallel, segment="missing") as mapper:
        out = [mapper.process(f, record, ViewpointTiming(index=i, waypoint=-1)) for i, f in enumerate(frames)]
    return out, record


@pytest.fixture(scope="module")
def frames():
    return toy_frames(3, W, H, seed=3)


def _fail_after(obj, method: str, when, exc: Exception | None = None, poison=None) -> None:
    """Make ``obj.method`` run for real, then (when ``when(args)``) poison the result or raise."""
    real = getattr(obj, method)

    def wrapped(*args, **kwargs):
        out = real(*args, **kwargs)
        if when(args):
            if poison is not None:
                poison()
            if exc is not None:
                raise exc
        return out

    setattr(obj, method, wrapped)


@pytest.mark.parametrize("parallel", [True, False])
def test_an_occupancy_failure_after_it_wrote_leaves_both_maps_as_they_were(frames, parallel) -> None:
    c = components()
    map_frames(c, frames[:1], parallel=parallel)
    before = states(c)
    kernels = c.occupancy.kernels  # fail inside the update, after the kernel has written the voxels
    _fail_after(kernels, "apply_frame", lambda args: True, RuntimeError("kernel fault"))
    out, record = map_frames(c, frames[1:2], parallel=parallel)
    assert out == [None]
    assert record.frames_dropped == {"occupancy.RuntimeError": 1}
    assert record.viewpoints == 0 and record.timings == [] and record.camera_path == []
    after = states(c)
    assert_same_state(before[0], after[0], "occupancy")
    assert_same_state(before[1], after[1], "splats")  # the splats mapped it too, and gave it back


def test_a_dropped_frame_leaves_the_maps_as_if_it_never_came(frames) -> None:
    clean = components()
    map_frames(clean, [frames[0], frames[2]])
    faulty = components()
    calls = iter(range(10))
    _fail_after(faulty.backbone, "optimize", lambda _: next(calls) == 1, RuntimeError("step fault"))
    out, record = map_frames(faulty, frames)
    assert [f is not None for f in out] == [True, False, True]
    assert record.frames_dropped == {"splats.RuntimeError": 1} and record.viewpoints == 2
    assert [k.frame_id for k in faulty.backbone.keyframes] == [frames[0].frame_id, frames[2].frame_id]
    for a, b in zip(states(clean), states(faulty)):
        assert_same_state(a, b)


def test_nonfinite_gaussians_are_caught_counted_and_warned_once_with_the_field(frames, caplog) -> None:
    c = components()
    map_frames(c, frames[:1])
    before = states(c)

    def poison() -> None:
        with torch.no_grad():
            c.backbone.store["means"][0, 1] = math.nan

    _fail_after(c.backbone, "optimize", lambda _: True, poison=poison)
    with caplog.at_level(logging.DEBUG, logger="octosplat.pipeline.mapper"):
        out, record = map_frames(c, frames[1:])
    assert out == [None, None]
    assert record.frames_dropped == {"splats.nonfinite": 2}
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "splats.means" in warnings[0].getMessage()
    assert c.backbone.nonfinite_fields() == [] and np.isfinite(c.backbone.points()).all()
    for a, b in zip(before, states(c)):
        assert_same_state(a, b)


def test_nonfinite_voxels_are_caught_and_rolled_back(frames) -> None:
    c = components()
    map_frames(c, frames[:1])
    before = states(c)
    occ = c.occupancy

    def poison() -> None:  # a voxel this frame updated (stamp = the map's frame count)
        touched = np.flatnonzero(occ.grid.stamp[: occ.grid.used] == occ.frames)
        occ.grid.logodds[touched[0], 0] = np.inf

    _fail_after(occ, "integrate", lambda _: True, poison=poison)
    out, record = map_frames(c, frames[1:2])
    assert out == [None] and record.frames_dropped == {"occupancy.nonfinite": 1}
    assert np.isfinite(occ.grid.logodds[: occ.grid.used]).all()
    for a, b in zip(before, states(c)):
        assert_same_state(a, b)


def test_a_segmenter_failure_drops_the_frame_before_any_map_sees_it(frames) -> None:
    c = components()
    unlabelled = [f.with_segmentation(None, None) for f in frames[:2]]
    second = unlabelled[1].frame_id
    _fail_after(c.segmenter, "segment", lambda args: args[0].frame_id == second, OSError("gone"))
    out, record = map_frames(c, unlabelled)
    assert out[0] is not None and out[1] is None
    assert record.frames_dropped == {"segmentation.OSError": 1} and record.viewpoints == 1
    assert len(c.backbone.keyframes) == 1 and c.occupancy.frames == 1


def test_both_maps_failing_count_the_frame_once(frames) -> None:
    c = components()
    _fail_after(c.occupancy, "integrate", lambda _: True, ValueError("occupancy fault"))
    _fail_after(c.backbone, "add_frame", lambda _: True, KeyError("splat fault"))
    out, record = map_frames(c, frames[:1])
    assert out == [None] and record.frames_dropped == {"occupancy.ValueError": 1}
    assert c.backbone.num_gaussians == 0 and c.backbone.keyframes == [] and c.occupancy.grid.count == 0


def test_the_default_undo_restores_a_map_through_its_state_dict(frames) -> None:
    pytest.importorskip("pyoctomap")
    from octosplat.core.interfaces import Component
    from octosplat.occupancy.octomap_map import OctoMapConfig, OctoMapOccupancy

    def leaves_in_key_order(state: dict) -> dict:  # a rebuilt tree lists its leaves in another order
        order = np.lexsort(state["centres"].T)
        return {**state, "centres": state["centres"][order], "logodds": state["logodds"][order]}

    occ = OctoMapOccupancy(OctoMapConfig(resolution=0.05))
    occ.integrate(frames[0])
    before = occ.state_dict()
    Component.begin_update(occ)  # the default (the octomap map has an undo of its own)
    occ.integrate(frames[1])
    assert len(occ.state_dict()["centres"]) != len(before["centres"])
    Component.rollback_update(occ)
    assert_same_state(leaves_in_key_order(before), leaves_in_key_order(occ.state_dict()))
    with pytest.raises(RuntimeError, match="without begin_update"):
        Component.rollback_update(occ)


# ----------------------------------------------------------------------------- replay


def _write_bag(path, frames, keep) -> None:
    """Frames ``keep`` of ``frames``, frame ``i`` stamped at ``(i + 1) / 10`` s."""
    from octosplat.io.bag import BagRecorder

    with BagRecorder(path) as rec:
        for i in keep:
            rec.write(frames[i], stamp=(i + 1) * 100_000_000)


@pytest.mark.slow
def test_a_replay_over_a_bag_with_one_poisoned_frame_writes_every_output_for_the_good_ones(
    tmp_path, monkeypatch
) -> None:
    from pathlib import Path

    from octosplat.config import load_config
    from octosplat.pipeline.replay import replay
    from octosplat.splat.export import read_gaussian_ply

    smoke = Path(__file__).resolve().parents[2] / "configs" / "smoke.yaml"
    config = load_config(smoke, ["eval.novel_views=0"])
    frames = toy_frames(4, 64, 48, seed=1)
    _write_bag(tmp_path / "all.bag", frames, [0, 1, 2, 3])
    _write_bag(tmp_path / "good.bag", frames, [0, 1, 3])
    poisoned = {"stamp": 0.3, "now": False}  # frame 2, the one good.bag leaves out
    real_add, real_optimize = GaussianBackbone.add_frame, GaussianBackbone.optimize

    def add_frame(self, frame):
        poisoned["now"] = abs(frame.timestamp - poisoned["stamp"]) < 1e-6
        return real_add(self, frame)

    def optimize(self, iterations=None):  # fails after the frame was added and optimised
        out = real_optimize(self, iterations)
        if poisoned["now"]:
            raise RuntimeError("poisoned frame")
        return out

    monkeypatch.setattr(GaussianBackbone, "add_frame", add_frame)
    monkeypatch.setattr(GaussianBackbone, "optimize", optimize)
    seen = {}
    m = replay(tmp_path / "all.bag", config, tmp_path / "all", on_mapped=lambda c: seen.update(all=c))
    ref = replay(tmp_path / "good.bag", config, tmp_path / "good", on_mapped=lambda c: seen.update(good=c))
    assert m["frames_dropped"] == {"splats.RuntimeError": 1} and ref["frames_dropped"] == {}
    assert m["viewpoints"] == 3 and m["rejected_frames"] == 0
    out = tmp_path / "all"
    for name in ("config.yaml", "metrics.json", "timings.csv", "gaussians.ply", "fruit_points.ply"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "metrics.json").read_text())["frames_dropped"] == {"splats.RuntimeError": 1}
    assert len((out / "timings.csv").read_text().strip().splitlines()) == 1 + 3
    assert_same_state(seen["good"].backbone.state_dict(), seen["all"].backbone.state_dict())
    assert_same_state(
        canonical_voxels(seen["good"].occupancy.state_dict()),
        canonical_voxels(seen["all"].occupancy.state_dict()),
    )
    assert len(read_gaussian_ply(out / "gaussians.ply").means) == seen["all"].backbone.num_gaussians
