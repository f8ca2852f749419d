"""Where a run came from: the command and the code of each stretch of its training (docs/design.md §6).

A run may be trained in several stretches (``resume=true``), possibly by different code.  Each
start appends one entry to the checkpoint's ``provenance`` list, and the list travels with the
checkpoint, into the evaluation report and from there into ``experiments/results/runs.md``, so a
table's number can be traced to the exact command and commit that trained it::

    {"command": "python -m gtajax.train curriculum=semi25 seed=0", "commit": "b43a49b",
     "from_update": 0, "started": "2026-12-21T18:05:01Z", "gtajax": "0.1.0", "jax": "0.10.2",
     "devices": 2}

``commit`` is the checkout's short hash with ``+dirty`` when the package's tracked files differ
from it, or '' outside a git checkout (an installed wheel: ``gtajax`` then names the version).
No JAX here.
"""
from __future__ import annotations

import importlib.metadata
import os
import shlex
import subprocess
import time

from gtajax.cli import git_commit

KEY = "provenance"  # the checkpoint metadata's key
PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the gtajax/ folder


def code_version(package: str = PACKAGE) -> str:
    """The short commit of the checkout holding ``package``, ``+dirty`` when the package's tracked
    files (``gtajax/``, the code that trains) differ from it; '' outside git.  Results and notes
    changed beside the package do not make a run's code dirty."""
    commit = git_commit(package)
    if not commit:
        return ""
    try:
        r = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."], capture_output=True,
                           text=True, cwd=package, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return ""
    return commit + ("+dirty" if r.returncode == 0 and r.stdout.strip() else "")


def package_version() -> str:
    """The installed gtajax's version ('' when it is not installed, e.g. run from a source tree)."""
    try:
        return importlib.metadata.version("gtajax")
    except Exception:  # PackageNotFoundError, or broken metadata: the commit still says it
        return ""


def command_line(module: str, argv) -> str:
    """How the command was typed, shell-quoted: ``python -m <module> <argv>``."""
    return " ".join(["python", "-m", module] + [shlex.quote(str(a)) for a in argv])


def entry(command: str, from_update: int, devices: int, jax_version: str) -> dict:
    """This start's entry (see the module docstring)."""
    return {"command": command, "commit": code_version(), "from_update": int(from_update),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "gtajax": package_version(),
            "jax": jax_version, "devices": int(devices)}


def carried(meta: dict | None) -> list[dict]:
    """The entries of an earlier checkpoint's metadata ([] for a new run, or a checkpoint written
    before runs kept their provenance)."""
    got = (meta or {}).get(KEY)
    return [e for e in got if isinstance(e, dict)] if isinstance(got, list) else []


def summary(entries: list[dict]) -> tuple[str, str]:
    """(commands, commits) of a run in one line each: the first start's command, then ``(resumed
    at update N, …)``; the distinct commits in order.  ('', '') when not recorded; a first entry
    that did not start at update 0 (a checkpoint older than provenance, resumed) says so."""
    if not entries:
        return "", ""
    cmd = entries[0].get("command", "")
    if entries[0].get("from_update"):  # resumed from a checkpoint written before runs kept their provenance
        cmd = f"(updates 0–{entries[0]['from_update']} not recorded) " + cmd
    if len(entries) > 1:
        cmd += " (resumed at update " + ", ".join(str(e.get("from_update")) for e in entries[1:]) + ")"
    commits = []
    for e in entries:
        c = e.get("commit") or f"gtajax {e.get('gtajax', '?')}"
        if c not in commits:
            commits.append(c)
    return cmd, ", ".join(commits)
