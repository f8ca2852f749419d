"""The training run (``python -m gtajax.train``'s work, docs/design.md §6): the run folder locked
and prepared, the trainer built (the kitchen bank), the state restored or initialised, the update
compiled, then the host loop — one compiled update per iteration, the finiteness checks, the
metrics line, the checkpoint, Ctrl-C — until ``total_steps``. :mod:`gtajax.train` is its
command line.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from gtajax import checkpoint as ckpt_lib
from gtajax import compile_cache, progress
from gtajax.run import folder, provenance
from gtajax.checkpoint import FORMAT
from gtajax.cli import EXIT_INTERRUPTED, UserError, check_writable
from gtajax.learn import trainer as T
from gtajax.learn.config import config_dict
from gtajax.learn.pytree import flatten_tree, unflatten_tree
from gtajax.runlock import LOCK, RunLock

EXIT_DIVERGED = 3
# the learning metrics that must stay finite (the env's own statistics are not checked)
FINITE_METRICS = ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "grad_norm", "value_mean")


class _Interrupt:
    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


def _fmt_steps(n):
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.1f}k"


def _json_float(x):
    x = float(x)
    return None if not math.isfinite(x) else x


def _init_distributed(cfg) -> None:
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


def _all_finite_fn():
    @jax.jit
    def all_finite(tree):
        leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
        return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)

    return all_finite


def run(cfg, command: str = "") -> int:

    progress.enter_phase("setup")
    xla_cache = compile_cache.enable()
    cfgd = config_dict(cfg)
    out = cfg.out
    if cfg.distributed:
        _init_distributed(cfg)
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
    folder.inspect(cfg, cfgd)
    lock, created = None, False
    if is_main:
        created = not os.path.isdir(out)
        try:
            os.makedirs(out, exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create out={out!r}: {e.strerror}") from None
        lock = RunLock(out).acquire()
    try:
        return _run_locked(cfg, cfgd, devices, is_main, created, command)
    finally:
        if lock is not None:
            lock.release()


def _run_locked(cfg, cfgd, devices, is_main, created, command) -> int:
    """The run in its locked folder: the folder's files, the build, the state (restored or new),
    the compile, then the training loop (:class:`_Loop`)."""
    out = cfg.out
    kind, ckpt = folder.inspect(cfg, cfgd)  # again: another process may have written before we locked
    if is_main:
        ckpt_lib.remove_stale_tmp(out)
    num_updates = cfg.total_steps // (cfg.num_envs * cfg.num_steps)
    start_update = int(ckpt[1]["update"]) if ckpt is not None else 0
    if ckpt is not None:
        if is_main:
            folder.repair_meta_copy(out, ckpt[1])
        if start_update >= num_updates:
            print(f"run in {out!r} is already finished ({start_update} updates)")
            return 0
    wrote = folder.prepare_folder(cfg, cfgd, kind, ckpt is not None, start_update) if is_main else []

    progress.enter_phase("build")
    t_build = time.perf_counter()
    tr = _build(cfg, devices, is_main, wrote, created)
    state, window = _restore_or_init(cfg, tr, ckpt, len(devices))
    build_s = time.perf_counter() - t_build

    progress.enter_phase("compile")
    t0 = time.perf_counter()
    with progress.phase("compiling the update", done="compiled"):
        update = tr.update.lower(state, tr.env_params).compile()
    compile_s = time.perf_counter() - t0
    # this start's command and code, after the earlier starts' (gtajax.run.provenance)
    history = provenance.carried(ckpt[1] if ckpt is not None else None) + [
        provenance.entry(command or "(in-process gtajax.run.loop.run)", start_update, len(devices), jax.__version__)]
    loop = _Loop(cfg, cfgd, tr, len(devices), is_main, start_update, ckpt is not None, window, history)
    return loop.run(state, update, build_s, compile_s)


def _build(cfg, devices, is_main, wrote, created):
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
                try:
                    os.remove(os.path.join(cfg.out, LOCK))
                    os.rmdir(cfg.out)
                except OSError:
                    pass
        raise UserError(str(e)) from None


def _restore_or_init(cfg, tr, ckpt, num_devices):
    """``(state, metrics window)``: the checkpoint's, placed on the devices, or a new run's."""
    window = {k: np.float64(0.0) for k in T.WINDOW_KEYS}
    if ckpt is None:
        with progress.phase("initialising the environments", done="initialised"):
            return tr.init(jax.random.PRNGKey(cfg.seed)), window
    arrays, meta = ckpt
    state_np = {k[len("train/"):]: v for k, v in arrays.items() if k.startswith("train/")}
    try:
        state_host = unflatten_tree(tr.state_shape, state_np)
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

    def __init__(self, cfg, cfgd, tr, num_devices, is_main, start_update, resumed, window, history):
        self.cfg, self.cfgd, self.tr, self.num_devices, self.is_main = cfg, cfgd, tr, num_devices, is_main
        self.history = history  # the run's provenance entries, this start's last
        self.start_update, self.window = start_update, window
        self.last_saved = start_update if resumed else None  # the update of the newest checkpoint
        self.recent_sr = self.recent_ask = float("nan")
        self.all_finite = _all_finite_fn()
        self.bar = None

    def diverged(self, u, what) -> int:
        kept = (f"the last good checkpoint (update {self.last_saved}) is kept" if self.last_saved is not None
                else "no checkpoint had been written yet")
        print(f"\nerror: training diverged at update {u}: non-finite {what}; stopped without writing a "
              f"checkpoint; in {self.cfg.out!r} {kept} (a smaller lr or max_grad_norm may help)", file=sys.stderr)
        return EXIT_DIVERGED

    def checkpoint(self, u, state, finished=False) -> None:
        tr = self.tr
        # host_array gathers env shards from every host (a collective: all processes call it)
        arrays = {f"train/{k}": T.host_array(v) for k, v in flatten_tree(state).items()}
        if not self.is_main:
            return
        arrays.update({f"window/{k}": np.asarray(v, np.float64) for k, v in self.window.items()})
        meta = {"format": FORMAT, "update": u, "env_steps": u * tr.steps_per_update,
                "num_updates": tr.num_updates, "finished": finished, "devices": self.num_devices,
                "config": self.cfgd, "jax": jax.__version__, "embeddings": "gtajax/env/data/language_table.npz",
                provenance.KEY: self.history}
        ckpt_lib.save_checkpoint(self.cfg.out, arrays, meta)
        self.last_saved = u

    def log(self, done_u, m, metrics_f) -> None:
        """The metrics line of the window that ends with update ``done_u``; the bar or the line."""
        tr = self.tr
        steps = done_u * tr.steps_per_update
        now = time.perf_counter()
        sps = (steps - self.steps_last) / max(now - self.t_last, 1e-9)
        self.t_last, self.steps_last = now, steps
        summ = T.summarize(self.window)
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
        self.window = {k: np.float64(0.0) for k in T.WINDOW_KEYS}
        if summ["episodes"]:  # an update that ended no episode shows the last one's figures, not nan
            self.recent_sr, self.recent_ask = summ["sr"], summ["ask_pct"]
        ent, kl = float(m["entropy"]), float(m["approx_kl"])
        if self.bar is not None:
            self.bar.set_postfix_str(f"sps={sps / 1e3:.1f}k sr={self.recent_sr:.3f} ask={self.recent_ask:.1f}% "
                                     f"ent={ent:.2f}", refresh=False)
        elif self.is_main:
            eta = (tr.num_updates * tr.steps_per_update - steps) / max(sps, 1e-9)
            print(f"update {done_u}/{tr.num_updates} steps {_fmt_steps(steps)} sps {sps:,.0f} "
                  f"sr {self.recent_sr:.3f} ask {self.recent_ask:.1f}% ent {ent:.3f} "
                  f"kl {kl:.4f} eta {eta / 60:.1f} min", flush=True)

    def step_ok(self, done_u, state, m):
        """None, or the exit status of a run that diverged at this update."""
        bad = [k for k in FINITE_METRICS if k in m and not np.isfinite(np.asarray(m[k])).all()]
        if bad:
            return self.diverged(done_u, "loss statistics (" + ", ".join(bad) + ")")
        if not bool(T.host_array(self.all_finite((state.params, state.opt)))):
            return self.diverged(done_u, "parameters")
        return None

    def run(self, state, update, build_s, compile_s) -> int:
        cfg, tr = self.cfg, self.tr
        interrupt = _Interrupt()
        old_handler = signal.signal(signal.SIGINT, interrupt)
        progress.enter_phase("training")
        # test hooks: the process sends itself SIGKILL / SIGINT right after update N (logged and
        # checkpointed as usual), which makes kill-and-resume tests deterministic
        kill_at = int(os.environ.get("GTAJAX_DEBUG_SIGKILL_AT_UPDATE", "0"))
        sigint_at = int(os.environ.get("GTAJAX_DEBUG_SIGINT_AT_UPDATE", "0"))
        total = tr.num_updates * tr.steps_per_update
        if self.is_main and not cfg.quiet:
            self.bar = tqdm(total=total, initial=self.start_update * tr.steps_per_update, unit="step",
                            unit_scale=True, dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
        elif self.is_main:
            print(f"{tr.num_updates} updates of {tr.steps_per_update} steps on {self.num_devices} device(s); "
                  f"build {build_s:.1f}s, compile {compile_s:.1f}s", flush=True)
        metrics_f = open(os.path.join(cfg.out, folder.METRICS), "a") if self.is_main else open(os.devnull, "w")
        self.t_run = time.perf_counter()
        self.t_last, self.steps_last = self.t_run, self.start_update * tr.steps_per_update
        try:
            for u in range(self.start_update, tr.num_updates):
                state, m = update(state, tr.env_params)
                m = jax.tree.map(T.host_array, m)
                done_u = u + 1
                stop = self.step_ok(done_u, state, m)
                if stop is not None:
                    return stop
                for k in T.WINDOW_KEYS:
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
