"""experiments.curves: the marks' episode-weighted means, and bad input (no JAX needed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import curves

REPO = Path(__file__).resolve().parents[1]


def _rows(n=10, steps=1000):
    return [{"env_steps": (i + 1) * steps, "sr": i / 100, "episodes": i + 1, "mean_length": 5.0 + i,
             "entropy": 2.0 - i / 10} for i in range(n)]


def test_at_mark_is_episode_weighted_over_the_window():
    rows = _rows()
    p = curves.at_mark(rows, 5500, window=2)  # updates 4 and 5 (steps 4000, 5000), episodes 4 and 5
    assert p["env_steps"] == 5000
    assert p["sr"] == pytest.approx((0.03 * 4 + 0.04 * 5) / 9)
    assert p["mean_length"] == pytest.approx((8.0 * 4 + 9.0 * 5) / 9)
    assert p["entropy"] == pytest.approx((1.7 + 1.6) / 2)
    assert curves.at_mark(rows, 20_000, window=2) is None  # past the run's end
    md = curves.table([("r", rows)], [5000, 20_000], 1)
    assert "| r | 0.040 / 9.0 / 1.60 |  |" in md


def test_cli_writes_markdown_and_rejects_bad_input(tmp_path):
    f = tmp_path / "run" / "metrics.jsonl"
    f.parent.mkdir()
    f.write_text("".join(json.dumps(r) + "\n" for r in _rows()))
    out = tmp_path / "c.md"
    r = subprocess.run([sys.executable, "-m", "experiments.curves", f"runs=mine={f.parent}", "marks=5000",
                        f"out={out}"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "| mine |" in out.read_text() and "python -m experiments.curves" in out.read_text()
    for args, word in ((["runs=/nonexistent"], "/nonexistent"), ([], "runs="), ([f"runs={f}", "marks=x"], "marks"),
                       ([f"runs={f}", "window=0"], "window")):
        r = subprocess.run([sys.executable, "-m", "experiments.curves", *args], cwd=REPO, capture_output=True,
                           text=True)
        lines = r.stderr.strip().splitlines()
        assert r.returncode != 0 and len(lines) == 1 and word in lines[0] and "Traceback" not in r.stderr, r.stderr
