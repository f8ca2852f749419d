"""Kitchen data files: JSON → ``KitchenSpec`` (docs/design.md §1; format in ``docs/kitchen_format.md``).

A kitchen file is one JSON object: room size, style materials, a fixed start pose and a list of
*items* (counters, sinks, stoves, fridges, tables, shelves, walls, doors …).  Every item is a
macro that expands into axis-aligned primitive ``Box`` es in the kitchen's local frame (metres,
``y`` up, floor ``[0, size_x] × [0, size_z]`` at ``y = 0``).  The receptacle boxes — whose top
faces hold object slots — are exactly: counter / island / sink top slabs, the sink's basin floor,
the stove body, table tops, shelf boards, and ``box`` items with ``"receptacle": true``.

Validation is strict: every problem raises ``KitchenError`` with one line that names the file,
the item (index in ``items``, from 0, and its type) and the offending value.

The 15 built-in kitchens live in ``gtajax/world/kitchens/``: ``kitchen_01`` … ``kitchen_10``
(split ``train``) and ``kitchen_11`` … ``kitchen_15`` (split ``test``).  A user kitchen is any
JSON file in this format, loaded by path with ``load_kitchen_file``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from gtajax.world.materials import BUILTIN_MATERIALS, STATIC_CLASSES, Material, make_material
from gtajax.world.spec import AGENT_HEIGHT, AGENT_RADIUS, CELL, SPLITS, Box, KitchenError, KitchenSpec

BUILTIN_DIR: Path = Path(__file__).resolve().parent / "kitchens"

EPS = 1e-6
DEFAULT_CEILING = 2.6
YAWS = (0, 90, 180, 270)

# Macro constants (metres).
COUNTER_HEIGHT = 0.9
TOP_THICKNESS = 0.04
BODY_INSET = 0.03
SINK_DEPTH = 0.18
BASIN_FLOOR = 0.03  # thickness of the basin-floor slab
BASIN_WALL = 0.03  # thickness of the sink-material lining of the basin
BURNER_SIZE = 0.18
BURNER_HEIGHT = 0.015
FRIDGE_HEIGHT = 1.85
APPLIANCE_HEIGHT = 0.3
TABLE_HEIGHT = 0.75
LEG = 0.05
SHELF_THICKNESS = 0.03
MOUNTED_MIN_LEVEL = 1.2
STOOL_HEIGHT = 0.65
STOOL_SIZE = 0.35
GARBAGE_HEIGHT = 0.6
PANEL = 0.02  # door / window thickness
DOOR_SPAN_Y = (0.0, 2.1)
WINDOW_SPAN_Y = (1.0, 1.8)

TOP_KEYS = {"name", "split", "size", "height", "style", "materials", "start", "items", "description"}
REQUIRED_TOP = ("name", "split", "size", "start", "items")
STYLE_KEYS = ("wall", "floor", "ceiling")

# Item type -> (required keys, optional keys).  "type" and "label" are always allowed.
_COUNTER_OPT = {"height", "thickness", "top", "body", "inset"}
ITEM_KEYS: dict[str, tuple[set[str], set[str]]] = {
    "counter": ({"at"}, _COUNTER_OPT),
    "island": ({"at"}, _COUNTER_OPT),
    "sink": ({"at", "basin"}, _COUNTER_OPT | {"depth", "material"}),
    "stove": ({"at"}, {"height", "material", "burner", "burner_size"}),
    "fridge": ({"at"}, {"height", "material"}),
    "microwave": ({"at"}, {"base", "height", "material"}),
    "appliance": ({"at"}, {"base", "height", "material"}),
    "table": ({"at"}, {"height", "thickness", "material", "leg"}),
    "shelf": ({"at", "levels"}, {"thickness", "material", "mounted"}),
    "stool": ({"center"}, {"height", "size", "thickness", "material", "leg"}),
    "garbage": ({"at"}, {"height", "material"}),
    "wall": ({"at"}, {"bottom", "top", "material"}),
    "door": ({"side", "span"}, {"bottom", "top", "material"}),
    "window": ({"side", "span"}, {"bottom", "top", "material"}),
    "box": ({"material", "min", "max"}, {"receptacle"}),
}
ITEM_TYPES: tuple[str, ...] = tuple(ITEM_KEYS)


# --------------------------------------------------------------------------------------------
# Built-in kitchens


def builtin_kitchen_names(split: str | None = None) -> list[str]:
    """Sorted names of the built-in kitchens, optionally only those of ``split`` ("train"/"test")."""
    if split is not None and split not in SPLITS:
        raise KitchenError(f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
    names = sorted(p.stem for p in BUILTIN_DIR.glob("*.json"))
    if split is None:
        return names
    out = []
    for n in names:
        try:
            raw = json.loads((BUILTIN_DIR / f"{n}.json").read_text())
        except (OSError, ValueError) as e:  # pragma: no cover - shipped files are valid
            raise KitchenError(f"kitchen file {BUILTIN_DIR / (n + '.json')}: cannot read: {e}") from None
        if isinstance(raw, dict) and raw.get("split") == split:
            out.append(n)
    return out


def builtin_kitchen_path(name: str) -> Path:
    """Path of a built-in kitchen file by name (``"kitchen_03"``); KitchenError for unknown names."""
    names = builtin_kitchen_names()
    if name not in names:
        raise KitchenError(f"unknown kitchen {name!r}; allowed: {', '.join(names)}")
    return BUILTIN_DIR / f"{name}.json"


# --------------------------------------------------------------------------------------------
# Parsing helpers


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _fmt(v: float) -> str:
    return f"{v:g}"


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


class _Ctx:
    """Raises KitchenError with the file (and item) prefix."""

    def __init__(self, path: str):
        self.path = path
        self.where = ""

    def fail(self, msg: str) -> None:
        prefix = f"kitchen file {self.path}: "
        if self.where:
            prefix += f"{self.where}: "
        raise KitchenError(prefix + msg)

    # -- typed getters -----------------------------------------------------------------------
    def num(self, d: dict, key: str, default: float | None = None, *, positive: bool = False,
            nonneg: bool = False) -> float:
        if key not in d:
            if default is None:
                self.fail(f"missing key {key!r}")
            return float(default)
        v = d[key]
        if not _is_num(v):
            self.fail(f"{key!r} must be a number, got {v!r}")
        if positive and v <= 0:
            self.fail(f"{key!r} {_fmt(v)} must be > 0 (non-positive size)")
        if nonneg and v < 0:
            self.fail(f"{key!r} {_fmt(v)} must be >= 0")
        return float(v)

    def nums(self, d: dict, key: str, n: int) -> list[float]:
        if key not in d:
            self.fail(f"missing key {key!r}")
        v = d[key]
        if not isinstance(v, list) or len(v) != n or not all(_is_num(x) for x in v):
            self.fail(f"{key!r} must be a list of {n} numbers, got {v!r}")
        return [float(x) for x in v]

    def rect(self, d: dict, key: str) -> tuple[float, float, float, float]:
        x0, z0, x1, z1 = self.nums(d, key, 4)
        if x1 <= x0:
            self.fail(f"{key!r} x1 {_fmt(x1)} <= x0 {_fmt(x0)} (negative size)")
        if z1 <= z0:
            self.fail(f"{key!r} z1 {_fmt(z1)} <= z0 {_fmt(z0)} (negative size)")
        return x0, z0, x1, z1

    def boolean(self, d: dict, key: str, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            self.fail(f"{key!r} must be true or false, got {v!r}")
        return v

    def string(self, d: dict, key: str) -> str:
        if key not in d:
            self.fail(f"missing key {key!r}")
        v = d[key]
        if not isinstance(v, str) or not v:
            self.fail(f"{key!r} must be a non-empty string, got {v!r}")
        return v

    def keys(self, d: dict, required: tuple[str, ...] | set[str], allowed: set[str]) -> None:
        for k in sorted(required):
            if k not in d:
                self.fail(f"missing key {k!r}")
        for k in d:
            if k not in allowed:
                self.fail(f"unknown key {k!r}; allowed: {', '.join(sorted(allowed))}")


def _ring(outer, inner, y0: float, y1: float, material: str, receptacle: bool = False) -> list[Box]:
    """Boxes covering rectangle ``outer`` minus rectangle ``inner`` (clipped to it), y0..y1."""
    ox0, oz0, ox1, oz1 = outer
    ix0, iz0 = max(inner[0], ox0), max(inner[1], oz0)
    ix1, iz1 = min(inner[2], ox1), min(inner[3], oz1)
    if ix1 <= ix0 or iz1 <= iz0:  # no overlap: the whole outer rectangle
        return [Box(material, (ox0, y0, oz0), (ox1, y1, oz1), receptacle)]
    parts = [
        (ox0, oz0, ox1, iz0),  # z0 strip, full width
        (ox0, iz1, ox1, oz1),  # z1 strip, full width
        (ox0, iz0, ix0, iz1),  # x0 strip
        (ix1, iz0, ox1, iz1),  # x1 strip
    ]
    return [
        Box(material, (a, y0, b), (c, y1, d), receptacle)
        for a, b, c, d in parts
        if c - a > EPS and d - b > EPS
    ]


def _disc_hits_rect(cx: float, cz: float, r: float, x0: float, z0: float, x1: float, z1: float) -> bool:
    """Does the open disc of radius r around (cx, cz) intersect the rectangle?"""
    dx = max(x0 - cx, 0.0, cx - x1)
    dz = max(z0 - cz, 0.0, cz - z1)
    return dx * dx + dz * dz < r * r - EPS


# --------------------------------------------------------------------------------------------
# Item macros


class _Parser:
    def __init__(self, path: str, raw: Any):
        self.c = _Ctx(path)
        self.raw = raw
        self.materials: dict[str, Material] = {}

    # -- materials ---------------------------------------------------------------------------
    def material(self, d: dict, key: str, default: str) -> str:
        name = d.get(key, default)
        if not isinstance(name, str) or name not in self.materials:
            allowed = ", ".join(sorted(self.materials))
            self.c.fail(f"unknown material {name!r} for {key!r}; allowed: {allowed}")
        return name

    def parse_materials(self, raw: Any) -> None:
        self.materials = dict(BUILTIN_MATERIALS)
        if raw is None:
            return
        c = self.c
        if not isinstance(raw, dict):
            c.fail(f"'materials' must be an object {{name: {{rgb, class}}}}, got {raw!r}")
        for name, m in raw.items():
            c.where = f"material {name!r}"
            if not name:
                c.fail("material name must be non-empty")
            if name in BUILTIN_MATERIALS:
                c.fail("redefines a built-in material; pick a new name such as 'counter/mine'")
            if not isinstance(m, dict):
                c.fail(f"must be an object {{rgb, class}}, got {m!r}")
            c.keys(m, ("rgb", "class"), {"rgb", "class"})
            rgb, cls = m["rgb"], m["class"]
            if not isinstance(cls, str):
                c.fail(f"'class' must be a string, one of: {', '.join(STATIC_CLASSES)}")
            if not isinstance(rgb, list):
                c.fail(f"'rgb' must be a list of three integers in 0..255, got {rgb!r}")
            try:
                self.materials[name] = make_material(name, tuple(rgb), cls)
            except ValueError as e:  # its message already names the material
                c.where = ""
                c.fail(str(e))
        c.where = ""

    # -- the items ---------------------------------------------------------------------------
    def item(self, d: dict, sx: float, sz: float, ceil: float, wall: str) -> list[Box]:
        t = d["type"]
        req, opt = ITEM_KEYS[t]
        self.c.keys(d, req, req | opt | {"type", "label"})
        if t in ("counter", "island", "sink"):
            return self.counter(d, sink=t == "sink")
        if t in ("door", "window"):
            return self.panel(d, t, sx, sz, ceil)
        if t == "wall":
            return self.wall(d, ceil, wall)
        if t in ("fridge", "garbage"):  # a block on the floor
            return self.block(d, t, False, FRIDGE_HEIGHT if t == "fridge" else GARBAGE_HEIGHT)
        if t in ("microwave", "appliance"):  # a block on a counter (its 'base')
            return self.block(d, t, True, APPLIANCE_HEIGHT)
        return {"stove": self.stove, "table": self.table, "shelf": self.shelf, "stool": self.stool,
                "box": self.box}[t](d)

    def block(self, d: dict, t: str, on_counter: bool, height: float) -> list[Box]:
        x0, z0, x1, z1 = self.c.rect(d, "at")
        base = self.c.num(d, "base", COUNTER_HEIGHT, nonneg=True) if on_counter else 0.0
        h = self.c.num(d, "height", height, positive=True)
        return [Box(self.material(d, "material", t), (x0, base, z0), (x1, base + h, z1))]

    def stove(self, d: dict) -> list[Box]:
        c = self.c
        x0, z0, x1, z1 = c.rect(d, "at")
        h = c.num(d, "height", COUNTER_HEIGHT, positive=True)
        mat = self.material(d, "material", "stove")
        bmat = self.material(d, "burner", "burner")
        bs = c.num(d, "burner_size", BURNER_SIZE, positive=True)
        if 2 * bs > x1 - x0 or 2 * bs > z1 - z0:
            c.fail(f"'at' {_fmt(x1 - x0)} x {_fmt(z1 - z0)} too small for 2x2 burners of {_fmt(bs)}")
        out = [Box(mat, (x0, 0.0, z0), (x1, h, z1), True)]
        for fx in (0.25, 0.75):
            for fz in (0.25, 0.75):
                cx, cz = x0 + fx * (x1 - x0), z0 + fz * (z1 - z0)
                out.append(Box(bmat, (cx - bs / 2, h, cz - bs / 2), (cx + bs / 2, h + BURNER_HEIGHT, cz + bs / 2)))
        return out

    def table(self, d: dict) -> list[Box]:
        c = self.c
        x0, z0, x1, z1 = c.rect(d, "at")
        h = c.num(d, "height", TABLE_HEIGHT, positive=True)
        th = c.num(d, "thickness", TOP_THICKNESS, positive=True)
        leg = c.num(d, "leg", LEG, positive=True)
        mat = self.material(d, "material", "table")
        if th >= h:
            c.fail(f"'thickness' {_fmt(th)} >= 'height' {_fmt(h)} (no room for legs)")
        if 2 * leg > min(x1 - x0, z1 - z0):
            c.fail(f"'leg' {_fmt(leg)} too thick for a top of {_fmt(x1 - x0)} x {_fmt(z1 - z0)}")
        out = [Box(mat, (x0, h - th, z0), (x1, h, z1), True)]
        for lx in (x0, x1 - leg):
            for lz in (z0, z1 - leg):
                out.append(Box(mat, (lx, 0.0, lz), (lx + leg, h - th, lz + leg)))
        return out

    def stool(self, d: dict) -> list[Box]:
        c = self.c
        cx, cz = c.nums(d, "center", 2)
        h = c.num(d, "height", STOOL_HEIGHT, positive=True)
        s = c.num(d, "size", STOOL_SIZE, positive=True)
        th = c.num(d, "thickness", TOP_THICKNESS, positive=True)
        leg = c.num(d, "leg", LEG, positive=True)
        mat = self.material(d, "material", "stool")
        if th >= h:
            c.fail(f"'thickness' {_fmt(th)} >= 'height' {_fmt(h)} (no room for the leg)")
        if leg > s:
            c.fail(f"'leg' {_fmt(leg)} wider than the seat {_fmt(s)}")
        return [
            Box(mat, (cx - s / 2, h - th, cz - s / 2), (cx + s / 2, h, cz + s / 2)),
            Box(mat, (cx - leg / 2, 0.0, cz - leg / 2), (cx + leg / 2, h - th, cz + leg / 2)),
        ]

    def wall(self, d: dict, ceil: float, wall: str) -> list[Box]:
        c = self.c
        x0, z0, x1, z1 = c.rect(d, "at")
        bottom = c.num(d, "bottom", 0.0, nonneg=True)
        top = c.num(d, "top", ceil, positive=True)
        if top <= bottom:
            c.fail(f"'top' {_fmt(top)} <= 'bottom' {_fmt(bottom)} (negative size)")
        return [Box(self.material(d, "material", wall), (x0, bottom, z0), (x1, top, z1))]

    def box(self, d: dict) -> list[Box]:
        c = self.c
        lo = c.nums(d, "min", 3)
        hi = c.nums(d, "max", 3)
        for axis, a, b in zip("xyz", lo, hi):
            if b <= a:
                c.fail(f"'max' {axis} {_fmt(b)} <= 'min' {axis} {_fmt(a)} (negative size)")
        rec = c.boolean(d, "receptacle", False)
        return [Box(self.material(d, "material", ""), tuple(lo), tuple(hi), rec)]

    def counter(self, d: dict, sink: bool) -> list[Box]:
        c = self.c
        x0, z0, x1, z1 = c.rect(d, "at")
        h = c.num(d, "height", COUNTER_HEIGHT, positive=True)
        th = c.num(d, "thickness", TOP_THICKNESS, positive=True)
        inset = c.num(d, "inset", BODY_INSET, nonneg=True)
        top = self.material(d, "top", "counter")
        body = self.material(d, "body", "cabinet")
        if th >= h:
            c.fail(f"'thickness' {_fmt(th)} >= 'height' {_fmt(h)} (no room for the cabinet)")
        if 2 * inset >= min(x1 - x0, z1 - z0):
            c.fail(f"'inset' {_fmt(inset)} leaves no cabinet under a top of {_fmt(x1 - x0)} x {_fmt(z1 - z0)}")
        foot = (x0, z0, x1, z1)
        inner = (x0 + inset, z0 + inset, x1 - inset, z1 - inset)
        if not sink:
            return [
                Box(top, (x0, h - th, z0), (x1, h, z1), True),
                Box(body, (inner[0], 0.0, inner[1]), (inner[2], h - th, inner[3])),
            ]
        bx0, bz0, bx1, bz1 = c.rect(d, "basin")
        if bx0 < x0 - EPS or bz0 < z0 - EPS or bx1 > x1 + EPS or bz1 > z1 + EPS:
            c.fail(
                f"'basin' [{_fmt(bx0)}, {_fmt(bz0)}, {_fmt(bx1)}, {_fmt(bz1)}] is not inside "
                f"'at' [{_fmt(x0)}, {_fmt(z0)}, {_fmt(x1)}, {_fmt(z1)}]"
            )
        depth = c.num(d, "depth", SINK_DEPTH, positive=True)
        basin_mat = self.material(d, "material", "sink")
        if depth <= th:
            c.fail(f"'depth' {_fmt(depth)} <= 'thickness' {_fmt(th)} (basin floor inside the top slab)")
        y_floor = h - depth  # receptacle surface of the basin
        y_below = y_floor - BASIN_FLOOR
        if y_below <= 0:
            c.fail(f"'depth' {_fmt(depth)} too deep for 'height' {_fmt(h)}")
        hole = (bx0, bz0, bx1, bz1)
        lining = (bx0 - BASIN_WALL, bz0 - BASIN_WALL, bx1 + BASIN_WALL, bz1 + BASIN_WALL)
        lining = (max(lining[0], inner[0]), max(lining[1], inner[1]),
                  min(lining[2], inner[2]), min(lining[3], inner[3]))
        out = _ring(foot, hole, h - th, h, top, receptacle=True)
        out.append(Box(basin_mat, (bx0, y_below, bz0), (bx1, y_floor, bz1), True))
        out.append(Box(body, (inner[0], 0.0, inner[1]), (inner[2], y_below, inner[3])))
        out += _ring(inner, lining, y_below, h - th, body)
        if lining[2] > lining[0] and lining[3] > lining[1]:
            out += _ring(lining, hole, y_below, h - th, basin_mat)
        return out

    def shelf(self, d: dict) -> list[Box]:
        c = self.c
        x0, z0, x1, z1 = c.rect(d, "at")
        th = c.num(d, "thickness", SHELF_THICKNESS, positive=True)
        mat = self.material(d, "material", "shelf")
        mounted = c.boolean(d, "mounted", False)
        levels = d["levels"]
        if not isinstance(levels, list) or not levels or not all(_is_num(v) for v in levels):
            c.fail(f"'levels' must be a non-empty list of heights, got {levels!r}")
        levels = sorted(float(v) for v in levels)
        for a, b in zip(levels, levels[1:]):
            if b - a < th + EPS:
                c.fail(f"'levels' {_fmt(a)} and {_fmt(b)} closer than the board thickness {_fmt(th)}")
        if levels[0] < th - EPS:
            c.fail(f"'levels' {_fmt(levels[0])} below the board thickness {_fmt(th)}")
        if mounted and levels[0] < MOUNTED_MIN_LEVEL - EPS:
            c.fail(f"mounted shelf 'levels' {_fmt(levels[0])} < {MOUNTED_MIN_LEVEL} (use mounted: false)")
        along_x = (x1 - x0) >= (z1 - z0)
        length = (x1 - x0) if along_x else (z1 - z0)
        if 2 * th >= length:
            c.fail(f"'at' too short ({_fmt(length)}) for two uprights of {_fmt(th)}")
        y_lo = levels[0] - th if mounted else 0.0
        y_hi = levels[-1]
        out = []
        if along_x:
            ups = [(x0, z0, x0 + th, z1), (x1 - th, z0, x1, z1)]
            bx0, bz0, bx1, bz1 = x0 + th, z0, x1 - th, z1
        else:
            ups = [(x0, z0, x1, z0 + th), (x0, z1 - th, x1, z1)]
            bx0, bz0, bx1, bz1 = x0, z0 + th, x1, z1 - th
        for a, b, cc, dd in ups:
            out.append(Box(mat, (a, y_lo, b), (cc, y_hi, dd)))
        for lv in levels:
            out.append(Box(mat, (bx0, lv - th, bz0), (bx1, lv, bz1), True))
        return out

    def panel(self, d: dict, t: str, sx: float, sz: float, ceil: float) -> list[Box]:
        c = self.c
        side = d["side"]
        if side not in ("x0", "x1", "z0", "z1"):
            c.fail(f"'side' {side!r} must be one of x0, x1, z0, z1")
        a, b = c.nums(d, "span", 2)
        if b <= a:
            c.fail(f"'span' end {_fmt(b)} <= start {_fmt(a)} (negative size)")
        length = sz if side in ("x0", "x1") else sx
        if a < -EPS or b > length + EPS:
            c.fail(f"'span' [{_fmt(a)}, {_fmt(b)}] outside wall {side} of length {_fmt(length)}")
        dy = DOOR_SPAN_Y if t == "door" else WINDOW_SPAN_Y
        bottom = c.num(d, "bottom", dy[0], nonneg=True)
        top = c.num(d, "top", min(dy[1], ceil), positive=True)
        if top <= bottom:
            c.fail(f"'top' {_fmt(top)} <= 'bottom' {_fmt(bottom)} (negative size)")
        mat = self.material(d, "material", t)
        if side == "x0":
            lo, hi = (0.0, bottom, a), (PANEL, top, b)
        elif side == "x1":
            lo, hi = (sx - PANEL, bottom, a), (sx, top, b)
        elif side == "z0":
            lo, hi = (a, bottom, 0.0), (b, top, PANEL)
        else:
            lo, hi = (a, bottom, sz - PANEL), (b, top, sz)
        return [Box(mat, lo, hi)]

    # -- the whole file ----------------------------------------------------------------------
    def parse(self) -> KitchenSpec:
        c, raw = self.c, self.raw
        if not isinstance(raw, dict):
            c.fail(f"top level must be a JSON object, got {type(raw).__name__}")
        c.keys(raw, REQUIRED_TOP, TOP_KEYS)
        name = c.string(raw, "name")
        split = raw["split"]
        if split not in SPLITS:
            c.fail(f"'split' {split!r} must be one of: {', '.join(SPLITS)}")
        if "description" in raw and not isinstance(raw["description"], str):
            c.fail("'description' must be a string")
        sx, sz = c.nums(raw, "size", 2)
        if sx <= 0 or sz <= 0:
            c.fail(f"'size' [{_fmt(sx)}, {_fmt(sz)}] must be positive (non-positive size)")
        if min(sx, sz) < 2 * AGENT_RADIUS + CELL:
            c.fail(f"'size' [{_fmt(sx)}, {_fmt(sz)}] too small for the agent")
        ceil = c.num(raw, "height", DEFAULT_CEILING, positive=True)
        if ceil < AGENT_HEIGHT:
            c.fail(f"'height' {_fmt(ceil)} below the agent's {AGENT_HEIGHT} m")
        self.parse_materials(raw.get("materials"))

        style = raw.get("style", {})
        if not isinstance(style, dict):
            c.fail(f"'style' must be an object {{wall, floor, ceiling}}, got {style!r}")
        c.where = "style"
        c.keys(style, (), set(STYLE_KEYS))
        chosen = {}
        for k in STYLE_KEYS:
            m = self.material(style, k, k)
            if self.materials[m].cls != k:
                c.fail(f"{k!r} material {m!r} has class {self.materials[m].cls!r}, needs {k!r}")
            chosen[k] = m
        c.where = ""

        items = raw["items"]
        if not isinstance(items, list):
            c.fail(f"'items' must be a list, got {type(items).__name__}")
        boxes: list[Box] = []
        owner: list[int] = []
        for i, d in enumerate(items):
            t = d.get("type") if isinstance(d, dict) else None
            c.where = f"item {i}" + (f" ({t})" if isinstance(t, str) else "")
            if not isinstance(d, dict):
                c.fail(f"must be an object, got {d!r}")
            if "type" not in d:
                c.fail("missing key 'type'")
            if not isinstance(t, str) or t not in ITEM_KEYS:
                c.fail(f"unknown item type {t!r}; allowed: {', '.join(ITEM_TYPES)}")
            new = self.item(d, sx, sz, ceil, chosen["wall"])
            for b in new:
                self.check_box(b, sx, sz, ceil)
            boxes += new
            owner += [i] * len(new)
        c.where = ""

        start = self.parse_start(raw["start"], sx, sz, boxes, owner, items)
        used = {b.material for b in boxes} | set(chosen.values())
        mats = {m: self.materials[m] for m in sorted(used)}
        return KitchenSpec(
            name=name,
            split=split,
            size=(sx, sz),
            height=ceil,
            boxes=tuple(boxes),
            start=start,
            materials=mats,
            wall=chosen["wall"],
            floor=chosen["floor"],
            ceiling=chosen["ceiling"],
            source=c.path,
        )

    def check_box(self, b: Box, sx: float, sz: float, ceil: float) -> None:
        for axis, lo, hi, top in zip("xyz", b.lo, b.hi, (sx, ceil, sz)):
            if hi - lo <= EPS:
                self.c.fail(f"box {axis} {_fmt(lo)}..{_fmt(hi)} has non-positive size")
            if lo < -EPS or hi > top + EPS:
                self.c.fail(f"box {axis} {_fmt(lo)}..{_fmt(hi)} outside the room [0, {_fmt(top)}]")

    def parse_start(self, st: Any, sx: float, sz: float, boxes, owner, items) -> tuple[float, float, float]:
        c = self.c
        c.where = "start"
        if not isinstance(st, dict):
            c.fail(f"must be an object {{x, z, yaw}}, got {st!r}")
        c.keys(st, ("x", "z", "yaw"), {"x", "z", "yaw"})
        x, z, yaw = c.num(st, "x"), c.num(st, "z"), c.num(st, "yaw")
        for axis, v in (("x", x), ("z", z)):
            k = v / CELL - 0.5
            if abs(k - round(k)) > 1e-6:
                c.fail(f"{axis!r} {_fmt(v)} is not a cell centre ((i + 0.5) * {CELL})")
        for axis, v, size in (("x", x, sx), ("z", z, sz)):
            if v < AGENT_RADIUS - EPS or v > size - AGENT_RADIUS + EPS:
                c.fail(f"{axis!r} {_fmt(v)} outside the room's walkable span [{AGENT_RADIUS}, {_fmt(size - AGENT_RADIUS)}]")
        if yaw not in YAWS:
            c.fail(f"'yaw' {_fmt(yaw)} must be one of 0, 90, 180, 270")
        for b, i in zip(boxes, owner):
            if b.lo[1] < AGENT_HEIGHT and _disc_hits_rect(x, z, AGENT_RADIUS, b.lo[0], b.lo[2], b.hi[0], b.hi[2]):
                c.fail(f"({_fmt(x)}, {_fmt(z)}) is blocked by item {i} ({items[i]['type']})")
        c.where = ""
        return (x, z, float(yaw))


def parse_kitchen(raw: Any, source: str = "<memory>") -> KitchenSpec:
    """Parse an already-decoded kitchen JSON object; errors name ``source``."""
    return _Parser(source, raw).parse()


def load_kitchen_file(path: str | Path) -> KitchenSpec:
    """Parse a kitchen JSON file (``docs/kitchen_format.md``) into a ``KitchenSpec``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise KitchenError(f"kitchen file {p}: cannot read: {e}") from None
    try:
        raw = json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as e:
        raise KitchenError(f"kitchen file {p}: malformed JSON: {e}") from None
    except ValueError as e:  # duplicate keys
        raise KitchenError(f"kitchen file {p}: malformed JSON: {e}") from None
    return parse_kitchen(raw, str(p))
