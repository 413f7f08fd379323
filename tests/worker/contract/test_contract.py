"""The small contract modules: grid codec, JSON-safe numbers, statuses, run names."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from worker.contract import grids, naming, numbers, statuses


@pytest.mark.slow
def test_contract_is_torch_free() -> None:
    code = (
        "import sys, worker, worker.contract\n"
        "from worker.contract import config, grids, naming, numbers, ranges, records, statuses\n"
        "heavy = sorted(m for m in ('torch', 'gymnasium', 'mujoco') if m in sys.modules)\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_grid_codec_round_trip_is_bit_exact() -> None:
    values = np.random.default_rng(0).normal(size=(3, 5)).astype(np.float32)
    values[1, 2] = np.nan
    text = grids.encode_grid_values(values)
    back = grids.decode_grid_values(text, (3, 5))
    assert back.dtype == np.dtype("<f4") and back.shape == (3, 5)
    assert back.tobytes() == values.astype("<f4").tobytes()
    assert grids.encode_grid_bytes(grids.decode_grid_bytes(text, [3, 5])) == text


def test_grid_codec_layout_is_little_endian_row_major() -> None:
    text = grids.encode_grid_values([[1.0, 2.0], [3.0, 4.0]])
    raw = grids.decode_grid_bytes(text, (2, 2))
    assert raw == struct.pack("<4f", 1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize(
    ("data", "message"),
    [("AAA*", "not valid base64"), ("AAAA", "3 bytes, expected 2x2 float32 = 16")],
)
def test_grid_codec_errors(data: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        grids.decode_grid_bytes(data, (2, 2))


def test_encode_grid_record() -> None:
    rec = grids.encode_grid({"episode": np.int64(3), "values": np.ones((2, 2)), "goal": None})
    assert rec["shape"] == [2, 2] and rec["episode"] == 3 and isinstance(rec["episode"], int)
    assert grids.decode_grid_values(rec["values_b64"], rec["shape"]).tolist() == [[1, 1], [1, 1]]
    assert grids.encode_grid(rec) == rec  # already encoded: unchanged
    json.dumps(rec, allow_nan=False)


def test_jsonable_scrubs_and_copies() -> None:
    arr = np.array([1.0, np.nan, np.inf], dtype=np.float32)
    row = {"a": arr, "b": (np.float64(-np.inf), 2), 3: [np.bool_(True)], "p": Path("x")}
    out = numbers.jsonable(row)
    assert out == {"a": [1.0, None, None], "b": [None, 2], "3": [True], "p": "x"}
    arr[0] = 7.0
    assert out["a"][0] == 1.0  # a copy
    json.dumps(out, allow_nan=False)
    assert numbers.finite_or_none(math.nan) is None and numbers.finite_or_none(1.5) == 1.5
    assert numbers.finite_or_none(None) is None


def test_statuses() -> None:
    assert statuses.RUN_STATUSES == ("queued", "running", "succeeded", "failed", "cancelled")
    assert set(statuses.RUN_STATUSES) == statuses.FINISHED_STATUSES | statuses.ACTIVE_STATUSES
    assert not statuses.FINISHED_STATUSES & statuses.ACTIVE_STATUSES
    assert statuses.RETRYABLE_STATUSES < statuses.FINISHED_STATUSES


def test_run_name_and_folder() -> None:
    cfg = {"task": "reach_2d", "critic": "mc_dropout", "seed": 0}
    assert naming.run_name(cfg) == "reach_2d/mc_dropout/s0"
    point = {"critic": "mc_dropout", "dropout": 0.1, "seed": 0}
    assert naming.run_name(cfg, point) == "reach_2d/mc_dropout/dropout=0.1/s0"
    assert naming.run_name(cfg, point, "abl") == "abl/critic=mc_dropout/dropout=0.1/s0"
    assert naming.folder_name("reach_2d/mc_dropout/dropout=0.1/s0") == (
        "reach_2d-mc_dropout-dropout=0.1-s0"
    )
    odd = naming.folder_name("x/obstacle_pos=[1.3, 0.9]/s1")
    assert odd == "x-obstacle_pos=_1.3__0.9_-s1" and "/" not in odd
    assert naming.folder_name("..") == "run"


def test_a_continued_run_is_named_by_its_new_budget() -> None:
    assert naming.continued_name("push/nn/s0", 0, 1_000_000) == "push/nn/steps=1000000/s0"
    assert naming.continued_name("reach/mc/steps=300/s2", 2, 600) == "reach/mc/steps=600/s2"
    assert naming.continued_name("my label", 0, 600) == "my label/steps=600"
