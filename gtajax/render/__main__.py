"""``python -m gtajax.render kitchen=kitchen_01 out=kitchen_01.png`` — save a view as a PNG.

Keys: ``kitchen`` (a built-in name or a kitchen file path), ``out`` (PNG path), ``resolution``
(pixels, default 256), ``yaw``/``pitch`` (indices; default: the start yaw, level), ``cell``
(navigable-cell index; default the start), ``seed`` (object placement; -1 for no objects),
``depth`` (also write ``<out>-depth.png``).
"""

from __future__ import annotations

import sys

from gtajax import progress

DEFAULTS = {"kitchen": "kitchen_01", "out": "", "resolution": 256, "yaw": -1, "pitch": 1, "cell": -1, "seed": 0,
            "depth": False}


def main(argv: list[str]) -> int:
    from gtajax.cli import run_cli

    return run_cli(__doc__, DEFAULTS, argv, _run, errors=(ValueError,), name="gtajax.render",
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
