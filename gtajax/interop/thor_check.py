"""Check the AI2-THOR import against the data it came from, and render each kitchen's start view.

    python -m gtajax.interop.thor_check folder=../shared/thor-kitchens [out=thor_check/] [png=no]
    python -m gtajax.interop.thor_check folder=../shared/thor-kitchens kitchens=FloorPlan1,FloorPlan2

For every imported kitchen (default: the paper's 15, FloorPlan1–10 and 21–25) it prints the
navigable cells against the data's reachable cells (both counts, the % of data cells navigable,
and the navigable cells the data does not list), the slots ``P_s`` after ``build_scene`` 's
visibility filter (and how many lie on counter tops), and writes ``<out>/<FloorPlan>.png``: the
view from the start pose with one random placement of the seven objects (PIL; ``png=no`` skips
it — rendering compiles once per kitchen, ~13 s each on two CPU cores).  A folder that is
not a THOR kitchens folder is a one-line error, exit status 2; a kitchen that fails to import is
listed as an ERROR row, exit status 1.  (The folder may also be given alone, without ``folder=``.)
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from gtajax.cli import UserError, option, run_cli

PAPER = [f"FloorPlan{i}" for i in (*range(1, 11), *range(21, 26))]


@dataclasses.dataclass
class ThorCheckArgs:
    """The keys of ``python -m gtajax.interop.thor_check`` (``--help`` prints them)."""

    folder: str = option("", "the AI2-THOR kitchens folder, FloorPlanN/objects.json … (required)")
    out: str = option("thor_check", "folder for the start views <out>/<FloorPlan>.png")
    res: int = option(128, "image side of the scenes and start views, in pixels")
    png: bool = option(True, "render and write the start views (yes|no)")
    kitchens: list[str] = option(["paper"], "paper (FloorPlan1-10, 21-25), all (every FloorPlan* in the folder), "
                                        "or FloorPlan names")


def main(argv: list[str] | None = None) -> int:
    return run_cli(__doc__, ThorCheckArgs, argv, _run, name="gtajax.interop.thor_check",
                   what="loading JAX, then the kitchens", positional="folder")  # the folder alone: the older form


def _names(root: Path, kitchens: list[str]) -> list[str]:
    """The FloorPlans of ``kitchens=`` (``paper``, ``all`` or names), each checked to be in ``root``."""
    if kitchens == ["paper"]:
        names = PAPER
    elif kitchens == ["all"]:
        names = sorted((p.name for p in root.glob("FloorPlan*") if p.is_dir()), key=lambda s: (len(s), s))
    else:
        names = [n for n in kitchens if n]
    if not root.is_dir() or not names or not all((root / n / "objects.json").is_file() for n in names):
        missing = [n for n in names if not (root / n / "objects.json").is_file()]
        which = f" for {', '.join(missing[:3])}{'…' if len(missing) > 3 else ''}" if missing and root.is_dir() else ""
        raise UserError(f"{root} is not an AI2-THOR kitchens folder (no FloorPlanN/objects.json{which})")
    return names


def _run(a: dict) -> int:
    if not a["folder"]:
        raise UserError("folder=<AI2-THOR kitchens folder> is required (e.g. folder=../shared/thor-kitchens)")
    root = Path(a["folder"])
    names = _names(root, a["kitchens"])
    res = a["res"]
    out = Path(a["out"])
    out.mkdir(parents=True, exist_ok=True)

    # deferred: the scene build and the renderer load JAX after the first line
    from gtajax.interop.thor_figures import check_kitchens

    t0 = time.perf_counter()
    rows = check_kitchens(root, names, res, out, a["png"])
    ok = [r for r in rows if r is not None]
    if ok:
        print(f"{len(ok)}/{len(rows)} kitchens imported in {time.perf_counter() - t0:.0f} s; "
              f"data cells navigable {min(r['pct'] for r in ok):.1f}–{max(r['pct'] for r in ok):.1f} %, "
              f"extra navigable cells {min(r['extra'] for r in ok)}–{max(r['extra'] for r in ok)}, "
              f"slots {min(r['slots'] for r in ok)}–{max(r['slots'] for r in ok)}")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
