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
import sys
import time
from pathlib import Path

import numpy as np

from gtajax.cli import UserError, option, run_cli
from gtajax.world.spec import KitchenError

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


def kitchen_figures(spec, folder, scene) -> dict:
    """Navigation and slot figures of one imported kitchen (``scene`` from ``build_scene``)."""
    from gtajax.world.thor import thor_reachable_cells

    k = scene.kitchen
    data = np.zeros_like(k.navigable)
    reach = thor_reachable_cells(spec, folder)
    data[reach[:, 0], reach[:, 1]] = True
    nav = k.navigable
    both = int((data & nav).sum())
    return {
        "name": spec.name,
        "split": spec.split,
        "size": spec.size,
        "data": int(data.sum()),
        "navigable": int(nav.sum()),
        "data_navigable": both,
        "pct": 100.0 * both / max(int(data.sum()), 1),
        "extra": int((nav & ~data).sum()),
        "slots": len(scene.slots),
        "counter_slots": int(slot_classes(spec, scene.slots).count("counter")),
        "boxes": len(spec.boxes),
    }


def slot_classes(spec, slots) -> list[str]:
    """The class of the receptacle box each slot stands on (its top face holds the slot)."""
    out = []
    for x, y, z in np.asarray(slots, np.float64):
        cls = "?"
        for b in spec.boxes:
            if b.receptacle and abs(b.hi[1] - y) < 0.026 and b.lo[0] <= x <= b.hi[0] and b.lo[2] <= z <= b.hi[2]:
                cls = spec.materials[b.material].cls
        out.append(cls)
    return out


def render_start(scene, path: Path, seed: int = 0) -> None:
    import jax
    import jax.numpy as jnp
    from PIL import Image

    from gtajax.render.camera import START_PITCH
    from gtajax.render.frame import render
    from gtajax.world.placement import sample_placement

    placement = sample_placement(jax.random.PRNGKey(seed), jnp.int32(len(scene.slots)))
    frame = render(scene, scene.kitchen.start_cell, scene.kitchen.start_yaw, START_PITCH, placement, cached=False)
    Image.fromarray(frame.rgb).save(path)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    bare = [a for a in argv if "=" not in a and not a.startswith("-")]
    if len(bare) == 1:  # the folder alone, the older form: folder=<it> (more than one: a bad argument)
        argv = [f"folder={a}" if a in bare else a for a in argv]
    return run_cli(__doc__, ThorCheckArgs, argv, _run, name="gtajax.interop.thor_check",
                   what="loading JAX, then the kitchens")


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

    from gtajax.world.thor import load_thor_kitchen
    from gtajax.scene import build_scene
    from gtajax.world.kitchen import build_kitchen

    head = f"{'kitchen':12s} {'split':5s} {'room m':>11s} {'data':>5s} {'nav':>5s} {'data∩nav':>8s} {'%data':>6s} {'extra':>5s} {'slots':>5s} {'counter':>7s}  png"
    print(head)
    rows = []
    t0 = time.perf_counter()
    for n in names:
        folder = root / n
        try:
            spec = load_thor_kitchen(folder)
            scene = build_scene(build_kitchen(spec), res, cache=False)
        except KitchenError as e:
            print(f"{n:12s} ERROR {e}")
            rows.append(None)
            continue
        f = kitchen_figures(spec, folder, scene)
        png = out / f"{n}.png" if a["png"] else "-"
        if png != "-":
            render_start(scene, png)
        rows.append(f)
        print(f"{n:12s} {f['split']:5s} {f['size'][0]:5.2f}×{f['size'][1]:<5.2f} {f['data']:5d} {f['navigable']:5d} "
              f"{f['data_navigable']:8d} {f['pct']:6.1f} {f['extra']:5d} {f['slots']:5d} {f['counter_slots']:7d}  {png}")
    ok = [r for r in rows if r is not None]
    if ok:
        print(f"{len(ok)}/{len(rows)} kitchens imported in {time.perf_counter() - t0:.0f} s; "
              f"data cells navigable {min(r['pct'] for r in ok):.1f}–{max(r['pct'] for r in ok):.1f} %, "
              f"extra navigable cells {min(r['extra'] for r in ok)}–{max(r['extra'] for r in ok)}, "
              f"slots {min(r['slots'] for r in ok)}–{max(r['slots'] for r in ok)}")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
