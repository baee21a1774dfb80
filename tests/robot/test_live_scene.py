"""The live scene: waypoints from the config, frames from the transport."""

import numpy as np
import pytest

from octosplat.config import dump_config, load_config
from octosplat.core.errors import ConfigError, PluginError
from octosplat.core.interfaces import BuildContext
from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.robot.live_scene import LiveScene
from octosplat.transport.inprocess import InProcessTransport


def test_waypoints_and_frames_from_the_transport():
    t = InProcessTransport()
    t.next_frame = lambda timeout: next(iter(t.frames()))
    scene = LiveScene(
        LiveScene.Config(waypoints=[(1.0, 2.0, 0.3, np.pi / 2)]), BuildContext(transport=t)
    )
    (T,) = scene.base_waypoints()
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 0.3])
    np.testing.assert_allclose(T[:3, 0], [0.0, 1.0, 0.0], atol=1e-12)
    f = Frame(
        np.zeros((2, 2, 3), np.uint8),
        np.ones((2, 2), np.float32),
        CameraIntrinsics(2, 2, 1, 1, 1, 1),
        np.eye(4),
    )
    t.put_frame(f)
    assert scene.observe(f.intrinsics, np.eye(4)) is f
    with pytest.raises(PluginError, match="transport"):
        LiveScene().observe(f.intrinsics, np.eye(4))


def test_live_scene_in_a_pipeline_config(tmp_path):
    p = tmp_path / "robot.yaml"
    p.write_text("scene:\n  type: live\n  waypoints: [[0, 0, 0.3, 0]]\ntransport:\n  type: zenoh\n")
    d = dump_config(load_config(p))
    assert d["scene"]["waypoints"] == [[0.0, 0.0, 0.3, 0.0]] and d["transport"]["type"] == "zenoh"
    p.write_text("scene:\n  type: live\n  waypoints: [[0, .nan, 0.3, 0]]\n")
    with pytest.raises(ConfigError, match="scene.waypoints"):
        load_config(p)
