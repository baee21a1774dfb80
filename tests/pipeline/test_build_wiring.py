"""How the pipeline wires a run: typed collaborators on the build context, and the ground-truth
capability decided once, when the run is built (``eval.enabled``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from octosplat.config import load_config
from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import GroundTruthScene, PluginConfig, Scene
from octosplat.pipeline.build import build_components, evaluation_scene
from octosplat.pipeline.evaluate import evaluate
from octosplat.plugins import get_registry
from octosplat.robot.live_scene import LiveScene

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
TRUTH_METRICS = ("chamfer_m", "precision", "recall", "f1", "count_accuracy", "volume_accuracy")
VIEW_METRICS = ("psnr", "ssim", "depth_l1_m", "miou")


class _LooksLikeASimulator(Scene):
    """Has methods named like the ground-truth capability but does not declare it."""

    name = "looks_like"
    Config = PluginConfig

    def observe(self, intrinsics, T_world_cam):
        raise AssertionError("not observed in these tests")

    def ground_truth(self):
        raise AssertionError("an undeclared capability must not be used")

    def novel_view_poses(self, n, seed=0):
        raise AssertionError("an undeclared capability must not be used")

    def observe_exact(self, intrinsics, T_world_cam):
        raise AssertionError("an undeclared capability must not be used")


class _DeclaredTruth(GroundTruthScene):
    name = "declared"
    Config = PluginConfig

    def observe(self, intrinsics, T_world_cam):
        raise AssertionError("not observed in these tests")

    def ground_truth(self):
        return None

    def novel_view_poses(self, n, seed=0):
        return []

    def observe_exact(self, intrinsics, T_world_cam):
        raise AssertionError("not observed in these tests")


def test_the_simulated_scenes_declare_ground_truth_and_the_live_scene_does_not() -> None:
    reg = get_registry()
    for name in ("greenhouse", "lab", "greenhouse_pots"):
        assert issubclass(reg.get("scene", name), GroundTruthScene), name
    assert not issubclass(reg.get("scene", "live"), GroundTruthScene)


def test_evaluation_scene_follows_the_declaration_not_the_method_names() -> None:
    undeclared, declared = _LooksLikeASimulator(PluginConfig()), _DeclaredTruth(PluginConfig())
    assert evaluation_scene("auto", undeclared) is None
    assert evaluation_scene(False, undeclared) is None
    with pytest.raises(ValidationError, match="eval.enabled.*'looks_like'.*_LooksLikeASimulator"):
        evaluation_scene(True, undeclared)
    assert evaluation_scene("auto", declared) is declared
    assert evaluation_scene(True, declared) is declared
    assert evaluation_scene(False, declared) is None


def test_eval_enabled_true_on_the_live_scene_is_refused_when_the_run_is_built() -> None:
    config = load_config(SMOKE, ["scene.type=live", "eval.enabled=true"])
    with pytest.raises(ValidationError) as err:
        build_components(config, need_planning=False)
    assert err.value.field == "eval.enabled" and err.value.value is True
    assert "'live'" in str(err.value) and "LiveScene" in str(err.value)


def test_eval_enabled_accepts_auto_true_false_only() -> None:
    assert load_config(SMOKE).eval.enabled == "auto"  # the default
    assert load_config(SMOKE, ["eval.enabled=false"]).eval.enabled is False
    from octosplat.core.errors import ConfigError

    with pytest.raises(ConfigError, match="eval.enabled"):
        load_config(SMOKE, ["eval.enabled=sometimes"])


def test_auto_on_the_live_scene_builds_typed_wiring_and_skips_evaluation() -> None:
    config = load_config(SMOKE, ["scene.type=live"])
    c = build_components(config, need_planning=False)
    try:
        assert isinstance(c.scene, LiveScene) and c.truth_scene is None
        ctx = c.context
        assert ctx.scene is c.scene and ctx.transport is c.transport and ctx.arm is None
        assert c.scene.transport is c.transport  # built after the transport, observes through it
        assert c.executor.context is ctx
        ev = evaluate(config, c)
    finally:
        c.transport.close()
    assert all(ev.metrics[k] is None for k in TRUTH_METRICS + VIEW_METRICS)
    assert ev.metrics["fruit_count"] == 0 and "gt_fruit_count" not in ev.metrics and ev.views == []


def test_the_ground_truth_decision_is_made_once_at_build() -> None:
    # eval.enabled false on a simulated scene: decided at build, whatever the config says later
    config = load_config(SMOKE, ["eval.enabled=false", "eval.novel_views=0"])
    c = build_components(config, need_planning=False)
    assert isinstance(c.scene, GroundTruthScene) and c.truth_scene is None
    assert c.context.scene is c.scene and c.executor.scene is c.scene
    config.eval.enabled = True
    ev = evaluate(config, c)
    assert all(ev.metrics[k] is None for k in TRUTH_METRICS)
    # auto on the same scene evaluates against it
    config = load_config(SMOKE, ["eval.novel_views=0"])
    c = build_components(config, need_planning=False)
    assert c.truth_scene is c.scene
    ev = evaluate(config, c)
    assert ev.metrics["gt_fruit_count"] == c.scene.ground_truth().count > 0
    assert ev.metrics["recall"] == 0.0 and np.isfinite(ev.metrics["count_accuracy"])  # an empty map
