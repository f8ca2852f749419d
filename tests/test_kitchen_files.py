"""Kitchen file parser (gtajax.world.kitchen_file) and the 15 built-in kitchens."""

from __future__ import annotations

import copy
import importlib.util
import json
import statistics
import sys
from pathlib import Path

import numpy as np
import pytest

from gtajax.world.kitchen_file import (
    BUILTIN_DIR,
    builtin_kitchen_names,
    builtin_kitchen_path,
    load_kitchen_file,
    parse_kitchen,
)
from gtajax.world.spec import CELL, KitchenError, KitchenSpec

ROOT = Path(__file__).resolve().parents[1]


def _stats_module():
    spec = importlib.util.spec_from_file_location("kitchen_stats", ROOT / "scripts" / "kitchen_stats.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses (the key=value spec) look their module up there
    spec.loader.exec_module(mod)
    return mod


STATS = _stats_module()

BASE = {
    "name": "test_kitchen",
    "split": "train",
    "size": [4.0, 3.0],
    "height": 2.6,
    "style": {"wall": "wall/blue", "floor": "floor/wood", "ceiling": "ceiling"},
    "start": {"x": 2.125, "z": 1.625, "yaw": 180},
    "items": [
        {"type": "counter", "at": [0.0, 0.0, 2.0, 0.6], "top": "counter/granite", "body": "cabinet/wood"},
        {"type": "sink", "at": [2.0, 0.0, 3.2, 0.6], "basin": [2.3, 0.15, 2.9, 0.55]},
        {"type": "stove", "at": [3.2, 0.0, 4.0, 0.6]},
        {"type": "fridge", "at": [0.0, 2.2, 0.8, 3.0]},
        {"type": "microwave", "at": [0.2, 0.05, 0.7, 0.4], "base": 0.9},
        {"type": "table", "at": [2.5, 2.0, 3.5, 2.8]},
        {"type": "shelf", "at": [3.65, 0.8, 4.0, 1.8], "levels": [0.4, 0.8, 1.2]},
        {"type": "shelf", "at": [1.0, 2.75, 2.0, 3.0], "levels": [1.5, 1.9], "mounted": True},
        {"type": "stool", "center": [1.375, 1.125]},
        {"type": "appliance", "at": [1.2, 0.05, 1.45, 0.35], "height": 0.4},
        {"type": "garbage", "at": [0.9, 2.6, 1.3, 3.0]},
        {"type": "wall", "at": [1.8, 2.7, 2.0, 3.0]},
        {"type": "door", "side": "x0", "span": [0.8, 1.8]},
        {"type": "window", "side": "z1", "span": [2.4, 3.4]},
        {"type": "box", "material": "clutter", "min": [0.1, 0.9, 0.1], "max": [0.2, 1.0, 0.2], "receptacle": True},
    ],
}


def _write(tmp_path: Path, data, name: str = "bad_kitchen.json") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _variant(**changes) -> dict:
    d = copy.deepcopy(BASE)
    d.update(changes)
    return d


def _with_item(i: int, **changes) -> dict:
    d = copy.deepcopy(BASE)
    d["items"][i].update(changes)
    return d


# ------------------------------------------------------------------------------------------
# The reference file and its macro expansion


def test_base_parses(tmp_path):
    spec = load_kitchen_file(_write(tmp_path, BASE, "ok.json"))
    assert isinstance(spec, KitchenSpec)
    assert spec.name == "test_kitchen" and spec.split == "train"
    assert spec.size == (4.0, 3.0) and spec.height == 2.6
    assert spec.start == (2.125, 1.625, 180.0)
    assert (spec.wall, spec.floor, spec.ceiling) == ("wall/blue", "floor/wood", "ceiling")
    assert spec.source.endswith("ok.json")
    for b in spec.boxes:
        assert b.material in spec.materials
        for lo, hi in zip(b.lo, b.hi):
            assert hi > lo
    assert {"wall/blue", "floor/wood", "ceiling"} <= set(spec.materials)


def _boxes_of(item: dict, **top) -> list:
    d = _variant(items=[item], **top)
    d["start"] = {"x": 3.625, "z": 2.625, "yaw": 0}
    return list(parse_kitchen(d, "mem.json").boxes)


def test_counter_expansion():
    boxes = _boxes_of({"type": "counter", "at": [0.0, 0.0, 2.0, 0.6], "height": 0.95, "top": "counter/marble"})
    tops = [b for b in boxes if b.receptacle]
    assert len(tops) == 1 and len(boxes) == 2
    top = tops[0]
    assert top.material == "counter/marble"
    assert top.hi[1] == pytest.approx(0.95) and top.lo[1] == pytest.approx(0.91)
    assert (top.lo[0], top.lo[2], top.hi[0], top.hi[2]) == (0.0, 0.0, 2.0, 0.6)
    body = [b for b in boxes if not b.receptacle][0]
    assert body.material == "cabinet"
    assert body.lo[1] == 0.0 and body.hi[1] == pytest.approx(top.lo[1])
    assert body.lo[0] == pytest.approx(0.03) and body.hi[0] == pytest.approx(1.97)
    assert body.lo[2] == pytest.approx(0.03) and body.hi[2] == pytest.approx(0.57)


def test_island_is_a_counter():
    a = _boxes_of({"type": "island", "at": [1.0, 1.0, 2.0, 1.5]})
    b = _boxes_of({"type": "counter", "at": [1.0, 1.0, 2.0, 1.5]})
    assert a == b


def test_sink_expansion():
    boxes = _boxes_of({"type": "sink", "at": [0.0, 0.0, 1.2, 0.6], "basin": [0.3, 0.15, 0.9, 0.55], "depth": 0.2})
    rec = [b for b in boxes if b.receptacle]
    basin = [b for b in rec if b.material == "sink"]
    assert len(basin) == 1
    assert basin[0].hi[1] == pytest.approx(0.7)
    assert (basin[0].lo[0], basin[0].lo[2], basin[0].hi[0], basin[0].hi[2]) == (0.3, 0.15, 0.9, 0.55)
    slabs = [b for b in rec if b.material == "counter"]
    assert len(slabs) == 4 and all(b.hi[1] == pytest.approx(0.9) for b in slabs)
    # the slabs cover footprint minus hole exactly
    area = sum((b.hi[0] - b.lo[0]) * (b.hi[2] - b.lo[2]) for b in slabs)
    assert area == pytest.approx(1.2 * 0.6 - 0.6 * 0.4)
    # nothing solid inside the basin between its floor and the top
    for b in boxes:
        if b is basin[0]:
            continue
        inside = b.lo[0] < 0.9 and b.hi[0] > 0.3 and b.lo[2] < 0.55 and b.hi[2] > 0.15
        if inside:
            assert b.hi[1] <= basin[0].lo[1] + 1e-9, b
    # a cabinet body goes down to the floor
    assert any(b.material == "cabinet" and b.lo[1] == 0.0 for b in boxes)


def test_stove_expansion():
    boxes = _boxes_of({"type": "stove", "at": [0.0, 0.0, 0.8, 0.6]})
    body = [b for b in boxes if b.material == "stove"]
    burners = [b for b in boxes if b.material == "burner"]
    assert len(body) == 1 and body[0].receptacle and body[0].hi[1] == pytest.approx(0.9)
    assert len(burners) == 4 and not any(b.receptacle for b in burners)
    for b in burners:
        assert b.lo[1] == pytest.approx(0.9) and 0.01 <= b.hi[1] - b.lo[1] <= 0.015 + 1e-9
        assert b.hi[0] - b.lo[0] == pytest.approx(0.18)


def test_table_shelf_stool_expansion():
    boxes = _boxes_of({"type": "table", "at": [1.0, 1.0, 2.0, 1.8]})
    assert len(boxes) == 5
    top = [b for b in boxes if b.receptacle]
    assert len(top) == 1 and top[0].hi[1] == pytest.approx(0.75)
    legs = [b for b in boxes if not b.receptacle]
    assert all(b.lo[1] == 0.0 and b.hi[0] - b.lo[0] == pytest.approx(0.05) for b in legs)

    boxes = _boxes_of({"type": "shelf", "at": [0.0, 1.0, 0.35, 2.0], "levels": [0.8, 0.4, 1.2]})
    boards = sorted((b for b in boxes if b.receptacle), key=lambda b: b.hi[1])
    assert [b.hi[1] for b in boards] == pytest.approx([0.4, 0.8, 1.2])
    uprights = [b for b in boxes if not b.receptacle]
    assert len(uprights) == 2 and all(b.lo[1] == 0.0 and b.hi[1] == pytest.approx(1.2) for b in uprights)

    boxes = _boxes_of({"type": "shelf", "at": [0.0, 1.0, 0.3, 2.0], "levels": [1.4, 1.8], "mounted": True})
    assert min(b.lo[1] for b in boxes) == pytest.approx(1.37)

    boxes = _boxes_of({"type": "stool", "center": [1.375, 1.125]})
    assert len(boxes) == 2 and not any(b.receptacle for b in boxes)
    seat = max(boxes, key=lambda b: b.hi[1])
    assert seat.hi[1] == pytest.approx(0.65) and seat.hi[0] - seat.lo[0] == pytest.approx(0.35)


def test_panels_walls_boxes():
    spec = parse_kitchen(BASE, "mem.json")
    doors = [b for b in spec.boxes if b.material == "door"]
    assert len(doors) == 1
    d = doors[0]
    assert (d.lo, d.hi) == ((0.0, 0.0, 0.8), (0.02, 2.1, 1.8))
    w = [b for b in spec.boxes if b.material == "window"][0]
    assert w.lo == (2.4, 1.0, 2.98) and w.hi == (3.4, 1.8, 3.0)
    walls = [b for b in spec.boxes if b.material == "wall/blue"]
    assert len(walls) == 1 and walls[0].lo[1] == 0.0 and walls[0].hi[1] == 2.6
    clutter = [b for b in spec.boxes if b.material == "clutter"]
    assert len(clutter) == 1 and clutter[0].receptacle
    mw = [b for b in spec.boxes if b.material == "microwave"][0]
    assert mw.lo[1] == pytest.approx(0.9) and mw.hi[1] == pytest.approx(1.2) and not mw.receptacle
    assert not any(b.receptacle for b in spec.boxes if b.material in ("fridge", "garbage", "appliance"))


def test_receptacles_are_exactly_the_listed_ones():
    spec = parse_kitchen(BASE, "mem.json")
    rec = {b.material for b in spec.boxes if b.receptacle}
    assert rec == {"counter/granite", "counter", "sink", "stove", "table", "shelf", "clutter"}


def test_custom_material():
    d = _variant(materials={"counter/pink": {"rgb": [250, 180, 200], "class": "counter"}})
    d["items"][0]["top"] = "counter/pink"
    spec = parse_kitchen(d, "mem.json")
    m = spec.materials["counter/pink"]
    assert m.rgb == (250, 180, 200) and m.cls == "counter"
    assert any(b.material == "counter/pink" and b.receptacle for b in spec.boxes)


def test_defaults():
    d = _variant()
    del d["height"], d["style"]
    spec = parse_kitchen(d, "mem.json")
    assert spec.height == 2.6 and (spec.wall, spec.floor, spec.ceiling) == ("wall", "floor", "ceiling")


# ------------------------------------------------------------------------------------------
# Errors: one line, names the file and the value


BAD_CASES = {
    "malformed_json": ('{"name": "x", "split": "train",', "malformed JSON"),
    "duplicate_key": ('{"name": "a", "name": "b"}', "duplicate key 'name'"),
    "top_not_object": ("[1, 2]", "top level must be a JSON object"),
    "missing_top_key": (lambda: {k: v for k, v in BASE.items() if k != "start"}, "missing key 'start'"),
    "unknown_top_key": (lambda: _variant(colour="red"), "unknown key 'colour'"),
    "bad_split": (lambda: _variant(split="val"), "'val'"),
    "bad_size": (lambda: _variant(size=[4.0, -3.0]), "-3"),
    "size_not_list": (lambda: _variant(size=4.0), "'size' must be a list of 2 numbers"),
    "low_ceiling": (lambda: _variant(height=1.5), "'height' 1.5"),
    "unknown_item_type": (lambda: _variant(items=[{"type": "sofa", "at": [0, 0, 1, 1]}]), "unknown item type 'sofa'; allowed: counter"),
    "item_missing_type": (lambda: _variant(items=[{"at": [0, 0, 1, 1]}]), "item 0: missing key 'type'"),
    "item_missing_key": (lambda: _variant(items=[{"type": "counter"}]), "item 0 (counter): missing key 'at'"),
    "item_unknown_key": (lambda: _with_item(2, colour="red"), "item 2 (stove): unknown key 'colour'"),
    "unknown_material": (lambda: _with_item(0, top="counter/gold"), "unknown material 'counter/gold' for 'top'; allowed: "),
    "negative_size": (lambda: _with_item(0, at=[1.0, 0.0, 0.5, 0.6]), "item 0 (counter): 'at' x1 0.5 <= x0 1 (negative size)"),
    "negative_size_z": (lambda: _with_item(3, at=[0.0, 3.0, 0.8, 2.2]), "item 3 (fridge): 'at' z1 2.2 <= z0 3 (negative size)"),
    "zero_height": (lambda: _with_item(3, height=0), "item 3 (fridge): 'height' 0 must be > 0"),
    "bad_number": (lambda: _with_item(5, height="tall"), "item 5 (table): 'height' must be a number, got 'tall'"),
    "outside_x": (lambda: _with_item(2, at=[3.2, 0.0, 4.3, 0.6]), "item 2 (stove): box x 3.2..4.3 outside the room [0, 4]"),
    "outside_y": (lambda: _with_item(3, height=2.8), "item 3 (fridge): box y 0..2.8 outside the room [0, 2.6]"),
    "outside_z": (lambda: _with_item(5, at=[2.5, 2.0, 3.5, 3.1]), "box z 2..3.1 outside the room [0, 3]"),
    "box_negative": (lambda: _with_item(14, max=[0.2, 0.8, 0.2]), "item 14 (box): 'max' y 0.8 <= 'min' y 0.9"),
    "start_off_centre": (lambda: _variant(start={"x": 2.0, "z": 1.625, "yaw": 0}), "start: 'x' 2 is not a cell centre"),
    "start_outside": (lambda: _variant(start={"x": 4.125, "z": 1.625, "yaw": 0}), "start: 'x' 4.125 outside"),
    "start_blocked": (lambda: _variant(start={"x": 1.375, "z": 1.125, "yaw": 0}), "start: (1.375, 1.125) is blocked by item 8 (stool)"),
    "start_bad_yaw": (lambda: _variant(start={"x": 2.125, "z": 1.625, "yaw": 45}), "'yaw' 45 must be one of 0, 90, 180, 270"),
    "start_missing": (lambda: _variant(start={"x": 2.125, "z": 1.625}), "start: missing key 'yaw'"),
    "material_bad_class": (lambda: _variant(materials={"thing/x": {"rgb": [1, 2, 3], "class": "sofa"}}), "unknown class 'sofa'"),
    "material_bad_rgb": (lambda: _variant(materials={"counter/x": {"rgb": [1, 2, 300], "class": "counter"}}), "[1, 2, 300]"),
    "material_redefined": (lambda: _variant(materials={"counter": {"rgb": [1, 2, 3], "class": "counter"}}), "material 'counter': redefines a built-in"),
    "material_missing_key": (lambda: _variant(materials={"counter/x": {"rgb": [1, 2, 3]}}), "material 'counter/x': missing key 'class'"),
    "style_wrong_class": (lambda: _variant(style={"wall": "counter"}), "style: 'wall' material 'counter' has class 'counter'"),
    "style_unknown": (lambda: _variant(style={"floor": "floor/gold"}), "unknown material 'floor/gold'"),
    "basin_outside": (lambda: _with_item(1, basin=[1.9, 0.15, 2.9, 0.55]), "item 1 (sink): 'basin' [1.9, 0.15, 2.9, 0.55] is not inside"),
    "basin_too_shallow": (lambda: _with_item(1, depth=0.03), "item 1 (sink): 'depth' 0.03"),
    "door_bad_side": (lambda: _with_item(12, side="north"), "item 12 (door): 'side' 'north'"),
    "door_span_outside": (lambda: _with_item(12, span=[2.5, 3.5]), "'span' [2.5, 3.5] outside wall x0 of length 3"),
    "window_upside_down": (lambda: _with_item(13, bottom=1.9), "item 13 (window): 'top' 1.8 <= 'bottom' 1.9"),
    "mounted_too_low": (lambda: _with_item(7, levels=[0.9, 1.5]), "mounted shelf 'levels' 0.9 < 1.2"),
    "shelf_levels_bad": (lambda: _with_item(6, levels=[]), "item 6 (shelf): 'levels' must be a non-empty list"),
    "bool_expected": (lambda: _with_item(14, receptacle="yes"), "'receptacle' must be true or false, got 'yes'"),
    "items_not_list": (lambda: _variant(items={"type": "counter"}), "'items' must be a list"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_file(tmp_path, case):
    data, needle = BAD_CASES[case]
    path = _write(tmp_path, data() if callable(data) else data, f"bad_{case}.json")
    with pytest.raises(KitchenError) as ei:
        load_kitchen_file(path)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(f"kitchen file {path}: "), msg
    assert f"bad_{case}.json" in msg
    assert needle in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(KitchenError, match="nowhere.json: cannot read"):
        load_kitchen_file(tmp_path / "nowhere.json")


# ------------------------------------------------------------------------------------------
# The built-in kitchens

NAMES = [f"kitchen_{i:02d}" for i in range(1, 16)]


def test_builtin_names_and_splits():
    assert builtin_kitchen_names() == NAMES
    assert builtin_kitchen_names("train") == NAMES[:10]
    assert builtin_kitchen_names("test") == NAMES[10:]
    assert builtin_kitchen_path("kitchen_07") == BUILTIN_DIR / "kitchen_07.json"
    with pytest.raises(KitchenError, match=r"unknown kitchen 'kitchen_99'; allowed: kitchen_01, .*kitchen_15"):
        builtin_kitchen_path("kitchen_99")
    with pytest.raises(KitchenError, match="unknown split 'val'"):
        builtin_kitchen_names("val")


@pytest.fixture(scope="module")
def builtins() -> dict[str, KitchenSpec]:
    return {n: load_kitchen_file(builtin_kitchen_path(n)) for n in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_builtin_parses_and_is_complete(builtins, name):
    spec = builtins[name]
    assert spec.name == name
    assert spec.split == ("train" if int(name[-2:]) <= 10 else "test")
    classes = {spec.materials[b.material].cls for b in spec.boxes}
    for needed in ("fridge", "sink", "counter", "cabinet", "stove", "burner", "microwave"):
        assert needed in classes, (name, needed)
    assert any(b.receptacle for b in spec.boxes)
    for b in spec.boxes:
        assert b.material in spec.materials
    # the start is navigable, and so is a good part of the floor
    nav = STATS.navigable_cells(spec)
    i, j = int(spec.start[0] // CELL), int(spec.start[1] // CELL)
    assert nav[i, j]
    free, ties = STATS.free_cells(spec)
    assert ties == 0, "a box edge exactly 0.2 m from a cell centre makes navigability ambiguous"
    # counters are approachable: most receptacle top area below 1.6 m is within reach
    reach, total = STATS.receptacle_reach(spec, nav)
    assert reach / total > 0.5


def test_builtin_distribution(builtins):
    specs = list(builtins.values())
    floor = [s.size[0] * s.size[1] for s in specs]
    nav = [STATS.navigable_cells(s).sum() * CELL * CELL for s in specs]
    assert 10 <= min(floor) <= 13 and 50 <= max(floor) <= 56 and 19 <= statistics.median(floor) <= 25
    assert 2 <= min(nav) <= 4 and 15 <= max(nav) <= 20 and 6 <= statistics.median(nav) <= 8.5
    raw = {n: json.loads(builtin_kitchen_path(n).read_text()) for n in NAMES}
    with_type = lambda t: sum(any(it["type"] == t for it in r["items"]) for r in raw.values())  # noqa: E731
    assert 7 <= with_type("table") <= 8
    assert 4 <= with_type("shelf") <= 6
    # the kitchens really differ: no two share a size and style
    keys = {(tuple(r["size"]), json.dumps(r["style"], sort_keys=True)) for r in raw.values()}
    assert len(keys) == len(NAMES)


def test_doc_example_parses(tmp_path):
    import re

    text = (ROOT / "docs" / "kitchen_format.md").read_text()
    blocks = [b for b in re.findall(r"```json\n(.*?)```", text, re.S) if '"name"' in b]
    assert blocks
    spec = load_kitchen_file(_write(tmp_path, blocks[0], "my_kitchen.json"))
    assert spec.name == "my_kitchen" and "counter/pink" in spec.materials
    assert STATS.navigable_cells(spec).sum() > 20


def test_stats_script_runs(capsys):
    assert STATS.main(["kitchens=kitchen_01,kitchen_15", "map=true"]) == 0
    out = capsys.readouterr().out
    assert "kitchen_01" in out and "kitchen_15" in out and "median" in out and "S" in out


@pytest.mark.parametrize("name", [f"kitchen_{i:02d}" for i in range(1, 16)])
def test_all_pairs_distances_equal_one_bfs_per_cell(name):
    """The scene build's all-sources BFS (navigation.all_pairs_distances, SPL's and the shaping's
    geodesics) against the plain one-source-at-a-time BFS, on every built-in kitchen and on a
    grid cut in two (unreachable pairs are -1)."""
    from gtajax.world import navigation
    from gtajax.world.kitchen import load_kitchen

    k = load_kitchen(name)
    c = k.cells
    ref = np.stack([navigation.bfs_distances(k.navigable, tuple(x))[c[:, 0], c[:, 1]] for x in c])
    assert np.array_equal(navigation.all_pairs_distances(k.navigable, c), ref)
    split = k.navigable.copy()
    split[:, split.shape[1] // 2] = False
    cs = np.argwhere(split)
    ref = np.stack([navigation.bfs_distances(split, tuple(x))[cs[:, 0], cs[:, 1]] for x in cs])
    got = navigation.all_pairs_distances(split, cs)
    assert np.array_equal(got, ref) and (got < 0).any()
