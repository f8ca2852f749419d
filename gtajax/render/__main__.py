"""``python -m gtajax.render kitchen=kitchen_01 out=kitchen_01.png`` — save a view as a PNG.

    python -m gtajax.render kitchen=kitchen_03 yaw=2 seed=-1 depth=true
"""

from __future__ import annotations

import dataclasses
import sys

from gtajax import progress


def _f(default, help: str):  # noqa: A002 - a key's default and its --help line
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass
class RenderArgs:
    """The keys of ``python -m gtajax.render`` (``--help`` prints them)."""

    kitchen: str = _f("kitchen_01", "a built-in kitchen name or a kitchen file path")
    out: str = _f("", "PNG path ('' = <kitchen name>.png)")
    resolution: int = _f(256, "image side in pixels")
    yaw: int = _f(-1, "yaw index 0-3, 90° apart (-1 = the kitchen's start yaw)")
    pitch: int = _f(1, "pitch index 0-3: -30°, 0° (level), 30°, 60° (positive looks down)")
    cell: int = _f(-1, "navigable-cell index (-1 = the start cell)")
    seed: int = _f(0, "object placement seed (-1 = no objects)")
    depth: bool = _f(False, "also write <out>-depth.png")


def main(argv: list[str]) -> int:
    from gtajax.cli import run_cli

    return run_cli(__doc__, RenderArgs, argv, _run, errors=(ValueError,), name="gtajax.render",
                   what="loading JAX, then the kitchen")


def _run(a: dict) -> None:
    import jax
    import numpy as np
    from PIL import Image

    from gtajax.render.frame import render
    from gtajax.scene import build_scene
    from gtajax.world.placement import sample_placement

    progress.configure()
    with progress.phase(f"building {a['kitchen']} and rendering one view"):
        scene = build_scene(a["kitchen"], a["resolution"], cache=False)  # one view: raycast directly
        k = scene.kitchen
        cell = k.start_cell if a["cell"] < 0 else a["cell"]
        yaw = k.start_yaw if a["yaw"] < 0 else a["yaw"]
        placement = None if a["seed"] < 0 else sample_placement(jax.random.PRNGKey(a["seed"]), len(scene.slots))
        frame = render(scene, cell, yaw, a["pitch"], placement, cached=False)
    out = a["out"] or f"{k.name}.png"
    Image.fromarray(frame.rgb).save(out)
    if a["depth"]:
        d = np.clip(frame.depth / 5.0, 0, 1)
        Image.fromarray((255 * (1 - d)).astype(np.uint8)).save(out.rsplit(".", 1)[0] + "-depth.png")
    print(f"wrote {out} ({k.name}, cell {cell}, yaw {yaw}, pitch {a['pitch']}, {a['resolution']} px; "
          f"navigable {k.navigable_area:.2f} m², {len(scene.slots)} slots)")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
