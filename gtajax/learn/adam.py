"""Adam with bias correction, a linear learning-rate schedule and global-norm clipping.

Plain JAX over arbitrary parameter pytrees. The update matches ``torch.optim.Adam``::

    m_t = b1 m + (1 - b1) g          v_t = b2 v + (1 - b2) g^2
    p  -= lr * (m_t / (1 - b1^t)) / (sqrt(v_t / (1 - b2^t)) + eps)

``eps`` defaults to 1e-5, the value PPO implementations use (CleanRL, habitat-lab).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

F32 = jnp.float32


def adam_init(params):
    """``{"mu", "nu": zeros like params, "count": int32 0}``."""
    zeros = jax.tree_util.tree_map(lambda p: jnp.zeros_like(p, F32), params)
    return {"mu": zeros, "nu": jax.tree_util.tree_map(jnp.copy, zeros),
            "count": jnp.zeros((), jnp.int32)}


def adam_update(grads, state, params, lr, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-5):
    """One Adam step. ``lr`` may be a traced scalar (from a schedule).

    Returns ``(new_params, new_state)``.
    """
    count = state["count"] + 1
    t = count.astype(F32)
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1.0 - b1) * g, state["mu"], grads)
    nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1.0 - b2) * jnp.square(g), state["nu"], grads)
    bc1 = 1.0 - jnp.power(jnp.asarray(b1, F32), t)
    bc2 = 1.0 - jnp.power(jnp.asarray(b2, F32), t)
    lr = jnp.asarray(lr, F32)

    def upd(p, m, v):
        return p - lr * (m / bc1) / (jnp.sqrt(v / bc2) + eps)

    new_params = jax.tree_util.tree_map(upd, params, mu, nu)
    return new_params, {"mu": mu, "nu": nu, "count": count}


def linear_schedule(init_lr: float, total_updates: int, end_lr: float = 0.0):
    """``lr(k) = init_lr + (end_lr - init_lr) * min(k / total_updates, 1)``.

    ``k`` is the number of optimiser updates already taken (Adam's ``count`` before the
    step), so ``lr(0) = init_lr`` and the rate reaches ``end_lr`` after ``total_updates``.
    """
    if total_updates <= 0:
        raise ValueError(f"linear_schedule: total_updates must be positive, got {total_updates}")

    def schedule(k):
        frac = jnp.minimum(jnp.asarray(k, F32) / float(total_updates), 1.0)
        return jnp.asarray(init_lr, F32) + (end_lr - init_lr) * frac

    return schedule


def global_norm(tree):
    """sqrt of the sum of squares of every leaf."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(F32))) for x in leaves))


def clip_by_global_norm(grads, max_norm: float = 0.5):
    """Scale ``grads`` so their global norm is at most ``max_norm`` (torch's
    ``clip_grad_norm_`` semantics). Returns ``(clipped, norm_before)``."""
    norm = global_norm(grads)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
    return jax.tree_util.tree_map(lambda g: g * scale, grads), norm
