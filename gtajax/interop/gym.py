"""Gymnasium adapters over the pure-JAX environment (``gtajax.env.core``).

* :class:`ObjectNavGymEnv` — one environment, ``gymnasium.Env`` semantics: **no auto-reset**;
  the 500-step limit (``max_steps``) ends an episode with ``truncated=True``, Stop with
  ``terminated=True``; after either, call ``reset()``.
* :class:`ObjectNavVectorEnv` — ``num_envs`` environments stepped by one jitted, vmapped call,
  ``autoreset_mode = AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``): the observation
  returned for a finished sub-env is its next episode's first observation; the finished step's
  observation and info are in ``info["final_obs"]`` (an object array, ``None`` where the sub-env
  did not finish) and ``info["final_info"]`` (a dict of arrays), with the masks
  ``info["_final_obs"]`` / ``info["_final_info"]`` — exactly what ``gymnasium.vector.SyncVectorEnv``
  gives in that mode, including that the top-level info of a finished sub-env is its *reset* info.
* :func:`~gtajax.interop.registration.register_envs` registers ``"gtajax/ObjectNav-v0"``
  (idempotent; ``import gtajax`` calls it), so ``gymnasium.make("gtajax/ObjectNav-v0",
  feedback="segmentation", teacher=1.0, resolution=32)`` and
  ``gymnasium.make_vec("gtajax/ObjectNav-v0", num_envs=8)`` work.

Keyword arguments (both classes): ``split``, ``feedback`` (none | segmentation | binary | noisy |
language), ``teacher`` (η), ``resolution``, ``scenes``, ``max_steps``, ``kitchens`` and any other
:class:`~gtajax.env.core.EnvConfig` field; bad values raise ``EnvConfig``'s ``ValueError``
unchanged.  Environments with the same configuration share one core env (kitchen bank and
compiled functions), so making a second one is cheap.

Observation (``spaces.Dict``; H = W = ``resolution``)::

    rgb                 Box(0, 255, (H, W, 3), uint8)
    depth               Box(0, DEPTH_MAX, (H, W), float32)   metres; DEPTH_MAX = 32.768 bounds the
                                                             packed depth's range (≤ 32.767 m)
    target              Discrete(7)                          target category id
    target_embedding    Box(-1, 1, (384,), float32)          "The target object is <name>."
    teacher_present     MultiBinary(1)                       int8 [1]
    prev_action         Discrete(num_actions + 1)            num_actions means "none" (episode start)
    mask                Box(0, 1, (H, W), float32)           segmentation / noisy only
    feedback            Box(-1, 1, (1,), float32)            binary only (1 / 0 after an answered
                                                             Ask, −1 otherwise)
    feedback_embedding  Box(-1, 1, (384,), float32)          language only
    feedback_index      Discrete(NUM_SENTENCES)              language only (row of the table)

Actions: ``Discrete(6)`` (feedback ``none``) or ``Discrete(7)`` (with Ask), numbered as docs/design.md
§1.  An action outside the space raises ``ValueError``.

Info: every key of the core step's info as a numpy scalar (``uncertainty`` is λ after the step,
``uncertainty_initial`` λ₀, ``success``, ``terminated``, ``truncated``, …) plus ``spl`` (0 unless
the step ended the episode with a success); at the end of an episode also ``episode_metrics`` (the
core's episode record, numpy scalars: success, SPL, length, asks, λ₀, …).  ``episode`` and
``_episode`` are left free for gymnasium's own ``RecordEpisodeStatistics`` (CleanRL's default
wrapper: ``info["episode"]["r"/"l"/"t"]``), and the vector env's top-level info holds neither.

Vector modes.  ``gymnasium.make_vec(ENV_ID, num_envs=n)`` (the default ``vector_entry_point``)
gives :class:`ObjectNavVectorEnv`, **SAME_STEP** auto-reset: the step that ends a sub-env's episode
already returns its next episode's first observation (the terminal one in ``info["final_obs"]``).
``vectorization_mode="sync"`` gives gymnasium's ``SyncVectorEnv`` over :class:`ObjectNavGymEnv`,
whose default is **NEXT_STEP**: the ending step returns the terminal observation, and the *next*
``step`` resets that sub-env, ignores its action and returns reward 0 with
``terminated = truncated = False``.  So the same actions give different streams in the two modes
(a NEXT_STEP run spends one extra call per episode); ``SyncVectorEnv(…,
autoreset_mode=AutoresetMode.SAME_STEP)`` matches the default exactly.  gymnasium's vector
wrappers read the mode from ``metadata["autoreset_mode"]``, so ``RecordEpisodeStatistics`` counts
episodes right in both.  ``reset`` returns ``uncertainty``, ``uncertainty_initial``,
``target_visible``, ``cell``, ``yaw``, ``pitch``.

Randomness.  Each (sub-)environment owns a JAX key.  ``reset(seed=s)`` sets it to
``jax.random.PRNGKey(s)``; every ``reset`` and ``step`` then splits it (``key, sub = split(key)``)
and passes ``sub`` to the core.  ``reset()`` without a seed continues the stream (the first
unseeded reset draws the key from ``np_random``).  The vector env does the same per sub-env:
``reset(seed=s)`` gives sub-env ``i`` the seed ``s + i`` (gymnasium's convention), and its
auto-reset is a seedless reset of that sub-env.  Hence ``ObjectNavVectorEnv(n).reset(seed=s)`` and
``SyncVectorEnv([ObjectNavGymEnv] * n, autoreset_mode=SAME_STEP).reset(seed=s)`` produce the same
observations, rewards and infos for the same actions, across episode boundaries (tests hold them
to that).

``import gtajax`` does not import this module (it imports JAX and the core env): the
registration lives in :mod:`gtajax.interop.registration`, whose entry points name the classes
here, so gymnasium imports this module only when an environment is made.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from gtajax import uncertainty as unc
from gtajax.env import language
from gtajax.env.core import ACTION_NAMES, EnvConfig, ObjectNavEnv
from gtajax.world import objects

DEPTH_MAX = 32.768  # > packed.DEPTH_MAX_UNITS / DEPTH_SCALE = 32.767 m
EPISODE_KEY = "episode_metrics"  # the core's episode record; "episode" is left to gymnasium's wrappers
RESET_INFO_KEYS = ("uncertainty", "uncertainty_initial", "target_visible", "cell", "yaw", "pitch")


# ------------------------------------------------------------------------------------ core access
def make_config(split="both_seen", feedback="segmentation", teacher=1.0, resolution=32, **kwargs):
    """An :class:`EnvConfig` from gymnasium-style keyword arguments (lists become tuples)."""
    for name in ("kitchens", "categories"):
        if name in kwargs and isinstance(kwargs[name], (list, str)):
            v = kwargs[name]
            kwargs[name] = (v,) if isinstance(v, str) else tuple(v)
    return EnvConfig(split=split, feedback=feedback, teacher=teacher, resolution=resolution, **kwargs)


@functools.lru_cache(maxsize=None)
def core_env(config):
    """The core env of a configuration, shared by every adapter made with it (bank built once)."""
    env = ObjectNavEnv(config)
    env.default_params()
    return env


def core_step_no_reset(env, key, state, action, params):
    """``env.step`` without its auto-reset: on the step that ends an episode the returned state
    and observation are the *terminal* ones (the old episode's last view), not a fresh episode's."""
    return env.step(key, state, action, params, autoreset=False)


def _reset_info(env, state, params):
    b = params.bank
    return {
        "uncertainty": unc.uncertainty(state.phi, b.slot_mask[state.kitchen]),
        "uncertainty_initial": state.lambda0,
        "target_visible": state.target_visible,
        "cell": state.cell,
        "yaw": state.yaw,
        "pitch": state.pitch,
    }


def _reset_fn(env, key, params):
    """(key, obs, state, info) of a fresh episode; ``key`` is the env's advanced key."""
    key, sub = jax.random.split(key)
    obs, state = env.reset(sub, params)
    obs = env.with_embeddings(obs, params)
    obs.pop("pixels", None)
    return key, obs, state, _reset_info(env, state, params)


def _step_fn(env, key, state, action, params):
    """(key, obs, state, reward, done, info) of one step without auto-reset."""
    key, sub = jax.random.split(key)
    obs, state, reward, done, info = core_step_no_reset(env, sub, state, action, params)
    obs = env.with_embeddings(obs, params)
    obs.pop("pixels", None)
    info = dict(info)
    info["spl"] = info["episode"]["spl"]
    return key, obs, state, reward, done, info


@functools.lru_cache(maxsize=None)
def _compiled(config):
    """Jitted single and batched reset/step functions of a configuration (shared)."""
    env = core_env(config)

    def vreset_where(keys, obs, states, done, params):
        """Reset the sub-envs where ``done`` (a real branch: no render unless one finished)."""
        batched = jax.vmap(functools.partial(_reset_fn, env), in_axes=(0, None))
        shapes = jax.eval_shape(batched, keys, params)

        def do(_):
            k2, robs, rstates, rinfo = batched(keys, params)

            def sel(r, o):
                return jax.numpy.where(done.reshape(done.shape + (1,) * (r.ndim - 1)), r, o)

            return (jax.numpy.where(done[:, None], k2, keys), jax.tree.map(sel, robs, obs),
                    jax.tree.map(sel, rstates, states), rinfo)

        def skip(_):
            zeros = jax.tree.map(lambda s: jax.numpy.zeros(s.shape, s.dtype), shapes[3])
            return keys, obs, states, zeros

        return jax.lax.cond(jax.numpy.any(done), do, skip, None)

    def vstep(keys, states, actions, params):
        keys, obs, states, reward, done, info = jax.vmap(
            functools.partial(_step_fn, env), in_axes=(0, 0, 0, None))(keys, states, actions, params)
        keys, robs, rstates, rinfo = vreset_where(keys, obs, states, done, params)
        return keys, obs, robs, rstates, reward, done, info, rinfo

    return {
        "reset": jax.jit(functools.partial(_reset_fn, env)),
        "step": jax.jit(functools.partial(_step_fn, env)),
        "vreset": jax.jit(jax.vmap(functools.partial(_reset_fn, env), in_axes=(0, None))),
        "vstep": jax.jit(vstep),
    }


# ------------------------------------------------------------------------------------ spaces
def observation_space(config) -> spaces.Dict:
    """The single-env observation space of a configuration (see the module docstring)."""
    n = config.resolution
    d = {
        "rgb": spaces.Box(0, 255, (n, n, 3), np.uint8),
        "depth": spaces.Box(np.float32(0.0), np.float32(DEPTH_MAX), (n, n), np.float32),
        "target": spaces.Discrete(len(objects.CATEGORIES)),
        "target_embedding": spaces.Box(np.float32(-1.0), np.float32(1.0), (language.EMBED_DIM,), np.float32),
        "teacher_present": spaces.MultiBinary(1),
        "prev_action": spaces.Discrete(config.num_actions + 1),
    }
    if config.feedback in ("segmentation", "noisy"):
        d["mask"] = spaces.Box(np.float32(0.0), np.float32(1.0), (n, n), np.float32)
    elif config.feedback == "binary":
        d["feedback"] = spaces.Box(np.float32(-1.0), np.float32(1.0), (1,), np.float32)
    elif config.feedback == "language":
        d["feedback_embedding"] = spaces.Box(np.float32(-1.0), np.float32(1.0), (language.EMBED_DIM,), np.float32)
        d["feedback_index"] = spaces.Discrete(language.NUM_SENTENCES)
    return spaces.Dict(d)


_DISCRETE_KEYS = ("target", "prev_action", "feedback_index")


def _gym_obs(o: dict, batched: bool) -> dict:
    """Core observation (numpy, possibly batched) → the observation space's dtypes (fresh arrays)."""
    out = {
        "rgb": np.array(o["rgb"], np.uint8),
        "depth": np.array(o["depth"], np.float32),
        "target_embedding": np.array(o["target_embedding"], np.float32),
        "teacher_present": (np.asarray(o["teacher_present"]) > 0.5).astype(np.int8)[..., None],
    }
    for k in _DISCRETE_KEYS:
        if k in o:
            out[k] = np.array(o[k], np.int64) if batched else np.int64(o[k])
    if "mask" in o:
        out["mask"] = np.array(o["mask"], np.float32)
    if "feedback" in o:
        out["feedback"] = np.array(o["feedback"], np.float32)[..., None]
    if "feedback_embedding" in o:
        out["feedback_embedding"] = np.array(o["feedback_embedding"], np.float32)
    return out


def _np_leaf(x):
    a = np.asarray(x)
    return a[()] if a.ndim == 0 else np.array(a)


def _np_info(info: dict) -> dict:
    """Core info (numpy) → numpy scalars (arrays for image-valued keys), nested dicts kept."""
    return {k: (_np_info(v) if isinstance(v, dict) else _np_leaf(v)) for k, v in info.items()}


def _index_obs(obs: dict, i: int) -> dict:
    """Sub-env ``i``'s observation from a batched one, in single-env form (fresh arrays)."""
    return {k: (np.int64(v[i]) if k in _DISCRETE_KEYS else np.array(v[i])) for k, v in obs.items()}


def _action_error(action, n: int, feedback: str) -> ValueError:
    names = ", ".join(f"{i} {ACTION_NAMES[i]}" for i in range(n))
    return ValueError(f"invalid action {action!r}: allowed are integers in [0, {n - 1}] "
                      f"for feedback={feedback!r} ({names})")


def _seed_key(seed: int):
    return jax.random.PRNGKey(int(seed) % (2**32))


# ------------------------------------------------------------------------------------ single env
class ObjectNavGymEnv(gymnasium.Env):
    """One ObjectNav-with-Ask environment with gymnasium semantics; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, split: str = "both_seen", feedback: str = "segmentation", teacher: float = 1.0,
                 resolution: int = 32, *, render_mode: str | None = None, **config_kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, "
                             + ", ".join(self.metadata["render_modes"]))
        self.config = make_config(split, feedback, teacher, resolution, **config_kwargs)
        self.render_mode = render_mode
        self.core = core_env(self.config)
        self.params = self.core.default_params()
        self._fns = _compiled(self.config)
        self.observation_space = observation_space(self.config)
        self.action_space = spaces.Discrete(self.config.num_actions)
        self._key = None
        self._state = None
        self._rgb = None
        self._done = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = _seed_key(seed)
        elif self._key is None:
            self._key = _seed_key(int(self.np_random.integers(0, 2**32)))
        self._key, obs, self._state, info = self._fns["reset"](self._key, self.params)
        obs, info = jax.device_get((obs, info))
        self._done = False
        self._rgb = np.asarray(obs["rgb"])
        return _gym_obs(obs, batched=False), _np_info(info)

    def step(self, action):
        if self._state is None or self._done:
            raise gymnasium.error.ResetNeeded(
                "step() called " + ("before reset()" if self._state is None else "after the episode ended")
                + "; call reset() first")
        if not self.action_space.contains(action):
            raise _action_error(action, self.config.num_actions, self.config.feedback)
        self._key, obs, self._state, reward, done, info = self._fns["step"](
            self._key, self._state, np.int32(action), self.params)
        obs, reward, done, info = jax.device_get((obs, reward, done, info))
        info = _np_info(info)
        ep = info.pop("episode")
        if done:  # under our own key: "episode" is gymnasium's (RecordEpisodeStatistics writes it)
            info[EPISODE_KEY] = ep
        self._done = bool(done)
        self._rgb = np.asarray(obs["rgb"])
        return (_gym_obs(obs, batched=False), float(reward), bool(info["terminated"]),
                bool(info["truncated"]), info)

    def render(self):
        if self.render_mode != "rgb_array" or self._rgb is None:
            return None
        return np.array(self._rgb, np.uint8)


# ------------------------------------------------------------------------------------ vector env
class ObjectNavVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` environments behind one jitted, vmapped step; SAME_STEP auto-reset.

    See the module docstring for the info layout and how its randomness matches
    :class:`ObjectNavGymEnv` under ``SyncVectorEnv``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4,
                "autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, split: str = "both_seen", feedback: str = "segmentation",
                 teacher: float = 1.0, resolution: int = 32, *, render_mode: str | None = None,
                 **config_kwargs: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, "
                             + ", ".join(self.metadata["render_modes"]))
        self.config = make_config(split, feedback, teacher, resolution, **config_kwargs)
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.autoreset_mode = gymnasium.vector.AutoresetMode.SAME_STEP
        self.core = core_env(self.config)
        self.params = self.core.default_params()
        self._fns = _compiled(self.config)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = spaces.Discrete(self.config.num_actions)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._keys = None
        self._states = None
        self._rgb = None

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed list has {len(seeds)} entries, expected num_envs={self.num_envs}")
            super().reset(seed=None)
        else:
            super().reset(seed=seed)
            seeds = [None] * self.num_envs if seed is None else [int(seed) + i for i in range(self.num_envs)]
        if any(s is not None for s in seeds) or self._keys is None:
            old = None if self._keys is None else np.asarray(self._keys)
            keys = []
            for i, s in enumerate(seeds):
                if s is not None:
                    keys.append(np.asarray(_seed_key(s)))
                elif old is not None:
                    keys.append(old[i])
                else:
                    keys.append(np.asarray(_seed_key(int(self.np_random.integers(0, 2**32)))))
            self._keys = jax.numpy.asarray(np.stack(keys))
        self._keys, obs, self._states, info = self._fns["vreset"](self._keys, self.params)
        obs, info = jax.device_get((obs, info))
        self._rgb = np.asarray(obs["rgb"])
        info = {k: np.array(v) for k, v in info.items()}
        mask = np.ones(self.num_envs, np.bool_)
        info.update({f"_{k}": mask.copy() for k in list(info)})
        return _gym_obs(obs, batched=True), info

    def step(self, actions):
        if self._states is None:
            raise gymnasium.error.ResetNeeded("step() called before reset(); call reset() first")
        a = np.asarray(actions)
        n = self.config.num_actions
        if (a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer)
                or np.any(a < 0) or np.any(a >= n)):
            raise _action_error(actions, n, self.config.feedback)
        out = self._fns["vstep"](self._keys, self._states, jax.numpy.asarray(a, jax.numpy.int32), self.params)
        self._keys, self._states = out[0], out[3]
        obs_t, obs_r, reward, done, info, rinfo = jax.device_get((out[1], out[2], out[4], out[5], out[6], out[7]))
        done = np.asarray(done, np.bool_)
        self._rgb = np.asarray(obs_r["rgb"])
        terminated = np.array(info["terminated"], np.bool_)
        truncated = np.array(info["truncated"], np.bool_)
        info = dict(info)
        info["spl"] = info["episode"]["spl"]

        # top level: the step's info, except the reset info where a sub-env finished
        top: dict[str, Any] = {}
        info[EPISODE_KEY] = info.pop("episode")
        for k, v in info.items():
            if k == EPISODE_KEY:
                continue
            if k in rinfo:
                top[k] = np.where(done.reshape(done.shape + (1,) * (np.ndim(v) - 1)), rinfo[k], v)
                top[f"_{k}"] = np.ones(self.num_envs, np.bool_)
            else:
                top[k] = np.array(v)
                top[f"_{k}"] = ~done
        if done.any():
            final_info = {}
            for k, v in info.items():
                if k == EPISODE_KEY:
                    final_info[k] = {kk: np.array(vv) for kk, vv in v.items()}
                    final_info[k].update({f"_{kk}": done.copy() for kk in v})
                else:
                    final_info[k] = np.array(v)
                final_info[f"_{k}"] = done.copy()
            gobs_t = _gym_obs(obs_t, batched=True)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = _index_obs(gobs_t, int(i))
            top["final_obs"], top["_final_obs"] = final_obs, done.copy()
            top["final_info"], top["_final_info"] = final_info, done.copy()
        return (_gym_obs(obs_r, batched=True), np.asarray(reward, np.float64), terminated, truncated, top)

    def render(self):
        if self.render_mode != "rgb_array" or self._rgb is None:
            return None
        return tuple(np.array(f, np.uint8) for f in self._rgb)
