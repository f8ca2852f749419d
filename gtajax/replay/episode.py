"""One episode of one environment as host records (``StepRecord``), stepped as a batch of one
without auto-reset, so that the step that ends an episode returns its own terminal view and Φ
(``ObjectNavEnv.step_batch_either(…, False)``).  Episode ``i`` of a replay with ``seed`` uses
the key ``episode_key(seed, i)`` (a fresh start each), so a replay is reproducible."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.env import language
from gtajax.render.frame import render
from gtajax.replay.policies import PolicyInput

_NOOP = -1  # an action outside [0, num_actions): a no-op step inside jit (gtajax.env.core)


@dataclass
class StepRecord:
    t: int  # 0 = reset observation; t = after the t-th action
    action: int | None
    rgb: np.ndarray  # uint8 [H, W, 3]
    depth: np.ndarray  # float32 [H, W]
    classes: np.ndarray  # uint8 [H, W]
    feedback: Any  # mask [H, W] uint8 | float (binary) | str (language) | None
    phi: np.ndarray  # float32 [|P_s|]
    lam: float
    cell: int
    yaw: int
    pitch: int
    moved: bool
    info: dict | None  # host info of the step (None at t = 0)
    episode: dict | None  # the episode's metrics, on the final record only
    state: Any  # host EnvState (at t = 0 and while not done: the env's; None on the final record)


def episode_key(seed: int, episode: int):
    """The jax key of episode ``episode`` of a replay with ``seed`` (reset, then per-step keys)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), episode)


def _host(tree, i=0):
    return jax.tree.map(lambda x: np.asarray(x)[i], jax.device_get(tree))


def start_episode(env, params, key):
    """(obs, state, classes) of a fresh episode, batch of one, through the env's own auto-reset.

    A blank state one step short of ``max_steps`` is stepped with a no-op action: the step
    truncates it and returns the fresh episode (drawn by ``_fresh`` as ``reset`` would) with its
    frame's classes in ``info`` — so a replay compiles only ``step_batch_either`` (its steps keep
    their terminal view with the same compile), not ``reset_batch``
    and a separate classes render (10–20 s saved on 2 cores).  With ``max_steps == 1`` it falls
    back to ``reset_batch`` and ``gtajax.render.frame.render``.
    """
    if env.config.max_steps < 2:
        obs, state = env.reset_batch(key[None], params)
        h = _host(state)
        f = render(env.scenes[0], int(h.cell), int(h.yaw), int(h.pitch), h.placement)
        return obs, state, f.classes.astype(np.uint8)
    shapes = jax.eval_shape(env.reset, key, params)[1]
    blank = jax.tree.map(lambda x: np.zeros((1, *x.shape), x.dtype), shapes)
    blank = blank._replace(t=np.full((1,), env.config.max_steps - 1, np.int32))
    obs, state, _, done, info = env.step_batch_either(key[None], blank, jnp.full((1,), _NOOP, jnp.int32), params,
                                                      True)
    assert bool(np.asarray(done)[0])
    return obs, state, np.asarray(info["classes"][0], np.uint8)


def feedback_of(env, obs) -> Any:
    """The feedback a host observation carries: the mask (uint8, 1 = target), the binary value, the
    sentence, or None (``feedback=none``)."""
    cfg = env.config
    if "mask" in obs:
        return (np.asarray(obs["mask"]) > 0.5).astype(np.uint8)
    if "feedback" in obs:
        return float(obs["feedback"])
    if "feedback_index" in obs:
        return language.load_language_table().sentences[int(obs["feedback_index"])]
    assert cfg.feedback == "none", cfg.feedback
    return None


def run_episode(env, params, policy, key, rng: np.random.Generator) -> Iterator[StepRecord]:
    """Yield the records of one episode (env has ONE kitchen; stepped as a batch of one)."""
    scene = env.scenes[0]
    n = len(scene.slots)
    k_reset, k_steps = jax.random.split(key)
    obs, state, classes0 = start_episode(env, params, k_reset)
    h_obs, h_state = _host(obs), _host(state)
    policy.begin(h_state)
    rec = StepRecord(0, None, h_obs["rgb"], h_obs["depth"], classes0, feedback_of(env, h_obs),
                     h_state.phi[:n].astype(np.float32), float(h_state.lambda0), int(h_state.cell), int(h_state.yaw),
                     int(h_state.pitch), False, None, None, h_state)
    yield rec
    t = 0
    while True:
        k_t = jax.random.fold_in(k_steps, t)
        k_act, k_env = jax.random.split(k_t)
        obs_batch = env.with_embeddings(obs, params) if getattr(policy, "wants_obs_batch", False) else None
        a = policy.act(PolicyInput(t, rng, k_act, h_obs, obs_batch, h_state))
        # no auto-reset: a finished episode's observation is its terminal view, from the env itself
        obs, state, _, done, info = env.step_batch_either(k_env[None], state, jnp.asarray([a], jnp.int32), params,
                                                          False)
        t += 1
        h_obs, h_state, h_info = _host(obs), _host(state), _host(info)
        h_info["action"] = a
        ended = bool(np.asarray(done)[0])
        yield StepRecord(t, a, h_obs["rgb"], h_obs["depth"], np.asarray(h_info["classes"], np.uint8),
                         feedback_of(env, h_obs), h_state.phi[:n].astype(np.float32), float(h_info["lambda_after"]),
                         int(h_state.cell), int(h_state.yaw), int(h_state.pitch), bool(h_info["moved"]), h_info,
                         h_info["episode"] if ended else None, None if ended else h_state)
        if ended:
            return
