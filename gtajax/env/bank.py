"""A bank of kitchens stacked into fixed-shape device arrays, so mixed batches vmap.

Poses of all kitchens are numbered globally (``pose = pose_offset[k] + cell·16 + yaw·4 +
pitch``), cells likewise; slots are padded to ``S_max`` with a mask.  Each kitchen's scene
comes from the disk cache of built kitchens where it holds one (:mod:`gtajax.bank_cache`).  The bank is an argument of
the jitted step (a pytree), never a closure constant: hundreds of MB of cache must not be baked
into the compiled program.
"""

from __future__ import annotations

import concurrent.futures
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gtajax import bank_cache, progress
from gtajax.env.splits import split_kitchens
from gtajax.scene import Scene, build_scene
from gtajax.world.objects import NUM_CATEGORIES
from gtajax.world.spec import KitchenError


class Bank(NamedTuple):
    cache_rgbc: jax.Array  # uint32 [T_poses, P]
    cache_depth: jax.Array  # float32 [T_poses, P]
    cams: jax.Array  # float32 [T_cells, 3]
    moves: jax.Array  # int32 [T_cells, 4] global cell reached by MoveAhead per yaw
    cell_kitchen: jax.Array  # int32 [T_cells]
    start_cell: jax.Array  # int32 [K] global
    start_yaw: jax.Array  # int32 [K]
    slots: jax.Array  # float32 [K, S_max, 3]
    slot_mask: jax.Array  # bool [K, S_max]
    num_slots: jax.Array  # int32 [K]
    visible: jax.Array  # bool [T_poses, S_max]
    shortest: jax.Array  # float32 [K, S_max, 7] metres (SPL's l_i per target slot and category)
    goal_distance: jax.Array  # float32 [T_cells, S_max, 7] metres to the nearest success cell (shaping)


def split_bank(split: str, kitchens, scenes: str, resolution: int) -> tuple[Bank, list[Scene]]:
    """The bank of ``kitchens`` (names, paths or specs), or of the split's kitchen set from
    ``scenes`` when none are given: what an env of that config draws from."""
    return build_bank(list(kitchens) or split_kitchens(split, scenes), resolution)


def build_scenes(kitchens: list, resolution: int, disk_cache: bool = True) -> list[Scene]:
    """The scenes of ``kitchens`` (``Scene`` s are taken as they are), from the bank cache
    (:mod:`gtajax.bank_cache`) where ``disk_cache``, with progress over the kitchens
    (:mod:`gtajax.progress`: a bar on a terminal, plain lines in the commands' quiet mode)."""
    folder = bank_cache.cache_dir() if disk_cache else None
    where = f"bank cache {folder}" if folder else "bank cache off"
    progress.say(f"kitchens: {len(kitchens)} at {resolution} px ({where})")

    def one(k) -> Scene:
        if isinstance(k, Scene):
            return k
        if folder is not None:
            return bank_cache.cached_scene(k, resolution, folder=folder)
        return build_scene(k, resolution)

    scenes: list = [None] * len(kitchens)
    built, t0 = 0, time.perf_counter()
    # one kitchen per core at a time: a build is mostly XLA compiles and raycasts, which run
    # outside the GIL (the scenes and the cache files are the same as one after the other)
    workers = max(1, min(len(kitchens), os.cpu_count() or 1))
    pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="gtajax-build")
    try:
        with progress.task("kitchens", total=len(kitchens), unit="kitchen") as task:
            futures = {pool.submit(one, k): i for i, k in enumerate(kitchens)}
            for f in concurrent.futures.as_completed(futures):
                s = scenes[futures[f]] = f.result()
                built += not s.from_cache
                how = "from the cache" if s.from_cache else "built"
                task.advance(f"{s.name} {how} in {s.build_seconds:.1f}s", postfix=f"{s.name} {how}")
    finally:  # a bad kitchen or Ctrl-C: the kitchens not yet started are not built
        pool.shutdown(wait=True, cancel_futures=True)
    progress.say(f"kitchens: {len(scenes)} ready in {time.perf_counter() - t0:.1f}s "
                 f"({built} built, {len(scenes) - built} from the cache)")
    return scenes


def build_bank(kitchens: list, resolution: int, disk_cache: bool = True) -> tuple[Bank, list[Scene]]:
    """The bank of ``kitchens`` (names, paths, specs, ``Kitchen`` s or ``Scene`` s) at
    ``resolution``; each kitchen's scene from the bank cache where ``disk_cache`` (see
    :func:`build_scenes`)."""
    scenes = build_scenes(list(kitchens), resolution, disk_cache)
    for s in scenes:
        if len(s.slots) < NUM_CATEGORIES:
            raise KitchenError(f"kitchen {s.name} has {len(s.slots)} slots; at least {NUM_CATEGORIES} are needed")
        if s.resolution != resolution:
            raise ValueError(f"scene {s.name} was built at {s.resolution} px, bank wants {resolution}")
    s_max = max(len(s.slots) for s in scenes)
    cell_off = np.cumsum([0] + [len(s.cams) for s in scenes])
    k = len(scenes)
    slots = np.zeros((k, s_max, 3), np.float32)
    mask = np.zeros((k, s_max), bool)
    shortest = np.zeros((k, s_max, NUM_CATEGORIES), np.float32)
    vis, goal = [], []
    for i, s in enumerate(scenes):
        n = len(s.slots)
        slots[i, :n] = s.slots
        mask[i, :n] = True
        shortest[i, :n] = s.shortest
        v = np.zeros((s.num_poses, s_max), bool)
        v[:, :n] = s.visible
        vis.append(v)
        g = np.zeros((len(s.cams), s_max, NUM_CATEGORIES), np.float32)
        g[:, :n] = s.goal_distance
        goal.append(g)
    bank = Bank(
        cache_rgbc=jnp.concatenate([s.cache_rgbc for s in scenes]),
        cache_depth=jnp.concatenate([s.cache_depth for s in scenes]),
        cams=jnp.asarray(np.concatenate([s.cams for s in scenes])),
        moves=jnp.asarray(np.concatenate([s.kitchen.moves + cell_off[i] for i, s in enumerate(scenes)]).astype(np.int32)),
        cell_kitchen=jnp.asarray(np.concatenate([np.full(len(s.cams), i, np.int32) for i, s in enumerate(scenes)])),
        start_cell=jnp.asarray(np.array([cell_off[i] + s.kitchen.start_cell for i, s in enumerate(scenes)], np.int32)),
        start_yaw=jnp.asarray(np.array([s.kitchen.start_yaw for s in scenes], np.int32)),
        slots=jnp.asarray(slots),
        slot_mask=jnp.asarray(mask),
        num_slots=jnp.asarray(mask.sum(1).astype(np.int32)),
        visible=jnp.asarray(np.concatenate(vis)),
        shortest=jnp.asarray(shortest),
        goal_distance=jnp.asarray(np.concatenate(goal)),
    )
    return bank, scenes
