"""PPO: GAE, the loss, and the whole update (rollout, then the epochs of minibatch steps), as pure
functions (time-major ``[T, B]`` arrays). learn/trainer.py shards it over the devices.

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
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from gtajax import metrics as metrics_lib
from gtajax.learn import distributions as dist
from gtajax.learn.adam import adam_update, clip_by_global_norm
from gtajax.learn.agent import act, compact_obs, policy_obs
from gtajax.learn.policy import PolicyConfig, apply_policy, apply_policy_seq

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


# ============================================================================ the update
# PPO top to bottom, PureJaxRL style: ``update`` = ``rollout`` (the policy acts in the env for
# ``num_steps``, auto-resetting inside jit) + ``learn`` (GAE, then ``update_epochs`` epochs of
# minibatch gradient steps). These run on one device's share of the envs inside ``jax.shard_map``
# over the mesh axis :data:`AXIS` (learn/trainer.py is that thin wrapper): the metric sums are
# ``psum``-ed and the gradients and advantage statistics ``pmean``-ed over it; with one device
# the collectives are the identity.
AXIS = "batch"


class TrainState(NamedTuple):
    params: Any
    opt: Any
    key: jax.Array  # uint32 [2], replicated
    env_state: Any  # EnvState, leaves [B, ...]
    obs: dict  # compact obs (learn/agent.py), leaves [B, ...]
    hidden: jax.Array  # [B, H] GRU state after the last step
    reset: jax.Array  # float32 [B]: 1 where the next step starts an episode


@dataclasses.dataclass(frozen=True)
class PPOSetup:
    """What the update's functions close over: the env, the shapes and every hyperparameter."""

    env: Any  # gtajax.env.core.ObjectNavEnv
    policy: PolicyConfig
    loss: PPOLossConfig
    schedule: Callable  # Adam step count -> learning rate
    num_envs: int  # B, the global batch
    local_envs: int  # this device's share of B
    num_steps: int  # T, the rollout length and BPTT length
    num_minibatches: int  # M, per epoch (each local_envs / M whole sequences)
    update_epochs: int
    gamma: float
    gae_lambda: float
    norm_adv: bool
    max_grad_norm: float
    adam_eps: float
    stop_aux_coef: float

    @property
    def feedback(self) -> str:
        return self.env.config.feedback


def zero_sums() -> dict:
    """The rollout's metric accumulators (gtajax.metrics.SUM_KEYS and λ's)."""
    z = {k: jnp.zeros((), F32) for k in metrics_lib.SUM_KEYS}
    z.update(lambda0=jnp.zeros((), F32), lambda_final=jnp.zeros((), F32),
             lambda_final_frac=jnp.zeros((), F32), teacher_episodes=jnp.zeros((), F32),
             teacher_success=jnp.zeros((), F32))
    return z


def _local_rows(s: PPOSetup, x):
    """This device's rows of a global-batch array (keys and noise are drawn for the global batch,
    so the rollout does not depend on the device count)."""
    d = jax.lax.axis_index(AXIS)
    return jax.lax.dynamic_slice_in_dim(x, d * s.local_envs, s.local_envs, axis=0)


def rollout(s: PPOSetup, state: TrainState, eparams, key):
    """``num_steps`` steps of the policy in the env: ``(state, traj [T, B_local, ...], metric sums)``."""
    params, pcfg, B = state.params, s.policy, s.num_envs
    A = pcfg.num_actions

    def step(carry, k):
        env_state, cobs, hidden, reset, acc = carry
        k_act, k_env = jax.random.split(k)
        gumbel = _local_rows(s, jax.random.gumbel(k_act, (B, A), F32))
        action, logits, value, hidden_new, feats = act(params, pcfg, cobs, eparams.embeddings, hidden, reset, gumbel)
        logp = dist.log_prob(logits, action)
        keys = _local_rows(s, jax.random.split(k_env, B))
        obs2, env_state2, reward, done, info = jax.vmap(s.env.step, in_axes=(0, 0, 0, None))(
            keys, env_state, action, eparams)
        ep = info["episode"]
        sums = metrics_lib.sums(ep, done)
        dm = done.astype(F32)
        sums.update(lambda0=jnp.sum(ep["lambda0"] * dm), lambda_final=jnp.sum(ep["lambda_final"] * dm),
                    lambda_final_frac=jnp.sum(dm * ep["lambda_final"] / jnp.maximum(ep["lambda0"], 1e-6)),
                    teacher_episodes=jnp.sum(dm * ep["teacher"].astype(F32)),
                    teacher_success=jnp.sum(dm * ep["teacher"].astype(F32) * ep["success"].astype(F32)))
        acc = jax.tree.map(jnp.add, acc, sums)
        # the frozen features kept for the update: its epochs then never rerun the encoder
        tr = {"obs": dict(cobs, percept=feats), "reset": reset, "action": action, "logp": logp,
              "value": value, "reward": reward.astype(F32), "done": done, "uncertainty": info["uncertainty"]}
        if pcfg.stop_head:
            tr["stop_ok"] = info["stop_would_succeed"]
        return (env_state2, compact_obs(obs2, s.feedback), hidden_new, dm, acc), tr

    carry0 = (state.env_state, state.obs, state.hidden, state.reset, zero_sums())
    (env_state, cobs, hidden, reset, acc), traj = jax.lax.scan(step, carry0, jax.random.split(key, s.num_steps))
    _, last_value, _ = apply_policy(params, pcfg, policy_obs(cobs, eparams.embeddings, pcfg), hidden, reset)
    traj["last_value"] = last_value
    traj["hidden0"] = state.hidden
    acc = jax.lax.psum(acc, AXIS)
    acc["lambda_step_sum"] = jax.lax.psum(jnp.sum(traj["uncertainty"]), AXIS)
    acc["reward_sum"] = jax.lax.psum(jnp.sum(traj["reward"]), AXIS)
    new_state = state._replace(env_state=env_state, obs=cobs, hidden=hidden, reset=reset)
    return new_state, traj, acc


def loss(s: PPOSetup, params, mb, eparams):
    """The PPO loss of one minibatch of whole sequences, plus the Stop head's supervised loss
    (binary cross-entropy on the env's "Stop would succeed now") where the policy has one."""
    pcfg = s.policy
    obs = policy_obs(mb["obs"], eparams.embeddings, pcfg)
    if not pcfg.stop_head:
        logits, values, _ = apply_policy_seq(params, pcfg, obs, mb["hidden0"], mb["reset"])
        return ppo_loss_from_outputs(logits, values, mb, s.loss)
    logits, values, _, stop_logit = apply_policy_seq(params, pcfg, obs, mb["hidden0"], mb["reset"], with_stop=True)
    total, aux = ppo_loss_from_outputs(logits, values, mb, s.loss)
    bce = stop_head_loss(stop_logit, mb["stop_ok"])
    return total + s.stop_aux_coef * bce, dict(aux, stop_aux_loss=bce)


def stop_head_loss(stop_logit, stop_ok):
    """The Stop head's binary cross-entropy on the env's "Stop would succeed now"."""
    y = stop_ok.astype(F32)
    return -jnp.mean(y * jax.nn.log_sigmoid(stop_logit) + (1 - y) * jax.nn.log_sigmoid(-stop_logit))


def learn(s: PPOSetup, state: TrainState, traj, eparams, key):
    """GAE, then ``update_epochs`` epochs over ``num_minibatches`` minibatches of whole env
    sequences (BPTT from the rollout's initial GRU state): ``(state, mean metrics)``."""
    adv, ret = gae(traj["reward"], traj["value"], traj["done"], traj["last_value"], s.gamma, s.gae_lambda)
    data = {"obs": traj["obs"], "reset": traj["reset"], "actions": traj["action"],
            "old_log_probs": traj["logp"], "old_values": traj["value"], "advantages": adv, "returns": ret}
    if s.policy.stop_head:
        data["stop_ok"] = traj["stop_ok"]
    h0 = traj["hidden0"]
    grad_fn = jax.value_and_grad(lambda p, mb: loss(s, p, mb, eparams), has_aux=True)
    M = s.num_minibatches

    def minibatch(carry, mb):
        params, opt = carry
        a = mb["advantages"]
        if s.norm_adv:  # statistics of the global minibatch
            mu = jax.lax.pmean(jnp.mean(a), AXIS)
            var = jax.lax.pmean(jnp.mean(jnp.square(a - mu)), AXIS)
            mb = dict(mb, advantages=(a - mu) / (jnp.sqrt(var) + 1e-8))
        (total, aux), grads = grad_fn(params, mb)
        grads = jax.lax.pmean(grads, AXIS)
        grads, gnorm = clip_by_global_norm(grads, s.max_grad_norm)
        lr = s.schedule(opt["count"])
        params, opt = adam_update(grads, opt, params, lr, eps=s.adam_eps)
        return (params, opt), dict(aux, loss=total, grad_norm=gnorm, lr=lr)

    def epoch(carry, k):
        # Shuffle whole env sequences once per epoch into [M, T, mbs, ...] and scan over the
        # minibatches: a per-minibatch jnp.take gets fused into every consumer; one bulk gather
        # per epoch is a plain copy (docs/choices.md, "Measured reasons").
        if M == 1:
            return minibatch(carry, dict(data, hidden0=h0))
        sel = jax.random.permutation(k, s.local_envs).reshape(M, s.local_envs // M)
        mbs_data = jax.tree.map(lambda x: jnp.moveaxis(jnp.take(x, sel, axis=1), 1, 0), data)
        mbs_data["hidden0"] = jnp.take(h0, sel, axis=0)
        return jax.lax.scan(minibatch, carry, mbs_data)

    (params, opt), aux = jax.lax.scan(epoch, (state.params, state.opt), jax.random.split(key, s.update_epochs))
    aux = jax.tree.map(lambda x: jax.lax.pmean(jnp.mean(x), AXIS), aux)
    aux["value_mean"] = jax.lax.pmean(jnp.mean(traj["value"]), AXIS)
    return state._replace(params=params, opt=opt), aux


def _split_key(state: TrainState):
    k_next, k_roll, k_learn = jax.random.split(state.key, 3)
    return state._replace(key=k_next), k_roll, k_learn


def update(s: PPOSetup, state: TrainState, eparams):
    """One PPO update: rollout, then learn. ``(state, metrics)``."""
    state, k_roll, k_learn = _split_key(state)
    state, traj, acc = rollout(s, state, eparams, k_roll)
    state, aux = learn(s, state, traj, eparams, k_learn)
    return state, dict(aux, **acc)


def rollout_only(s: PPOSetup, state: TrainState, eparams):
    """The update's rollout alone (tests, benchmarks): its trajectory carries the learn key."""
    state, k_roll, k_learn = _split_key(state)
    state, traj, acc = rollout(s, state, eparams, k_roll)
    traj["learn_key"] = k_learn
    return state, traj, acc


def learn_only(s: PPOSetup, state: TrainState, traj, eparams):
    """The update's learning from a :func:`rollout_only` trajectory."""
    traj = dict(traj)
    k_learn = traj.pop("learn_key")
    return learn(s, state, traj, eparams, k_learn)
