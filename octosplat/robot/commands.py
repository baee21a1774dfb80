"""The ``octosplat sim-robot`` command line, without importing the simulator (torch, open3d).

The parser is built when the CLI starts; :mod:`octosplat.robot.sim_robot` is imported only when
the command runs.
"""

from __future__ import annotations

import argparse
import signal
import threading
from typing import Any


def run_sim_robot(args: argparse.Namespace) -> int:
    """Serve a simulated scene as a robot over Zenoh until done, told to stop, or signalled."""
    from octosplat.config import load_config
    from octosplat.robot.sim_robot import SimRobot

    config = load_config(args.config, args.set)
    if args.namespace is not None:
        if config.transport.type != "zenoh":
            from octosplat.transport.zenoh_transport import ZenohTransport

            config.transport = ZenohTransport.Config()
        config.transport.namespace = args.namespace
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with SimRobot(
            config,
            listen=args.listen,
            connect=args.connect,
            mode=args.mode,
            segment=args.segment,
            ignore_goals=args.ignore_goal,
        ) as robot:
            where = ", ".join([f"listen {e}" for e in robot.listen] + [f"connect {e}" for e in robot.connect])
            print(
                f"sim-robot ready: {config.scene.type} scene, zenoh {robot.mode} ({where}), "
                f"joint goals on {robot.key(robot.transport_config.joint_goal_topic)!r}",
                flush=True,
            )
            served = robot.serve(
                stop, max_goals=args.max_goals, exit_on_done=args.exit_on_done, idle_timeout=args.idle_timeout
            )
            if args.linger > 0:  # let the last frames and any product traffic through the router
                stop.wait(args.linger)
        ignored = f", {robot.ignored} goal(s) ignored" if robot.ignored else ""
        print(
            f"sim-robot: {served} frame(s) published, {robot.refused} message(s) refused{ignored}", flush=True
        )
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0


def add_commands(subparsers: Any) -> None:
    """Add ``octosplat sim-robot``."""
    p = subparsers.add_parser(
        "sim-robot",
        help="serve a simulated scene as a robot over Zenoh (joint goals in, camera frames out)",
        description="Act like a ROS 2 robot behind zenoh-bridge-ros2dds: subscribe to joint and base "
        "goals, render the config's simulated scene at the arm's camera pose, publish one frame "
        "(colour, depth, camera info, pose, /tf, and labels and confidence from the config's "
        "segmenter) per reached goal. Pair it with `octosplat run` on a config with scene: live, "
        "transport: zenoh and robot.executor: transport (configs/smoke_wire.yaml).",
    )
    p.add_argument("config", help="pipeline YAML with a simulated scene (configs/smoke.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="Override a value.")
    ends = p.add_mutually_exclusive_group()
    ends.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="listen here (default tcp/127.0.0.1:7447)"
    )
    ends.add_argument("--connect", action="append", metavar="ENDPOINT", help="connect to a router here")
    p.add_argument(
        "--mode", choices=("router", "peer", "client"), default="router", help="Zenoh mode (default router)"
    )
    p.add_argument("--namespace", help="key prefix, as the bridge's namespace (default: the config's)")
    p.add_argument(
        "--segment",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="publish labels and confidence from the config's segmenter (default on)",
    )
    p.add_argument("--max-goals", type=int, default=None, help="exit after this many frames")
    p.add_argument(
        "--ignore-goal",
        type=int,
        action="append",
        default=[],
        metavar="N",
        help="ignore the N-th joint goal (1 = the first; repeatable): no frame, as if the arm never "
        "got there, to rehearse the mapper's goal timeout",
    )
    p.add_argument(
        "--exit-on-done",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="exit when the mapper's status says done (default on)",
    )
    p.add_argument(
        "--idle-timeout", type=float, default=None, help="exit after this many seconds without a goal"
    )
    p.add_argument(
        "--linger", type=float, default=0.5, help="seconds to keep the session open before exiting (0.5)"
    )
    p.set_defaults(func=run_sim_robot)
