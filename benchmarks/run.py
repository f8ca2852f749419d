"""``python -m benchmarks.run [quick=true]`` — every benchmark in one go, and the summary.

Runs each benchmark of this folder as its own process (so each gets a fresh allocator and the
huge-page re-exec), writing its JSON under ``out`` (default ``benchmarks/results``), then
``summary.json`` with the headline figures and the settings they were measured at, and prints a
table.  ``quick=true`` runs each benchmark's smoke size (minutes; numbers not meaningful).

Benchmarks: machine (matmul GFLOP/s, memory GB/s), peers (navix, xminigrid), env (gtajax's step,
gymnasium vector env, NumPy reference), render (cached/direct frames/s), train (PPO end to end).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import RESULTS, machine, table, write_json
from gtajax.cli import UserError, fail, parse_kv

DEFAULTS = {"quick": False, "out": str(RESULTS), "only": ""}
ORDER = ("machine", "peers", "env", "render", "train")


def _command(name: str, quick: bool, out: Path) -> list[str]:
    py = [sys.executable, "-m", f"benchmarks.bench_{name}"]
    q = ["--quick"] if quick else []
    if name in ("machine", "peers"):
        return py + q + ["--out", str(out)]
    return py + q + ["--out", str(out / f"{name}.json")]


def _load(out: Path, name: str):
    p = out / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def summarize(out: Path) -> dict:
    env, peers, train, mach = (_load(out, n) for n in ("env", "peers", "train", "machine"))
    s: dict = {}
    if env:
        sp = env.get("speedup_vs_reference", {})
        s["env_steps_per_s"] = sp.get("best_jax_steps_per_s")
        s["env_batch"] = sp.get("best_jax_batch")
        s["speedup_vs_numpy"] = sp.get("ratio")
        s["env_settings"] = {k: env.get(k) for k in ("resolution", "feedback", "uncertainty_map", "auto_reset",
                                                     "num_kitchens")}
    if peers:
        rows = [r for r in peers["rows"] if r.get("steps_per_s")]
        best = {}
        for r in rows:
            best[r["peer"]] = max(best.get(r["peer"], 0.0), r["steps_per_s"])
        s["peer_steps_per_s"] = best
        if s.get("env_steps_per_s") and best:
            s["gtajax_over_peer"] = {k: s["env_steps_per_s"] / v for k, v in best.items()}
    if train and train.get("results"):
        r = max(train["results"], key=lambda x: x.get("sps", 0))
        s["train_steps_per_s"] = r.get("sps")
        s["minutes_per_10M"] = 1e7 / r["sps"] / 60 if r.get("sps") else None
        s["train_settings"] = {k: r.get(k) for k in ("curriculum", "resolution", "num_envs", "num_steps",
                                                      "num_minibatches", "update_epochs", "devices")}
    if mach:
        s["machine_matmul_gflops"] = mach.get("matmul_gflops")
        s["machine_memory_gb_per_s"] = mach.get("memory_gb_per_s")
    return s


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(x in ("-h", "--help") for x in argv):
        print(__doc__)
        return 0
    try:
        a = parse_kv(argv, DEFAULTS)
        names = ORDER if not a["only"] else tuple(x for x in a["only"].split(","))
        bad = [n for n in names if n not in ORDER]
        if bad:
            raise UserError(f"unknown benchmark {bad[0]!r}; allowed: {', '.join(ORDER)}")
    except UserError as e:
        fail(str(e))
    out = Path(a["out"])
    out.mkdir(parents=True, exist_ok=True)
    timings = []
    for n in names:
        t0 = time.perf_counter()
        r = subprocess.run(_command(n, a["quick"], out))
        timings.append({"benchmark": n, "seconds": time.perf_counter() - t0, "exit": r.returncode})
    summary = {"quick": a["quick"], "figures": summarize(out), "timings": timings, "machine": machine()}
    write_json("summary.json", summary, out)
    print(table(timings, ["benchmark", "seconds", "exit"]))
    print(json.dumps(summary["figures"], indent=1, default=float))
    return 0 if all(t["exit"] == 0 for t in timings) else 1


if __name__ == "__main__":
    sys.exit(main())
