"""The AI2-THOR importer (gtajax.world.thor) and its check command (gtajax.interop.thor_check).

The paper-kitchen tests read ``../shared/thor-kitchens`` beside the repository (reference data,
never copied into the repo) and are skipped when it is absent.  A small hand-written THOR-format
kitchen (written to ``tmp_path``, no reference data) covers the importer's mechanics everywhere.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtajax.interop import thor_check, thor_figures
from gtajax.world import thor
from gtajax.world.kitchen import build_kitchen, load_kitchen
from gtajax.world.spec import CELL, KitchenError, KitchenSpec

THOR = (Path(__file__).parents[1] / ".." / "shared" / "thor-kitchens").resolve()
needs_thor = pytest.mark.skipif(not (THOR / "start_poses.json").is_file(),
                                reason=f"AI2-THOR kitchen data not found at {THOR} (reference data beside the repo)")

TRAIN = [f"FloorPlan{i}" for i in range(1, 11)]
TEST = [f"FloorPlan{i}" for i in range(21, 26)]

# Acceptance figures, per kitchen (the brief asked for ≥ 90 % of the data's cells navigable and
# few navigable cells the data does not list).  Measured with the defaults (kerbs on): 100.0 % of
# the data's cells navigable in all 15 paper kitchens, and 0–2 extra cells (the paper's start
# cell of FloorPlan10 and the bridges that join isolated listed cells to the start's region).
MIN_DATA_NAVIGABLE_PCT = 98.0
MAX_EXTRA_FRACTION = 0.03  # extra navigable cells / the data's cells
# With kerbs=False (unlisted free cells next to listed ones stay open): measured 100.0 % and
# 0–22 % extra cells (FloorPlan23: 27 of 123, FloorPlan24: 14 of 78).
MAX_EXTRA_FRACTION_NO_KERBS = 0.25
MIN_SLOTS = 7  # one per object category (gtajax.env.bank)


# --------------------------------------------------------------------------------------------
# A tiny THOR-format kitchen (hand-written here, not reference data)


def _obj(kind, lo, hi, pickupable=False, i=0):
    return {"objectId": f"{kind}|{i}", "objectType": kind, "position": [(a + b) / 2 for a, b in zip(lo, hi)],
            "rotation": [0, 0, 0], "aabb": {"min": lo, "max": hi}, "receptacle": kind in ("CounterTop", "DiningTable"),
            "pickupable": pickupable, "openable": False, "isOpen": False, "parentReceptacles": []}


def _write_tiny(root: Path, name: str = "FloorPlan1", start: bool = True) -> Path:
    """A 3 m × 3 m room: an L-shaped counter (its box covers open floor), a fridge, a mug."""
    folder = root / name
    folder.mkdir(parents=True)
    objs = [
        _obj("Floor", [-1.5, -0.1, -1.5], [1.5, 0.0, 1.5]),
        _obj("CounterTop", [-1.5, 0.9, -1.5], [1.5, 0.92, 0.0]),  # L: only the z < -0.9 band and x < -0.9 are real
        _obj("Fridge", [0.8, 0.0, 0.8], [1.5, 1.8, 1.5]),
        _obj("Mug", [-1.3, 0.92, -1.3], [-1.2, 1.02, -1.2], pickupable=True),
        _obj("Apple", [-1.0, 0.92, -1.3], [-0.9, 1.02, -1.2], pickupable=True),
        _obj("StoveBurner", [0.0, 0.92, -1.4], [0.2, 0.95, -1.2]),
    ]
    (folder / "objects.json").write_text(json.dumps(objs))
    reach = []
    for gx in range(-2, 5):
        for gz in range(-2, 5):
            x, z = gx * CELL, gz * CELL
            if x <= 1.0 and z <= 1.0 and not (x >= 0.5 and z >= 0.5):
                reach.append({"x": x, "z": z})
    (folder / "reachable.json").write_text(json.dumps(reach))
    if start:
        (root / "start_poses.json").write_text(json.dumps(
            {"train": [name], "test": [], "poses": {name: {"x": 0.0, "z": 0.25, "yaw": 268.0}}}))
    return folder


def test_tiny_kitchen_import(tmp_path):
    folder = _write_tiny(tmp_path)
    spec = thor.load_thor_kitchen(folder)
    assert isinstance(spec, KitchenSpec) and spec.name == "FloorPlan1" and spec.split == "train"
    # AI2-THOR grid points land on cell centres: (x − origin) / 0.25 − 0.5 is an integer.
    for o in spec.origin:
        assert abs((0.0 - o) / CELL - 0.5 - round((0.0 - o) / CELL - 0.5)) < 1e-9
    assert spec.start[2] == 270.0
    assert abs(spec.start[0] + spec.origin[0] - 0.0) < 1e-9 and abs(spec.start[1] + spec.origin[1] - 0.25) < 1e-9
    k = build_kitchen(spec)
    reach = thor.thor_reachable_cells(spec, folder)
    data = np.zeros_like(k.navigable)
    data[reach[:, 0], reach[:, 1]] = True
    assert (k.navigable == data).all()  # kerbs on: exactly the listed cells
    mats = {spec.materials[b.material].cls for b in spec.boxes}
    assert {"counter", "cabinet", "fridge", "clutter", "stove", "burner"} <= mats
    # the target categories are not part of the static scene; the counter holds slots
    assert not any(b.lo[0] < spec.size[0] and "apple" in b.material for b in spec.boxes)
    assert "counter" in thor_figures.slot_classes(spec, k.candidate_slots)
    # load_kitchen accepts the spec as a reference
    assert load_kitchen(spec).spec is spec


def test_tiny_kitchen_defaults_and_errors(tmp_path):
    folder = _write_tiny(tmp_path, start=False)
    spec = thor.load_thor_kitchen(folder)
    reach = thor.thor_reachable_cells(spec, folder)
    # documented start: the listed cell nearest the centroid, yaw 0
    c = reach.mean(axis=0)
    best = reach[np.argmin(((reach - c) ** 2).sum(1))]
    assert spec.start == ((best[0] + 0.5) * CELL, (best[1] + 0.5) * CELL, 0.0)
    with pytest.raises(KitchenError, match="does not exist"):
        thor.load_thor_kitchen(tmp_path / "nope")
    (folder / "objects.json").write_text("[{")
    thor._load_cached.cache_clear()
    with pytest.raises(KitchenError, match=r"objects\.json.*malformed JSON"):
        thor.load_thor_kitchen(folder)
    (folder / "objects.json").unlink()
    with pytest.raises(KitchenError, match=r"objects\.json does not exist"):
        thor.load_thor_kitchen(folder)
    with pytest.raises(KitchenError, match="missing kitchen folder"):
        thor.thor_kitchen_names(tmp_path, "test")  # FloorPlan21–25 are not there


def _copy_kitchen(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for n in ("objects.json", "reachable.json"):
        (dst / n).write_text((src / n).read_text())
    return dst


@needs_thor
def test_impossible_data_is_rejected(tmp_path):
    """Issue 23, item 7: an object moved 50 m outside the room, an object with a NaN position, a
    reachable point at x = 100: one KitchenError naming the file, the object (point) and the
    bound — instead of a silently identical kitchen or a 102.75 m room."""
    thor._load_cached.cache_clear()
    base = json.loads((THOR / "FloorPlan1" / "objects.json").read_text())
    fridge = next(i for i, o in enumerate(base) if o["objectType"] == "Fridge")
    cases = []
    moved = json.loads(json.dumps(base))
    for k in ("min", "max"):
        moved[fridge]["aabb"][k][0] += 50.0
    moved[fridge]["position"][0] += 50.0
    cases.append(("objects.json", moved, rf"objects\.json: object {fridge} \(Fridge\|.*outside the Floor box"))
    nan = json.loads(json.dumps(base))
    nan[fridge]["position"][0] = float("nan")
    cases.append(("objects.json", nan, rf"objects\.json: object {fridge}: \(Fridge\) position must be three numbers"))
    high = json.loads(json.dumps(base))
    high[fridge]["aabb"]["max"][1] += 50.0
    cases.append(("objects.json", high, rf"object {fridge} \(Fridge.*y \[.*floor top"))
    reach = json.loads((THOR / "FloorPlan1" / "reachable.json").read_text())
    cases.append(("reachable.json", reach + [{"x": 100.0, "z": 0.0}],
                  rf"reachable\.json: point {len(reach)} \(100\.0, 0\.0\) lies outside the Floor box"))
    for j, (name, data, match) in enumerate(cases):
        d = _copy_kitchen(THOR / "FloorPlan1", tmp_path / str(j) / "FloorPlan1")
        (d / name).write_text(json.dumps(data))
        with pytest.raises(KitchenError, match=match):
            thor.load_thor_kitchen(d)
    # without a Floor object: a lone far point is rejected too
    d = _copy_kitchen(THOR / "FloorPlan1", tmp_path / "nofloor" / "FloorPlan1")
    (d / "objects.json").write_text(json.dumps([o for o in base if o["objectType"] != "Floor"]))
    (d / "reachable.json").write_text(json.dumps(reach + [{"x": 100.0, "z": 0.0}]))
    with pytest.raises(KitchenError, match=r"reachable\.json: the reachable points span"):
        thor.load_thor_kitchen(d)


@needs_thor
def test_real_kitchens_are_within_the_bounds():
    """All 30 AI2-THOR kitchens pass the bounds check (no build needed)."""
    for n in (f"FloorPlan{i}" for i in range(1, 31)):
        f = THOR / n
        thor._check_bounds(f, thor._read_objects(f / "objects.json"), thor._reachable_points(f / "reachable.json"))


@pytest.mark.parametrize("args, message", [
    (["{nope}"], "not an AI2-THOR kitchens folder"),  # the folder alone: the older form
    (["folder={nope}", "png=no"], "not an AI2-THOR kitchens folder"),
    (["folder={tmp}", "kitchens=FloorPlan1,FloorPlan2"], "for FloorPlan1, FloorPlan2"),
    ([], "folder="), (["{nope}", "{tmp}"], "expected key=value"),
    (["folder={nope}", "res=big"], "not an integer"), (["folder={nope}", "colour=red"], "unknown key")])
def test_check_command_bad_input(tmp_path, capsys, args, message):
    """thor_check's mistakes are one line on stderr, exit status 2 (the key=value dialect)."""
    with pytest.raises(SystemExit) as e:
        thor_check.main([a.format(nope=tmp_path / "nope", tmp=tmp_path) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("error: ") and message in err[0], err


# --------------------------------------------------------------------------------------------
# The paper's 15 kitchens


@pytest.fixture(scope="module")
def specs():
    return {n: thor.load_thor_kitchen(THOR / n) for n in TRAIN + TEST}


@pytest.fixture(scope="module")
def envs():
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    out = {}
    for split in ("both_seen", "unseen_scenes"):
        env = ObjectNavEnv(EnvConfig(scenes=f"thor:{THOR}", split=split, resolution=16))
        out[split] = (env, env.default_params())
    return out


@pytest.fixture(scope="module")
def scenes(envs):
    return {s.name: s for env, _ in envs.values() for s in env.scenes}


@needs_thor
def test_paper_split():
    assert thor.thor_kitchen_names(THOR, "train") == TRAIN
    assert thor.thor_kitchen_names(THOR, "test") == TEST
    refs = thor.thor_kitchen_refs(THOR, "test")
    assert [r.name for r in refs] == TEST and all(r.split == "test" for r in refs)
    from gtajax.env.splits import split_kitchens

    assert [r.name for r in split_kitchens("unseen_objects", f"thor:{THOR}")] == TRAIN


@needs_thor
def test_all_paper_kitchens_import(specs):
    poses = json.loads((THOR / "start_poses.json").read_text())["poses"]
    for name, spec in specs.items():
        assert spec.split == ("train" if name in TRAIN else "test")
        reach = json.loads((THOR / name / "reachable.json").read_text())
        for p in reach[:5]:
            u = (p["x"] - spec.origin[0]) / CELL - 0.5
            w = (p["z"] - spec.origin[1]) / CELL - 0.5
            assert abs(u - round(u)) < 1e-6 and abs(w - round(w)) < 1e-6, name
        sp = poses[name]
        assert abs(spec.start[0] + spec.origin[0] - sp["x"]) < 1e-6, name
        assert abs(spec.start[1] + spec.origin[1] - sp["z"]) < 1e-6, name
        assert spec.start[2] == (round(sp["yaw"] / 90) % 4) * 90
        for b in spec.boxes:  # inside the room
            assert 0 <= b.lo[0] <= b.hi[0] <= spec.size[0] + 1e-9 and 0 <= b.lo[2] <= b.hi[2] <= spec.size[1] + 1e-9


@needs_thor
def test_navigable_cells_match_data(scenes, specs):
    for name, spec in specs.items():
        f = thor_figures.kitchen_figures(spec, THOR / name, scenes[name])
        assert f["pct"] >= MIN_DATA_NAVIGABLE_PCT, f
        assert f["extra"] <= MAX_EXTRA_FRACTION * f["data"], f


@needs_thor
def test_navigable_cells_without_kerbs():
    for name in ("FloorPlan1", "FloorPlan23"):
        spec = thor.load_thor_kitchen(THOR / name, kerbs=False)
        k = build_kitchen(spec)
        reach = thor.thor_reachable_cells(spec, THOR / name)
        data = np.zeros_like(k.navigable)
        data[reach[:, 0], reach[:, 1]] = True
        assert (data & k.navigable).sum() >= MIN_DATA_NAVIGABLE_PCT / 100 * data.sum()
        assert (k.navigable & ~data).sum() <= MAX_EXTRA_FRACTION_NO_KERBS * data.sum()


@needs_thor
def test_slots_on_counters(scenes, specs):
    for name, spec in specs.items():
        s = scenes[name]
        assert len(s.slots) >= MIN_SLOTS, (name, len(s.slots))
        assert "counter" in thor_figures.slot_classes(spec, s.slots), name


@needs_thor
def test_start_poses_navigable(scenes, specs):
    for name, spec in specs.items():
        k = scenes[name].kitchen
        i, j = k.cells[k.start_cell]
        assert k.navigable[i, j]
        assert ((i + 0.5) * CELL, (j + 0.5) * CELL) == spec.start[:2]
        assert k.start_yaw == int(spec.start[2]) // 90


@needs_thor
def test_episode_in_each_kitchen(envs):
    for split, (env, params) in envs.items():
        names = [s.name for s in env.scenes]
        assert names == (TRAIN if split == "both_seen" else TEST)
        b = 2
        keys = jax.random.split(jax.random.PRNGKey(0), b)
        for i in range(len(names)):
            p = params._replace(kitchens=jnp.array([i], jnp.int32))
            obs, state = env.reset_batch(keys, p)
            assert (np.asarray(state.kitchen) == i).all()
            assert obs["rgb"].shape == (b, 16, 16, 3)
            for t, a in enumerate((0, 2, 0, 1, 4)):
                k = jax.random.split(jax.random.PRNGKey(t + 1), b)
                obs, state, reward, done, info = env.step_batch(k, state, jnp.full((b,), a, jnp.int32), p)
            assert np.isfinite(np.asarray(reward)).all()
            cells = np.asarray(state.cell)
            assert (np.asarray(p.bank.cell_kitchen)[cells] == i).all(), names[i]
            assert math.isclose(float(np.asarray(state.t)[0]), 5.0)


@needs_thor
def test_evaluation_on_thor_kitchens():
    """The evaluation tool on imported kitchens (whose references are specs, not names): the test
    kitchens' split, one episode per kitchen and held-out object, every episode recorded once."""
    from gtajax.evaluate.episodes import evaluate_split
    from gtajax.learn import trainer as T
    from gtajax.learn.policy import init_policy

    cfg = T.TrainConfig(curriculum="feedback", scenes=f"thor:{THOR}", resolution=16, max_episode_steps=12)
    ecfg = T.env_config(cfg)
    pcfg = T.policy_config(cfg, ecfg)
    params = init_policy(jax.random.PRNGKey(0), pcfg)
    r = evaluate_split(cfg, params, pcfg, ecfg, "both_unseen", True, 1, gamma=0.5, chunk=6, pool=4)
    assert r["kitchens"] == TEST and r["episodes"] == len(TEST) * 2 and r["pool"] == 4
    assert r["records"]["kitchen"] == np.repeat(np.arange(len(TEST)), 2).tolist()
    assert all(1 <= n <= 12 for n in r["records"]["length"])
