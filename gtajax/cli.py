"""Shared command-line plumbing: ``key=value`` arguments and one-line user errors."""

from __future__ import annotations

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
