"""Start-up of the main command and of ``gymnasium.make`` (issue 25, "the first minute").

``python -m gtajax.train curriculum=semi25`` (the defaults: 256 envs, 32 px, the ten both-seen
kitchens) runs as a user runs it, twice in a row:

- ``cold``: empty compile and bank caches (fresh folders via ``GTAJAX_COMPILE_CACHE`` and
  ``GTAJAX_BANK_CACHE``): every kitchen built, the update compiled;
- ``warm``: the same command again with the caches the cold run filled.

Each run is timed from the launch to its first stdout line, to "the kitchens ready", to "the
update compiled" and to the first finished update (the ``update 1/`` line of ``quiet=true``),
then stopped. ``gym_make`` runs ``gymnasium.make("gtajax/ObjectNav-v0")`` and one ``reset`` in a
fresh process, twice (its first call compiles its own reset and step; the second finds them in
the compile cache), after the training runs warmed the bank cache: the seconds of ``make`` +
``reset`` inside the process, and of the whole process.

    python benchmarks/bench_startup.py               # the defaults (about 3 min here)
    python benchmarks/bench_startup.py quick=true    # 16 px, 8 envs, one kitchen (smoke test)

JSON -> ``benchmarks/results/startup.json``. The issue's targets: warm ≤ 15 s and cold ≤ 45 s to
the first update, ``gymnasium.make`` ≤ 5 s warm.
"""
from __future__ import annotations

import dataclasses
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: `benchmarks.*` must import
    sys.path.insert(0, str(ROOT))

from benchmarks.common import machine, table, write_json  # noqa: E402
from gtajax.cli import option, run_cli  # noqa: E402

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "startup.json"
QUICK_TRAIN = ["num_envs=8", "num_steps=8", "num_minibatches=2", "resolution=16", "kitchens=[kitchen_06]"]
QUICK_GYM = {"kitchens": ("kitchen_06",), "resolution": 16}
MILESTONES = (("first_line", lambda ln: True),
              ("kitchens_ready", lambda ln: ln.startswith("kitchens: ") and " ready in " in ln),
              ("compiled", lambda ln: ln.startswith("compiling the update: ")),
              ("first_update", lambda ln: ln.startswith("update 1/")))
GYM_SCRIPT = r'''
import json, sys, time
t0 = time.perf_counter()
import gymnasium, gtajax  # noqa: F401 - registers gtajax/ObjectNav-v0
t1 = time.perf_counter()
env = gymnasium.make("gtajax/ObjectNav-v0", **json.loads(sys.argv[1]))
t2 = time.perf_counter()
env.reset(seed=0)
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "make_s": t2 - t1, "reset_s": t3 - t2, "make_reset_s": t3 - t1}))
'''


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "a 16 px, 8-env, one-kitchen configuration")
    curriculum: str = option("semi25", "the training command's curriculum")
    timeout: float = option(900.0, "seconds a run may take to its first update")
    out: str = option(str(DEFAULT_OUT), "JSON output path")


def _env(caches: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1",
               GTAJAX_COMPILE_CACHE=str(caches / "xla"), GTAJAX_BANK_CACHE=str(caches / "banks"))
    for k in ("GTAJAX_NO_REEXEC", "GLIBC_TUNABLES"):  # as a user's shell has it: the command re-execs
        env.pop(k, None)
    return env


def start_train(args: list[str], env: dict):
    """``python -m gtajax.train *args`` started in the background: ``(process, lines)``, where
    ``lines`` receives ``(arrival time, stdout line)`` as each line comes and ``(time, None)`` at
    the end (also the start-up tests' launcher)."""
    p = subprocess.Popen([sys.executable, "-m", "gtajax.train", *args], cwd=ROOT, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    lines: queue.Queue = queue.Queue()

    def pump():
        for line in p.stdout:
            lines.put((time.perf_counter(), line.rstrip("\n")))
        lines.put((time.perf_counter(), None))

    threading.Thread(target=pump, daemon=True).start()
    return p, lines


def missing_milestones(lines) -> list[str]:
    """The milestones not found, in order, in ``lines`` (stdout lines of a training run)."""
    todo = list(MILESTONES)
    for line in lines:
        while todo and todo[0][1](line):
            todo.pop(0)
    return [name for name, _ in todo]


def time_train(args: list[str], caches: Path, timeout: float) -> dict:
    """Seconds from launch to each milestone line of one ``python -m gtajax.train`` run, which
    is then stopped (its first update is all that is timed)."""
    t0 = time.perf_counter()
    p, lines = start_train(args, _env(caches))
    got: dict = {}
    todo = list(MILESTONES)
    try:
        while todo and time.perf_counter() - t0 < timeout:
            try:
                t, line = lines.get(timeout=1.0)
            except queue.Empty:
                continue
            if line is None:
                break
            while todo and todo[0][1](line):
                got[todo.pop(0)[0]] = round(t - t0, 2)
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=60)
    if todo:
        raise SystemExit(f"bench_startup: the run never reached {todo[0][0]!r} "
                         f"(exit {p.returncode}): {p.stderr.read()[-2000:]}")
    return got


def time_gym(kwargs: dict, caches: Path) -> dict:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", GYM_SCRIPT, json.dumps(kwargs)], cwd=ROOT, env=_env(caches),
                       capture_output=True, text=True, timeout=900)
    if r.returncode:
        raise SystemExit(f"bench_startup: gymnasium.make failed: {r.stderr[-2000:]}")
    d = {k: round(v, 2) for k, v in json.loads(r.stdout.strip().splitlines()[-1]).items()}
    d["process_s"] = round(time.perf_counter() - t0, 2)
    return d


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(a: Options) -> int:
    # the machine's state (it drifts up to 2x within minutes here): its matmul and stream rates now
    from benchmarks.bench_machine import measure

    ceiling = measure(n=512, mem_mb=32, repeats=2) if a.quick else measure(n=2048, mem_mb=512, repeats=3)
    rows, gym_rows = [], []
    with tempfile.TemporaryDirectory(prefix="gtajax-startup-") as tmp:
        caches = Path(tmp) / "caches"
        extra = QUICK_TRAIN if a.quick else []
        for label in ("cold", "warm"):
            args = [f"curriculum={a.curriculum}", f"out={Path(tmp) / label}", "quiet=true", *extra]
            # two updates' worth (the run is stopped after the first)
            n_envs, n_steps = (8, 8) if a.quick else (512, 32)
            args.append(f"total_steps={2 * n_envs * n_steps}")
            rows.append({"run": label, **time_train(args, caches, a.timeout)})
        gkw = QUICK_GYM if a.quick else {}
        for label in ("first", "second"):
            gym_rows.append({"gym_make": label, **time_gym({k: list(v) if isinstance(v, tuple) else v
                                                             for k, v in gkw.items()}, caches)})
    command = "python -m gtajax.train curriculum=" + a.curriculum + (" " + " ".join(extra) if extra else "")
    result = {"benchmark": "startup", "quick": a.quick, "command": command, "train": rows, "gym_make": gym_rows,
              "load_avg": os.getloadavg()[0], "machine": machine(),
              "ceiling": {k: ceiling[k] for k in ("matmul_gflops", "memory_gb_per_s")},
              "targets": {"warm_first_update_s": 15, "cold_first_update_s": 45, "gym_make_warm_s": 5}}
    out = write_json(Path(a.out).name, result, Path(a.out).parent)
    print(f"{command}: seconds from launch (matmul {ceiling['matmul_gflops']:.0f} GFLOP/s, "
          f"stream {ceiling['memory_gb_per_s']:.1f} GB/s just before)")
    print(table(rows, ["run", "first_line", "kitchens_ready", "compiled", "first_update"]))
    print("gymnasium.make('gtajax/ObjectNav-v0') + reset, fresh process, warm bank cache: seconds")
    print(table(gym_rows, ["gym_make", "import_s", "make_s", "reset_s", "make_reset_s", "process_s"]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
