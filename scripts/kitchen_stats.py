#!/usr/bin/env python
"""Per-kitchen statistics of the built-in (or given) kitchen files.

For every kitchen: floor box area, navigable area, item counts by type, and how much of the
receptacle top area (tops below 1.6 m) an agent can reach; then min / median / max over the
kitchens.  ``map=true`` also draws each kitchen's navigation grid in ASCII.

Navigability is this script's own simple computation of docs/design.md §1's rule (the package's nav
grid is the reference): a 0.25 m cell with centre ``(cx, cz)`` is *free* when its centre is at
least 0.2 m from every outer wall and no box with ``lo_y < 2.0`` (the agent's column) intersects
the disc of radius 0.2 m around the centre; *navigable* = free and 4-connected to the start cell.
A receptacle point counts as reachable when some navigable cell centre, with the camera at
1.575 m, is within 1.0 m of it (3D).

    python scripts/kitchen_stats.py                 # all built-in kitchens
    python scripts/kitchen_stats.py map=true kitchens=kitchen_03
    python scripts/kitchen_stats.py kitchens=my_kitchens/a.json,my_kitchens/b.json

(One kitchen may also be given alone, without ``kitchens=``.)
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import statistics
import sys
from pathlib import Path

import numpy as np

from gtajax.cli import option, run_cli
from gtajax.world.kitchen_file import builtin_kitchen_names, builtin_kitchen_path, load_kitchen_file
from gtajax.world.spec import AGENT_HEIGHT, AGENT_RADIUS, CAMERA_HEIGHT, CELL, KitchenError, KitchenSpec

REACH = 1.0  # visibility distance, metres
MAX_SLOT_TOP = 1.6  # higher receptacles are decoration (the agent can't see onto them)


def cell_centres(spec: KitchenSpec) -> tuple[np.ndarray, np.ndarray]:
    nx = int(math.ceil(spec.size[0] / CELL - 1e-9))
    nz = int(math.ceil(spec.size[1] / CELL - 1e-9))
    return (np.arange(nx) + 0.5) * CELL, (np.arange(nz) + 0.5) * CELL


def free_cells(spec: KitchenSpec) -> tuple[np.ndarray, int]:
    """Bool [nx, nz] of free cells, and the number of exact-tie cells (disc just touching a box)."""
    cx, cz = cell_centres(spec)
    X, Z = np.meshgrid(cx, cz, indexing="ij")
    sx, sz = spec.size
    free = (X >= AGENT_RADIUS - 1e-9) & (X <= sx - AGENT_RADIUS + 1e-9)
    free &= (Z >= AGENT_RADIUS - 1e-9) & (Z <= sz - AGENT_RADIUS + 1e-9)
    ties = np.zeros_like(free)
    for b in spec.boxes:
        if b.lo[1] >= AGENT_HEIGHT:
            continue
        dx = np.maximum(np.maximum(b.lo[0] - X, 0.0), X - b.hi[0])
        dz = np.maximum(np.maximum(b.lo[2] - Z, 0.0), Z - b.hi[2])
        d2 = dx * dx + dz * dz
        free &= d2 >= AGENT_RADIUS**2 - 1e-9
        ties |= np.abs(np.sqrt(d2) - AGENT_RADIUS) < 1e-6
    return free, int((ties & free).sum())


def navigable_cells(spec: KitchenSpec) -> np.ndarray:
    """Bool [nx, nz]: free cells 4-connected to the start cell."""
    free, _ = free_cells(spec)
    si, sj = int(spec.start[0] // CELL), int(spec.start[1] // CELL)
    nav = np.zeros_like(free)
    if not free[si, sj]:
        return nav
    q = collections.deque([(si, sj)])
    nav[si, sj] = True
    while q:
        i, j = q.popleft()
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not nav[a, b]:
                nav[a, b] = True
                q.append((a, b))
    return nav


def receptacle_reach(spec: KitchenSpec, nav: np.ndarray, step: float = 0.1) -> tuple[float, float]:
    """(reachable, total) receptacle top area (m²) of tops below MAX_SLOT_TOP, not covered."""
    cx, cz = cell_centres(spec)
    ii, jj = np.nonzero(nav)
    cams = np.stack([cx[ii], np.full(len(ii), CAMERA_HEIGHT), cz[jj]], 1)
    total = reach = 0.0
    for b in spec.boxes:
        if not b.receptacle or b.hi[1] > MAX_SLOT_TOP:
            continue
        xs = np.arange(b.lo[0] + step / 2, b.hi[0], step)
        zs = np.arange(b.lo[2] + step / 2, b.hi[2], step)
        if len(xs) == 0 or len(zs) == 0:
            continue
        P = np.stack(np.meshgrid(xs, zs, indexing="ij"), -1).reshape(-1, 2)
        y = b.hi[1]
        covered = np.zeros(len(P), bool)  # a box sitting right on top (microwave, board above ...)
        for o in spec.boxes:
            if o is b or not (o.lo[1] >= y - 1e-6 and o.lo[1] < y + 0.12):
                continue
            covered |= (P[:, 0] > o.lo[0]) & (P[:, 0] < o.hi[0]) & (P[:, 1] > o.lo[2]) & (P[:, 1] < o.hi[2])
        P = P[~covered]
        total += len(P) * step * step
        if len(cams) and len(P):
            d = np.sqrt(((P[:, None, 0] - cams[None, :, 0]) ** 2) + (y - CAMERA_HEIGHT) ** 2
                        + ((P[:, None, 1] - cams[None, :, 2]) ** 2))
            reach += (d.min(1) <= REACH).sum() * step * step
    return reach, total


def ascii_map(spec: KitchenSpec, nav: np.ndarray, free: np.ndarray) -> str:
    """Rows are z (top = z max), columns x.  S start, . navigable, o free but unreachable,
    # blocked by a box, ' ' wall margin."""
    cx, cz = cell_centres(spec)
    si, sj = int(spec.start[0] // CELL), int(spec.start[1] // CELL)
    occupied = np.zeros_like(free)
    X, Z = np.meshgrid(cx, cz, indexing="ij")
    for b in spec.boxes:
        if b.lo[1] < AGENT_HEIGHT:
            occupied |= (X > b.lo[0]) & (X < b.hi[0]) & (Z > b.lo[2]) & (Z < b.hi[2])
    lines = []
    for j in reversed(range(free.shape[1])):
        row = ""
        for i in range(free.shape[0]):
            if (i, j) == (si, sj):
                row += "S"
            elif nav[i, j]:
                row += "."
            elif free[i, j]:
                row += "o"
            elif occupied[i, j]:
                row += "#"
            else:
                row += "-"
        lines.append(f"{cz[j]:5.2f} {row}")
    return "\n".join(lines)


@dataclasses.dataclass
class StatsArgs:
    """The keys of ``scripts/kitchen_stats.py`` (``--help`` prints them)."""

    kitchens: list[str] = option([], "kitchen files or built-in names (default: all built-ins)")
    map: bool = option(False, "draw each kitchen's navigation grid")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    bare = [a for a in argv if "=" not in a and not a.startswith("-")]
    if len(bare) == 1:  # one kitchen alone, the older form: kitchens=<it> (more than one: a bad argument)
        argv = [f"kitchens={a}" if a in bare else a for a in argv]
    return run_cli(__doc__, StatsArgs, argv, _run, errors=(KitchenError,))  # no start line: it prints at once


def _run(a: dict) -> int:
    args = StatsArgs(**a)
    paths = [Path(k) if k.endswith(".json") else builtin_kitchen_path(k) for k in args.kitchens]
    if not paths:
        paths = [builtin_kitchen_path(n) for n in builtin_kitchen_names()]

    rows = []
    failed = 0
    print(f"{'kitchen':12s} {'split':5s} {'size':>11s} {'floor':>6s} {'nav':>6s} {'rec':>5s} {'reach':>5s}  items")
    for p in paths:
        try:
            spec = load_kitchen_file(p)
        except KitchenError as e:
            print(f"ERROR {e}")
            failed += 1
            continue
        items = json.loads(p.read_text())["items"]
        counts = collections.Counter(it["type"] for it in items)
        free, ties = free_cells(spec)
        nav = navigable_cells(spec)
        floor = spec.size[0] * spec.size[1]
        nav_area = nav.sum() * CELL * CELL
        reach, total = receptacle_reach(spec, nav)
        frac = reach / total if total else 0.0
        rows.append((floor, nav_area, counts))
        cs = " ".join(f"{k}={v}" for k, v in sorted(counts.items()))
        size = f"{spec.size[0]:g}x{spec.size[1]:g}"
        warn = f"  [{ties} tie cells]" if ties else ""
        unreached = int(free.sum() - nav.sum())
        warn += f"  [{unreached} free cells unreachable]" if unreached else ""
        print(f"{spec.name:12s} {spec.split:5s} {size:>11s} {floor:6.1f} {nav_area:6.2f} {total:5.1f} {frac:5.0%}  {cs}{warn}")
        if args.map:
            print(ascii_map(spec, nav, free))
    if len(rows) > 1:
        print()
        for label, vals in (("floor m²", [r[0] for r in rows]), ("navigable m²", [r[1] for r in rows])):
            print(f"{label:13s} min {min(vals):6.2f}  median {statistics.median(vals):6.2f}  max {max(vals):6.2f}")
        n = len(rows)
        for t in ("table", "shelf", "island", "stool", "appliance", "garbage", "wall", "door", "window"):
            k = sum(1 for r in rows if r[2].get(t))
            print(f"kitchens with {t}: {k}/{n}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
