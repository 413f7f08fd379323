"""A Rerun recording of a run (``ugarl train --rerun run.rrd``).

The dashboard shows curves and 2-D heatmaps; Rerun adds the 3-D view: every
episode's initial gripper position (blue) and chosen goal (red) in world
coordinates, the obstacle box, the uncertainty grid as an image on the episode
timeline, and the scalar metrics. Open the file with ``rerun run.rrd``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from worker.contract.grids import decode_grid_values
from worker.contract.records import Record
from worker.core.reporting import Reporter

BLUE = [40, 90, 230]
RED = [220, 40, 40]
SCALARS = ("success", "return", "collisions", "critic_loss", "actor_loss", "q_mean", "sigma_mean")


class RerunReporter:
    """Forwards to ``inner`` and records everything to an ``.rrd`` file."""

    def __init__(
        self,
        inner: Reporter,
        path: Path,
        name: str,
        obstacle: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
    ) -> None:
        """``obstacle`` is (centre, half-extents) in world coordinates, if the task has one."""
        self.inner = inner
        self.stream = rr.RecordingStream("ugarl", recording_id=name)
        self.stream.save(str(path))
        if obstacle is not None:
            self.stream.log(
                "world/obstacle",
                rr.Boxes3D(centers=[obstacle[0]], half_sizes=[obstacle[1]]),
                static=True,
            )
        self.goals: list[list[float]] = []
        self.starts: list[list[float]] = []

    def episode(self, row: Record) -> None:
        self.inner.episode(row)
        s = self.stream
        s.set_time("episode", sequence=row["episode"])
        s.set_time("env_steps", sequence=row["env_steps"])
        for key in SCALARS:
            if row.get(key) is not None:
                s.log(f"metrics/{key}", rr.Scalars(float(row[key])))
        self.starts.append(row["initial_pos"])
        self.goals.append(row["goal"])
        s.log("world/initial_pos", rr.Points3D(self.starts, colors=BLUE, radii=0.004))
        s.log("world/goals", rr.Points3D(self.goals, colors=RED, radii=0.004))

    def evaluation(self, row: Record) -> None:
        self.inner.evaluation(row)
        self.stream.set_time("episode", sequence=row["episode"])
        self.stream.log("metrics/test_success", rr.Scalars(row["test_success"]))
        if row.get("safe_success") is not None:
            self.stream.log("metrics/safe_success", rr.Scalars(row["safe_success"]))

    def grid(self, grid: Record) -> None:
        self.inner.grid(grid)
        values = decode_grid_values(grid["values_b64"], tuple(grid["shape"]))
        self.stream.set_time("episode", sequence=grid["episode"])
        # Rows run along +y; an image's rows run downwards, so flip for a map view.
        self.stream.log("uncertainty/sigma", rr.Image(np.flipud(values)))

    def checkpoint(self, path: Path, episode: int) -> None:
        self.inner.checkpoint(path, episode)

    def should_stop(self) -> bool:
        return self.inner.should_stop()

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
