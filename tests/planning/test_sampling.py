"""Candidate sampling: target spheres, frontier selection, row-prior (bootstrap) planes, config."""

from __future__ import annotations

import logging

import numpy as np
import pydantic
import pytest

from octosplat.core.geometry import look_at
from octosplat.core.types import Target
from octosplat.planning.sampling import (
    SamplerConfig,
    Workspace,
    bootstrap_viewpoints,
    exploitation_viewpoints,
    frontier_targets,
    look_at_many,
    sphere_viewpoints,
)
from octosplat.robot.model import pose_matrix


def test_sphere_has_distinct_azimuths_and_elevations_all_looking_at_the_target():
    cfg = SamplerConfig()
    c = np.array([0.3, -0.2, 0.6])
    vps = sphere_viewpoints(c, cfg.radius, cfg, "exploitation", 7)
    assert len(vps) == 50
    rel = np.array([vp.position - c for vp in vps])
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), 0.4, atol=1e-12)
    az = np.round(np.degrees(np.arctan2(rel[:, 1], rel[:, 0])) % 360.0, 6)
    el = np.round(np.degrees(np.arcsin(rel[:, 2] / 0.4)), 6)
    assert len(np.unique(az)) == 10  # 0 and 360 degrees are not both sampled
    assert len(np.unique(el)) == 5
    np.testing.assert_allclose(np.unique(el), [-60, -30, 0, 30, 60], atol=1e-6)
    np.testing.assert_allclose(np.diff(np.unique(az)), 36.0, atol=1e-6)
    assert len({tuple(np.round(p, 9)) for p in rel}) == 50
    for vp in vps:
        to_target = (c - vp.position) / np.linalg.norm(c - vp.position)
        np.testing.assert_allclose(vp.direction, to_target, atol=1e-12)
        assert -vp.T_world_cam[2, 1] > 0  # image up points upwards
        assert vp.kind == "exploitation" and vp.target_id == 7


def test_vectorised_look_at_matches_the_core_one():
    rng = np.random.default_rng(0)
    eyes = rng.normal(size=(50, 3))
    ats = rng.normal(size=(50, 3))
    ats[:3] = eyes[:3] + [[0, 0, 1], [0, 0, -2], [1e-9, 0, 1]]  # straight up and down
    many = look_at_many(eyes, ats)
    for i in range(50):
        np.testing.assert_allclose(many[i], look_at(eyes[i], ats[i]), atol=1e-9)
    with pytest.raises(ValueError):
        look_at_many(eyes[:1], eyes[:1])


def test_target_outside_the_workspace_gets_no_candidates_and_a_reason(caplog):
    cfg = SamplerConfig()
    ws = Workspace(center=np.array([0.0, 0.0, 0.6]), radius=0.6)
    near, far = Target(np.array([0.5, 0.0, 0.6])), Target(np.array([3.0, 0.0, 0.6]))
    with caplog.at_level(logging.INFO, logger="octosplat.planning.sampling"):
        vps = exploitation_viewpoints([near, far], cfg, ws)
    assert len(vps) == 50 and all(vp.target_id == 0 for vp in vps)
    assert "target 1" in caplog.text and "outside" in caplog.text


def test_frontiers_nearest_first_capped_and_cleaned():
    cfg = SamplerConfig(max_frontiers=2)
    ws = Workspace(center=np.zeros(3), radius=0.5)
    f = np.array([[0.7, 0, 0], [5.0, 0, 0], [0.2, 0, 0], [np.nan, 0, 0], [0.5, 0, 0]])
    out = frontier_targets(f, cfg, ws)
    np.testing.assert_allclose([t.centroid[0] for t in out], [0.2, 0.5])
    assert all(t.kind == "frontier" for t in out)
    assert len(frontier_targets(f, SamplerConfig(max_frontiers=10), ws)) == 3  # 5 m is out of reach


@pytest.mark.parametrize("side", ["left", "right"])
def test_bootstrap_plane_is_parallel_to_the_row_and_faces_it(side):
    cfg = SamplerConfig(
        row_side=side, row_spacing=1.2, plant_height=1.0, bootstrap_distance=0.45, bootstrap_min_height=0.25
    )
    T_base = pose_matrix([2.0, 1.0, 0.3], [0, 0, np.pi / 2])  # base x along world y, 0.3 m up
    vps = bootstrap_viewpoints(T_base, cfg, base_height=0.3)
    assert len(vps) == cfg.bootstrap_columns * cfg.bootstrap_rows
    s = 1.0 if side == "left" else -1.0
    local = np.array(
        [np.linalg.inv(T_base)[:3, :3] @ vp.position + np.linalg.inv(T_base)[:3, 3] for vp in vps]
    )
    np.testing.assert_allclose(local[:, 1], s * (0.6 - 0.45), atol=1e-12)  # one plane, parallel to the row
    np.testing.assert_allclose(
        sorted(set(np.round(local[:, 2], 9))), np.linspace(0.25, 1.0, 4) - 0.3, atol=1e-9
    )
    np.testing.assert_allclose(sorted({round(vp.position[2], 9) for vp in vps}), np.linspace(0.25, 1.0, 4))
    np.testing.assert_allclose(sorted(set(np.round(local[:, 0], 9))), np.linspace(-0.4, 0.4, 5), atol=1e-9)
    toward_row = T_base[:3, :3] @ np.array([0.0, s, 0.0])
    for vp in vps:
        np.testing.assert_allclose(vp.direction, toward_row, atol=1e-12)
        assert -vp.T_world_cam[2, 1] == pytest.approx(1.0)  # upright image
        assert vp.kind == "bootstrap" and vp.target_id is None


def test_config_rejects_bad_values_and_unknown_keys():
    with pytest.raises(pydantic.ValidationError):
        SamplerConfig(elevation_range_deg=(30.0, -30.0))
    with pytest.raises(pydantic.ValidationError):
        SamplerConfig(radius=-0.1)
    with pytest.raises(pydantic.ValidationError):
        SamplerConfig(raduis=0.4)
    with pytest.raises(pydantic.ValidationError):
        SamplerConfig(bootstrap_min_height=1.5, plant_height=1.0)
    cfg = SamplerConfig.model_validate({"targets": {"eps": 0.03}, "collision": {"camera_radius": 0.06}})
    assert cfg.targets.eps == 0.03 and cfg.collision.camera_radius == 0.06
