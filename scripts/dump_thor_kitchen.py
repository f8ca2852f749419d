"""Dump AI2-THOR kitchens into the folder format ``gtajax.world.thor`` imports (docs/thor.md).

    python scripts/dump_thor_kitchen.py out_dir=OUT_DIR [scenes=FloorPlan1,FloorPlan2,...]   (default: the paper's 15)

For users with AI2-THOR installed (``pip install ai2thor``; it downloads and starts a Unity build
and needs a display or an X server): it starts a controller per scene and writes
``OUT_DIR/FloorPlanN/objects.json`` (every object's type, position, rotation, axis-aligned box
and flags) and ``OUT_DIR/FloorPlanN/reachable.json`` (``GetReachablePositions`` on the 0.25 m
grid), plus ``OUT_DIR/start_poses.json`` with the paper's split and no poses (the importer then
uses its documented default start; add poses by hand where you have them).

It has NOT been run in gtajax's development environment (AI2-THOR cannot run there); the field
names follow AI2-THOR's metadata documentation (``axisAlignedBoundingBox`` with ``center`` and
``size``; ``actionReturn`` of ``GetReachablePositions``), which changed little across releases.
Reachable positions from one dump are the controller's own; the shipped reference data instead
merges older dumps with task datasets' start cells (``../shared/thor-kitchens/README.md``).
(The folder may also be given alone, without ``out_dir=``.)
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from gtajax.cli import UserError, option, run_cli

PAPER_TRAIN = [f"FloorPlan{i}" for i in range(1, 11)]
PAPER_TEST = [f"FloorPlan{i}" for i in range(21, 26)]


def _xyz(d: dict) -> list[float]:
    return [float(d["x"]), float(d["y"]), float(d["z"])]


def dump_scene(controller, scene: str, out: Path) -> None:
    event = controller.reset(scene=scene)
    objects = []
    for o in event.metadata["objects"]:
        box = o.get("axisAlignedBoundingBox") or {}
        c, s = _xyz(box["center"]), _xyz(box["size"])
        objects.append({
            "objectId": o["objectId"],
            "objectType": o["objectType"],
            "position": _xyz(o["position"]),
            "rotation": _xyz(o["rotation"]),
            "aabb": {"min": [c[i] - s[i] / 2 for i in range(3)], "max": [c[i] + s[i] / 2 for i in range(3)]},
            "receptacle": bool(o.get("receptacle", False)),
            "pickupable": bool(o.get("pickupable", False)),
            "openable": bool(o.get("openable", False)),
            "isOpen": bool(o.get("isOpen", False)),
            "parentReceptacles": list(o.get("parentReceptacles") or []),
        })
    event = controller.step(action="GetReachablePositions")
    reach = [{"x": round(p["x"] / 0.25) * 0.25, "z": round(p["z"] / 0.25) * 0.25} for p in event.metadata["actionReturn"]]
    folder = out / scene
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "objects.json").write_text(json.dumps(objects, indent=1))
    (folder / "reachable.json").write_text(json.dumps(reach, indent=1))
    print(f"{scene}: {len(objects)} objects, {len(reach)} reachable cells -> {folder}")


@dataclasses.dataclass
class DumpArgs:
    """The keys of ``scripts/dump_thor_kitchen.py`` (``--help`` prints them)."""

    out_dir: str = option("", "folder to write FloorPlanN/{objects,reachable}.json and start_poses.json into (required)")
    scenes: list[str] = option(PAPER_TRAIN + PAPER_TEST, "AI2-THOR scenes to dump (default: the paper's 15, "
                                                         "FloorPlan1-10 and 21-25)")


def main(argv: list[str] | None = None) -> int:
    return run_cli(__doc__, DumpArgs, argv, _run, positional="out_dir")  # the folder alone: the older form


def _run(a: dict) -> int:
    if not a["out_dir"]:
        raise UserError("out_dir=<folder> is required (e.g. out_dir=thor-kitchens)")
    if not a["scenes"]:
        raise UserError("scenes= is empty: name at least one AI2-THOR scene (default: the paper's 15)")
    try:
        from ai2thor.controller import Controller  # optional dependency, only here
    except ImportError:
        raise UserError("AI2-THOR is not installed (pip install ai2thor)") from None
    out = Path(a["out_dir"])
    scenes = a["scenes"]
    controller = Controller(scene=scenes[0], gridSize=0.25, visibilityDistance=1.0, width=224, height=224)
    try:
        for s in scenes:
            dump_scene(controller, s, out)
    finally:
        controller.stop()
    poses = out / "start_poses.json"
    if not poses.exists():
        poses.write_text(json.dumps({"train": [s for s in PAPER_TRAIN if s in scenes],
                                     "test": [s for s in PAPER_TEST if s in scenes], "poses": {}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
