"""A training run's folder (``out``): what its files are, what a new start or ``resume=true``
may do with them, and the files written before the kitchen build (docs/design.md §6).

``config.yaml`` the resolved configuration, ``metrics.jsonl`` one line per logged update,
``checkpoint.npz`` (+ its readable copy ``checkpoint.json``, :mod:`gtajax.checkpoint`),
``train.lock`` (:mod:`gtajax.runlock`). No JAX here: a folder is judged before JAX loads.
"""
from __future__ import annotations

import json
import os
import sys

import yaml

from gtajax import checkpoint as ckpt_lib
from gtajax.atomic import atomic_write
from gtajax.checkpoint import CHECKPOINT, CHECKPOINT_META
from gtajax.cli import UserError
from gtajax.learn.config import run_identity

METRICS = "metrics.jsonl"
CONFIG = "config.yaml"


def read_yaml(path: str):
    try:
        with open(path) as f:
            return yaml.safe_load(f)
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as e:
        raise UserError(f"unreadable {path}: {type(e).__name__}") from None


def identity_diff(a: dict, b: dict) -> str:
    """The first keys where two run identities differ, ``key: a vs b`` (one line)."""
    keys = sorted(set(a) | set(b))
    diffs = [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]
    return "; ".join(diffs[:3]) + (" …" if len(diffs) > 3 else "")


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


def inspect(cfg, cfgd) -> tuple[str, object]:
    """What the run folder allows (read-only): ``("fresh", None)`` a new run; ``("restart",
    None)`` this run's config and no checkpoint (interrupted before its first one, or never
    trained): start from update 0; ``("replace", None)`` another run's config that never logged
    an update: overwrite it; ``("resume", (arrays, meta))``.  ``UserError`` otherwise."""
    out = cfg.out
    cfg_path, ck_path, m_path = (os.path.join(out, n) for n in (CONFIG, CHECKPOINT, METRICS))
    has_cfg, has_ck = os.path.exists(cfg_path), os.path.exists(ck_path)
    on_disk = read_yaml(cfg_path) if has_cfg else None
    if has_cfg and not isinstance(on_disk, dict):
        raise UserError(f"{cfg_path} is not a gtajax run configuration; choose another out")
    same = has_cfg and run_identity(on_disk) == run_identity(cfgd)
    differs = f"{out!r} holds a different run ({identity_diff(run_identity(on_disk), run_identity(cfgd))})" if has_cfg else ""
    logged = len(read_metrics(out))
    if cfg.resume:
        if has_cfg and not same:
            raise UserError(f"resume=true but {differs}; choose another out")
        if not has_cfg and not has_ck:
            raise UserError(f"resume=true but {out!r} holds no run (no {CONFIG}, no {CHECKPOINT})")
        if not has_ck:
            return "restart", None
        ckpt = ckpt_lib.load_checkpoint(out)
        saved = ckpt[1].get("config")
        if not isinstance(saved, dict) or run_identity(saved) != run_identity(cfgd):
            raise UserError(f"resume=true but the checkpoint in {out!r} is of a different run "
                            f"({identity_diff(run_identity(saved if isinstance(saved, dict) else {}), run_identity(cfgd))})")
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


def repair_meta_copy(out: str, meta: dict) -> None:
    """checkpoint.json is the npz's readable copy: rewrite it when a kill left it behind."""
    try:
        with open(os.path.join(out, CHECKPOINT_META)) as f:
            copy_ok = json.load(f) == meta
    except (OSError, ValueError):
        copy_ok = False
    if not copy_ok:
        ckpt_lib.write_meta_copy(out, meta)


def prepare_folder(cfg, cfgd, kind: str, resuming: bool, start_update: int) -> list[str]:
    """The main process's files before the build: a resumed run's metrics cut back to its
    checkpoint; a new run's config.yaml (first: a run killed in its build or compile can be
    resumed, from update 0) and empty metrics. Returns the files a new run created."""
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
