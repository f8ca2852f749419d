"""Issue 23, items 3 and 8: the report writers (``experiments.tables``, ``benchmarks.run``) trust
the checkpoint's own metadata, survive a corrupt ``checkpoint.json``, and refuse to report
nothing.  Pure Python: no JAX program is compiled."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _one_line_error(rc, err, *words):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]


def _checkpoint(run: Path, update: int, finished: bool):
    from gtajax import checkpoint as C

    run.mkdir(parents=True, exist_ok=True)
    C.save_checkpoint(str(run), {"train/params/w": np.ones(3, np.float32)},
                      {"format": C.FORMAT, "update": update, "finished": finished, "config": {}})


def test_tables_trust_the_npz_not_its_json_copy(tmp_path):
    """checkpoint.json one checkpoint behind the npz (a kill between the writes), or corrupt:
    experiments.tables reads the npz's metadata; a corrupt npz is one line, not a traceback."""
    from experiments import tables
    from gtajax.cli import UserError

    run = tmp_path / "feedback-s0"
    _checkpoint(run, 16, True)
    (run / "checkpoint.json").write_text(json.dumps({"update": 4, "finished": False}))
    assert tables._finished(str(run)) is True
    (run / "checkpoint.json").write_text("{ corrupt")
    assert tables._finished(str(run)) is True
    (run / "checkpoint.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="corrupt checkpoint"):
        tables._finished(str(run))
    assert tables._finished(str(tmp_path / "absent")) is False


def test_tables_refuse_to_report_nothing(tmp_path):
    """``runs=/nonexistent only_report=true`` with no archived reports, and ``seeds=0``: one line,
    exit 2, and no table written."""
    res = tmp_path / "results"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for args, words in ((["runs=/nonexistent", "only_report=true"], ["table 1 would be empty", "/nonexistent"]),
                        (["seeds=0", "only_report=true"], ["seeds must be a positive integer"])):
        r = subprocess.run([sys.executable, "-m", "experiments.tables", *args, f"results={res}"], cwd=REPO,
                           env=env, capture_output=True, text=True, timeout=120)
        _one_line_error(r.returncode, r.stderr, *words)
        assert not res.exists()


def test_tables_note_the_missing_cells(tmp_path, capsys, archive_config):
    """A table with some reports is written; the cells it lacks are named on stderr."""
    from experiments import tables

    a = dict(dataclasses.asdict(tables.TablesArgs()), seeds=2, table="1", only_report=True, runs=str(tmp_path / "runs"),
             results=str(tmp_path / "results"))
    rep = {"eval": {"episodes": a["episodes"], "noise": False}, "gamma": 2.0,
           "results": [{"split": s, "teacher_present": False, "pool": 256,
                        "metrics": {"sr": 0.1, "spl": 0.05, "nav_dlambda": 1.0, "ask_dlambda": 0.0}}
                       for s in tables.SPLITS]}
    tables._archive(a, "baseline", 0, False, rep)
    archive_config(tables, a, "baseline", 0)
    assert tables._run(a, ["table=1"]) == 0
    err = capsys.readouterr().err
    assert "baseline s1" in err and "feedback s0" in err
    # the header counts each method's seeds rather than repeating seeds=2
    header = (tmp_path / "results" / "table1.md").read_text()
    assert "Seeds: baseline 1, feedback 0, semi25 0, semi75 0 (of seeds 0-1); " in header, header


def test_runs_table_one_row_per_report(tmp_path, archive_config):
    """``table=all`` also writes runs.md: one row per report, SR with / without the teacher, and
    the command and commits of the run's training (its provenance, carried by the report) and of
    its evaluation; a run without provenance says so rather than showing a guess. And summary.md,
    the success rates at a glance."""
    from experiments import runs_table, tables

    a = dict(dataclasses.asdict(tables.TablesArgs()), seeds=1, table="all", only_report=True,
             runs=str(tmp_path / "runs"), results=str(tmp_path / "results"))
    keys = ("sr", "spl", "mean_length", "ask_pct", "consecutive_pct", "vapid_pct", "insignificant_pct",
            "nav_dlambda", "ask_dlambda", "all_dlambda")

    def report(method, sr_with, sr_without, training=None):
        rows = [{"split": s, "teacher_present": t, "pool": 256,
                 "metrics": {**{k: 1.0 for k in keys}, "sr": sr_with if t else sr_without, "mean_length": 40.0}}
                for s in tables.SPLITS for t in ((False,) if method == "baseline" else (True, False))]
        rep = {"curriculum": method, "train_seed": 0, "commit": "e0e0e0e", "gamma": 0.1,
               "eval": {"episodes": a["episodes"], "noise": False}, "results": rows}
        return rep if training is None else dict(rep, training=training)

    starts = [{"command": "python -m gtajax.train curriculum=semi25 seed=0", "commit": "abc1234", "from_update": 0},
              {"command": "python -m gtajax.train curriculum=semi25 seed=0 resume=true", "commit": "def5678",
               "from_update": 50}]
    for method, rep in (("baseline", report("baseline", 0, 0.29)), ("semi25", report("semi25", 0.55, 0.303, starts))):
        tables._archive(a, method, 0, False, rep)
        archive_config(tables, a, method, 0)
    assert tables._run(a, ["table=all"]) == 0
    text = (tmp_path / "results" / "runs.md").read_text()
    row = {ln.split(" | ")[0].lstrip("| "): ln for ln in text.splitlines() if ln.startswith("| ") and "-s0" in ln}
    assert set(row) == {"baseline-s0", "semi25-s0"}
    assert "| 29.0 |" in row["baseline-s0"] and runs_table.NOT_RECORDED in row["baseline-s0"]
    assert "| 55.0 / 30.3 |" in row["semi25-s0"]
    assert "`python -m gtajax.train curriculum=semi25 seed=0 (resumed at update 50)`" in row["semi25-s0"]
    assert "abc1234, def5678; e0e0e0e" in row["semi25-s0"]
    # summary.md: Table I's SR at a glance, one seed each (no ± for one seed), the paper beside
    glance = (tmp_path / "results" / "summary.md").read_text()
    assert "| Semi-25, teacher present | 1 | 55.0 (51.6) |" in glance
    assert "| Semi-25, teacher absent | 1 | 30.3 (40.6) |" in glance and "| Baseline | 1 | 29.0 (35.2) |" in glance
    assert "Binary" not in glance  # no report: no row
    # Table IV's header counts the seeds of its own rows, not the Baseline's it collects
    assert "Seeds: binary 0, feedback+noise 0, language 0, feedback 0 (of seeds 0-0); " in \
        (tmp_path / "results" / "table4.md").read_text()
    # one table alone leaves runs.md and summary.md as they were (they would be partial)
    for name in ("runs.md", "summary.md"):
        (tmp_path / "results" / name).unlink()
    assert tables._run(dict(a, table="1"), ["table=1"]) == 0
    assert not (tmp_path / "results" / "runs.md").exists() and not (tmp_path / "results" / "summary.md").exists()


def test_bench_run_reports_missing_peers(tmp_path, monkeypatch, capsys):
    """``benchmarks.run only=peers`` where no peer is installed: one line naming them, exit 2
    (the summary is still written); with a measured peer it succeeds."""
    from benchmarks import run as bench_run

    rows = [{"peer": "navix Navix-Empty-8x8-v0 (symbolic)", "batch": 64, "steps_per_s": None,
             "skipped": "not installed (navix)"},
            {"peer": "xminigrid MiniGrid-Empty-8x8 (symbolic)", "batch": 64, "steps_per_s": None,
             "skipped": "not installed (xminigrid)"}]

    real_run = subprocess.run

    def fake_run(cmd, *a, **k):  # what bench_peers writes without the peers
        if "benchmarks.bench_peers" not in cmd:
            return real_run(cmd, *a, **k)
        (tmp_path / "peers.json").write_text(json.dumps({"benchmark": "peers", "rows": rows}))
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(bench_run.subprocess, "run", fake_run)
    with pytest.raises(SystemExit) as e:
        bench_run.main(["only=peers", f"out={tmp_path}"])
    _one_line_error(e.value.code, capsys.readouterr().err, "navix", "xminigrid", "not installed")
    assert (tmp_path / "summary.json").exists()
    # beside a benchmark that measured something, the missing peers are a note, not an error
    (tmp_path / "machine.json").write_text(json.dumps({"matmul_gflops": 1.0}))
    monkeypatch.setattr(bench_run, "_commands", lambda name, quick, out: [(name, ["benchmarks.bench_peers"])])
    assert bench_run.main(["only=machine,peers", f"out={tmp_path}"]) == 0
    assert "note: peers: nothing measured" in capsys.readouterr().err
    rows[0]["steps_per_s"] = 1e6
    assert bench_run.main(["only=peers", f"out={tmp_path}"]) == 0


def test_ctrl_c_in_a_key_value_command_is_one_line(monkeypatch, capsys):
    """Item 6 for evaluate (and every run_cli command): Ctrl-C is one line and exit 130."""
    from gtajax.evaluate import __main__ as evaluate

    def interrupted(a):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "_run", interrupted)
    assert evaluate.main(["run=x"]) == 130
    err = capsys.readouterr().err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["interrupted (Ctrl-C): stopped; nothing was written"]
