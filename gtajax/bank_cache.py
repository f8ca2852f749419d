"""Built kitchens cached on disk: what ``build_scene`` derives from a kitchen, kept across processes.

Building a kitchen's :class:`~gtajax.scene.Scene` — slot visibility, ``P_s``, the geodesic
distances and the per-pose render cache — takes 3–7 s per kitchen here (≈ 15 small XLA compiles
and the renders of every pose), and every process did it again although the result depends only
on the kitchen, the resolution and the code.  The bank (:func:`gtajax.env.bank.build_bank`: the
commands, ``ObjectNavEnv.default_params``, ``gymnasium.make``) now takes each kitchen's scene from
this cache and builds only what is missing.

- Where: ``$XDG_CACHE_HOME/gtajax/banks`` (``~/.cache/gtajax/banks``), beside the compile cache
  (:mod:`gtajax.compile_cache`).  ``GTAJAX_BANK_CACHE=0`` turns it off, ``=<folder>`` moves it.
  The tests point it at a per-session temporary folder (``tests/conftest.py``).
- Key: SHA-256 of the kitchen's content as ``build_scene`` reads it (voxel grid, materials'
  colours and classes, origin, navigable grid and cells, start cell, candidate slots — parsed
  from the kitchen file, so the file's content), the resolution, the bytes of the code that
  derives it (``gtajax/world``, ``gtajax/render``, ``gtajax/scene.py``, ``gtajax/env/bank.py``,
  ``gtajax/uncertainty.py``, this module), the JAX, jaxlib and NumPy versions, the backend and
  device kind and the ``XLA_FLAGS`` (other than the host device count).  Any change there is
  another key: the old entry is never read again (when a new one is written, the two most
  recently used entries of other keys of that kitchen stay — another backend, another checkout —
  and older ones are removed).
- Entry: one ``<kitchen>-<res>px-<key>.npz`` (``np.savez``, read with ``allow_pickle=False``: no
  pickles) holding the scene's arrays, the key and a SHA-256 over every array's name, dtype,
  shape and bytes.  An entry that cannot be read, is of another key, lacks an array, has
  inconsistent shapes or fails the checksum is rebuilt and replaced, never used.
- Writes: a temporary file in the same folder, then ``os.replace``: a reader sees the old entry
  or the new one, never half of one, so two processes building the same kitchen at once are
  safe (both build; the last rename wins; both entries are equal).  An unwritable folder means
  no cache, not a failure.

A scene from the cache is bit-identical to a fresh build (``tests/test_bank_cache.py``).
Sizes: the pose cache dominates, 8 bytes per pixel per pose — about 15 MB per kitchen at 32 px,
150 MB for the ten training kitchens.
"""

from __future__ import annotations

import functools
import glob
import hashlib
import json
import os
import re
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np

from gtajax.atomic import atomic_write
from gtajax.compile_cache import folder_from_env
from gtajax.render.camera import POSES_PER_CELL, check_resolution
from gtajax.render.static import static_tables
from gtajax.scene import Scene, build_scene
from gtajax.world.kitchen import Kitchen, load_kitchen
from gtajax.world.materials import CLASS_ID

FORMAT = 1
ENV = "GTAJAX_BANK_CACHE"
_PKG = Path(__file__).resolve().parent
# the code whose result is cached: a change in any of these files is a new key
CODE = ("world", "render", "scene.py", "env/bank.py", "uncertainty.py", "bank_cache.py")
ARRAYS = ("cams", "slots", "visible", "success_cells", "success_by_category", "shortest", "goal_distance",
          "table", "cache_depth", "cache_rgbc")
TMP_MAX_AGE = 3600.0  # seconds: older temporary files are left-overs of killed writers
KEEP_OTHERS = 2  # entries of other keys kept per kitchen and resolution (most recently used)


def cache_dir() -> str | None:
    """The bank cache's folder, or None when ``GTAJAX_BANK_CACHE`` turns it off."""
    return folder_from_env(ENV, "banks")


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of the source files that build a scene (their paths and bytes)."""
    h = hashlib.sha256()
    files = []
    for part in CODE:
        p = _PKG / part
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    for f in files:
        h.update(str(f.relative_to(_PKG)).encode() + b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _platform() -> dict:
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if not f.startswith("--xla_force_host_platform_device_count"))
    d = jax.devices()[0]
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "numpy": np.__version__,
            "backend": d.platform, "device": getattr(d, "device_kind", ""), "xla_flags": flags}


def _hash_arrays(h, named) -> None:
    for name, a in named:
        a = np.ascontiguousarray(a)
        h.update(f"{name}|{a.dtype.str}|{a.shape}\0".encode())
        h.update(a.data if a.size else b"")


def kitchen_digest(kitchen) -> str:
    """SHA-256 of what ``build_scene`` reads from a loaded kitchen (its file's content, parsed)."""
    v = kitchen.voxels
    h = hashlib.sha256()
    _hash_arrays(h, [("grid", v.grid), ("rgb", v.rgb), ("class_id", v.class_id),
                     ("origin", np.asarray(v.origin, np.float32)), ("voxel", np.float64(v.voxel)),
                     ("navigable", kitchen.navigable), ("cells", kitchen.cells),
                     ("start_cell", np.int64(kitchen.start_cell)), ("candidate_slots", kitchen.candidate_slots)])
    return h.hexdigest()


def scene_key(kitchen, resolution: int) -> str:
    desc = {"format": FORMAT, "kitchen": kitchen_digest(kitchen), "resolution": int(resolution),
            "code": code_digest(), **_platform()}
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()


def _stem(kitchen, resolution: int) -> str:
    return f"{re.sub(r'[^A-Za-z0-9_.-]', '_', kitchen.name)[:64]}-{int(resolution)}px"


def entry_path(kitchen, resolution: int, folder: str | None = None) -> str | None:
    folder = cache_dir() if folder is None else folder
    if folder is None:
        return None
    return os.path.join(folder, f"{_stem(kitchen, resolution)}-{scene_key(kitchen, resolution)[:32]}.npz")


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    _hash_arrays(h, [(k, arrays[k]) for k in ARRAYS])
    return h.hexdigest()


def _scene_arrays(scene) -> dict:
    return {"cams": scene.cams, "slots": scene.slots, "visible": scene.visible,
            "success_cells": scene.success_cells, "success_by_category": scene.success_by_category,
            "shortest": scene.shortest, "goal_distance": scene.goal_distance,
            "table": np.asarray(scene.static.table), "cache_depth": np.asarray(scene.cache_depth),
            "cache_rgbc": np.asarray(scene.cache_rgbc)}


def _consistent(a: dict, kitchen, resolution: int) -> bool:
    n, s = len(kitchen.cells), len(a["slots"])
    want = {"cams": ((n, 3), np.float32), "slots": ((s, 3), np.float32),
            "visible": ((n * POSES_PER_CELL, s), np.bool_), "success_cells": ((n, s), np.bool_),
            "success_by_category": ((7, n, s), np.bool_), "shortest": ((s, 7), np.float32),
            "goal_distance": ((n, s, 7), np.float32), "table": (tuple(kitchen.voxels.grid.shape), np.uint8),
            "cache_depth": ((n * POSES_PER_CELL, resolution * resolution), np.float32),
            "cache_rgbc": ((n * POSES_PER_CELL, resolution * resolution), np.uint32)}
    return all(a[k].shape == shape and a[k].dtype == dtype for k, (shape, dtype) in want.items())


def read_entry(path: str, key: str, kitchen, resolution: int) -> dict | None:
    """The arrays of a valid entry at ``path`` for ``key``, or None (missing, unreadable, another
    key, incomplete, inconsistent or a failed checksum)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if set(z.files) != {*ARRAYS, "_key", "_checksum", "_format"}:
                return None
            if str(z["_key"]) != key or int(z["_format"]) != FORMAT:
                return None
            arrays = {k: z[k] for k in ARRAYS}
            stored = str(z["_checksum"])
    except Exception:  # noqa: BLE001 - any unreadable file (missing, truncated, not a zip, bad CRC) is a miss
        return None
    if not _consistent(arrays, kitchen, resolution) or _checksum(arrays) != stored:
        return None
    return arrays


def write_entry(path: str, key: str, arrays: dict) -> bool:
    """Write an entry atomically (a temporary file in the folder, then ``os.replace``); False
    where the folder cannot be written."""
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        atomic_write(path, lambda f: np.savez(f, _key=np.array(key), _format=np.array(FORMAT),
                                              _checksum=np.array(_checksum(arrays)),
                                              **{k: np.asarray(arrays[k]) for k in ARRAYS}))
        return True
    except OSError:
        return False


def _prune(path: str, kitchen, resolution: int) -> None:
    """Keep, besides ``path``, the ``KEEP_OTHERS`` most recently used entries of this kitchen and
    resolution under other keys (another backend, a checkout of other code); remove older ones
    and the temporary files of killed writers."""
    folder = os.path.dirname(path)
    now = time.time()
    others = []
    for other in glob.glob(os.path.join(glob.escape(folder), glob.escape(_stem(kitchen, resolution)) + "-*")):
        try:
            if other.endswith(".tmp") or ".tmp." in os.path.basename(other):  # killed writers' files
                if now - os.path.getmtime(other) > TMP_MAX_AGE:
                    os.remove(other)
            elif other != path and other.endswith(".npz"):
                others.append((os.path.getmtime(other), other))
        except OSError:
            pass
    for _, other in sorted(others, reverse=True)[KEEP_OTHERS:]:
        try:
            os.remove(other)
        except OSError:
            pass


def _scene_from(kitchen, resolution: int, a: dict, seconds: float):
    v = kitchen.voxels
    st = static_tables(a["table"], v.rgb, v.class_id, v.origin, v.voxel, CLASS_ID["floor"])
    return Scene(kitchen=kitchen, resolution=resolution, cams=a["cams"], slots=a["slots"], visible=a["visible"],
                 success_cells=a["success_cells"], success_by_category=a["success_by_category"],
                 shortest=a["shortest"], goal_distance=a["goal_distance"], static=st,
                 cache_depth=jnp.asarray(a["cache_depth"]), cache_rgbc=jnp.asarray(a["cache_rgbc"]),
                 build_seconds=seconds, from_cache=True)


def cached_scene(kitchen, resolution: int = 32, folder: str | None = None):
    """``build_scene(kitchen, resolution)``, from the cache where a valid entry exists, else built
    and stored.  ``kitchen``: a loaded ``Kitchen``, a built-in name, a kitchen file's path or a
    ``KitchenSpec``.  The scene's ``from_cache`` says which."""
    resolution = check_resolution(resolution)
    if not isinstance(kitchen, Kitchen):
        kitchen = load_kitchen(kitchen)
    folder = cache_dir() if folder is None else folder
    if folder is None:
        return build_scene(kitchen, resolution)
    t0 = time.perf_counter()
    key = scene_key(kitchen, resolution)
    path = os.path.join(folder, f"{_stem(kitchen, resolution)}-{key[:32]}.npz")
    arrays = read_entry(path, key, kitchen, resolution)
    if arrays is not None:
        try:
            os.utime(path)  # used now: the last to be pruned
        except OSError:
            pass
        return _scene_from(kitchen, resolution, arrays, time.perf_counter() - t0)
    scene = build_scene(kitchen, resolution)
    if write_entry(path, key, _scene_arrays(scene)):
        _prune(path, kitchen, resolution)
    return scene
