"""GAE and the PPO loss, as pure functions (time-major ``[T, B]`` arrays).

Conventions: ``dones[t] = 1`` when the episode ended with the transition of step t (so the
value of step t+1 belongs to a new episode and is not bootstrapped); ``last_value [B]`` is
V(s_T), the value of the observation after the last step.

Loss (habitat-lab / the original GTA configs, where the paper is silent)::

    ratio   = exp(logp - old_logp)
    pg      = -mean(min(ratio * A, clip(ratio, 1-eps, 1+eps) * A))     A normalised
    v_clip  = old_v + clip(v - old_v, -eps_v, eps_v)
    vf      = 0.5 * mean(max((v - R)^2, (v_clip - R)^2))
    loss    = pg + vf_coef * vf - ent_coef * entropy
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from gtajax.learn import distributions as dist
from gtajax.learn.policy import PolicyConfig, apply_policy_seq

F32 = jnp.float32


def gae(rewards, values, dones, last_value, gamma: float = 0.99, lam: float = 0.95):
    """Generalised advantage estimation by a reverse ``lax.scan``.

    ``rewards, values, dones: [T, B]``, ``last_value: [B]``.
    Returns ``(advantages [T, B], returns [T, B])`` with ``returns = advantages + values``.
    """
    rewards = jnp.asarray(rewards, F32)
    values = jnp.asarray(values, F32)
    not_done = 1.0 - jnp.asarray(dones, F32)
    next_values = jnp.concatenate([values[1:], jnp.asarray(last_value, F32)[None]], axis=0)
    deltas = rewards + gamma * next_values * not_done - values

    def step(carry, inp):
        delta, nd = inp
        adv = delta + gamma * lam * nd * carry
        return adv, adv

    _, adv = jax.lax.scan(step, jnp.zeros_like(values[0]), (deltas, not_done), reverse=True)
    return adv, adv + values


@dataclasses.dataclass(frozen=True)
class PPOLossConfig:
    clip_eps: float = 0.1
    """Clip of the probability ratio (paper/original: 0.1)."""
    value_clip_eps: float | None = 0.1
    """Clip of the value change; ``None`` = unclipped value loss."""
    vf_coef: float = 0.5
    """Value-loss coefficient (the value loss already carries a factor 0.5)."""
    ent_coef: float = 0.01
    """Entropy-bonus coefficient."""
    normalize_advantages: bool = True
    """Normalise advantages to mean 0, std 1 over the (mini)batch."""


def ppo_loss_from_outputs(logits, values, batch, cfg: PPOLossConfig = PPOLossConfig()):
    """The PPO loss given the network's ``logits [..., A]`` and ``values [...]``.

    ``batch`` holds ``actions``, ``old_log_probs``, ``old_values``, ``advantages``,
    ``returns`` (all shaped like ``values``) and optionally ``action_mask [..., A]`` (bool)
    and ``valid [...]`` (float weights, e.g. 0 for padding; default all 1).
    Returns ``(loss, aux)``; ``aux`` has policy_loss, value_loss, entropy, approx_kl,
    clip_frac.
    """
    mask = batch.get("action_mask")
    w = batch.get("valid")
    w = jnp.ones_like(values) if w is None else jnp.asarray(w, F32)
    wsum = jnp.maximum(jnp.sum(w), 1.0)

    def mean(x):
        return jnp.sum(x * w) / wsum

    logp = dist.log_prob(logits, batch["actions"], mask)
    ent = dist.entropy(logits, mask)
    adv = jnp.asarray(batch["advantages"], F32)
    if cfg.normalize_advantages:
        mu = mean(adv)
        std = jnp.sqrt(mean(jnp.square(adv - mu)))
        adv = (adv - mu) / (std + 1e-8)
    logratio = logp - batch["old_log_probs"]
    ratio = jnp.exp(logratio)
    pg1 = ratio * adv
    pg2 = jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * adv
    policy_loss = -mean(jnp.minimum(pg1, pg2))

    ret = batch["returns"]
    v_err = jnp.square(values - ret)
    if cfg.value_clip_eps is not None:
        old_v = batch["old_values"]
        v_clipped = old_v + jnp.clip(values - old_v, -cfg.value_clip_eps, cfg.value_clip_eps)
        v_err = jnp.maximum(v_err, jnp.square(v_clipped - ret))
    value_loss = 0.5 * mean(v_err)
    entropy = mean(ent)
    loss = policy_loss + cfg.vf_coef * value_loss - cfg.ent_coef * entropy
    aux = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "approx_kl": jax.lax.stop_gradient(mean((ratio - 1.0) - logratio)),
        "clip_frac": jax.lax.stop_gradient(
            mean((jnp.abs(ratio - 1.0) > cfg.clip_eps).astype(F32))),
    }
    return loss, aux


def make_ppo_loss(policy_cfg: PolicyConfig, cfg: PPOLossConfig = PPOLossConfig()):
    """``loss_fn(params, batch) -> (loss, aux)`` for sequence minibatches.

    ``batch``: ``obs`` (dict of ``[T, B, ...]``), ``resets [T, B]``, ``hidden0 [B, H]`` (the
    GRU state the rollout had before step 0 of each sequence), and the arrays of
    :func:`ppo_loss_from_outputs` shaped ``[T, B]``. Use with
    ``jax.value_and_grad(loss_fn, has_aux=True)``.
    """

    def loss_fn(params, batch):
        logits, values, _ = apply_policy_seq(params, policy_cfg, batch["obs"], batch["hidden0"],
                                             batch["resets"])
        return ppo_loss_from_outputs(logits, values, batch, cfg)

    return loss_fn
