"""Import AI2-THOR kitchens (FloorPlan folders dumped as data) into gtajax ``KitchenSpec`` s.

A THOR kitchen folder holds ``objects.json`` (every object of the scene's default state, with its
axis-aligned box) and ``reachable.json`` (the navigable 0.25 m grid points of AI2-THOR's agent);
its parent folder may hold ``start_poses.json`` (the paper's fixed start poses and its split:
train = FloorPlan1–10, test = FloorPlan21–25).  ``scripts/dump_thor_kitchen.py`` writes this
format from a running AI2-THOR controller.  How the import works (``docs/thor.md``):

**Frame.**  Local = world − origin in ``x``/``z`` and ``y_local = y − floor top``.  The origin is
chosen so that AI2-THOR's grid points (multiples of 0.25) land on gtajax cell centres
(``(x − origin_x) / 0.25 − 0.5`` is an integer), and so that the room is the ``Floor`` object's
box snapped outwards to cell boundaries (``SNAP_TOL`` of slack) — widened where needed to keep at least one free cell
between every reachable cell and the outer walls, and clipped to ``CLIP_MARGIN`` beyond the
reachable cells when the floor box is much bigger.  ``KitchenSpec.origin`` records the origin.

**Geometry.**  Every kept object becomes one or more boxes snapped to the 0.05 m voxel lattice:
fridge, cabinets and drawers, microwave, coffee machine / toaster, garbage can as solid boxes;
counter tops as a receptacle slab plus a cabinet-material column down to the floor; the sink as
a body with a basin (a receptacle floor inside a rim) cut out of the counter; a stove body (a
receptacle) synthesised under each group of burners (AI2-THOR has no ``Stove`` object, the body
is part of the room mesh), burners and knobs on top; tables as a receptacle top on legs; shelves
as receptacle boards (a shelving unit's frame as side panels); stools and chairs as a seat on
legs; windows, blinds and mirrors as panels on the nearest wall; pickupable clutter (eggs, mugs,
pans …) as static ``clutter`` boxes — except flat clutter (under ``CLUTTER_MIN_HEIGHT``: cutlery,
plates) and, in a kitchen where the clutter would cover more than ``CLUTTER_SLOT_SHARE`` of the
candidate slots (FloorPlan24), all of it.  The seven target categories are dropped (gtajax places
them itself); so are light switches and objects smaller than ``MIN_SIZE``.

**Matching the data's navigable region.**  AI2-THOR's reachable cells must stay navigable in
gtajax, whose agent is a 0.2 m-radius column up to 2 m: every box is carved (in x/z) out of a
0.45 m square around every reachable cell centre — the smallest voxel-aligned square that clears
the footprint.  This is the README's "fill a counter's column to the floor only where the floor
is not reachable" (counter tops' boxes cover open floor in L-shaped and island counters), and it
also trims objects that moved between the AI2-THOR releases of the two dumps.  Movable
furniture (stools, chairs, tables, garbage cans) is first *shifted* by up to ``MAX_SHIFT``
instead when that clears every reachable cell.  The reverse direction — floor that gtajax's
agent could enter but AI2-THOR's could not (space beyond the room's real, non-rectangular walls,
gaps behind furniture, spots the dumps missed) — is closed with ``wall`` blocks: a free cell
that the data does not list and that lies at least ``WALL_DEPTH`` cells (4-neighbourhood) from
every listed cell gets a full-height wall block, pulled back so the listed cells stay clear; a
remaining free-but-unlisted cell next to listed ones gets a low ``kerb`` (a floor-coloured block
one voxel in size at the cell centre, small enough to leave its neighbours free) when
``kerbs=True`` (the default).  Unlisted free cells stay open only where they join the data's
cells into one region: the start's component to the largest one (FloorPlan10's paper start is not
a listed cell and touches only a small component), and any other component that at most
``MAX_BRIDGE`` free cells join.  So the navigable region is the data's cells plus those few
bridges.  ``kerbs=False`` keeps every free cell next to a listed one open (the data is a lower
bound on the true reachable set).

**Start.**  From ``start_poses.json`` when it lists the kitchen (converted to local, yaw rounded
to a multiple of 90°); otherwise the reachable cell nearest the reachable cells' centroid (ties:
smallest ``x``, then ``z``), yaw 0.

Errors (missing files, malformed JSON, a start off the grid, non-finite numbers) raise
``KitchenError`` naming the file.  So does impossible data (``_check_bounds``): a reachable point
outside the ``Floor`` box or far from every other point, an object whose box lies outside the
Floor box (x/z, with ``OBJECT_TOL`` of slack) or far below or above the floor — the message names
the file, the object (or point) and the bound it breaks.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gtajax.world import navigation
from gtajax.world.materials import BUILTIN_MATERIALS, Material, make_material
from gtajax.world.slots import candidate_slots
from gtajax.world.spec import AGENT_HEIGHT, CELL, VOXEL, Box, KitchenError, KitchenSpec
from gtajax.world.voxelize import voxelize

V = VOXEL
CELL_VOX = int(round(CELL / V))  # 5 voxels per cell
CLEAR_HALF = 0.225  # half-width of the voxel-aligned square cleared around a reachable cell
CLEAR_VOX = int(round(CLEAR_HALF / V))  # 4.5 → the square spans 9 voxels (see _clear_mask)
CLIP_MARGIN = 2.0  # the room extends at most this far beyond the reachable cells, metres
SNAP_TOL = 0.03  # the floor box's edges move inwards at most this far when snapped, metres
MIN_WALL_GAP = 1  # at least this many cells between a reachable cell and an outer wall
MAX_SHIFT = 0.35  # movable furniture may be shifted this far (metres) to clear reachable cells
MAX_BRIDGE = 2  # free unlisted cells opened at most to join a small component of reachable cells
WALL_DEPTH = 2  # free unlisted cells ≥ this many cells from the reachable set become wall
# bounds of possible data (_check_bounds), metres
REACH_TOL = 0.5  # a reachable point may lie this far outside the Floor box
OBJECT_TOL = 1.0  # an object's box may reach this far (x/z) beyond the Floor box
OBJECT_BELOW, OBJECT_ABOVE = 0.5, 4.0  # an object's box stays within floor top − 0.5 … + 4.0
ISOLATED = 2.0  # a reachable point has another one at most this far away
MAX_SPAN = 25.0  # without a Floor object: the reachable points' box is at most this wide
DEFAULT_HEIGHT = 2.5  # minimal ceiling height, metres (else 0.1 m above the tallest object)
MAX_HEIGHT = 3.5  # ceiling height cap, metres
MIN_SIZE = 0.06  # objects whose largest side is smaller are dropped, metres
CLUTTER_MIN_HEIGHT = 0.05  # flatter pickupable clutter is dropped (it would only block slots), metres
CLUTTER_SLOT_SHARE = 1 / 3  # a kitchen's clutter is dropped where it covers more of its candidate slots

TARGET_TYPES = frozenset({"Apple", "Bowl", "Potato", "SoapBottle", "DishSponge", "Cup", "Bread"})
SKIP_TYPES = frozenset({"Floor", "LightSwitch"})
MOVABLE_TYPES = frozenset({"Stool", "Chair", "DiningTable", "SideTable", "GarbageCan", "GarbageBag"})
WALL_PANEL_TYPES = {"Window": "window", "Blinds": "window/blinds", "Mirror": "window/mirror"}

# Solid boxes per object type (material name).  Everything pickupable and not listed in
# CLUTTER_MATERIAL becomes plain "clutter".
SOLID_MATERIAL = {
    "Fridge": "fridge/steel",
    "Cabinet": "cabinet",
    "Drawer": "cabinet",
    "Microwave": "microwave",
    "CoffeeMachine": "appliance",
    "Toaster": "appliance/red",
    "GarbageCan": "garbage",
    "GarbageBag": "garbage/bag",
    "Faucet": "sink",
    "HousePlant": "clutter/plant",
    "StoveKnob": "burner",
}
CLUTTER_MATERIAL = {
    **{t: "clutter/metal" for t in ("Pan", "Pot", "Kettle", "Knife", "ButterKnife", "Fork", "Spoon",
                                     "Spatula", "Ladle", "AluminumFoil", "PepperShaker", "SaltShaker")},
    **{t: "clutter/white" for t in ("Egg", "Plate", "Mug", "PaperTowelRoll", "Book", "Statue")},
    **{t: "clutter/glass" for t in ("Bottle", "WineBottle", "Vase", "SprayBottle")},
    "Lettuce": "clutter/plant",
    "Tomato": "clutter/red",
}

# Materials this importer adds to the built-ins (per kitchen spec; gtajax.world.materials is
# untouched).  Name -> (rgb, class).
EXTRA_MATERIALS: dict[str, tuple[tuple[int, int, int], str]] = {
    "clutter/metal": ((120, 122, 128), "clutter"),
    "clutter/white": ((225, 222, 215), "clutter"),
    "clutter/glass": ((110, 150, 140), "clutter"),
    "clutter/plant": ((70, 120, 55), "clutter"),
    "clutter/red": ((190, 45, 35), "clutter"),
    "garbage/bag": ((30, 30, 32), "garbage"),
    "window/blinds": ((200, 195, 180), "window"),
    "window/mirror": ((195, 215, 225), "window"),
    "floor/kerb": ((150, 130, 110), "floor"),  # recoloured per kitchen to its floor (see _style)
}

# Per-kitchen styles (walls, floor, counter top, cabinets), cycled by FloorPlan number: the dumps
# carry no colours, so this only varies the look between kitchens.
STYLES = (
    ("wall", "floor/tile", "counter/granite", "cabinet"),
    ("wall/grey", "floor/wood", "counter/marble", "cabinet/wood"),
    ("wall/yellow", "floor/light", "counter/black", "cabinet/grey"),
    ("wall/blue", "floor/dark", "counter/wood", "cabinet"),
    ("wall/green", "floor/terracotta", "counter", "cabinet/blue"),
)


@dataclass
class _Part:
    """A piece of geometry before carving: a footprint raster over the room and a y range."""

    material: str
    y0: int  # voxel rows, local (0 = floor)
    y1: int
    mask: np.ndarray  # bool [nx, nz] voxel columns
    receptacle: bool = False
    carve: bool = True
    layer: int = 1  # drawing order: 0 counter fills, 1 bodies, 2 tops, 3 small things on tops
    clutter: bool = False  # pickupable clutter (see CLUTTER_SLOT_SHARE)


# --------------------------------------------------------------------------------------------
# Files


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise KitchenError(f"THOR kitchen file {path} does not exist") from None
    except OSError as e:
        raise KitchenError(f"THOR kitchen file {path}: cannot read: {e}") from None
    try:
        return json.loads(text)
    except ValueError as e:
        raise KitchenError(f"THOR kitchen file {path}: malformed JSON: {e}") from None


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vec3(path: Path, i: int, v: Any, what: str) -> tuple[float, float, float]:
    if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(_num(c) for c in v)):
        raise KitchenError(f"THOR kitchen file {path}: object {i}: {what} must be three numbers, got {v!r}")
    return float(v[0]), float(v[1]), float(v[2])


def _read_objects(path: Path) -> list[dict]:
    raw = _read_json(path)
    if not isinstance(raw, list) or not raw:
        raise KitchenError(f"THOR kitchen file {path}: expected a non-empty list of objects")
    out = []
    for i, o in enumerate(raw):
        if not isinstance(o, dict) or not isinstance(o.get("objectType"), str):
            raise KitchenError(f"THOR kitchen file {path}: object {i}: expected an object with an 'objectType' string")
        box = o.get("aabb")
        if not isinstance(box, dict) or "min" not in box or "max" not in box:
            raise KitchenError(f"THOR kitchen file {path}: object {i} ({o['objectType']}): missing 'aabb' {{min, max}}")
        lo = _vec3(path, i, box["min"], "aabb.min")
        hi = _vec3(path, i, box["max"], "aabb.max")
        if o.get("position") is not None:
            _vec3(path, i, o["position"], f"({o['objectType']}) position")
        if any(h < l for l, h in zip(lo, hi)):
            raise KitchenError(f"THOR kitchen file {path}: object {i} ({o['objectType']}): aabb max < min")
        out.append({"type": o["objectType"], "lo": lo, "hi": hi, "pickupable": bool(o.get("pickupable", False)),
                    "rotation": o.get("rotation"), "id": str(o.get("objectId", i))})
    return out


def _read_reachable(path: Path) -> np.ndarray:
    """int [R, 2]: the unique grid points (multiples of 0.25 m) of a ``reachable.json``."""
    return np.unique(np.asarray([(int(round(x / CELL)), int(round(z / CELL))) for _, x, z in _reachable_points(path)],
                                np.int64), axis=0)


def _reachable_points(path: Path) -> list[tuple[int, float, float]]:
    """``(index in the file, x, z)`` of every point of a ``reachable.json``, validated."""
    raw = _read_json(path)
    if not isinstance(raw, list) or not raw:
        raise KitchenError(f"THOR kitchen file {path}: expected a non-empty list of grid points")
    pts = []
    for i, p in enumerate(raw):
        if isinstance(p, dict):
            x, z = p.get("x"), p.get("z")
        elif isinstance(p, (list, tuple)) and len(p) in (2, 3):
            x, z = p[0], p[-1]
        else:
            x = z = None
        if not (_num(x) and _num(z)):
            raise KitchenError(f"THOR kitchen file {path}: point {i}: expected {{x, z}} numbers, got {p!r}")
        gx, gz = x / CELL, z / CELL
        if abs(gx - round(gx)) > 0.02 or abs(gz - round(gz)) > 0.02:
            raise KitchenError(f"THOR kitchen file {path}: point {i} ({x}, {z}) is not on the 0.25 m grid")
        pts.append((i, float(x), float(z)))
    return pts


def _span_text(lo, hi, tol):
    return f"x [{lo[0] - tol:.2f}, {hi[0] + tol:.2f}], z [{lo[1] - tol:.2f}, {hi[1] + tol:.2f}] m"


def _check_bounds(folder: Path, objs: list[dict], pts: list[tuple[int, float, float]]) -> None:
    """Reject impossible data (``KitchenError`` naming the file, the object or point, and the
    bound): every reachable point inside the ``Floor`` box (± ``REACH_TOL``), none of them
    farther than ``ISOLATED`` from every other one, every object's box inside the Floor box
    (± ``OBJECT_TOL`` in x/z; ``OBJECT_BELOW`` below and ``OBJECT_ABOVE`` above the floor top).
    Without a Floor object the room is the reachable points' box, at most ``MAX_SPAN`` wide.
    (AI2-THOR's 30 kitchens: points 0 m outside their Floor box, nearest neighbours ≤ 0.75 m,
    objects ≤ 0.43 m beyond it and −0.06 … 2.82 m about the floor top.)"""
    ofile, rfile = folder / "objects.json", folder / "reachable.json"
    P = np.asarray([(x, z) for _, x, z in pts], np.float64)
    floors = [o for o in objs if o["type"] == "Floor"]
    if floors:
        flo, fhi = _bbox([(o["lo"], o["hi"]) for o in floors])
        lo, hi, top = (flo[0], flo[2]), (fhi[0], fhi[2]), fhi[1]
        where = f"the Floor box of {ofile.name}"
        for i, x, z in pts:
            if not (lo[0] - REACH_TOL <= x <= hi[0] + REACH_TOL and lo[1] - REACH_TOL <= z <= hi[1] + REACH_TOL):
                raise KitchenError(f"THOR kitchen file {rfile}: point {i} ({x}, {z}) lies outside {where}: "
                                   f"{_span_text(lo, hi, REACH_TOL)}")
    else:
        lo, hi, top = tuple(P.min(axis=0)), tuple(P.max(axis=0)), 0.0
        where = "the reachable points' box (no Floor object)"
        if max(hi[0] - lo[0], hi[1] - lo[1]) > MAX_SPAN:
            raise KitchenError(f"THOR kitchen file {rfile}: the reachable points span x [{lo[0]}, {hi[0]}], z "
                               f"[{lo[1]}, {hi[1]}] m, more than {MAX_SPAN} m (no Floor object bounds them)")
    if len(P) > 1:
        for j in range(len(P)):  # a point far from all others is not part of a room
            d = np.sqrt(((P - P[j]) ** 2).sum(axis=1))
            d[j] = np.inf
            if d.min() > ISOLATED:
                i, x, z = pts[j]
                raise KitchenError(f"THOR kitchen file {rfile}: point {i} ({x}, {z}) is {d.min():.2f} m from every "
                                   f"other reachable point (at most {ISOLATED} m allowed)")
    tol = OBJECT_TOL if floors else OBJECT_TOL + CLIP_MARGIN
    for i, o in enumerate(objs):
        if o["type"] == "Floor":
            continue
        olo, ohi = o["lo"], o["hi"]
        inside = (lo[0] - tol <= olo[0] and ohi[0] <= hi[0] + tol and lo[1] - tol <= olo[2] and ohi[2] <= hi[1] + tol)
        if not inside:
            raise KitchenError(f"THOR kitchen file {ofile}: object {i} ({o['id']}): its box x [{olo[0]}, {ohi[0]}], "
                               f"z [{olo[2]}, {ohi[2]}] m lies outside {where}: {_span_text(lo, hi, tol)}")
        if floors and not (top - OBJECT_BELOW <= olo[1] and ohi[1] <= top + OBJECT_ABOVE):
            raise KitchenError(f"THOR kitchen file {ofile}: object {i} ({o['id']}): its box y [{olo[1]}, {ohi[1]}] m "
                               f"lies outside {top - OBJECT_BELOW:.2f} … {top + OBJECT_ABOVE:.2f} m (the floor top "
                               f"{top:.2f} − {OBJECT_BELOW} / + {OBJECT_ABOVE} m)")


def _scene_number(name: str) -> int | None:
    m = re.fullmatch(r"FloorPlan(\d+)(?:_physics)?", name)
    return int(m.group(1)) if m else None


def _start_poses(folder: Path) -> dict | None:
    p = folder.parent / "start_poses.json"
    if not p.exists():
        return None
    raw = _read_json(p)
    if not isinstance(raw, dict):
        raise KitchenError(f"THOR kitchen file {p}: expected an object")
    return raw


# --------------------------------------------------------------------------------------------
# Geometry helpers (all in voxel units of the local frame)


def _rects(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Greedy decomposition of a bool raster into rectangles (i0, i1, k0, k1), half-open."""
    m = mask.copy()
    out = []
    nx, nz = m.shape
    for i in range(nx):
        k = 0
        while k < nz:
            if not m[i, k]:
                k += 1
                continue
            k1 = k
            while k1 < nz and m[i, k1]:
                k1 += 1
            i1 = i + 1
            while i1 < nx and m[i1, k:k1].all():
                i1 += 1
            m[i:i1, k:k1] = False
            out.append((i, i1, k, k1))
            k = k1
    return out


def _vox(v: float) -> int:
    return int(round(v / V))


def _span(lo: float, hi: float) -> tuple[int, int]:
    """Voxel range of a metric interval (at least one voxel: the one holding its centre)."""
    a, b = _vox(lo), _vox(hi)
    if b <= a:
        a = int(math.floor((lo + hi) / 2 / V))
        b = a + 1
    return a, b


class _Room:
    """The local frame, the room raster and the reachable cells of one kitchen."""

    def __init__(self, origin, size_cells, floor_y, reach):
        self.ox, self.oz = origin
        self.ncx, self.ncz = size_cells
        self.nx, self.nz = self.ncx * CELL_VOX, self.ncz * CELL_VOX
        self.floor_y = floor_y
        self.reach = reach  # int [R, 2] local cell indices
        self.reach_grid = np.zeros((self.ncx, self.ncz), bool)
        self.reach_grid[reach[:, 0], reach[:, 1]] = True
        self.clear = self._clear_mask(reach)

    def _clear_mask(self, cells: np.ndarray) -> np.ndarray:
        """Voxel columns within the 0.45 m square around each cell's centre: the voxels whose
        distance to the centre is below the agent radius all lie inside it."""
        m = np.zeros((self.nx, self.nz), bool)
        for i, j in cells:
            ci, cj = i * CELL_VOX, j * CELL_VOX  # the cell's first voxel; its centre is +2.5
            m[max(ci - 2, 0) : ci + 7, max(cj - 2, 0) : cj + 7] = True
        return m

    def footprint(self, lo, hi) -> np.ndarray | None:
        """Raster of a world-frame box's x/z footprint, clipped to the room (None if outside)."""
        i0, i1 = _span(lo[0] - self.ox, hi[0] - self.ox)
        k0, k1 = _span(lo[2] - self.oz, hi[2] - self.oz)
        i0, i1 = max(i0, 0), min(i1, self.nx)
        k0, k1 = max(k0, 0), min(k1, self.nz)
        if i1 <= i0 or k1 <= k0:
            return None
        m = np.zeros((self.nx, self.nz), bool)
        m[i0:i1, k0:k1] = True
        return m

    def yspan(self, lo_y: float, hi_y: float) -> tuple[int, int]:
        a, b = _span(lo_y - self.floor_y, hi_y - self.floor_y)
        return max(a, 0), max(b, max(a, 0) + 1)


def _legs(mask: np.ndarray, size: int = 1) -> np.ndarray:
    ii, kk = np.nonzero(mask)
    out = np.zeros_like(mask)
    if len(ii) == 0:
        return out
    i0, i1, k0, k1 = ii.min(), ii.max() + 1, kk.min(), kk.max() + 1
    for a in (i0, max(i1 - size, i0)):
        for b in (k0, max(k1 - size, k0)):
            out[a : a + size, b : b + size] = True
    return out


def _near(a, b, gap: float) -> bool:
    """The x/z footprints of two (lo, hi) boxes are within ``gap`` of each other."""
    dx = max(a[0][0] - b[1][0], b[0][0] - a[1][0], 0.0)
    dz = max(a[0][2] - b[1][2], b[0][2] - a[1][2], 0.0)
    return max(dx, dz) <= gap


def _groups(boxes: list[tuple], gap: float = 0.3) -> list[list[tuple]]:
    """Cluster (lo, hi) boxes whose x/z footprints are within ``gap`` of each other."""
    n = len(boxes)
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in range(n):
        for b in range(a + 1, n):
            if _near(boxes[a], boxes[b], gap):
                parent[find(a)] = find(b)
    out: dict[int, list] = {}
    for a in range(n):
        out.setdefault(find(a), []).append(boxes[a])
    return list(out.values())


def _bbox(boxes):
    lo = tuple(min(b[0][d] for b in boxes) for d in range(3))
    hi = tuple(max(b[1][d] for b in boxes) for d in range(3))
    return lo, hi


# --------------------------------------------------------------------------------------------
# The import


def _frame(objs, reach_world):
    """Origin (x, z), room size in cells, floor top y."""
    floors = [o for o in objs if o["type"] == "Floor"]
    rx0, rz0 = reach_world.min(axis=0) * CELL
    rx1, rz1 = reach_world.max(axis=0) * CELL
    if floors:
        flo, fhi = _bbox([(o["lo"], o["hi"]) for o in floors])
        fx0, fz0, fx1, fz1, floor_y = flo[0], flo[2], fhi[0], fhi[2], fhi[1]
    else:  # no Floor object: the reachable region plus one free cell all round
        fx0, fz0, fx1, fz1, floor_y = rx0, rz0, rx1, rz1, 0.0

    # Cell boundaries are the values ≡ -0.125 (mod 0.25); the floor box is rounded outwards
    # (tolerance SNAP_TOL) so that objects against the real walls stay whole.
    def down(v):
        return math.floor((v + CELL / 2 + SNAP_TOL) / CELL) * CELL - CELL / 2

    def up(v):
        return math.ceil((v + CELL / 2 - SNAP_TOL) / CELL) * CELL - CELL / 2

    gap = (MIN_WALL_GAP + 0.5) * CELL
    x0 = min(max(down(fx0), rx0 - CLIP_MARGIN - CELL / 2), rx0 - gap)
    z0 = min(max(down(fz0), rz0 - CLIP_MARGIN - CELL / 2), rz0 - gap)
    x1 = max(min(up(fx1), rx1 + CLIP_MARGIN + CELL / 2), rx1 + gap)
    z1 = max(min(up(fz1), rz1 + CLIP_MARGIN + CELL / 2), rz1 + gap)
    ncx = int(round((x1 - x0) / CELL))
    ncz = int(round((z1 - z0) / CELL))
    return (x0, z0), (ncx, ncz), floor_y


def _style(number: int | None) -> dict[str, str]:
    wall, floor, counter, cabinet = STYLES[(number or 0) % len(STYLES)]
    return {"wall": wall, "floor": floor, "counter": counter, "cabinet": cabinet}


def _materials(style: dict[str, str]) -> dict[str, Material]:
    mats = dict(BUILTIN_MATERIALS)
    for name, (rgb, cls) in EXTRA_MATERIALS.items():
        if name == "floor/kerb":
            rgb = BUILTIN_MATERIALS[style["floor"]].rgb
        mats[name] = make_material(name, rgb, cls)
    return mats


def _sink_parts(room: _Room, fp, y0: int, y1: int, basins) -> list[_Part]:
    """A sink's body, hollowed where its basins are: solid up to the basins' floor, the rim above."""
    inner = np.zeros_like(fp)
    floor_top = y0
    for b, bfp in basins:
        if (bfp & fp).any():
            inner |= bfp & fp
            floor_top = max(floor_top, room.yspan(b["lo"][1], b["hi"][1])[0])
    parts = [_Part("sink", y0, max(floor_top, y0 + 1) if inner.any() else y1, fp)]
    if inner.any():
        parts.append(_Part("sink", floor_top, y1, fp & ~inner))
    return parts


def _end_panels(fp):
    """A shelving unit's side panels: the footprint's two end rows along its long axis."""
    ii = np.nonzero(fp.any(axis=1))[0]
    kk = np.nonzero(fp.any(axis=0))[0]
    side = np.zeros_like(fp)
    if (ii[-1] - ii[0]) >= (kk[-1] - kk[0]):  # long along x: panels at the x ends
        side[ii[0], :] = fp[ii[0], :]
        side[ii[-1], :] = fp[ii[-1], :]
    else:
        side[:, kk[0]] = fp[:, kk[0]]
        side[:, kk[-1]] = fp[:, kk[-1]]
    return side


def _stove_parts(objs, room: _Room, basin_any, body: list, small: list) -> None:
    """Stoves: a body under each group of burners (AI2-THOR has no Stove object), burners on top;
    appended to ``body`` and ``small``."""
    burners = [(o["lo"], o["hi"]) for o in objs if o["type"] == "StoveBurner"]
    knobs = [(o["lo"], o["hi"]) for o in objs if o["type"] == "StoveKnob"]
    for group in _groups(burners):
        lo, hi = _bbox(group)
        near = [k for k in knobs if _near((lo, hi), k, 0.25)]
        blo, bhi = _bbox(group + near)
        pad = 0.06
        fp = room.footprint((blo[0] - pad, 0, blo[2] - pad), (bhi[0] + pad, 0, bhi[2] + pad))
        if fp is None:
            continue
        by1 = room.yspan(lo[1], hi[1])[0]
        if by1 > 0:
            body.append(_Part("stove", 0, by1, fp & ~basin_any, receptacle=True))
        for b in group:
            bfp = room.footprint(b[0], b[1])
            if bfp is not None:
                y0, _ = room.yspan(b[0][1], b[1][1])
                small.append(_Part("burner", y0, y0 + 1, bfp))


def _parts(objs, room: _Room, style) -> list[_Part]:
    """Geometry of every kept object, in drawing order (later parts overwrite earlier ones)."""
    fill: list[_Part] = []
    body: list[_Part] = []
    tops: list[_Part] = []
    small: list[_Part] = []
    basins = []
    for o in objs:
        if o["type"] == "SinkBasin":
            fp = room.footprint(o["lo"], o["hi"])
            if fp is not None:
                basins.append((o, fp))
    basin_any = np.zeros((room.nx, room.nz), bool)
    for _, fp in basins:
        basin_any |= fp

    for o in objs:
        t, lo, hi = o["type"], o["lo"], o["hi"]
        if t in TARGET_TYPES or t in SKIP_TYPES or t == "SinkBasin" or t == "StoveBurner":
            continue
        if max(h - l for l, h in zip(lo, hi)) < MIN_SIZE:
            continue
        fp = room.footprint(lo, hi)
        if fp is None:  # outside the room
            continue
        y0, y1 = room.yspan(lo[1], hi[1])
        if t == "CounterTop":
            slab = fp & ~basin_any
            tops.append(_Part(style["counter"], y0, y1, slab, receptacle=True))
            if y0 > 0:
                fill.append(_Part(style["cabinet"], 0, y0, slab))
        elif t == "Sink":
            body.extend(_sink_parts(room, fp, y0, y1, basins))
        elif t in ("DiningTable", "SideTable"):
            mat = "table" if t == "DiningTable" else "table/dark"
            ty0 = max(y0, y1 - 1)
            tops.append(_Part(mat, ty0, y1, fp, receptacle=True))
            body.append(_Part(mat, y0, ty0, _legs(fp)))
        elif t == "Shelf":
            tops.append(_Part("shelf", y0, y0 + 1, fp, receptacle=True))
        elif t == "ShelvingUnit":
            body.append(_Part("shelf", y0, y1, _end_panels(fp)))
            tops.append(_Part("shelf", max(y0, y1 - 1), y1, fp, receptacle=True))
        elif t in ("Stool", "Chair"):
            seat = y1 - 1 if t == "Stool" else y0 + max(1, int(round(0.45 / V)))
            seat = min(max(seat, y0), y1 - 1)
            body.append(_Part("stool/metal" if t == "Chair" else "stool", y0, seat, _legs(fp)))
            body.append(_Part("stool/metal" if t == "Chair" else "stool", seat, seat + 1, fp))
        elif t in WALL_PANEL_TYPES:
            small.append(_wall_panel(room, WALL_PANEL_TYPES[t], lo, hi, y0, y1))
        elif t in SOLID_MATERIAL:
            mat = SOLID_MATERIAL[t]
            if t in ("Cabinet", "Drawer"):
                mat = style["cabinet"]
            (small if t in ("StoveKnob", "Faucet") else body).append(_Part(mat, y0, y1, fp))
        elif o["pickupable"]:
            if hi[1] - lo[1] < CLUTTER_MIN_HEIGHT:  # flat cutlery, plates, cards: dropped
                continue
            small.append(_Part(CLUTTER_MATERIAL.get(t, "clutter"), y0, y1, fp, clutter=True))
        else:  # a type this importer does not know: a static clutter box
            small.append(_Part("clutter", y0, y1, fp))

    # Basins: a receptacle floor one voxel thick at the basin's bottom.
    for b, bfp in basins:
        y0, _ = room.yspan(b["lo"][1], b["hi"][1])
        tops.append(_Part("sink", y0, y0 + 1, bfp, receptacle=True))
    _stove_parts(objs, room, basin_any, body, small)
    for layer, group in enumerate((fill, body, tops, small)):
        for p in group:
            p.layer = layer
    return fill + body + tops + small


def _wall_panel(room: _Room, mat, lo, hi, y0, y1) -> _Part:
    """A panel one voxel thick on the wall nearest to the box."""
    i0, i1 = _span(lo[0] - room.ox, hi[0] - room.ox)
    k0, k1 = _span(lo[2] - room.oz, hi[2] - room.oz)
    i0, i1 = max(i0, 0), min(max(i1, i0 + 1), room.nx)
    k0, k1 = max(k0, 0), min(max(k1, k0 + 1), room.nz)
    d = {"x0": (i0 + i1) / 2, "x1": room.nx - (i0 + i1) / 2, "z0": (k0 + k1) / 2, "z1": room.nz - (k0 + k1) / 2}
    side = min(d, key=d.get)
    m = np.zeros((room.nx, room.nz), bool)
    if side == "x0":
        m[0, k0:k1] = True
    elif side == "x1":
        m[-1, k0:k1] = True
    elif side == "z0":
        m[i0:i1, 0] = True
    else:
        m[i0:i1, -1] = True
    return _Part(mat, y0, y1, m, carve=False)


def _shift_movables(parts_by_obj, room: _Room):
    """Shift a movable object's parts (all of them together) so they clear the reachable cells."""
    union = np.zeros((room.nx, room.nz), bool)
    for p in parts_by_obj:
        if p.y0 * V < AGENT_HEIGHT:
            union |= p.mask
    if not (union & room.clear).any():
        return parts_by_obj, True
    best = None
    rmax = int(round(MAX_SHIFT / V))
    for di in range(-rmax, rmax + 1):
        for dk in range(-rmax, rmax + 1):
            if di * di + dk * dk > rmax * rmax:
                continue
            if best is not None and di * di + dk * dk >= best[0]:
                continue
            sh = _shifted(union, di, dk)
            if sh is None or (sh & room.clear).any():
                continue
            best = (di * di + dk * dk, di, dk)
    if best is None:
        return parts_by_obj, False
    _, di, dk = best
    return [_Part(p.material, p.y0, p.y1, _shifted(p.mask, di, dk), p.receptacle, p.carve) for p in parts_by_obj], True


def _shifted(mask, di, dk):
    """``mask`` moved by (di, dk) voxels, or None if that pushes it out of the room."""
    ii, kk = np.nonzero(mask)
    if len(ii) == 0:
        return mask
    if ii.min() + di < 0 or ii.max() + di >= mask.shape[0] or kk.min() + dk < 0 or kk.max() + dk >= mask.shape[1]:
        return None
    out = np.zeros_like(mask)
    out[ii + di, kk + dk] = True
    return out


def _to_boxes(parts: list[_Part], room: _Room) -> list[Box]:
    boxes = []
    for p in parts:
        if p.y1 <= p.y0:
            continue
        m = p.mask & ~room.clear if p.carve and p.y0 * V < AGENT_HEIGHT else p.mask
        for i0, i1, k0, k1 in _rects(m):
            boxes.append(Box(p.material, (i0 * V, p.y0 * V, k0 * V), (i1 * V, p.y1 * V, k1 * V), p.receptacle))
    return boxes


def _blockers(spec_boxes, room: _Room, size, height, mats, style, kerbs: bool, start_cell):
    """Wall blocks and kerbs closing the free cells the data does not list (module docstring).

    Free unlisted cells stay open where they join the data's cells into one region: the start's
    component is joined to the largest component of reachable cells, and every other component
    that ``MAX_BRIDGE`` free cells or fewer join to the start's region is joined too.
    """
    probe = KitchenSpec(name="probe", split="train", size=size, height=height, boxes=tuple(spec_boxes),
                        start=(0.125, 0.125, 0.0), materials=mats, wall=style["wall"], floor=style["floor"])
    free = navigation.free_cells(voxelize(probe), *size)
    data = room.reach_grid & free
    opened = _bridges(free, data, start_cell)
    keep = data | opened
    dist = _multi_bfs(room.reach_grid | opened)  # 4-neighbourhood distance (cells) to the kept set
    extra = free & ~keep
    walls = extra & (dist >= WALL_DEPTH)
    out = []
    # Wall blocks: the cell's square, minus the clearance of the kept cells.
    wmask = np.zeros((room.nx, room.nz), bool)
    for i, j in np.argwhere(walls):
        wmask[i * CELL_VOX : (i + 1) * CELL_VOX, j * CELL_VOX : (j + 1) * CELL_VOX] = True
    wmask &= ~(room.clear | room._clear_mask(np.argwhere(opened)))
    for i0, i1, k0, k1 in _rects(wmask):
        out.append(Box(style["wall"], (i0 * V, 0.0, k0 * V), (i1 * V, height, k1 * V)))
    if kerbs:
        for i, j in np.argwhere(extra & (dist < WALL_DEPTH)):
            c = (i * CELL_VOX + 2) * V, (j * CELL_VOX + 2) * V  # the voxel holding the centre
            out.append(Box("floor/kerb", (c[0], 0.0, c[1]), (c[0] + V, V, c[1] + V)))
    return out


def _count_slots(boxes, size, height, mats, style) -> int:
    """Candidate slots (before build_scene's visibility filter) of a set of boxes."""
    probe = KitchenSpec(name="probe", split="train", size=size, height=height, boxes=tuple(boxes),
                        start=(0.125, 0.125, 0.0), materials=mats, wall=style["wall"], floor=style["floor"])
    return len(candidate_slots(probe, voxelize(probe)))


def _components(mask: np.ndarray) -> np.ndarray:
    """4-connected component label per cell (-1 outside ``mask``)."""
    lab = np.full(mask.shape, -1, np.int64)
    n = 0
    for i, j in np.argwhere(mask):
        if lab[i, j] >= 0:
            continue
        lab[i, j] = n
        q = deque([(i, j)])
        while q:
            a, b = q.popleft()
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                x, y = a + da, b + db
                if 0 <= x < mask.shape[0] and 0 <= y < mask.shape[1] and mask[x, y] and lab[x, y] < 0:
                    lab[x, y] = n
                    q.append((x, y))
        n += 1
    return lab


def _bridges(free: np.ndarray, data: np.ndarray, start) -> np.ndarray:
    """Free unlisted cells that join the data's components to the start's (see ``_blockers``)."""
    opened = np.zeros_like(free)
    lab = _components(data)
    if lab[start] < 0:
        return opened
    sizes = np.bincount(lab[lab >= 0])
    region = lab == lab[start]
    order = [int(c) for c in np.argsort(-sizes, kind="stable") if c != lab[start]]
    for rank, comp in enumerate(order):
        target = lab == comp
        # 0-1 BFS from the region: stepping onto a listed cell is free, onto an unlisted one costs 1
        cost = np.full(free.shape, np.iinfo(np.int64).max, np.int64)
        prev: dict[tuple[int, int], tuple[int, int]] = {}
        q = deque()
        for i, j in np.argwhere(region):
            cost[i, j] = 0
            q.append((int(i), int(j)))
        hit = None
        while q:
            a, b = q.popleft()
            if target[a, b]:
                hit = (a, b)
                break
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                x, y = a + da, b + db
                if not (0 <= x < free.shape[0] and 0 <= y < free.shape[1]) or not free[x, y]:
                    continue
                w = 0 if (data[x, y] or opened[x, y]) else 1
                if cost[a, b] + w < cost[x, y]:
                    cost[x, y] = cost[a, b] + w
                    prev[(x, y)] = (a, b)
                    (q.appendleft if w == 0 else q.append)((x, y))
        largest = rank == 0 and sizes[comp] > sizes[lab[start]]
        if hit is None or (cost[hit] > MAX_BRIDGE and not largest):
            continue
        c = hit
        while c in prev:
            if not data[c]:
                opened[c] = True
            c = prev[c]
        lab2 = _components(region | target | opened | data)
        region = lab2 == lab2[start]  # the start's region, with everything the bridge joined
    return opened


def _multi_bfs(seed: np.ndarray) -> np.ndarray:
    """Cells' 4-neighbourhood distance to the nearest True cell of ``seed``."""
    dist = np.full(seed.shape, -1, np.int64)
    q = deque()
    for i, j in np.argwhere(seed):
        dist[i, j] = 0
        q.append((i, j))
    while q:
        i, j = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < seed.shape[0] and 0 <= b < seed.shape[1] and dist[a, b] < 0:
                dist[a, b] = dist[i, j] + 1
                q.append((a, b))
    return np.where(dist < 0, np.iinfo(np.int64).max, dist)


def load_thor_kitchen(folder_path: str | Path, split: str | None = None, kerbs: bool = True) -> KitchenSpec:
    """A ``KitchenSpec`` from an AI2-THOR kitchen folder (see the module docstring).

    ``split`` defaults to the one ``start_poses.json`` gives the kitchen ("test" for the paper's
    test kitchens, "train" otherwise).  Cached per (resolved folder, split, kerbs).
    """
    folder = Path(folder_path)
    if not folder.is_dir():
        raise KitchenError(f"THOR kitchen folder {folder} does not exist")
    return _load_cached(str(folder.resolve()), split, bool(kerbs))


def _start_world(poses, poses_file: Path, name: str, reach_world: np.ndarray) -> tuple[float, float, float]:
    """The start pose ``(x, z, yaw)`` in world metres: start_poses.json's, else the reachable
    cell nearest the centroid, yaw 0."""
    if poses is not None and isinstance(poses.get("poses"), dict) and name in poses["poses"]:
        sp = poses["poses"][name]
        if not (isinstance(sp, dict) and _num(sp.get("x")) and _num(sp.get("z")) and _num(sp.get("yaw", 0.0))):
            raise KitchenError(f"THOR kitchen file {poses_file}: bad pose for {name}: {sp!r}")
        return float(sp["x"]), float(sp["z"]), float(sp.get("yaw", 0.0))
    c = reach_world.mean(axis=0)
    d = ((reach_world - c) ** 2).sum(axis=1)
    gx, gz = reach_world[np.lexsort((reach_world[:, 1], reach_world[:, 0], d))[0]]
    return gx * CELL, gz * CELL, 0.0


def _geometry(objs, room, style, mats, size) -> tuple[list, float]:
    """The kitchen's boxes (without the blockers) and its height: movable furniture shifted (per
    object) where that clears the reachable cells; clutter dropped where it would cost too many
    slots."""
    parts = _parts([o for o in objs if o["type"] not in MOVABLE_TYPES], room, style)
    for o in objs:
        if o["type"] in MOVABLE_TYPES:
            parts.extend(_shift_movables(_parts([o], room, style), room)[0])
    parts.sort(key=lambda p: p.layer)  # stable: the file order within a layer
    top = max([DEFAULT_HEIGHT / V] + [p.y1 + 2 for p in parts])
    ny = int(min(round(top), round(MAX_HEIGHT / V)))
    for p in parts:
        p.y1 = min(p.y1, ny)
    height = ny * V
    boxes = _to_boxes(parts, room)
    if any(p.clutter for p in parts):
        plain = _to_boxes([p for p in parts if not p.clutter], room)
        n_with, n_without = (_count_slots(b, size, height, mats, style) for b in (boxes, plain))
        if n_with < (1.0 - CLUTTER_SLOT_SHARE) * n_without:
            boxes = plain
    return boxes, height


def _split_of(poses, name: str, number: int | None) -> str:
    """start_poses.json's split ("test" lists), else the paper's: FloorPlan21-30 test."""
    test = poses.get("test") if isinstance(poses, dict) else None
    if isinstance(test, list):
        return "test" if name in test else "train"
    return "test" if number is not None and 21 <= number <= 30 else "train"


@functools.lru_cache(maxsize=64)
def _load_cached(folder_s: str, split: str | None, kerbs: bool) -> KitchenSpec:
    folder = Path(folder_s)
    name = folder.name
    objs = _read_objects(folder / "objects.json")
    pts = _reachable_points(folder / "reachable.json")
    _check_bounds(folder, objs, pts)
    reach_world = np.unique(np.asarray([(int(round(x / CELL)), int(round(z / CELL))) for _, x, z in pts], np.int64),
                            axis=0)
    poses = _start_poses(folder)
    number = _scene_number(name)

    origin, (ncx, ncz), floor_y = _frame(objs, reach_world)

    def to_cell(x: float, z: float) -> tuple[int, int]:
        return int(round((x - origin[0]) / CELL - 0.5)), int(round((z - origin[1]) / CELL - 0.5))

    reach = np.asarray([to_cell(gx * CELL, gz * CELL) for gx, gz in reach_world], np.int64)

    poses_file = folder.parent / "start_poses.json"
    start_world = _start_world(poses, poses_file, name, reach_world)
    sc = to_cell(start_world[0], start_world[1])
    off = max(abs((start_world[0] - origin[0]) / CELL - 0.5 - sc[0]), abs((start_world[1] - origin[1]) / CELL - 0.5 - sc[1]))
    if not (0 <= sc[0] < ncx and 0 <= sc[1] < ncz) or off > 0.02:
        raise KitchenError(f"THOR kitchen file {poses_file}: start of {name} ({start_world[0]}, {start_world[1]}) "
                           f"is not a 0.25 m grid point inside the room")
    yaw = (int(round(start_world[2] / 90.0)) % 4) * 90
    if not (reach == np.array(sc)).all(axis=1).any():
        reach = np.concatenate([reach, np.array([sc], np.int64)])  # an unlisted start stays open like a listed cell

    room = _Room(origin, (ncx, ncz), floor_y, reach)
    style = _style(number)
    mats = _materials(style)
    size = (ncx * CELL, ncz * CELL)

    boxes, height = _geometry(objs, room, style, mats, size)
    boxes += _blockers(boxes, room, size, height, mats, style, kerbs, sc)
    if split is None:
        split = _split_of(poses, name, number)
    used = {style["wall"], style["floor"], "ceiling", *(b.material for b in boxes)}
    return KitchenSpec(
        name=name,
        split=split,
        size=size,
        height=float(height),
        boxes=tuple(boxes),
        start=((sc[0] + 0.5) * CELL, (sc[1] + 0.5) * CELL, float(yaw)),
        materials={k: v for k, v in mats.items() if k in used},
        wall=style["wall"],
        floor=style["floor"],
        ceiling="ceiling",
        source=str(folder),
        origin=(float(origin[0]), float(origin[1])),
    )


def thor_reachable_cells(spec: KitchenSpec, folder_path: str | Path) -> np.ndarray:
    """int [R, 2]: the data's reachable cells of a THOR folder in ``spec`` 's local cell indices."""
    reach = _read_reachable(Path(folder_path) / "reachable.json")
    ox, oz = spec.origin
    return np.stack([np.round((reach[:, 0] * CELL - ox) / CELL - 0.5), np.round((reach[:, 1] * CELL - oz) / CELL - 0.5)], 1).astype(np.int64)


def thor_kitchen_names(folder: str | Path, kind: str) -> list[str]:
    """FloorPlan names of a split: ``start_poses.json`` 's "train"/"test" lists when present, else
    the paper's split (train = FloorPlan1–10, test = FloorPlan21–25), kept to folders present."""
    if kind not in ("train", "test"):
        raise ValueError(f"unknown kind {kind!r}; allowed: train, test")
    root = Path(folder)
    if not root.is_dir():
        raise KitchenError(f"THOR kitchens folder {root} does not exist")
    poses = _start_poses(root / "_")  # start_poses.json of the root folder itself
    names = poses.get(kind) if isinstance(poses, dict) else None
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        rng = range(1, 11) if kind == "train" else range(21, 26)
        names = [f"FloorPlan{i}" for i in rng]
    missing = [n for n in names if not (root / n).is_dir()]
    if missing:
        raise KitchenError(f"THOR kitchens folder {root}: missing kitchen folder(s) {', '.join(missing)}")
    return list(names)


def thor_kitchen_refs(folder: str | Path, kind: str) -> list[KitchenSpec]:
    """The split's kitchens as ``KitchenSpec`` s (``gtajax.world.kitchen.load_kitchen`` accepts them)."""
    root = Path(folder)
    return [load_thor_kitchen(root / n, split=kind) for n in thor_kitchen_names(root, kind)]
