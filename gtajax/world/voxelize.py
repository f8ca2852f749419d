"""Voxelization of a kitchen description into a 3D grid of material ids (docs/design.md §1).

The grid covers the room ``[0, X] × [0, H] × [0, Z]`` plus a one-voxel shell on every side
holding the outer walls, the floor and the ceiling, so that every ray cast from inside the room
hits something.  Voxel ``(i, j, k)`` spans ``[(i - 1)·v, i·v) × …`` in local metres
(``v = VOXEL``); ``grid_origin = (-v, -v, -v)``.  Material id 0 is empty space; ids ``1…M`` index
``Voxels.materials[id - 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtajax.world.materials import Material
from gtajax.world.spec import VOXEL, KitchenError, KitchenSpec


@dataclass(frozen=True)
class Voxels:
    grid: np.ndarray  # uint8 [nx, ny, nz], material id (0 = empty)
    materials: tuple[Material, ...]  # id - 1 -> material
    rgb: np.ndarray  # uint8 [M + 1, 3], row 0 unused (empty)
    class_id: np.ndarray  # int32 [M + 1], row 0 = -1
    origin: np.ndarray  # float32 [3], local coordinates of voxel (0, 0, 0)'s min corner
    voxel: float = VOXEL

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.grid.shape)  # type: ignore[return-value]


def box_voxel_range(lo, hi, voxel: float = VOXEL) -> tuple[slice, slice, slice]:
    """Voxels whose centres lie inside the box [lo, hi) (local metres, shell offset included)."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    # voxel index i has centre (i - 0.5) * v; inside when lo <= centre < hi
    a = np.ceil(lo / voxel + 0.5 - 1e-9).astype(int)
    b = np.ceil(hi / voxel + 0.5 - 1e-9).astype(int)
    # A box thinner than a voxel (a door leaf, a burner) keeps the voxel holding its centre.
    thin = b <= a
    c = np.floor((lo + hi) / (2 * voxel) + 1).astype(int)
    a = np.where(thin, c, a)
    b = np.where(thin, c + 1, b)
    return tuple(slice(int(x), int(y)) for x, y in zip(a, b))  # type: ignore[return-value]


def voxelize(spec: KitchenSpec) -> Voxels:
    """Rasterize the spec's boxes (in file order; later boxes overwrite earlier ones)."""
    names: list[str] = []
    for n in (spec.floor, spec.wall, spec.ceiling, *(b.material for b in spec.boxes)):
        if n not in names:
            names.append(n)
    missing = [n for n in names if n not in spec.materials]
    if missing:
        raise KitchenError(f"kitchen {spec.source}: unknown material {missing[0]!r}")
    if len(names) > 250:
        raise KitchenError(f"kitchen {spec.source}: {len(names)} materials, at most 250 allowed")
    mats = tuple(spec.materials[n] for n in names)
    mid = {n: i + 1 for i, n in enumerate(names)}

    nx = int(round(spec.size[0] / VOXEL)) + 2
    ny = int(round(spec.height / VOXEL)) + 2
    nz = int(round(spec.size[1] / VOXEL)) + 2
    grid = np.zeros((nx, ny, nz), np.uint8)
    grid[0, :, :] = grid[-1, :, :] = mid[spec.wall]
    grid[:, :, 0] = grid[:, :, -1] = mid[spec.wall]
    grid[:, 0, :] = mid[spec.floor]
    grid[:, -1, :] = mid[spec.ceiling]
    for b in spec.boxes:
        sx, sy, sz = box_voxel_range(b.lo, b.hi)
        grid[sx, sy, sz] = mid[b.material]

    rgb = np.zeros((len(mats) + 1, 3), np.uint8)
    cls = np.full((len(mats) + 1,), -1, np.int32)
    for i, m in enumerate(mats):
        rgb[i + 1] = m.rgb
        cls[i + 1] = m.class_id
    origin = np.full((3,), -VOXEL, np.float32)
    return Voxels(grid=grid, materials=mats, rgb=rgb, class_id=cls, origin=origin)
