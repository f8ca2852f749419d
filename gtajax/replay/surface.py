"""A kitchen's surface as few boxes (numpy): the voxels with an empty 6-neighbour, runs of one
material along ``x`` then equal runs stacked along ``z`` merged into one box each (an exact
cover; about 1,300 boxes for a kitchen)."""

from __future__ import annotations

import numpy as np

from gtajax.world.materials import CLASS_ID


def surface_voxels(voxels, skip_classes=("ceiling",)):
    """bool [nx, ny, nz]: the occupied voxels with an empty 6-neighbour (the grid's outside counts
    as occupied), without the ``skip_classes`` (the ceiling would hide the room from above)."""
    g = np.asarray(voxels.grid)
    occ = g > 0
    p = np.pad(occ, 1, constant_values=True)
    open_nb = np.zeros_like(occ)
    for ax in range(3):
        for d in (0, 2):
            sl = [slice(1, n + 1) for n in occ.shape]
            sl[ax] = slice(d, d + occ.shape[ax])
            open_nb |= ~p[tuple(sl)]
    cls = np.asarray(voxels.class_id)[g]
    return occ & open_nb & ~np.isin(cls, [CLASS_ID[c] for c in skip_classes])


def surface_boxes(voxels, skip_classes=("ceiling",)):
    """(mins float32 [B, 3], sizes float32 [B, 3], material id int [B]) covering exactly the
    surface voxels: runs of one material along x, then equal runs stacked along z, merged into
    one box each (a wall or a floor becomes a few rows instead of thousands of voxels)."""
    g = np.asarray(voxels.grid)
    m = np.where(surface_voxels(voxels, skip_classes), g, 0).transpose(1, 2, 0)  # [y, z, x]
    ny, nz, nx = m.shape
    flat = m.reshape(-1, nx)
    prev = np.concatenate([np.zeros((flat.shape[0], 1), flat.dtype), flat[:, :-1]], axis=1)
    starts = (flat != prev) & (flat > 0)
    row, x0 = np.nonzero(starts)
    # a run ends before the next change of value along the row
    nxt = np.concatenate([flat[:, 1:], np.zeros((flat.shape[0], 1), flat.dtype)], axis=1)
    ends_r, x1 = np.nonzero((flat != nxt) & (flat > 0))  # same order as the starts
    assert np.array_equal(row, ends_r)
    mat = flat[row, x0].astype(np.int64)
    y, z = row // nz, row % nz
    # merge runs with the same (y, x0, x1, material) at consecutive z
    order = np.lexsort((z, mat, x1, x0, y))
    y, z, x0, x1, mat = y[order], z[order], x0[order], x1[order], mat[order]
    same = np.r_[False, (y[1:] == y[:-1]) & (x0[1:] == x0[:-1]) & (x1[1:] == x1[:-1]) & (mat[1:] == mat[:-1])
                 & (z[1:] == z[:-1] + 1)]
    group = np.cumsum(~same) - 1
    first = np.nonzero(~same)[0]
    z1 = np.maximum.reduceat(z, first) if len(first) else z
    y, z0, x0, x1, mat = y[first], z[first], x0[first], x1[first], mat[first]
    assert group[-1] + 1 == len(first) if len(first) else True
    v = voxels.voxel
    lo = np.asarray(voxels.origin, np.float64) + v * np.stack([x0, y, z0], axis=1)
    size = v * np.stack([x1 - x0 + 1, np.ones_like(y), z1 - z0 + 1], axis=1)
    return lo.astype(np.float32), size.astype(np.float32), mat
