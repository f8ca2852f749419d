"""Progress of the long phases (kitchen build, compile, evaluation) on the terminal.

One process-wide mode, chosen by the command (:func:`configure`) or, for library use
(``ObjectNavEnv.default_params``, ``gymnasium.make``), left on ``auto``:

- ``bar``   a tqdm bar on stderr for each phase (a command on a terminal);
- ``lines`` plain lines on stdout, a few per phase (``quiet=true``, or stderr not a terminal:
            logs and pipes get readable lines, never carriage-return bars);
- ``auto``  a bar when stderr is a terminal, otherwise nothing (the library default: an env
            made in a script prints nothing);
- ``off``   nothing (the non-zero processes of a multi-host run).

Lines go to stdout so that a command's stderr keeps its contract (one line for a user error, an
interruption or a divergence).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

from tqdm import tqdm

_STATE = {"mode": "auto", "phase": "setup"}
MODES = ("auto", "bar", "lines", "off")
# a command's phases, named by a Ctrl-C in them
PHASES = {"setup": "start-up", "build": "the kitchen build", "compile": "compilation", "training": "training"}


def enter_phase(name: str) -> None:
    """Enter a phase of the command (:data:`PHASES`; a Ctrl-C there names it).
    ``GTAJAX_DEBUG_SIGINT_AT_PHASE=<name>`` makes the process send itself SIGINT as the phase
    begins (deterministic tests)."""
    _STATE["phase"] = name
    if os.environ.get("GTAJAX_DEBUG_SIGINT_AT_PHASE") == name:
        os.kill(os.getpid(), signal.SIGINT)


def current_phase() -> str:
    return _STATE["phase"]


def configure(quiet: bool = False, enabled: bool = True) -> str:
    """The mode of a command: ``off`` unless ``enabled``; ``lines`` when ``quiet`` or stderr is not
    a terminal; else ``bar``.  Returns it."""
    if not enabled:
        mode = "off"
    elif quiet or not _isatty(sys.stderr):
        mode = "lines"
    else:
        mode = "bar"
    _STATE["mode"] = mode
    return mode


def set_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"progress mode {mode!r}; allowed: {', '.join(MODES)}")
    _STATE["mode"] = mode


def mode_setting() -> str:
    """The mode as set (``auto`` unresolved): to restore it with :func:`set_mode`."""
    return _STATE["mode"]


def mode() -> str:
    """The effective mode now (``auto`` resolved)."""
    m = _STATE["mode"]
    if m == "auto":
        return "bar" if _isatty(sys.stderr) else "off"
    return m


def _isatty(f) -> bool:
    try:
        return bool(f.isatty())
    except (AttributeError, ValueError):
        return False


def say(message: str) -> None:
    """One line about the start-up (shown in ``lines`` and ``bar`` modes, on stdout)."""
    m = mode()
    if m == "lines":
        print(message, flush=True)
    elif m == "bar":
        tqdm.write(message, file=sys.stdout)
        sys.stdout.flush()


class Task:
    """A phase of ``total`` steps: a bar, or lines (``note`` per step where given)."""

    def __init__(self, desc: str, total: int, unit: str):
        self.desc, self.total, self.unit = desc, total, unit
        self.n = 0
        self.t0 = time.perf_counter()
        self._bar = None
        if mode() == "bar":
            self._bar = tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True, file=sys.stderr)

    def advance(self, note: str = "", postfix: str = "") -> None:
        self.n += 1
        if self._bar is not None:
            if postfix:
                self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(1)
        elif mode() == "lines" and note:
            print(f"{self.desc}: {self.n}/{self.total} {note}", flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


@contextmanager
def task(desc: str, total: int, unit: str):
    t = Task(desc, total, unit)
    try:
        yield t
    finally:
        t.close()


@contextmanager
def phase(desc: str, done: str = "done"):
    """A phase of unknown length (an XLA compile): in ``bar`` mode a line on stderr whose elapsed
    time ticks every half second; in ``lines`` mode ``desc …`` now and ``desc: done in N s`` at
    the end.  Yields a dict whose ``"seconds"`` is set at the end."""
    m = mode()
    info = {"seconds": 0.0}
    t0 = time.perf_counter()
    bar, stop, ticker = None, None, None
    if m == "bar":
        bar = tqdm(total=None, desc=desc, bar_format="{desc}: {elapsed}", leave=False, file=sys.stderr)
        stop = threading.Event()

        def tick():
            while not stop.wait(0.5):
                bar.refresh()

        ticker = threading.Thread(target=tick, name="gtajax-progress", daemon=True)
        ticker.start()
    elif m == "lines":
        print(f"{desc} …", flush=True)
    ok = False
    try:
        yield info
        ok = True
    finally:
        info["seconds"] = time.perf_counter() - t0
        if stop is not None:
            stop.set()
            ticker.join()
            bar.close()
        if ok and m in ("bar", "lines"):
            say(f"{desc}: {done} in {info['seconds']:.1f}s")
