"""The paper's uncertainty map Φ and uncertainty λ (paper §III-D, docs/design.md §4).

Φ gives every slot ``p ∈ P_s`` a likelihood in [0, 1] of holding the target; ``Φ₀ = 1``;
``λ = ΣΦ − max Φ`` (``λ₀ = |P_s| − 1``).  With ``v_p = in(view, p)``, ``ψ`` the piecewise-linear
decay of the camera-to-slot distance, ``t_p`` the target's slot indicator and ``T`` whether the
target is in view, each step applies (then clips to [0, 1]):

=============================  ====================  =================================================
step                           T false               T true
=============================  ====================  =================================================
navigation action (not Stop)   Φ −= ψ·v              Φ −= (1 − t)·(ψ·v + ψ(p̂))
Ask, teacher present           Φ ← Φ·(1 − v)         p ≠ p̂: Φ ← min(Φ·(1 − v), 1 − ψ(p̂)); Φ_p̂ kept
Ask without teacher; Stop      unchanged             unchanged
=============================  ====================  =================================================

The Ask rules are idempotent, so a repeated Ask from the same view changes nothing; Φ never
rises.  Slots are padded to a fixed count with a mask so batches of kitchens vmap; padded slots
hold Φ = 0 and never count.
"""

from __future__ import annotations

import jax.numpy as jnp

NAV, ASK, NONE = 0, 1, 2  # action kinds for the update (Stop and teacher-less Asks are NONE)


def distance(a, b):
    """Euclidean distance over the last axis (of length 3): ψ's camera-to-slot distance, and the
    success test's camera-to-target one.  Written out because ``jnp.linalg.norm`` over
    [envs, slots, 3] compiles to a single-threaded reduction on CPU (10 % of an env step here)."""
    d = a - b
    return jnp.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


def decay(dist, alpha: float = 1.0, beta: float = 2.0):
    """ψ (paper §III-D): 1 for dist ≤ α, linear down to 0 at β, 0 beyond."""
    return jnp.clip(1.0 - (dist - alpha) / (beta - alpha), 0.0, 1.0)


def initial_map(slot_mask):
    """Φ₀: 1 on every real slot, 0 on padding."""
    return slot_mask.astype(jnp.float32)


def uncertainty(phi, slot_mask):
    """λ = ΣΦ − max Φ over the real slots."""
    phi = jnp.where(slot_mask, phi, 0.0)
    return jnp.sum(phi, axis=-1) - jnp.max(phi, axis=-1)


def update(phi, kind, visible, psi, target_slot, target_in_view, slot_mask):
    """One step of docs/design.md §4 for one environment.

    Args:
      phi: float32 [S] current map; kind: int32 NAV / ASK / NONE (ASK means teacher present).
      visible: bool [S] ``in(view, p)`` for the current pose; psi: float32 [S] ψ of each slot.
      target_slot: int32 index of p̂; target_in_view: bool T; slot_mask: bool [S].
    """
    is_t = jnp.arange(phi.shape[-1]) == target_slot
    v = visible.astype(jnp.float32)
    psi_t = psi[target_slot]
    nav_unseen = phi - psi * v
    nav_seen = phi - jnp.where(is_t, 0.0, psi * v + psi_t)
    ask_unseen = phi * (1.0 - v)
    ask_seen = jnp.where(is_t, phi, jnp.minimum(phi * (1.0 - v), 1.0 - psi_t))
    nav = jnp.where(target_in_view, nav_seen, nav_unseen)
    ask = jnp.where(target_in_view, ask_seen, ask_unseen)
    new = jnp.where(kind == NAV, nav, jnp.where(kind == ASK, ask, phi))
    return jnp.where(slot_mask, jnp.clip(new, 0.0, 1.0), 0.0)
