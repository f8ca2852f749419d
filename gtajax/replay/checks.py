"""The replay command's argument checks, which need neither JAX nor rerun: a mistake is one line
``error: …`` before either loads.  ``__main__`` runs them first; ``command.build``,
``policies.load_policy`` and ``curves.record_metrics`` run them again for Python callers."""

from __future__ import annotations

from pathlib import Path

from gtajax.cli import UserError, check_out_file
from gtajax.env.splits import check_split, split_kitchens
from gtajax.world import objects
from gtajax.world.kitchen_file import builtin_kitchen_names

POLICIES = ("scripted", "random", "wander")


def check_out(out: str) -> str:
    """Fail early (UserError) when the recording ``out`` cannot be written."""
    return check_out_file(out, "replay.rrd")


def check_kitchen(name: str) -> str:
    """A built-in kitchen name or an existing kitchen ``.json`` file."""
    names = builtin_kitchen_names()
    if name in names or (name.endswith(".json") and Path(name).is_file()):
        return name
    raise UserError(f"unknown kitchen {name!r}; allowed: {', '.join(names)} (or a kitchen .json file)")


def check_run_folder(run_dir) -> Path:
    """The run folder, where it exists and holds a file named like a checkpoint (``*ckpt*`` /
    ``*checkpoint*``, at most one level down: the trainer writes ``checkpoint.npz``)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"run folder {run_dir} does not exist")
    names = (p.name.lower() for pat in ("*", "*/*") for p in run_dir.glob(pat) if p.is_file())  # no deep walk
    if not any("ckpt" in n or "checkpoint" in n for n in names):
        raise UserError(f"run folder {run_dir} has no checkpoint")
    return run_dir


def check_episode_args(a: dict) -> dict:
    """The episode mode's arguments, checked (UserError / ValueError) and completed: ``policy``
    the chosen one (``""`` with ``run``), ``split`` its canonical name, ``kitchen`` the one to use
    (the split's first by default).  Checking its own result again passes unchanged."""
    if a["run"] and a["policy"]:
        raise UserError("give run=<folder> or policy=<name>, not both")
    policy = a["policy"] or "scripted"
    if not a["run"] and policy not in POLICIES:
        raise UserError(f"unknown policy {policy!r}; allowed: {', '.join(POLICIES)} (or run=<folder>)")
    if a["episodes"] <= 0:
        raise UserError(f"episodes must be a positive integer, got {a['episodes']}")
    k = a.get("stop_sharpness", 0.0)
    if k < 0:
        raise UserError(f"stop_sharpness must be >= 0 (0 = the run's own), got {k}")
    if k and not a["run"]:
        raise UserError(f"stop_sharpness={k:g} needs run=<folder> (a trained agent's gated Stop)")
    objects.category_id(a["object"])
    split = check_split(a["split"])
    kitchen = check_kitchen(a["kitchen"] or split_kitchens(split)[0])
    if a["run"]:
        check_run_folder(a["run"])
    return dict(a, policy="" if a["run"] else policy, split=split, kitchen=kitchen)


def metrics_file(path) -> Path:
    """The ``metrics.jsonl`` of a run folder, or the file itself; UserError where there is none."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.jsonl"
    if not p.is_file():
        raise UserError(f"metrics file {p} does not exist (give a run folder with metrics.jsonl, or the file)")
    return p
