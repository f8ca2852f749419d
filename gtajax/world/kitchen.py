"""A loaded kitchen: its spec, voxels, navigation grid and candidate slots (NumPy, once at load).

``load_kitchen("kitchen_03")`` loads a built-in kitchen; ``load_kitchen("path/to/file.json")``
a user's file.  Everything here is resolution-independent and free of rendering; the render
layer adds visibility and the per-pose cache on top (``gtajax.scene``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtajax.world import kitchen_file, navigation, slots
from gtajax.world.spec import CELL, KitchenError, KitchenSpec
from gtajax.world.voxelize import Voxels, voxelize


@dataclass(frozen=True)
class Kitchen:
    spec: KitchenSpec
    voxels: Voxels
    free: np.ndarray  # bool [ncx, ncz]
    navigable: np.ndarray  # bool [ncx, ncz]: free and connected to the start
    cells: np.ndarray  # int64 [N, 2] navigable cells (i, j), row-major order
    start_cell: int  # index into ``cells``
    start_yaw: int  # 0..3
    moves: np.ndarray  # int32 [N, 4]: MoveAhead target per yaw (itself when blocked)
    candidate_slots: np.ndarray  # float32 [S, 3]

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def navigable_area(self) -> float:
        return float(self.navigable.sum() * CELL * CELL)

    @property
    def floor_area(self) -> float:
        return float(self.spec.size[0] * self.spec.size[1])

    def cell_centres(self) -> np.ndarray:
        """float32 [N, 2]: (x, z) local metres of the navigable cells."""
        return ((self.cells + 0.5) * CELL).astype(np.float32)


def build_kitchen(spec: KitchenSpec) -> Kitchen:
    vox = voxelize(spec)
    free = navigation.free_cells(vox, *spec.size)
    sx, sz, yaw = spec.start
    start = (int(np.floor(sx / CELL)), int(np.floor(sz / CELL)))
    ncx, ncz = free.shape
    if not (0 <= start[0] < ncx and 0 <= start[1] < ncz) or not free[start]:
        raise KitchenError(
            f"kitchen {spec.source}: start ({sx}, {sz}) is not on a navigable cell "
            f"(free cells: {int(free.sum())})"
        )
    navigable = navigation.connected_from(free, start)
    cells = np.argwhere(navigable)
    start_index = int(np.nonzero((cells[:, 0] == start[0]) & (cells[:, 1] == start[1]))[0][0])
    return Kitchen(
        spec=spec,
        voxels=vox,
        free=free,
        navigable=navigable,
        cells=cells,
        start_cell=start_index,
        start_yaw=int(round(yaw / 90.0)) % 4,
        moves=navigation.move_table(navigable, cells),
        candidate_slots=slots.candidate_slots(spec, vox),
    )


def _resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".json" or p.exists():
        if not p.exists():
            raise KitchenError(f"kitchen file {p} does not exist")
        return p
    return kitchen_file.builtin_kitchen_path(str(name_or_path))


@functools.lru_cache(maxsize=64)
def _load(path: str) -> Kitchen:
    return build_kitchen(kitchen_file.load_kitchen_file(path))


def load_kitchen(name_or_path: str | Path) -> Kitchen:
    """A built-in kitchen by name (``kitchen_01`` …) or a kitchen file by path; cached."""
    if isinstance(name_or_path, KitchenSpec):
        return build_kitchen(name_or_path)
    return _load(str(_resolve(name_or_path).resolve()))
