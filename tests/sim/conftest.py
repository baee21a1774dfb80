"""Shared simulator fixtures: small scenes built once per test session (building one takes about
a second), and a low-resolution camera that keeps renders cheap."""

from __future__ import annotations

import pytest

from octosplat.sim.scenes import GreenhouseScene, default_intrinsics


@pytest.fixture(scope="session")
def small_camera():
    """160x120 pinhole camera with the simulator's default field of view."""
    return default_intrinsics(160, 120)


@pytest.fixture(scope="session")
def pepper_row():
    """Greenhouse row 1 (bell pepper), replica 1, depth noise on."""
    return GreenhouseScene.create(row=1, replica=1, seed=0)


@pytest.fixture(scope="session")
def tomato_row():
    """Greenhouse row 5 (tomato), replica 1, without neighbouring rows (faster)."""
    return GreenhouseScene.create(row=5, replica=1, seed=0, neighbour_rows=False)
