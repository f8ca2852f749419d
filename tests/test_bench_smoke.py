"""Smoke test of benchmarks/bench_render.py: the quick mode runs and writes valid JSON.

No timing assertions (the machine is shared); only the structure and sanity of the numbers.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_render.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_render", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses (the key=value spec) look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_bench_render_quick_writes_valid_json(tmp_path, capsys):
    bench = _load_bench()
    out = tmp_path / "render.json"
    assert bench.main(["quick=true", f"out={out}"]) == 0
    result = json.loads(out.read_text())
    assert result["benchmark"] == "render" and result["quick"] is True
    assert result["objects"] == 7
    paths = {(r["path"], r["resolution"], r["batch"]) for r in result["throughput"]}
    cfg = bench.QUICK
    for res in cfg["resolutions"]:
        for b in cfg["batches"]:
            assert ("cached", res, b) in paths
        for b in cfg["direct_batches"][res]:
            assert ("direct", res, b) in paths
    assert {r["variant"] for r in result["ablations"]} == set(cfg["ablation_variants"])
    for r in result["throughput"] + result["ablations"]:
        assert math.isfinite(r["fps_median"]) and r["fps_median"] > 0
        assert r["fps_best"] >= r["fps_median"] * (1 - 1e-9)
    for r in result["one_off"]:
        assert r["build_seconds"] > 0 and r["cache_mb"] > 0 and r["poses"] == 16 * r["cells"]
    assert result["peak_rss_mb"] > 0
    assert "frames/s" in capsys.readouterr().out
