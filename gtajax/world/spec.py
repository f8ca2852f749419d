"""The in-memory description of a kitchen before voxelization (docs/design.md §1).

A kitchen file (``docs/kitchen_format.md``) is parsed by ``gtajax.world.kitchen_file`` into a
``KitchenSpec``: a room size and a flat list of axis-aligned ``Box`` es with materials.  All
coordinates are metres in the kitchen's *local* frame: ``y`` up, the floor spans
``[0, size_x] × [0, size_z]`` at ``y = 0``, the ceiling is at ``y = height``.  The voxelizer
(``gtajax.world.voxelize``) adds the outer walls, floor and ceiling itself.

Navigation cells are 0.25 m squares tiling the floor; cell ``(i, j)`` has its centre at
``((i + 0.5) · 0.25, (j + 0.5) · 0.25)``.  Yaw is in degrees, 0 looks along ``+z``, 90 along
``+x`` (AI2-THOR's convention); RotateRight adds 90°.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gtajax.world.materials import Material

CELL = 0.25  # navigation grid spacing, metres (docs/design.md §1)
VOXEL = 0.05  # voxel edge, metres
AGENT_RADIUS = 0.2  # footprint radius, metres
AGENT_HEIGHT = 2.0  # footprint column height, metres
CAMERA_HEIGHT = 1.575  # camera above the floor, metres (AI2-THOR default agent)
SPLITS = ("train", "test")


class KitchenError(ValueError):
    """A kitchen file or kitchen name is invalid; the message names the file and the problem."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of one material; ``receptacle`` boxes hold slots on their top face."""

    material: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    receptacle: bool = False


@dataclass(frozen=True)
class KitchenSpec:
    """A parsed kitchen: room extents, boxes, start pose, the materials it uses."""

    name: str
    split: str  # "train" | "test"
    size: tuple[float, float]  # (x, z) floor extent, metres
    height: float  # ceiling height, metres
    boxes: tuple[Box, ...]
    start: tuple[float, float, float]  # (x, z, yaw°); x, z on a cell centre, yaw in {0, 90, 180, 270}
    materials: dict[str, Material] = field(default_factory=dict)  # every material the boxes use
    wall: str = "wall"
    floor: str = "floor"
    ceiling: str = "ceiling"
    source: str = "<memory>"
    # Optional: where local (0, 0) sits in the source's world frame (the AI2-THOR importer).
    origin: tuple[float, float] = (0.0, 0.0)
