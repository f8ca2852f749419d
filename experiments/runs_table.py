"""``results/runs.md``: one row per run behind the tables (written by ``python -m experiments.tables``).

A table cell is a mean over seeds; this file is what it is made of: for every evaluation report
the tables used, the run's SR with and without the teacher on each split, its episode length and
Ask rate, the command that trained it and the commits of its training and of its evaluation
(from the report: ``training`` is the run's provenance, :mod:`gtajax.run.provenance`).  Runs
trained before runs kept their provenance say so instead of a guessed command.
"""
from __future__ import annotations

from gtajax.evaluate.report import split_metrics
from gtajax.run import provenance

# the order of the rows: the methods as the paper introduces them, the noisy evaluation last
ORDER = ("baseline", "semi25", "semi75", "feedback", "binary", "language", "feedback+noise")
SHORT = {"both_seen": "both seen", "unseen_scenes": "unseen scenes", "unseen_objects": "unseen objects",
         "both_unseen": "both unseen"}
NOT_RECORDED = "not recorded (trained before runs kept their command)"


def _pair(rep, split, key, fmt):
    """``present / absent`` of one metric ('–' for a half the report lacks); the Baseline, which
    has no teacher, shows its teacher-absent value alone."""
    vals = [split_metrics(rep, split, t) for t in (True, False)]
    if rep.get("curriculum") == "baseline":
        vals = vals[1:]
    return " / ".join("–" if v is None or v.get(key) is None else fmt(v[key]) for v in vals)


def run_rows(reps: dict, splits) -> list[str]:
    """The markdown table of every report in ``reps`` (``{method key: [report, …]}``, as
    ``experiments.tables.collect`` returns it), one row per report, in ``ORDER`` and seed order."""
    sr = lambda x: f"{100 * x:.1f}"  # noqa: E731
    head = ["| run | " + " | ".join(f"SR % {SHORT.get(s, s)}" for s in splits) +
            " | length, both seen | ask %, both seen | trained by | commits: training; evaluation |",
            "|---|" + "---|" * (len(splits) + 4)]
    rows = []
    for key in sorted(reps, key=lambda k: (ORDER.index(k) if k in ORDER else len(ORDER), k)):
        for rep in sorted(reps[key], key=lambda r: r.get("train_seed", 0)):
            name = f"{rep.get('curriculum', key)}-s{rep.get('train_seed', '?')}" + (" (noisy masks)" if "+noise" in key
                                                                                   else "")
            command, commits = provenance.summary(provenance.carried({provenance.KEY: rep.get("training")}))
            cells = [_pair(rep, s, "sr", sr) for s in splits]
            no_ask = rep.get("curriculum") == "baseline"  # the Baseline has no Ask action
            cells += [_pair(rep, splits[0], "mean_length", lambda x: f"{x:.1f}"),
                      "–" if no_ask else _pair(rep, splits[0], "ask_pct", lambda x: f"{x:.1f}")]
            cells += [f"`{command}`" if command else NOT_RECORDED, f"{commits or '–'}; {rep.get('commit') or '–'}"]
            rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return head + rows


def lines(reps: dict, splits, cmd: str, commit: str) -> list[str]:
    """The whole ``runs.md``."""
    return ["# The runs behind the tables", "", f"Command: `{cmd}`  ", f"Commit: `{commit}`", "",
            "One row per evaluation report the tables use (`evals/<method>-s<seed>[-noisy].json`). Each "
            "SR cell is *with the teacher / without it* (the Baseline has no teacher: one number); "
            "length and ask % likewise, on both seen. *trained by*: the command of the run's first "
            "start (and the updates it was resumed at); *commits*: the code that trained it, then the "
            "code that evaluated it.", ""] + run_rows(reps, splits)
