"""``python -m gtajax.evaluate run=runs/<name> …`` — the paper's evaluation (§IV, docs/design.md §5).

Loads a trained run (``config.yaml`` + ``checkpoint.npz``) and evaluates it on the four splits —
both seen, unseen scenes, unseen objects, both unseen — with the teacher present and/or absent,
``episodes`` episodes per kitchen and target object (the paper: 100), fully vmapped and jitted: a
pool of ``envs`` environments works through a split's episodes, each finished episode's slot taking
the next one, every episode with its own kitchen, target and PRNG key (so the numbers do not depend
on the pool's size).  Writes ``eval.json`` (every number, the config, the
seed, the commit, γ) and prints the tables.

    python -m gtajax.evaluate run=runs/semi25-s0 baseline=runs/baseline-s0
    python -m gtajax.evaluate run=runs/semi25-s0 episodes=10 splits=both_seen,unseen_scenes teacher=absent
"""

from __future__ import annotations

import dataclasses
import sys

from gtajax import progress
from gtajax.cli import UserError, option, run_cli
from gtajax.evaluate.checks import check_args


@dataclasses.dataclass
class EvalArgs:
    """The keys of ``python -m gtajax.evaluate`` (``--help`` prints them)."""

    run: str = option("", "the run folder (required)")
    episodes: int = option(100, "episodes per (kitchen, object) pair (the paper: 100)")
    splits: list[str] = option(["all"], "splits to evaluate (both_seen, unseen_scenes, unseen_objects, both_unseen), "
                                    "or all")
    teacher: str = option("both", "present, absent or both (a Baseline: absent only)")
    noise: bool = option(False, "evaluate a segmentation agent with noisy masks (paper Table IV)")
    baseline: str = option("", "a Baseline run folder: γ = 10 % of its average decrease in uncertainty over all "
                           "actions (both seen, teacher absent), the paper's rule (§IV-A)")
    gamma: float = option(2.0, "fixed γ when no baseline is given (the paper's value)")
    greedy: bool = option(False, "take the most likely action instead of sampling")
    stop_sharpness: float = option(0.0, "the gated Stop's sharpness k at evaluation, Stop with probability "
                                   "sigmoid(k * the Stop head's logit) (0 = the run's own, as trained; a larger k "
                                   "stops only where the head is surer)")
    random: bool = option(False, "replace the run's policy by the uniform random one over its actions (the "
                             "'random policy' reference of the learning target; the run gives the action set)")
    seed: int = option(0, "evaluation seed")
    out: str = option("", "where to write eval.json ('' = <run>/eval.json)")
    quiet: bool = option(False, "plain progress lines on stdout instead of bars (also when stderr is not a terminal)")
    chunk: int = option(50, "steps per compiled call between progress updates")
    envs: int = option(256, "environments stepped at once: a pool that works through a split's episodes, each "
                        "finished one replaced by the next; the results do not depend on it")


def main(argv=None) -> int:
    return run_cli(__doc__, EvalArgs, argv, _run)


def _run(a: dict) -> int:
    if not a["run"]:
        raise UserError("run=<folder> is required (a folder written by python -m gtajax.train)")
    # the first line, before JAX is imported (stdout: stderr keeps its one-line errors)
    print(f"gtajax.evaluate: {a['run']}: loading JAX and the run", flush=True)
    check_args(a)
    # The implementation is imported here on purpose, after the start line and the argument checks:
    # it loads JAX (2-6 s on 2 cores), so that --help, the first line and a mistake's one line
    # come at once.
    from gtajax.evaluate import command  # deferred: see above (JAX)

    mode = progress.mode_setting()
    try:
        command.run(a, xla_cache=True)
    finally:
        progress.set_mode(mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
