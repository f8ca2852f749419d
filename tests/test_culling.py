"""The batched frame (``gtajax.render.culling``) against the per-frame path: the same pixels,
classes and masks, bit for bit, under vmap, nested vmap and odd batch sizes; its culling test
against the renderer itself (an object it culls changes no pixel); its sort and compaction
against NumPy's stable argsort."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtajax.render import camera, culling
from gtajax.render.frame import view_scalars, packed_view, ray_tables, render
from gtajax.world import objects
from gtajax.world.placement import Placement

CASES = [("kitchen_06", 16), ("synthetic", 32)]


def _scene(request, scenes, name, res):
    return scenes(request.getfixturevalue("synthetic_kitchen") if name == "synthetic" else name, res)


def _inputs(scene, batch, seed):
    """Random placements; half the poses see one of the placement's slots (objects near and far,
    straddling the near plane, behind the camera), half are random."""
    rng = np.random.default_rng(seed)
    s = len(scene.slots)
    slot = np.argsort(rng.random((batch, s)), axis=1)[:, : objects.NUM_CATEGORIES].astype(np.int32)
    colour = (rng.random((batch, objects.NUM_CATEGORIES)) * objects.PALETTE_SIZES).astype(np.int32)
    pose = rng.integers(scene.num_poses, size=batch)
    for b in range(0, batch, 2):
        seeing = np.nonzero(scene.visible[:, slot[b]].any(axis=1))[0]
        if len(seeing):
            pose[b] = rng.choice(seeing)
    target = rng.integers(objects.NUM_CATEGORIES, size=batch).astype(np.int32)
    return jnp.asarray(pose.astype(np.int32)), Placement(jnp.asarray(slot), jnp.asarray(colour)), jnp.asarray(target)


def _split(pose):
    """(cell, yaw, pitch) of pose indices (NumPy or JAX)."""
    return pose // camera.POSES_PER_CELL, (pose // camera.NUM_PITCHES) % camera.NUM_YAWS, pose % camera.NUM_PITCHES


def _view(scene, cache_rgbc, cache_depth, pose, placement, target, with_classes=False):
    """The env's frame (``packed_view``) of one pose index, from the given caches."""
    cell, yaw, pitch = _split(pose)
    return packed_view(cache_rgbc, cache_depth, pose, jnp.asarray(scene.cams)[cell], yaw, pitch,
                       jnp.asarray(scene.slots), placement, target, scene.resolution, with_classes)


def _frame_fn(scene, with_classes):
    return lambda pose, placement, target: _view(scene, scene.cache_rgbc, scene.cache_depth, pose, placement,
                                                 target, with_classes)


@pytest.mark.parametrize("name,res", CASES)
def test_batched_frames_are_the_per_frame_path(request, scenes, name, res):
    """vmap (the culled batch) == lax.map (the fenced per-frame path, no batch rule) for packed
    pixels and classes; a nested vmap and a batch that no chunk size divides give the same."""
    s = _scene(request, scenes, name, res)
    pose, pl, target = _inputs(s, 299, seed=res)
    target = jnp.repeat(target[::23], 23)  # one target per 23 frames: the nested case's inner batch
    one = _frame_fn(s, True)
    want_px, want_cls = jax.jit(lambda p, q, t: jax.lax.map(lambda x: one(*x), (p, q, t)))(pose, pl, target)
    got_px, got_cls = jax.jit(jax.vmap(one))(pose, pl, target)
    np.testing.assert_array_equal(np.asarray(got_px), np.asarray(want_px))
    np.testing.assert_array_equal(np.asarray(got_cls), np.asarray(want_cls))
    assert int((np.asarray(want_px) >> 31).sum()) > 0, "no target pixel: the masks were not compared"
    assert (np.asarray(want_cls) >= min(objects.OBJECT_CLASS_IDS)).any(), "no object pixel was compared"
    if name != "kitchen_06":
        return
    # nested: 13 × 23 frames, the target the same for the inner batch (an unbatched argument)
    split = lambda x: x.reshape((13, 23) + x.shape[1:])  # noqa: E731
    inner = jax.vmap(lambda p, q, t: one(p, q, t)[0], in_axes=(0, 0, None))
    got = jax.jit(jax.vmap(inner))(split(pose), jax.tree.map(split, pl), target[::23])
    np.testing.assert_array_equal(np.asarray(got).reshape(want_px.shape), np.asarray(want_px))
    # a batch of caches (two copies) around the batch of frames: the vmapped fallback
    with_cache = lambda cr, cd, pose, placement, target: _view(s, cr, cd, pose, placement, target)  # noqa: E731
    pair = lambda x: jnp.stack([x, x])  # noqa: E731
    got = jax.jit(jax.vmap(jax.vmap(with_cache, in_axes=(None, None, 0, 0, 0)), in_axes=(0, 0, None, None, None)))(
        pair(s.cache_rgbc), pair(s.cache_depth), pose, pl, target)
    np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(want_px))


@pytest.mark.parametrize("name,res", CASES)
def test_culled_objects_change_no_pixel(request, scenes, name, res):
    """Every object ``can_show`` culls leaves the frame as it is without it, and every object
    ``tile_show`` culls from a tile leaves that tile's rows as they are (``render``'s ``shown``,
    the compositor's own path); both tests cull most objects: neither is all-true."""
    s = _scene(request, scenes, name, res)
    pose, pl, _ = _inputs(s, 60, seed=7)
    tables, rows = ray_tables(res), culling.tile_rows(res)
    cams, slots = jnp.asarray(s.cams), jnp.asarray(s.slots)
    cell, yaw, pitch = _split(np.asarray(pose))

    def show_of(c, y, p, placement):
        sc, _, _ = view_scalars(tables, cams[c], y, p, slots, placement, 0)
        show = culling.can_show(tables, p, sc)
        return show, culling.tile_show(tables, rows, sc, show)

    show, tile = jax.jit(jax.vmap(show_of))(jnp.asarray(cell), jnp.asarray(yaw), jnp.asarray(pitch), pl)
    show, tile = np.asarray(show), np.asarray(tile)  # [B, O], [B, T, O]
    assert 0.3 < 1 - show.mean() < 0.95, f"culled fraction {1 - show.mean():.2f}: the test cannot tell"
    from_tiles = show[:, None, :] & ~tile  # shown, but culled from a tile
    assert tile.shape[1] == res // 8 and from_tiles.sum() > 40, "the tile test culls nothing to check"
    checked = 0
    for b in range(len(cell)):
        placement = jax.tree.map(lambda x: x[b], pl)
        none = render(s, int(cell[b]), int(yaw[b]), int(pitch[b]), placement, shown=np.zeros(7, bool))
        for o in np.nonzero(~show[b] | from_tiles[b].any(0))[0]:
            alone = render(s, int(cell[b]), int(yaw[b]), int(pitch[b]), placement, shown=np.arange(7) == o)
            for t in range(tile.shape[1]) if show[b, o] else [None]:
                if t is not None and tile[b, t, o]:
                    continue
                part = slice(None) if t is None else slice(t * rows, (t + 1) * rows)
                where = f"frame {b} object {o} rows {part}"
                np.testing.assert_array_equal(alone.rgb[part], none.rgb[part], err_msg=where)
                np.testing.assert_array_equal(alone.depth[part], none.depth[part], err_msg=where)
                np.testing.assert_array_equal(alone.classes[part], none.classes[part], err_msg=where)
                checked += 1
    assert checked > 100


def test_sort_and_compaction_are_numpy_stable_argsort():
    rng = np.random.default_rng(0)
    count = rng.integers(0, 8, 1000).astype(np.int32)
    place, order = jax.jit(culling.ascending, static_argnums=1)(jnp.asarray(count), 8)
    np.testing.assert_array_equal(np.asarray(order), np.argsort(count, kind="stable"))
    np.testing.assert_array_equal(np.asarray(order)[np.asarray(place)], np.arange(1000))
    show = rng.random((200, 7)) < 0.4
    got, n = jax.jit(culling.showable_order)(jnp.asarray(show))
    want = [[i for i in range(7) if row[i]] + [i for i in range(7) if not row[i]] for row in show]
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    np.testing.assert_array_equal(np.asarray(n), show.sum(1))
    # the work each frame's pass does: its chunk's largest count rounded up to a compiled size
    count = rng.integers(0, 8, 300).astype(np.int32)
    c = culling.chunk_size(300)
    padded = np.concatenate([count, np.zeros(-300 % c, np.int32)])  # padding frames count 0
    order = np.argsort(padded, kind="stable")
    size = np.asarray([min(k for k in culling.SIZES + (7,) if k >= m) for m in padded[order].reshape(-1, c)[:, -1]])
    want = np.empty(len(padded))
    want[order] = np.repeat(size, c)
    want = want[:300]
    np.testing.assert_array_equal(np.asarray(culling.composed(jnp.asarray(count), 7)), want)
    assert [culling.chunk_size(b) for b in (1, 16, 31, 128, 2048, 4096, 10 ** 6)] == [1, 1, 1, 8, 128, 128, 128]
    # tiles: whole frames' worth of them per chunk
    assert [culling.chunk_size(4 * b, 4) for b in (1, 128, 4096)] == [4, 32, 512]
    tiled = culling.composed(jnp.asarray(np.concatenate([count, count])), 7, tiles=2)
    assert tiled.shape == (600,) and set(np.unique(np.asarray(tiled))) <= set(culling.SIZES)


def test_boxes_at_the_camera_plane():
    """A box across the camera plane, below the eye and ahead, shows and is kept; the same box
    wholly behind the camera draws nothing and is culled, though its clamped corners project
    into the image; so does one beside the frustum."""
    from gtajax.render.objects import U0, U1, V0, V1, compose, object_scalars

    tables = ray_tables(32)
    cam = jnp.zeros(3, jnp.float32)
    yaw, pitch = jnp.int32(0), jnp.int32(camera.START_PITCH)  # looking along +z, level
    lo = jnp.asarray([[-0.1, -0.3, -0.2], [-0.1, -0.02, -0.5], [2.0, -0.3, 0.5]], jnp.float32)
    hi = jnp.asarray([[0.1, -0.1, 0.2], [0.1, 0.02, -0.1], [2.2, -0.1, 1.0]], jnp.float32)
    rgb = jnp.full((3, 3), 200, jnp.int32)
    cls = jnp.asarray(objects.OBJECT_CLASS_IDS[:3])
    sc = object_scalars(tables, cam, yaw, pitch, lo, hi, rgb, cls)
    n = 32  # the behind box's clamped rectangle is in the image: only the behind test culls it
    assert sc[U1, 1] >= 0 and sc[U0, 1] <= n and sc[V1, 1] >= 0 and sc[V0, 1] <= n
    assert np.asarray(culling.can_show(tables, pitch, sc)).tolist() == [True, False, False]
    blank = jnp.zeros((32, 32), jnp.uint32), jnp.full((32, 32), jnp.inf, jnp.float32)
    draw = jax.jit(lambda lo1, hi1: compose(tables, *blank, cam, yaw, pitch, lo1, hi1, rgb[:1], cls[:1])[0])
    drawn = [int((np.asarray(draw(lo[i:i + 1], hi[i:i + 1])) != 0).sum()) for i in range(3)]
    assert drawn[0] > 0 and drawn[1:] == [0, 0], drawn


def test_a_box_at_the_near_plane_keeps_every_tile():
    """A thin box reaching from 0.3 m to 0.01 m in front of the eye, a little below it: its near
    corners are projected clamped at NEAR_CLAMP, so its corners' rectangle ends above row 24, yet
    it draws down to the image's last rows.  ``tile_show`` keeps it in every tile."""
    from gtajax.render.objects import V1, compose, object_scalars

    tables = ray_tables(32)
    cam = jnp.zeros(3, jnp.float32)
    yaw, pitch = jnp.int32(0), jnp.int32(camera.START_PITCH)  # looking along +z, level
    lo, hi = jnp.asarray([[-0.01, -0.02, 0.01]], jnp.float32), jnp.asarray([[0.01, -0.01, 0.3]], jnp.float32)
    rgb, cls = jnp.full((1, 3), 200, jnp.int32), jnp.asarray(objects.OBJECT_CLASS_IDS[:1])
    sc = object_scalars(tables, cam, yaw, pitch, lo, hi, rgb, cls)
    show = culling.can_show(tables, pitch, sc)
    assert bool(show[0]) and float(sc[V1, 0]) < 24
    blank = jnp.zeros((32, 32), jnp.uint32), jnp.full((32, 32), jnp.inf, jnp.float32)
    drawn = np.nonzero((np.asarray(compose(tables, *blank, cam, yaw, pitch, lo, hi, rgb, cls)[0]) != 0).any(1))[0]
    assert drawn.max() >= 24, drawn  # it draws in the last tile, which its rectangle misses
    assert np.asarray(culling.tile_show(tables, 8, sc, show))[:, 0].tolist() == [True] * 4


def test_per_frame_turns_the_culling_off_while_tracing(request, scenes):
    """``culling.per_frame()`` (cost accounting) traces a batch as the vmapped per-frame path: no
    chunk loop; outside the block the culled loop is back."""
    s = _scene(request, scenes, "kitchen_06", 16)
    pose, pl, target = _inputs(s, 8, seed=1)
    with culling.per_frame():
        assert not culling.enabled()
        off = jax.jit(jax.vmap(_frame_fn(s, False))).lower(pose, pl, target).as_text()
    assert culling.enabled()
    on = jax.jit(jax.vmap(_frame_fn(s, False))).lower(pose, pl, target).as_text()  # a fresh trace
    assert "while" not in off and "scatter" not in off
    assert "while" in on and "scatter" in on
