"""The sgs backbone: fitting quality, initialisation, the mapping loop, pruning schedule, guards."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from octosplat.core.types import SemanticClass
from octosplat.plugins import get_registry
from octosplat.splat.losses import psnr
from octosplat.splat.semantics import DEFAULT_ENCODING
from octosplat.splat.toy_scene import toy_frames


def _sgs(**fields):
    cls = get_registry().get("backbone", "sgs")
    return cls(cls.Config(**fields))


@pytest.fixture(scope="module")
def frame():
    return toy_frames(1, 48, 36, seed=3)[0]


def _scores(backbone, keyframe) -> tuple[float, float, float]:
    """PSNR (dB), median |depth error| (m) and semantic accuracy over the pixels with depth."""
    out = backbone.render(keyframe.camera.intrinsics, keyframe.camera.T_world_cam)
    mask = keyframe.depth.numpy() > 0
    p = float(psnr(torch.from_numpy(out.rgb), keyframe.rgb.float() / 255.0, torch.from_numpy(mask)))
    depth_error = float(np.median(np.abs(out.depth[mask] - keyframe.depth.numpy()[mask])))
    accuracy = float((out.semantics.argmax(-1) == keyframe.labels.numpy())[mask].mean())
    return p, depth_error, accuracy


def test_fitting_one_rgbd_semantic_image_reaches_the_stated_quality() -> None:
    backbone = _sgs(downscale=1)
    backbone.add_frame(toy_frames(1, 64, 48, seed=3)[0])
    keyframe = backbone.keyframes[0]
    psnr_init, _, _ = _scores(backbone, keyframe)
    backbone.optimize(120)
    psnr_fit, depth_error, accuracy = _scores(backbone, keyframe)
    assert psnr_fit >= 29.0, f"PSNR {psnr_fit:.2f} dB after 120 iterations"
    assert psnr_fit >= psnr_init + 2.0
    assert depth_error < 0.002
    assert accuracy > 0.98
    assert backbone.store.nonfinite_fields() == []


def test_initialisation_follows_sgs(frame) -> None:
    backbone = _sgs(downscale=1)
    added = backbone.add_frame(frame)
    keyframe = backbone.keyframes[0]
    valid = keyframe.depth > 0
    assert added == int(valid.sum()) == backbone.num_gaussians
    s = backbone.store
    v, u = torch.nonzero(valid, as_tuple=True)
    k = keyframe.camera.intrinsics
    radius = keyframe.depth[v, u] / (0.5 * (k.fx + k.fy))
    assert torch.allclose(torch.exp(s["log_scales"][:, 0]), radius, rtol=1e-5)
    assert torch.allclose(torch.sigmoid(s["logit_opacities"]), torch.full((added,), 0.5))
    assert torch.allclose(s["colors"], keyframe.rgb[v, u].float() / 255.0)
    assert torch.allclose(s["semantics"], DEFAULT_ENCODING.encode(keyframe.labels[v, u]))
    assert torch.all(s["birth_frame"] == frame.frame_id)
    assert torch.equal(s["source_label"], keyframe.labels[v, u])
    assert np.allclose(backbone.points(), keyframe.world_points(torch.nonzero(valid)).numpy(), atol=1e-5)


def test_only_depth_within_max_range_is_mapped(frame) -> None:
    near = _sgs(downscale=1, max_range=0.55)
    near.add_frame(frame)
    depth = frame.depth
    assert near.num_gaussians == int(((depth > 0) & (depth <= 0.55)).sum())
    cam = np.linalg.inv(frame.T_world_cam)
    z = near.points() @ cam[:3, :3].T + cam[:3, 3]
    assert z[:, 2].max() <= 0.55 + 1e-5


def test_a_second_view_of_the_same_surface_adds_only_what_is_new(frame) -> None:
    backbone = _sgs(downscale=1)
    first = backbone.add_frame(frame)
    backbone.optimize(30)
    again = backbone.add_frame(dataclasses.replace(frame, frame_id=1))
    assert again < 0.1 * first
    moved = toy_frames(3, 48, 36, seed=3)[2]
    assert backbone.add_frame(moved) > again


def test_adding_uses_the_absolute_depth_error_rule(frame) -> None:
    backbone = _sgs(downscale=1)
    backbone.add_frame(frame)
    closer = dataclasses.replace(
        frame, depth=np.where(frame.depth > 0, frame.depth - 0.05, 0).astype(np.float32)
    )
    assert backbone.add_frame(closer) > 0.5 * backbone.keyframes[0].num_valid_depth
    tolerant = _sgs(downscale=1, densify={"depth_error": 0.08})
    tolerant.add_frame(frame)
    assert tolerant.add_frame(closer) < 0.1 * tolerant.keyframes[0].num_valid_depth


def test_standard_pruning_runs_on_schedule_only(frame) -> None:
    backbone = _sgs(downscale=1, pruning={"start_after": 3, "every": 4, "stop_after": 8})
    backbone.add_frame(frame)
    n = backbone.num_gaussians
    weak = torch.zeros(n, dtype=torch.bool)
    weak[::5] = True
    logits = backbone.store["logit_opacities"].detach().clone()
    logits[weak] = -10.0
    backbone.store.set_values("logit_opacities", logits)
    assert backbone.optimize(4)["pruned"] == 0  # iterations 0-3: 0 is before start_after
    pruned = backbone.optimize(1)["pruned"]  # iteration 4
    assert pruned >= int(weak.sum())
    assert torch.all(torch.sigmoid(backbone.store["logit_opacities"]) >= 0.005)


def test_big_gaussians_are_pruned_relative_to_the_scene_radius(frame) -> None:
    backbone = _sgs(downscale=1)
    backbone.add_frame(frame)
    assert backbone.scene_radius == pytest.approx(float(backbone.keyframes[0].depth.max()) / 3.0)
    scales = backbone.store["log_scales"].detach().clone()
    scales[:7] = np.log(0.2 * backbone.scene_radius)
    backbone.store.set_values("log_scales", scales)
    mask = backbone.standard_prune_mask()
    assert mask[:7].all() and not mask[7:].any()


def test_every_keyframe_of_the_window_is_optimised() -> None:
    frames = toy_frames(3, 32, 24, seed=3)
    backbone = _sgs(downscale=1)
    seen: list[int] = []
    original = backbone.render_view

    def spy(camera):
        seen.append(next(i for i, kf in enumerate(backbone.keyframes) if kf.camera is camera))
        return original(camera)

    for f in frames:
        backbone.add_frame(f)
    backbone.render_view = spy
    backbone.optimize(9)
    assert sorted(seen) == [0, 0, 0, 1, 1, 1, 2, 2, 2]


def test_optimizer_restart_per_frame_is_configurable(frame) -> None:
    for reset in (True, False):
        backbone = _sgs(downscale=1, reset_optimizer_every_frame=reset)
        backbone.add_frame(frame)
        backbone.optimize(3)
        optimizer = backbone.store.optimizer
        backbone.add_frame(toy_frames(2, 48, 36, seed=3)[1])
        assert (backbone.store.optimizer is not optimizer) == reset
        has_state = backbone.store["means"] in backbone.store.optimizer.state
        assert has_state != reset


def test_debug_mode_reports_non_finite_parameters(frame) -> None:
    backbone = _sgs(downscale=1, debug=True)
    backbone.add_frame(frame)
    with torch.no_grad():
        backbone.store["colors"][0, 0] = float("inf")
    with pytest.raises(FloatingPointError, match="colors"):
        backbone.optimize(1)


def test_unsegmented_frames_map_geometry_without_semantic_supervision(frame) -> None:
    backbone = _sgs(downscale=1, mixins=["robust_mapping"])
    bare = dataclasses.replace(frame, labels=None, confidence=None)
    assert backbone.add_frame(bare) > 0
    stats = backbone.optimize(3)
    assert stats["loss/semantic"] == 0.0 and stats["loss/depth"] == 0.0  # F is empty without labels
    assert torch.all(backbone.store["semantics"] == 0.5)


def test_fruit_points_come_from_fruit_gaussians(frame) -> None:
    backbone = _sgs(downscale=1)
    backbone.add_frame(frame)
    fruit = backbone.points(int(SemanticClass.FRUIT))
    labels = backbone.store["source_label"]
    assert len(fruit) == int((labels == int(SemanticClass.FRUIT)).sum()) > 0
