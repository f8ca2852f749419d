"""``python -m benchmarks.run``: the summary reads every benchmark's JSON; a quick run of the cheap
ones writes valid JSON (no timing assertions)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from benchmarks.run import summarize


def test_summary_from_benchmark_json(tmp_path):
    (tmp_path / "env.json").write_text(json.dumps({"resolution": 32, "feedback": "segmentation",
                                                   "speedup_vs_reference": {"best_jax_steps_per_s": 1000.0,
                                                                            "best_jax_batch": 64, "ratio": 10.0}}))
    (tmp_path / "peers.json").write_text(json.dumps({"rows": [{"peer": "p", "batch": 64, "steps_per_s": 500.0},
                                                              {"peer": "p", "batch": 256, "steps_per_s": 2000.0}]}))
    (tmp_path / "train.json").write_text(json.dumps({"results": [{"sps": 5000.0, "num_envs": 8},
                                                                 {"sps": 10000.0, "num_envs": 16}]}))
    s = summarize(tmp_path)
    assert s["env_steps_per_s"] == 1000.0 and s["speedup_vs_numpy"] == 10.0
    assert s["peer_steps_per_s"] == {"p": 2000.0} and s["gtajax_over_peer"] == {"p": 0.5}
    assert s["train_steps_per_s"] == 10000.0 and s["train_settings"]["num_envs"] == 16
    assert abs(s["minutes_per_10M"] - 1e7 / 1e4 / 60) < 1e-9


def test_quick_run_of_cheap_benchmarks(tmp_path):
    env = dict(os.environ, GTAJAX_NO_REEXEC="1")
    r = subprocess.run([sys.executable, "-m", "benchmarks.run", "quick=true", "only=machine,peers", f"out={tmp_path}"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["quick"] is True and [t["benchmark"] for t in summary["timings"]] == ["machine", "peers"]
    assert json.loads((tmp_path / "machine.json").read_text())["matmul_gflops"] > 0
