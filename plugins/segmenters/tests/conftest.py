"""Simulator frames for the segmenter tests: a few novel views of a pepper and a tomato row."""

from __future__ import annotations

import pytest

from octosplat.sim.scenes import GreenhouseScene, LabScene, default_intrinsics


@pytest.fixture(scope="session")
def sim_frames():
    """Eight 160x120 frames: four novel views of a pepper row, four of a tomato row."""
    cam = default_intrinsics(160, 120)
    frames = []
    for scene in (
        GreenhouseScene.create(row=2, replica=3, neighbour_rows=False),
        GreenhouseScene.create(row=6, replica=2, neighbour_rows=False),
    ):
        frames += [scene.observe(cam, T) for T in scene.novel_view_poses(4, seed=9)]
    return frames


@pytest.fixture(scope="session")
def lab_frames():
    """Three 160x120 novel views of the lab (limes: green fruit)."""
    cam = default_intrinsics(160, 120)
    scene = LabScene.create()
    return [scene.observe(cam, T) for T in scene.novel_view_poses(3, seed=1)]
