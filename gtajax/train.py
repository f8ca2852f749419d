"""Train a GTA agent with PPO: ``python -m gtajax.train curriculum=semi25 key=value …``.

Every key of :class:`gtajax.learn.trainer.TrainConfig` may be given as ``key=value`` (omegaconf
dotlist; lists as ``kitchens=[kitchen_06]``); ``--help`` lists them with defaults and meanings.

Run folder (``out``, default ``runs/<curriculum>-s<seed>``):

- ``config.yaml``   the resolved configuration;
- ``metrics.jsonl`` one JSON line per logged update (env steps, SPS, losses, entropy, approx_kl,
  SR/SPL/ask % and λ statistics over the episodes finished since the previous line);
- ``checkpoint.npz`` (+ ``checkpoint.json``, the same metadata readable) — params, Adam state,
  PRNG key, env state, carried obs, GRU hidden state, counters and the config, written
  atomically (temporary file + ``os.replace``) every ``checkpoint_every`` updates, at the end and
  on Ctrl-C.  ``np.load(allow_pickle=False)`` reads it; there is no pickle anywhere.

``resume=true`` continues bit-for-bit: a run killed (even by SIGKILL) and resumed ends with the
same parameters and metrics lines as an uninterrupted run (``metrics.jsonl`` lines after the
checkpoint are dropped and recomputed; only the timing fields ``time``/``sps`` differ).

Exit codes: 0 done, 2 a user error (one line on stderr, nothing written), 130 interrupted
(checkpoint saved).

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

from gtajax.cli import UserError, reexec_with_hugepages  # one user-error type for every command

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
CHECKPOINT = "checkpoint.npz"
CHECKPOINT_META = "checkpoint.json"
METRICS = "metrics.jsonl"
CONFIG = "config.yaml"
FORMAT = "gtajax-train-checkpoint-v1"
TIMING_KEYS = ("time", "sps")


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
    file = sys.stdout if file is None else file
    from gtajax.learn.trainer import CURRICULA, config_help

    print("usage: python -m gtajax.train curriculum=<name> [key=value ...]\n", file=file)
    print("curricula: " + ", ".join(f"{k} ({m}, eta={e:g})" for k, (m, e) in CURRICULA.items()) + "\n",
          file=file)
    rows = config_help()
    w = max(len(r[0]) for r in rows)
    for name, typ, default, help_ in rows:
        d = json.dumps(default) if not isinstance(default, str) else repr(default)
        print(f"  {name:<{w}}  {typ:<9} default {d}\n  {'':<{w}}  {help_}", file=file)


def parse_config(argv):
    """dotlist -> TrainConfig (raises UserError with one line)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from gtajax.learn.trainer import TrainConfig

    for a in argv:
        if "=" not in a:
            raise UserError(f"bad argument {a!r}: expected key=value (see --help)")
    try:
        base = OmegaConf.structured(TrainConfig)
        merged = OmegaConf.merge(base, OmegaConf.from_dotlist(list(argv)))
        cfg = OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        key = getattr(e, "full_key", None)
        where = f" (key {key!r})" if key else ""
        raise UserError(f"bad configuration{where}: {msg}; see --help") from None
    if not cfg.out:
        cfg.out = os.path.join("runs", f"{cfg.curriculum}-s{cfg.seed}")
    return cfg


def config_dict(cfg) -> dict:
    import dataclasses

    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in dataclasses.asdict(cfg).items()}


def _identity(d: dict) -> dict:
    from gtajax.learn.trainer import VOLATILE_KEYS

    return {k: v for k, v in d.items() if k not in VOLATILE_KEYS}


def _diff(a: dict, b: dict) -> str:
    keys = sorted(set(a) | set(b))
    diffs = [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]
    return "; ".join(diffs[:3]) + (" …" if len(diffs) > 3 else "")


# ----------------------------------------------------------------------------- checkpoint files
def _atomic_write_bytes(path: str, write) -> None:
    tmp = f"{path}.tmp.{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_checkpoint(out: str, arrays: dict, meta: dict) -> None:
    import numpy as np

    payload = {f"state/{k}": np.asarray(v) for k, v in arrays.items()}
    payload["__meta__"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8)
    _atomic_write_bytes(os.path.join(out, CHECKPOINT), lambda f: np.savez(f, **payload))
    _atomic_write_bytes(os.path.join(out, CHECKPOINT_META),
                        lambda f: f.write(json.dumps(meta, indent=1, sort_keys=True).encode()))


def load_checkpoint(out: str):
    """-> (arrays dict, meta); UserError for a missing, corrupt or foreign file."""
    import zipfile

    import numpy as np

    path = os.path.join(out, CHECKPOINT)
    if not os.path.exists(path):
        raise UserError(f"resume=true but there is no checkpoint in {out!r} ({CHECKPOINT} missing)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise UserError(f"{path} is not a gtajax training checkpoint (no metadata)")
            meta = json.loads(z["__meta__"].tobytes().decode())
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise UserError(f"{path} is not a gtajax training checkpoint (format "
                                f"{meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r})")
            arrays = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
    except UserError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, UnicodeDecodeError) as e:
        raise UserError(f"corrupt checkpoint {path}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    return arrays, meta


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


def run(cfg) -> int:
    import numpy as np
    import yaml

    import jax

    from gtajax import compile_cache
    from gtajax.learn import trainer as T

    compile_cache.enable()
    cfgd = config_dict(cfg)
    out = cfg.out
    if cfg.distributed:
        _init_distributed(jax, cfg)
    devices = jax.devices()
    # multi-host: every process runs this same program (SPMD); process 0 alone writes the run folder
    is_main = jax.process_index() == 0
    try:
        T.check_config(cfg, len(devices))
    except T.ConfigError as e:
        raise UserError(str(e)) from None

    # ---- the run folder, validated before anything is written
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError(f"out={out!r} exists and is not a folder")
    cfg_path = os.path.join(out, CONFIG)
    ckpt = None
    if cfg.resume:
        if not os.path.exists(cfg_path) and not os.path.exists(os.path.join(out, CHECKPOINT)):
            raise UserError(f"resume=true but {out!r} holds no run (no {CONFIG}, no {CHECKPOINT})")
        ckpt = load_checkpoint(out)
        saved = ckpt[1].get("config", {})
        if _identity(saved) != _identity(cfgd):
            raise UserError(f"resume=true but the checkpoint in {out!r} is of a different run ({_diff(_identity(saved), _identity(cfgd))})")
        if os.path.exists(cfg_path):
            try:
                with open(cfg_path) as f:
                    on_disk = yaml.safe_load(f)
            except (OSError, yaml.YAMLError) as e:
                raise UserError(f"unreadable {cfg_path}: {type(e).__name__}") from None
            if not isinstance(on_disk, dict) or _identity(on_disk) != _identity(cfgd):
                raise UserError(f"{out!r} holds a different run (config.yaml differs: "
                                f"{_diff(_identity(on_disk or {}), _identity(cfgd))})")
    elif os.path.exists(cfg_path) or os.path.exists(os.path.join(out, CHECKPOINT)):
        try:
            with open(cfg_path) as f:
                on_disk = yaml.safe_load(f)
        except (OSError, yaml.YAMLError):
            on_disk = None
        if isinstance(on_disk, dict) and _identity(on_disk) == _identity(cfgd):
            raise UserError(f"{out!r} already holds this run; pass resume=true to continue it or choose another out")
        raise UserError(f"{out!r} holds a different run" +
                        (f" ({_diff(_identity(on_disk), _identity(cfgd))})" if isinstance(on_disk, dict) else "") +
                        "; choose another out")

    t_build = time.perf_counter()
    try:
        tr = T.make_train(cfg, devices)
    except T.ConfigError as e:
        raise UserError(str(e)) from None

    start_update = 0
    window = {k: np.float64(0.0) for k in T.WINDOW_KEYS}
    if ckpt is not None:
        arrays, meta = ckpt
        state_np = {k[len("train/"):]: v for k, v in arrays.items() if k.startswith("train/")}
        try:
            state_host = T.unflatten_state(tr.state_shape, state_np)
        except T.ConfigError as e:
            raise UserError(f"checkpoint in {out!r} does not fit this configuration: {e}") from None
        for k in T.WINDOW_KEYS:
            if f"window/{k}" in arrays:
                window[k] = np.float64(arrays[f"window/{k}"])
        start_update = int(meta["update"])
        if meta.get("devices") != len(devices):
            print(f"warning: checkpoint was written with {meta.get('devices')} devices, resuming on "
                  f"{len(devices)}: the continuation is valid but not bit-identical", file=sys.stderr)
        state = tr.place(state_host)
        # drop metrics lines past the checkpoint (they will be recomputed)
        rows = [r for r in read_metrics(out) if int(r.get("update", 0)) <= start_update]
        if is_main:
            _atomic_write_bytes(os.path.join(out, METRICS),
                                lambda f: f.write("".join(json.dumps(r) + "\n" for r in rows).encode()))
        if start_update >= tr.num_updates:
            print(f"run in {out!r} is already finished ({start_update} updates)")
            return 0
    else:
        if is_main:
            os.makedirs(out, exist_ok=True)
            with open(cfg_path + ".tmp", "w") as f:
                yaml.safe_dump(cfgd, f, sort_keys=False)
            os.replace(cfg_path + ".tmp", cfg_path)
            open(os.path.join(out, METRICS), "w").close()
        state = tr.init(jax.random.PRNGKey(cfg.seed))
    build_s = time.perf_counter() - t_build

    t0 = time.perf_counter()
    update = tr.update.lower(state, tr.env_params).compile()
    compile_s = time.perf_counter() - t0

    def checkpoint(u, state, finished=False):
        # host_array gathers env shards from every host (a collective: all processes call it)
        arrays = {f"train/{k}": T.host_array(v) for k, v in T.flatten_state(state).items()}
        if not is_main:
            return
        arrays.update({f"window/{k}": np.asarray(v, np.float64) for k, v in window.items()})
        meta = {"format": FORMAT, "update": u, "env_steps": u * tr.steps_per_update,
                "num_updates": tr.num_updates, "finished": finished, "devices": len(devices),
                "config": cfgd, "jax": jax.__version__, "embeddings": "gtajax/env/data/language_table.npz"}
        save_checkpoint(out, arrays, meta)

    interrupt = _Interrupt()
    old_handler = signal.signal(signal.SIGINT, interrupt)
    # test hooks: the process sends itself SIGKILL / SIGINT right after update N (logged and
    # checkpointed as usual), which makes kill-and-resume tests deterministic
    kill_at = int(os.environ.get("GTAJAX_DEBUG_SIGKILL_AT_UPDATE", "0"))
    sigint_at = int(os.environ.get("GTAJAX_DEBUG_SIGINT_AT_UPDATE", "0"))
    total = tr.num_updates * tr.steps_per_update
    bar = None
    if not is_main:
        pass
    elif not cfg.quiet:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=start_update * tr.steps_per_update, unit="step",
                   unit_scale=True, dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
    else:
        print(f"{tr.num_updates} updates of {tr.steps_per_update} steps on {len(devices)} device(s); "
              f"build {build_s:.1f}s, compile {compile_s:.1f}s", flush=True)
    metrics_f = open(os.path.join(out, METRICS), "a") if is_main else open(os.devnull, "w")
    t_run = time.perf_counter()
    t_last, steps_last = t_run, start_update * tr.steps_per_update
    recent_sr = float("nan")
    try:
        for u in range(start_update, tr.num_updates):
            state, m = update(state, tr.env_params)
            m = jax.tree.map(T.host_array, m)
            for k in T.WINDOW_KEYS:
                window[k] += np.float64(m[k])
            done_u = u + 1
            steps = done_u * tr.steps_per_update
            if done_u % cfg.log_every == 0 or done_u == tr.num_updates:
                now = time.perf_counter()
                sps = (steps - steps_last) / max(now - t_last, 1e-9)
                t_last, steps_last = now, steps
                summ = T.summarize(window)
                row = {"update": done_u, "env_steps": steps, "time": now - t_run, "sps": sps}
                for k in ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac",
                          "grad_norm", "lr", "value_mean"):
                    row[k] = _json_float(m[k])
                row["reward_mean"] = _json_float(m["reward_sum"] / tr.steps_per_update)
                row["lambda_step_mean"] = _json_float(m["lambda_step_sum"] / tr.steps_per_update)
                row.update({k: _json_float(v) for k, v in summ.items()})
                row["episodes"] = int(window["episodes"])
                metrics_f.write(json.dumps(row) + "\n")
                metrics_f.flush()
                window = {k: np.float64(0.0) for k in T.WINDOW_KEYS}
                if summ["episodes"]:
                    recent_sr = summ["sr"]
                if bar is not None:
                    bar.set_postfix_str(f"sps={sps / 1e3:.1f}k sr={recent_sr:.3f} ask={summ['ask_pct']:.1f}% "
                                        f"ent={row['entropy']:.2f}", refresh=False)
                elif is_main:
                    eta = (total - steps) / max(sps, 1e-9)
                    print(f"update {done_u}/{tr.num_updates} steps {_fmt_steps(steps)} sps {sps:,.0f} "
                          f"sr {recent_sr:.3f} ask {summ['ask_pct']:.1f}% ent {row['entropy']:.3f} "
                          f"kl {row['approx_kl']:.4f} eta {eta / 60:.1f} min", flush=True)
            if bar is not None:
                bar.update(tr.steps_per_update)
            if sigint_at and done_u == sigint_at:
                os.kill(os.getpid(), signal.SIGINT)
            last = done_u == tr.num_updates
            if last or done_u % cfg.checkpoint_every == 0 or interrupt.requested:
                checkpoint(done_u, state, finished=last)
            if kill_at and done_u == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            if interrupt.requested and not last:
                print(f"\ninterrupted: checkpoint of update {done_u} saved in {out!r}; "
                      "continue with resume=true", file=sys.stderr)
                return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(f"\ninterrupted again: stopped without saving (the last checkpoint in {out!r} is intact)",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        metrics_f.close()
        if bar is not None:
            bar.close()
        signal.signal(signal.SIGINT, old_handler)
    wall = time.perf_counter() - t_run
    done_steps = (tr.num_updates - start_update) * tr.steps_per_update
    print(f"done: {tr.num_updates} updates, {_fmt_steps(total)} steps in {wall:.1f}s "
          f"({done_steps / max(wall, 1e-9):,.0f} steps/s; compile {compile_s:.1f}s); run folder {out!r}",
          file=sys.stderr if not cfg.quiet else sys.stdout)
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print_help()
        return 0
    try:
        cfg = parse_config(argv)
        return run(cfg)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    _setup_process(sys.argv[1:])
    sys.exit(main())
