"""Atomic file writes, the one way every gtajax command writes a file a reader may be reading.

A temporary file beside the target (``<path>.tmp.<pid>.<thread>``), flushed and fsynced, then
``os.replace`` onto the target and the folder fsynced: a reader — another process, a resumed run,
an interrupted one — sees the old file or the new one, never half of one. On any error the
temporary file is removed and the error propagates.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
from typing import Callable, Iterator


def fsync_dir(folder: str) -> None:
    """Make a rename in ``folder`` durable (best effort: not every filesystem allows it)."""
    try:
        fd = os.open(folder or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temp_name(path: str) -> str:
    """The temporary file's name for ``path``: unique per process and thread."""
    return f"{path}.tmp.{os.getpid()}.{threading.get_ident()}"


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """Yield a temporary path to write (by any writer, e.g. a recording's ``save``); when the
    block ends without an error, the file there replaces ``path``."""
    tmp = temp_name(os.fspath(path))
    try:
        yield tmp
        if os.path.exists(tmp):
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(os.path.dirname(os.fspath(path)))
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_write(path: str, write: Callable, *, binary: bool = True) -> None:
    """``write(f)`` into a temporary file opened ``"wb"`` (``"w"`` unless ``binary``), then replace ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb" if binary else "w") as f:
            write(f)
            f.flush()


def write_text(path: str, text: str) -> None:
    atomic_write(path, lambda f: f.write(text), binary=False)


def write_json(path: str, obj, **dump_kw) -> None:
    """``json.dump(obj, f, **dump_kw)``, atomically."""
    atomic_write(path, lambda f: json.dump(obj, f, **dump_kw), binary=False)


def copy_file(src: str, path: str) -> None:
    """A copy of the file ``src`` at ``path``, atomically."""
    with open(src, "rb") as f_src:
        atomic_write(path, lambda f: shutil.copyfileobj(f_src, f))
