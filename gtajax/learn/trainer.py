"""The sharded PPO trainer (docs/design.md §6), PureJaxRL style.

:class:`gtajax.learn.config.TrainConfig` names, defaults and documents every hyperparameter.
``make_train(cfg)`` builds a :class:`Trainer` whose ``update(state, env_params)`` is ONE compiled
function: the PPO update of
:mod:`gtajax.learn.ppo` (a rollout of ``num_steps`` over ``num_envs`` envs that auto-reset inside
``jit``; GAE; ``update_epochs`` epochs over ``num_minibatches`` minibatches of whole env
sequences), wrapped in ``jax.shard_map`` over the devices. The host loop (:mod:`gtajax.run.loop`)
only logs, checkpoints and draws the progress bar.

Devices: the env batch is split over a 1-D mesh of ``jax.devices()`` with ``jax.shard_map``;
gradients, advantage statistics and metrics are ``pmean``/``psum``-ed. Per-env PRNG keys and
the action noise are drawn for the *global* batch and sliced, so the rollout does not depend on
the device count; minibatches are drawn per device (a permutation of the local envs, the same
key everywhere), so with ``num_minibatches > 1`` minibatch composition — and hence the
numbers — depend on the device count (with ``num_minibatches = 1`` they agree up to float
rounding).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from gtajax import metrics as metrics_lib
from gtajax.env import feedback as fb
from gtajax.env.core import EnvConfig, ObjectNavEnv
from gtajax.learn import perception as perception_lib
from gtajax.learn import ppo
from gtajax.learn.adam import adam_init, linear_schedule
from gtajax.learn.config import CURRICULA, ConfigError, TrainConfig, check_config  # noqa: F401 - trainer.check_config
from gtajax.learn.policy import PolicyConfig, init_policy, initial_hidden
from gtajax.learn.agent import compact_obs
from gtajax.learn.ppo import AXIS, PPOLossConfig, TrainState

F32 = jnp.float32

def env_config(cfg: TrainConfig) -> EnvConfig:
    mode, eta = CURRICULA[cfg.curriculum]
    try:
        return EnvConfig(split=cfg.split, feedback=mode, teacher=eta, resolution=cfg.resolution,
                         scenes=cfg.scenes, max_steps=cfg.max_episode_steps,
                         success_reward=float(cfg.success_reward), step_penalty=float(cfg.step_penalty),
                         reward_shaping=float(cfg.reward_shaping),
                         kitchens=tuple(cfg.kitchens), categories=tuple(cfg.categories))
    except (ValueError, KeyError) as e:
        raise ConfigError(str(e).splitlines()[0] if str(e) else repr(e)) from None


def policy_config(cfg: TrainConfig, ecfg: EnvConfig) -> PolicyConfig:
    try:  # a missing or foreign encoder file is the user's mistake: say so now
        perception_lib.load(cfg.perception_path or None, cfg.resolution)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    try:
        return PolicyConfig(
            image_size=cfg.resolution,
            use_mask=ecfg.feedback in fb.MASK_MODES,
            encoder_dense=cfg.encoder_dense,
            target_proj=cfg.target_proj,
            feedback_proj=cfg.feedback_proj,
            use_feedback_scalar=ecfg.feedback == "binary",
            use_feedback_embedding=ecfg.feedback == "language",
            gru_size=cfg.gru_size,
            backbone=tuple(int(x) for x in cfg.backbone),
            stop_bias=float(cfg.stop_bias),
            num_actions=ecfg.num_actions,
            perception_path=str(cfg.perception_path),
            perception_merge=int(cfg.perception_merge),
            target_presence=bool(cfg.target_presence),
            stop_head=cfg.stop_aux_coef > 0,
            stop_gate=bool(cfg.stop_gate),
            stop_sharpness=float(cfg.stop_sharpness),
        )
    except ValueError as e:
        raise ConfigError(str(e).splitlines()[0]) from None


# ----------------------------------------------------------------------------- trainer
@dataclass
class Trainer:
    cfg: TrainConfig
    env: ObjectNavEnv
    env_params: Any  # EnvParams, replicated over the mesh
    policy_cfg: PolicyConfig
    mesh: Mesh
    num_updates: int
    steps_per_update: int
    state_sharding: Any
    init: Any  # key -> TrainState (jitted)
    update: Any  # (state, env_params) -> (state, metrics)   one compiled function
    rollout: Any  # (state, env_params) -> (state, traj, metrics)   for tests / benchmarks
    learn: Any  # (state, traj, env_params) -> (state, metrics)   for tests / benchmarks
    state_shape: Any = None  # jax.eval_shape of init

    @property
    def num_devices(self) -> int:
        return self.mesh.size

    def place(self, state_np: TrainState) -> TrainState:
        """Host arrays -> device arrays with the trainer's shardings (every process passes the
        same global arrays; each keeps the shards of its own devices)."""
        # state_sharding is a prefix of the state (one sharding per field): map over it
        return jax.tree.map(lambda sh, sub: jax.tree.map(lambda x: global_array(x, sh), sub),
                            self.state_sharding, state_np, is_leaf=lambda x: isinstance(x, NamedSharding))


def global_array(x, sharding):
    """A global ``jax.Array`` from a host array that every process holds whole — works on one
    host and across hosts alike (``device_put`` needs addressable devices)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def host_array(x) -> np.ndarray:
    """The whole value of a (possibly multi-host) ``jax.Array`` on this host."""
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(jax.device_get(x))
    if x.is_fully_replicated:
        return np.asarray(x.addressable_data(0))
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def make_train(cfg: TrainConfig, devices=None) -> Trainer:
    """Build the env, the policy, the mesh and the jitted functions (no compilation yet): the PPO
    update of learn/ppo.py, each device stepping its own share of the envs (``jax.shard_map``)."""
    devices = list(jax.devices() if devices is None else devices)
    check_config(cfg, len(devices))
    ecfg = env_config(cfg)
    pcfg = policy_config(cfg, ecfg)
    env = ObjectNavEnv(ecfg)
    try:
        env_params = env.default_params()
    except (ValueError, KeyError, FileNotFoundError, OSError) as e:
        raise ConfigError(str(e).splitlines()[0] if str(e) else repr(e)) from None
    B, T, M = cfg.num_envs, cfg.num_steps, cfg.num_minibatches
    num_updates = cfg.total_steps // (B * T)
    opt_steps = num_updates * cfg.update_epochs * M
    setup = ppo.PPOSetup(
        env=env, policy=pcfg,
        loss=PPOLossConfig(clip_eps=cfg.clip_eps, value_clip_eps=cfg.clip_eps if cfg.clip_vloss else None,
                           vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, normalize_advantages=False),
        schedule=linear_schedule(cfg.lr, opt_steps) if cfg.anneal_lr else (lambda k: jnp.asarray(cfg.lr, F32)),
        num_envs=B, local_envs=B // len(devices), num_steps=T, num_minibatches=M,
        update_epochs=cfg.update_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, norm_adv=cfg.norm_adv,
        max_grad_norm=cfg.max_grad_norm, adam_eps=cfg.adam_eps, stop_aux_coef=cfg.stop_aux_coef)

    def init_fn(key, env_params):  # the global view: every env, then sharded by out_shardings
        k_params, k_env, k_run = jax.random.split(key, 3)
        params = init_policy(k_params, pcfg)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_env, B), env_params)
        return TrainState(params=params, opt=adam_init(params), key=k_run, env_state=env_state,
                          obs=compact_obs(obs, ecfg.feedback), hidden=initial_hidden(pcfg, B),
                          reset=jnp.ones((B,), F32))

    # sharding: the parameters, optimiser and key replicated, every per-env leaf split by env
    mesh = Mesh(np.array(devices), (AXIS,))
    rep = NamedSharding(mesh, P())
    state_sharding = TrainState(*([rep] * 3), *([NamedSharding(mesh, P(AXIS))] * 4))
    state_spec = TrainState(P(), P(), P(), P(AXIS), P(AXIS), P(AXIS), P(AXIS))
    per_step = P(None, AXIS)  # trajectories [T, B, ...]
    traj_specs = {k: per_step for k in ("obs", "reset", "action", "logp", "value", "reward", "done", "uncertainty")}
    traj_specs.update(last_value=P(AXIS), hidden0=P(AXIS), learn_key=P())
    if pcfg.stop_head:
        traj_specs["stop_ok"] = per_step

    def smap(f, in_specs, out_specs):
        return jax.shard_map(functools.partial(f, setup), mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                             check_vma=False)

    update = jax.jit(smap(ppo.update, (state_spec, P()), (state_spec, P())), donate_argnums=0)
    rollout = jax.jit(smap(ppo.rollout_only, (state_spec, P()), (state_spec, traj_specs, P())))
    learn = jax.jit(smap(ppo.learn_only, (state_spec, traj_specs, P()), (state_spec, P())))
    init_jit = jax.jit(init_fn, out_shardings=state_sharding)
    env_params = jax.tree.map(lambda x: global_array(x, rep), env_params)

    def init(key):
        # the key as a host value: the same on every process, so it is a valid global input
        return init_jit(np.asarray(key), env_params)

    tr = Trainer(cfg=cfg, env=env, env_params=env_params, policy_cfg=pcfg, mesh=mesh,
                 num_updates=num_updates, steps_per_update=B * T, state_sharding=state_sharding,
                 init=init, update=update, rollout=rollout, learn=learn)
    tr.state_shape = jax.eval_shape(init_fn, jax.random.PRNGKey(0), env_params)
    return tr


def summarize(m: dict) -> dict:
    """Host-side: metrics of one logging window from accumulated sums (float64 numpy)."""
    s = {k: np.float64(m[k]) for k in metrics_lib.SUM_KEYS}
    fin = {k: float(v) for k, v in metrics_lib.finalize(s).items()}
    n = float(m["episodes"])
    fin["lambda0"] = float(m["lambda0"] / n) if n else float("nan")
    fin["lambda_final"] = float(m["lambda_final"] / n) if n else float("nan")
    fin["lambda_final_frac"] = float(m["lambda_final_frac"] / n) if n else float("nan")
    fin["teacher_pct"] = float(100.0 * m["teacher_episodes"] / n) if n else float("nan")
    # the success rate of the episodes with the teacher and of those without (a Semi curriculum's
    # two halves: does it use its teacher, and does it still search alone?)
    nt, st = float(m["teacher_episodes"]), float(m["teacher_success"])
    fin["sr_teacher"] = st / nt if nt else float("nan")
    fin["sr_alone"] = (float(m["success"]) - st) / (n - nt) if n - nt else float("nan")
    return fin


WINDOW_KEYS = (*metrics_lib.SUM_KEYS, "lambda0", "lambda_final", "lambda_final_frac", "teacher_episodes",
               "teacher_success")
