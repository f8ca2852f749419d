"""What ``python -m gtajax.interop.thor_check`` measures of each imported AI2-THOR kitchen: the
navigable cells against the data's reachable ones, the slots ``P_s`` (and how many lie on counter
tops), and the start view rendered (:mod:`gtajax.world.thor` imports them; ``docs/thor.md``)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from gtajax.render.camera import START_PITCH
from gtajax.render.frame import render
from gtajax.scene import build_scene
from gtajax.world.kitchen import build_kitchen
from gtajax.world.placement import sample_placement
from gtajax.world.spec import KitchenError
from gtajax.world.thor import load_thor_kitchen, thor_reachable_cells


def kitchen_figures(spec, folder, scene) -> dict:
    """Navigation and slot figures of one imported kitchen (``scene`` from ``build_scene``)."""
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
    """The start view with one random placement of the seven objects, as a PNG."""
    placement = sample_placement(jax.random.PRNGKey(seed), jnp.int32(len(scene.slots)))
    frame = render(scene, scene.kitchen.start_cell, scene.kitchen.start_yaw, START_PITCH, placement, cached=False)
    Image.fromarray(frame.rgb).save(path)


def check_kitchens(root: Path, names: list[str], res: int, out: Path, png: bool) -> list:
    """Import, build and measure each kitchen, printing one row per kitchen (an ERROR row for one
    that fails to import); returns the figures (``None`` for a failure)."""
    head = f"{'kitchen':12s} {'split':5s} {'room m':>11s} {'data':>5s} {'nav':>5s} {'data∩nav':>8s} {'%data':>6s} {'extra':>5s} {'slots':>5s} {'counter':>7s}  png"
    print(head)
    rows = []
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
        png_path = out / f"{n}.png" if png else "-"
        if png_path != "-":
            render_start(scene, png_path)
        rows.append(f)
        print(f"{n:12s} {f['split']:5s} {f['size'][0]:5.2f}×{f['size'][1]:<5.2f} {f['data']:5d} {f['navigable']:5d} "
              f"{f['data_navigable']:8d} {f['pct']:6.1f} {f['extra']:5d} {f['slots']:5d} {f['counter_slots']:7d}  {png_path}")
    return rows
