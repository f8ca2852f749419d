"""JAX's persistent compilation cache for the commands that compile the same programs run after
run: ``python -m gtajax.train`` and ``python -m gtajax.evaluate``.

Every run builds its kitchens' pose caches (≈ 15 XLA compiles per kitchen, 3–4 s of a 6–9 s
build here) and compiles its update or its evaluator (20–40 s); a second seed, a resumed run or
the next evaluation of the same kind of agent compiles the same programs again.  With the cache
they are loaded from disk.  A cached executable is the one XLA would compile, so results are
unchanged (a resumed run stays bit-for-bit).

On by default in ``$XDG_CACHE_HOME/gtajax/xla`` (``~/.cache/gtajax/xla``).
``GTAJAX_COMPILE_CACHE=0`` turns it off, ``GTAJAX_COMPILE_CACHE=<folder>`` puts it elsewhere, and
a ``JAX_COMPILATION_CACHE_DIR`` set by the user is left as it is.  The benchmarks do not enable it
(compile time is one of their figures); the tests turn it off (``tests/conftest.py``).  JAX treats
the folder as trusted code: keep it private.

The built kitchens have their own cache beside it, ``~/.cache/gtajax/banks``
(:mod:`gtajax.bank_cache`, ``GTAJAX_BANK_CACHE``).
"""

from __future__ import annotations

import os

import jax

MIN_COMPILE_SECONDS = 0.2  # programs that compile faster are not worth a file


def cache_base() -> str:
    """``$XDG_CACHE_HOME/gtajax`` (``~/.cache/gtajax``): where gtajax's caches live by default."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "gtajax")


def folder_from_env(variable: str, default_name: str) -> str | None:
    """A cache folder chosen by an environment variable: ``0``/``false``/``no``/``off`` → None
    (off), empty or ``1``/``true``/``yes``/``on`` → ``cache_base()/default_name``, anything else
    is the folder itself (``~`` expanded, made absolute)."""
    choice = os.environ.get(variable, "").strip()
    if choice.lower() in ("0", "false", "no", "off"):
        return None
    if choice and choice.lower() not in ("1", "true", "yes", "on"):
        return os.path.abspath(os.path.expanduser(choice))
    return os.path.join(cache_base(), default_name)


def cache_dir() -> str | None:
    """The folder the commands cache compiled programs in, or None when the cache is off."""
    return folder_from_env("GTAJAX_COMPILE_CACHE", "xla")


def enable() -> str | None:
    """Turn the cache on for this process (before its first compile); returns its folder."""
    if jax.config.jax_compilation_cache_dir:  # the user's own JAX_COMPILATION_CACHE_DIR
        return jax.config.jax_compilation_cache_dir
    path = cache_dir()
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # an unwritable home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
