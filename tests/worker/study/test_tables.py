"""Table I's benchmark quotes: rendered from the JSON the benches write, not scraped Markdown."""

from __future__ import annotations

import json
import re
from pathlib import Path

from worker.study import tables

DATA = {
    "command": "python bench/bench_train.py --reps 2",
    "reference_precision": "float32",
    "wall": [
        {"critic": "nn", "learner_precision": "float32", "median_s": 40.0, "runs_s": [39.0, 41.0]},
        {"critic": "ensemble", "learner_precision": "float32", "median_s": 100.0,
         "runs_s": [100.0, 100.04]},
        {"critic": "nn", "learner_precision": "bfloat16", "median_s": 32.0, "runs_s": [32.0]},
        {"critic": "ensemble", "learner_precision": "bfloat16", "median_s": 64.0,
         "runs_s": [64.0]},
    ],
}  # fmt: skip
CRITICS = {
    "command": "bench/bench_critics.py --threads 1",
    "critics": ["ensemble", "nn"],
    "labels": {"ensemble": "Deep Ensemble", "nn": "NN"},
    "rows": {"train": "Training step", "score": "Candidate scoring", "score_shared": "Shared"},
    "base": {"score_shared": "score"},
    "threads": {
        "1": {
            "wall_ms": {
                "train": {"ensemble": 14.0, "nn": 3.5},
                "score": {"ensemble": 12.0, "nn": 3.0},
                "score_shared": {"ensemble": 6.0},
            }
        }
    },
}


def test_the_wall_table_divides_by_nn_of_the_same_and_of_the_reference_precision() -> None:
    lines = tables.wall_table(DATA).splitlines()
    assert lines[0].endswith("| ratio to nn float32 |")
    assert lines[3] == "| ensemble | float32 | 100.0 | 100.0, 100.0 | 2.50x | 2.50x |"
    assert lines[5] == "| ensemble | bfloat16 | 64.0 | 64.0 | 2.00x | 1.60x |"


def test_the_critics_table_takes_a_rows_base_and_leaves_empty_cells_empty() -> None:
    cells = CRITICS["threads"]["1"]["wall_ms"]
    lines = tables.critics_table(cells, CRITICS).splitlines()
    assert lines[0] == "| | Deep Ensemble | NN |"
    assert lines[2] == "| Training step | 14.00 ms (4.0x) | 3.50 ms (1.0x) |"
    assert lines[4] == "| Shared | 6.00 ms (2.0x) | – |"  # relative to NN's scoring cell
    only = tables.critics_table(cells, CRITICS, ("score",)).splitlines()
    assert only[2:] == ["| Candidate scoring | 12.00 ms (4.0x) | 3.00 ms (1.0x) |"]


def test_bench_md_reads_the_json_and_says_when_there_is_none(tmp_path: Path) -> None:
    train, critics = tmp_path / "train.json", tmp_path / "critics.json"
    assert "hold no measurements" in tables.bench_md(train, critics)[0]
    train.write_text(json.dumps(DATA))
    critics.write_text(json.dumps(CRITICS))
    md = "\n".join(tables.bench_md(train, critics))
    assert "(command `python bench/bench_train.py --reps 2`)" in md
    assert "| ensemble | float32 | 100.0 |" in md
    assert "| Candidate scoring | 12.00 ms (4.0x) |" in md
    assert "| Training step |" in md  # a row Table I quotes
    # An edited Markdown document changes nothing: the report reads no Markdown.
    assert not any(p.suffix == ".md" for p in tmp_path.iterdir())


def test_the_committed_data_says_what_the_benchmark_documents_say() -> None:
    """Every number of the committed JSON stands in its Markdown table (the benches write
    both from the same data)."""
    train = json.loads(tables.TRAIN_BENCH.read_text())
    doc = tables.TRAIN_BENCH.with_suffix(".md").read_text()
    for r in train["wall"]:
        runs = ", ".join(f"{t:.1f}" for t in r["runs_s"])
        row = f"| {r['critic']} | {r['learner_precision']} | {r['median_s']:.1f} | {runs} |"
        assert row in doc, row
    critics = json.loads(tables.CRITICS_BENCH.read_text())
    doc = tables.CRITICS_BENCH.with_suffix(".md").read_text()
    for n, measured in critics["threads"].items():
        heading = f"## torch.set_num_threads({n}): wall-clock"
        section = doc[doc.index(heading) :]
        for row, cells in measured["wall_ms"].items():
            label = critics["rows"][row]
            line = next(ln for ln in section.splitlines() if ln.startswith(f"| {label} |"))
            printed = [float(x) for x in re.findall(r"([\d.]+) ms", line)]
            assert printed == [cells[c] for c in critics["critics"] if c in cells], line
    assert tables.bench_md()[0].startswith("From `docs/benchmarks_train.json`")
