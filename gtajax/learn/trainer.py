"""Pure-JAX PPO with a GRU policy over the ObjectNav-with-Ask env (docs/design.md §6), PureJaxRL style.

``make_train(cfg)`` builds a :class:`Trainer` whose ``update(state, env_params)`` is ONE compiled
function: a rollout of ``num_steps`` over ``num_envs`` envs (the env auto-resets inside ``jit``),
GAE, ``update_epochs`` epochs over ``num_minibatches`` minibatches of whole env sequences (BPTT
from the rollout's initial GRU state, resets at episode starts), clipped policy and value losses,
advantage normalisation, entropy bonus, global-norm clipping and Adam with a linear lr decay.
The host loop (:mod:`gtajax.train`) only logs, checkpoints and draws the progress bar.

What the rollout stores per step (the cheapest exact representation of the policy's input):

======================  ==============  =======================================================
key                     dtype [T, B…]   meaning
======================  ==============  =======================================================
``pixels``              uint32 [H, W]   packed RGB565 | depth mm | target bit (render/packed.py)
``target``              int32           target category (its embedding is looked up)
``teacher_present``     bool            the episode has a teacher
``prev_action``         int32           the previous action (``num_actions`` = episode start)
``feedback_index``      int32           language mode only: the feedback sentence row
``percept``             float32 [g,g,C] the frozen encoder's features of the frame, computed
                                        by the rollout's policy step; the update's epochs reuse
                                        them (the encoder is frozen, so they are exact)
======================  ==============  =======================================================

The segmentation feedback mask is *derived*, not stored: the env returns
``mask = target_bit & asked_ok`` where ``asked_ok`` = the previous action was Ask, the teacher
is present and the episode did not just reset — and at a reset ``prev_action`` is "none", so
``mask == target_bit & (prev_action == Ask) & teacher_present`` exactly (checked by the tests).
Binary feedback is likewise ``where(prev_action == Ask & teacher, any(target_bit), -1)``.
(The ``noisy`` mode is evaluation-only and not a training curriculum.)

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
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from gtajax import metrics as metrics_lib
from gtajax.env import feedback as fb
from gtajax.env import language
from gtajax.env.core import ASK, EnvConfig, ObjectNavEnv
from gtajax.learn import distributions as dist
from gtajax.learn import perception as perception_lib
from gtajax.learn.adam import adam_init, adam_update, clip_by_global_norm, linear_schedule
from gtajax.learn.policy import (PolicyConfig, apply_policy, apply_policy_seq, init_policy,
                                 initial_hidden, percept)
from gtajax.learn.ppo import PPOLossConfig, gae, ppo_loss_from_outputs
from gtajax.render import packed
from gtajax.world.objects import NUM_CATEGORIES

F32 = jnp.float32
AXIS = "batch"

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


# ----------------------------------------------------------------------------- state
class TrainState(NamedTuple):
    params: Any
    opt: Any
    key: jax.Array  # uint32 [2], replicated
    env_state: Any  # EnvState, leaves [B, ...]
    obs: dict  # compact obs, leaves [B, ...]
    hidden: jax.Array  # [B, H] GRU state after the last step
    reset: jax.Array  # float32 [B]: 1 where the next step starts an episode


OBS_KEYS = ("pixels", "target", "teacher_present", "prev_action")


def compact_obs(obs: dict, feedback: str) -> dict:
    """The env's obs -> what the rollout stores (see the module docstring)."""
    out = {"pixels": obs["pixels"], "target": obs["target"].astype(jnp.int32),
           "teacher_present": obs["teacher_present"] > 0.5,
           "prev_action": obs["prev_action"].astype(jnp.int32)}
    if feedback == "language":
        out["feedback_index"] = obs["feedback_index"].astype(jnp.int32)
    return out


def policy_obs(cobs: dict, embeddings, pcfg: PolicyConfig) -> dict:
    """Compact obs (any leading shape) -> the policy's input dict: the packed frames (and the
    feedback mask's gate: the previous action was Ask and the teacher is present), the target as
    an index into the C names' embeddings, the derived binary or language feedback."""
    px = cobs["pixels"]
    # the target name as an index into the C names' embeddings: the policy projects C rows,
    # not one 384-float row per step (policy.gru_inputs)
    obs = {"target_index": cobs["target"],
           "target_rows": embeddings[language.target_sentence_index(jnp.arange(NUM_CATEGORIES))],
           "teacher_present": cobs["teacher_present"].astype(F32),
           "prev_action": cobs["prev_action"], "pixels": px}
    asked_ok = (cobs["prev_action"] == ASK) & cobs["teacher_present"]
    if pcfg.use_mask:
        obs["mask_gate"] = asked_ok
    if pcfg.use_feedback_scalar:
        bit = packed.unpack_mask(px)  # [..., H, W]
        pix_axes = tuple(range(asked_ok.ndim, bit.ndim))
        obs["feedback_scalar"] = jnp.where(asked_ok, jnp.any(bit, axis=pix_axes).astype(F32), -1.0)
    if pcfg.use_feedback_embedding:
        obs["feedback_embedding"] = embeddings[cobs["feedback_index"]]
    if "percept" in cobs:  # the frozen encoder's features, computed once in the rollout
        obs["percept"] = cobs["percept"]
    return obs


def _flat(tree):
    """``{ "a/b/c": leaf }`` for a pytree (dict keys, attribute names, sequence indices)."""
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
    return _flat(state)


def unflatten_state(template: TrainState, arrays: dict) -> TrainState:
    """Rebuild a state from ``flatten_state``-named arrays; checks names, shapes and dtypes."""
    names = list(_flat(template).keys())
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
    """Build the env, the policy config, the mesh and the jitted functions (no compilation yet)."""
    devices = list(jax.devices() if devices is None else devices)
    check_config(cfg, len(devices))
    ecfg = env_config(cfg)
    pcfg = policy_config(cfg, ecfg)
    env = ObjectNavEnv(ecfg)
    try:
        env_params = env.default_params()
    except (ValueError, KeyError, FileNotFoundError, OSError) as e:
        raise ConfigError(str(e).splitlines()[0] if str(e) else repr(e)) from None

    mesh = Mesh(np.array(devices), (AXIS,))
    n_dev = len(devices)
    B, T, M, A = cfg.num_envs, cfg.num_steps, cfg.num_minibatches, ecfg.num_actions
    Bl = B // n_dev
    mbs = Bl // M
    steps_per_update = B * T
    num_updates = cfg.total_steps // steps_per_update
    opt_steps = num_updates * cfg.update_epochs * M
    schedule = linear_schedule(cfg.lr, opt_steps) if cfg.anneal_lr else (lambda k: jnp.asarray(cfg.lr, F32))
    loss_cfg = PPOLossConfig(clip_eps=cfg.clip_eps, value_clip_eps=cfg.clip_eps if cfg.clip_vloss else None,
                             vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef, normalize_advantages=False)
    feedback = ecfg.feedback

    rep = NamedSharding(mesh, P())
    bat = NamedSharding(mesh, P(AXIS))
    state_sharding = TrainState(params=rep, opt=rep, key=rep, env_state=bat, obs=bat, hidden=bat, reset=bat)
    state_spec = TrainState(params=P(), opt=P(), key=P(), env_state=P(AXIS), obs=P(AXIS),
                            hidden=P(AXIS), reset=P(AXIS))
    traj_spec = P(None, AXIS)

    # ------------------------------------------------------------------ init (global view)
    def init_fn(key, env_params):
        k_params, k_env, k_run = jax.random.split(key, 3)
        params = init_policy(k_params, pcfg)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_env, B), env_params)
        return TrainState(params=params, opt=adam_init(params), key=k_run, env_state=env_state,
                          obs=compact_obs(obs, feedback), hidden=initial_hidden(pcfg, B),
                          reset=jnp.ones((B,), F32))

    init_jit = jax.jit(init_fn, out_shardings=state_sharding)

    # ------------------------------------------------------------------ per-device pieces
    def local_rows(x):
        d = jax.lax.axis_index(AXIS)
        return jax.lax.dynamic_slice_in_dim(x, d * Bl, Bl, axis=0)

    def zero_sums():
        z = {k: jnp.zeros((), F32) for k in metrics_lib.SUM_KEYS}
        z.update(lambda0=jnp.zeros((), F32), lambda_final=jnp.zeros((), F32),
                 lambda_final_frac=jnp.zeros((), F32), teacher_episodes=jnp.zeros((), F32))
        return z

    def rollout_local(state: TrainState, eparams, key):
        params = state.params

        def step(carry, k):
            env_state, cobs, hidden, reset, acc = carry
            k_act, k_env = jax.random.split(k)
            pobs = policy_obs(cobs, eparams.embeddings, pcfg)
            # kept for the update: its epochs then never rerun the frozen encoder
            pobs["percept"] = percept(params, pobs["pixels"])
            logits, value, hidden_new = apply_policy(params, pcfg, pobs, hidden, reset)
            gumbel = local_rows(jax.random.gumbel(k_act, (B, A), F32))
            action = jnp.argmax(logits + gumbel, axis=-1).astype(jnp.int32)
            logp = dist.log_prob(logits, action)
            keys = local_rows(jax.random.split(k_env, B))
            obs2, env_state2, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                keys, env_state, action, eparams)
            ep = info["episode"]
            s = metrics_lib.sums(ep, done)
            dm = done.astype(F32)
            s.update(lambda0=jnp.sum(ep["lambda0"] * dm), lambda_final=jnp.sum(ep["lambda_final"] * dm),
                     lambda_final_frac=jnp.sum(dm * ep["lambda_final"] / jnp.maximum(ep["lambda0"], 1e-6)),
                     teacher_episodes=jnp.sum(dm * ep["teacher"].astype(F32)))
            acc = jax.tree.map(jnp.add, acc, s)
            tr = {"obs": dict(cobs, percept=pobs["percept"]), "reset": reset, "action": action, "logp": logp, "value": value,
                  "reward": reward.astype(F32), "done": done, "uncertainty": info["uncertainty"]}
            if pcfg.stop_head:
                tr["stop_ok"] = info["stop_would_succeed"]
            return (env_state2, compact_obs(obs2, feedback), hidden_new, dm, acc), tr

        carry0 = (state.env_state, state.obs, state.hidden, state.reset, zero_sums())
        (env_state, cobs, hidden, reset, acc), traj = jax.lax.scan(step, carry0, jax.random.split(key, T))
        _, last_value, _ = apply_policy(params, pcfg, policy_obs(cobs, eparams.embeddings, pcfg), hidden, reset)
        traj["last_value"] = last_value
        traj["hidden0"] = state.hidden
        acc = jax.lax.psum(acc, AXIS)
        acc["lambda_step_sum"] = jax.lax.psum(jnp.sum(traj["uncertainty"]), AXIS)
        acc["reward_sum"] = jax.lax.psum(jnp.sum(traj["reward"]), AXIS)
        new_state = state._replace(env_state=env_state, obs=cobs, hidden=hidden, reset=reset)
        return new_state, traj, acc

    def loss_fn(params, mb, eparams):
        obs = policy_obs(mb["obs"], eparams.embeddings, pcfg)
        if not pcfg.stop_head:
            logits, values, _ = apply_policy_seq(params, pcfg, obs, mb["hidden0"], mb["reset"])
            return ppo_loss_from_outputs(logits, values, mb, loss_cfg)
        logits, values, _, stop_logit = apply_policy_seq(params, pcfg, obs, mb["hidden0"], mb["reset"],
                                                         with_stop=True)
        loss, aux = ppo_loss_from_outputs(logits, values, mb, loss_cfg)
        y = mb["stop_ok"].astype(F32)
        bce = -jnp.mean(y * jax.nn.log_sigmoid(stop_logit) + (1 - y) * jax.nn.log_sigmoid(-stop_logit))
        return loss + cfg.stop_aux_coef * bce, dict(aux, stop_aux_loss=bce)

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def learn_local(state: TrainState, traj, eparams, key):
        adv, ret = gae(traj["reward"], traj["value"], traj["done"], traj["last_value"],
                       cfg.gamma, cfg.gae_lambda)
        data = {"obs": traj["obs"], "reset": traj["reset"], "actions": traj["action"],
                "old_log_probs": traj["logp"], "old_values": traj["value"], "advantages": adv,
                "returns": ret}
        if pcfg.stop_head:
            data["stop_ok"] = traj["stop_ok"]
        h0 = traj["hidden0"]

        def minibatch(carry, mb):
            params, opt = carry
            a = mb["advantages"]
            if cfg.norm_adv:  # statistics of the global minibatch
                mu = jax.lax.pmean(jnp.mean(a), AXIS)
                var = jax.lax.pmean(jnp.mean(jnp.square(a - mu)), AXIS)
                mb = dict(mb, advantages=(a - mu) / (jnp.sqrt(var) + 1e-8))
            (loss, aux), grads = grad_fn(params, mb, eparams)
            grads = jax.lax.pmean(grads, AXIS)
            grads, gnorm = clip_by_global_norm(grads, cfg.max_grad_norm)
            lr = schedule(opt["count"])
            params, opt = adam_update(grads, opt, params, lr, eps=cfg.adam_eps)
            aux = dict(aux, loss=loss, grad_norm=gnorm, lr=lr)
            return (params, opt), aux

        def epoch(carry, k):
            # Shuffle whole env sequences once per epoch into [M, T, mbs, ...] and scan over
            # the minibatches: a per-minibatch jnp.take gets fused into every consumer; one bulk
            # gather per epoch is a plain copy (docs/choices.md, "Measured reasons").
            if M == 1:
                return minibatch(carry, dict(data, hidden0=h0))
            sel = jax.random.permutation(k, Bl).reshape(M, mbs)
            mbs_data = jax.tree.map(lambda x: jnp.moveaxis(jnp.take(x, sel, axis=1), 1, 0), data)
            mbs_data["hidden0"] = jnp.take(h0, sel, axis=0)
            return jax.lax.scan(minibatch, carry, mbs_data)

        (params, opt), aux = jax.lax.scan(epoch, (state.params, state.opt),
                                          jax.random.split(key, cfg.update_epochs))
        aux = jax.tree.map(lambda x: jax.lax.pmean(jnp.mean(x), AXIS), aux)
        aux["value_mean"] = jax.lax.pmean(jnp.mean(traj["value"]), AXIS)
        return state._replace(params=params, opt=opt), aux

    def split_key(state):
        k_next, k_roll, k_learn = jax.random.split(state.key, 3)
        return state._replace(key=k_next), k_roll, k_learn

    def update_local(state, eparams):
        state, k_roll, k_learn = split_key(state)
        state, traj, acc = rollout_local(state, eparams, k_roll)
        state, aux = learn_local(state, traj, eparams, k_learn)
        return state, dict(aux, **acc)

    def rollout_only(state, eparams):
        state, k_roll, k_learn = split_key(state)
        state, traj, acc = rollout_local(state, eparams, k_roll)
        traj["learn_key"] = k_learn
        return state, traj, acc

    def learn_only(state, traj, eparams):
        traj = dict(traj)
        k_learn = traj.pop("learn_key")
        return learn_local(state, traj, eparams, k_learn)

    traj_specs = {"obs": traj_spec, "reset": traj_spec, "action": traj_spec, "logp": traj_spec,
                  "value": traj_spec, "reward": traj_spec, "done": traj_spec, "uncertainty": traj_spec,
                  "last_value": P(AXIS), "hidden0": P(AXIS), "learn_key": P()}
    if pcfg.stop_head:
        traj_specs["stop_ok"] = traj_spec

    def smap(f, in_specs, out_specs):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)

    update = jax.jit(smap(update_local, (state_spec, P()), (state_spec, P())), donate_argnums=0)
    rollout = jax.jit(smap(rollout_only, (state_spec, P()), (state_spec, traj_specs, P())))
    learn = jax.jit(smap(learn_only, (state_spec, traj_specs, P()), (state_spec, P())))

    env_params = jax.tree.map(lambda x: global_array(x, rep), env_params)

    def init(key):
        # the key as a host value: the same on every process, so it is a valid global input
        return init_jit(np.asarray(key), env_params)

    tr = Trainer(cfg=cfg, env=env, env_params=env_params, policy_cfg=pcfg, mesh=mesh,
                 num_updates=num_updates, steps_per_update=steps_per_update,
                 state_sharding=state_sharding, init=init, update=update, rollout=rollout,
                 learn=learn)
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
