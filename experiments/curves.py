"""``python -m experiments.curves runs=a,b,c`` — learning curves of training runs, side by side.

Reads each run's ``metrics.jsonl`` (a run folder, or a ``.jsonl`` file directly) and prints, at a
few env-step marks, the success rate, mean episode length and policy entropy over the logged
updates around that mark (a window of ``window`` updates, to smooth the per-update noise), as a
Markdown table; ``out=curves.md`` also writes it. (For the full curves in the rerun viewer:
``python -m gtajax.replay metrics=<run> out=curves.rrd``.) Marks past a run's end are left blank.

    python -m experiments.curves runs=semi25=runs/semi25-s0,runs/baseline-s0 marks=1e6,5e6 out=curves.md
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

from gtajax.cli import UserError, git_commit, option, run_cli


@dataclasses.dataclass
class CurvesArgs:
    """The keys of ``python -m experiments.curves`` (``--help`` prints them)."""

    runs: list[str] = option([], "run folders or metrics .jsonl files (required); name=path labels one")
    marks: list[int] = option([500_000, 1_000_000, 2_000_000, 5_000_000, 10_000_000],
                          "env steps at which to read the curves (e.g. 5e5,1e6)")
    window: int = option(5, "logged updates averaged per mark")
    out: str = option("", "also write the table to this Markdown file")


COLUMNS = (("sr", "SR", 3), ("mean_length", "length", 1), ("entropy", "entropy", 2))


def read_rows(path: str) -> list[dict]:
    f = path if path.endswith(".jsonl") else os.path.join(path, "metrics.jsonl")
    if not os.path.exists(f):
        raise UserError(f"no metrics at {f!r} (give run folders or metrics .jsonl files)")
    rows = []
    with open(f) as fh:
        for n, line in enumerate(fh, 1):
            if line.strip():
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    raise UserError(f"{f}: line {n} is not JSON") from None
    if not rows:
        raise UserError(f"{f} is empty")
    return rows


def at_mark(rows: list[dict], mark: int, window: int) -> dict | None:
    """Episode-weighted means over the ``window`` logged updates ending at the last one ≤ mark."""
    upto = [r for r in rows if r["env_steps"] <= mark]
    if not upto or rows[-1]["env_steps"] < mark * 0.98:
        return None
    w = upto[-window:]
    eps = sum(max(r.get("episodes", 0), 0) for r in w)
    out = {"env_steps": w[-1]["env_steps"]}
    for key, _, _ in COLUMNS:
        vals = [(r.get(key), max(r.get("episodes", 0), 0)) for r in w if r.get(key) is not None]
        if key == "entropy":
            out[key] = sum(v for v, _ in vals) / max(len(vals), 1)
        else:
            out[key] = sum(v * e for v, e in vals) / max(eps, 1)
    return out


def _label(v: float) -> str:
    return f"{v / 1e6:g}M" if v >= 1e6 else f"{v / 1e3:g}K"


def table(runs: list[tuple[str, list[dict]]], marks: list[int], window: int) -> str:
    head = "| run | " + " | ".join(f"{_label(m)} SR / len / H" for m in marks) + " |"
    lines = [head, "|" + " --- |" * (len(marks) + 1)]
    for name, rows in runs:
        cells = []
        for m in marks:
            p = at_mark(rows, m, window)
            cells.append("" if p is None else f"{p['sr']:.3f} / {p['mean_length']:.1f} / {p['entropy']:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_cli(__doc__, CurvesArgs, argv, lambda a: _run(a, argv))  # no start line: it prints its table at once


def _run(a: dict, argv: list[str]) -> int:
    specs = [s for s in a["runs"] if s]
    if not specs:
        raise UserError("runs= is required: comma-separated run folders or metrics .jsonl files")
    marks = a["marks"]
    if int(a["window"]) < 1:
        raise UserError(f"window={a['window']!r}: must be a positive integer")
    runs = []
    for s in specs:
        name, _, path = s.rpartition("=") if "=" in s else (None, "", s)
        runs.append((name or os.path.basename(os.path.normpath(path)).removesuffix(".jsonl"), read_rows(path)))
    md = table(runs, marks, int(a["window"]))
    print(md)
    if a["out"]:
        cmd = "python -m experiments.curves " + " ".join(argv)
        with open(a["out"], "w") as f:
            f.write(f"<!-- {cmd} (commit {git_commit()}) -->\n"
                    f"Success rate / mean episode length / policy entropy over the {a['window']} logged updates "
                    f"up to each mark.\n\n{md}\n")
        print(f"wrote {a['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
