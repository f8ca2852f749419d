"""The paper's numbers from finished-episode records, in pure JAX (paper §IV-A, docs/design.md §5).

``info["episode"]`` of the env step holds one record per environment (valid where ``done``).
``aggregate(records, mask)`` reduces any batch of them — a rollout ``[T, B]``, an evaluation
``[N]`` — to:

- ``sr`` — success rate, ``mean(S_i)``;
- ``spl`` — ``mean(S_i · l_i / max(p_i, l_i))`` (computed per episode by the env);
- ``ask_pct`` — Asks as a percentage of all actions;
- ``consecutive_pct``, ``vapid_pct``, ``insignificant_pct`` — of all Asks;
- ``nav_dlambda``, ``ask_dlambda`` — average decrease in uncertainty per navigation action and
  per Ask action (paper Table II);
- ``all_dlambda`` — average decrease over all actions (γ is 10 % of the Baseline's, §IV-A);
- ``episodes``, ``mean_length``.

Sums are returned alongside (``sums``) so records from several batches can be combined exactly
with ``combine``.
"""

from __future__ import annotations

import jax.numpy as jnp

SUM_KEYS = (
    "episodes",
    "success",
    "spl",
    "length",
    "asks",
    "consecutive_asks",
    "vapid_asks",
    "insignificant_asks",
    "nav_actions",
    "nav_dlambda",
    "ask_dlambda",
)


def sums(records: dict, mask) -> dict:
    """Masked sums of the episode records (any leading shape)."""
    m = jnp.asarray(mask, jnp.float32)
    out = {"episodes": jnp.sum(m)}
    for k in SUM_KEYS[1:]:
        out[k] = jnp.sum(jnp.asarray(records[k], jnp.float32) * m)
    return out


def combine(a: dict, b: dict) -> dict:
    return {k: a[k] + b[k] for k in SUM_KEYS}


def _ratio(n, d, scale=1.0):
    return jnp.where(d > 0, scale * n / jnp.maximum(d, 1e-12), jnp.nan)


def finalize(s: dict) -> dict:
    """Paper metrics from sums (NaN where undefined, e.g. ask kinds with no Asks)."""
    actions = s["length"]
    return {
        "episodes": s["episodes"],
        "sr": _ratio(s["success"], s["episodes"]),
        "spl": _ratio(s["spl"], s["episodes"]),
        "mean_length": _ratio(s["length"], s["episodes"]),
        "ask_pct": _ratio(s["asks"], actions, 100.0),
        "consecutive_pct": _ratio(s["consecutive_asks"], s["asks"], 100.0),
        "vapid_pct": _ratio(s["vapid_asks"], s["asks"], 100.0),
        "insignificant_pct": _ratio(s["insignificant_asks"], s["asks"], 100.0),
        "nav_dlambda": _ratio(s["nav_dlambda"], s["nav_actions"]),
        "ask_dlambda": _ratio(s["ask_dlambda"], s["asks"]),
        "all_dlambda": _ratio(s["nav_dlambda"] + s["ask_dlambda"], actions),
    }


def aggregate(records: dict, mask) -> dict:
    """``finalize(sums(records, mask))`` with the sums attached under ``"sums"``."""
    s = sums(records, mask)
    out = finalize(s)
    out["sums"] = s
    return out
