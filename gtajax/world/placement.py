"""Random object placement, a pure JAX function of a PRNG key (docs/design.md §1).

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


def sample_placement(key: jax.Array, num_slots: jax.Array) -> Placement:
    """Distinct uniformly random slots among the first ``num_slots`` (≥ 7) and random colours,
    from one draw of 14 uniforms (:func:`placement_from_uniforms`)."""
    return placement_from_uniforms(jax.random.uniform(key, (PLACEMENT_UNIFORMS,)), num_slots)


PLACEMENT_UNIFORMS = 2 * objects.NUM_CATEGORIES  # uniforms a placement consumes: slots, then colours


def uniform_index(u: jax.Array, n: jax.Array) -> jax.Array:
    """A uniform index in [0, n) from a uniform ``u`` in [0, 1) (elementwise; int32)."""
    return jnp.minimum(jnp.floor(u * n).astype(jnp.int32), n - 1)


def placement_from_uniforms(u: jax.Array, num_slots: jax.Array) -> Placement:
    """The placement made from ``u`` (float32 [14] in [0, 1)): ``u[:7]`` choose the slots, ``u[7:]``
    the palette colours.  The env draws every random number of a fresh episode in one call
    (``gtajax.env.core``), so it hands the uniforms over rather than a key.

    Sequential sampling without replacement: the i-th draw is uniform over the ``n − i`` slots
    not yet taken, decoded by stepping over the taken ones in ascending order — O(7²) scalar
    work instead of a sort over all slots (this runs every step for the optimistic reset).  The
    taken slots are kept in ascending order by insertion, so the step has no sort op at all.
    """
    m = objects.NUM_CATEGORIES
    n = jnp.asarray(num_slots, jnp.int32)
    ascending = jnp.full((m,), 2**30, jnp.int32)  # the slots taken so far, ascending; 2**30 pads
    drawn = []
    for i in range(m):
        x = uniform_index(u[i], n - i)
        for c in range(i):
            x = x + (x >= ascending[c])
        drawn.append(x)
        before = jnp.concatenate([jnp.full((1,), -1, jnp.int32), ascending[:-1]])
        ascending = jnp.where(ascending < x, ascending, jnp.where(before < x, x, before))
    slot = jnp.concatenate([x[None] for x in drawn])
    sizes = jnp.asarray(objects.PALETTE_SIZES)
    return Placement(slot, uniform_index(u[m:], sizes))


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
