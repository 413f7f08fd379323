"""A run's Rerun recording: the episodes themselves in 3-D, next to the uncertainty.

The dashboard draws curves and 2-D heatmaps; the recording shows what the agent
did: every recorded episode's gripper (and object) path, the candidate goals
coloured by the critic's sigma, the chosen goal, the steps in contact with the
obstacle, and the uncertainty grid as an image and as a field over its plane.

Entity paths (timelines ``episode`` and ``env_steps``; evaluation episodes also
``eval_episode`` = epoch * eval_episodes + index within the epoch):

==============================  ==========================================================
``world/obstacle``              ``Boxes3D``, static (obstacle tasks)
``world/train/gripper``         ``LineStrips3D``: the gripper's path, one strip per episode
``world/train/object``          ``LineStrips3D``: the object's path (push, slide, pick_and_place)
``world/train/initial_pos``     ``Points3D``: the gripper at reset
``world/train/candidates``      ``Points3D``: the N candidate goals, colour = sigma
``world/train/goal``            ``Points3D``: the chosen goal
``world/train/contacts``        ``Points3D``: the gripper at each step in contact with the obstacle
``world/eval/...``              ``gripper``, ``object``, ``goal``, ``contacts`` of test episodes
``world/uncertainty``           ``Points3D``: the grid over its plane, height and colour = sigma
``uncertainty/sigma``           ``Image`` of the grid in viridis (+y up)
``metrics/<name>``              ``Scalars``: the episode and evaluation records' numbers
==============================  ==========================================================

A run's recording grows one segment file per checkpoint interval; at each
checkpoint the segment is closed and appended to ``recording.rrd`` with the
installed rerun-sdk's own ``rerun rrd route``, so ``recording.rrd`` always covers
exactly the episodes before the last checkpoint, and a resumed run continues it.
``rrd route`` copies the messages without decoding their payloads and writes one
stream with its own footer (the index Rerun's readers seek by); ``rrd merge``, used
before, decoded the whole recording at every checkpoint, so a long run spent more
and more of each checkpoint on it (docs/benchmarks_recording_growth.md).
"""

from __future__ import annotations

import shutil
import subprocess
from datetime import timedelta
from pathlib import Path

import numpy as np
import rerun as rr

from worker.contract.config import TrainConfig
from worker.contract.grids import decode_grid_values
from worker.contract.records import Record
from worker.core.collector import EvalTrace, GoalTrace, positions
from worker.core.replay import Episode

RECORDING = "recording.rrd"
SEGMENTS = "recording-segments"
SCALARS = ("success", "return", "collisions", "critic_loss", "actor_loss", "q_mean", "sigma_mean")
EVAL_SCALARS = ("test_success", "safe_success", "test_return")
BLUE = (40, 90, 230)
RED = (220, 40, 40)
ORANGE = (250, 150, 20)
GREY = (90, 90, 90)
#: Anchors of the viridis colour map, low to high.
VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], np.float64
)
#: Metres of height per unit of (normalised) sigma in the grid's 3-D field.
FIELD_HEIGHT = 0.1
#: Chunks are cut at each checkpoint (the stream's flush) or at 2 MiB, never on Rerun's
#: 200 ms timer, which is meant for live viewing: a run logs a few rows a second, so the timer
#: cut chunks of about two rows and a Push recording was about five times larger
#: (docs/benchmarks_recording_growth.md). Nothing is lost: a resumed run drops what came
#: after its checkpoint anyway.
BATCHER = rr.ChunkBatcherConfig(flush_tick=timedelta(days=1))


def _unit(values: np.ndarray) -> np.ndarray:
    """``values`` scaled to [0, 1] over their finite range; non-finite ones to 0."""
    v = np.asarray(values, np.float64)
    finite = np.isfinite(v)
    if not finite.any():
        return np.zeros_like(v)
    lo, hi = v[finite].min(), v[finite].max()
    return np.where(finite, (v - lo) / (hi - lo if hi > lo else 1.0), 0.0)


def colours(values: np.ndarray) -> np.ndarray:
    """Viridis RGB for ``values`` scaled to their own range (uint8, [n, 3])."""
    x = _unit(values).ravel() * (len(VIRIDIS) - 1)
    i = np.minimum(x.astype(int), len(VIRIDIS) - 2)
    f = (x - i)[:, None]
    return ((1 - f) * VIRIDIS[i] + f * VIRIDIS[i + 1]).round().astype(np.uint8)


def _rrd(*args: str) -> str:
    """``rerun rrd ...`` with the binary that ships with rerun-sdk; its standard output."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun")
    return subprocess.run(
        [str(binary), "rrd", *args],
        check=True,
        capture_output=True,
        text=True,
        env={"RERUN_ANALYTICS": "0"},
    ).stdout


def append(segment: Path, dest: Path) -> None:
    """``dest`` followed by ``segment``, as one stream (a new file, then renamed: the upload
    spool hard-links each version, so ``dest`` is never changed in place)."""
    tmp = dest.with_suffix(".rrd.tmp")
    if dest.exists():
        _rrd("route", str(dest), str(segment), "-o", str(tmp))
    else:
        shutil.copyfile(segment, tmp)
    tmp.replace(dest)


def adopt(path: Path, recording_id: str) -> None:
    """Rewrite ``path`` in place as recording ``recording_id`` (``rrd route``: the payloads are
    not decoded). A run continued from another run's checkpoint resumes that run's recording,
    and its own segments must merge into the same recording."""
    tmp = path.with_suffix(".rrd.tmp")
    _rrd("route", "--recording-id", recording_id, str(path), "-o", str(tmp))
    tmp.replace(path)


class Recorder:
    """Writes ``out/recording.rrd`` for one run; see the module docstring.

    ``resume_episode`` continues the recording that ``out/recording.rrd`` already
    holds (written at the checkpoint the run resumes from); segments recorded after
    that checkpoint by an interrupted process are dropped, so each episode appears once.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        out: Path,
        name: str,
        resume_episode: int = 0,
        batcher: rr.ChunkBatcherConfig = BATCHER,
    ) -> None:
        self.cfg = cfg
        self.record = cfg.record
        self.path = out / RECORDING
        self.segments = out / SEGMENTS
        shutil.rmtree(self.segments, ignore_errors=True)
        self.segments.mkdir(parents=True)
        if resume_episode == 0:
            self.path.unlink(missing_ok=True)
        elif self.path.exists():
            adopt(self.path, name)
        self.recording_id = name
        # One stream per run, its file sink moved to each new segment: Python streams are
        # never freed (rerun-io/rerun#2116), so a stream per segment leaked two threads per
        # checkpoint in a long-lived worker.
        self.stream: rr.RecordingStream | None = rr.RecordingStream(
            "ugarl", recording_id=name, batcher_config=batcher
        )
        self._open(resume_episode, static=not self.path.exists())

    # --- segments ---------------------------------------------------------------
    def _open(self, first_episode: int, static: bool = False) -> None:
        """Point the stream's file sink at a new segment (the previous one is closed)."""
        assert self.stream is not None
        self.segment = self.segments / f"{first_episode:09d}.rrd"
        self.stream.save(str(self.segment))
        if static and self.cfg.has_obstacle:
            lo, hi = _obstacle_box(self.cfg)
            self.stream.log(
                "world/obstacle",
                rr.Boxes3D(centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2], colors=[GREY]),
                static=True,
            )

    def checkpoint(self, episode: int) -> Path:
        """Close the segment, append it to ``recording.rrd``, open the next one."""
        assert self.stream is not None
        self.stream.flush()
        done = self.segment
        self._open(episode)  # closes the sink of `done` before it is read
        append(done, self.path)
        done.unlink()
        return self.path

    def close(self) -> None:
        """Stop recording; what came after the last checkpoint is discarded."""
        if self.stream is not None:
            self.stream.disconnect()
            self.stream = None
        shutil.rmtree(self.segments, ignore_errors=True)

    # --- what is recorded ----------------------------------------------------------
    def _time(self, episode: int, env_steps: int | None = None) -> rr.RecordingStream:
        s = self.stream
        assert s is not None
        s.set_time("episode", sequence=episode)
        if env_steps is not None:
            s.set_time("env_steps", sequence=env_steps)
        return s

    def training_episode(self, row: Record, ep: Episode, goals: GoalTrace | None) -> None:
        s = self._time(row["episode"], row["env_steps"])
        for key in SCALARS:
            if row.get(key) is not None:
                s.log(f"metrics/{key}", rr.Scalars(float(row[key])))
        if self.record != "all":
            return
        self._paths(s, "world/train", positions(self.cfg.task, ep.obs), ep.collision, row["goal"])
        s.log(
            "world/train/initial_pos", rr.Points3D([row["initial_pos"]], colors=[BLUE], radii=0.01)
        )
        if goals is not None:
            s.log(
                "world/train/candidates",
                rr.Points3D(goals.candidates, colors=colours(goals.sigma), radii=0.004),
            )

    def evaluation(self, row: Record) -> None:
        s = self._time(row["episode"], row["env_steps"])
        for key in EVAL_SCALARS:
            if row.get(key) is not None:
                s.log(f"metrics/{key}", rr.Scalars(float(row[key])))

    def evaluation_episode(self, trace: EvalTrace) -> None:
        s = self._time(trace.episode, trace.env_steps)
        s.set_time("eval_episode", sequence=trace.epoch * self.cfg.eval_episodes + trace.index)
        self._paths(s, "world/eval", trace.positions, trace.collision, trace.goal)
        s.reset_time()

    def grid(self, grid: Record) -> None:
        if self.record != "all":
            return
        # A grid is scored at its episode's reset: it keeps the env_steps of the episode before.
        s = self._time(grid["episode"])
        rows, cols = grid["shape"]
        sigma = decode_grid_values(grid["values_b64"], (rows, cols)).astype(np.float64)
        # Rows run along +y; an image's rows run downwards, so flip for a map view.
        rgb = colours(np.flipud(sigma).ravel()).reshape(rows, cols, 3)
        s.log("uncertainty/sigma", rr.Image(rgb))
        x0, x1, y0, y1 = grid["extent"]
        gx, gy = np.meshgrid(np.linspace(x0, x1, cols), np.linspace(y0, y1, rows))
        z = grid["height"] + FIELD_HEIGHT * _unit(sigma)
        field = np.stack([gx.ravel(), gy.ravel(), z.ravel()], axis=1)
        s.log("world/uncertainty", rr.Points3D(field, colors=colours(sigma.ravel()), radii=0.003))

    def _paths(
        self,
        s: rr.RecordingStream,
        root: str,
        pos: np.ndarray,
        collision: np.ndarray,
        goal: np.ndarray | list[float],
    ) -> None:
        gripper = pos[:, :3]
        s.log(f"{root}/gripper", rr.LineStrips3D([gripper], colors=[BLUE]))
        if pos.shape[1] >= 6:
            s.log(f"{root}/object", rr.LineStrips3D([pos[:, 3:6]], colors=[ORANGE]))
        s.log(f"{root}/goal", rr.Points3D([goal], colors=[RED], radii=0.012))
        # collision[t] is the contact during step t, which ends at position t + 1.
        s.log(f"{root}/contacts", rr.Points3D(gripper[1:][collision], colors=[ORANGE], radii=0.01))


def _obstacle_box(cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    centre = np.asarray(cfg.obstacle_pos, np.float64)
    half = np.asarray(cfg.obstacle_size, np.float64)
    return centre - half, centre + half
