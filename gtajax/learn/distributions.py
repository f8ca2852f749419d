"""Categorical distribution over logits, with optional masking of invalid actions.

All functions work on the last axis and broadcast over leading axes. A mask is boolean,
``True`` = the action is allowed; masked logits are set to ``MASKED_LOGIT`` (a large finite
negative number, so softmax gives them probability exactly 0 in float32 without producing
NaN in the entropy or in gradients).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

MASKED_LOGIT = -1e9


def apply_mask(logits, mask=None):
    """Set the logits of disallowed actions (``mask == False``) to ``MASKED_LOGIT``."""
    if mask is None:
        return logits
    return jnp.where(jnp.asarray(mask, bool), logits, jnp.asarray(MASKED_LOGIT, logits.dtype))


def log_probs_all(logits, mask=None):
    """Normalised log-probabilities of every action: ``log_softmax`` of the masked logits."""
    return jax.nn.log_softmax(apply_mask(logits, mask), axis=-1)


def sample(key, logits, mask=None):
    """Draw actions (int32, shape ``logits.shape[:-1]``)."""
    return jax.random.categorical(key, apply_mask(logits, mask), axis=-1).astype(jnp.int32)


def mode(logits, mask=None):
    """The most probable action (greedy)."""
    return jnp.argmax(apply_mask(logits, mask), axis=-1).astype(jnp.int32)


def log_prob(logits, actions, mask=None):
    """``log p(actions)``; ``actions`` int, shape ``logits.shape[:-1]``."""
    lp = log_probs_all(logits, mask)
    return jnp.take_along_axis(lp, actions[..., None].astype(jnp.int32), axis=-1)[..., 0]


def entropy(logits, mask=None):
    """``-sum p log p``; masked actions contribute exactly 0."""
    lp = log_probs_all(logits, mask)
    p = jnp.exp(lp)
    return -jnp.sum(jnp.where(p > 0, p * lp, 0.0), axis=-1)


def probs(logits, mask=None):
    return jax.nn.softmax(apply_mask(logits, mask), axis=-1)
