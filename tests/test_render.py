"""The renderer against an independent NumPy reference (``tests/reference.py``), the cached path
against the direct path, scene invariants, the built-in kitchens, and input errors.

Scenes are built once per session (``conftest.py``); the reference is slow float64 NumPy, so
the pose samples are small but random (fixed seeds).
"""

from __future__ import annotations

import re
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.world.objects import SIZES
import pytest

import reference as ref
from conftest import builtin_names
from gtajax.render.frame import compose_objects, ray_tables, render, static_cached
from gtajax.render.shading import FACE_SHADE
from gtajax.scene import build_scene
from gtajax.world import objects
from gtajax.world.kitchen import load_kitchen
from gtajax.world.materials import CLASS_ID
from gtajax.world.placement import Placement
from gtajax.world.spec import KitchenError

BUILTINS = builtin_names()
# a few built-ins of different shapes for the (slower) pixel-level comparisons
SAMPLE_BUILTINS = ("kitchen_01", "kitchen_06", "kitchen_10", "kitchen_11")
KITCHENS = ("synthetic",) + SAMPLE_BUILTINS
DEPTH_TOL = 1e-4  # metres
# The comparison must cover most pixels, or it proves nothing.  Cameras sit at voxel centres and
# pixel directions are simple fractions, so some rays pass *exactly* through voxel edges (e.g.
# the image diagonals, |u| = |v|): those are legitimately ambiguous, up to ~20 % of a 16 px pose.
MAX_AMBIGUOUS_POSE = 0.35
MAX_AMBIGUOUS = 0.15  # over all compared poses


def _scene(request, scenes, name: str, resolution: int):
    if name == "synthetic":
        return scenes(request.getfixturevalue("synthetic_kitchen"), resolution)
    if name not in BUILTINS:
        pytest.skip(f"built-in kitchen {name} is not written yet (have {len(BUILTINS)})")
    return scenes(name, resolution)


def _random_placement(rng, scene) -> Placement:
    s = len(scene.slots)
    assert s >= objects.NUM_CATEGORIES, f"{scene.name}: only {s} slots"
    slot = rng.choice(s, objects.NUM_CATEGORIES, replace=False).astype(np.int32)
    colour = (rng.random(objects.NUM_CATEGORIES) * objects.PALETTE_SIZES).astype(np.int32)
    return Placement(jnp.asarray(slot), jnp.asarray(colour))


def _placement(slot_idx) -> Placement:
    return Placement(jnp.asarray(np.asarray(slot_idx, np.int32)), jnp.zeros(objects.NUM_CATEGORIES, jnp.int32))


def _pose_seeing(rng, scene, slot_idx):
    """A random pose that sees at least one of the given slots (a random pose if none does)."""
    vis = scene.visible[:, np.asarray(slot_idx)].any(axis=1)
    poses = np.nonzero(vis)[0]
    pose = int(rng.choice(poses)) if len(poses) else int(rng.integers(scene.num_poses))
    return pose // 16, (pose // 4) % 4, pose % 4


def _cam(scene, cell):
    return ref.camera_position(scene.kitchen.cells[cell])


# ----------------------------------------------------------------------------- (a) vs reference
def test_reference_camera_matches_scene_cameras(synthetic_scene_16):
    s = synthetic_scene_16
    want = np.stack([ref.camera_position(c) for c in s.kitchen.cells])
    np.testing.assert_allclose(s.cams, want, atol=1e-6)


@pytest.mark.parametrize("name", KITCHENS)
def test_static_render_matches_reference(request, scenes, name):
    res = 16
    s = _scene(request, scenes, name, res)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    poses = [(int(rng.integers(len(s.cams))), int(rng.integers(4)), int(rng.integers(4))) for _ in range(8)]
    floor = CLASS_ID["floor"]
    compared = 0
    for cell, yaw, pitch in poses:
        f = render(s, cell, yaw, pitch)  # cached path; (b) holds it equal to the direct path
        r = ref.render_static(s.kitchen, _cam(s, cell), yaw, pitch, res)
        ok = ~r["ambiguous"]
        assert ok.mean() >= 1 - MAX_AMBIGUOUS_POSE, f"{name} pose {(cell, yaw, pitch)}: {1 - ok.mean():.0%} ambiguous"
        where = f"{name} cell {cell} yaw {yaw} pitch {pitch}"
        bad = ok & (f.classes != r["classes"])
        assert not bad.any(), f"{where}: classes differ at {np.argwhere(bad)[:5].tolist()}"
        err = np.where(ok, np.abs(f.depth - r["depth"]), 0.0)
        assert err.max() <= DEPTH_TOL, f"{where}: depth off by {err.max():.2e} m at {np.unravel_index(err.argmax(), err.shape)}"
        want_rgb, unsure = ref.expected_static_rgb(s.kitchen, r, FACE_SHADE, floor_class=floor)
        okc = ok & ~unsure
        diff = np.where(okc[..., None], np.abs(f.rgb.astype(int) - want_rgb), 0)
        assert diff.max() <= 1, f"{where}: rgb differs by {diff.max()} at {np.argwhere(diff.max(-1) > 1)[:5].tolist()}"
        compared += int(ok.sum())
    assert compared >= (1 - MAX_AMBIGUOUS) * len(poses) * res * res


@pytest.mark.parametrize("name", ("synthetic", "kitchen_01"))
def test_static_render_matches_reference_32px(request, scenes, name):
    s = _scene(request, scenes, name, 32)
    rng = np.random.default_rng(7)
    for _ in range(3):
        cell, yaw, pitch = int(rng.integers(len(s.cams))), int(rng.integers(4)), int(rng.integers(4))
        f = render(s, cell, yaw, pitch, cached=False)
        r = ref.render_static(s.kitchen, _cam(s, cell), yaw, pitch, 32)
        ok = ~r["ambiguous"]
        assert ok.mean() >= 1 - MAX_AMBIGUOUS_POSE
        assert not (ok & (f.classes != r["classes"])).any()
        assert np.where(ok, np.abs(f.depth - r["depth"]), 0).max() <= DEPTH_TOL


@pytest.mark.parametrize("name", KITCHENS)
def test_objects_match_reference(request, scenes, name):
    res = 16 if name != "synthetic" else 32
    s = _scene(request, scenes, name, res)
    rng = np.random.default_rng(3 + zlib.crc32(name.encode()))
    object_pixels = 0
    for _ in range(6):
        pl = _random_placement(rng, s)
        cell, yaw, pitch = _pose_seeing(rng, s, np.asarray(pl.slot))
        f = render(s, cell, yaw, pitch, placement=pl)
        lo, hi = ref.object_boxes(s.slots, np.asarray(pl.slot))
        r = ref.render_frame(s.kitchen, _cam(s, cell), yaw, pitch, res, lo, hi)
        ok = ~r["ambiguous"]
        where = f"{name} cell {cell} yaw {yaw} pitch {pitch} slots {np.asarray(pl.slot).tolist()}"
        bad = ok & (f.classes != r["classes"])
        assert not bad.any(), f"{where}: classes differ at {np.argwhere(bad)[:5].tolist()}: " \
                              f"got {f.classes[bad][:5]}, want {r['classes'][bad][:5]}"
        err = np.where(ok, np.abs(f.depth - r["depth"]), 0.0)
        assert err.max() <= DEPTH_TOL, f"{where}: depth off by {err.max():.2e}"
        object_pixels += int((ok & (r["owner"] >= 0)).sum())
    assert object_pixels > 0, f"{name}: no object pixel was compared"


def test_hidden_objects_are_not_drawn(request, scenes):
    """``shown`` hides objects: the frame equals the reference drawn with the shown boxes only."""
    s = _scene(request, scenes, "synthetic", 32)
    rng = np.random.default_rng(5)
    hidden_pixels = 0
    for _ in range(4):
        pl = _random_placement(rng, s)
        cell, yaw, pitch = _pose_seeing(rng, s, np.asarray(pl.slot))
        lo, hi = ref.object_boxes(s.slots, np.asarray(pl.slot))
        everything = ref.render_frame(s.kitchen, _cam(s, cell), yaw, pitch, 32, lo, hi)
        seen = np.unique(everything["owner"][everything["owner"] >= 0])
        shown = np.ones(objects.NUM_CATEGORIES, bool)
        shown[seen[: max(1, len(seen) // 2)]] = False  # hide some of the objects in view
        f = render(s, cell, yaw, pitch, placement=pl, shown=shown)
        gone_lo, gone_hi = lo.copy(), hi.copy()  # the reference: hidden boxes moved far above the kitchen
        gone_lo[~shown], gone_hi[~shown] = (0.0, 1e6, 0.0), (0.1, 1e6 + 0.1, 0.1)
        r = ref.render_frame(s.kitchen, _cam(s, cell), yaw, pitch, 32, gone_lo, gone_hi)
        ok = ~r["ambiguous"]
        where = f"cell {cell} yaw {yaw} pitch {pitch} shown {shown.astype(int).tolist()}"
        bad = ok & (f.classes != r["classes"])
        assert not bad.any(), f"{where}: classes differ at {np.argwhere(bad)[:5].tolist()}"
        assert np.where(ok, np.abs(f.depth - r["depth"]), 0.0).max() <= DEPTH_TOL, where
        hidden_pixels += int(np.isin(everything["owner"], np.nonzero(~shown)[0]).sum())
    assert hidden_pixels > 0, "no hidden object was in view: the test proved nothing"


# ----------------------------------------------------------------------------- (b) cached == direct
@pytest.mark.parametrize("name,res", [("synthetic", 16), ("synthetic", 32), ("kitchen_06", 16)])
def test_cached_equals_direct(request, scenes, name, res):
    s = _scene(request, scenes, name, res)
    rng = np.random.default_rng(11)
    for i in range(6):
        pl = _random_placement(rng, s)
        cell, yaw, pitch = _pose_seeing(rng, s, np.asarray(pl.slot)) if i % 2 == 0 else (
            int(rng.integers(len(s.cams))), int(rng.integers(4)), int(rng.integers(4)))
        a = render(s, cell, yaw, pitch, placement=pl, cached=True)
        b = render(s, cell, yaw, pitch, placement=pl, cached=False)
        where = f"{name}@{res} cell {cell} yaw {yaw} pitch {pitch}"
        np.testing.assert_array_equal(a.classes, b.classes, err_msg=where)
        np.testing.assert_array_equal(a.rgb, b.rgb, err_msg=where)
        np.testing.assert_array_equal(a.depth, b.depth, err_msg=where)


# ----------------------------------------------------------------------------- (c) invariants
def _all_scenes_no_cache():
    return ["synthetic"] + list(BUILTINS)


@pytest.fixture(scope="session")
def nocache_scenes(synthetic_kitchen):
    """Scenes without the pose cache (slots/visibility only), built lazily once per session."""
    memo = {}

    def get(name):
        if name not in memo:
            k = synthetic_kitchen if name == "synthetic" else load_kitchen(name)
            memo[name] = build_scene(k, 16, cache=False)
        return memo[name]

    return get


@pytest.mark.parametrize("name", _all_scenes_no_cache())
def test_slots_on_receptacle_tops_and_reachable(nocache_scenes, name):
    s = nocache_scenes(name)
    vox = s.kitchen.voxels
    assert len(s.slots) >= objects.NUM_CATEGORIES, f"{name}: {len(s.slots)} slots < 7"
    for n, (x, y, z) in enumerate(s.slots.astype(np.float64)):
        # voxel (i, j, k) spans [(i-1)v, iv): the surface at y is the boundary between j-1 and j
        i, k = int(np.floor(x / ref.VOXEL)) + 1, int(np.floor(z / ref.VOXEL)) + 1
        j = int(round(y / ref.VOXEL)) + 1
        assert abs(y / ref.VOXEL - round(y / ref.VOXEL)) < 1e-4, f"{name} slot {n}: y={y} not on a voxel face"
        below, above = int(vox.grid[i, j - 1, k]), int(vox.grid[i, j, k])
        assert below > 0 and vox.materials[below - 1].receptacle, \
            f"{name} slot {n} {(x, y, z)}: below is {vox.materials[below - 1].name if below else 'empty'}"
        assert above == 0, f"{name} slot {n} {(x, y, z)}: above is {vox.materials[above - 1].name}"
    # reachable: for every category, some navigable cell sees the slot within 1.0 m of the
    # object's centre (half its height above the surface)
    assert s.success_by_category.shape == (7, len(s.cams), len(s.slots))
    assert s.success_by_category.any(axis=1).all(), f"{name}: unreachable (category, slot) pairs"
    assert (s.success_cells == s.success_by_category.any(axis=0)).all()
    centres = s.slots[None] + np.stack([np.zeros(7), SIZES[:, 1] / 2, np.zeros(7)], 1)[:, None, :]
    dist = np.linalg.norm(centres[:, None] - s.cams[None, :, None], axis=-1)  # [7, N, S]
    assert (dist[s.success_by_category] <= 1.0 + 1e-6).all()
    seen = s.visible.reshape(len(s.cams), 16, -1).any(1)
    assert (np.broadcast_to(seen, s.success_by_category.shape)[s.success_by_category]).all()


@pytest.mark.parametrize("name", _all_scenes_no_cache())
def test_start_cell_navigable(nocache_scenes, name):
    k = nocache_scenes(name).kitchen
    i, j = k.cells[k.start_cell]
    assert k.navigable[i, j] and k.free[i, j]
    sx, sz, yaw = k.spec.start
    np.testing.assert_allclose(ref.camera_position((i, j))[[0, 2]], [sx, sz], atol=1e-9)
    assert k.start_yaw == int(round(yaw / 90)) % 4


@pytest.mark.parametrize("name", ("synthetic", "kitchen_01", "kitchen_11"))
def test_slot_visibility_matches_reference(nocache_scenes, name):
    if name != "synthetic" and name not in BUILTINS:
        pytest.skip(f"built-in kitchen {name} is not written yet")
    s = nocache_scenes(name)
    rng = np.random.default_rng(5)
    cells = np.arange(len(s.cams)) if name == "synthetic" else rng.choice(len(s.cams), min(40, len(s.cams)), replace=False)
    cams = np.stack([ref.camera_position(s.kitchen.cells[c]) for c in cells])
    want, amb = ref.slot_visibility(s.kitchen, cams, s.slots)
    got = s.visible.reshape(len(s.cams), 16, -1)[cells]
    ok = ~amb
    assert ok.mean() > 0.95
    bad = ok & (got != want)
    assert not bad.any(), f"{name}: visibility differs at (cell, pose, slot) {[(int(cells[a]), b, c) for a, b, c in np.argwhere(bad)[:5]]}"
    assert want.any(), "the sample saw no slot at all"
    # success cells per category: seen from the cell and the object's centre within 1.0 m
    for c in range(7):
        pts = s.slots.astype(np.float64) + np.array([0, SIZES[c, 1] / 2, 0])
        dist = np.linalg.norm(pts[None] - cams[:, None], axis=-1)
        ok_c = ~amb.any(axis=1) & (np.abs(dist - 1.0) > 1e-5)
        succ = want.any(axis=1) & (dist <= 1.0)
        assert not (ok_c & (s.success_by_category[c][cells] != succ)).any(), f"{name}: category {c}"


def test_apple_one_metre_ahead_shows_up(synthetic_scene_32):
    s = synthetic_scene_32
    k = s.kitchen
    cell = k.start_cell
    cam = s.cams[cell].astype(np.float64)
    apple = objects.CATEGORIES.index("Apple")
    # (i) the real table slot exactly 1.0 m ahead (conftest geometry), others behind the camera
    table = np.nonzero((np.abs(s.slots[:, 0] - cam[0]) < 1e-6) & (np.abs(s.slots[:, 2] - cam[2] - 1.0) < 1e-6))[0]
    assert len(table) == 1, "the synthetic kitchen lost its slot 1 m in front of the start"
    behind = [n for n in np.nonzero(s.slots[:, 2] < cam[2])[0] if n != table[0]][: objects.NUM_CATEGORIES - 1]
    slot_idx = np.array(behind[:apple] + [table[0]] + behind[apple:], np.int32)
    assert slot_idx[apple] == table[0]
    for pitch in range(4):  # the Apple is 37.6° below the horizon: seen unless looking up 30°
        f = render(s, cell, 0, pitch, placement=_placement(slot_idx))
        assert (f.classes == objects.OBJECT_CLASS_IDS[apple]).any() == (pitch != 0), f"pitch {pitch}"
        others = [c for c in objects.OBJECT_CLASS_IDS if c != objects.OBJECT_CLASS_IDS[apple]]
        assert not np.isin(f.classes, others).any()
    # (ii) an Apple floating 1.0 m ahead on the optical axis of the level camera
    pts = np.repeat((cam - np.array([0.0, 0.0, 1.0]))[None], objects.NUM_CATEGORIES, 0)  # behind
    pts[apple] = cam + np.array([0.0, -objects.SIZES[apple, 1] / 2, 1.0])
    pl = _placement(np.arange(objects.NUM_CATEGORIES))
    pose = s.pose_index(cell, 0, 1)
    rgbc, depth = static_cached(s.cache_rgbc, s.cache_depth, pose, 32)
    compose = jax.jit(lambda *a: compose_objects(ray_tables(32), *a))
    rgbc, depth, hit, _ = compose(rgbc, depth, jnp.asarray(cam, jnp.float32), jnp.int32(0), jnp.int32(1),
                                  jnp.asarray(pts, jnp.float32), pl)
    cls = np.asarray(rgbc) >> 24
    mask = cls == objects.OBJECT_CLASS_IDS[apple]
    assert mask[15:17, 15:17].all() and mask.sum() == 4, mask.astype(int)[13:19, 13:19]
    np.testing.assert_allclose(np.asarray(depth)[mask], 1.0 - objects.SIZES[apple, 2] / 2, atol=1e-5)
    assert np.asarray(hit).tolist() == [c == apple for c in range(objects.NUM_CATEGORIES)]


def test_wall_in_front_gives_its_distance(synthetic_scene_32):
    s = synthetic_scene_32
    cell = s.kitchen.start_cell
    cam = s.cams[cell]
    for cached in (True, False):
        f = render(s, cell, 3, 1, cached=cached)  # yaw 3 looks along −x: the outer wall at x = 0
        wall = f.classes == CLASS_ID["wall"]
        assert wall[14:18, 14:18].all()
        assert wall.mean() > 0.3
        # planar depth: the whole wall plane x = 0 is at the same depth
        np.testing.assert_allclose(f.depth[wall], cam[0], atol=DEPTH_TOL)
    f = render(s, cell, 0, 1)  # +z: the far wall at z = 3.0 behind the table
    assert abs(f.depth[15, 15] - (3.0 - cam[2])) < DEPTH_TOL


# ----------------------------------------------------------------------------- (d) builtins differ
def test_builtin_kitchens_differ():
    if len(BUILTINS) < 15:
        pytest.skip(f"only {len(BUILTINS)} of the 15 built-in kitchens exist yet")
    from gtajax.world.kitchen_file import builtin_kitchen_names

    assert len(builtin_kitchen_names("train")) == 10 and len(builtin_kitchen_names("test")) == 5
    ks = [load_kitchen(n) for n in BUILTINS]
    areas = [k.navigable_area for k in ks]
    sizes = [k.spec.size for k in ks]
    # no two kitchens alike in size and navigable area; a coincidental equal area is fine
    assert len(set(zip(sizes, areas))) == len(ks), f"kitchens alike: {list(zip(BUILTINS, sizes, areas))}"
    assert len(set(areas)) >= len(ks) - 3, f"navigable areas repeat: {sorted(areas)}"
    assert max(areas) >= 2 * min(areas), f"navigable areas barely vary: {sorted(areas)}"
    assert len(set(sizes)) >= len(ks) - 2, f"kitchen sizes repeat: {sizes}"
    masks = {(k.navigable.shape, k.navigable.tobytes()) for k in ks}
    assert len(masks) == len(ks), "two kitchens have the same navigable grid"
    grids = {k.voxels.grid.tobytes() for k in ks}
    assert len(grids) == len(ks)
    for k in ks:
        assert 10.0 <= k.floor_area <= 80.0, f"{k.name}: floor {k.floor_area} m² is not kitchen-sized"
        assert len(k.cells) >= 30, f"{k.name}: only {len(k.cells)} navigable cells"


# ----------------------------------------------------------------------------- (e) bad input
def test_unknown_kitchen_name():
    with pytest.raises(KitchenError, match="no_such_kitchen"):
        load_kitchen("no_such_kitchen")


def test_pose_off_the_grid(synthetic_scene_16):
    with pytest.raises(KitchenError, match=r"999"):
        synthetic_scene_16.cell_index(999, 999)
    with pytest.raises(KitchenError):
        render(synthetic_scene_16, (999, 999), 0, 1)
    with pytest.raises(KitchenError, match="yaw"):
        render(synthetic_scene_16, 0, 4, 1)
    with pytest.raises(KitchenError, match="pitch"):
        render(synthetic_scene_16, 0, 0, -1)


@pytest.mark.parametrize("bad", [0, -3, 2.5, "32", True, None])
def test_bad_resolution(synthetic_kitchen, bad):
    with pytest.raises(ValueError, match=re.escape(repr(bad))):
        build_scene(synthetic_kitchen, bad)


def test_object_two_metres_away_changes_the_image(scenes):
    """Issue 2: a target 2 m away must change the policy's input even where no pixel centre hits it.

    Each category in turn floats 2 m ahead on the optical axis of the level camera (a pose of
    kitchen_01 with more than 2.5 m of free view; its 32 px scene is the one the reference test
    above built), centred on it: at 32 px the DishSponge (4 cm tall, 11 cm wide) then lies between
    the pixel centres, so only its area coverage (anti-aliasing) can show it."""
    s = scenes("kitchen_01", 32)
    depth_c = np.asarray(s.cache_depth).reshape(len(s.cams), 4, 4, 32, 32)[:, :, 1, 15:17, 15:17].min(axis=(-2, -1))
    cell, yaw = map(int, np.argwhere(depth_c > 2.5)[0])
    cam = s.cams[cell].astype(np.float64)
    fwd = np.zeros(3)
    fwd[[2, 0, 2, 0][yaw]] = [1.0, 1.0, -1.0, -1.0][yaw]
    pose = s.pose_index(cell, yaw, 1)
    rgbc0, depth0 = static_cached(s.cache_rgbc, s.cache_depth, pose, 32)
    compose = jax.jit(lambda *a: compose_objects(ray_tables(32), *a))
    pl = _placement(np.arange(objects.NUM_CATEGORIES))
    for c, name in enumerate(objects.CATEGORIES):
        pts = np.repeat((cam - fwd)[None], objects.NUM_CATEGORIES, 0)  # the others behind the camera
        pts[c] = cam + 2.0 * fwd - np.array([0.0, objects.SIZES[c, 1] / 2, 0.0])
        rgbc, _, hit, _ = compose(rgbc0, depth0, jnp.asarray(cam, jnp.float32), jnp.int32(yaw), jnp.int32(1),
                                  jnp.asarray(pts, jnp.float32), pl)
        rgb = np.asarray(rgbc) & 0xFFFFFF
        assert (rgb != (np.asarray(rgbc0) & 0xFFFFFF)).any(), f"{name} 2 m ahead leaves the image unchanged"
        if name == "DishSponge":
            assert not bool(np.asarray(hit)[c]), "the sponge was meant to fall between pixel centres"


def test_fenced_is_the_function_and_a_boundary():
    """packed.fenced(f) computes f (plain, under jit, under vmap with an unbatched argument) and
    compiles to a conditional: the boundary XLA keeps."""
    from gtajax.render.packed import fenced

    def f(x, table):
        return x * 2 + table[x % 3], jnp.sum(x)

    x = jnp.arange(12, dtype=jnp.int32).reshape(4, 3)
    table = jnp.asarray([5, 7, 11], jnp.int32)
    want = jax.vmap(f, in_axes=(0, None))(x, table)
    got = jax.jit(jax.vmap(fenced(f), in_axes=(0, None)))(x, table)
    for w, g in zip(want, got):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    np.testing.assert_array_equal(np.asarray(fenced(f)(x[1], table)[0]), np.asarray(f(x[1], table)[0]))
    hlo = jax.jit(jax.vmap(fenced(f), in_axes=(0, None))).lower(x, table).as_text()
    assert "case" in hlo or "conditional" in hlo
    # f's Python runs once per compile, plain or under vmap (the frame is most of the env step's
    # trace time): not again for the zeros branch's shapes or the cond's other branch
    calls = []

    def counted(x, table):
        calls.append(x.shape)
        return f(x, table)

    jax.jit(fenced(counted)).lower(x[1], table)
    assert calls == [(3,)]
    calls.clear()
    jax.jit(jax.vmap(fenced(counted), in_axes=(0, None))).lower(x, table)
    assert calls == [(3,)]  # the per-example shape: vmap traces f once


def test_box_holding_the_camera_or_behind_it_draws_nothing(synthetic_scene_32):
    """The compositor drops the per-pixel ``near > 0`` test (the column's near is clamped at 0 and
    a box holding the camera is hidden): a box around the camera, one touching it, and one behind
    it leave the frame as the static scene, while the same box ahead is drawn with the
    reference's depth."""
    s = synthetic_scene_32
    cell = s.kitchen.start_cell
    cam = s.cams[cell].astype(np.float64)
    pose = s.pose_index(cell, 0, 1)  # yaw 0 looks along +z
    rgbc0, depth0 = static_cached(s.cache_rgbc, s.cache_depth, pose, 32)
    compose = jax.jit(lambda *a: compose_objects(ray_tables(32), *a))
    pl = _placement(np.arange(objects.NUM_CATEGORIES))
    far_away = cam - np.array([0.0, 0.0, 5.0])  # the other boxes well behind the camera
    half = objects.SIZES[0] / 2
    for where, centre in (("around the camera", cam), ("touching the camera", cam + [0.0, 0.0, half[2]]),
                          ("behind the camera", cam - [0.0, 0.0, 0.3]), ("ahead", cam + [0.0, 0.0, 0.6])):
        pts = np.repeat(far_away[None], objects.NUM_CATEGORIES, 0)
        pts[0] = centre - np.array([0.0, half[1], 0.0])  # slots are box bottoms
        rgbc, depth, hit, _ = compose(rgbc0, depth0, jnp.asarray(cam, jnp.float32), jnp.int32(0), jnp.int32(1),
                                      jnp.asarray(pts, jnp.float32), pl)
        changed = (np.asarray(rgbc) != np.asarray(rgbc0)) | (np.asarray(depth) != np.asarray(depth0))
        if where == "ahead":
            lo, hi = ref.object_boxes(pts, np.arange(objects.NUM_CATEGORIES))
            r = ref.render_frame(s.kitchen, cam, 0, 1, 32, lo, hi)
            ok = ~r["ambiguous"] & (r["owner"] == 0)
            assert ok.sum() >= 8 and bool(np.asarray(hit)[0])
            assert np.abs(np.asarray(depth) - r["depth"])[ok].max() <= DEPTH_TOL
        else:
            assert not changed.any(), f"a box {where} changed {int(changed.sum())} pixels"


def test_blend_is_the_rounded_float_blend():
    """objects._blend (two channels per integer product, weight in 1/256) against the float
    formula a + w·(b − a) per channel: within one level, exact at w = 0 and w = 1, class kept."""
    from gtajax.render.objects import _blend

    rng = np.random.default_rng(7)
    a = rng.integers(0, 2**32, 4096, dtype=np.uint64).astype(np.uint32)
    b = rng.integers(0, 2**32, 4096, dtype=np.uint64).astype(np.uint32)
    w = rng.random(4096).astype(np.float32)
    w[:16], w[16:32] = 0.0, 1.0
    got = np.asarray(_blend(jnp.asarray(a), jnp.asarray(b), jnp.asarray(w)))
    for s in (0, 8, 16):
        ca, cb, cg = (a >> s) & 255, (b >> s) & 255, (got >> s) & 255
        want = ca + w.astype(np.float64) * (cb.astype(np.float64) - ca)
        assert np.abs(cg - want).max() <= 0.5 + 1 / 256 * 255 / 2 + 1e-6
        assert (cg[:16] == ca[:16]).all() and (cg[16:32] == cb[16:32]).all()
    assert ((got >> 24) == (a >> 24)).all()


def test_flat_padded_raycast_is_the_raycast():
    """The kitchen build's raycasts read the voxels flat and padded to a size class
    (``raycast.padded_table``, so kitchens share compiles): every ray gives exactly what it gives
    through the [nx, ny, nz] table, rays that leave the grid included."""
    from gtajax.render.raycast import distance_table, padded_table, raycast, raycast_flat

    r = np.random.default_rng(7)
    grid = (r.uniform(size=(13, 7, 11)) < 0.08).astype(np.uint8) * r.integers(1, 5, size=(13, 7, 11)).astype(np.uint8)
    table = distance_table(grid)
    flat, dims = padded_table(table)
    assert flat.size == 1 << 16 and (dims == table.shape).all() and (flat[: table.size] == table.reshape(-1)).all()
    assert padded_table(np.zeros((70, 40, 30), np.uint8))[0].size == 1 << 17  # the next power of two
    o = jnp.asarray(r.uniform(0, 1, size=(3000, 3)) * np.array(table.shape), jnp.float32)
    d = jnp.asarray(r.normal(size=(3000, 3)), jnp.float32)
    a = raycast(jnp.asarray(table), o, d)
    b = raycast_flat(jnp.asarray(flat), jnp.asarray(dims), o, d)
    assert np.isinf(np.asarray(a[0])).any() and np.isfinite(np.asarray(a[0])).any()  # misses and hits
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_kitchens_of_one_size_class_share_the_build_compiles():
    """Two kitchens of different grid shapes and numbers of cells and slots, in one size class
    (2^18 to 2^19 voxels, at most 64 candidate slots), compile the pose-cache render and the
    occlusion test once between them, not once each (issue 25's cold start); the render at a
    resolution no other test builds (the occlusion test has no resolution: an earlier test's
    kitchen of the same class may have compiled it already)."""
    from gtajax import scene as scene_lib
    from gtajax.render import visibility

    before = scene_lib._render_block._cache_size(), visibility._occlusion._cache_size()
    a, b = (build_scene(name, resolution=24) for name in ("kitchen_09", "kitchen_11"))
    assert a.kitchen.voxels.grid.shape != b.kitchen.voxels.grid.shape and a.num_poses != b.num_poses
    assert len(a.kitchen.candidate_slots) != len(b.kitchen.candidate_slots)
    assert scene_lib._render_block._cache_size() - before[0] <= 1
    assert visibility._occlusion._cache_size() - before[1] <= 1


# ----------------------------------------------------------------------------- the view command
def test_view_command_writes_the_frame_the_agent_sees(scenes, tmp_path, capsys):
    """``python -m gtajax.view`` (the README's first command), in process: its PNG is the
    kitchen's start pose with seed 3's objects as the env's pose cache composites it, its depth
    PNG the depth's grey levels (0 m white, 5 m and beyond black), and nothing else is left in
    the folder (the writes are atomic)."""
    from PIL import Image

    from gtajax.view import main
    from gtajax.world.placement import sample_placement

    out = tmp_path / "v.png"
    assert main(["kitchen=kitchen_06", "resolution=16", "seed=3", "depth=true", f"out={out}"]) == 0
    assert f"wrote {out} (kitchen_06" in capsys.readouterr().out
    s = scenes("kitchen_06", 16)
    k = s.kitchen
    f = render(s, k.start_cell, k.start_yaw, 1, placement=sample_placement(jax.random.PRNGKey(3), len(s.slots)))
    assert (np.asarray(f.classes) >= objects.OBJECT_CLASS_BASE).sum() >= 3  # seed 3's objects are in view
    rgb = np.asarray(Image.open(out))
    assert rgb.shape == (16, 16, 3)
    np.testing.assert_array_equal(rgb, np.asarray(f.rgb))
    grey = (255 * (1 - np.clip(np.asarray(f.depth) / 5.0, 0, 1))).astype(np.uint8)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "v-depth.png")), grey)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v-depth.png", "v.png"]


@pytest.mark.parametrize("args,words", [
    (["yaw=4"], ["yaw=4", "0..3"]), (["yaw=-2"], ["yaw=-2"]), (["pitch=-1"], ["pitch=-1", "0..3"]),
    (["cell=-2"], ["cell=-2", "-1"]), (["out={tmp}/v.jpg"], ["v.jpg", ".png"]), (["out={tmp}"], [".png"]),
    (["out={tmp}/nope/v.png"], ["nope", "does not exist"]),
])
def test_view_command_refuses_bad_input_before_the_build(args, words, tmp_path, capsys, monkeypatch):
    """One line naming the value, exit 2, and no kitchen built first (the old command built for
    seconds, then failed on the path)."""
    import gtajax.scene
    from gtajax.view import main

    monkeypatch.setattr(gtajax.scene, "build_scene", lambda *a, **kw: pytest.fail("the kitchen was built"))
    with pytest.raises(SystemExit) as exit_:
        main(["kitchen=kitchen_06", "resolution=16"] + [a.format(tmp=tmp_path) for a in args])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert exit_.value.code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    for w in words:
        assert w in err[0], err[0]
    assert list(tmp_path.iterdir()) == []


def test_pitch_tables_are_xlas_cos_and_sin():
    """The compositor reads each pitch's cosine and sine from tables (NumPy's, float32); they must
    be the values XLA computes from the angle inside a compiled step, as the compositor did before
    the tables, or every projected rectangle, anti-aliasing weight and culling test would move."""
    t = ray_tables(32)
    pitch = jnp.asarray(np.tile(np.arange(len(t.pitch)), 64).astype(np.int32))
    cos, sin = jax.jit(lambda p: (jnp.cos(jnp.asarray(t.pitch)[p]), jnp.sin(jnp.asarray(t.pitch)[p])))(pitch)
    np.testing.assert_array_equal(np.asarray(cos), t.cos_pitch[np.asarray(pitch)])
    np.testing.assert_array_equal(np.asarray(sin), t.sin_pitch[np.asarray(pitch)])
    assert t.cos_pitch.dtype == np.float32 and len(set(t.sin_pitch.tolist())) == len(t.pitch) > 1
