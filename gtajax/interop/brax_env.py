"""A Brax ``Env`` over the pure-JAX environment (optional: needs ``pip install gtajax[brax]``).

:class:`ObjectNavBraxEnv` implements ``brax.envs.base.Env`` (``reset(rng) -> State``,
``step(state, action) -> State``, ``observation_size``, ``action_size``, ``backend``) so the
environment runs under Brax's training wrappers::

    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper
    env = ObjectNavBraxEnv(feedback="segmentation", teacher=1.0, resolution=32)
    env = AutoResetWrapper(VmapWrapper(EpisodeWrapper(env, env.episode_length, 1), batch_size=64))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, actions)            # actions: [64, num_actions] or int [64]

The adapter never resets by itself: gtajax's own auto-reset (``ObjectNavEnv.step``) is bypassed
(:func:`gtajax.interop.gym.core_step_no_reset`).  As in every Brax env, ``done`` is 1.0 only when
the episode *terminates* (Stop); the step limit is ``EpisodeWrapper``'s job — wrap with
``EpisodeWrapper(env, env.episode_length, 1)`` (``episode_length`` is the config's ``max_steps``,
500 by default), which sets ``done`` and ``info["truncation"]`` at the limit so that PPO can
bootstrap truncated episodes.  (Were the adapter to set ``done`` at the limit itself,
``EpisodeWrapper`` would report that step as a termination, ``truncation = 1 − done = 0``.)
Unwrapped, ``info["truncation"]`` is 1.0 from the ``max_steps``-th step on and ``done`` stays 0.

**Auto-reset under Brax replays the first state.**  Brax's ``AutoResetWrapper`` resets a
finished environment by restoring the ``pipeline_state`` and ``obs`` it cached at ``reset``: every
episode of a sub-env restarts from the *same* first state — same kitchen, object placement,
target and teacher flag.  gtajax's own auto-reset, by contrast, draws a fresh episode (new
kitchen of the split, placement, target, teacher) each time.  For training on the split's
distribution use gtajax's own ``ObjectNavEnv.step_batch`` (or re-``reset`` the Brax env with new
keys periodically).  The per-env JAX key lives in ``state.info["rng"]`` (the wrapper does not
restore ``info``), so the noisy-feedback noise keeps varying across the replayed episodes.

Actions: ``action_size`` is the number of actions (6, or 7 with Ask).  ``step`` takes either an
integer action id (shape ``()`` or ``(1,)``), or a float vector of length ``action_size``.  The
float vector is how a discrete env meets Brax's trainers, whose policies are continuous (PPO's
tanh-squashed Gaussian in [−1, 1]^action_size): the mapping is explicit and fixed — **the action
taken is the argmax of the vector**, one score per action (ties: the lowest id; a one-hot or a
vector of logits name their action).  So ``brax.training.agents.ppo.train`` learns a score per
action; its log-probabilities are those of the continuous vector, not of the discrete action.

Brax's own trainer (tested: ``brax.training.agents.ppo.train`` for a couple of iterations, with
its ``EvalWrapper``)::

    from brax.training.agents.ppo import train as ppo
    env = ObjectNavBraxEnv(feedback="segmentation", teacher=1.0, resolution=16, max_steps=100)
    make_policy, params, metrics = ppo.train(env, num_timesteps=…, episode_length=env.episode_length,
                                             num_envs=…, batch_size=…, …)

Every brax release (0.9 … 0.14.2, the newest) calls ``jax.device_put_replicated``, which the JAX
this project needs (0.10) no longer has; importing this module puts it back
(:func:`patch_jax_for_brax`, a no-op on a JAX that has it).  ``step`` keeps every key of
``state.metrics`` and ``state.info`` that a wrapper added (as brax's envs do), so ``EvalWrapper``'s
scan sees the same pytree in and out.

Observations (``obs_mode``):

* ``"flat"`` (default): one float32 vector, ``observation_size`` long, the concatenation of
  (in order) ``rgb / 255`` (H·W·3), ``depth`` in metres (H·W), the feedback (``mask`` H·W, or
  ``feedback`` 1, or ``feedback_embedding`` 384; nothing for ``none``), ``one_hot(target, 7)``,
  ``target_embedding`` (384), ``teacher_present`` (1), ``one_hot(prev_action, num_actions + 1)``.
  ``obs_layout`` lists ``(name, shape)`` in that order.
* ``"dict"``: the observation dict of the gymnasium adapter (float32 / int32 arrays);
  ``observation_size`` is then a dict of shapes.

``pipeline_state`` is the core :class:`~gtajax.env.core.EnvState`.  ``metrics`` (summed over an
episode by ``EpisodeWrapper``): ``success``, ``spl``, ``asks``, ``invalid_action``.  ``info``:
``rng``, ``uncertainty`` (λ after the step), ``uncertainty_initial`` (λ₀), ``truncation``.

Nothing else in gtajax imports this module (brax stays an optional extra).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gtajax.interop.gym import core_env, core_step_no_reset, make_config
from gtajax.world import objects

_METRICS = ("success", "spl", "asks", "invalid_action")


def _device_put_replicated(x, devices):
    """``jax.device_put_replicated`` as it was before JAX removed it: every leaf stacked
    ``len(devices)`` times along a new leading axis, one slice on each device."""
    devices = list(devices)
    sharding = NamedSharding(Mesh(devices, ("d",)), PartitionSpec("d"))

    def one(v):
        v = jnp.asarray(v)
        shards = [jax.device_put(v[None], d) for d in devices]
        return jax.make_array_from_single_device_arrays((len(devices),) + v.shape, sharding, shards)

    return jax.tree.map(one, x)


def patch_jax_for_brax() -> bool:
    """Give JAX back ``jax.device_put_replicated`` (removed in the JAX this project needs; every
    brax release's ``ppo.train`` calls it) so that brax's own trainers run.  Returns whether
    anything was patched (nothing where JAX still has it).  Called by importing this module."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = _device_put_replicated
    return True


patch_jax_for_brax()


class ObjectNavBraxEnv(Env):
    """Brax adapter over :class:`gtajax.env.core.ObjectNavEnv`; see the module docstring."""

    def __init__(self, config=None, *, obs_mode: str = "flat", **kwargs):
        if obs_mode not in ("flat", "dict"):
            raise ValueError(f"unknown obs_mode {obs_mode!r}; allowed: flat, dict")
        self.config = config if config is not None else make_config(**kwargs)
        self.obs_mode = obs_mode
        self.core = core_env(self.config)
        self.params = self.core.default_params()

    # ------------------------------------------------------------------ sizes
    @property
    def episode_length(self) -> int:
        return self.config.max_steps

    @property
    def action_size(self) -> int:
        return self.config.num_actions

    @property
    def backend(self) -> str:
        return "gtajax"

    @functools.cached_property
    def _dict_shapes(self):
        obs = jax.eval_shape(lambda k: self._dict_obs(self.core.reset(k, self.params)[0]), jax.random.PRNGKey(0))
        return {k: tuple(v.shape) for k, v in obs.items()}

    @property
    def obs_layout(self) -> list[tuple[str, tuple[int, ...]]]:
        """``(name, shape)`` of the flat observation's pieces, in order."""
        n = self.config.resolution
        fb = self.config.feedback
        lay = [("rgb", (n, n, 3)), ("depth", (n, n))]
        if fb in ("segmentation", "noisy"):
            lay.append(("mask", (n, n)))
        elif fb == "binary":
            lay.append(("feedback", (1,)))
        elif fb == "language":
            lay.append(("feedback_embedding", (self._dict_shapes["feedback_embedding"][0],)))
        lay += [("target", (len(objects.CATEGORIES),)), ("target_embedding", self._dict_shapes["target_embedding"]),
                ("teacher_present", (1,)), ("prev_action", (self.config.num_actions + 1,))]
        return lay

    @property
    def observation_size(self):
        if self.obs_mode == "dict":
            return dict(self._dict_shapes)
        size = 0
        for _, shape in self.obs_layout:
            k = 1
            for d in shape:
                k *= d
            size += k
        return size

    # ------------------------------------------------------------------ observations
    def _dict_obs(self, obs):
        obs = self.core.with_embeddings(obs, self.params)
        obs.pop("pixels", None)
        return obs

    def _flat_obs(self, obs):
        parts = [obs["rgb"].astype(jnp.float32).reshape(-1) / 255.0, obs["depth"].reshape(-1)]
        for k in ("mask", "feedback", "feedback_embedding"):
            if k in obs:
                parts.append(jnp.asarray(obs[k], jnp.float32).reshape(-1))
        parts += [
            jax.nn.one_hot(obs["target"], len(objects.CATEGORIES), dtype=jnp.float32),
            obs["target_embedding"].astype(jnp.float32),
            jnp.asarray(obs["teacher_present"], jnp.float32).reshape(1),
            jax.nn.one_hot(obs["prev_action"], self.config.num_actions + 1, dtype=jnp.float32),
        ]
        return jnp.concatenate(parts)

    def _obs(self, core_obs):
        d = self._dict_obs(core_obs)
        return d if self.obs_mode == "dict" else self._flat_obs(d)

    # ------------------------------------------------------------------ dynamics
    def reset(self, rng: jax.Array) -> State:
        rng, sub = jax.random.split(rng)
        obs, es = self.core.reset(sub, self.params)
        z = jnp.float32(0.0)
        lam0 = es.lambda0
        return State(
            pipeline_state=es,
            obs=self._obs(obs),
            reward=z,
            done=z,
            metrics={k: z for k in _METRICS},
            info={"rng": rng, "uncertainty": lam0, "uncertainty_initial": lam0, "truncation": z},
        )

    def _action(self, action):
        a = jnp.asarray(action)
        if jnp.issubdtype(a.dtype, jnp.integer):
            return a.reshape(()).astype(jnp.int32)
        return jnp.argmax(a.reshape(-1)).astype(jnp.int32)

    def step(self, state: State, action: jax.Array) -> State:
        rng, sub = jax.random.split(state.info["rng"])
        obs, es, reward, _, info = core_step_no_reset(
            self.core, sub, state.pipeline_state, self._action(action), self.params)
        f = jnp.float32
        # every key a wrapper added (EvalWrapper's "reward", …) is kept, as brax's own envs do:
        # a scan over the step needs the same pytree in and out
        metrics = dict(state.metrics)
        metrics.update({
            "success": info["success"].astype(f),
            "spl": info["episode"]["spl"].astype(f),
            "asks": info["asked"].astype(f),
            "invalid_action": info["invalid_action"].astype(f),
        })
        new_info = dict(state.info)
        new_info.update(rng=rng, uncertainty=info["uncertainty"].astype(f),
                        uncertainty_initial=info["uncertainty_initial"].astype(f),
                        truncation=info["truncated"].astype(f))
        return state.replace(pipeline_state=es, obs=self._obs(obs), reward=jnp.asarray(reward, f),
                             done=info["terminated"].astype(f), metrics=metrics, info=new_info)
