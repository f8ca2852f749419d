"""``in(obs_view, p)``: which slots each pose sees (docs/design.md §2), and where success is possible.

Slot ``p`` is in view from a pose when the point ``SLOT_LIFT`` above it is inside the camera
frustum and the segment from the camera to it is not blocked by static geometry (an exact
voxel raycast).  Occlusion depends only on the camera position, so it is cast once per
(cell, slot) and shared by the cell's 16 yaw/pitch poses.  The result is one bit-row per pose
that the uncertainty map, the shortest paths and the reachability of slots all reuse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render.raycast import pad_rows, padded_size, padded_table, raycast_flat

SLOT_LIFT = 0.04  # metres above the surface: roughly a small object's centre
SUCCESS_DISTANCE = 1.0  # metres, AI2-THOR's visibilityDistance (docs/design.md §1)


MIN_POINTS = 64  # slots are padded to a power of two, at least this: kitchens share the compiled occlusion test


@jax.jit
def _occlusion(flat, dims, origin, voxel, cams, points):
    """bool [C, S]: the straight segment cam → point is free of static geometry (the voxel table
    given flat, :func:`gtajax.render.raycast.padded_table`)."""
    o = (cams[:, None, :] - origin) / voxel  # [C, 1, 3]
    d = (points[None, :, :] - cams[:, None, :]) / voxel  # [C, S, 3]
    t, _, _ = raycast_flat(flat, dims, jnp.broadcast_to(o, d.shape), d)
    return t >= 1.0 - 1e-4


def slot_visibility(table: np.ndarray, origin: np.ndarray, voxel: float, cams: np.ndarray, points: np.ndarray,
                    chunk: int = 64) -> np.ndarray:
    """bool [C, 16, S]: slot points seen from each cell camera at each yaw·4 + pitch."""
    c, s = len(cams), len(points)
    if s == 0 or c == 0:
        return np.zeros((c, camera.POSES_PER_CELL, s), bool)
    flat, dims = (jnp.asarray(x) for x in padded_table(table))
    voxel = jnp.float32(voxel)
    # every chunk ``chunk`` cameras (the last one padded with copies of its last camera), the
    # slots padded with copies of the last one, the table flat and padded: one compile per size
    # class of kitchen, not one per kitchen (each segment's answer is its own)
    padded = pad_rows(cams, c + (-c) % chunk)
    pts = jnp.asarray(pad_rows(points, padded_size(s, MIN_POINTS)))
    occ = np.concatenate(
        [np.asarray(_occlusion(flat, dims, jnp.asarray(origin), voxel, jnp.asarray(padded[i : i + chunk]), pts))[:, :s]
         for i in range(0, c, chunk)]
    )[:c]
    rel = points[None, :, :] - cams[:, None, :]  # [C, S, 3]
    tan = np.tan(np.radians(camera.FOV_DEG) / 2)
    out = np.zeros((c, camera.POSES_PER_CELL, s), bool)
    for y in range(camera.NUM_YAWS):
        for p in range(camera.NUM_PITCHES):
            r, up, f = camera.camera_basis(y, p)
            zf = rel @ f
            inside = (zf > 1e-6) & (np.abs(rel @ r) <= tan * zf) & (np.abs(rel @ up) <= tan * zf)
            out[:, y * camera.NUM_PITCHES + p, :] = inside & occ
    return out
