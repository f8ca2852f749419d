"""Shared helpers for the benchmarks: timing, JSON output, tables, huge pages."""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import time
from datetime import datetime, timezone
from pathlib import Path

from gtajax.atomic import write_text

RESULTS = Path(__file__).resolve().parent / "results"


def ensure_hugepages() -> None:
    """Re-exec once with huge-page malloc (see ``gtajax.cli.reexec_with_hugepages``)."""
    from gtajax.cli import reexec_with_hugepages

    reexec_with_hugepages()


def devices_arg(argv) -> int:
    """``devices=N`` of a benchmark's command line (the last one given, as the command reads it),
    read before the command parses its arguments: the device count must be set before XLA starts.
    0 when absent or not an integer (the command's own parse then names the mistake) = one per core."""
    from gtajax.cli import UserError, parse_value

    n = 0
    for a in argv:
        if a.startswith("devices="):
            try:
                n = parse_value("devices", a.split("=", 1)[1], int)
            except UserError:
                n = 0
    return n


def timeit(fn, repeats: int = 5) -> float:
    """Median wall seconds of ``fn()`` (which must block until its result is ready)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def machine() -> dict:
    import jax

    from gtajax.cli import git_commit

    commit = git_commit()
    return {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "commit": commit,
        "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES"),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
    }


def write_json(name: str, payload: dict, out_dir: Path | None = None) -> Path:
    out = Path(out_dir) if out_dir else RESULTS
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    write_text(str(path), json.dumps(payload, indent=2, default=float))
    return path


def table(rows: list[dict], columns: list[str]) -> str:
    """A Markdown table of ``rows`` (dicts) over ``columns``."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
        if isinstance(v, int):
            return f"{v:,}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)
