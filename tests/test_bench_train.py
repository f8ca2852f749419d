"""Smoke test of benchmarks/bench_train.py: the quick mode (16 envs, 16 px, 2 devices) runs and
writes valid JSON with the limit's figures (no timing assertions: the machine is shared).

One subprocess (~2 minutes on 2 busy cores: it compiles the update, the rollout, the learn step,
the env-only rollout and the policy step once each)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("rollout", "learn", "env", "policy_forward", "total")


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_bench_train_quick_writes_the_limit(tmp_path):
    out = tmp_path / "train.json"
    env = dict(os.environ, GTAJAX_NO_REEXEC="1")  # no re-exec; devices= still applies
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_train.py"), "quick=true", "devices=2",
                        f"out={out}"], env=env, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "train" and doc["quick"] is True and len(doc["devices"]) == 2
    assert isinstance(doc["num_minibatches_default"], int) and doc["num_minibatches_default"] > 0
    assert _positive(doc["ceiling"]["matmul_gflops"]) and _positive(doc["ceiling"]["memory_gb_per_s"])
    (res,) = doc["results"]
    assert res["devices"] == 2 and res["num_minibatches"] == 2 and _positive(res["sps"])
    ca = res["cost_analysis"]
    assert ca["loop_aware"] and not ca["errors"] and ca["unknown_trip_counts"] == 0, ca
    for key in ("flops_per_step", "bytes_per_step"):
        assert set(res[key]) == set(PARTS) and all(_positive(res[key][k]) for k in PARTS), res[key]
    f = res["flops_per_step"]
    # the update is the rollout then the learn step; the rollout holds the env and the policy
    assert math.isclose(f["total"], f["rollout"] + f["learn"], rel_tol=0.05)
    assert f["rollout"] > f["env"] and f["rollout"] > f["policy_forward"]
    # the stored observation: packed uint32 pixels + target, teacher, previous action, and the
    # frozen encoder's features (float32, a grid of resolution/4 squared, 32 channels)
    assert res["obs_bytes_per_step"] == res["resolution"] ** 2 * 4 + 4 + 1 + 4 + (res["resolution"] // 4) ** 2 * 32 * 4
    c = res["ceiling"]
    for k in ("matmul_gflops", "memory_gb_per_s", "train_gflops_achieved", "train_flop_fraction",
              "train_gb_per_s_achieved", "train_bytes_fraction"):
        assert _positive(c[k]), (k, c)
    assert math.isclose(c["train_flop_fraction"], c["train_gflops_achieved"] / c["matmul_gflops"])
    assert "GFLOP/s" in r.stdout and "minibatches per epoch: 2" in r.stdout
