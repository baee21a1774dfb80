"""A terminal progress bar for runs: waypoint, viewpoint, Gaussian count and phase times."""

from __future__ import annotations

from typing import Any


class ProgressBar:
    """Shows ``waypoint i/n  viewpoint j/m  gaussians k`` on stderr (rich)."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(
            TextColumn("[bold]{task.fields[scene]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self._task: Any = None

    def start(self, mapper: Any) -> None:
        """Begin with the mission's size and what is already done (after a resume)."""
        scene = mapper.config.scene
        label = f"{scene.type}" + (f" row {scene.row}" if hasattr(scene, "row") else "")
        self._progress.start()
        self._task = self._progress.add_task(
            "run", total=mapper.total_viewpoints, completed=mapper.state.viewpoints, scene=label, status=""
        )

    def update(self, mapper: Any, timing: Any) -> None:
        """After each viewpoint."""
        s = mapper.state
        status = (
            f"waypoint {s.waypoint_cursor + 1}/{len(mapper.waypoints)}  viewpoint {s.successes}"
            f"/{mapper.config.mission.viewpoints_per_waypoint}  gaussians {timing.num_gaussians:,}"
            f"  {timing.total:.1f} s/vp"
        )
        self._progress.update(self._task, completed=s.viewpoints, status=status)

    def stop(self) -> None:
        """End the display."""
        self._progress.stop()
