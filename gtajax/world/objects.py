"""The seven object categories (paper §III-A, docs/design.md §1).

Apple, Bowl, Potato, SoapBottle and DishSponge are the training targets; Cup and Bread are held
out for the unseen-object splits.  Sizes are the real-world (AI2-THOR) extents in metres
``(x, y, z)`` = (width, height, depth); each category has a small palette of named colours, which
the language feedback names ("The red apple is close ...").
"""

from __future__ import annotations

import numpy as np

from gtajax.world.materials import STATIC_CLASSES

CATEGORIES: tuple[str, ...] = ("Apple", "Bowl", "Potato", "SoapBottle", "DishSponge", "Cup", "Bread")
TRAIN_CATEGORIES: tuple[str, ...] = CATEGORIES[:5]
HELDOUT_CATEGORIES: tuple[str, ...] = CATEGORIES[5:]
NUM_CATEGORIES = len(CATEGORIES)

# Human-readable names used in sentences ("soap bottle", not "SoapBottle").
DISPLAY_NAMES: tuple[str, ...] = ("apple", "bowl", "potato", "soap bottle", "dish sponge", "cup", "bread")

# (x, y, z) extents in metres.
SIZES = np.array(
    [
        [0.115, 0.106, 0.110],  # Apple
        [0.199, 0.087, 0.198],  # Bowl
        [0.120, 0.075, 0.085],  # Potato
        [0.080, 0.200, 0.080],  # SoapBottle
        [0.110, 0.040, 0.070],  # DishSponge
        [0.090, 0.110, 0.090],  # Cup
        [0.280, 0.120, 0.130],  # Bread
    ],
    dtype=np.float32,
)

# Named colours shared by all categories; every category picks from its own palette.
COLOUR_NAMES: tuple[str, ...] = ("red", "green", "yellow", "white", "blue", "brown", "pink", "orange")
COLOUR_RGB = np.array(
    [
        [200, 30, 35],  # red
        [60, 170, 60],  # green
        [235, 210, 40],  # yellow
        [245, 245, 245],  # white
        [40, 90, 210],  # blue
        [125, 80, 40],  # brown
        [235, 120, 170],  # pink
        [240, 140, 30],  # orange
    ],
    dtype=np.uint8,
)
PALETTES: tuple[tuple[str, ...], ...] = (
    ("red", "green", "yellow"),  # Apple
    ("white", "blue", "orange"),  # Bowl
    ("brown", "yellow"),  # Potato
    ("green", "blue", "pink"),  # SoapBottle
    ("yellow", "green", "pink"),  # DishSponge
    ("white", "red", "blue"),  # Cup
    ("brown", "yellow"),  # Bread
)
MAX_PALETTE = max(len(p) for p in PALETTES)
# [category, palette index] -> global colour id (padded by repeating the last colour).
PALETTE_IDS = np.array(
    [[COLOUR_NAMES.index(p[min(i, len(p) - 1)]) for i in range(MAX_PALETTE)] for p in PALETTES],
    dtype=np.int32,
)
PALETTE_SIZES = np.array([len(p) for p in PALETTES], dtype=np.int32)

# Segmentation classes of the objects follow the static classes.
OBJECT_CLASS_BASE = len(STATIC_CLASSES)
OBJECT_CLASS_IDS = np.arange(OBJECT_CLASS_BASE, OBJECT_CLASS_BASE + NUM_CATEGORIES, dtype=np.int32)
ALL_CLASSES: tuple[str, ...] = STATIC_CLASSES + CATEGORIES
NUM_CLASSES = len(ALL_CLASSES)


def category_id(name: str) -> int:
    """Index of a category by name (case-insensitive); ValueError naming the allowed ones."""
    for i, c in enumerate(CATEGORIES):
        if c.lower() == name.lower():
            return i
    raise ValueError(f"unknown object category {name!r}; allowed: {', '.join(CATEGORIES)}")
