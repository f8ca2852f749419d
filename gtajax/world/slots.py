"""Candidate placement slots on receptacle tops (docs/design.md §1, the paper's ``P_s``).

Slots are points on the exposed top faces of receptacle boxes (counters, tables, shelves, the
sink basin, the stove top) on a lattice of ``SLOT_SPACING``, inset from the edges so an object
sits fully on the surface, and kept only where the space above is free.  The render layer then
keeps only the slots from which success is possible (``gtajax.render.visibility``).
"""

from __future__ import annotations

import numpy as np

from gtajax.world.spec import VOXEL, KitchenSpec
from gtajax.world.voxelize import Voxels

SLOT_SPACING = 0.25  # metres between neighbouring slots on one surface
SLOT_INSET = 0.08  # metres from a surface's edge to the nearest slot
CLEARANCE = (0.07, 0.14)  # half-width and height of the free space required above a slot


def _lattice(lo: float, hi: float) -> np.ndarray:
    extent = hi - lo - 2 * SLOT_INSET
    if extent < -1e-9:
        return np.zeros((0,))
    n = int(np.floor(max(extent, 0.0) / SLOT_SPACING + 1e-9)) + 1
    span = (n - 1) * SLOT_SPACING
    return lo + (hi - lo - span) / 2 + SLOT_SPACING * np.arange(n)


def candidate_slots(spec: KitchenSpec, vox: Voxels) -> np.ndarray:
    """float32 [S, 3]: (x, y_surface, z) local metres, one row per free lattice point."""
    grid = vox.grid
    out: list[tuple[float, float, float]] = []
    seen: set[tuple[int, int, int]] = set()
    hw, hh = CLEARANCE
    for b in spec.boxes:
        if not b.receptacle:
            continue
        top = round(b.hi[1] / VOXEL) * VOXEL
        jt = int(round(top / VOXEL)) + 1  # first voxel layer above the surface (+1: the shell)
        for x in _lattice(b.lo[0], b.hi[0]):
            for z in _lattice(b.lo[2], b.hi[2]):
                i = int(np.floor(x / VOXEL)) + 1
                k = int(np.floor(z / VOXEL)) + 1
                key = (i, jt, k)
                if key in seen:
                    continue
                # the surface itself must be this receptacle (not covered by a later box)
                if grid[i, jt, k] != 0 or grid[i, jt - 1, k] == 0:
                    continue
                i0, i1 = int(np.floor((x - hw) / VOXEL)) + 1, int(np.ceil((x + hw) / VOXEL)) + 1
                k0, k1 = int(np.floor((z - hw) / VOXEL)) + 1, int(np.ceil((z + hw) / VOXEL)) + 1
                j1 = jt + int(np.ceil(hh / VOXEL))
                if grid[i0:i1, jt:j1, k0:k1].any():
                    continue
                seen.add(key)
                out.append((float(x), float(top), float(z)))
    return np.asarray(out, np.float32).reshape(-1, 3)
