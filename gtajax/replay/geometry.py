"""Host answers about one kitchen, from the env's own functions (one jitted call each, not one
compile per primitive as eager JAX would): the placed objects' boxes, the cameras near a point."""

from __future__ import annotations

import jax
import numpy as np

from gtajax import uncertainty as unc
from gtajax.world.placement import object_boxes, object_colours


@jax.jit
def _objects_of(slots, placement):
    lo, hi = object_boxes(slots, placement)
    return lo, hi, (lo + hi) / 2, object_colours(placement)


@jax.jit
def _near(cams, centre, radius):
    return unc.distance(cams, centre[None]) <= radius


def placed_objects(scene, placement):
    """NumPy (lo, hi, centres, rgb), each [7, 3], of a placement's object boxes in ``scene``."""
    return tuple(np.asarray(x) for x in _objects_of(np.asarray(scene.slots, np.float32), placement))


def near(cams, centre, radius):
    """Which cameras lie within ``radius`` of ``centre``: uncertainty.distance, the env's own test."""
    return np.asarray(_near(np.asarray(cams, np.float32), np.asarray(centre, np.float32), np.float32(radius)))
