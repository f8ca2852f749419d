"""``python -m gtajax.view kitchen=kitchen_01 out=kitchen_01.png`` — save a view of a kitchen as a PNG.

    python -m gtajax.view kitchen=kitchen_03 yaw=2 seed=-1 depth=true

A command over the layers (the kitchen built into a scene, then rendered), so it lives above them,
not in ``gtajax/render/`` (which imports nothing above itself). Its body loads JAX after the first
line.
"""

from __future__ import annotations

import dataclasses
import sys

from gtajax import progress
from gtajax.atomic import atomic_path
from gtajax.cli import UserError, check_out_file, check_writable, option, run_cli


@dataclasses.dataclass
class RenderArgs:
    """The keys of ``python -m gtajax.view`` (``--help`` prints them)."""

    kitchen: str = option("kitchen_01", "a built-in kitchen name or a kitchen file path")
    out: str = option("", "PNG path ('' = <kitchen name>.png, in the current folder)")
    resolution: int = option(256, "image side in pixels")
    yaw: int = option(-1, "yaw index 0-3, 90° apart (-1 = the kitchen's start yaw)")
    pitch: int = option(1, "pitch index 0-3: -30°, 0° (level), 30°, 60° (positive looks down)")
    cell: int = option(-1, "navigable-cell index (-1 = the start cell)")
    seed: int = option(0, "object placement seed (-1 = no objects)")
    depth: bool = option(False, "also write <out>-depth.png")


def main(argv: list[str]) -> int:
    return run_cli(__doc__, RenderArgs, argv, _run, errors=(ValueError,), name="gtajax.view",
                   what="loading JAX, then the kitchen")


def check_args(a: dict) -> str:
    """The checks that need no kitchen, before JAX loads and the kitchen builds (UserError, one
    line); returns ``out``."""
    if not -1 <= a["yaw"] <= 3:
        raise UserError(f"yaw={a['yaw']}: allowed 0..3, or -1 for the kitchen's start yaw")
    if not 0 <= a["pitch"] <= 3:
        raise UserError(f"pitch={a['pitch']}: allowed 0..3")
    if a["cell"] < -1:
        raise UserError(f"cell={a['cell']}: a navigable-cell index >= 0, or -1 for the start cell")
    out = a["out"]
    if out:
        check_out_file(out, "kitchen.png", ".png", "the view is saved as a PNG")
    else:  # '' = <the kitchen's name>.png in the current folder, once the kitchen is loaded
        check_writable(".", "out=''")
    return out


def depth_path(out: str) -> str:
    """``<out>-depth.png`` beside ``out``."""
    return out[: -len(".png")] + "-depth.png"


def _save_png(image, path: str) -> None:
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        image.save(tmp, format="PNG")


def _run(a: dict) -> None:
    out = check_args(a)
    # deferred: JAX and the renderer load after the first line (the command's one late import)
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
    out = out or f"{k.name}.png"
    _save_png(Image.fromarray(frame.rgb), out)
    if a["depth"]:
        d = np.clip(frame.depth / 5.0, 0, 1)
        _save_png(Image.fromarray((255 * (1 - d)).astype(np.uint8)), depth_path(out))
    print(f"wrote {out} ({k.name}, cell {cell}, yaw {yaw}, pitch {a['pitch']}, {a['resolution']} px; "
          f"navigable {k.navigable_area:.2f} m², {len(scene.slots)} slots)")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
