"""The simulator as a robot on the wire: a simulated scene behind a Zenoh session, speaking the
ROS 2 messages a real robot's stack speaks through zenoh-bridge-ros2dds.

It stands where the robot and its bridge stand (by default a Zenoh *router* listening on
``tcp/127.0.0.1:7447``, as ``deploy/zenoh-bridge.json5`` configures the bridge), so a mapper runs
unchanged against it: ``scene: live``, ``transport: zenoh``, ``robot.executor: transport``.

Per message it receives:

* base goal (``geometry_msgs/PoseStamped``, world frame): the mobile base is put there (the
  simulated navigation is instant); before the first one the base is at the config's first
  mission waypoint;
* joint goal (``trajectory_msgs/JointTrajectory``, first point): the arm goes there, the camera
  pose is ``T_world_base @ T_base_arm @ FK(q) @ T_flange_cam`` (:class:`~octosplat.robot.model.ArmModel`),
  the scene is observed there, and exactly one frame is published: colour (``rgb8``), depth
  (``32FC1`` metres), camera info, the camera pose (``PoseStamped`` and ``/tf``) and, when
  segmenting, labels (``mono8``) and confidence (``32FC1``) from the config's segmenter run on
  the simulator's ground truth, which itself never goes on the wire. A goal outside the joint
  limits or naming other joints is refused: no frame. The goals numbered in ``ignore_goals``
  are ignored (no frame, as if the arm never got there): a fault for rehearsing the mapper's
  goal timeout;
* status (``std_msgs/String`` JSON) with ``"state": "done"``: the mission is over (ends
  :meth:`SimRobot.serve` when ``exit_on_done``).

Keys follow the bridge's mapping (:func:`~octosplat.transport.zenoh_transport.topic_key`) and the
topic names of the config's ``transport:`` section when it is a zenoh one (else the defaults).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
"""Where the simulated robot listens by default: the bridge's loopback endpoint."""


class SimRobot:
    """A simulated scene and arm answering joint goals over Zenoh with one frame each.

    Args:
        config: a validated pipeline config whose scene is simulated (it observes at any pose);
            its ``camera``, ``robot``, ``segmenter``, ``mission`` and (zenoh) ``transport`` topics
            are used.
        listen: endpoints to listen on (default: ``[DEFAULT_LISTEN]`` unless ``connect`` is given).
        connect: endpoints to connect to (a router or bridge elsewhere).
        mode: the Zenoh session mode (``router`` like the bridge, or ``peer`` / ``client``).
        segment: publish labels and confidence from the config's segmenter.
        registry: the plugin registry (default: the installed plugins).
        ignore_goals: 1-based numbers of the joint goals received to ignore (no frame).

    Raises:
        ValidationError: naming ``scene.type`` when the config's scene cannot be observed at an
            arbitrary pose (``live``).
        PluginError: when the session cannot be opened (the port is taken, ...).
    """

    def __init__(
        self,
        config: Any,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
        mode: str = "router",
        segment: bool = True,
        registry: Any = None,
        ignore_goals: Sequence[int] = (),
    ) -> None:
        from octosplat.pipeline.build import resolve_device
        from octosplat.plugins import get_registry
        from octosplat.robot.model import ArmModel
        from octosplat.transport.zenoh_transport import ZenohTransport, open_session

        registry = registry or get_registry()
        self.config = config
        if config.scene.type == "live":
            raise ValidationError(
                "scene.type", "live", "a simulated scene (greenhouse, lab, ...): sim-robot renders it"
            )
        tcfg = config.transport if config.transport.type == "zenoh" else ZenohTransport.Config()
        self.topics = tcfg.topics
        self.namespace = tcfg.namespace
        self.transport_config = tcfg
        self.intrinsics = config.camera.intrinsics()
        context = BuildContext(
            pipeline=config,
            intrinsics=self.intrinsics,
            seed=config.mission.seed,
            device=resolve_device(config.mission.device),
            registry=registry,
        )
        self.scene = registry.build("scene", config.scene, context)
        context.scene = self.scene
        self.arm = ArmModel(config.robot)
        context.arm = self.arm
        self.segmenter = registry.build("segmenter", config.segmenter, context) if segment else None
        waypoints = self.scene.base_waypoints()
        first = (config.mission.waypoints or [0])[0]
        self.T_world_base = np.asarray(waypoints[first], dtype=np.float64)
        if listen is None and connect is None:
            listen = [DEFAULT_LISTEN]
        self.listen, self.connect, self.mode = list(listen or []), list(connect or []), mode
        self.goals = 0
        self.refused = 0
        self.received = 0
        self.ignored = 0
        self.ignore_goals = {int(n) for n in ignore_goals}
        bad = sorted(n for n in self.ignore_goals if n < 1)
        if bad:
            raise ValidationError("ignore_goals", bad, "goal numbers >= 1 (the first goal is 1)")
        self.done = False
        self._last_stamp = 0
        self._events: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self._closed = False
        # the pipeline's Zenoh TLS and password settings secure the robot's side of the link too
        tls, auth = getattr(config.transport, "tls", None), getattr(config.transport, "auth", None)
        self.session = open_session(mode, self.connect, self.listen, tls=tls, auth=auth)
        try:
            self._declare()
        except BaseException:
            self.session.close()
            raise

    # -- wiring ------------------------------------------------------------------------------------
    def key(self, topic: str) -> str:
        """The Zenoh key of a ROS topic (the bridge's mapping, with the namespace)."""
        from octosplat.transport.zenoh_transport import topic_key

        return topic_key(self.namespace, topic)

    def _declare(self) -> None:
        import zenoh

        from octosplat.transport.assembly import ROLES

        t, cfg = self.topics, self.transport_config
        self._subscribers = []
        inbound = {
            "joint_goal": cfg.joint_goal_topic,
            "base_goal": cfg.base_goal_topic,
            "status": cfg.status_topic,
        }
        for kind, topic in inbound.items():
            if topic:
                self._subscribers.append(
                    self.session.declare_subscriber(self.key(topic), self._handler(kind))
                )
        outbound = [getattr(t, role) for role in ROLES] + [t.tf]
        self._publishers = {
            topic: self.session.declare_publisher(
                self.key(topic), congestion_control=zenoh.CongestionControl.BLOCK
            )
            for topic in outbound
            if topic
        }

    def _handler(self, kind: str):
        def on_sample(sample: Any) -> None:  # a Zenoh thread: hand over, no Zenoh calls here
            self._events.put((kind, sample.payload.to_bytes()))

        return on_sample

    # -- serving -----------------------------------------------------------------------------------
    def serve(
        self,
        stop: threading.Event | None = None,
        max_goals: int | None = None,
        exit_on_done: bool = True,
        idle_timeout: float | None = None,
    ) -> int:
        """Answer goals until ``stop`` is set, ``max_goals`` frames were published, the mapper
        reports ``done`` (with ``exit_on_done``) or nothing arrived for ``idle_timeout`` seconds.

        Returns:
            The number of frames published (one per reached goal).
        """
        stop = stop or threading.Event()
        last = time.monotonic()
        while not stop.is_set():
            if max_goals is not None and self.goals >= max_goals:
                break
            if exit_on_done and self.done:
                break
            try:
                kind, raw = self._events.get(timeout=0.1)
            except queue.Empty:
                if idle_timeout is not None and time.monotonic() - last > idle_timeout:
                    log.info("no goal for %.1f s: stopping", idle_timeout)
                    break
                continue
            last = time.monotonic()
            self.handle(kind, raw)
        return self.goals

    def handle(self, kind: str, raw: bytes) -> None:
        """Act on one received message (``joint_goal``, ``base_goal`` or ``status``)."""
        from octosplat.transport.assembly import decode_base_goal, decode_joint_goal
        from octosplat.transport.products import decode_string

        try:
            if kind == "base_goal":
                from octosplat.core.types import check_rigid

                self.T_world_base = check_rigid(decode_base_goal(raw), "base_goal")
                log.info("base at %s", self.T_world_base[:3, 3].round(4).tolist())
            elif kind == "status":
                state = json.loads(decode_string(raw)).get("state")
                self.done = self.done or state == "done"
            else:
                names, q = decode_joint_goal(raw)
                self.received += 1
                if self.received in self.ignore_goals:
                    self.ignored += 1
                    log.warning("joint goal %d ignored (ignore_goals): no frame", self.received)
                    return
                self.reach(names, q)
        except (ValidationError, ValueError, KeyError, AttributeError) as e:
            self.refused += 1
            log.warning("%s refused: %s", kind, e)
        except Exception as e:  # noqa: BLE001 - a corrupt message must not end the robot
            self.refused += 1
            log.warning("%s refused: %s: %s", kind, type(e).__name__, e)

    def _ordered(self, names: list[str], q: np.ndarray) -> np.ndarray:
        arm_names = list(self.arm.joint_names)
        if sorted(names) != sorted(arm_names) or len(q) != len(names):
            raise ValidationError("joint_goal.joint_names", names, f"the arm's joints {arm_names}")
        by_name = dict(zip(names, q))
        out = np.array([by_name[n] for n in arm_names], dtype=np.float64)
        if not np.all(np.isfinite(out)):
            raise ValidationError("joint_goal.positions", out.tolist(), "finite radians")
        if not bool(self.arm.within_limits(out)[0]):
            raise ValidationError(
                "joint_goal.positions", out.round(4).tolist(), "joint angles within the URDF limits"
            )
        return out

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """[4, 4] ``T_world_cam`` of joints ``q`` [6] with the base at its current pose."""
        return self.arm.camera_pose_world(q, self.T_world_base)[0]

    def reach(self, names: list[str], q: np.ndarray) -> None:
        """Move the arm to ``q`` (radians, in the order of ``names``), observe and publish."""
        q = self._ordered(names, np.asarray(q, dtype=np.float64))
        T = self.camera_pose(q)
        frame = self.scene.observe(self.intrinsics, T)
        if self.segmenter is not None:
            seg = self.segmenter.segment(frame)
            frame = frame.with_segmentation(seg.labels, seg.confidence)
        self.publish(frame)
        self.goals += 1
        log.info(
            "goal %d: frame %d published from %s", self.goals, frame.frame_id, T[:3, 3].round(3).tolist()
        )

    def publish(self, frame: Any) -> int:
        """Publish ``frame`` (without its ground truth) under one fresh stamp; returns the stamp (ns)."""
        from octosplat.io.ros_messages import TF_MESSAGE, frame_messages, transform_stamped_msg, typestore
        from octosplat.transport.products import cdr

        # a fresh stamp per frame, far enough from the last that two frames never merge
        tol = int(self.transport_config.sync_tolerance * 1e9)
        stamp = max(time.time_ns(), self._last_stamp + 2 * tol + 1_000_000)
        self._last_stamp = stamp
        t = self.topics
        messages = [
            (topic, msg) for topic, msg in frame_messages(frame, t, stamp) if topic in self._publishers
        ]
        if t.tf in self._publishers:
            tf = transform_stamped_msg(frame.T_world_cam, stamp, t.world_frame, t.camera_frame)
            messages.append((t.tf, typestore().types[TF_MESSAGE](transforms=[tf])))
        for topic, msg in messages:
            self._publishers[topic].put(cdr(msg))
        return stamp

    def close(self) -> None:
        """Undeclare everything and close the session, releasing its ports (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self.session.close()

    def __enter__(self) -> SimRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
