"""Smoke test of benchmarks/bench_env.py: the quick mode runs and writes valid JSON.

No timing assertions (the machine is shared); only the structure and sanity of the numbers.
"""

from __future__ import annotations

import importlib.util
import json
import math
import statistics
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_env.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses (the key=value spec) look their module up there
    spec.loader.exec_module(mod)
    return mod


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_bench_env_quick_writes_valid_json(tmp_path, capsys):
    bench = _load_bench()
    out = tmp_path / "env.json"
    assert bench.main(["quick=true", f"out={out}"]) == 0
    r = json.loads(out.read_text())
    cfg = bench.QUICK
    assert r["benchmark"] == "env" and r["quick"] is True
    assert r["feedback"] == "segmentation" and r["uncertainty_map"] is True and r["auto_reset"] is True
    assert r["resolution"] == cfg["resolution"] and r["num_kitchens"] == len(cfg["kitchens"])
    assert [row["batch"] for row in r["jax"]] == list(cfg["batches"])
    for row in r["jax"] + r["map_off"] + r["hires"]:
        assert _positive(row["steps_per_s_median"]) and row["steps_per_s_best"] >= row["steps_per_s_median"] * (1 - 1e-9)
        assert row["scan_steps"] >= 1
    assert {row["variant"] for row in r["map_off"]} == set(cfg["map_off_variants"])
    assert {row["variant"] for row in r["map_off"]} <= {"phi_update_off", "map_off"}
    for row in r["map_off"]:
        assert math.isfinite(row["map_share_of_step"]) and row["map_share_of_step"] < 1
        assert row["rounds"] == cfg["map_off_rounds"] == len(row["map_share_rounds"])
        assert math.isclose(row["map_share_of_step"], statistics.median(row["map_share_rounds"]))
    assert [(row["resolution"], row["batch"]) for row in r["hires"]] == [tuple(h) for h in cfg["hires"]]
    for row in r["gym"]:  # measured, or skipped with a reason when the adapter is absent
        assert "skipped" in row or _positive(row["steps_per_s_median"])
    assert _positive(r["reference"]["steps_per_s"]) and r["reference"]["steps"] > 0
    sp = r["speedup_vs_reference"]
    assert _positive(sp["ratio"]) and math.isclose(sp["ratio"], sp["best_jax_steps_per_s"] / sp["reference_steps_per_s"])
    assert r["peak_rss_mb"] > 0 and r["bank_build_s"] > 0
    lim = r["limits"]  # the cost against the machine's ceilings, at the largest batch (quick)
    assert lim["batch"] == max(cfg["batches"]) and lim["loop_aware"] is True
    for k in ("flops_per_step", "bytes_per_step", "matmul_gflops", "memory_gb_per_s", "flop_fraction",
              "elementwise_gflops", "elementwise_fraction"):
        assert _positive(lim[k]), k
    assert math.isclose(lim["elementwise_fraction"], lim["gflops_achieved"] / lim["elementwise_gflops"])
    assert math.isclose(lim["flops_per_pixel"], lim["flops_per_step"] / cfg["resolution"] ** 2)
    # the culled pass's work: between none and all seven objects per frame, and below XLA's count
    assert 0 <= lim["objects_composed_per_frame"] <= 7
    assert lim["flops_per_step"] <= lim["flops_per_step_all_objects"]
    # the stored observation: packed uint32 pixels + target (int32), teacher (bool), previous action (int32)
    assert r["obs_bytes_per_step"] == cfg["resolution"] ** 2 * 4 + 4 + 1 + 4
    printed = capsys.readouterr().out
    assert "steps/s" in printed and "speed-up" in printed


def test_map_share_alternates_and_pairs_the_rounds():
    """The map's share comes from calls made in turn (on, off, on, off, ...), each round's pair
    compared: a host that slows down midway slows both alike, and the share stays put."""
    bench = _load_bench()
    order, clock = [], iter([1.0, 0.8, 2.0, 1.6, 4.0, 3.2])  # the host halves its speed each round

    def fake(name):
        def call(r):
            order.append((name, r))
            return next(clock), 1
        return call

    out = bench.time_alternated({"on": fake("on"), "off": fake("off")}, 3)
    assert order == [("on", 0), ("off", 0), ("on", 1), ("off", 1), ("on", 2), ("off", 2)]
    assert out["on"] == ([1.0, 2.0, 4.0], [1, 1, 1]) and out["off"][0] == [0.8, 1.6, 3.2]
    shares = bench.round_shares(out["on"][0], out["off"][0])
    assert all(math.isclose(x, 0.2) for x in shares) and math.isclose(statistics.median(shares), 0.2)
