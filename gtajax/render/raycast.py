"""Exact voxel raycasting with distance-field skipping, in pure ``jax.numpy`` (docs/design.md §2).

The scene is a table with one ``uint8`` per voxel: the material id (1…127) where occupied, and
``128 + k`` where empty, ``k ≥ 1`` being the Chebyshev (L∞) index distance to the nearest
occupied voxel (capped).  Every voxel within index distance ``k − 1`` is then empty, so from any
point of the current voxel the ray may advance

    t += min_a ((k − 1) + w_a) / |d_a|,     w_a = distance to the voxel's face along ``d_a``,

and stay inside that empty cube.  With ``k = 1`` (next to geometry) this is exactly one
Amanatides–Woo DDA step, so the traversal can never step over a voxel — it is an exact
traversal that merely skips empty space.  The hit distance is the entry ``t`` of the first
occupied voxel and the hit face the axis crossed last.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

MAX_SKIP = 64  # cap on the stored distance (k ≤ 127 fits the uint8 code)
EMPTY_CODE = 128
# Least advance per step, in voxels along the dominant axis: float error can leave a ray a hair
# behind a face it has crossed; this nudges it on (it could only skip a 1e-3-voxel corner graze).
MIN_ADVANCE = 1e-3


def distance_table(grid: np.ndarray, cap: int = MAX_SKIP) -> np.ndarray:
    """uint8 table: material id where occupied, 128 + Chebyshev distance (≤ cap) where empty."""
    if grid.max(initial=0) >= EMPTY_CODE:
        raise ValueError("material ids must be < 128")
    occ = grid > 0
    dist = np.full(grid.shape, cap, np.int32)
    grown = occ.copy()
    for k in range(1, cap):
        # one Chebyshev dilation step = a 3-wide max filter along each axis (separable cube)
        g = grown.copy()
        for ax in range(3):
            s = np.swapaxes(g, 0, ax)
            t = s.copy()
            t[1:] |= s[:-1]
            t[:-1] |= s[1:]
            g = np.swapaxes(t, 0, ax)
        new = g & ~grown
        if not new.any():
            break
        dist[new] = k
        grown = g
    return np.where(occ, grid.astype(np.int32), EMPTY_CODE + dist).astype(np.uint8)


def _exposed_face(flat, strides, dims, o, d, t, hidx, axis):
    """Resolve ties where a ray enters its hit voxel exactly across an edge or corner.

    The traversal records the axis of its last step; on an edge that choice is arbitrary and
    may name a face shared with an occupied neighbour (a seam in the shading).  Prefer a face
    the ray is on whose neighbour across it is empty — the face actually seen.
    """
    p = o + jnp.where(jnp.isfinite(t), t, 0.0)[:, None] * d
    face = jnp.where(d > 0, hidx, hidx + 1).astype(jnp.float32)
    on_face = (jnp.abs(p - face) < 1e-3) & (d != 0)
    step = jnp.where(d > 0, 1, -1)
    eye = jnp.eye(3, dtype=jnp.int32)
    nb = hidx[:, None, :] - step[:, :, None] * eye[None]  # [n, 3 (axis), 3]
    ok = jnp.all((nb >= 0) & (nb < dims), axis=-1)
    code = flat[jnp.sum(jnp.clip(nb, 0, dims - 1) * strides, axis=-1)]
    exposed = on_face & (~ok | (code >= EMPTY_CODE))
    keep = jnp.take_along_axis(exposed, axis[:, None], axis=1)[:, 0]
    # first exposed axis in the order y, z, x
    pick = jnp.where(exposed[:, 1], 1, jnp.where(exposed[:, 2], 2, jnp.where(exposed[:, 0], 0, axis)))
    return jnp.where(keep, axis, pick).astype(jnp.int32)


def raycast(table: jax.Array, origin: jax.Array, direction: jax.Array, max_steps: int = 256):
    """Cast rays through the voxel table: uint8 [nx, ny, nz] from :func:`distance_table` (see
    :func:`raycast_flat`)."""
    return raycast_flat(table.reshape(-1), jnp.array(table.shape, jnp.int32), origin, direction, max_steps)


def padded_table(table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(flat, dims)``: the table flattened (C order) and padded to a power of two of at least
    2^16 voxels, and its shape as int32 [3].  :func:`raycast_flat` reads only the first
    ``prod(dims)`` entries, so kitchens of different sizes share one compiled raycast per size
    class (a kitchen build compiled its raycasts anew for every grid shape: docs/performance_notes.md)."""
    table = np.asarray(table)
    flat = table.reshape(-1)
    out = np.full(padded_size(flat.size, 1 << 16), EMPTY_CODE + 1, np.uint8)
    out[: flat.size] = flat
    return out, np.array(table.shape, np.int32)


def padded_size(n: int, minimum: int) -> int:
    """The size class of ``n`` items: the next power of two, and at least ``minimum``."""
    return max(minimum, 1 << int(np.ceil(np.log2(max(n, 1)))))


def pad_rows(x: np.ndarray, size: int) -> np.ndarray:
    """``x`` with copies of its last row appended up to ``size`` rows (the padding of a batch whose
    extra rows are computed and dropped)."""
    return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])


def raycast_flat(flat: jax.Array, dims: jax.Array, origin: jax.Array, direction: jax.Array, max_steps: int = 256):
    """Cast rays through a voxel table given flat, with its shape as data.

    Args:
      flat: uint8 [L] the table of :func:`distance_table` in C order, ``L ≥ prod(dims)`` (the
        entries past it are never read: :func:`padded_table`).
      dims: int32 [3] the table's shape (nx, ny, nz).
      origin: float32 [..., 3] ray origins in *voxel units* (local metres minus the grid origin,
        divided by the voxel size).
      direction: float32 [..., 3] ray directions in voxel units (any length).
      max_steps: bound on the traversal loop (rays still running report no hit).

    Returns:
      (t, label, axis): float32 [...] hit parameter (``origin + t·direction`` is the entry point
      of the hit voxel; ``inf`` if none), uint8 [...] material id (0 if none), int32 [...] the
      axis (0, 1, 2) whose face was crossed into the hit voxel.
    """
    shape = origin.shape[:-1]
    o = origin.reshape(-1, 3).astype(jnp.float32)
    d = direction.reshape(-1, 3).astype(jnp.float32)
    n = o.shape[0]
    dims = jnp.asarray(dims, jnp.int32)
    strides = jnp.stack([dims[1] * dims[2], dims[2], jnp.int32(1)])
    pos_dir = d > 0
    neg_dir = d < 0
    inv = jnp.where(d != 0, 1.0 / jnp.where(d != 0, jnp.abs(d), 1.0), jnp.inf)
    min_step = MIN_ADVANCE / jnp.max(jnp.abs(d), axis=-1)

    def voxel_of(t):
        p = o + t[:, None] * d
        # on a face, the voxel ahead along the ray is the current one
        idx = jnp.where(neg_dir, jnp.ceil(p) - 1, jnp.floor(p)).astype(jnp.int32)
        return p, idx

    def cond(state):
        i, done = state[0], state[2]
        return (i < max_steps) & ~jnp.all(done)

    def body(state):
        i, t, done, label, axis, hidx = state
        p, idx = voxel_of(t)
        inside = jnp.all((idx >= 0) & (idx < dims), axis=-1)
        code = flat[jnp.sum(jnp.clip(idx, 0, dims - 1) * strides, axis=-1)]
        hit = ~done & inside & (code < EMPTY_CODE)
        gone = ~done & ~inside
        k = (code.astype(jnp.int32) - EMPTY_CODE).astype(jnp.float32)
        w = jnp.where(pos_dir, idx + 1 - p, jnp.where(neg_dir, p - idx, jnp.inf))
        ta = (jnp.maximum(k - 1.0, 0.0)[:, None] + w) * inv
        step = jnp.maximum(jnp.min(ta, axis=-1), min_step)
        step_axis = jnp.argmin(ta, axis=-1).astype(jnp.int32)
        moving = ~done & ~hit & ~gone
        label = jnp.where(hit, code, label)
        t_new = jnp.where(moving, t + step, jnp.where(gone, jnp.inf, t))
        axis = jnp.where(moving, step_axis, axis)
        hidx = jnp.where(hit[:, None], idx, hidx)
        return i + 1, t_new, done | hit | gone, label, axis, hidx

    init = (
        jnp.int32(0),
        jnp.zeros((n,), jnp.float32),
        jnp.zeros((n,), bool),
        jnp.zeros((n,), jnp.uint8),
        jnp.zeros((n,), jnp.int32),
        jnp.zeros((n, 3), jnp.int32),
    )
    _, t, done, label, axis, hidx = jax.lax.while_loop(cond, body, init)
    axis = _exposed_face(flat, strides, dims, o, d, t, hidx, axis)
    t = jnp.where(done & (label > 0), t, jnp.inf)
    label = jnp.where(jnp.isfinite(t), label, 0).astype(jnp.uint8)
    return t.reshape(shape), label.reshape(shape), axis.reshape(shape)
