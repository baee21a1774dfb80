"""The robot's joint-goal executor: command the arm through a Transport, wait for the frame there.

It sends a viewpoint's joint configuration as a goal (after the viewpoint's mobile-base pose, when
that changed and the transport takes base goals) and returns the first frame that arrives
afterwards from a camera pose matching the viewpoint (the arm has arrived), or None after a
timeout. It does not plan motions: the arm's own controller (MoveIt, the xArm driver) does.

Faults:

* a goal the robot never reaches (no frame at the goal within ``timeout_s``, the robot still
  there): the viewpoint fails (logged, counted in :attr:`TransportExecutor.timeouts` and by the
  loop as a failed motion) and the mission goes on with the next viewpoint;
* the robot gone (a transport with ``robot_connected()``, e.g. Zenoh: nothing subscribes to the
  joint goals any more, the robot or its bridge stopped): the executor logs that it waits, and
  when the robot is back within ``robot_timeout_s`` it sends the base and joint goal again and
  goes on (a restarted robot's stamps are taken afresh). After ``robot_timeout_s`` it raises
  :class:`RobotLostError`: the run stops with that one-line message and a non-zero exit status,
  and ``octosplat run --resume`` continues it from the checkpoint written after its last
  viewpoint.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import PluginError
from octosplat.core.interfaces import BuildContext, Executor, PluginConfig, Transport
from octosplat.core.types import Frame, Viewpoint

log = logging.getLogger(__name__)

LITE6_JOINT_NAMES = ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"]
POLL_S = 0.1
"""Seconds between checks of the robot's link while waiting."""
GONE_S = 1.0
"""The robot counts as gone once its link is down this long (a link that blinks while it comes
up does not make the goal go out twice)."""


class RobotLostError(PluginError):
    """The robot did not come back within ``robot_timeout_s``; the run can be resumed."""


class _FrameReader:
    """Reads a transport's frame stream on a daemon thread and keeps the newest frames."""

    def __init__(self, frames: Iterator[Frame], keep: int) -> None:
        self._frames = frames
        self._buffer: deque[tuple[int, Frame]] = deque(maxlen=keep)
        self._cond = threading.Condition()
        self._count = 0
        self.closed = False
        self._thread = threading.Thread(target=self._run, name="octosplat-frame-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self._frames:
                with self._cond:
                    self._count += 1
                    self._buffer.append((self._count, frame))
                    self._cond.notify_all()
        except Exception as e:  # a broken stream ends the reader, never the run
            log.warning("frame stream ended with %s: %s", type(e).__name__, e)
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    @property
    def count(self) -> int:
        """Number of frames received so far."""
        with self._cond:
            return self._count

    def next_after(self, seen: int, deadline: float) -> tuple[int, Frame] | None:
        """The oldest kept frame numbered above ``seen``, waiting until ``deadline`` (monotonic)."""
        with self._cond:
            while True:
                for number, frame in self._buffer:
                    if number > seen:
                        return number, frame
                remaining = deadline - time.monotonic()
                if self.closed or remaining <= 0:
                    return None
                self._cond.wait(remaining)


class TransportExecutor(Executor):
    """Moves the real arm: joint goal out through the transport, next matching frame back in.

    The transport comes from the ``transport`` argument or ``context.transport`` (the one the
    pipeline built).
    """

    name: ClassVar[str] = "transport"

    class Config(PluginConfig):
        type: Literal["transport"] = "transport"
        joint_names: list[str] = Field(
            LITE6_JOINT_NAMES,
            min_length=6,
            max_length=6,
            description="Arm joint names the goal is sent with.",
        )
        timeout_s: float = Field(
            30.0, gt=0, description="Seconds to wait for a frame at the goal before giving up."
        )
        position_tolerance: float = Field(
            0.03, gt=0, description="A frame counts as taken at the goal within this camera distance, metres."
        )
        angle_tolerance_deg: float = Field(
            5.0, gt=0, description="... and within this angle between the optical axes, degrees."
        )
        check_pose: bool = Field(
            True, description="Wait for a frame at the goal pose (off: the first frame after the goal)."
        )
        buffer: int = Field(4, ge=1, description="Newest frames kept while waiting.")
        robot_timeout_s: float = Field(
            60.0,
            gt=0,
            description="Seconds to wait for a robot that went away (nothing subscribes to the joint "
            "goals: robot or bridge stopped) to come back; the goal is sent again when it does. "
            "Beyond this the run stops with an error, resumable from its last checkpoint.",
        )

    def __init__(
        self, config: PluginConfig, context: BuildContext | None = None, transport: Transport | None = None
    ) -> None:
        super().__init__(config, context)
        self.transport = transport if transport is not None else self.context.transport
        if self.transport is None:
            raise PluginError(
                "the 'transport' executor needs a transport (transport argument or BuildContext.transport)"
            )
        self._reader: _FrameReader | None = None
        self._base_sent: np.ndarray | None = None
        self.failures = 0
        self.goals = 0
        self.timeouts = 0
        self.robot_losses = 0

    def _at_goal(self, frame: Frame, goal: Viewpoint) -> bool:
        cfg = self.config
        if not cfg.check_pose:
            return True
        T, G = frame.T_world_cam, np.asarray(goal.T_world_cam)
        dist = float(np.linalg.norm(T[:3, 3] - G[:3, 3]))
        cos = float(np.clip(T[:3, 2] @ G[:3, 2], -1.0, 1.0))
        return dist <= cfg.position_tolerance and np.degrees(np.arccos(cos)) <= cfg.angle_tolerance_deg

    def _send_base(self, viewpoint: Viewpoint) -> None:
        """Send the viewpoint's base pose when it changed and the transport takes base goals (the
        base's navigation drives there; a simulated robot puts its base there)."""
        send = getattr(self.transport, "send_base_goal", None)
        if send is None or viewpoint.T_world_base is None:
            return
        T = np.asarray(viewpoint.T_world_base, dtype=np.float64)
        if self._base_sent is None or not np.array_equal(T, self._base_sent):
            send(T)
            self._base_sent = T.copy()

    def _robot_connected(self) -> bool:
        connected = getattr(self.transport, "robot_connected", None)
        return True if connected is None else bool(connected())

    def _await_robot(self) -> None:
        """Return at once when the robot is there; else wait up to ``robot_timeout_s`` for it.

        Raises:
            RobotLostError: when it is not back in time.
        """
        if self._robot_connected():
            return
        cfg = self.config
        self.robot_losses += 1
        log.warning(
            "waiting for the robot: nothing subscribes to the joint goals (up to %.1f s, "
            "robot.executor.robot_timeout_s)",
            cfg.robot_timeout_s,
        )
        t0 = time.monotonic()
        next_note = t0 + 10.0
        while not self._robot_connected():
            now = time.monotonic()
            if now - t0 >= cfg.robot_timeout_s:
                raise RobotLostError(self._lost_message())
            if now >= next_note:
                log.warning("still waiting for the robot (%.0f of %.0f s)", now - t0, cfg.robot_timeout_s)
                next_note = now + 10.0
            time.sleep(POLL_S)
        log.warning("robot back after %.1f s: sending the goal again", time.monotonic() - t0)
        self._base_sent = None  # a restarted robot's base is wherever it starts
        reset = getattr(getattr(self.transport, "assembler", None), "reset_order", None)
        if reset is not None:
            reset()  # a restarted robot's clock may start over

    def _lost_message(self) -> str:
        cfg = self.config
        text = (
            f"robot lost: nothing subscribed to the joint goals for {cfg.robot_timeout_s:g} s "
            "(robot.executor.robot_timeout_s)"
        )
        pipeline, out_dir = self.context.pipeline, self.context.out_dir
        if out_dir is None:
            return text
        if pipeline is not None and not pipeline.output.checkpoint:
            return f"{text}; no checkpoint (output.checkpoint is off): start the run again"
        return f"{text}; continue from the last checkpoint with: octosplat run --resume {out_dir}"

    def _send(self, viewpoint: Viewpoint, joints: np.ndarray) -> bool:
        """Send the base (when changed) and joint goal; False when the transport refuses it."""
        try:
            self._send_base(viewpoint)
            publish_status = getattr(self.transport, "publish_status", None)
            if publish_status is not None:
                publish_status({"state": "moving", "goal": self.goals, "kind": viewpoint.kind})
            self.transport.send_joint_goal(joints, self.config.joint_names)
        except Exception as e:  # a refused goal is a failed motion, not a crash
            if not self._robot_connected():
                raise _Gone() from e
            log.warning("goal refused by the transport: %s", e)
            self.failures += 1
            return False
        self.goals += 1
        return True

    def _wait_at_goal(self, seen: int, viewpoint: Viewpoint) -> Frame | None:
        """The first frame numbered above ``seen`` taken at the goal, or None after ``timeout_s``.

        Raises:
            _Gone: when the robot goes away while the arm is on its way.
        """
        reader = self._reader
        if reader is None:
            return None
        deadline = time.monotonic() + self.config.timeout_s
        down_since: float | None = None
        while True:
            got = reader.next_after(seen, min(deadline, time.monotonic() + POLL_S))
            if got is not None:
                seen, frame = got
                if self._at_goal(frame, viewpoint):
                    return frame
                continue
            if reader.closed:
                return None
            now = time.monotonic()
            if self._robot_connected():
                down_since = None
            elif down_since is None:
                down_since = now
            elif now - down_since >= GONE_S:
                raise _Gone()
            if now >= deadline:
                return None

    def execute(self, viewpoint: Viewpoint) -> Frame | None:
        """Send ``viewpoint.joints`` and return the first later frame taken at the viewpoint.

        Returns None (and counts a failure) when the viewpoint has no valid joints, the
        transport refuses the goal, or no frame at the goal arrives within ``timeout_s``.

        Raises:
            RobotLostError: when the robot went away and is not back within ``robot_timeout_s``.
        """
        joints = None if viewpoint.joints is None else np.asarray(viewpoint.joints, dtype=np.float64)
        if joints is None or joints.shape != (6,) or not np.all(np.isfinite(joints)):
            log.warning("viewpoint without a valid joint configuration (%r); not executed", viewpoint.joints)
            self.failures += 1
            return None
        if self._reader is None:
            self._reader = _FrameReader(iter(self.transport.frames()), self.config.buffer)
        while True:  # once per sending of the goal: again after the robot came back
            self._await_robot()
            seen = self._reader.count
            try:
                if not self._send(viewpoint, joints):
                    return None
                frame = self._wait_at_goal(seen, viewpoint)
            except _Gone:
                log.warning("robot gone before goal %d was reached", self.goals)
                continue
            if frame is not None:
                return frame
            self.failures += 1
            self.timeouts += 1
            log.warning(
                "viewpoint skipped: no frame at goal %d within %.1f s (robot.executor.timeout_s); "
                "%d goal(s) timed out so far",
                self.goals,
                self.config.timeout_s,
                self.timeouts,
            )
            return None


class _Gone(Exception):
    """The robot went away while a goal was being sent or reached."""
