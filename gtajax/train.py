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
pages for fresh large buffers, docs/performance_notes.md) and, on the CPU, with
``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>`` (``cpu_devices``) so the env
batch is split over the cores with ``shard_map``.  ``GTAJAX_NO_REEXEC=1`` opts out of the
re-exec (the XLA flag is then still set in-process when jax has not been imported yet).
"""
from __future__ import annotations

import dataclasses
import os
import sys

# nothing here imports JAX: the first line and --help come at once (JAX loads in main, below)
from gtajax import checkpoint as ckpt_lib
from gtajax import progress
from gtajax.checkpoint import CHECKPOINT
from gtajax.cli import EXIT_INTERRUPTED, UserError, keys_help, parse_args, reexec_with_hugepages
from gtajax.cli import print_help as cli_print_help
from gtajax.learn.config import (CURRICULA, PROCESS_KEYS, REMOVED_KEYS, REMOVED_LEVERS, REMOVED_WHY, VOLATILE_KEYS,
                                 ConfigError, TrainConfig, check_config, config_from_dict, drop_removed_keys,
                                 make_config, norm)
from gtajax.run.folder import CONFIG, read_yaml
from gtajax.run.provenance import command_line

EXIT_USAGE = 2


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
def print_help() -> None:
    cli_print_help("usage: python -m gtajax.train curriculum=<name> [key=value ...]\n"
                   "       python -m gtajax.train out=<run folder> resume=true   (continue a run with its config.yaml)\n\n"
                   "curricula: " + ", ".join(f"{k} ({m}, eta={e:g})" for k, (m, e) in CURRICULA.items()) + "\n\n"
                   + keys_help(TrainConfig))


def parse_config(argv):
    """``key=value`` arguments (:mod:`gtajax.cli`'s one dialect) -> TrainConfig (raises
    UserError with one line)."""
    refuse = {**dict.fromkeys(REMOVED_KEYS, REMOVED_WHY), **{k: why for k, (_, why, _) in REMOVED_LEVERS.items()}}
    given = parse_args(argv, TrainConfig, refuse=refuse)
    cfg = make_config(given)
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


def resume_config(cfg, given: set[str]):
    out = cfg.out
    cfg_path = os.path.join(out, CONFIG)
    if os.path.isfile(cfg_path):
        saved, source = read_yaml(cfg_path), cfg_path
    else:
        meta = ckpt_lib.read_meta(out) if os.path.isdir(out) else None
        if meta is None:
            why = "does not exist" if not os.path.exists(out) else f"holds no run (no {CONFIG}, no {CHECKPOINT})"
            raise UserError(f"resume=true but {out!r} {why}")
        saved, source = meta.get("config"), os.path.join(out, CHECKPOINT)
    if not isinstance(saved, dict):
        raise UserError(f"resume=true but {source} is not a gtajax run configuration")
    saved = drop_removed_keys(saved)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(saved) - known)
    if unknown:
        raise UserError(f"resume=true but {source} has keys this gtajax does not know ({', '.join(unknown)}): "
                        "it was written by another version")
    run_cfg = config_from_dict(saved, f" in {source}")
    skip = set(VOLATILE_KEYS) | set(PROCESS_KEYS)
    diffs = [f"{k}={norm(getattr(cfg, k))!r} given, the run has {norm(getattr(run_cfg, k))!r}"
             for k in sorted(given) if k in known and k not in skip
             and norm(getattr(cfg, k)) != norm(getattr(run_cfg, k))]
    if diffs:
        raise UserError(f"resume=true but {out!r} holds a different run ({'; '.join(diffs[:3])}"
                        f"{' …' if len(diffs) > 3 else ''}; from {source}): leave those keys out to continue it, "
                        "or choose another out")
    for k in known & (set(VOLATILE_KEYS) | set(PROCESS_KEYS)):
        if k in given or k in PROCESS_KEYS:
            setattr(run_cfg, k, getattr(cfg, k))
    return run_cfg


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print_help()
        return 0
    progress.enter_phase("setup")
    mode = progress.mode_setting()  # run() sets the command's own; restored for in-process callers
    try:
        cfg = resolve_config(argv)
        try:
            check_config(cfg, 1)  # the value checks that need no JAX (the device count's come in run)
        except ConfigError as e:
            raise UserError(str(e)) from None
        # the one deferred import: the training run loads JAX, after the first line and the
        # configuration's checks (a user's mistake is reported without waiting for JAX)
        from gtajax.run.loop import run

        return run(cfg, command_line("gtajax.train", argv))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        phase = progress.current_phase()
        what = ("the last checkpoint is intact" if phase == "training" else
                "nothing was trained yet; a run folder it made continues with resume=true")
        print(f"\ninterrupted (Ctrl-C) during {progress.PHASES.get(phase, phase)}: stopped; {what}", file=sys.stderr)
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
