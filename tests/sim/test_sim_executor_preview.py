"""The sim executor and the preview command."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from octosplat.core.errors import PluginError, ValidationError
from octosplat.core.geometry import look_at
from octosplat.core.interfaces import BuildContext, PluginConfig, Scene
from octosplat.core.types import Frame, Viewpoint
from octosplat.sim.executor import SimExecutor
from octosplat.sim.preview import preview


def test_executor_renders_the_viewpoint(pepper_row, small_camera) -> None:
    ex = SimExecutor(SimExecutor.Config(), BuildContext(intrinsics=small_camera, scene=pepper_row))
    T = look_at([0.5, -0.55, 0.7], [0.5, 0.0, 0.55])
    f = ex.execute(Viewpoint(T, kind="exploration"))
    assert f is not None and np.array_equal(f.T_world_cam, T) and f.rgb.shape == (120, 160, 3)
    assert f.extras["viewpoint_kind"] == "exploration"
    with pytest.raises(ValidationError, match="viewpoint.T_world_cam"):
        ex.execute(Viewpoint(np.eye(4) * 2))


class _RecordingScene(Scene):
    """Passes observations through to a real scene and keeps every frame it returned."""

    name = "recording"
    Config = PluginConfig

    def __init__(self, inner: Scene) -> None:
        super().__init__(PluginConfig())
        self.inner = inner
        self.frames: list[Frame] = []

    def observe(self, intrinsics, T_world_cam):
        self.frames.append(self.inner.observe(intrinsics, T_world_cam))
        return self.frames[-1]


def test_executor_does_not_mutate_the_scenes_frame(pepper_row, small_camera) -> None:
    scene = _RecordingScene(pepper_row)
    ex = SimExecutor(SimExecutor.Config(), BuildContext(intrinsics=small_camera), scene=scene)
    f = ex.execute(Viewpoint(look_at([0.5, -0.55, 0.7], [0.5, 0.0, 0.55]), kind="exploitation"))
    (original,) = scene.frames
    assert f is not original and f.extras["viewpoint_kind"] == "exploitation"
    assert "viewpoint_kind" not in original.extras  # the scene's frame is left as it was
    assert f.extras.keys() - {"viewpoint_kind"} == original.extras.keys()
    assert f.frame_id == original.frame_id and np.array_equal(f.rgb, original.rgb)
    assert f.ground_truth is original.ground_truth


def test_executor_failures_are_deterministic(pepper_row, small_camera) -> None:
    ctx = BuildContext(intrinsics=small_camera, scene=pepper_row)
    T = look_at([0.5, -0.55, 0.7], [0.5, 0.0, 0.55])
    runs = []
    for _ in range(2):
        ex = SimExecutor(SimExecutor.Config(failure_probability=0.5, seed=2), ctx)
        runs.append([ex.execute(Viewpoint(T)) is None for _ in range(16)])
    assert runs[0] == runs[1] and 2 <= sum(runs[0]) <= 14
    assert ex.state_dict() == {"attempts": 16, "failures": sum(runs[0])}


def test_executor_without_scene_says_so(small_camera) -> None:
    with pytest.raises(PluginError, match="scene"):
        SimExecutor(SimExecutor.Config(), BuildContext()).execute(Viewpoint(np.eye(4)))


def test_preview_writes_pictures(pepper_row, small_camera, tmp_path) -> None:
    files = preview(pepper_row, small_camera, tmp_path, n_poses=3)
    names = {p.name for p in files}
    for i in range(3):
        for kind in ("rgb", "depth", "semantics", "confidence", "sheet"):
            assert f"{i:02d}_{kind}.png" in names
    sheet = np.asarray(Image.open(tmp_path / "01_sheet.png"))
    assert sheet.shape == (240, 320, 3) and sheet.std() > 10


def test_preview_command(tmp_path) -> None:
    from octosplat.cli import main

    out = tmp_path / "pv"
    code = main(
        [
            "sim",
            "preview",
            "lab",
            "--out",
            str(out),
            "--poses",
            "1",
            "--width",
            "96",
            "--height",
            "72",
            "--segmenter",
            "none",
            "--set",
            "depth_noise.enabled=false",
        ]
    )
    assert code == 0 and (out / "00_sheet.png").is_file()
    bad = main(["sim", "preview", "greenhouse", "--out", str(out), "--set", "row=9"])
    assert bad == 2


def test_preview_command_reads_a_pipeline_yaml(tmp_path) -> None:
    from octosplat.cli import main

    cfg = tmp_path / "p.yaml"
    cfg.write_text(
        "scene: {type: greenhouse, row: 6, neighbour_rows: false}\ncamera: {width: 96, height: 72}\n"
        "segmenter: {type: noisy_oracle, p_correct: 0.5}\n"
    )
    out = tmp_path / "pv"
    assert (
        main(["sim", "preview", str(cfg), "--out", str(out), "--poses", "2", "--set", "scene.replica=3"]) == 0
    )
    conf = np.asarray(Image.open(out / "01_confidence.png"))
    assert conf.shape == (72, 96, 3)
    # the noisy oracle of the config drew its confidences: P = 0.5 right, 0.25 wrong
    assert set(np.unique(conf[..., 0])) <= {int(0.5 * 255), int(0.25 * 255)}
