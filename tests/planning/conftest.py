"""Planning fixtures: a registry with a third-party planner plugin, and a simulated row."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from octosplat.plugins import PluginInfo, load_registry
from octosplat.robot.config import RobotConfig
from octosplat.robot.model import ArmModel
from octosplat.robot.reachability import ReachabilityTable

PLUGIN = Path(__file__).parent / "tour_plugin.py"


@pytest.fixture(scope="session")
def registry():
    """The installed components plus ``tour_plugin`` registered through the planner hook."""
    spec = importlib.util.spec_from_file_location("octosplat_tour_plugin", PLUGIN)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # as an import would: pydantic resolves annotations there
    spec.loader.exec_module(module)
    reg = load_registry()
    assert reg.add_plugin(module, PluginInfo("tour", "octosplat-tour", "0.1.0", module.__name__))
    assert {"graph", "greedy", "survey", "nearest_tour"} <= set(reg.names("planner"))
    assert reg.plugins["tour"].error is None
    return reg


@pytest.fixture(scope="session")
def small_table() -> ReachabilityTable:
    """The Lite 6 reachability table on a coarse joint grid (fast to build)."""
    return ReachabilityTable.build(ArmModel(RobotConfig(grid=[24, 17, 17, 12, 13])))


@pytest.fixture(scope="session")
def world(registry, small_table):
    """Greenhouse row 1 without depth noise, the table, fruit targets from the true fruit
    surface and the two gain metrics."""
    from octosplat.planning.targets import targets_from_gaussians

    scene_cls = registry.get("scene", "greenhouse")
    scene = scene_cls(scene_cls.Config(depth_noise={"enabled": False}))
    points = np.asarray(scene.ground_truth().points, dtype=np.float64)
    targets = targets_from_gaussians(points, np.tile([0.05, 0.9, 0.05], (len(points), 1)))
    gains = {
        "exploration": registry.get("gain", "uvc")(registry.get("gain", "uvc").Config()),
        "exploitation": registry.get("gain", "osamcep")(registry.get("gain", "osamcep").Config()),
    }
    return scene, small_table, targets, gains
