"""Train a GTA agent with PPO: ``python -m gtajax.train curriculum=semi25 key=value …``.

Every key of :class:`gtajax.learn.trainer.TrainConfig` may be given as ``key=value`` (the one
dialect of every gtajax command, :mod:`gtajax.cli`; lists as ``kitchens=kitchen_06,kitchen_01``,
brackets optional); ``--help`` lists them with defaults and meanings.

Values are literal: ``out='/x/run_${x}'`` is that path (no interpolation), a ``str`` key takes the
text as typed, and an ``int`` key takes an integral float (``total_steps=1e6``).

Run folder (``out``, default ``runs/<curriculum>-s<seed>``):

- ``config.yaml``   the resolved configuration (written first, before the kitchens are built);
- ``metrics.jsonl`` one JSON line per logged update (env steps, SPS, losses, entropy, approx_kl,
  SR/SPL/ask % and λ statistics over the episodes finished since the previous line);
- ``checkpoint.npz`` — params, Adam state, PRNG key, env state, carried obs, GRU hidden state,
  counters, and the metadata (update, config, …) in the same file (:mod:`gtajax.checkpoint`):
  one atomic unit (temporary file + ``os.replace``) written every ``checkpoint_every`` updates,
  at the end and on Ctrl-C.  ``np.load(allow_pickle=False)`` reads it; there is no pickle
  anywhere.  ``checkpoint.json`` is a readable copy of the metadata that nothing reads (a
  kill between the two writes leaves it behind; the next start repairs it).  A checkpoint
  with non-finite parameters is never written and never loaded;
- ``train.lock``    the OS lock (``flock``) of the process training in the folder
  (:mod:`gtajax.runlock`): a second training there is refused with one line naming the holder;
  a crash or kill releases it.

``resume=true`` continues the run in ``out`` from its own ``config.yaml`` (``out=X resume=true``
is enough; keys given beside it must agree with the run's, except ``quiet``,
``checkpoint_every`` and the process keys — ``cpu_devices`` and the multi-host ones), bit-for-bit:
a run killed (even by SIGKILL) and resumed ends with the same parameters and metrics lines as an
uninterrupted run (``metrics.jsonl`` lines after the checkpoint are dropped and recomputed; only
the timing fields ``time``/``sps`` differ).  A run stopped before its first checkpoint (in its
build, its compile or its first updates) resumes from update 0; a fresh start into a folder whose
config never trained starts over.  A fresh start never overwrites another run, nor a
``metrics.jsonl`` without its ``config.yaml``.

Before any work the folder is checked writable (a probe file), so a read-only place fails at
once.  Training stops at the first update whose loss statistics or parameters are not finite,
with one line naming the update, writing no checkpoint (the last good one stays).

Start-up: the first line comes at once (before JAX is imported), then one naming the run, the
kitchens (n of N, each built or read from the disk cache of built kitchens,
:mod:`gtajax.bank_cache`), the environments' initialisation and the compile — tqdm bars on a
terminal, plain lines on stdout with ``quiet=true`` or when stderr is not a terminal
(:mod:`gtajax.progress`); stderr keeps its one-line errors.

Exit codes: 0 done, 2 a user error (one line on stderr, nothing written), 3 the training diverged
(non-finite loss or parameters; one line), 130 interrupted (Ctrl-C in training: checkpoint saved;
in the start-up, build or compile: one line, nothing to save).

Speed: the process re-execs itself once with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` (huge
pages for fresh large buffers, PERFORMANCE_NOTES.md) and, on the CPU, with
``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>`` (``cpu_devices``) so the env
batch is split over the cores with ``shard_map``.  ``GTAJAX_NO_REEXEC=1`` opts out of the
re-exec (the XLA flag is then still set in-process when jax has not been imported yet).
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import typing

from gtajax import checkpoint as ckpt_lib
from gtajax import progress  # start-up lines and progress bars (no JAX)
from gtajax.atomic import atomic_write
from gtajax.checkpoint import CHECKPOINT, CHECKPOINT_META, FORMAT  # noqa: F401 - re-exported
from gtajax.cli import (UserError, check_value, check_writable, keys_help, parse_args,  # one dialect, one error type
                        reexec_with_hugepages)

EXIT_USAGE = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130
METRICS = "metrics.jsonl"
CONFIG = "config.yaml"
TIMING_KEYS = ("time", "sps")
# keys that describe this process, not the run: on resume=true they come from the command line
# (or their defaults), never from the run's config.yaml
PROCESS_KEYS = ("out", "resume", "cpu_devices", "distributed", "coordinator", "num_processes", "process_id")
# the learning metrics that must stay finite (the env's own statistics are not checked)
FINITE_METRICS = ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "grad_norm", "value_mean")


# ----------------------------------------------------------------------------- process setup
def _argv_value(argv, key):
    for a in argv:
        if a.startswith(key + "="):
            return a.split("=", 1)[1]
    return None


def _cpu_devices(argv) -> int:
    """The ``cpu_devices`` of the command line (0 = one per core; unparsable: 1, the config
    parser reports it)."""
    v = _argv_value(argv, "cpu_devices")
    try:
        return int(v) if v is not None else 0
    except ValueError:
        return 1


def _setup_process(argv) -> None:
    """Re-exec with huge pages and the host device count (see the module docstring)."""
    reexec_with_hugepages(_cpu_devices(argv), [sys.executable, "-m", "gtajax.train", *argv])


# ----------------------------------------------------------------------------- config
def print_help(file=None) -> None:
    from gtajax.learn.trainer import CURRICULA, TrainConfig

    file = sys.stdout if file is None else file
    print("usage: python -m gtajax.train curriculum=<name> [key=value ...]\n"
          "       python -m gtajax.train out=<run folder> resume=true   (continue a run with its config.yaml)\n",
          file=file)
    print("curricula: " + ", ".join(f"{k} ({m}, eta={e:g})" for k, (m, e) in CURRICULA.items()) + "\n",
          file=file)
    print(keys_help(TrainConfig), file=file)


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


def _drop_removed_keys(d: dict) -> dict:
    cnn = d["perception"] is not True if "perception" in d else ("encoder" in d or "encoder_patches" in d)
    if cnn:
        raise UserError(f"this run was trained with the from-scratch CNN encoder, which this gtajax cannot read: "
                        f"{REMOVED_WHY} (read it with gtajax at commit c31e7e0 or older)")
    return {k: v for k, v in d.items() if k not in REMOVED_KEYS}


def _make_config(d: dict, where: str = ""):
    """A :class:`TrainConfig` from typed values: each checked against its key's type (one line
    naming the key otherwise), the rest defaulted."""
    from gtajax.learn.trainer import TrainConfig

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
    d = _drop_removed_keys(d)
    d = {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in d}, **d}
    return _make_config(d, where)


def parse_config(argv):
    """``key=value`` arguments (:mod:`gtajax.cli`'s one dialect) -> TrainConfig (raises
    UserError with one line)."""
    from gtajax.learn.trainer import TrainConfig

    given = parse_args(argv, TrainConfig, refuse=dict.fromkeys(REMOVED_KEYS, REMOVED_WHY))
    cfg = _make_config(given)
    if not cfg.out:
        cfg.out = os.path.join("runs", f"{cfg.curriculum}-s{cfg.seed}")
    return cfg


def given_keys(argv) -> set[str]:
    return {a.split("=", 1)[0].split(".")[0] for a in argv if "=" in a}


def resolve_config(argv):
    """The configuration a command line means: ``parse_config``; with ``resume=true`` the run's
    own ``config.yaml`` (or, without one, its checkpoint's config), where each key given beside
    ``resume=true`` must agree with the run's (``UserError`` otherwise) except the
    :data:`VOLATILE` ones, which the command line sets."""
    cfg = parse_config(argv)
    return resume_config(cfg, given_keys(argv)) if cfg.resume else cfg


def _read_yaml(path: str):
    import yaml

    try:
        with open(path) as f:
            return yaml.safe_load(f)
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as e:
        raise UserError(f"unreadable {path}: {type(e).__name__}") from None


def _norm(v):
    return [_norm(x) for x in v] if isinstance(v, (list, tuple)) else v


def resume_config(cfg, given: set[str]):
    import dataclasses

    from gtajax.learn.trainer import TrainConfig, VOLATILE_KEYS

    out = cfg.out
    cfg_path = os.path.join(out, CONFIG)
    if os.path.isfile(cfg_path):
        saved, source = _read_yaml(cfg_path), cfg_path
    else:
        meta = ckpt_lib.read_meta(out) if os.path.isdir(out) else None
        if meta is None:
            why = "does not exist" if not os.path.exists(out) else f"holds no run (no {CONFIG}, no {CHECKPOINT})"
            raise UserError(f"resume=true but {out!r} {why}")
        saved, source = meta.get("config"), os.path.join(out, CHECKPOINT)
    if not isinstance(saved, dict):
        raise UserError(f"resume=true but {source} is not a gtajax run configuration")
    saved = _drop_removed_keys(saved)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(saved) - known)
    if unknown:
        raise UserError(f"resume=true but {source} has keys this gtajax does not know ({', '.join(unknown)}): "
                        "it was written by another version")
    run_cfg = config_from_dict(saved, f" in {source}")
    skip = set(VOLATILE_KEYS) | set(PROCESS_KEYS)
    diffs = [f"{k}={_norm(getattr(cfg, k))!r} given, the run has {_norm(getattr(run_cfg, k))!r}"
             for k in sorted(given) if k in known and k not in skip
             and _norm(getattr(cfg, k)) != _norm(getattr(run_cfg, k))]
    if diffs:
        raise UserError(f"resume=true but {out!r} holds a different run ({'; '.join(diffs[:3])}"
                        f"{' …' if len(diffs) > 3 else ''}; from {source}): leave those keys out to continue it, "
                        "or choose another out")
    for k in known & (set(VOLATILE_KEYS) | set(PROCESS_KEYS)):
        if k in given or k in PROCESS_KEYS:
            setattr(run_cfg, k, getattr(cfg, k))
    return run_cfg


def config_dict(cfg) -> dict:
    import dataclasses

    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in dataclasses.asdict(cfg).items()}


def _identity(d: dict) -> dict:
    """The keys that make a run (not VOLATILE), a key missing from ``d`` (a config written before
    that key existed) taking its default."""
    from gtajax.learn.trainer import TrainConfig, VOLATILE_KEYS

    if d.get("perception") is True:  # a frozen-encoder run written before the removed keys went
        d = {k: v for k, v in d.items() if k not in REMOVED_KEYS}
    full = {**config_dict(TrainConfig()), **d}
    return {k: _norm(v) for k, v in full.items() if k not in VOLATILE_KEYS and k not in PROCESS_KEYS}


def _diff(a: dict, b: dict) -> str:
    keys = sorted(set(a) | set(b))
    diffs = [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]
    return "; ".join(diffs[:3]) + (" …" if len(diffs) > 3 else "")


# ----------------------------------------------------------------------------- run folder files
save_checkpoint = ckpt_lib.save_checkpoint
load_checkpoint = ckpt_lib.load_checkpoint


def _json_float(x):
    x = float(x)
    return None if not math.isfinite(x) else x


def read_metrics(out: str) -> list[dict]:
    path = os.path.join(out, METRICS)
    if not os.path.exists(path):
        return []
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    break  # a line cut by a kill
    return rows


def _inspect(cfg, cfgd) -> tuple[str, object]:
    """What the run folder allows (read-only): ``("fresh", None)`` a new run; ``("restart",
    None)`` this run's config and no checkpoint (interrupted before its first one, or never
    trained): start from update 0; ``("replace", None)`` another run's config that never logged
    an update: overwrite it; ``("resume", (arrays, meta))``.  ``UserError`` otherwise."""
    out = cfg.out
    cfg_path, ck_path, m_path = (os.path.join(out, n) for n in (CONFIG, CHECKPOINT, METRICS))
    has_cfg, has_ck = os.path.exists(cfg_path), os.path.exists(ck_path)
    on_disk = _read_yaml(cfg_path) if has_cfg else None
    if has_cfg and not isinstance(on_disk, dict):
        raise UserError(f"{cfg_path} is not a gtajax run configuration; choose another out")
    same = has_cfg and _identity(on_disk) == _identity(cfgd)
    differs = f"{out!r} holds a different run ({_diff(_identity(on_disk), _identity(cfgd))})" if has_cfg else ""
    logged = len(read_metrics(out))
    if cfg.resume:
        if has_cfg and not same:
            raise UserError(f"resume=true but {differs}; choose another out")
        if not has_cfg and not has_ck:
            raise UserError(f"resume=true but {out!r} holds no run (no {CONFIG}, no {CHECKPOINT})")
        if not has_ck:
            return "restart", None
        ckpt = load_checkpoint(out)
        saved = ckpt[1].get("config")
        if not isinstance(saved, dict) or _identity(saved) != _identity(cfgd):
            raise UserError(f"resume=true but the checkpoint in {out!r} is of a different run "
                            f"({_diff(_identity(saved if isinstance(saved, dict) else {}), _identity(cfgd))})")
        return "resume", ckpt
    if has_ck:
        if same:
            raise UserError(f"{out!r} already holds this run; pass resume=true to continue it or choose another out")
        raise UserError((differs or f"{out!r} holds a run's {CHECKPOINT} but no {CONFIG}") + "; choose another out")
    if has_cfg:
        if logged:
            if same:
                raise UserError(f"{out!r} already holds this run ({logged} updates logged, no checkpoint yet); "
                                "pass resume=true to start it over from update 0, or choose another out")
            raise UserError(f"{differs}; choose another out")
        return ("restart" if same else "replace"), None  # a config that never trained: nothing to lose
    if os.path.exists(m_path) and os.path.getsize(m_path) > 0:
        raise UserError(f"{out!r} holds a {METRICS} but no {CONFIG}: not a run gtajax wrote; choose another out "
                        "(nothing was changed)")
    return "fresh", None


# ----------------------------------------------------------------------------- the run
class _Interrupt:
    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


def _fmt_steps(n):
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.1f}k"


def _init_distributed(jax, cfg) -> None:
    """``jax.distributed.initialize`` for multi-host runs (README, "More than one machine")."""
    kw = {}
    if cfg.coordinator:
        kw["coordinator_address"] = cfg.coordinator
    if cfg.num_processes > 0:
        kw["num_processes"] = cfg.num_processes
    if cfg.process_id >= 0:
        kw["process_id"] = cfg.process_id
    # CPU hosts need a collectives library for cross-process all-reduces (GPUs use NCCL anyway)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(**kw)
    except (ValueError, RuntimeError) as e:
        raise UserError(f"distributed=true: jax.distributed.initialize failed: {str(e).splitlines()[0]}") from None


_PHASE = {"now": "setup"}
PHASES = {"setup": "start-up", "build": "the kitchen build", "compile": "compilation", "training": "training"}


def _phase(name: str) -> None:
    """Enter a start-up phase (named by a Ctrl-C there); ``GTAJAX_DEBUG_SIGINT_AT_PHASE=<name>``
    makes the process send itself SIGINT as the phase begins (deterministic tests)."""
    _PHASE["now"] = name
    if os.environ.get("GTAJAX_DEBUG_SIGINT_AT_PHASE") == name:
        os.kill(os.getpid(), signal.SIGINT)


def _all_finite_fn():
    import jax
    import jax.numpy as jnp

    @jax.jit
    def all_finite(tree):
        leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
        return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)

    return all_finite


def run(cfg) -> int:
    import numpy as np

    import jax

    from gtajax import compile_cache
    from gtajax.learn import trainer as T
    from gtajax.runlock import RunLock

    _phase("setup")
    xla_cache = compile_cache.enable()
    cfgd = config_dict(cfg)
    out = cfg.out
    if cfg.distributed:
        _init_distributed(jax, cfg)
    devices = jax.devices()
    # multi-host: every process runs this same program (SPMD); process 0 alone writes the run folder
    is_main = jax.process_index() == 0
    # start-up lines and the build/compile progress: a bar on a terminal, plain lines on stdout
    # when quiet=true or stderr is not a terminal (gtajax.progress); stderr keeps its one-line errors
    progress.configure(quiet=cfg.quiet, enabled=is_main)
    progress.say(f"gtajax.train: {cfg.curriculum}, {_fmt_steps(cfg.total_steps)} steps, {cfg.num_envs} envs on "
                 f"{len(devices)} {devices[0].platform} device(s); run folder {out!r}; "
                 f"compile cache {xla_cache or 'off'}")
    try:
        T.check_config(cfg, len(devices))
        T.policy_config(cfg, T.env_config(cfg))  # cheap checks of the env and policy keys, before any work
    except T.ConfigError as e:
        raise UserError(str(e)) from None

    # ---- the run folder: validated (read-only), then locked and validated again
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError(f"out={out!r} exists and is not a folder")
    if is_main:
        check_writable(out, f"out={out!r}")
    _inspect(cfg, cfgd)
    lock, created = None, False
    if is_main:
        created = not os.path.isdir(out)
        try:
            os.makedirs(out, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create out={out!r}: {e.strerror}") from None
        lock = RunLock(out).acquire()
    try:
        return _run_locked(cfg, cfgd, devices, is_main, created, np, jax, T)
    finally:
        if lock is not None:
            lock.release()


def _run_locked(cfg, cfgd, devices, is_main, created, np, jax, T) -> int:
    """The run in its locked folder: the folder's files, the build, the state (restored or new),
    the compile, then the training loop (:class:`_Loop`)."""
    out = cfg.out
    kind, ckpt = _inspect(cfg, cfgd)  # again: another process may have written before we locked
    if is_main:
        ckpt_lib.remove_stale_tmp(out)
    num_updates = cfg.total_steps // (cfg.num_envs * cfg.num_steps)
    start_update = int(ckpt[1]["update"]) if ckpt is not None else 0
    if ckpt is not None:
        if is_main:
            _repair_meta_copy(out, ckpt[1])
        if start_update >= num_updates:
            print(f"run in {out!r} is already finished ({start_update} updates)")
            return 0
    wrote = _prepare_folder(cfg, cfgd, kind, ckpt is not None, start_update) if is_main else []

    _phase("build")
    t_build = time.perf_counter()
    tr = _build(cfg, devices, is_main, wrote, created, T)
    state, window = _restore_or_init(cfg, tr, ckpt, len(devices), np, jax, T)
    build_s = time.perf_counter() - t_build

    _phase("compile")
    t0 = time.perf_counter()
    with progress.phase("compiling the update", done="compiled"):
        update = tr.update.lower(state, tr.env_params).compile()
    compile_s = time.perf_counter() - t0
    loop = _Loop(cfg, cfgd, tr, len(devices), is_main, start_update, ckpt is not None, window, np, jax, T)
    return loop.run(state, update, build_s, compile_s)


def _repair_meta_copy(out: str, meta: dict) -> None:
    """checkpoint.json is the npz's readable copy: rewrite it when a kill left it behind."""
    try:
        with open(os.path.join(out, CHECKPOINT_META)) as f:
            copy_ok = json.load(f) == meta
    except (OSError, ValueError):
        copy_ok = False
    if not copy_ok:
        ckpt_lib.write_meta_copy(out, meta)


def _prepare_folder(cfg, cfgd, kind: str, resuming: bool, start_update: int) -> list[str]:
    """The main process's files before the build: a resumed run's metrics cut back to its
    checkpoint; a new run's config.yaml (first: a run killed in its build or compile can be
    resumed, from update 0) and empty metrics. Returns the files a new run created."""
    import yaml

    out, cfg_path = cfg.out, os.path.join(cfg.out, CONFIG)
    if resuming:  # drop metrics lines past the checkpoint (they will be recomputed)
        rows = [r for r in read_metrics(out) if int(r.get("update", 0)) <= start_update]
        atomic_write(os.path.join(out, METRICS), lambda f: f.write("".join(json.dumps(r) + "\n" for r in rows).encode()))
        return []
    wrote = []
    if kind == "restart":
        print(f"note: {out!r} holds no checkpoint yet: starting its run from update 0", file=sys.stderr)
    elif kind == "replace":
        print(f"note: replacing the {CONFIG} of a run in {out!r} that never trained", file=sys.stderr)
    else:
        wrote = [cfg_path, os.path.join(out, METRICS)]
    atomic_write(cfg_path, lambda f: f.write(yaml.safe_dump(cfgd, sort_keys=False).encode()))
    atomic_write(os.path.join(out, METRICS), lambda f: None)
    return wrote


def _build(cfg, devices, is_main, wrote, created, T):
    """The trainer (the kitchen bank: gtajax.bank_cache, progress per kitchen). A new run that
    cannot be built leaves nothing behind."""
    try:
        return T.make_train(cfg, devices)
    except (T.ConfigError, UserError) as e:
        if is_main:
            for path in wrote:
                if os.path.exists(path):
                    os.remove(path)
            if created:  # the folder is this process's own: the lock file goes with it
                from gtajax.runlock import LOCK

                try:
                    os.remove(os.path.join(cfg.out, LOCK))
                    os.rmdir(cfg.out)
                except OSError:
                    pass
        raise UserError(str(e)) from None


def _restore_or_init(cfg, tr, ckpt, num_devices, np, jax, T):
    """``(state, metrics window)``: the checkpoint's, placed on the devices, or a new run's."""
    window = {k: np.float64(0.0) for k in T.WINDOW_KEYS}
    if ckpt is None:
        with progress.phase("initialising the environments", done="initialised"):
            return tr.init(jax.random.PRNGKey(cfg.seed)), window
    arrays, meta = ckpt
    state_np = {k[len("train/"):]: v for k, v in arrays.items() if k.startswith("train/")}
    try:
        state_host = T.unflatten_state(tr.state_shape, state_np)
    except T.ConfigError as e:
        raise UserError(f"checkpoint in {cfg.out!r} does not fit this configuration: {e}") from None
    for k in T.WINDOW_KEYS:
        if f"window/{k}" in arrays:
            window[k] = np.float64(arrays[f"window/{k}"])
    if meta.get("devices") != num_devices:
        print(f"warning: checkpoint was written with {meta.get('devices')} devices, resuming on "
              f"{num_devices}: the continuation is valid but not bit-identical", file=sys.stderr)
    return tr.place(state_host), window


class _Loop:
    """The training loop: one compiled update per iteration, then the checks (a non-finite loss or
    parameter stops the run before any log line or checkpoint), the metrics line every
    ``log_every`` updates, the checkpoint every ``checkpoint_every`` (and at the end, and on
    Ctrl-C)."""

    def __init__(self, cfg, cfgd, tr, num_devices, is_main, start_update, resumed, window, np, jax, T):
        self.cfg, self.cfgd, self.tr, self.num_devices, self.is_main = cfg, cfgd, tr, num_devices, is_main
        self.start_update, self.window, self.np, self.jax, self.T = start_update, window, np, jax, T
        self.last_saved = start_update if resumed else None  # the update of the newest checkpoint
        self.recent_sr = float("nan")
        self.all_finite = _all_finite_fn()
        self.bar = None

    def diverged(self, u, what) -> int:
        kept = (f"the last good checkpoint (update {self.last_saved}) is kept" if self.last_saved is not None
                else "no checkpoint had been written yet")
        print(f"\nerror: training diverged at update {u}: non-finite {what}; stopped without writing a "
              f"checkpoint; in {self.cfg.out!r} {kept} (a smaller lr or max_grad_norm may help)", file=sys.stderr)
        return EXIT_DIVERGED

    def checkpoint(self, u, state, finished=False) -> None:
        np, tr = self.np, self.tr
        # host_array gathers env shards from every host (a collective: all processes call it)
        arrays = {f"train/{k}": self.T.host_array(v) for k, v in self.T.flatten_state(state).items()}
        if not self.is_main:
            return
        arrays.update({f"window/{k}": np.asarray(v, np.float64) for k, v in self.window.items()})
        meta = {"format": FORMAT, "update": u, "env_steps": u * tr.steps_per_update,
                "num_updates": tr.num_updates, "finished": finished, "devices": self.num_devices,
                "config": self.cfgd, "jax": self.jax.__version__, "embeddings": "gtajax/env/data/language_table.npz"}
        save_checkpoint(self.cfg.out, arrays, meta)
        self.last_saved = u

    def log(self, done_u, m, metrics_f) -> None:
        """The metrics line of the window that ends with update ``done_u``; the bar or the line."""
        np, tr = self.np, self.tr
        steps = done_u * tr.steps_per_update
        now = time.perf_counter()
        sps = (steps - self.steps_last) / max(now - self.t_last, 1e-9)
        self.t_last, self.steps_last = now, steps
        summ = self.T.summarize(self.window)
        row = {"update": done_u, "env_steps": steps, "time": now - self.t_run, "sps": sps}
        for k in ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac",
                  "grad_norm", "lr", "value_mean"):
            row[k] = _json_float(m[k])
        if "stop_aux_loss" in m:  # the Stop head's BCE (stop_aux_coef > 0)
            row["stop_aux_loss"] = _json_float(m["stop_aux_loss"])
        row["reward_mean"] = _json_float(m["reward_sum"] / tr.steps_per_update)
        row["lambda_step_mean"] = _json_float(m["lambda_step_sum"] / tr.steps_per_update)
        row.update({k: _json_float(v) for k, v in summ.items()})
        row["episodes"] = int(self.window["episodes"])
        metrics_f.write(json.dumps(row) + "\n")
        metrics_f.flush()
        self.window = {k: np.float64(0.0) for k in self.T.WINDOW_KEYS}
        if summ["episodes"]:
            self.recent_sr = summ["sr"]
        ent, kl = float(m["entropy"]), float(m["approx_kl"])
        if self.bar is not None:
            self.bar.set_postfix_str(f"sps={sps / 1e3:.1f}k sr={self.recent_sr:.3f} ask={summ['ask_pct']:.1f}% "
                                     f"ent={ent:.2f}", refresh=False)
        elif self.is_main:
            eta = (tr.num_updates * tr.steps_per_update - steps) / max(sps, 1e-9)
            print(f"update {done_u}/{tr.num_updates} steps {_fmt_steps(steps)} sps {sps:,.0f} "
                  f"sr {self.recent_sr:.3f} ask {summ['ask_pct']:.1f}% ent {ent:.3f} "
                  f"kl {kl:.4f} eta {eta / 60:.1f} min", flush=True)

    def step_ok(self, done_u, state, m):
        """None, or the exit status of a run that diverged at this update."""
        np, T = self.np, self.T
        bad = [k for k in FINITE_METRICS if k in m and not np.isfinite(np.asarray(m[k])).all()]
        if bad:
            return self.diverged(done_u, "loss statistics (" + ", ".join(bad) + ")")
        if not bool(T.host_array(self.all_finite((state.params, state.opt)))):
            return self.diverged(done_u, "parameters")
        return None

    def run(self, state, update, build_s, compile_s) -> int:
        cfg, tr, np = self.cfg, self.tr, self.np
        interrupt = _Interrupt()
        old_handler = signal.signal(signal.SIGINT, interrupt)
        _phase("training")
        # test hooks: the process sends itself SIGKILL / SIGINT right after update N (logged and
        # checkpointed as usual), which makes kill-and-resume tests deterministic
        kill_at = int(os.environ.get("GTAJAX_DEBUG_SIGKILL_AT_UPDATE", "0"))
        sigint_at = int(os.environ.get("GTAJAX_DEBUG_SIGINT_AT_UPDATE", "0"))
        total = tr.num_updates * tr.steps_per_update
        if self.is_main and not cfg.quiet:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=self.start_update * tr.steps_per_update, unit="step",
                            unit_scale=True, dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
        elif self.is_main:
            print(f"{tr.num_updates} updates of {tr.steps_per_update} steps on {self.num_devices} device(s); "
                  f"build {build_s:.1f}s, compile {compile_s:.1f}s", flush=True)
        metrics_f = open(os.path.join(cfg.out, METRICS), "a") if self.is_main else open(os.devnull, "w")
        self.t_run = time.perf_counter()
        self.t_last, self.steps_last = self.t_run, self.start_update * tr.steps_per_update
        try:
            for u in range(self.start_update, tr.num_updates):
                state, m = update(state, tr.env_params)
                m = self.jax.tree.map(self.T.host_array, m)
                done_u = u + 1
                stop = self.step_ok(done_u, state, m)
                if stop is not None:
                    return stop
                for k in self.T.WINDOW_KEYS:
                    self.window[k] += np.float64(m[k])
                if done_u % cfg.log_every == 0 or done_u == tr.num_updates:
                    self.log(done_u, m, metrics_f)
                if self.bar is not None:
                    self.bar.update(tr.steps_per_update)
                if sigint_at and done_u == sigint_at:
                    os.kill(os.getpid(), signal.SIGINT)
                last = done_u == tr.num_updates
                if last or done_u % cfg.checkpoint_every == 0 or interrupt.requested:
                    self.checkpoint(done_u, state, finished=last)
                if kill_at and done_u == kill_at:
                    os.kill(os.getpid(), signal.SIGKILL)
                if interrupt.requested and not last:
                    print(f"\ninterrupted: checkpoint of update {done_u} saved in {cfg.out!r}; "
                          "continue with resume=true", file=sys.stderr)
                    return EXIT_INTERRUPTED
        except KeyboardInterrupt:
            print(f"\ninterrupted again: stopped without saving (the last checkpoint in {cfg.out!r} is intact)",
                  file=sys.stderr)
            return EXIT_INTERRUPTED
        finally:
            metrics_f.close()
            if self.bar is not None:
                self.bar.close()
            signal.signal(signal.SIGINT, old_handler)
        wall = time.perf_counter() - self.t_run
        done_steps = (tr.num_updates - self.start_update) * tr.steps_per_update
        print(f"done: {tr.num_updates} updates, {_fmt_steps(total)} steps in {wall:.1f}s "
              f"({done_steps / max(wall, 1e-9):,.0f} steps/s; compile {compile_s:.1f}s); run folder {cfg.out!r}",
              file=sys.stderr if not cfg.quiet else sys.stdout)
        return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print_help()
        return 0
    _PHASE["now"] = "setup"
    mode = progress.mode_setting()  # run() sets the command's own; restored for in-process callers
    try:
        cfg = resolve_config(argv)
        return run(cfg)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        phase = _PHASE["now"]
        what = ("the last checkpoint is intact" if phase == "training" else
                "nothing was trained yet; a run folder it made continues with resume=true")
        print(f"\ninterrupted (Ctrl-C) during {PHASES.get(phase, phase)}: stopped; {what}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        progress.set_mode(mode)


START_MARK = "GTAJAX_TRAIN_STARTED"  # set for the re-exec'ed process: the start line is printed once


def _start_line(argv) -> None:
    """The first line, printed before JAX is imported (within a second of the command), on stdout
    (stderr stays for one-line errors); once, not again by the re-exec'ed process."""
    if os.environ.pop(START_MARK, None) == "1":
        return
    if any(a in ("-h", "--help", "help") for a in argv):
        return
    print(f"gtajax.train: starting (pid {os.getpid()}): loading JAX, then the kitchens and the compile",
          flush=True)
    os.environ[START_MARK] = "1"  # inherited by the re-exec (and only by it: popped there)


if __name__ == "__main__":
    try:
        _start_line(sys.argv[1:])
        _setup_process(sys.argv[1:])
        os.environ.pop(START_MARK, None)  # no re-exec happened: nothing to pass on
        sys.exit(main())
    except KeyboardInterrupt:  # during the imports of the re-exec'ed process
        print("\ninterrupted (Ctrl-C) during start-up: stopped", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
