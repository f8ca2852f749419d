"""The training checkpoint as one atomic file: ``checkpoint.npz`` (numpy only; no pickle).

``checkpoint.npz`` holds every array under ``state/…`` and the metadata (format, update,
env steps, whether the run finished, the config, …) as the JSON bytes of its ``__meta__`` member,
so the arrays and the metadata are written, replaced and read together: one ``os.replace`` makes
a new checkpoint visible, whole, or leaves the old one.  ``checkpoint.json`` beside it is a
human-readable *copy* of that metadata, written after the npz; nothing in gtajax reads it (a
kill between the two writes leaves it one checkpoint behind, and the next start rewrites it from
the npz).  Readers use :func:`read_meta` (reads only the ``__meta__`` member, not the arrays).

A checkpoint's parameters and Adam state must be finite: :func:`save_checkpoint` refuses to write
a non-finite one and :func:`load_checkpoint` refuses to return one (``UserError``, one line), so
training, evaluation and replays never start from NaN.

Temporary files are ``<name>.tmp.<pid>.<thread>`` (:mod:`gtajax.atomic`); one left by a killed process is removed by
:func:`remove_stale_tmp` (the trainer calls it under the run folder's lock, when no other
process can be writing them).
"""
from __future__ import annotations

import json
import os
import re
import zipfile

import numpy as np

from gtajax.atomic import atomic_write
from gtajax.cli import UserError

CHECKPOINT = "checkpoint.npz"
CHECKPOINT_META = "checkpoint.json"
FORMAT = "gtajax-train-checkpoint-v1"
# arrays that must be finite in a checkpoint (the env state may legitimately hold NaN fields)
FINITE_PREFIXES = ("train/params/", "train/opt/")
# temporary files of the run folder's own files (and only those): <name>.tmp[.<pid>[.<thread>]]
_TMP = re.compile(r"^(checkpoint\.npz|checkpoint\.json|metrics\.jsonl|config\.yaml)\.tmp(\.\d+)*$")


def remove_stale_tmp(folder: str) -> list[str]:
    """Delete the run folder's temporary files left by a killed writer; returns their names."""
    gone = []
    try:
        names = os.listdir(folder)
    except OSError:
        return gone
    for n in names:
        if _TMP.match(n):
            try:
                os.remove(os.path.join(folder, n))
                gone.append(n)
            except OSError:
                pass
    return gone


def nonfinite(arrays: dict, prefixes=FINITE_PREFIXES) -> tuple[int, str | None]:
    """(number of non-finite values, the first array holding one) among the float arrays whose
    names start with one of ``prefixes``."""
    count, first = 0, None
    for k in sorted(arrays):
        if not k.startswith(prefixes):
            continue
        a = np.asarray(arrays[k])
        if a.dtype.kind not in "fc":
            continue
        n = int(a.size - np.count_nonzero(np.isfinite(a)))
        if n:
            count += n
            first = first or k
    return count, first


def save_checkpoint(out: str, arrays: dict, meta: dict) -> None:
    """Write ``checkpoint.npz`` (arrays + metadata, atomically), then its readable copy
    ``checkpoint.json``.  Raises ``ValueError`` for non-finite parameters (nothing is written)."""
    n, first = nonfinite(arrays)
    if n:
        raise ValueError(f"refusing to write a checkpoint with {n} non-finite values (first in {first!r})")
    payload = {f"state/{k}": np.asarray(v) for k, v in arrays.items()}
    payload["__meta__"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8)
    atomic_write(os.path.join(out, CHECKPOINT), lambda f: np.savez(f, **payload))
    write_meta_copy(out, meta)


def write_meta_copy(out: str, meta: dict) -> None:
    atomic_write(os.path.join(out, CHECKPOINT_META),
                 lambda f: f.write(json.dumps(meta, indent=1, sort_keys=True).encode()))


def _corrupt(path, e) -> UserError:
    msg = str(e).splitlines()[0] if str(e) else ""
    return UserError(f"corrupt checkpoint {path}: {type(e).__name__}{': ' + msg if msg else ''}")


def _meta_of(z, path) -> dict:
    if "__meta__" not in z.files:
        raise UserError(f"{path} is not a gtajax training checkpoint (no metadata)")
    meta = json.loads(z["__meta__"].tobytes().decode())
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise UserError(f"{path} is not a gtajax training checkpoint (format "
                        f"{meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r})")
    return meta


_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, UnicodeDecodeError)


def read_meta(out: str) -> dict | None:
    """The metadata of ``out``'s checkpoint (from the npz, without loading the arrays); ``None``
    when there is none; ``UserError`` for a corrupt or foreign file."""
    path = os.path.join(out, CHECKPOINT)
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return _meta_of(z, path)
    except UserError:
        raise
    except (*_READ_ERRORS, zipfile.BadZipFile) as e:
        raise _corrupt(path, e) from None


def finished(out: str) -> bool:
    """Whether the run in ``out`` finished, as its checkpoint says — read from ``checkpoint.npz``
    itself (the metadata inside it; ``checkpoint.json`` is only a copy that a kill can leave
    behind).  A corrupt checkpoint is a ``UserError`` naming it."""
    meta = read_meta(out)
    return bool(meta and meta.get("finished"))


def load_checkpoint(out: str):
    """-> (arrays dict, meta); UserError for a missing, corrupt, foreign or non-finite file."""
    path = os.path.join(out, CHECKPOINT)
    if not os.path.exists(path):
        raise UserError(f"resume=true but there is no checkpoint in {out!r} ({CHECKPOINT} missing)")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _meta_of(z, path)
            arrays = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
    except UserError:
        raise
    except (*_READ_ERRORS, zipfile.BadZipFile) as e:
        raise _corrupt(path, e) from None
    n, first = nonfinite(arrays)
    if n:
        raise UserError(f"checkpoint {path} holds {n} non-finite values (first in {first!r}); "
                        "refusing to use it")
    return arrays, meta
