"""How far the teacher's mask reaches: for random placements and poses of one kitchen, the share
of (pose, object) pairs with the object's slot in view whose object mask is non-empty — by
pixel-centre hits alone, and with the sub-pixel coverage label (docs/choices.md, object masks).

    python scripts/mask_reach.py [kitchen_01] [32] [3000]
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render.frame import compose_objects, ray_tables, static_cached, target_mask
from gtajax.scene import build_scene
from gtajax.world.placement import Placement

kitchen = sys.argv[1] if len(sys.argv) > 1 else "kitchen_01"
res = int(sys.argv[2]) if len(sys.argv) > 2 else 32
n = int(sys.argv[3]) if len(sys.argv) > 3 else 3000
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
