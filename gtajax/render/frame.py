"""One frame from a pose and a placement: the cached path and the direct path (docs/design.md §2).

Both paths produce the same packed pixels (colour + class in one ``uint32``) and planar depth;
they differ only in where the static scene comes from: the per-pose cache (a gather) or a fresh
voxel raycast.  ``render`` is the user-facing NumPy-out wrapper::

    from gtajax.scene import build_scene
    from gtajax.render.frame import render
    scene = build_scene("kitchen_01", resolution=64)
    frame = render(scene, cell=scene.kitchen.start_cell, yaw=0, pitch=1)
    PIL.Image.fromarray(frame.rgb).save("kitchen_01.png")
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render import culling
from gtajax.render.objects import RayTables, compose, compose_scalars, object_scalars, subpixel_label, subpixel_pixel
from gtajax.render.packed import fenced, pack_frame
from gtajax.render.shading import unpack_class, unpack_rgb
from gtajax.render.static import pose_rays, render_rays
from gtajax.world import objects
from gtajax.world.placement import Placement, object_boxes, object_colours
from gtajax.world.spec import KitchenError


class Frame(NamedTuple):
    rgb: np.ndarray  # uint8 [H, W, 3]
    depth: np.ndarray  # float32 [H, W] planar depth, metres
    classes: np.ndarray  # int32 [H, W] semantic class per pixel (objects: OBJECT_CLASS_IDS)


@functools.lru_cache(maxsize=16)
def ray_tables(resolution: int) -> RayTables:
    return RayTables(resolution)


def compose_objects(tables, rgbc, depth, cam, yaw, pitch, slots, placement: Placement, shown=None):
    """Objects of a placement on top of a static frame (packed [H, W] + depth [H, W])."""
    lo, hi = object_boxes(slots, placement)
    rgb = object_colours(placement)
    cls = jnp.asarray(objects.OBJECT_CLASS_IDS)
    return compose(tables, rgbc, depth, cam, yaw, pitch, lo, hi, rgb, cls, visible=shown)


def target_mask(tables, rgbc, depth, cam, yaw, pitch, slots, placement: Placement, target):
    """bool [H, W]: the pixels showing object ``target`` — its pixel-centre hits (its class in the
    composed ``rgbc``: each category is placed once, and no static voxel has an object class)
    plus, when it is narrower than 2.5 px, the pixel holding its projected centre unless something
    nearer covers it (what the teacher's mask and success are made of)."""
    lo, hi = object_boxes(slots, placement)
    own = (rgbc >> 24).astype(jnp.int32) == jnp.asarray(objects.OBJECT_CLASS_IDS)[target]
    return own | subpixel_label(tables, depth, cam, yaw, pitch, lo[target], hi[target])


def static_direct(static, cam, yaw, pitch, resolution: int):
    """Static packed frame and depth [H, W] by raycasting the voxels now."""
    dirs = pose_rays(resolution)[yaw * camera.NUM_PITCHES + pitch]
    depth, rgbc = render_rays(static, cam, dirs)
    return rgbc.reshape(resolution, resolution), depth.reshape(resolution, resolution)


def static_cached(cache_rgbc, cache_depth, pose, resolution: int):
    """Static packed frame and depth [H, W] gathered from the per-pose cache."""
    return cache_rgbc[pose].reshape(resolution, resolution), cache_depth[pose].reshape(resolution, resolution)


def packed_view(cache_rgbc, cache_depth, pose, cam, yaw, pitch, slots, placement: Placement, target,
                resolution: int, with_classes: bool = False):
    """The hot path's frame: the cached static view, the placement's objects and the target's mask
    as packed pixels (``gtajax.render.packed``), uint32 [H, W]; with ``with_classes`` also the
    semantic classes, uint8 [H, W].

    One frame is one fenced computation (:func:`gtajax.render.packed.fenced`): the gather
    from the cache fuses into the pixel pass, the pass writes its result in place, and consumers
    read the buffer instead of re-running the ray–box chain (docs/choices.md, "Measured
    reasons").  Under ``vmap`` the batch's pass skips, frame by frame, the objects that cannot
    show (``gtajax.render.culling``), with the same pixels."""
    return _view(resolution, with_classes)(cache_rgbc, cache_depth, (pose, cam, yaw, pitch, slots, placement, target))


def view_scalars(tables, cam, yaw, pitch, slots, placement: Placement, target):
    """(the seven boxes' scalars [NUM_SCALARS, 7], the target's [NUM_SCALARS], its class)."""
    lo, hi = object_boxes(slots, placement)
    cls = jnp.asarray(objects.OBJECT_CLASS_IDS)
    sc = object_scalars(tables, cam, yaw, pitch, lo, hi, object_colours(placement), cls)
    return sc, sc[:, target], cls[target]


def static_tile(cache_rgbc, cache_depth, pose, t, rows: int, resolution: int):
    """Rows ``t·rows … t·rows + rows − 1`` of :func:`static_cached`'s frame, [rows, W] each: a
    row of the caches seen as one row per tile (a free reshape)."""
    i = pose * (resolution // rows) + t
    return (cache_rgbc.reshape(-1, rows * resolution)[i].reshape(rows, resolution),
            cache_depth.reshape(-1, rows * resolution)[i].reshape(rows, resolution))


def showable_tiles(tables, rows: int, cam, yaw, pitch, slots, placement: Placement, target):
    """:func:`view_scalars` and which boxes may show in each tile of ``rows`` image rows, bool
    [T, O] (``culling.can_show``, then ``culling.tile_show``): what the culled pass schedules."""
    sc, target_sc, target_cls = view_scalars(tables, cam, yaw, pitch, slots, placement, target)
    return sc, target_sc, target_cls, culling.tile_show(tables, rows, sc, culling.can_show(tables, pitch, sc))


def view_pixels(tables, resolution, with_classes, cache_rgbc, cache_depth, pose, pitch, sc, target_sc, target_cls,
                tile=None):
    """One frame's pixels from its boxes' scalars ``sc`` [NUM_SCALARS, k] (any k of them, composed
    in column order) and the target's: the target's mask is its class in the composed frame plus
    its subpixel label (:func:`target_mask`).  With ``tile = (t, rows)`` only the frame's rows
    ``t·rows … t·rows + rows − 1``, the same pixels."""
    if tile is None:
        rgbc, depth = static_cached(cache_rgbc, cache_depth, pose, resolution)
    else:
        rgbc, depth = static_tile(cache_rgbc, cache_depth, pose, *tile, resolution)
    if sc.shape[1]:
        rgbc, depth = compose_scalars(tables, rgbc, depth, pitch, sc, tile=tile)
    mask = ((rgbc >> 24).astype(jnp.int32) == target_cls) | subpixel_pixel(tables, depth, target_sc, tile)
    px = pack_frame(rgbc, depth, mask)
    return (px, (rgbc >> 24).astype(jnp.uint8)) if with_classes else px


@functools.lru_cache(maxsize=16)
def _view(resolution: int, with_classes: bool):
    """``(cache_rgbc, cache_depth, per_frame) → frame``: the fenced per-frame path, whose batch
    rule is :func:`_culled` (the per-frame arguments broadcast to the batch)."""
    tables = ray_tables(resolution)
    pixels = functools.partial(view_pixels, tables, resolution, with_classes)

    def one(cache_rgbc, cache_depth, per_frame):
        pose, cam, yaw, pitch, slots, placement, target = per_frame
        sc, target_sc, target_cls = view_scalars(tables, cam, yaw, pitch, slots, placement, target)
        return pixels(cache_rgbc, cache_depth, pose, pitch, sc[:, :culling.most_composed(sc.shape[1])], target_sc,
                      target_cls)

    single = fenced(one)
    batch = culling.flat_batched(functools.partial(_culled, tables, pixels, with_classes))

    @jax.custom_batching.custom_vmap
    def view(cache_rgbc, cache_depth, per_frame):
        return single(cache_rgbc, cache_depth, per_frame)

    @view.def_vmap
    def _rule(axis_size, in_batched, cache_rgbc, cache_depth, per_frame):
        per_frame = culling.broadcast_unbatched(per_frame, in_batched[2], axis_size)
        if in_batched[0] or in_batched[1] or not culling.enabled():  # caches batched, or culling off: per frame
            out = jax.vmap(single, in_axes=(0 if in_batched[0] else None, 0 if in_batched[1] else None, 0))(
                cache_rgbc, cache_depth, per_frame)
        else:
            out = batch((cache_rgbc, cache_depth), per_frame)
        return out, jax.tree.map(lambda _: True, out)

    return view


def _culled(tables, pixels, with_classes, shared, per_frame):
    """A batch of frames (every ``per_frame`` leaf [B, …]) by ``gtajax.render.culling``, in tiles of
    ``culling.tile_rows`` image rows."""
    cache_rgbc, cache_depth = shared
    pose, cam, yaw, pitch, slots, placement, target = per_frame
    n, b = tables.resolution, pose.shape[0]
    rows = culling.tile_rows(n)
    tiles = n // rows
    sc, target_sc, target_cls, show = jax.vmap(functools.partial(showable_tiles, tables, rows))(
        cam, yaw, pitch, slots, placement, target)  # show [B, T, O]
    columns, count = culling.showable_order(show.reshape(b * tiles, -1))
    boxes = jnp.swapaxes(sc, 1, 2)  # [B, O, NUM_SCALARS]: a box's scalars in one row, for the gathers

    def tile_pixels(cache_rgbc, cache_depth, pose, pitch, sc, target_sc, target_cls, t):
        return pixels(cache_rgbc, cache_depth, pose, pitch, sc, target_sc, target_cls, tile=(t, rows))

    def pass_of(k, shared, ids):
        f = jnp.minimum(ids // tiles, b - 1)  # padding ids (≥ B·T) read the last frame
        take = lambda x: jnp.take(x, f, axis=0)  # noqa: E731
        cols = jnp.take(columns, jnp.minimum(ids, b * tiles - 1), axis=0)[:, :k]
        sck = jnp.swapaxes(boxes[f[:, None], cols], 1, 2)  # [C, NUM_SCALARS, k]: the tile's first k boxes
        return jax.vmap(tile_pixels, in_axes=(None, None, 0, 0, 0, 0, 0, 0))(
            *shared, take(pose), take(pitch), sck, take(target_sc), take(target_cls), ids % tiles)

    base = jax.vmap(functools.partial(static_view, resolution=n, with_classes=with_classes), in_axes=(None, None, 0))(
        cache_rgbc, cache_depth, pose)
    base = jax.tree.map(lambda y: y.reshape((b * tiles, rows) + y.shape[2:]), base)
    out = culling.culled_frames(pass_of, count, sc.shape[2], shared, base, tiles)
    return jax.tree.map(lambda y: y.reshape((b, n) + y.shape[2:]), out)


def static_view(cache_rgbc, cache_depth, pose, resolution: int, with_classes: bool):
    """The frame of a pose with no object in it: its packed static pixels, the target mask empty.
    It is also every tile's pixels in which no box can show (``culling.tile_show``): no static
    voxel has an object class, and the target's subpixel label lies in the rows and columns of its
    corners' rectangle, and only for a SMALL box (in front of the camera, not hidden), so a target
    culled from a tile has no label there."""
    rgbc, depth = static_cached(cache_rgbc, cache_depth, pose, resolution)
    px = pack_frame(rgbc, depth, jnp.zeros(rgbc.shape, bool))
    return (px, (rgbc >> 24).astype(jnp.uint8)) if with_classes else px


@functools.partial(jax.jit, static_argnames=("resolution", "cached"))
def _render(static, cache_rgbc, cache_depth, slots, cam, pose, yaw, pitch, placement, shown, resolution, cached):
    if cached:
        rgbc, depth = static_cached(cache_rgbc, cache_depth, pose, resolution)
    else:
        rgbc, depth = static_direct(static, cam, yaw, pitch, resolution)
    if placement is not None:
        rgbc, depth, _, _ = compose_objects(ray_tables(resolution), rgbc, depth, cam, yaw, pitch, slots, placement, shown)
    return rgbc, depth


def render(scene, cell: int | tuple[int, int], yaw: int, pitch: int, placement: Placement | None = None,
           cached: bool = True, shown=None) -> Frame:
    """Render one frame (NumPy out).  ``cell`` is a navigable-cell index or an ``(i, j)`` pair."""
    if isinstance(cell, tuple):
        cell = scene.cell_index(*cell)
    if not (0 <= int(cell) < len(scene.cams)):
        raise KitchenError(f"cell index {cell} out of range 0..{len(scene.cams) - 1} in {scene.name}")
    for name, v, n in (("yaw", yaw, camera.NUM_YAWS), ("pitch", pitch, camera.NUM_PITCHES)):
        if not (0 <= int(v) < n):
            raise KitchenError(f"{name} index {v} out of range 0..{n - 1}")
    if cached and scene.cache_rgbc is None:
        raise ValueError("scene was built without a cache; use cached=False")
    pose = scene.pose_index(int(cell), int(yaw), int(pitch))
    rgbc, depth = _render(
        scene.static, scene.cache_rgbc if cached else None, scene.cache_depth if cached else None,
        jnp.asarray(scene.slots), jnp.asarray(scene.cams[int(cell)]), jnp.int32(pose), jnp.int32(yaw),
        jnp.int32(pitch), placement, None if shown is None else jnp.asarray(shown), scene.resolution, cached,
    )
    rgbc = np.asarray(rgbc)
    return Frame(unpack_rgb(rgbc), np.asarray(depth), unpack_class(rgbc))
