"""Shared command-line plumbing: ``key=value`` arguments and one-line user errors."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import typing

from gtajax.atomic import temp_name


class UserError(Exception):
    """A user's mistake: printed as one line on stderr, exit status 2, no traceback."""


def fail(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


# ----------------------------------------------------------------------------- key=value
# One dialect for every command: ``key=value`` arguments, typed by the command's spec (a
# dataclass of fields with ``metadata["help"]``, or a dict of defaults), lists as ``a,b`` (the
# brackets of ``[a,b]`` optional, items optionally quoted), values literal (no interpolation).
def option(default, help: str):  # noqa: A002 - a key's default and its --help line
    """A command's key as a dataclass field: its default (lists copied per instance) and the help
    line ``--help`` prints (CleanRL style: every key named, defaulted and documented)."""
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata={"help": help})
    return dataclasses.field(default=default, metadata={"help": help})


def _type_name(t) -> str:
    if typing.get_origin(t) in (list, tuple):
        return f"list[{_type_name(typing.get_args(t)[0])}]"
    return getattr(t, "__name__", str(t))


def _spec(spec) -> list[tuple[str, object, object, str]]:
    """``(key, type, default, help)`` of every key of a dataclass type or a dict of defaults."""
    if dataclasses.is_dataclass(spec):
        hints = typing.get_type_hints(spec)
        rows = []
        for f in dataclasses.fields(spec):
            d = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            rows.append((f.name, hints[f.name], d, f.metadata.get("help", "")))
        return rows
    rows = []
    for k, d in spec.items():
        t = type(d)
        if isinstance(d, (list, tuple)):
            t = list[type(d[0]) if d else str]
        rows.append((k, t, d, ""))
    return rows


def _scalar(key: str, raw: str, t):
    """One scalar value of type ``t``; ``UserError`` naming the key and what is allowed."""
    if t is str:
        return raw
    if t is bool:
        low = raw.strip().lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise UserError(f"bad value {key}={raw!r}: not a boolean (true or false)")
    try:
        if t is int:
            try:
                return int(raw)
            except ValueError:
                v = float(raw)  # an integral float is that integer: total_steps=1e6
                if math.isfinite(v) and v.is_integer():
                    return int(v)
                raise ValueError from None
        if t is float:
            v = float(raw)
            if not math.isfinite(v) and raw.strip().lower() not in ("inf", "-inf", "+inf", "nan"):
                raise ValueError  # 1e400: an overflow, not a number the user meant
            return v
    except ValueError:
        raise UserError(f"bad value {key}={raw!r}: not {'an integer' if t is int else 'a number'}") from None
    raise UserError(f"bad value {key}={raw!r}: a {_type_name(t)} key is not settable from the command line")


def _unquote(s: str) -> str:
    s = s.strip()
    return s[1:-1] if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"" else s


def parse_value(key: str, raw: str, t):
    """The value ``raw`` (text of the command line) of a key of type ``t``: a scalar, or a list
    written ``a,b`` or ``[a,b]`` (``[]`` or nothing: empty)."""
    if typing.get_origin(t) not in (list, tuple):
        return _scalar(key, raw, t)
    body = raw.strip()
    if body.startswith("[") != body.endswith("]") or body.count("[") > 1 or body.count("]") > 1:
        raise UserError(f"bad value {key}={raw!r}: unbalanced brackets (a list is a,b or [a,b])")
    body = body[1:-1] if body.startswith("[") else body
    item = typing.get_args(t)[0]
    out = []
    for x in body.split(",") if body.strip() else []:
        try:
            out.append(_scalar(key, _unquote(x), item))
        except UserError as e:  # name the whole value, then the item
            raise UserError(f"bad value {key}={raw!r}: item {_unquote(x)!r} is {str(e).rsplit(': ', 1)[-1]}") from None
    return out


def check_value(key: str, v, t, where: str = ""):
    """A value read from a file (YAML already typed) against the key's type ``t``: the value,
    ints accepted for floats and integral floats for ints, or ``UserError`` in one line."""
    if typing.get_origin(t) in (list, tuple):
        if not isinstance(v, (list, tuple)):
            raise UserError(f"bad value {key}: {v!r}{where} is not a list")
        return [check_value(key, x, typing.get_args(t)[0], where) for x in v]
    ok = {bool: lambda x: isinstance(x, bool), str: lambda x: isinstance(x, str),
          int: lambda x: isinstance(x, int) and not isinstance(x, bool)
          or isinstance(x, float) and math.isfinite(x) and x.is_integer(),
          float: lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)}.get(t)
    if ok is None or not ok(v):
        raise UserError(f"bad value {key}: {v!r}{where} is not a {_type_name(t)}")
    return int(v) if t is int else float(v) if t is float else v


def parse_args(argv: list[str], spec, refuse: dict[str, str] | None = None) -> dict[str, object]:
    """``key=value`` arguments -> ``{key: value}`` of the keys given (typed by ``spec``, see
    :func:`_spec`); ``refuse`` maps keys that no longer exist to the reason, given in the error."""
    rows = {k: t for k, t, _, _ in _spec(spec)}
    out: dict[str, object] = {}
    for arg in argv:
        if "=" not in arg:
            raise UserError(f"bad argument {arg!r}: expected key=value (keys: {', '.join(rows)}; see --help)")
        k, raw = arg.split("=", 1)
        if refuse and k in refuse:
            raise UserError(f"bad argument {arg!r}: {k} is no longer a key ({refuse[k]})")
        if k not in rows:
            raise UserError(f"unknown key {k!r}; allowed: {', '.join(rows)} (see --help)")
        out[k] = parse_value(k, raw, rows[k])
    return out


def parse_kv(argv: list[str], allowed) -> dict[str, object]:
    """``key=value`` arguments over a spec's defaults: every key, given or defaulted."""
    return {**{k: d for k, _, d, _ in _spec(allowed)}, **parse_args(argv, allowed)}


def keys_help(spec) -> str:
    """The key table ``--help`` prints: name, type, default and meaning of every key."""
    rows = _spec(spec)
    w = max((len(r[0]) for r in rows), default=0)
    lines = ["keys (key=value; lists as a,b):"]
    for k, t, d, h in rows:
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        lines.append(f"  {k:<{w}}  {_type_name(t):<9} default {shown!r}")
        lines += textwrap.wrap(h, width=max(100, w + 60), initial_indent=" " * (w + 4), subsequent_indent=" " * (w + 4))
    return "\n".join(lines)


def print_help(text: str) -> None:
    """``--help`` on stdout; a reader that leaves early (``--help | head``) is no error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit


def start_line(name: str, what: str = "") -> None:
    """A command's first line (stdout; stderr keeps the one-line errors), printed at once so that
    nobody waits on a silent terminal while JAX loads and compiles."""
    print(f"{name}: starting (pid {os.getpid()})" + (f": {what}" if what else ""), flush=True)


def run_cli(doc: str, defaults, argv: list[str] | None, body,
            errors: tuple[type[BaseException], ...] = (), name: str = "", what: str = "",
            positional: str = "") -> int:
    """The ``main`` of every ``key=value`` command: ``-h``/``--help`` prints ``doc`` and the key
    table (:func:`keys_help`); the arguments are parsed against ``defaults`` (a dataclass type
    or a dict of defaults) and handed to ``body(args) -> int | None``; a ``UserError`` (or
    one of ``errors``, e.g. ``ValueError`` where bad values surface so) becomes one line on stderr
    and exit status 2, an ``OSError`` one line naming the file.  With ``name``, the
    :func:`start_line` (``what`` it does first) comes once the arguments parse.  With
    ``positional``, one bare argument (no ``=``) is that key's value (a command's older form,
    ``command <folder>``); more than one stays an error.  Returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    bare = [a for a in argv if "=" not in a and not a.startswith("-")]
    if positional and len(bare) == 1:  # the older form `command <value>`: positional=<value>
        argv = [f"{positional}={a}" if a in bare else a for a in argv]
    if any(x in ("-h", "--help") for x in argv):
        print_help(doc.rstrip() + "\n\n" + keys_help(defaults))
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


def check_out_file(out: str, example: str, suffix: str = "", why: str = "") -> str:
    """Fail early (``UserError``, one line) unless the file ``out`` can be written, before a
    command does its work: not a folder, ending in ``suffix`` where one is required (``why``
    says why), in a folder that exists, and both the file and its atomic write's temporary file
    (``gtajax.atomic``) can be created there — probed for real, then removed.  ``example`` names
    a good value in the message.  Returns ``out``."""
    p = os.path.abspath(out)
    if suffix and (os.path.isdir(p) or not out.lower().endswith(suffix)):
        raise UserError(f"out={out!r}: give a {suffix} file path ({why})")
    if os.path.isdir(p):
        raise UserError(f"out={out!r} is a folder; give a file path such as {example}")
    folder = os.path.dirname(out) or "."
    if not os.path.isdir(folder):
        raise UserError(f"cannot write out={out!r}: folder {folder!r} does not exist")
    try:
        existed = os.path.exists(p)
        with open(p, "ab"):
            pass
        if not existed:
            os.unlink(p)
        with open(temp_name(p), "wb"):
            pass
        os.unlink(temp_name(p))
    except OSError as e:
        raise UserError(f"cannot write out={out!r}: {e.strerror or e}") from None
    return out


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


def git_commit(folder: str | None = None) -> str:
    """Short hash of the checkout gtajax runs from — or of the one holding ``folder`` — ('' outside
    a git checkout): results name it."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=folder or os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    except OSError:
        return ""
