"""The newest-wins frame buffer shared by every transport."""

import threading

import numpy as np

from octosplat.core.types import CameraIntrinsics, Frame
from octosplat.transport.frame_queue import FrameQueue
from octosplat.transport.inprocess import InProcessTransport


def _frame(i: int) -> Frame:
    return Frame(
        rgb=np.zeros((4, 6, 3), np.uint8),
        depth=np.full((4, 6), 0.5, np.float32),
        intrinsics=CameraIntrinsics(6, 4, 5.0, 5.0, 3.0, 2.0),
        T_world_cam=np.eye(4),
        timestamp=float(i),
        frame_id=i,
    )


def test_full_queue_drops_the_oldest_and_counts_it() -> None:
    q = FrameQueue(2)
    assert [q.put(_frame(i)) for i in range(5)] == [0, 0, 1, 1, 1]
    assert q.dropped == 3
    q.close()
    assert [f.frame_id for f in q.frames()] == [3, 4]


def test_get_times_out_with_none_and_close_ends_the_stream() -> None:
    q = FrameQueue(4)
    assert q.get(0.01) is None
    q.put(_frame(7))
    assert q.get(0.01).frame_id == 7
    threading.Timer(0.05, q.close).start()
    assert list(q.frames()) == []  # blocks until closed, then ends


def test_inprocess_transport_reports_frames_it_dropped() -> None:
    t = InProcessTransport(InProcessTransport.Config(max_frames=3))
    for i in range(5):
        t.put_frame(_frame(i))
    t.close()
    assert t.dropped == 2
    assert [f.frame_id for f in t.frames()] == [2, 3, 4]
