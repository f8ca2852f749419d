"""``python -m gtajax.replay`` — record episodes (or training curves) into a rerun ``.rrd`` file.

Episodes::

    python -m gtajax.replay policy=scripted kitchen=kitchen_01 object=Apple episodes=3 out=replay.rrd
    python -m gtajax.replay run=runs/<name> kitchen=kitchen_11 object=Cup out=replay.rrd
    rerun replay.rrd                                   # view it (or spawn=true where a viewer exists)

Training curves (every numeric field of ``<run>/metrics.jsonl`` on an ``env_steps`` timeline)::

    python -m gtajax.replay metrics=runs/<name> out=curves.rrd

Policies: ``scripted`` (the default) is an oracle that knows the target's slot: it walks a
shortest action sequence to a pose within 1.0 m of the target that sees it, Asks once where
the method has Ask, then Stops; ``random`` draws every action uniformly (episodes end at the
first random Stop, after about 7 steps); ``wander`` draws among all actions but Stop, so an
episode runs to ``max_steps`` (the worst case of the file size).

Each episode is a subtree ``episode_<i>`` on the ``step`` timeline (step 0 is the first
observation, step ``t`` the one after the ``t``-th action): the camera's RGB, depth, classes and
feedback, the trajectory, Φ at the slots, λ, the actions and a summary; the kitchen's surface
once.  Episode ``i`` uses the key ``episode_key(seed, i)``, so a replay is reproducible.  The
entities and sizes: ``docs/replay.md``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from gtajax import progress
from gtajax.cli import option, run_cli
from gtajax.replay.checks import check_episode_args, check_out, metrics_file


@dataclass
class ReplayArgs:
    """The command's keys (``--help`` prints this table)."""

    run: str = option("", "a run folder; its checkpoint's policy acts (not with policy)")
    policy: str = option("", "scripted (the default), random or wander; only without run")
    kitchen: str = option("", "a built-in kitchen name or a kitchen .json file (default: the split's first)")
    object: str = option("Apple", "the target category")
    split: str = option("both_seen", "the split, for the default kitchen (train/test aliases too)")
    feedback: str = option("segmentation", "none | segmentation | binary | noisy | language")
    teacher: float = option(1.0, "η: the probability that the teacher is present for an episode")
    resolution: int = option(64, "image side in pixels (the env is built at this resolution)")
    episodes: int = option(3, "number of episodes")
    seed: int = option(0, "episode i uses the key episode_key(seed, i); the host policies default_rng(seed)")
    max_steps: int = option(500, "episode length limit")
    out: str = option("", "the file to write (default replay.rrd, or curves.rrd with metrics)")
    spawn: bool = option(False, "open the viewer on the file afterwards, where one can run")
    metrics: str = option("", "a run folder (its metrics.jsonl) or a .jsonl file: record training curves")
    stop_sharpness: float = option(0.0, "with run: the gated Stop's sharpness k, as gtajax.evaluate's key (0 = the "
                                   "run's own, as trained)")


def main(argv: list[str]) -> int:
    return run_cli(__doc__, ReplayArgs, argv, _run, errors=(ValueError,), name="gtajax.replay",
                   what="loading JAX, then the kitchen")


def _run(a: dict) -> None:
    progress.configure()  # bars on a terminal, plain lines in a log: the kitchen, the episodes
    out = _curves(a) if a["metrics"] else _episodes(a)
    if a["spawn"]:
        _open_viewer(out)


# The implementation is imported inside _curves / _episodes on purpose, one module each: rerun
# (and, for episodes, JAX: 2-6 s on 2 cores) load only after the start line and after the
# arguments are checked, so that --help, the start line and a mistake's one line come at once.
def _curves(a: dict) -> str:
    out = check_out(a["out"] or "curves.rrd")
    metrics_file(a["metrics"])
    from gtajax.replay.curves import record_metrics  # deferred: see above (rerun, no JAX)

    logged, skipped = record_metrics(a["metrics"], out)
    print(f"wrote {out}: {logged} metrics lines" + (f" ({skipped} skipped)" if skipped else ""))
    return out


def _episodes(a: dict) -> str:
    out = check_out(a["out"] or "replay.rrd")
    check_episode_args(a)
    from gtajax.replay import command, record  # deferred: see above (JAX, rerun)

    env, policy = command.build(a)
    rows = record.record_replay(env, policy, out, a["episodes"], a["seed"])
    sr = np.mean([r["success"] for r in rows])
    spl = np.mean([r["spl"] for r in rows])
    print(f"wrote {out} ({os.path.getsize(out) / 1e6:.2f} MB): {len(rows)} episode{'' if len(rows) == 1 else 's'} in {env.scenes[0].name}, "
          f"SR {sr:.2f}, SPL {spl:.3f}, asks {sum(r['asks'] for r in rows)}")
    return out


def _open_viewer(out: str) -> None:
    viewer = shutil.which("rerun")
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform == "darwin"
    if viewer and display:
        subprocess.Popen([viewer, out], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        print(f"opened the viewer on {out}")
    else:
        print(f"no viewer here (no display); open it elsewhere with: rerun {out}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
