"""The collector process: same results as inline, and it never outlives its parent."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from worker.contract.config import TrainConfig
from worker.core.ddpg import Policy
from worker.core.pipeline import CollectorDied, InlineCollector, ProcessCollector

ROOT = Path(__file__).resolve().parents[3]
CFG = TrainConfig(task="reach_2d", critic="mc_dropout", hidden=32, layers=2, n_candidates=16,
                  grid_size=4, eval_every=2, eval_episodes=1)  # fmt: skip


@pytest.mark.slow
def test_process_and_inline_collectors_agree() -> None:
    inline, proc = InlineCollector(CFG), ProcessCollector(CFG)
    try:
        policy = Policy(CFG, inline.collector.dims).export_state()
        for episodes in (0, 2):
            inline.submit(policy, episodes, 50 * episodes)
            proc.submit(policy, episodes, 50 * episodes)
            a, b = inline.result(), proc.result()
            assert [r for _, r in a.episodes] == [r for _, r in b.episodes]
            assert a.evaluations == b.evaluations and len(a.evaluations) == 1
            assert [g["values_b64"] for g in a.grids] == [g["values_b64"] for g in b.grids]
        assert str(inline.state_dict()) == str(proc.state_dict())
    finally:
        inline.close()
        proc.close()


def test_child_errors_surface_with_their_message() -> None:
    proc = ProcessCollector(CFG)
    try:
        proc.submit({"actor": {}, "critic": {}}, 0, 0)  # not a policy: load fails in the child
        with pytest.raises(CollectorDied, match=r"^RuntimeError: Error\(s\) in loading state_dict"):
            proc.result()
    finally:
        proc.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie has exited; only its parent (here: init) has not reaped it yet.
    status = Path(f"/proc/{pid}/status").read_text()
    return "State:\tZ" not in status


@pytest.mark.slow
def test_collector_dies_with_a_sigkilled_parent() -> None:
    script = (
        "from worker.core.pipeline import ProcessCollector\n"
        "from worker.contract.config import TrainConfig\n"
        "import time\n"
        "p = ProcessCollector(TrainConfig(task='reach_2d', hidden=32))\n"
        "print(p._proc.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    assert alive(child)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(child)
