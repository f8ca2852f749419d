"""One training process per run folder: an OS lock on ``<out>/train.lock``.

:class:`RunLock` takes ``flock(LOCK_EX | LOCK_NB)`` on the file ``train.lock`` in the run folder
and writes who holds it (pid, host, start time, command line) into it.  The kernel drops the lock
when the holder exits in any way — SIGKILL and crashes included — so a stale file never blocks
anyone; a second process that finds the lock held gets a ``UserError`` naming the holder.  The
file itself stays (deleting a lock file others may have open would let two processes hold
"the" lock at once); its content only describes the last holder.
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time

from gtajax.cli import UserError

LOCK = "train.lock"


def describe(holder: dict | None) -> str:
    if not holder:
        return "another process"
    started = holder.get("started")
    when = time.strftime(" since %Y-%m-%d %H:%M:%S", time.localtime(started)) if isinstance(started, (int, float)) else ""
    return f"pid {holder.get('pid')} on {holder.get('host')}{when}"


class RunLock:
    """``with RunLock(folder):`` or ``acquire()`` / ``release()``; the folder must exist."""

    def __init__(self, folder: str):
        self.folder = folder
        self.path = os.path.join(folder, LOCK)
        self._f = None

    def read_holder(self) -> dict | None:
        try:
            with open(self.path) as f:
                d = json.loads(f.read() or "null")
            return d if isinstance(d, dict) else None
        except (OSError, ValueError):
            return None

    def acquire(self) -> RunLock:
        f = open(self.path, "a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            raise UserError(f"out={self.folder!r} is in use: {describe(self.read_holder())} is training in it "
                            f"(it holds {self.path}); wait for it to end or choose another out") from None
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                            "argv": list(sys.argv)}) + "\n")
        f.flush()
        self._f = f
        return self

    def release(self) -> None:
        if self._f is not None:
            try:
                fcntl.flock(self._f.fileno(), fcntl.LOCK_UN)
            finally:
                self._f.close()
                self._f = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
