"""The 0.25 m navigation grid of a kitchen (docs/design.md §1), derived once at load in NumPy.

A cell is *free* when the agent's footprint — a column of radius ``AGENT_RADIUS`` from the
floor up to ``AGENT_HEIGHT`` — touches no occupied voxel; it is *navigable* when it is free and
4-connected to the start cell (the agent only moves along the grid axes).  Geodesic distances are
breadth-first over navigable cells, one cell = 0.25 m.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from gtajax.world.spec import AGENT_HEIGHT, AGENT_RADIUS, CELL, VOXEL
from gtajax.world.voxelize import Voxels

# Cell moves for yaw index 0..3 (yaw 0 looks along +z, 90 along +x, ...): (di, dj) on (x, z).
YAW_STEPS = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]], np.int64)


def grid_shape(size_x: float, size_z: float) -> tuple[int, int]:
    return int(np.floor(size_x / CELL + 1e-6)), int(np.floor(size_z / CELL + 1e-6))


def free_cells(vox: Voxels, size_x: float, size_z: float) -> np.ndarray:
    """bool [ncx, ncz]: the footprint column around the cell centre holds no occupied voxel."""
    ncx, ncz = grid_shape(size_x, size_z)
    # Occupied anywhere in the column y ∈ [0, AGENT_HEIGHT): voxel layers 1 … (floor is layer 0).
    top = int(round(AGENT_HEIGHT / VOXEL))
    column = (vox.grid[:, 1 : 1 + top, :] > 0).any(axis=1)  # [nx, nz] incl. shell
    ix, iz = np.nonzero(column)
    # voxel (i, k) spans local [(i-1)v, i v) in x, same in z
    x0 = (ix - 1) * VOXEL
    z0 = (iz - 1) * VOXEL
    free = np.ones((ncx, ncz), bool)
    r = AGENT_RADIUS
    cx = (np.arange(ncx) + 0.5) * CELL
    cz = (np.arange(ncz) + 0.5) * CELL
    for i in range(ncx):
        # only voxels near this column of cells matter
        near = (x0 < cx[i] + r) & (x0 + VOXEL > cx[i] - r)
        if not near.any():
            continue
        vx0, vz0 = x0[near], z0[near]
        dx = np.maximum(np.maximum(vx0 - cx[i], 0.0), cx[i] - (vx0 + VOXEL))
        for j in range(ncz):
            dz = np.maximum(np.maximum(vz0 - cz[j], 0.0), cz[j] - (vz0 + VOXEL))
            if np.any(dx * dx + dz * dz < r * r - 1e-12):
                free[i, j] = False
    return free


def connected_from(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """bool mask of the cells 4-connected to ``start`` through free cells."""
    dist = bfs_distances(free, start)
    return dist >= 0


def bfs_distances(nav: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Geodesic distance in cells from ``start`` over ``nav`` (4-connected); -1 where unreachable."""
    ncx, ncz = nav.shape
    dist = np.full(nav.shape, -1, np.int64)
    if not nav[start]:
        return dist
    dist[start] = 0
    q = deque([start])
    while q:
        i, j = q.popleft()
        for di, dj in YAW_STEPS:
            a, b = i + di, j + dj
            if 0 <= a < ncx and 0 <= b < ncz and nav[a, b] and dist[a, b] < 0:
                dist[a, b] = dist[i, j] + 1
                q.append((a, b))
    return dist


def all_pairs_distances(nav: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Geodesic distance in cells between every pair of ``cells`` over ``nav`` (4-connected):
    int64 ``[N, N]``, -1 where unreachable; row ``i`` equals ``bfs_distances(nav, cells[i])`` at
    ``cells``.  Every source's BFS at once: a wave reaches the free neighbours of the last one
    (one gather over the four neighbours), not N Python BFS loops."""
    n = len(cells)
    index = -np.ones(nav.shape, np.int64)
    index[cells[:, 0], cells[:, 1]] = np.arange(n)
    ncx, ncz = nav.shape
    nbr = np.full((n, len(YAW_STEPS)), n, np.int64)  # n = "no neighbour" (a column of False)
    for y, (di, dj) in enumerate(YAW_STEPS):
        a, b = cells[:, 0] + di, cells[:, 1] + dj
        ok = (a >= 0) & (a < ncx) & (b >= 0) & (b < ncz)
        ok[ok] &= nav[a[ok], b[ok]]
        nbr[ok, y] = index[a[ok], b[ok]]
    dist = np.full((n, n), -1, np.int64)
    np.fill_diagonal(dist, 0)
    frontier = np.eye(n, dtype=bool)
    d = 0
    while frontier.any():
        d += 1
        padded = np.concatenate([frontier, np.zeros((n, 1), bool)], axis=1)
        frontier = padded[:, nbr].any(axis=2) & (dist < 0)
        dist[frontier] = d
    return dist


def move_table(nav: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """int32 [N, 4]: index (into ``cells``) reached by MoveAhead at each yaw; itself when blocked."""
    index = -np.ones(nav.shape, np.int64)
    index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    out = np.empty((len(cells), 4), np.int32)
    ncx, ncz = nav.shape
    for y, (di, dj) in enumerate(YAW_STEPS):
        a = cells[:, 0] + di
        b = cells[:, 1] + dj
        ok = (a >= 0) & (a < ncx) & (b >= 0) & (b < ncz)
        tgt = np.where(ok, index[np.clip(a, 0, ncx - 1), np.clip(b, 0, ncz - 1)], -1)
        out[:, y] = np.where(tgt >= 0, tgt, np.arange(len(cells)))
    return out
