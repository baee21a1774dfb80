"""The in-process transport: frames and joint goals pass through thread-safe queues.

Used when everything runs in one process (simulation, replay, tests): whoever produces frames
calls :meth:`InProcessTransport.put_frame`; joint goals land in :attr:`InProcessTransport.goals`
and are handed to an optional callback.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from octosplat.core.errors import ValidationError
from octosplat.core.interfaces import BuildContext, PluginConfig, Transport
from octosplat.core.types import Frame
from octosplat.transport.frame_queue import FrameQueue


class InProcessTransport(Transport):
    """A transport over in-memory queues."""

    name: ClassVar[str] = "inprocess"

    class Config(PluginConfig):
        """In-process transport."""

        type: Literal["inprocess"] = "inprocess"
        max_frames: int = Field(8, ge=1, description="Frames buffered before the oldest is dropped.")

    def __init__(self, config: Config | None = None, context: BuildContext | None = None) -> None:
        super().__init__(config or self.Config(), context)
        self._frames = FrameQueue(self.config.max_frames)
        self.goals: list[tuple[np.ndarray, list[str]]] = []
        self.on_goal: Callable[[np.ndarray, list[str]], None] | None = None

    def put_frame(self, frame: Frame) -> None:
        """Deliver a frame to :meth:`frames` (drops the oldest beyond ``max_frames``)."""
        self._frames.put(frame)

    @property
    def dropped(self) -> int:
        """Frames dropped because the consumer fell ``max_frames`` behind."""
        return self._frames.dropped

    def frames(self) -> Iterator[Frame]:
        """Frames as they are put, until :meth:`close`."""
        return self._frames.frames()

    def send_joint_goal(self, joints: np.ndarray, names: Sequence[str]) -> None:
        """Record a joint goal [n] in radians and pass it to ``on_goal``."""
        q = np.asarray(joints, dtype=np.float64).reshape(-1)
        if len(q) != len(names):
            raise ValidationError(
                "joint_goal", f"{len(q)} values for {len(names)} names", "one value per joint"
            )
        if not np.all(np.isfinite(q)):
            raise ValidationError("joint_goal", q.tolist(), "finite joint positions")
        self.goals.append((q, list(names)))
        if self.on_goal is not None:
            self.on_goal(q, list(names))

    def close(self) -> None:
        """End the frame stream."""
        self._frames.close()
