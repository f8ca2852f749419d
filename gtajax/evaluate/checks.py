"""The evaluation command's argument checks, which need no JAX: a mistake is one line
``error: …`` before JAX loads.  ``__main__`` runs them first; ``command.run`` runs them again for
Python callers, and ``run_policy.load_run`` checks its folder with :func:`check_run_folder`.
What needs the run's config (a Baseline with a teacher, noise without segmentation) or its
parameters is checked once they are loaded."""

from __future__ import annotations

import os

from gtajax.checkpoint import CHECKPOINT
from gtajax.cli import UserError, check_out_file
from gtajax.env.splits import check_split

ALL_SPLITS = ("both_seen", "unseen_scenes", "unseen_objects", "both_unseen")
TEACHERS = {"present": (True,), "absent": (False,), "both": (True, False)}  # teacher= -> η settings


def check_splits(given: list[str]) -> tuple[str, ...]:
    """The splits of ``splits=`` (``all``: the four, in the paper's order), each checked."""
    if not given:
        raise UserError("splits= is empty; give split names (a,b) or all")
    try:
        return ALL_SPLITS if list(given) == ["all"] else tuple(check_split(s) for s in given)
    except ValueError as e:
        raise UserError(str(e)) from None


def check_run_folder(run_dir: str) -> str:
    """The run folder, where it exists and holds the trainer's checkpoint."""
    if not run_dir or not os.path.isdir(run_dir):
        raise UserError(f"run folder {run_dir!r} does not exist")
    if not os.path.exists(os.path.join(run_dir, CHECKPOINT)):
        raise UserError(f"run folder {run_dir!r} has no checkpoint ({CHECKPOINT} missing)")
    return run_dir


def check_args(a: dict) -> tuple[str, tuple[str, ...]]:
    """The command's arguments ``a`` (every key of ``EvalArgs``) checked (UserError, one line);
    returns the file to write (``out``, by default ``<run>/eval.json``) and the splits."""
    for k in ("episodes", "envs", "chunk"):
        if a[k] <= 0:
            raise UserError(f"{k} must be a positive integer, got {a[k]}")
    check_run_folder(a["run"])
    out = check_out_file(a["out"] or os.path.join(a["run"], "eval.json"), "eval.json")  # before any work
    if a["stop_sharpness"] < 0:
        raise UserError(f"stop_sharpness must be >= 0 (0 = the run's own), got {a['stop_sharpness']}")
    if a["random"] and a["greedy"]:
        raise UserError("random=true and greedy=true exclude each other")
    splits = check_splits(a["splits"])
    if a["teacher"] not in TEACHERS:
        raise UserError(f"teacher={a['teacher']!r}; allowed: present, absent, both")
    return out, splits
