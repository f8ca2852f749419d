"""Materials and semantic classes of the voxel kitchens (docs/design.md §1).

Every voxel of a kitchen holds a material id; a material has an RGB colour and a semantic
class.  The semantic classes are what the segmentation image (``classes``) reports; the seven
object categories get classes of their own after the static ones (see ``objects.py``), so every
category is distinct in the segmentation.

Material names are ``"<class>"`` or ``"<class>/<variant>"`` (``"counter/granite"``): the variant
only changes the colour.  A kitchen file may define further variants of the built-in classes.
"""

from __future__ import annotations

from dataclasses import dataclass

# Semantic classes of the static scene.  Order is part of the on-disk/segmentation format.
STATIC_CLASSES: tuple[str, ...] = (
    "floor",
    "wall",
    "ceiling",
    "counter",
    "cabinet",
    "fridge",
    "stove",
    "burner",
    "sink",
    "microwave",
    "table",
    "shelf",
    "stool",
    "door",
    "window",
    "appliance",  # coffee machine, toaster, kettle base ...
    "garbage",
    "clutter",  # static distractor props (mugs, pans ... from imported scenes)
)
CLASS_ID: dict[str, int] = {name: i for i, name in enumerate(STATIC_CLASSES)}

# Classes whose exposed top faces hold placement slots (docs/design.md §1, P_s).
RECEPTACLE_CLASSES: frozenset[str] = frozenset({"counter", "table", "shelf", "sink", "stove"})


@dataclass(frozen=True)
class Material:
    """A voxel material: display colour, semantic class, and whether its tops are receptacles."""

    name: str
    rgb: tuple[int, int, int]
    cls: str

    @property
    def class_id(self) -> int:
        return CLASS_ID[self.cls]

    @property
    def receptacle(self) -> bool:
        return self.cls in RECEPTACLE_CLASSES


def _m(name: str, rgb: tuple[int, int, int]) -> Material:
    return Material(name, rgb, name.split("/")[0])


BUILTIN_MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        _m("floor", (150, 130, 110)),
        _m("floor/tile", (190, 185, 175)),
        _m("floor/wood", (140, 100, 65)),
        _m("floor/dark", (85, 80, 80)),
        _m("floor/terracotta", (170, 95, 65)),
        _m("floor/light", (215, 205, 185)),
        _m("wall", (220, 215, 200)),
        _m("wall/blue", (160, 180, 200)),
        _m("wall/green", (170, 195, 160)),
        _m("wall/yellow", (225, 205, 150)),
        _m("wall/brick", (170, 90, 70)),
        _m("wall/grey", (185, 186, 190)),
        _m("wall/terracotta", (205, 140, 105)),
        _m("ceiling", (240, 240, 240)),
        _m("counter", (200, 200, 195)),
        _m("counter/granite", (95, 95, 100)),
        _m("counter/marble", (230, 228, 222)),
        _m("counter/wood", (165, 125, 80)),
        _m("counter/black", (40, 40, 44)),
        _m("cabinet", (235, 230, 215)),
        _m("cabinet/wood", (120, 80, 50)),
        _m("cabinet/grey", (120, 125, 130)),
        _m("cabinet/green", (80, 115, 90)),
        _m("cabinet/blue", (65, 90, 135)),
        _m("cabinet/red", (150, 50, 45)),
        _m("fridge", (210, 212, 215)),
        _m("fridge/steel", (170, 172, 178)),
        _m("fridge/black", (45, 45, 50)),
        _m("stove", (60, 60, 65)),
        _m("stove/white", (225, 225, 225)),
        _m("burner", (25, 25, 25)),
        _m("sink", (175, 180, 185)),
        _m("sink/white", (240, 240, 245)),
        _m("microwave", (40, 40, 45)),
        _m("microwave/white", (230, 230, 230)),
        _m("table", (150, 105, 60)),
        _m("table/white", (235, 235, 230)),
        _m("table/dark", (70, 50, 40)),
        _m("shelf", (175, 140, 95)),
        _m("shelf/white", (225, 225, 220)),
        _m("stool", (110, 75, 45)),
        _m("stool/metal", (140, 145, 150)),
        _m("door", (130, 90, 55)),
        _m("window", (170, 210, 235)),
        _m("appliance", (90, 90, 95)),
        _m("appliance/red", (180, 40, 40)),
        _m("garbage", (70, 80, 70)),
        _m("clutter", (160, 150, 140)),
    )
}


def make_material(name: str, rgb: tuple[int, int, int], cls: str) -> Material:
    """Validated custom material (from a kitchen file)."""
    if cls not in CLASS_ID:
        raise ValueError(f"unknown class {cls!r} for material {name!r}; allowed: {', '.join(STATIC_CLASSES)}")
    if len(rgb) != 3 or not all(isinstance(c, int) and 0 <= c <= 255 for c in rgb):
        raise ValueError(f"material {name!r}: rgb must be three integers in 0..255, got {list(rgb)!r}")
    return Material(name, tuple(rgb), cls)
