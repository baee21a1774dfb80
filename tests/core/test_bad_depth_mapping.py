"""One valid-depth rule from the frame to the maps: a subnormal pixel never reaches a map as a hit."""

from __future__ import annotations

import numpy as np
import pytest

from octosplat.core.types import Frame
from octosplat.occupancy import SemanticVoxelConfig, SemanticVoxelMap
from octosplat.plugins import get_registry
from octosplat.splat.toy_scene import toy_frames

BAD_PIXELS = {(3, 4): 1e-45, (5, 7): -2.0, (6, 1): 1e30, (2, 9): np.inf}


@pytest.fixture(scope="module")
def frames() -> tuple[Frame, Frame]:
    clean = toy_frames(1, 32, 24, seed=5)[0]
    depth = clean.depth.copy()
    for (v, u), value in BAD_PIXELS.items():
        depth[v, u] = value
    bad = Frame(
        clean.rgb, depth, clean.intrinsics, clean.T_world_cam,
        labels=clean.labels, confidence=clean.confidence, frame_id=clean.frame_id,
    )
    return clean, bad


def test_the_sgs_backbone_maps_a_subnormal_pixel_as_missing(frames) -> None:
    clean, bad = frames
    registry = get_registry()
    cfg = registry.get("backbone", "sgs").Config(downscale=1)
    backbone = registry.build("backbone", cfg)
    added = backbone.add_frame(bad)
    keyframe = backbone.keyframes[0]
    for v, u in BAD_PIXELS:
        assert float(keyframe.depth[v, u]) == 0.0
    assert added == int(bad.valid_depth_mask(cfg.max_range).sum()) == backbone.num_gaussians
    backbone.optimize(3)
    assert backbone.store.nonfinite_fields() == []
    assert np.all(np.isfinite(backbone.points()))
    out = backbone.render(clean.intrinsics, clean.T_world_cam)
    assert np.all(np.isfinite(out.rgb)) and np.all(np.isfinite(out.depth))


def test_the_voxel_map_counts_the_same_pixels_as_the_frame(frames) -> None:
    _, bad = frames
    m = SemanticVoxelMap(SemanticVoxelConfig(max_range=100.0))
    stats = m.integrate(bad)
    assert stats.rejected_depth == int((~bad.valid_depth_mask()).sum()) >= len(BAD_PIXELS)
    assert np.all(np.isfinite(m.grid.logodds[: m.grid.used]))
