"""Training configuration and the sharded PPO trainer (docs/design.md §6), PureJaxRL style.

``TrainConfig`` names, defaults and documents every hyperparameter. ``make_train(cfg)`` builds a
:class:`Trainer` whose ``update(state, env_params)`` is ONE compiled function: the PPO update of
:mod:`gtajax.learn.ppo` (a rollout of ``num_steps`` over ``num_envs`` envs that auto-reset inside
``jit``; GAE; ``update_epochs`` epochs over ``num_minibatches`` minibatches of whole env
sequences), wrapped in ``jax.shard_map`` over the devices. The host loop (:mod:`gtajax.train`)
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

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from gtajax import metrics as metrics_lib
from gtajax.env import feedback as fb
from gtajax.env.core import EnvConfig, ObjectNavEnv
from gtajax.learn import perception as perception_lib
from gtajax.learn import ppo
from gtajax.learn.adam import adam_init, linear_schedule
from gtajax.learn.policy import PolicyConfig, init_policy, initial_hidden
from gtajax.learn.agent import compact_obs, policy_obs  # noqa: F401 - kept importable as trainer.*
from gtajax.learn.ppo import AXIS, PPOLossConfig, TrainState

F32 = jnp.float32

# curriculum -> (feedback mode, η)   (paper §IV; docs/design.md §3)
CURRICULA: dict[str, tuple[str, float]] = {
    "baseline": ("none", 0.0),
    "feedback": ("segmentation", 1.0),
    "semi25": ("segmentation", 0.25),
    "semi75": ("segmentation", 0.75),
    "binary": ("binary", 1.0),
    "language": ("language", 1.0),
}


class ConfigError(ValueError):
    """A user's mistake in the training configuration (one line, no traceback)."""


def _f(default, help: str, **kw):  # noqa: A002 - CleanRL-style field help
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help}, **kw)
    return field(default=default, metadata={"help": help}, **kw)


@dataclass
class TrainConfig:
    """Every hyperparameter of ``python -m gtajax.train`` (CleanRL style: named, defaulted,
    documented; ``--help`` prints these)."""

    curriculum: str = _f("semi25", "baseline | feedback | semi25 | semi75 | binary | language "
                                   "(feedback mode and teacher probability η)")
    seed: int = _f(0, "PRNG seed (params, env, actions, minibatches)")
    total_steps: int = _f(10_000_000, "environment steps to train for (rounded down to whole updates)")
    num_envs: int = _f(512, "parallel environments (split over the devices)")
    num_steps: int = _f(32, "rollout length per update (steps per env); BPTT length")
    num_minibatches: int = _f(16, "minibatches per epoch (each = num_envs/num_minibatches whole sequences)")
    update_epochs: int = _f(4, "PPO epochs per update")
    lr: float = _f(1e-3, "Adam learning rate (initial; paper 3e-4 with ~8x more gradient steps)")
    anneal_lr: bool = _f(True, "decay the learning rate linearly to 0 over the run")
    adam_eps: float = _f(1e-5, "Adam epsilon")
    gamma: float = _f(0.99, "discount factor")
    gae_lambda: float = _f(0.95, "GAE lambda")
    clip_eps: float = _f(0.1, "PPO ratio clip")
    clip_vloss: bool = _f(True, "clip the value loss (value change clipped by clip_eps)")
    vf_coef: float = _f(0.5, "value-loss coefficient")
    ent_coef: float = _f(0.01, "entropy-bonus coefficient")
    max_grad_norm: float = _f(0.5, "global gradient-norm clip")
    norm_adv: bool = _f(True, "normalise advantages per minibatch")
    resolution: int = _f(32, "image side in pixels (16 and 32 have a shipped frozen encoder; a multiple of 8)")
    split: str = _f("both_seen", "training split: both_seen | unseen_scenes | unseen_objects | both_unseen")
    scenes: str = _f("builtin", "kitchen set: builtin | thor:<folder>")
    kitchens: list[str] = _f([], "override the split's kitchen list (names or paths)")
    categories: list[str] = _f([], "override the split's target categories (e.g. [Apple])")
    max_episode_steps: int = _f(500, "episode length limit")
    success_reward: float = _f(10.0, "reward for a successful Stop (paper: +10)")
    step_penalty: float = _f(0.01, "penalty every step (paper: 0.01)")
    reward_shaping: float = _f(0.0, "weight of the reward for reducing the geodesic distance to the goal "
                                    "(AllenAct ObjectNav's shaping_weight; 0 = the paper's reward)")
    encoder_dense: int = _f(0, "dense layer after the merged frozen features (0 = none: flatten)")
    target_proj: int = _f(32, "target-embedding projection size")
    feedback_proj: int = _f(32, "language-feedback-embedding projection size")
    gru_size: int = _f(128, "GRU hidden size (paper-ish: 256)")
    backbone: list[int] = _f([128, 128], "widths of the shared ReLU backbone (paper: [256, 256])")
    stop_bias: float = _f(0.0, "initial bias of the Stop logit (negative: the untrained policy explores longer)")
    perception_path: str = _f("", "the frozen encoder's .npz ('' = the shipped one for this resolution)")
    perception_merge: int = _f(32, "channels of the trainable 2x2 merge over the frozen, target-gated features")
    target_presence: bool = _f(True, "also read the frozen encoder's object-presence head at the "
                                     "target's category (an 8x8 map into the merge, its maximum into the GRU)")
    stop_aux_coef: float = _f(0.5, "weight of an auxiliary loss teaching a head on the backbone whether Stop "
                                   "would succeed now (binary cross-entropy on the env's answer; 0 = off, no head)")
    stop_gate: bool = _f(True, "the Stop decision belongs to that head: Stop with probability sigmoid(stop_sharpness "
                                "* its logit), else a policy action over the others; PPO cannot learn to give up "
                                "by stopping (needs stop_aux_coef > 0)")
    stop_sharpness: float = _f(2.0, "scale of the Stop head's log-odds in the gated Stop probability")
    out: str = _f("", "run folder (default runs/<curriculum>-s<seed>)")
    resume: bool = _f(False, "continue the run in `out` from its checkpoint (bit-for-bit)")
    quiet: bool = _f(False, "plain log lines instead of the progress bar")
    checkpoint_every: int = _f(50, "checkpoint every N updates (and always at the end)")
    log_every: int = _f(1, "write a metrics.jsonl line every N updates")
    cpu_devices: int = _f(0, "CPU only: split the host into N XLA devices "
                             "(0 = one per core, 1 = off); takes effect at process start")
    distributed: bool = _f(False, "multi-host: call jax.distributed.initialize() first (the coordinator comes "
                                  "from the cluster environment, or from the three keys below)")
    coordinator: str = _f("", "multi-host: coordinator address host:port (with distributed=true)")
    num_processes: int = _f(0, "multi-host: number of processes (0 = from the cluster environment)")
    process_id: int = _f(-1, "multi-host: this process's index (-1 = from the cluster environment)")


# keys that may differ between a run and its resumption (they do not change the numbers)
VOLATILE_KEYS = ("resume", "quiet", "checkpoint_every", "out", "cpu_devices", "distributed", "coordinator",
                 "num_processes", "process_id")


def config_help() -> list[tuple[str, str, Any, str]]:
    """``(name, type, default, help)`` of every key."""
    rows = []
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        rows.append((f.name, t, getattr(defaults, f.name), f.metadata.get("help", "")))
    return rows


def check_config(cfg: TrainConfig, num_devices: int) -> None:
    """Raise :class:`ConfigError` with one line for a bad value."""
    if cfg.curriculum not in CURRICULA:
        raise ConfigError(f"unknown curriculum {cfg.curriculum!r}; allowed: {', '.join(CURRICULA)}")
    for name in ("total_steps", "num_envs", "num_steps", "num_minibatches", "update_epochs",
                 "checkpoint_every", "log_every", "gru_size", "max_episode_steps"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v <= 0:
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    if cfg.cpu_devices < 0:
        raise ConfigError(f"cpu_devices must be >= 0, got {cfg.cpu_devices}")
    for name in ("lr", "gamma", "gae_lambda", "clip_eps", "max_grad_norm", "adam_eps"):
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{name} must be positive, got {getattr(cfg, name)!r}")
    if not (0 < cfg.gamma <= 1 and 0 <= cfg.gae_lambda <= 1):
        raise ConfigError(f"gamma must be in (0, 1] and gae_lambda in [0, 1], got {cfg.gamma}, {cfg.gae_lambda}")
    if cfg.num_envs % num_devices:
        raise ConfigError(f"num_envs={cfg.num_envs} is not divisible by the device count {num_devices}")
    local = cfg.num_envs // num_devices
    if local % cfg.num_minibatches:
        raise ConfigError(f"num_envs per device ({local}) is not divisible by num_minibatches="
                          f"{cfg.num_minibatches}")
    if cfg.num_envs * cfg.num_steps > cfg.total_steps:
        raise ConfigError(f"total_steps={cfg.total_steps} is less than one update "
                          f"(num_envs*num_steps = {cfg.num_envs * cfg.num_steps})")
    if cfg.stop_gate and not cfg.stop_aux_coef > 0:
        raise ConfigError(f"stop_gate=true needs the Stop head, but stop_aux_coef={cfg.stop_aux_coef}: set "
                          "stop_aux_coef > 0 (default 0.5), or stop_gate=false for PPO's own Stop")
    if any(int(x) <= 0 for x in cfg.backbone):
        raise ConfigError(f"backbone {list(cfg.backbone)}: every width must be positive")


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


def flatten_tree(tree):
    """``{ "a/b/c": leaf }`` for a pytree (dict keys, attribute names, sequence indices): the
    names of a checkpoint's arrays."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        parts = []
        for k in path:
            if isinstance(k, jax.tree_util.DictKey):
                parts.append(str(k.key))
            elif isinstance(k, jax.tree_util.GetAttrKey):
                parts.append(k.name)
            elif isinstance(k, jax.tree_util.SequenceKey):
                parts.append(str(k.idx))
            else:
                parts.append(str(k))
        out["/".join(parts)] = leaf
    return out


def flatten_state(state: TrainState) -> dict:
    return flatten_tree(state)


def unflatten_state(template, arrays: dict):
    """Rebuild a pytree (a :class:`TrainState`, or the policy's parameters) from
    ``flatten_tree``-named arrays; checks names, shapes and dtypes (``ConfigError``, one line)."""
    names = list(flatten_tree(template).keys())
    leaves, treedef = jax.tree_util.tree_flatten(template)
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ConfigError(f"checkpoint lacks {len(missing)} arrays (e.g. {missing[0]!r}): not a "
                          "checkpoint of this configuration")
    out = []
    for n, t in zip(names, leaves):
        a = arrays[n]
        if tuple(a.shape) != tuple(t.shape) or np.dtype(a.dtype) != np.dtype(t.dtype):
            raise ConfigError(f"checkpoint array {n!r} is {a.dtype}{list(a.shape)}, this "
                              f"configuration needs {np.dtype(t.dtype)}{list(t.shape)}")
        out.append(a)
    return jax.tree_util.tree_unflatten(treedef, out)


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
    from jax.experimental import multihost_utils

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
    return fin


WINDOW_KEYS = (*metrics_lib.SUM_KEYS, "lambda0", "lambda_final", "lambda_final_frac", "teacher_episodes")
