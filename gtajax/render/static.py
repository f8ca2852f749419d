"""The static scene's image from a pose: raycast voxels, shade, pack (docs/design.md §2)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render.raycast import EMPTY_CODE, padded_table, raycast_flat
from gtajax.render.shading import FACE_SHADE, pack, shade_rgb

FLOOR_CHECKER = 0.5  # metres: size of the floor's checker tiles (a texture cue for motion)
CHECKER_DARKEN = 0.9


class StaticTables(NamedTuple):
    """Device arrays of one kitchen for static raycasting (a pytree)."""

    table: jax.Array  # uint8 [nx, ny, nz] distance-coded voxels (or flat [L ≥ nx·ny·nz]: shape_free)
    rgb: jax.Array  # int32 [M + 1, 3] material colours
    class_id: jax.Array  # int32 [M + 1] material classes
    origin: jax.Array  # float32 [3] local position of voxel (0, 0, 0)
    voxel: jax.Array  # float32 [] voxel edge, metres
    floor_class: jax.Array  # int32 []
    dims: jax.Array  # int32 [3] the table's shape (nx, ny, nz)


def static_tables(table, rgb, class_id, origin, voxel, floor_class) -> StaticTables:
    return StaticTables(
        jnp.asarray(table), jnp.asarray(np.asarray(rgb).astype(np.int32)),
        jnp.asarray(np.maximum(np.asarray(class_id), 0).astype(np.int32)), jnp.asarray(origin, jnp.float32),
        jnp.float32(voxel), jnp.int32(floor_class), jnp.asarray(np.shape(table), jnp.int32),
    )


def shape_free(st: StaticTables) -> StaticTables:
    """The same tables with array shapes that do not depend on the kitchen's size: the voxels
    flat and padded (:func:`gtajax.render.raycast.padded_table`), the materials padded to the 128
    ids a table can hold.  The kitchen build's raycasts then compile once per size class instead
    of once per kitchen; every ray gives what it gives through ``st`` (the padding is never read)."""
    flat, dims = padded_table(np.asarray(st.table))
    pad = lambda x: np.concatenate([x, np.zeros((EMPTY_CODE - len(x),) + x.shape[1:], x.dtype)])  # noqa: E731
    return st._replace(table=jnp.asarray(flat), dims=jnp.asarray(dims), rgb=jnp.asarray(pad(np.asarray(st.rgb))),
                       class_id=jnp.asarray(pad(np.asarray(st.class_id))))


def render_rays(st: StaticTables, cam, dirs):
    """Static scene along rays from ``cam`` (local metres [3]) with directions ``dirs`` [N, 3].

    Returns (depth [N] — the ray parameter, i.e. planar depth for camera rays —, rgbc [N] uint32).
    """
    return _render_flat(st, jnp.broadcast_to(cam, dirs.shape), dirs)


def pose_rays(resolution: int) -> jnp.ndarray:
    """float32 [16, H·W, 3]: ray directions for yaw·4 + pitch."""
    return jnp.asarray(camera.ray_directions(resolution).reshape(camera.POSES_PER_CELL, -1, 3))


def render_static_poses(st: StaticTables, cams, dir_index, rays, chunk: int = 16):
    """Render many poses: cams float32 [N, 3], dir_index int32 [N] (yaw·4 + pitch).

    Returns depth float32 [N, P] and rgbc uint32 [N, P].  Poses are processed ``chunk`` at a time
    (``lax.map``) so each while-loop runs over a cache-friendly block of rays.
    """
    n = cams.shape[0]
    pad = (-n) % chunk
    cams_p = jnp.concatenate([cams, jnp.repeat(cams[-1:], pad, 0)], 0).reshape(-1, chunk, 3)
    idx_p = jnp.concatenate([dir_index, jnp.repeat(dir_index[-1:], pad, 0)], 0).reshape(-1, chunk)

    def one_chunk(args):
        c, i = args
        d = rays[i]  # [chunk, P, 3]
        cc = jnp.broadcast_to(c[:, None, :], d.shape)
        depth, rgbc = _render_flat(st, cc.reshape(-1, 3), d.reshape(-1, 3))
        return depth.reshape(chunk, -1), rgbc.reshape(chunk, -1)

    depth, rgbc = jax.lax.map(one_chunk, (cams_p, idx_p))
    p = rays.shape[1]
    return depth.reshape(-1, p)[:n], rgbc.reshape(-1, p)[:n]


def _render_flat(st: StaticTables, origins, dirs):
    """Like render_rays but with one origin per ray."""
    o = (origins - st.origin) / st.voxel
    t, label, axis = raycast_flat(st.table.reshape(-1), st.dims, o, dirs / st.voxel)
    lab = label.astype(jnp.int32)
    cls = st.class_id[lab]
    sign = (jnp.take_along_axis(dirs, axis[:, None], axis=1)[:, 0] > 0).astype(jnp.int32)
    shade = jnp.asarray(FACE_SHADE)[axis, sign]
    hitp = origins + jnp.where(jnp.isfinite(t), t, 0.0)[:, None] * dirs
    tile = (jnp.floor(hitp[:, 0] / FLOOR_CHECKER) + jnp.floor(hitp[:, 2] / FLOOR_CHECKER)).astype(jnp.int32)
    shade = jnp.where((cls == st.floor_class) & (tile % 2 == 1), shade * CHECKER_DARKEN, shade)
    rgb = [shade_rgb(st.rgb[lab, c], shade) for c in range(3)]
    return t, pack(rgb[0], rgb[1], rgb[2], cls)
