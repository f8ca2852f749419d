"""``results/summary.md``: the tables' success rates in one short table (written by
``python -m experiments.tables table=all``; the README quotes it).

One row per method and teacher setting that has a report — Tables I and IV's SR, mean ± std over
seeds, the paper's number in brackets — with the split columns in the paper's reading order (seen
first).
"""
from __future__ import annotations

from experiments import paper

COLUMNS = ("both_seen", "unseen_scenes", "unseen_objects", "both_unseen")
HEAD = ("both seen", "unseen scenes", "unseen objects", "both unseen")
# (label, table, key in that table's data, the key of the paper's number in that table)
ROWS = (
    ("Feedback, teacher present", 1, "present/feedback", (True, "feedback")),
    ("Feedback, teacher absent", 1, "absent/feedback", (False, "feedback")),
    ("Semi-75, teacher present", 1, "present/semi75", (True, "semi75")),
    ("Semi-75, teacher absent", 1, "absent/semi75", (False, "semi75")),
    ("Semi-25, teacher present", 1, "present/semi25", (True, "semi25")),
    ("Semi-25, teacher absent", 1, "absent/semi25", (False, "semi25")),
    ("Baseline", 1, "absent/baseline", (False, "baseline")),
    ("Feedback, noisy masks (teacher present)", 4, "noisy", "noisy"),
    ("Binary feedback, teacher present", 4, "binary", "binary"),
    ("Language feedback, teacher present", 4, "language", "language"),
)


def _sr(st) -> str:
    if st is None:
        return "–"
    return f"{100 * st['mean']:.1f}" + (f" ± {100 * st['std']:.1f}" if st["n"] > 1 else "")


def lines(data: dict, cmd: str, commit: str) -> list[str]:
    """``data``: ``{table number: that table's data}`` (as the table writers return it)."""
    papers = {1: paper.TABLE1, 4: paper.TABLE4}
    order = {s: i for i, s in enumerate(paper.SPLIT_ORDER)}
    out = ["# SR (%) of Tables I and IV at a glance", "", f"Command: `{cmd}`  ", f"Commit: `{commit}`", "",
           "Mean ± std over the seeds that have a report (`seeds`), the paper's number in brackets; "
           "every cell and its seeds: `table1.md`, `table4.md`, `runs.md`.", "",
           "| | seeds | " + " | ".join(HEAD) + " |", "| --- | --- |" + " --- |" * len(HEAD)]
    for label, table, key, pkey in ROWS:
        d = data.get(table, {}).get(key)
        if d is None or not any(d.get(f"sr/{s}") for s in COLUMNS):  # no seed of this method has a report
            continue
        p = papers[table][pkey]["sr"]
        first = d.get(f"sr/{COLUMNS[0]}")
        cells = [f"{_sr(d.get(f'sr/{s}'))} ({p[order[s]]})" for s in COLUMNS]
        out.append(f"| {label} | {first['n'] if first else 0} | " + " | ".join(cells) + " |")
    return out
