"""Random object placement, a pure JAX function of a PRNG key (DESIGN.md §1).

Every episode places one instance of *every* category (so the target category is unique and the
others are distractors) at distinct random slots of ``P_s``, each with a random colour of its
category's palette.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gtajax.world import objects


class Placement(NamedTuple):
    slot: jax.Array  # int32 [7]: slot index per category
    colour: jax.Array  # int32 [7]: palette index per category


def sample_placement(key: jax.Array, slot_mask: jax.Array) -> Placement:
    """Distinct slots among ``slot_mask`` (bool [S_max], at least 7 True) and random colours."""
    k1, k2 = jax.random.split(key)
    # a uniformly random permutation of the valid slots: sort random keys, invalid ones last
    u = jax.random.uniform(k1, slot_mask.shape) + jnp.where(slot_mask, 0.0, 2.0)
    slot = jnp.argsort(u)[: objects.NUM_CATEGORIES].astype(jnp.int32)
    sizes = jnp.asarray(objects.PALETTE_SIZES)
    colour = jnp.floor(jax.random.uniform(k2, (objects.NUM_CATEGORIES,)) * sizes).astype(jnp.int32)
    return Placement(slot, jnp.minimum(colour, sizes - 1))


def object_boxes(slots: jax.Array, placement: Placement):
    """(lo, hi) float32 [7, 3]: each category's box standing on its slot, centred in x and z."""
    p = slots[placement.slot]  # [7, 3]
    size = jnp.asarray(objects.SIZES)
    half = jnp.stack([size[:, 0] / 2, jnp.zeros_like(size[:, 0]), size[:, 2] / 2], axis=1)
    lo = p - half
    hi = p + half + jnp.stack([jnp.zeros_like(size[:, 0]), size[:, 1], jnp.zeros_like(size[:, 0])], axis=1)
    return lo, hi


def object_colours(placement: Placement) -> jax.Array:
    """int32 [7, 3] RGB of each placed object."""
    ids = jnp.asarray(objects.PALETTE_IDS)[jnp.arange(objects.NUM_CATEGORIES), placement.colour]
    return jnp.asarray(objects.COLOUR_RGB).astype(jnp.int32)[ids]


def object_centres(slots: jax.Array, placement: Placement) -> jax.Array:
    lo, hi = object_boxes(slots, placement)
    return (lo + hi) / 2
