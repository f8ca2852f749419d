"""A training run's configuration (docs/design.md §6): every hyperparameter of
``python -m gtajax.train`` named, defaulted and documented (CleanRL style; ``--help`` prints
them), the curricula, the checks of a configuration, and how a run's ``config.yaml`` reads back
(keys newer or older than the file). No JAX here: the command line, the run folder and the
evaluator read configurations before JAX loads.
"""
from __future__ import annotations

import dataclasses
import operator
import typing
from dataclasses import dataclass

from gtajax.cli import UserError, check_value, option

IMAGE_MULTIPLE = 8  # a policy's image side: the frozen encoder's 4x4 patches, then the 2x2 merge


def image_size_problem(size) -> str | None:
    """Why ``size`` cannot be a policy's image side (None when it can): the one rule that
    ``check_config``, ``gtajax.pretrain`` and ``PolicyConfig`` apply, in the words they print."""
    try:
        n = None if isinstance(size, bool) else operator.index(size)  # ints, NumPy's included
    except TypeError:
        n = None
    if n is None or n <= 0 or n % IMAGE_MULTIPLE:
        return (f"must be a positive multiple of {IMAGE_MULTIPLE} (the frozen encoder's 4x4 patches, then the "
                f"2x2 merge), got {size!r}")
    return None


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


@dataclass
class TrainConfig:
    """Every hyperparameter of ``python -m gtajax.train`` (CleanRL style: named, defaulted,
    documented; ``--help`` prints these)."""

    curriculum: str = option("semi25", "baseline | feedback | semi25 | semi75 | binary | language "
                                   "(feedback mode and teacher probability η)")
    seed: int = option(0, "PRNG seed (params, env, actions, minibatches)")
    total_steps: int = option(10_000_000, "environment steps to train for (rounded down to whole updates)")
    num_envs: int = option(256, "parallel environments (split over the devices)")
    num_steps: int = option(64, "rollout length per update (steps per env); BPTT length (64: issue 22's "
                                "trials T0-T2; the original 128)")
    num_minibatches: int = option(16, "minibatches per epoch (each = num_envs/num_minibatches whole sequences)")
    update_epochs: int = option(2, "PPO epochs per update (2: one Adam step per 512 samples, the original's "
                                   "ratio; beat 4 in issue 22's trials)")
    lr: float = option(1e-3, "Adam learning rate (initial; paper 3e-4 with ~8x more gradient steps)")
    anneal_lr: bool = option(True, "decay the learning rate linearly to 0 over the run")
    adam_eps: float = option(1e-5, "Adam epsilon")
    gamma: float = option(0.99, "discount factor")
    gae_lambda: float = option(0.95, "GAE lambda")
    clip_eps: float = option(0.1, "PPO ratio clip")
    clip_vloss: bool = option(True, "clip the value loss (value change clipped by clip_eps)")
    vf_coef: float = option(0.5, "value-loss coefficient")
    ent_coef: float = option(0.01, "entropy-bonus coefficient")
    max_grad_norm: float = option(0.5, "global gradient-norm clip")
    norm_adv: bool = option(True, "normalise advantages per minibatch")
    resolution: int = option(32, "image side in pixels (16 and 32 have a shipped frozen encoder; a multiple of 8)")
    split: str = option("both_seen", "training split: both_seen | unseen_scenes | unseen_objects | both_unseen")
    scenes: str = option("builtin", "kitchen set: builtin | thor:<folder>")
    kitchens: list[str] = option([], "override the split's kitchen list (names or paths)")
    categories: list[str] = option([], "override the split's target categories (e.g. [Apple])")
    max_episode_steps: int = option(500, "episode length limit")
    success_reward: float = option(10.0, "reward for a successful Stop (paper: +10)")
    step_penalty: float = option(0.01, "penalty every step (paper: 0.01)")
    reward_shaping: float = option(0.0, "weight of the reward for reducing the geodesic distance to the goal "
                                    "(AllenAct ObjectNav's shaping_weight; 0 = the paper's reward)")
    encoder_dense: int = option(0, "dense layer after the merged frozen features (0 = none: flatten)")
    target_proj: int = option(32, "target-embedding projection size")
    feedback_proj: int = option(32, "language-feedback-embedding projection size")
    gru_size: int = option(128, "GRU hidden size (paper-ish: 256)")
    backbone: list[int] = option([128, 128], "widths of the shared ReLU backbone (paper: [256, 256])")
    stop_bias: float = option(0.0, "initial bias of the Stop logit (negative: the untrained policy explores longer)")
    perception_path: str = option("", "the frozen encoder's .npz ('' = the shipped one for this resolution)")
    perception_merge: int = option(32, "channels of the trainable 2x2 merge over the frozen, target-gated features")
    target_presence: bool = option(True, "also read the frozen encoder's object-presence head at the "
                                     "target's category (an 8x8 map into the merge, its maximum into the GRU)")
    stop_aux_coef: float = option(0.5, "weight of an auxiliary loss teaching a head on the backbone whether Stop "
                                   "would succeed now (binary cross-entropy on the env's answer; 0 = off, no head)")
    stop_gate: bool = option(True, "the Stop decision belongs to that head: Stop with probability sigmoid(stop_sharpness "
                                "* its logit), else a policy action over the others; PPO cannot learn to give up "
                                "by stopping (needs stop_aux_coef > 0)")
    stop_sharpness: float = option(2.0, "scale of the Stop head's log-odds in the gated Stop probability")
    out: str = option("", "run folder (default runs/<curriculum>-s<seed>)")
    resume: bool = option(False, "continue the run in `out` from its checkpoint (bit-for-bit)")
    quiet: bool = option(False, "plain log lines instead of the progress bar")
    checkpoint_every: int = option(50, "checkpoint every N updates (and always at the end)")
    log_every: int = option(1, "write a metrics.jsonl line every N updates")
    cpu_devices: int = option(0, "CPU only: split the host into N XLA devices "
                             "(0 = one per core, 1 = off); takes effect at process start")
    distributed: bool = option(False, "multi-host: call jax.distributed.initialize() first (the coordinator comes "
                                  "from the cluster environment, or from the three keys below)")
    coordinator: str = option("", "multi-host: coordinator address host:port (with distributed=true)")
    num_processes: int = option(0, "multi-host: number of processes (0 = from the cluster environment)")
    process_id: int = option(-1, "multi-host: this process's index (-1 = from the cluster environment)")


# keys that may differ between a run and its resumption (they do not change the numbers)
VOLATILE_KEYS = ("resume", "quiet", "checkpoint_every", "out", "cpu_devices", "distributed", "coordinator",
                 "num_processes", "process_id")


def check_config(cfg: TrainConfig, num_devices: int) -> None:
    """Raise :class:`ConfigError` with one line for a bad value."""
    if cfg.curriculum not in CURRICULA:
        raise ConfigError(f"unknown curriculum {cfg.curriculum!r}; allowed: {', '.join(CURRICULA)}")
    for name in ("total_steps", "num_envs", "num_steps", "num_minibatches", "update_epochs",
                 "checkpoint_every", "log_every", "gru_size", "max_episode_steps", "target_proj",
                 "feedback_proj", "perception_merge"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v <= 0:
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    if cfg.cpu_devices < 0:
        raise ConfigError(f"cpu_devices must be >= 0, got {cfg.cpu_devices}")
    for name in ("lr", "gamma", "gae_lambda", "clip_eps", "max_grad_norm", "adam_eps"):
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{name} must be positive, got {getattr(cfg, name)!r}")
    if (problem := image_size_problem(cfg.resolution)):
        raise ConfigError(f"resolution {problem}")
    # coefficients of a loss term: a negative one would train the network away from its target
    for name in ("vf_coef", "ent_coef", "stop_aux_coef", "reward_shaping"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(cfg, name)!r}")
    if cfg.encoder_dense < 0:
        raise ConfigError(f"encoder_dense must be >= 0 (0: no dense layer), got {cfg.encoder_dense!r}")
    if not cfg.stop_sharpness > 0:
        raise ConfigError(f"stop_sharpness must be positive (it scales the Stop head's log-odds), "
                          f"got {cfg.stop_sharpness!r}")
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


# keys that describe this process, not the run: on resume=true they come from the command line
# (or their defaults), never from the run's config.yaml
PROCESS_KEYS = ("out", "resume", "cpu_devices", "distributed", "coordinator", "num_processes", "process_id")


# Keys whose default changed after runs were written without them: a run's config.yaml that
# lacks one was trained with the old behaviour, and reads back as that, not as today's default.
LEGACY_DEFAULTS = {"target_presence": False, "stop_aux_coef": 0.0, "stop_gate": False}

# Keys gtajax no longer has: the from-scratch CNN encoder lost issue 22's trials to the frozen one
# (experiments/results/trials.md) and was removed. A run's config.yaml written before that names
# them: ``perception: true`` saw through the frozen encoder; ``perception: false``, or the CNN's
# ``encoder`` keys without ``perception`` (older than the frozen encoder), trained the CNN.
REMOVED_KEYS = ("perception", "encoder", "encoder_patches")
REMOVED_WHY = ("the from-scratch CNN encoder (perception=false, encoder, encoder_patches) was removed after "
               "issue 22's trials; the frozen pretrained encoder is the only one")


# Keys of levers that lost their trials and were removed: key -> (the value that trained exactly
# as gtajax does now, why it went, the last commit that has it). A run's config.yaml may name one
# at that value (it is dropped); at any other value the run is not one this gtajax can read.
REMOVED_LEVERS = {
    "stop_pos_weight": (1.0, "the Stop head's weight on its positive steps lost issue 22's trials S0 and S1 "
                             "(experiments/results/trials.md)", "390041f"),
    "absent_share": (0.0, "weighting Semi-75's teacher-absent samples 3x in the PPO loss (absent_share=0.5) lost "
                          "issue 22's trial U2: +1.0 point without the teacher, -4.9 with it "
                          "(experiments/results/trials.md)", "60ce4f2"),
    "teacher_input": ("gru", "feeding the teacher flag to the backbone after the GRU (teacher_input=backbone) lost "
                             "issue 22's trial LF2: -0.1 point without the teacher, -7.8 with it "
                             "(experiments/results/trials.md)", "5018941"),
    "mask_into_presence": (False, "merging the teacher's mask into the encoder's target-presence map "
                                  "(mask_into_presence=true) lost issue 22's trial MP2: +1.0 point without the "
                                  "teacher, -13.8 with it (experiments/results/trials.md)", "db566d5"),
    "stop_blind_coef": (0.0, "replaying the Stop head's lesson without the teacher (stop_blind_coef=0.5) lost "
                             "issue 22's trial SB2: +1.0 point without the teacher, -4.2 with it "
                             "(experiments/results/trials.md)", "1ed0cc3"),
    "blind_pg_coef": (0.0, "a policy gradient for the teacher-absent policy on the teacher-present steps "
                           "(blind_pg_coef > 0) lost issue 22's trials BP2 and BP2v: both collapsed within 2.6M steps "
                           "(experiments/results/trials.md)", "9052293"),
    "goal_aux_coef": (0.0, "a head learning the geodesic distance to the goal (goal_aux_coef=0.5, with goal_blind) lost "
                           "issue 22's trial GB2: -0.7 point without the teacher, -4.4 with it "
                           "(experiments/results/trials.md)", "a4326c1"),
    "goal_blind": (False, "teaching the goal-distance and Stop heads without the teacher (goal_blind=true) lost issue "
                          "22's trial GB2 (experiments/results/trials.md)", "a4326c1"),
    "value_split": (False, "a second value head for the teacher-absent steps (value_split=true) lost issue 22's trial "
                           "VS2: -0.6 point without the teacher, -6.7 with it (experiments/results/trials.md)", "57156fd"),
}


def _neutral_removed(k, v) -> bool:
    """Whether ``k`` is a removed lever at its neutral value: a run that trained as today's does."""
    return k in REMOVED_LEVERS and v == REMOVED_LEVERS[k][0]


def drop_removed_keys(d: dict) -> dict:
    cnn = d["perception"] is not True if "perception" in d else ("encoder" in d or "encoder_patches" in d)
    if cnn:
        raise UserError(f"this run was trained with the from-scratch CNN encoder, which this gtajax cannot read: "
                        f"{REMOVED_WHY} (read it with gtajax at commit c31e7e0 or older)")
    for k, (_, why, last) in REMOVED_LEVERS.items():
        if k in d and not _neutral_removed(k, d[k]):
            raise UserError(f"this run was trained with {k}={d[k]!r}, which this gtajax no longer has: {why} "
                            f"(read it with gtajax at commit {last} or older)")
    return {k: v for k, v in d.items() if k not in REMOVED_KEYS and k not in REMOVED_LEVERS}


def make_config(d: dict, where: str = ""):
    """A :class:`TrainConfig` from typed values: each checked against its key's type (one line
    naming the key otherwise), the rest defaulted."""
    hints = typing.get_type_hints(TrainConfig)
    unknown = sorted(set(d) - set(hints))
    if unknown:
        raise UserError(f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}{where}; "
                        "see --help")
    return TrainConfig(**{k: check_value(k, v, hints[k], where) for k, v in d.items()})


def config_from_dict(d: dict, where: str = ""):
    """A :class:`TrainConfig` from a plain dict (a run's ``config.yaml``): missing keys take their
    defaults (:data:`LEGACY_DEFAULTS` for keys newer than the file), strings are literal; a value
    of the wrong type is a ``UserError``."""
    d = drop_removed_keys(d)
    d = {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in d}, **d}
    return make_config(d, where)


def config_dict(cfg) -> dict:
    """The plain dict of a configuration (lists as lists) that ``config.yaml`` holds."""
    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in dataclasses.asdict(cfg).items()}


def norm(v):
    """Lists and tuples alike (a value from YAML against one from the command line)."""
    return [norm(x) for x in v] if isinstance(v, (list, tuple)) else v


def run_identity(d: dict) -> dict:
    """The keys that make a run (not VOLATILE, not the process's), a key missing from ``d`` (a
    config written before that key existed) taking the value that run trained with
    (:data:`LEGACY_DEFAULTS`, as :func:`config_from_dict` reads it) or else its default: two
    configurations with equal identities train the same numbers."""
    if d.get("perception") is True:  # a frozen-encoder run written before the removed keys went
        d = {k: v for k, v in d.items() if k not in REMOVED_KEYS}
    d = {k: v for k, v in d.items() if not _neutral_removed(k, v)}
    full = {**config_dict(TrainConfig()), **LEGACY_DEFAULTS, **d}
    return {k: norm(v) for k, v in full.items() if k not in VOLATILE_KEYS and k not in PROCESS_KEYS}
