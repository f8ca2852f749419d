"""Everything the step needs about one kitchen at one resolution, derived once at load.

``build_scene(kitchen, resolution)`` adds to a loaded kitchen (``gtajax.world.kitchen``):

- the placement slots ``P_s`` — candidate slots from which success is possible (some navigable
  pose within 1.0 m sees them, docs/design.md §1);
- the per-pose visibility bitmask ``in(obs_view, p)`` over ``P_s`` (docs/design.md §2);
- the geodesic shortest path from the start to the nearest cell from which success is possible,
  per slot and target category (SPL's ``l_i``, docs/design.md §5): success needs the camera within
  1.0 m of the object's *centre*, which sits half the object's height above the slot;
- the geodesic distance from *every* cell to the nearest success cell, per slot and category
  (the optional distance-reduction reward shaping of AllenAct's ObjectNav configs);
- the per-pose cache of the static render (depth and packed colour+class per pixel).

``build_scene`` always builds; :func:`gtajax.bank_cache.cached_scene` (what the bank uses) reads
the same scene from the disk cache where a valid entry exists, bit for bit.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render.camera import POSES_PER_CELL, check_resolution
from gtajax.render.raycast import distance_table, pad_rows
from gtajax.render.static import StaticTables, pose_rays, render_static_poses, shape_free, static_tables
from gtajax.render.visibility import SLOT_LIFT, SUCCESS_DISTANCE, slot_visibility
from gtajax.uncertainty import distance
from gtajax.world import navigation, objects
from gtajax.world.kitchen import Kitchen, load_kitchen
from gtajax.world.materials import CLASS_ID
from gtajax.world.spec import CAMERA_HEIGHT, CELL, KitchenError


@dataclass
class Scene:
    kitchen: Kitchen
    resolution: int
    cams: np.ndarray  # float32 [N, 3] camera position per navigable cell
    slots: np.ndarray  # float32 [S, 3] P_s: (x, surface y, z)
    visible: np.ndarray  # bool [N·16, S] in(obs_view, p) per pose (cell·16 + yaw·4 + pitch)
    success_cells: np.ndarray  # bool [N, S] cells from which any category at the slot can succeed
    success_by_category: np.ndarray  # bool [7, N, S] the same per target category
    shortest: np.ndarray  # float32 [S, 7] metres from the start to the nearest success cell, per category
    goal_distance: np.ndarray  # float32 [N, S, 7] metres from each cell to the nearest success cell
    static: StaticTables
    cache_depth: jax.Array | None  # float32 [N·16, P]
    cache_rgbc: jax.Array | None  # uint32 [N·16, P]
    build_seconds: float = 0.0  # seconds to build it (or to read it from the bank cache)
    from_cache: bool = False  # read from the bank cache (gtajax.bank_cache), not built here

    @property
    def name(self) -> str:
        return self.kitchen.name

    @property
    def num_poses(self) -> int:
        return len(self.cams) * POSES_PER_CELL

    def pose_index(self, cell: int, yaw: int, pitch: int) -> int:
        return (cell * camera.NUM_YAWS + yaw) * camera.NUM_PITCHES + pitch

    def cell_index(self, i: int, j: int) -> int:
        """Index of navigable cell (i, j); KitchenError if it is off the navigable grid."""
        hit = np.nonzero((self.kitchen.cells[:, 0] == i) & (self.kitchen.cells[:, 1] == j))[0]
        if len(hit) == 0:
            ncx, ncz = self.kitchen.navigable.shape
            raise KitchenError(
                f"pose cell ({i}, {j}) is not navigable in {self.name} (grid {ncx}×{ncz}, "
                f"{len(self.kitchen.cells)} navigable cells)"
            )
        return int(hit[0])

    @property
    def cache_bytes(self) -> int:
        if self.cache_depth is None:
            return 0
        return int(self.cache_depth.nbytes + self.cache_rgbc.nbytes)


CHUNKS_PER_BLOCK = 8  # render_static_poses' chunks per compiled call of the cache build (few poses of padding)
MIN_BLOCK_POSES = 64  # ... and at least this many poses per call (at 128 px a chunk is one pose)


def _build_cache(st: StaticTables, cams, resolution: int):
    """The per-pose static render, ``(depth [N·16, P], rgbc [N·16, P])``, in blocks of a fixed
    number of poses (the last padded with copies of its last pose) through the kitchen's
    :func:`gtajax.render.static.shape_free` tables: one compile per size class of kitchen and
    resolution, not one per kitchen.  Each ray's result is its own, whatever block it is in."""
    chunk = max(1, 16384 // (resolution * resolution))
    block = chunk * max(CHUNKS_PER_BLOCK, -(-MIN_BLOCK_POSES // chunk))
    st = shape_free(st)
    n = len(cams) * POSES_PER_CELL
    size = n + (-n) % block
    all_cams = pad_rows(np.repeat(cams, POSES_PER_CELL, axis=0), size)
    dir_index = pad_rows(np.tile(np.arange(POSES_PER_CELL, dtype=np.int32), len(cams)), size)
    parts = [_render_block(st, jnp.asarray(all_cams[i : i + block]), jnp.asarray(dir_index[i : i + block]),
                           resolution, chunk) for i in range(0, size, block)]
    return tuple(jnp.concatenate([p[k] for p in parts])[:n] for k in range(2))


@functools.partial(jax.jit, static_argnames=("resolution", "chunk"))
def _render_block(st: StaticTables, cams, dir_index, resolution: int, chunk: int):
    return render_static_poses(st, cams, dir_index, pose_rays(resolution), chunk=chunk)


def goal_distances(kitchen: Kitchen, by_cat: np.ndarray) -> np.ndarray:
    """Metres from every navigable cell to the nearest cell of ``by_cat[c, :, s]``: ``[N, S, 7]``.

    All-pairs BFS over the (connected) navigable cells, then a masked minimum per category.
    """
    d = navigation.all_pairs_distances(kitchen.navigable, kitchen.cells).astype(np.float64)  # [N, N] cells
    d[d < 0] = np.inf
    out = np.empty((len(d), by_cat.shape[2], by_cat.shape[0]))
    for c in range(by_cat.shape[0]):
        out[:, :, c] = np.where(by_cat[c][None], d[:, :, None], np.inf).min(axis=1)
    return out * CELL


_distance = jax.jit(distance)  # one compile per kitchen shape, not one per eager primitive


def build_scene(kitchen: Kitchen | str, resolution: int = 32, cache: bool = True) -> Scene:
    resolution = check_resolution(resolution)
    if not isinstance(kitchen, Kitchen):
        kitchen = load_kitchen(kitchen)
    t0 = time.perf_counter()
    vox = kitchen.voxels
    table = distance_table(vox.grid)
    st = static_tables(table, vox.rgb, vox.class_id, vox.origin, vox.voxel, CLASS_ID["floor"])
    xz = kitchen.cell_centres()
    cams = np.stack([xz[:, 0], np.full(len(xz), CAMERA_HEIGHT, np.float32), xz[:, 1]], 1).astype(np.float32)

    cand = kitchen.candidate_slots
    points = cand + np.array([0.0, SLOT_LIFT, 0.0], np.float32)
    vis = slot_visibility(st.table, vox.origin, vox.voxel, cams, points)  # [N, 16, S]
    seen = vis.any(axis=1)  # [N, S]
    lift = np.asarray(objects.SIZES[:, 1] / 2, np.float32)  # object centre above the surface
    centres = cand[None, :, :] + np.stack([np.zeros(7), lift, np.zeros(7)], 1)[:, None, :].astype(np.float32)
    # [7, N, S], by the env's own distance (uncertainty.distance), so P_s and the env's success agree
    dist = np.asarray(_distance(centres[:, None, :, :], cams[None, :, None, :]))
    by_cat = seen[None] & (dist <= SUCCESS_DISTANCE)
    # P_s: slots where every category can succeed (all seven are placed every episode)
    keep = by_cat.any(axis=1).all(axis=0)
    if not keep.any():
        raise KitchenError(f"kitchen {kitchen.spec.source}: no slot is reachable (success impossible everywhere)")
    cand, vis, by_cat = cand[keep], vis[:, :, keep], by_cat[:, :, keep]

    goal = goal_distances(kitchen, by_cat)  # [N, S, 7]
    shortest = goal[kitchen.start_cell]  # [S, 7]

    cache_depth = cache_rgbc = None
    if cache:
        cache_depth, cache_rgbc = _build_cache(st, cams, resolution)
        cache_depth.block_until_ready()
    return Scene(
        kitchen=kitchen,
        resolution=resolution,
        cams=cams,
        slots=cand,
        visible=vis.reshape(-1, vis.shape[-1]),
        success_cells=by_cat.any(axis=0),
        success_by_category=by_cat,
        shortest=shortest.astype(np.float32),
        goal_distance=goal.astype(np.float32),
        static=st,
        cache_depth=cache_depth,
        cache_rgbc=cache_rgbc,
        build_seconds=time.perf_counter() - t0,
    )
