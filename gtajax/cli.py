"""Shared command-line plumbing: ``key=value`` arguments and one-line user errors."""

from __future__ import annotations

import os
import sys


class UserError(Exception):
    """A user's mistake: printed as one line on stderr, exit status 2, no traceback."""


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def parse_kv(argv: list[str], allowed: dict[str, object]) -> dict[str, object]:
    """Parse ``key=value`` pairs against defaults (types follow the defaults)."""
    out = dict(allowed)
    for arg in argv:
        if "=" not in arg:
            raise UserError(f"argument {arg!r} is not key=value; keys: {', '.join(allowed)}")
        k, v = arg.split("=", 1)
        if k not in allowed:
            raise UserError(f"unknown key {k!r}; allowed: {', '.join(allowed)}")
        d = allowed[k]
        try:
            if isinstance(d, bool):
                if v.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                out[k] = v.lower() in ("true", "1", "yes")
            elif isinstance(d, int):
                out[k] = int(v)
            elif isinstance(d, float):
                out[k] = float(v)
            else:
                out[k] = v
        except ValueError:
            raise UserError(f"{k}={v!r} is not a valid {type(d).__name__}") from None
    return out


def start_line(name: str, what: str = "") -> None:
    """A command's first line (stdout; stderr keeps the one-line errors), printed at once so that
    nobody waits on a silent terminal while JAX loads and compiles."""
    print(f"{name}: starting (pid {os.getpid()})" + (f": {what}" if what else ""), flush=True)


def run_cli(doc: str, defaults: dict[str, object], argv: list[str] | None, body,
            errors: tuple[type[BaseException], ...] = (), name: str = "", what: str = "") -> int:
    """The ``main`` of every ``key=value`` command: ``-h``/``--help`` prints ``doc``; the arguments
    are parsed against ``defaults`` and handed to ``body(args) -> int | None``; a ``UserError`` (or
    one of ``errors``, e.g. ``ValueError`` where bad values surface so) becomes one line on stderr
    and exit status 2, an ``OSError`` one line naming the file.  With ``name``, the
    :func:`start_line` (``what`` it does first) comes once the arguments parse.  Returns the exit
    status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(x in ("-h", "--help") for x in argv):
        print(doc)
        return 0
    try:
        args = parse_kv(argv, defaults)
        if name:
            start_line(name, what)
        rc = body(args)
    except (UserError, *errors) as e:
        fail(str(e))
    except OSError as e:
        fail(f"cannot read or write {e.filename!r}: {e.strerror}" if e.filename else f"I/O error: {e}")
    except KeyboardInterrupt:
        print("\ninterrupted (Ctrl-C): stopped; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0 if rc is None else int(rc)


EXIT_INTERRUPTED = 130


def check_writable(folder: str, what: str) -> None:
    """Fail early (``UserError``, one line) unless a file can be created in ``folder`` — or, where
    it does not exist yet, in its nearest existing ancestor (where it would be made).  A real
    probe file (created and removed), so read-only mounts and root alike are judged right.
    ``what`` names the setting in the message (e.g. ``"out='runs/x'"``)."""
    import tempfile

    p = os.path.abspath(folder or ".")
    while not os.path.exists(p):
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    if not os.path.isdir(p):
        raise UserError(f"cannot write {what}: {p!r} is not a folder")
    try:
        fd, name = tempfile.mkstemp(prefix=".gtajax-write-test-", dir=p)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise UserError(f"cannot write {what}: {e.strerror or e} ({p})") from None


def reexec_with_hugepages(devices: int = 1, argv: list[str] | None = None) -> None:
    """Restart this process once with glibc's huge-page malloc and ``devices`` XLA host devices
    (0 = one per core; 1 = the default single device): how ``python -m gtajax.train`` and the
    benchmarks run.

    Fresh large buffers fault in 2 MB pages instead of 4 KB ones (docs/choices.md, "Measured
    reasons"), and a batch split over one device per core uses both cores. Both settings
    are read when the process starts, hence the re-exec, of ``argv`` (default: the original
    command line). ``GTAJAX_NO_REEXEC=1`` opts out (tests set it); the device count then still
    applies if jax has not been imported yet. A ``GLIBC_TUNABLES`` or device count the user set
    is kept.
    """
    n = devices or os.cpu_count() or 1
    flag = f"--xla_force_host_platform_device_count={n}" if n > 1 else None
    env = dict(os.environ)
    changed = False
    if flag and "xla_force_host_platform_device_count" not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flag).strip()
        changed = True
    if "GLIBC_TUNABLES" not in env:
        env["GLIBC_TUNABLES"] = "glibc.malloc.hugetlb=1"
        changed = True
    if os.environ.get("GTAJAX_NO_REEXEC") == "1":
        if "jax" not in sys.modules and flag:
            os.environ["XLA_FLAGS"] = env["XLA_FLAGS"]
        return
    if changed:
        env["GTAJAX_NO_REEXEC"] = "1"  # exactly once
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, list(sys.orig_argv) if argv is None else list(argv), env)


def git_commit() -> str:
    """Short hash of the checkout gtajax runs from ('' outside a git checkout): results name it."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except OSError:
        return ""
