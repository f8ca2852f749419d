"""Training curves: every numeric field of a run's ``metrics.jsonl`` as rerun Scalars on an
``env_steps`` timeline (``python -m gtajax.replay metrics=<run> out=curves.rrd``).  Needs rerun,
not JAX."""

from __future__ import annotations

import json
import math
from typing import Iterator

import rerun as rr

from gtajax.replay.checks import metrics_file
from gtajax.replay.recording import recording


def _numeric_fields(obj, prefix: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(obj, bool):
        yield prefix, float(obj)
    elif isinstance(obj, (int, float)):
        if math.isfinite(float(obj)):
            yield prefix, float(obj)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numeric_fields(v, f"{prefix}/{k}" if prefix else str(k))


def record_metrics(path, out: str) -> tuple[int, int]:
    """Log every numeric field of a ``metrics.jsonl`` (nested dicts flattened with ``/``) as
    ``metrics/<field>`` Scalars on the ``env_steps`` timeline.  Lines that are not JSON objects
    or lack a numeric ``env_steps`` are skipped.  Returns (lines logged, lines skipped)."""
    p = metrics_file(path)
    logged = skipped = 0
    with recording(out, "gtajax-metrics") as rec, p.open(encoding="utf-8") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except ValueError:
                skipped += 1
                continue
            steps = row.get("env_steps") if isinstance(row, dict) else None
            if isinstance(steps, bool) or not isinstance(steps, (int, float)) or not math.isfinite(steps):
                skipped += 1
                continue
            rec.set_time("env_steps", sequence=int(steps))
            for name, v in _numeric_fields({k: v for k, v in row.items() if k != "env_steps"}):
                rec.log(f"metrics/{name}", rr.Scalars(v))
            logged += 1
    return logged, skipped
