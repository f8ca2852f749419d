"""``python -m experiments.tables table=all`` — the paper's Tables I–IV with gtajax's own commands.

For every table it needs, this trains the runs (``python -m gtajax.train``), evaluates them
(``python -m gtajax.evaluate``) and writes ``experiments/results/table<N>.md`` and ``.json``:
mean ± standard deviation over seeds beside the paper's numbers, with the command and the commit;
with ``table=all`` also ``runs.md``, one row per run behind them, with the command and commits that
trained and evaluated it (:mod:`experiments.runs_table`), and ``summary.md``, Tables I and IV's
success rates in one short table (:mod:`experiments.summary`).

It resumes where it stopped: a finished run (its checkpoint says ``finished``) is reused, an
unfinished one continues with ``resume=true``, an evaluation whose ``eval.json`` matches the
requested settings is reused.  So the full set can be completed over several invocations.

A table with nothing in it (no run, no archived report for any of its methods) is an error, one
line naming what is missing (exit 2); cells without a report are listed on stderr and shown as –.

    python -m experiments.tables table=1 seeds=1 train_args="num_envs=256 lr=1e-3"
    python -m experiments.tables only_report=true
    python -m experiments.tables train=false     # evaluate the runs that finished elsewhere, train nothing

Run folders are not committed; every evaluation report a table uses is archived (without its
per-episode records) as ``results/evals/<method>-s<seed>[-noisy].json`` and its run's
``metrics.jsonl`` and ``config.yaml`` as ``results/metrics/<method>-s<seed>.{jsonl,config.yaml}``;
an archived report stands in for a run that is not there — so a fresh clone rewrites the tables from the committed
reports, and trains only what is missing.  A Baseline's archived report also gives γ for the other
methods of its seed (10 % of its average Δλ over all actions, both seen, teacher absent).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time

from experiments import paper, runs_table, summary
from gtajax.atomic import copy_file, write_json
from gtajax.checkpoint import finished as _finished
from gtajax.cli import UserError, git_commit, option, run_cli
from gtajax.evaluate.report import made_by_pool, split_metrics, without_records
from gtajax.learn.config import config_dict, config_from_dict, run_identity
from gtajax.run.folder import identity_diff, read_yaml
from gtajax.train import parse_config


@dataclasses.dataclass
class TablesArgs:
    """The keys of ``python -m experiments.tables`` (``--help`` prints them)."""

    table: str = option("all", "which table: 1, 2, 3, 4 or all")
    seeds: int = option(3, "training seeds per method (0 .. seeds-1)")
    total_steps: int = option(10_000_000, "training steps of each run")
    episodes: int = option(100, "evaluation episodes per kitchen and object")
    runs: str = option("experiments/runs", "folder of the run folders (<method>-s<seed>)")
    results: str = option("experiments/results", "where the tables, archived reports and metrics go")
    train_args: str = option("", "extra key=value pairs for python -m gtajax.train, space separated")
    only_report: bool = option(False, "write the tables from what exists; train and evaluate nothing")
    train: bool = option(True, "train the missing runs (false: evaluate the finished ones, train nothing — "
                               "for runs trained elsewhere, e.g. several at a time)")
    stop_sharpness: float = option(0.0, "evaluate the gated Stop at this sharpness (python -m gtajax.evaluate's "
                                   "key; 0 = each run's own, as trained); use its own results folder")


TABLE_METHODS = {1: ("baseline", "feedback", "semi25", "semi75"), 2: ("baseline", "feedback", "semi25", "semi75"),
                 3: ("feedback", "semi25", "semi75"), 4: ("baseline", "binary", "language", "feedback")}
SPLITS = paper.SPLIT_ORDER


def _run_dir(a, method, seed):
    return os.path.join(a["runs"], f"{method}-s{seed}")


def _wanted_identity(a, method, seed) -> dict:
    """The identity (``run_identity``) of the run this table would train for ``method``/``seed``:
    today's defaults, ``train_args`` and the table's keys."""
    cfg = parse_config([f"curriculum={method}", f"seed={seed}", f"total_steps={a['total_steps']}",
                        *a["train_args"].split()])
    return run_identity(config_dict(cfg))


def _differs(a, method, seed, path) -> str:
    """'' when the run whose ``config.yaml`` is at ``path`` is the one this table would train,
    else what differs (``key: theirs vs wanted``, or that there is no such file)."""
    if not os.path.exists(path):
        return f"no {path}"
    try:
        have = run_identity(config_dict(config_from_dict(read_yaml(path) or {}, where=f" in {path}")))
    except UserError as e:  # e.g. a run of an encoder this gtajax no longer has
        return str(e)
    return identity_diff(have, _wanted_identity(a, method, seed))


def _sh(cmd: list[str]) -> None:
    print("$ " + " ".join(cmd), flush=True)
    r = subprocess.run(cmd)
    if r.returncode != 0:
        raise UserError(f"command failed with exit code {r.returncode}: {' '.join(cmd)}")


def ensure_run(a, method, seed) -> str:
    d = _run_dir(a, method, seed)
    if _finished(d):
        why = _differs(a, method, seed, os.path.join(d, "config.yaml"))
        if why:
            raise UserError(f"{d} was trained with other settings than this table's ({why}); move it away, "
                            "or give the table the same train_args and total_steps")
        return d
    if a["only_report"] or not a["train"]:
        raise FileNotFoundError(d)
    cmd = [sys.executable, "-m", "gtajax.train", f"curriculum={method}", f"seed={seed}",
           f"total_steps={a['total_steps']}", f"out={d}", "quiet=true", *a["train_args"].split()]
    if any(os.path.exists(os.path.join(d, n)) for n in ("checkpoint.npz", "config.yaml")):
        cmd.append("resume=true")  # also a run stopped before its first checkpoint (from update 0)
    _sh(cmd)
    return d


def _archived(a, method, seed, noise=False) -> str:
    """Where an evaluation report is kept under ``results`` (committed: run folders are not)."""
    return os.path.join(a["results"], "evals", f"{method}-s{seed}{'-noisy' if noise else ''}.json")


def _want(a, noise) -> dict:
    """The evaluation settings a report must have been made with to be used."""
    return {"episodes": a["episodes"], "noise": noise, "stop_sharpness": a["stop_sharpness"]}


# evaluation settings that reports older than their key were made with
EVAL_DEFAULTS = {"stop_sharpness": 0.0}


def _archived_report(a, method, seed, noise=False) -> dict | None:
    """The archived report, when it was made with this table's evaluation settings of a run
    trained with this table's training settings (its archived ``config.yaml``): the report of an
    agent trained at older defaults stands in for nothing."""
    if _differs(a, method, seed, _archived_config(a, method, seed)):
        return None
    return _matching(_archived(a, method, seed, noise), _want(a, noise))


def _archived_training(a, method, seed, suffix) -> str:
    """Where a run's learning curve (``.jsonl``) or config (``.config.yaml``) is kept under ``results``."""
    return os.path.join(a["results"], "metrics", f"{method}-s{seed}{suffix}")


def _archived_config(a, method, seed) -> str:
    return _archived_training(a, method, seed, ".config.yaml")


def _matching(path, want) -> dict | None:
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError) as e:
        raise UserError(f"unreadable evaluation report {path}: {type(e).__name__}; delete it to re-evaluate") from None
    if not isinstance(rep, dict) or not isinstance(rep.get("results"), list):
        raise UserError(f"{path} is not an evaluation report; delete it to re-evaluate")
    if not all(rep.get("eval", {}).get(k, EVAL_DEFAULTS.get(k)) == v for k, v in want.items()):
        return None
    return rep if made_by_pool(rep) else None


def _archive(a, method, seed, noise, rep) -> dict:
    path = _archived(a, method, seed, noise)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    # the per-episode records stay in the run folder (megabytes); the metrics are what tables use
    write_json(path, without_records(rep))
    return rep


def _gamma_arg(a, seed) -> str:
    """γ for evaluating seed ``seed`` (§IV-A): from the Baseline run of that seed when it is here,
    else from its archived report (10 % of its average Δλ over all actions, both seen, teacher
    absent — the same episodes ``baseline=`` would evaluate), else the Baseline is trained."""
    d = _run_dir(a, "baseline", seed)
    if not _finished(d):  # its report as trained, as evaluate's baseline= reads it (γ never at a sharper Stop)
        m = split_metrics(_archived_report(dict(a, stop_sharpness=0.0), "baseline", seed), "both_seen", False)
        if m and m.get("all_dlambda") is not None:
            return f"gamma={0.1 * m['all_dlambda']!r}"
    return f"baseline={ensure_run(a, 'baseline', seed)}"


def ensure_eval(a, method, seed, noise=False, archived=None) -> dict:
    """The finished run's evaluation report: the run folder's when it matches the settings, else
    (``only_report``) its ``archived`` copy, else evaluate now.  Every report used is archived, so
    the tables can be rewritten from a clone without the run folders."""
    d = _run_dir(a, method, seed)
    k = a["stop_sharpness"]  # a report per setting in the run folder: the as-trained eval.json stays
    name = f"eval{'_noisy' if noise else ''}{f'_stop{k:g}' if k else ''}.json"
    path = os.path.join(d, name)
    rep = _matching(path, _want(a, noise))
    if rep is not None:
        return _archive(a, method, seed, noise, rep)
    if archived is not None and a["only_report"]:
        return archived
    if a["only_report"]:
        raise FileNotFoundError(path)
    cmd = [sys.executable, "-m", "gtajax.evaluate", f"run={d}", f"episodes={a['episodes']}", f"out={path}",
           "quiet=true", f"noise={'true' if noise else 'false'}", f"stop_sharpness={k!r}"]
    if method != "baseline":
        cmd.append(_gamma_arg(a, seed))
    _sh(cmd)
    with open(path) as f:
        return _archive(a, method, seed, noise, json.load(f))


def _stat(values):
    v = [x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return None
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return {"mean": m, "std": sd, "n": len(v), "values": v}


def _cell(s, scale=100.0, digits=1):
    if s is None:
        return "–"
    if s["n"] == 1:  # one seed: no spread to show
        return f"{s['mean'] * scale:.{digits}f}"
    return f"{s['mean'] * scale:.{digits}f} ± {s['std'] * scale:.{digits}f}"


def _metric(reports, split, teacher, key):
    found = (split_metrics(rep, split, teacher) for rep in reports)
    return _stat([m[key] for m in found if m is not None])


def _report(a, method, seed, noise=False) -> dict:
    """An archived report (``results/evals/``, what a fresh clone has) stands in for a run that is
    not here: nothing is retrained for it."""
    archived = _archived_report(a, method, seed, noise)
    if archived is not None and not _finished(_run_dir(a, method, seed)):
        return archived
    _archive_training(a, method, seed, ensure_run(a, method, seed))
    return ensure_eval(a, method, seed, noise, archived)


def _archive_training(a, method, seed, run_dir) -> None:
    """A finished run's learning curve and config, kept (committed) as
    ``results/metrics/<method>-s<seed>.{jsonl,config.yaml}`` beside its evaluation report."""
    os.makedirs(os.path.join(a["results"], "metrics"), exist_ok=True)
    for src, suffix in (("metrics.jsonl", ".jsonl"), ("config.yaml", ".config.yaml")):
        path = os.path.join(run_dir, src)
        if os.path.exists(path):
            copy_file(path, _archived_training(a, method, seed, suffix))


def collect(a, methods, noise_for=(), missing=None):
    """``{method: [report per seed found]}``; the (method, seed) pairs without a report are
    appended to ``missing`` when given."""
    reps = {}
    for key, m, noise in [(m, m, False) for m in methods] + [(m + "+noise", m, True) for m in noise_for]:
        reps[key] = []
        for s in range(a["seeds"]):
            try:
                reps[key].append(_report(a, m, s, noise=noise))
            except FileNotFoundError:
                if missing is not None:
                    missing.append(f"{key} s{s}")
    return reps


def _header(n, title, a, cmd, reps):
    return [f"# Table {n}: {title}", "", f"Command: `{cmd}`  ", f"Commit: `{git_commit()}`  ",
            f"Seeds: {_seed_counts(a, reps)}; {a['total_steps']:,} training steps each, {a['episodes']} evaluation "
            "episodes per kitchen and object. gtajax: mean ± std over seeds (a bare number: one seed); paper: the "
            "published number in brackets; – : no finished run yet.", ""]


def _seed_counts(a, reps):
    """How many seeds each method's cells average: ``3`` when all have the ``seeds`` asked for,
    else each method's count (a table made with ``seeds=5`` where only some methods have 5)."""
    counts = {m: len(r) for m, r in reps.items()}
    if set(counts.values()) == {a["seeds"]}:
        return str(a["seeds"])
    return ", ".join(f"{m} {c}" for m, c in counts.items()) + f" (of seeds 0-{a['seeds'] - 1})"


def table1(a, reps, cmd):
    rows = ["| teacher | method | " + " | ".join(f"SR {s}" for s in SPLITS) + " | " +
            " | ".join(f"SPL {s}" for s in SPLITS) + " |", "|---|---|" + "---|" * 8]
    data = {}
    for (teacher, m), p in paper.TABLE1.items():
        cells, d = [], {}
        for key in ("sr", "spl"):
            for i, s in enumerate(SPLITS):
                st = _metric(reps.get(m, []), s, teacher, key)
                d[f"{key}/{s}"] = st
                cells.append(f"{_cell(st)} ({p[key][i]})")
        data[f"{'present' if teacher else 'absent'}/{m}"] = d
        rows.append(f"| {'present' if teacher else 'absent'} | {m} | " + " | ".join(cells) + " |")
    return _header(1, "SR / SPL (%) — gtajax (paper)", a, cmd, reps) + rows + _by_seed(data, "sr"), data


def _by_seed(data, key):
    """The table's ``key`` cells seed by seed (what a mean ± std hides: a method whose seeds land
    in different optima), in seed order over the seeds that have a report."""
    rows = ["", f"{key.upper()} (%) per seed, in seed order (the seeds that have a report):", "",
            "| row | " + " | ".join(SPLITS) + " |", "|---|" + "---|" * len(SPLITS)]
    for name, d in data.items():
        rows.append(f"| {name} | " + " | ".join(_seeds_cell(d[f"{key}/{s}"]) for s in SPLITS) + " |")
    return rows


def _seeds_cell(s, scale=100.0, digits=1):
    """:func:`_cell`'s per-seed twin: each seed's value, in seed order."""
    return "–" if s is None else ", ".join(f"{v * scale:.{digits}f}" for v in s["values"])


def table2(a, reps, cmd):
    rows = ["| teacher | method | " + " | ".join(f"nav {s}" for s in SPLITS) + " | " +
            " | ".join(f"ask {s}" for s in SPLITS) + " |", "|---|---|" + "---|" * 8]
    data = {}
    for (teacher, m), p in paper.TABLE2.items():
        cells, d = [], {}
        for key, pk in (("nav_dlambda", "nav"), ("ask_dlambda", "ask")):
            for i, s in enumerate(SPLITS):
                st = _metric(reps.get(m, []), s, teacher, key)
                d[f"{key}/{s}"] = st
                pv = "–" if p[pk] is None else p[pk][i]
                cells.append(f"{_cell(st, 1.0, 2)} ({pv})")
        data[f"{'present' if teacher else 'absent'}/{m}"] = d
        rows.append(f"| {'present' if teacher else 'absent'} | {m} | " + " | ".join(cells) + " |")
    return _header(2, "average decrease in uncertainty per navigation / Ask action — gtajax (paper)", a, cmd, reps) + rows, data


def table3(a, reps, cmd):
    keys = (("ask_pct", "ask"), ("consecutive_pct", "consecutive"), ("vapid_pct", "vapid"),
            ("insignificant_pct", "insignificant"))
    rows = ["| method | statistic | " + " | ".join(SPLITS) + " |", "|---|---|" + "---|" * 4]
    data = {}
    for m, p in paper.TABLE3.items():
        for key, pk in keys:
            cells = []
            for i, s in enumerate(SPLITS):
                st = _metric(reps.get(m, []), s, True, key)
                data[f"{m}/{key}/{s}"] = st
                cells.append(f"{_cell(st, 1.0)} ({p[pk][i]})")
            rows.append(f"| {m} | % {pk} | " + " | ".join(cells) + " |")
    gam = sorted({rep.get("gamma") for r in reps.values() for rep in r})
    return _header(3, "ask statistics (%), teacher present — gtajax (paper)", a, cmd, reps) + rows + [
        "", f"γ used (10 % of the Baseline's average Δλ over all actions, per seed): {gam}"], data


def table4(a, reps, cmd):
    rows = ["| method | " + " | ".join(f"SR {s}" for s in SPLITS) + " | " +
            " | ".join(f"SPL {s}" for s in SPLITS) + " |", "|---|" + "---|" * 8]
    data, shown = {}, {}  # shown: the reports of the rows (the header counts their seeds; not the Baseline's)
    for m, p in paper.TABLE4.items():
        src = "feedback+noise" if m == "noisy" else m
        shown[src] = reps.get(src, [])
        cells, d = [], {}
        for key in ("sr", "spl"):
            for i, s in enumerate(SPLITS):
                st = _metric(reps.get(src, []), s, True, key)
                d[f"{key}/{s}"] = st
                cells.append(f"{_cell(st)} ({p[key][i]})")
        data[m] = d
        rows.append(f"| {m} | " + " | ".join(cells) + " |")
    return _header(4, "feedback variations, teacher present: SR / SPL (%) — gtajax (paper)", a, cmd, shown) + rows, data


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_cli(__doc__, TablesArgs, argv, lambda a: _run(a, argv), name="experiments.tables")


def _run(a: dict, argv: list[str]) -> int:
    tables = (1, 2, 3, 4) if a["table"] == "all" else (int(a["table"]),) if a["table"] in ("1", "2", "3", "4") else None
    if not tables:
        raise UserError(f"table={a['table']!r}; allowed: 1, 2, 3, 4, all")
    for k in ("seeds", "episodes", "total_steps"):
        if a[k] <= 0:
            raise UserError(f"{k} must be a positive integer, got {a[k]}")
    cmd = "python -m experiments.tables " + " ".join(argv)
    t0 = time.time()
    collected = {}
    for n in tables:  # everything first: a table with nothing in it is an error, before any is written
        missing: list[str] = []
        reps = collect(a, TABLE_METHODS[n], noise_for=("feedback",) if n == 4 else (), missing=missing)
        if not any(reps.values()):
            raise UserError(f"table {n} would be empty: no finished run in runs={a['runs']!r} and no archived "
                            f"report in {os.path.join(a['results'], 'evals')!r} for {', '.join(reps)} "
                            f"(seeds 0-{a['seeds'] - 1}, episodes={a['episodes']})" +
                            ("; run without only_report=true to train and evaluate them" if a["only_report"] else ""))
        if missing:
            print(f"note: table {n} has no report for {', '.join(missing)} (shown as –)", file=sys.stderr)
        collected[n] = reps
    os.makedirs(a["results"], exist_ok=True)
    datas = {}
    for n, reps in collected.items():
        lines, data = {1: table1, 2: table2, 3: table3, 4: table4}[n](a, reps, cmd)
        datas[n] = data
        md = os.path.join(a["results"], f"table{n}.md")
        with open(md, "w") as f:
            f.write("\n".join(lines) + "\n")
        with open(os.path.join(a["results"], f"table{n}.json"), "w") as f:
            json.dump({"command": cmd, "commit": git_commit(), "settings": a, "data": data}, f, indent=1)
        print(f"wrote {md}")
    if a["table"] == "all":  # the runs behind all four tables, one row each (a single table's would be partial)
        union = {k: v for reps in collected.values() for k, v in reps.items()}
        for name, text in (("runs.md", runs_table.lines(union, SPLITS, cmd, git_commit())),
                           ("summary.md", summary.lines(datas, cmd, git_commit()))):
            md = os.path.join(a["results"], name)
            with open(md, "w") as f:
                f.write("\n".join(text) + "\n")
            print(f"wrote {md}")
    print(f"done in {(time.time() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
