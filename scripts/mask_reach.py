"""How far the teacher's mask reaches: for random placements and poses of one kitchen, the share
of (pose, object) pairs with the object's slot in view whose object mask is non-empty — by
pixel-centre hits alone, and with the sub-pixel coverage label (docs/choices.md, object masks).

    python scripts/mask_reach.py [kitchen=kitchen_01] [resolution=32] [placements=3000]
"""

from __future__ import annotations

import dataclasses
import sys

from gtajax.cli import UserError, option, run_cli
from gtajax.world.spec import KitchenError


@dataclasses.dataclass
class MaskReachArgs:
    """The keys of ``scripts/mask_reach.py`` (``--help`` prints them)."""

    kitchen: str = option("kitchen_01", "a built-in kitchen name or a kitchen file path")
    resolution: int = option(32, "image side in pixels")
    placements: int = option(3000, "random placements of the seven objects, each seen from one random pose")


def main(argv: list[str] | None = None) -> int:
    return run_cli(__doc__, MaskReachArgs, argv, _run, errors=(KitchenError,), name="mask_reach",
                   what="loading JAX, then the kitchen")


def _run(a: dict) -> None:
    if a["placements"] < 1:
        raise UserError(f"bad value placements={a['placements']}: at least 1")
    # deferred: JAX, the scene build and the renderer load after the first line
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gtajax.render.frame import compose_objects, ray_tables, static_cached, target_mask
    from gtajax.scene import build_scene
    from gtajax.world.placement import Placement

    kitchen, res, n = a["kitchen"], a["resolution"], a["placements"]
    tab = ray_tables(res)
    sc = build_scene(kitchen, res)
    cams, slots = jnp.asarray(sc.cams), jnp.asarray(sc.slots)

    @jax.jit
    def masks(pose, slot_idx):
        rgbc, depth = static_cached(sc.cache_rgbc, sc.cache_depth, pose, res)
        cam, yaw, pitch = cams[pose // 16], (pose // 4) % 4, pose % 4
        pl = Placement(slot_idx, jnp.zeros(7, jnp.int32))
        rgbc, depth, hit, _ = compose_objects(tab, rgbc, depth, cam, yaw, pitch, slots, pl)
        return hit, jax.vmap(lambda o: target_mask(tab, rgbc, depth, cam, yaw, pitch, slots, pl, o).any())(jnp.arange(7))

    rng = np.random.default_rng(0)
    iv, hit, lab, dist = [], [], [], []
    for _ in range(n):
        sl = rng.choice(len(sc.slots), 7, replace=False)
        pose = int(rng.integers(sc.num_poses))
        h, m = masks(jnp.int32(pose), jnp.asarray(sl, jnp.int32))
        iv.append(sc.visible[pose][sl])
        hit.append(np.asarray(h))
        lab.append(np.asarray(m))
        dist.append(np.linalg.norm(sc.slots[sl] - sc.cams[pose // 16], axis=1))
    iv, hit, lab, dist = map(np.concatenate, (iv, hit, lab, dist))
    print(f"{kitchen}, {res} px, {n} random placements and poses")
    for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 99)):
        m = iv & (dist >= lo) & (dist < hi)
        print(f"slot in view, {lo}–{hi} m: {m.sum():5d} cases; mask non-empty: pixel centres {hit[m].mean():.2f}, "
              f"with the centre-pixel label {lab[m].mean():.2f}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
