"""The paper's four evaluation splits (paper §IV, docs/design.md §5) and the scene sets.

========================  ==================  ==========================
split                     kitchens            target categories
========================  ==================  ==========================
``both_seen`` (training)  train kitchens      Apple … DishSponge
``unseen_scenes``         test kitchens       Apple … DishSponge
``unseen_objects``        train kitchens      Cup, Bread
``both_unseen``           test kitchens       Cup, Bread
========================  ==================  ==========================

``scenes`` selects the kitchen set: ``builtin`` (the 15 shipped kitchens) or ``thor:<folder>``
(AI2-THOR FloorPlans imported by ``gtajax.world.thor``).
"""

from __future__ import annotations

from gtajax.world import objects
from gtajax.world.kitchen_file import builtin_kitchen_names
from gtajax.world.thor import thor_kitchen_refs

SPLITS: dict[str, tuple[str, tuple[str, ...]]] = {
    "both_seen": ("train", objects.TRAIN_CATEGORIES),
    "unseen_scenes": ("test", objects.TRAIN_CATEGORIES),
    "unseen_objects": ("train", objects.HELDOUT_CATEGORIES),
    "both_unseen": ("test", objects.HELDOUT_CATEGORIES),
}
ALIASES = {"train": "both_seen", "test": "unseen_scenes"}


def check_split(split: str) -> str:
    split = ALIASES.get(split, split)
    if split not in SPLITS:
        allowed = ", ".join([*SPLITS, *ALIASES])
        raise ValueError(f"unknown split {split!r}; allowed: {allowed}")
    return split


def split_kitchens(split: str, scenes: str = "builtin") -> list[str]:
    """Kitchen references (names or paths) of a split's kitchen set."""
    kind, _ = SPLITS[check_split(split)]
    if scenes == "builtin":
        names = builtin_kitchen_names(kind)
    elif isinstance(scenes, str) and scenes.startswith("thor:"):
        names = thor_kitchen_refs(scenes[len("thor:") :], kind)
    else:
        raise ValueError(f"unknown scenes {scenes!r}; allowed: builtin, thor:<folder>")
    if not names:
        raise ValueError(f"split {split!r} of scenes {scenes!r} has no kitchens")
    return names


def split_categories(split: str) -> list[int]:
    _, cats = SPLITS[check_split(split)]
    return [objects.CATEGORIES.index(c) for c in cats]
