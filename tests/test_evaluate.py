"""The evaluation tool and the table writer, end to end on tiny runs (issue 6).

Tiny runs are trained once per module (subprocess, 16 px, one small kitchen); the evaluation is
checked for determinism, for its aggregates against an independent NumPy computation over the
episode records, and for its one-line errors.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ENV = dict(os.environ, GTAJAX_NO_REEXEC="1")
TINY = ["num_envs=8", "num_steps=8", "num_minibatches=2", "resolution=16", "kitchens=[kitchen_06]", "total_steps=512", "quiet=true",
        "max_episode_steps=40", "stop_sharpness=0.5"]  # the untrained gated Stop fires (p ≈ 0.12 a step):
# episodes of different lengths


def _train(out, curriculum):
    r = subprocess.run([sys.executable, "-m", "gtajax.train", f"curriculum={curriculum}", f"out={out}", *TINY],
                       env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    fb, bl = str(root / "feedback"), str(root / "baseline")
    _train(fb, "feedback")
    _train(bl, "baseline")
    return {"feedback": fb, "baseline": bl}


@pytest.fixture(scope="module")
def loaded(runs):
    from gtajax.evaluate.run_policy import load_run

    return load_run(runs["feedback"])


def _eval(loaded, teacher, seed=0, episodes=3, pool=256):
    from gtajax.evaluate.episodes import evaluate_split

    cfg, params, pcfg, ecfg, _ = loaded
    return evaluate_split(cfg, params, pcfg, ecfg, "both_seen", teacher, episodes, gamma=0.5, seed=seed, chunk=20,
                          pool=pool)


def _independent(records):
    """The paper's numbers from raw records, written out here in NumPy."""
    r = {k: np.asarray(v, np.float64) for k, v in records.items()}
    n = len(r["success"])
    asks = r["asks"].sum()
    return {
        "sr": r["success"].mean(), "spl": r["spl"].mean(), "ask_pct": 100 * asks / r["length"].sum(),
        "consecutive_pct": 100 * r["consecutive_asks"].sum() / asks if asks else np.nan,
        "vapid_pct": 100 * r["vapid_asks"].sum() / asks if asks else np.nan,
        "insignificant_pct": 100 * r["insignificant_asks"].sum() / asks if asks else np.nan,
        "nav_dlambda": r["nav_dlambda"].sum() / r["nav_actions"].sum(),
        "ask_dlambda": r["ask_dlambda"].sum() / asks if asks else np.nan,
        "episodes": n,
    }


def test_evaluation_fields_and_aggregates(loaded):
    res = _eval(loaded, True)
    kitchens, cats = 1, 5
    assert res["episodes"] == kitchens * cats * 3
    rec = res["records"]
    # one episode per env, each (kitchen, object) pair exactly `episodes` times
    assert sorted(np.bincount(rec["target"], minlength=5).tolist()) == [3] * 5
    assert all(t for t in rec["teacher"])
    want = _independent(rec)
    for k, v in want.items():
        got = res["metrics"][k]
        assert (np.isnan(v) and np.isnan(got)) or got == pytest.approx(v, rel=1e-5, abs=1e-6), k
    for k in ("sr", "spl", "ask_pct", "consecutive_pct", "vapid_pct", "insignificant_pct", "nav_dlambda",
              "ask_dlambda", "all_dlambda", "mean_length"):
        assert k in res["metrics"]
    assert 0 <= res["metrics"]["spl"] <= res["metrics"]["sr"] <= 1


def test_evaluation_is_deterministic(loaded):
    a, b = _eval(loaded, False, seed=3), _eval(loaded, False, seed=3)
    assert a["records"] == b["records"]
    assert not any(a["records"]["teacher"])


def test_pool_size_does_not_change_the_episodes(loaded):
    """15 episodes through a pool of 2 envs (each slot handed the next episode as one ends) are the
    same episodes, step for step, as all 15 stepped at once: each has its own key."""
    small, full = _eval(loaded, True, seed=5, pool=2), _eval(loaded, True, seed=5)
    assert (small["pool"], full["pool"]) == (2, 15)
    assert small["records"] == full["records"]
    # every episode recorded once, in episode order (object-major here: one kitchen, 3 each)
    assert small["records"]["target"] == np.repeat(np.unique(small["records"]["target"]), 3).tolist()
    lengths = np.asarray(small["records"]["length"])
    assert (lengths >= 1).all() and len(set(lengths.tolist())) > 1  # episodes of different lengths shared slots


def test_gamma_from_the_baseline(runs):
    """γ = 10 % of the Baseline's average Δλ over all actions (both seen, teacher absent, §IV-A):
    evaluated when the Baseline has no matching report, read from its eval.json once it has one."""
    from gtajax.evaluate import command
    from gtajax.evaluate.__main__ import EvalArgs
    from gtajax.evaluate.gamma import baseline_gamma

    gamma, avg, how = baseline_gamma(runs["baseline"], 3, 0, 20)
    assert how == "evaluated now" and gamma == pytest.approx(0.1 * avg) and avg > 0
    command.run(dict(dataclasses.asdict(EvalArgs()), run=runs["baseline"], episodes=3, splits=["both_seen"],
                     teacher="absent", chunk=20, quiet=True))
    rep = json.loads(open(os.path.join(runs["baseline"], "eval.json")).read())
    assert rep["results"][0]["metrics"]["all_dlambda"] == avg  # the same episodes
    # the report carries how the run was trained: its one start's command, from its checkpoint
    (start,) = rep["training"]
    assert start["command"].startswith("python -m gtajax.train curriculum=baseline") and start["from_update"] == 0
    assert baseline_gamma(runs["baseline"], 3, 0, 20) == (gamma, avg, "its eval.json")
    # a report of the Baseline at another Stop sharpness is not the Baseline as trained
    path = os.path.join(runs["baseline"], "eval.json")
    sharp = dict(rep, eval=dict(rep["eval"], stop_sharpness=4.0))
    with open(path, "w") as f:
        json.dump(sharp, f)
    assert baseline_gamma(runs["baseline"], 3, 0, 20) == (gamma, avg, "evaluated now")
    with open(path, "w") as f:
        json.dump(rep, f)
    # another seed's episodes are not those of the report: evaluated again
    assert baseline_gamma(runs["baseline"], 3, 1, 20)[2] == "evaluated now"


def test_stop_sharpness_at_evaluation(runs, loaded, tmp_path):
    """stop_sharpness=k evaluates the run's policy with its gated Stop at sharpness k instead of
    its own (TINY trains at 0.5): k = 0.5 gives the run's own episodes, step for step; k = 8 makes
    the untrained Stop head (logit < 0) stop far less, so episodes run longer; the report records k."""
    from gtajax.evaluate import command
    from gtajax.evaluate.__main__ import EvalArgs

    own = _eval(loaded, True)["records"]
    reps = {}
    for k in (0.5, 8.0):
        out = str(tmp_path / f"k{k}.json")
        command.run(dict(dataclasses.asdict(EvalArgs()), run=runs["feedback"], episodes=3, splits=["both_seen"],
                         teacher="present", gamma=0.5, chunk=20, stop_sharpness=k, out=out, quiet=True))
        reps[k] = json.loads(open(out).read())
    assert reps[0.5]["eval"]["stop_sharpness"] == 0.5 and reps[0.5]["results"][0]["records"] == own
    sharp = reps[8.0]["results"][0]["records"]
    assert np.mean(sharp["length"]) > np.mean(own["length"]) and sharp["target"] == own["target"]


def test_table_writer_matches_records(loaded, tmp_path):
    from experiments import tables

    reports = []
    for seed in (0, 1):
        results = [_eval(loaded, tp, seed=seed) for tp in (True, False)]
        # the table covers four splits; both_seen's results stand in for all of them
        reports.append({"results": [dict(r, split=s) for r in results for s in tables.SPLITS], "gamma": 0.5})
    a = dict(dataclasses.asdict(tables.TablesArgs()), seeds=2)
    lines, data = tables.table1(a, {"feedback": reports}, "cmd")
    for tp, key in ((True, "present/feedback"), (False, "absent/feedback")):
        per_seed = [_independent(next(r for r in rep["results"] if r["teacher_present"] == tp)["records"])["sr"]
                    for rep in reports]
        cell = data[key]["sr/both_seen"]
        assert cell["mean"] == pytest.approx(np.mean(per_seed)) and cell["n"] == 2
        assert cell["std"] == pytest.approx(np.std(per_seed, ddof=1))
        # the per-seed rows show each seed's own SR, in seed order
        row = next(ln for ln in lines if ln.startswith(f"| {key} |"))
        assert row.split(" | ")[1] == ", ".join(f"{100 * v:.1f}" for v in per_seed)
    assert any("present | feedback" in ln for ln in lines) and "Table 1" in lines[0]
    _, d3 = tables.table3(a, {"feedback": reports}, "cmd")
    per_seed = [_independent(next(r for r in rep["results"] if r["teacher_present"])["records"])["ask_pct"]
                for rep in reports]
    assert d3["feedback/ask_pct/both_seen"]["mean"] == pytest.approx(np.mean(per_seed))


def test_cli_writes_eval_json(runs, tmp_path):
    out = tmp_path / "eval.json"
    r = subprocess.run([sys.executable, "-m", "gtajax.evaluate", f"run={runs['feedback']}", "episodes=1",
                        "splits=both_seen", "teacher=present", f"out={out}", "quiet=true"],
                       env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())
    assert rep["curriculum"] == "feedback" and rep["gamma"] == 2.0 and rep["commit"] is not None
    assert [x["split"] for x in rep["results"]] == ["both_seen"]
    assert "| present | both_seen |" in r.stdout


def test_random_policy_reference(runs, tmp_path):
    """random=true: the uniform policy over the run's 7 actions, so ≈ 1/7 of all steps are Asks."""
    out = tmp_path / "eval_random.json"
    r = subprocess.run([sys.executable, "-m", "gtajax.evaluate", f"run={runs['feedback']}", "episodes=40",
                        "splits=both_seen", "teacher=present", "random=true", f"out={out}", "quiet=true"],
                       env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())
    assert rep["policy"] == "uniform random" and "uniform random policy" in r.stdout
    (res,) = rep["results"]
    assert 9.0 < res["metrics"]["ask_pct"] < 20.0, res["metrics"]["ask_pct"]


def test_splits_key_takes_every_list_form():
    """``splits=``: ``all``, ``a,b`` and ``[a,b]`` (the one list syntax), each name checked (no JAX)."""
    from gtajax.cli import UserError, parse_kv
    from gtajax.evaluate.__main__ import EvalArgs
    from gtajax.evaluate.checks import ALL_SPLITS, check_splits

    two = ("both_seen", "unseen_scenes")
    for raw, want in (("all", ALL_SPLITS), ("both_seen,unseen_scenes", two), ("[both_seen, unseen_scenes]", two),
                      ("unseen_objects", ("unseen_objects",))):
        assert check_splits(parse_kv([f"splits={raw}"], EvalArgs)["splits"]) == want, raw
    assert check_splits(parse_kv([], EvalArgs)["splits"]) == ALL_SPLITS  # the default
    for raw, message in (("kitchen", "unknown split"), ("", "empty"), ("all,both_seen", "unknown split")):
        with pytest.raises(UserError, match=message):
            check_splits(parse_kv([f"splits={raw}"], EvalArgs)["splits"])


@pytest.mark.parametrize("args, message", [
    (["run=/nonexistent/run"], "does not exist"),
    (["run={empty}"], "has no checkpoint"),
    (["run={feedback}", "splits=kitchen"], "unknown split"),
    (["run={baseline}", "teacher=present"], "Baseline"),
    (["run={baseline}", "noise=true"], "segmentation-trained"),
    (["run={feedback}", "episodes=0"], "positive"),
    (["run={feedback}", "colour=red"], "unknown key"),
    (["run={feedback}", "random=true", "greedy=true"], "exclude"),
    (["run={feedback}", "stop_sharpness=-1"], "stop_sharpness must be >= 0"),
    # refused before the evaluation, not when its report is written at the end
    (["run={feedback}", "out={empty}/no/such/eval.json"], "folder '{empty}/no/such' does not exist"),
    (["run={feedback}", "out={empty}"], "is a folder; give a file path such as eval.json"),
])
def test_bad_input_one_line(runs, tmp_path, args, message):
    empty = tmp_path / "empty"
    empty.mkdir()
    args = [a.format(empty=empty, **runs) for a in args]
    message = message.format(empty=empty)
    r = subprocess.run([sys.executable, "-m", "gtajax.evaluate", *args], env=ENV, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr


def test_replay_of_a_trained_run(runs, tmp_path):
    """``python -m gtajax.replay run=…`` records the trained agent's episodes (issue 7)."""
    out = tmp_path / "run.rrd"
    r = subprocess.run([sys.executable, "-m", "gtajax.replay", f"run={runs['feedback']}", "kitchen=kitchen_06",
                        "object=Apple", "episodes=1", "max_steps=20", f"out={out}"],
                       env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    from rrd_reader import Rrd  # the reader the replay tests use

    assert out.stat().st_size > 10_000
    rrd = Rrd(str(out))
    assert "/episode_0/camera/rgb" in rrd.temporal
    log = rrd.texts("/episode_0/actions")
    assert log[-1].startswith("end: success=")  # one line per step, then the episode's end
    assert 1 <= len(log) - 1 <= 20 and log[0].startswith("1 ")  # at most max_steps steps
    assert "1 episode in kitchen_06" in r.stdout


def test_replay_stop_sharpness(runs, loaded, tmp_path):
    """The replay tool's ``stop_sharpness`` is the evaluator's: k = 8 makes the untrained Stop head
    (logit < 0; TINY trains at 0.5) stop far less, so the replayed episodes run longer than at the
    run's own k; without a run, or below 0, it is a one-line mistake; a run without the gate
    refuses it."""
    from gtajax.cli import UserError
    from gtajax.evaluate.run_policy import with_stop_sharpness
    from gtajax.replay import command, record
    from gtajax.replay.__main__ import ReplayArgs

    base = dict(dataclasses.asdict(ReplayArgs()), run=runs["feedback"], kitchen="kitchen_06", episodes=3, max_steps=40)
    lengths = {}
    for k in (0.0, 8.0):
        env, policy = command.build(dict(base, stop_sharpness=k))
        lengths[k] = [r["length"] for r in record.record_replay(env, policy, str(tmp_path / f"k{k}.rrd"), 3, 0)]
    assert policy.loaded.pcfg.stop_sharpness == 8.0
    assert np.mean(lengths[8.0]) > np.mean(lengths[0.0]), lengths
    with pytest.raises(UserError, match="needs run="):
        command.build(dict(base, run="", policy="scripted", stop_sharpness=4.0))
    with pytest.raises(UserError, match="stop_sharpness must be >= 0"):
        command.build(dict(base, stop_sharpness=-1.0))
    pcfg = loaded[2]
    with pytest.raises(UserError, match="has no gated Stop"):
        with_stop_sharpness(dataclasses.replace(pcfg, stop_gate=False), 4.0, "somerun")
    assert with_stop_sharpness(pcfg, 0.0, "somerun") is pcfg


def test_tables_use_archived_reports_without_retraining(tmp_path, monkeypatch, archive_config):
    """A fresh clone has the archived reports but no run folders: the tables come from the reports,
    γ from the archived Baseline's Δλ, and nothing is trained or evaluated."""
    from experiments import tables

    def metrics(sr, all_dl):
        return {"sr": sr, "spl": sr / 2, "all_dlambda": all_dl, "nav_dlambda": 1.0, "ask_dlambda": float("nan"),
                "ask_pct": 0.0, "consecutive_pct": 0.0, "vapid_pct": 0.0, "insignificant_pct": 0.0}

    a = dict(dataclasses.asdict(tables.TablesArgs()), seeds=1, runs=str(tmp_path / "runs"), results=str(tmp_path / "results"))
    rep = {"eval": {"episodes": a["episodes"], "noise": False}, "gamma": 2.0,
           "results": [{"split": s, "teacher_present": False, "metrics": metrics(0.25, 3.0), "records": {"x": [1]},
                        "pool": 256}
                       for s in tables.SPLITS]}
    tables._archive(a, "baseline", 0, False, rep)
    assert tables.collect(dict(a, only_report=True), ("baseline",)) == {"baseline": []}  # no archived config yet
    archive_config(tables, a, "baseline", 0)
    archived = json.loads(open(tables._archived(a, "baseline", 0)).read())
    assert "records" not in archived["results"][0] and archived["results"][0]["metrics"]["sr"] == 0.25

    def no_commands(cmd):
        raise AssertionError(f"ran {cmd}")

    monkeypatch.setattr(tables, "_sh", no_commands)
    reps = tables.collect(a, ("baseline",))  # only_report=false: still nothing to train
    assert len(reps["baseline"]) == 1
    assert tables.collect(dict(a, only_report=True), ("feedback",)) == {"feedback": []}
    _, data = tables.table1(a, reps, "cmd")
    assert data["absent/baseline"]["sr/both_seen"]["mean"] == 0.25
    assert tables._gamma_arg(a, 0) == f"gamma={0.1 * 3.0!r}"
    assert tables._gamma_arg(dict(a, stop_sharpness=4.0), 0) == f"gamma={0.1 * 3.0!r}"  # γ as trained
    # a report made with other settings does not stand in
    assert tables._matching(tables._archived(a, "baseline", 0), {"episodes": 7, "noise": False}) is None
    # a report made at the runs' own Stop sharpness (it names none: older than the key) is one for
    # stop_sharpness=0, not for another sharpness
    assert tables._matching(tables._archived(a, "baseline", 0), tables._want(a, False)) is not None
    assert tables._matching(tables._archived(a, "baseline", 0), tables._want(dict(a, stop_sharpness=4.0), False)) is None
    # nor one made before the pooled evaluator (its results name no pool): other episodes
    old = dict(rep, results=[{k: v for k, v in r.items() if k != "pool"} for r in rep["results"]])
    tables._archive(a, "baseline", 1, False, old)
    assert tables._matching(tables._archived(a, "baseline", 1), {"episodes": a["episodes"], "noise": False}) is None
    # nor one of an agent trained with other settings than the table's (older defaults)
    archive_config(tables, a, "baseline", 0, update_epochs=7)
    assert tables._archived_report(a, "baseline", 0) is None
    assert "update_epochs: 7 vs" in tables._differs(a, "baseline", 0, tables._archived_config(a, "baseline", 0))
    archive_config(tables, dict(a, train_args="update_epochs=7"), "baseline", 0)
    assert tables._archived_report(dict(a, train_args="update_epochs=7"), "baseline", 0) is not None


def test_tables_archive_a_finished_runs_report_and_curve(tmp_path, monkeypatch):
    """A finished run with a matching eval.json: the tables use it as is (nothing run) and keep
    its report, learning curve and config under results/."""
    from experiments import tables

    a = dict(dataclasses.asdict(tables.TablesArgs()), seeds=1, runs=str(tmp_path / "runs"), results=str(tmp_path / "results"))
    run = tmp_path / "runs" / "feedback-s0"
    run.mkdir(parents=True)
    from gtajax import checkpoint as C  # the tables read the npz's own metadata

    C.save_checkpoint(str(run), {"train/params/w": np.zeros(2, np.float32)},
                      {"format": C.FORMAT, "update": 1, "finished": True, "config": {}})
    (run / "metrics.jsonl").write_text('{"update": 1, "sr": 0.5}\n')
    import yaml

    from gtajax.cli import UserError

    (run / "config.yaml").write_text(yaml.safe_dump({**tables._wanted_identity(a, "feedback", 0), "update_epochs": 7}))
    with pytest.raises(UserError, match="other settings than this table's .update_epochs: 7 vs"):
        tables.ensure_run(a, "feedback", 0)  # a finished run of other settings is not this table's
    (run / "config.yaml").write_text(yaml.safe_dump(tables._wanted_identity(a, "feedback", 0)))
    rep = {"eval": {"episodes": a["episodes"], "noise": False}, "gamma": 0.3,
           "results": [{"split": "both_seen", "teacher_present": True, "pool": 256, "metrics": {"sr": 0.5},
                        "records": {"x": [1]}}]}
    (run / "eval.json").write_text(json.dumps(rep))
    monkeypatch.setattr(tables, "_sh", lambda cmd: pytest.fail(f"ran {cmd}"))
    assert tables._report(a, "feedback", 0)["results"][0]["metrics"]["sr"] == 0.5
    # at another Stop sharpness the run is evaluated again, into its own report beside eval.json
    ran = []
    monkeypatch.setattr(tables, "_gamma_arg", lambda a, seed: "gamma=0.3")
    monkeypatch.setattr(tables, "_sh", lambda cmd: (ran.append(cmd), pytest.fail("stop")))
    with pytest.raises(pytest.fail.Exception):
        tables.ensure_eval(dict(a, stop_sharpness=4.0, results=str(tmp_path / "results4")), "feedback", 0)
    assert f"out={run / 'eval_stop4.json'}" in ran[0] and "stop_sharpness=4.0" in ran[0]
    monkeypatch.setattr(tables, "_sh", lambda cmd: pytest.fail(f"ran {cmd}"))
    res = tmp_path / "results"
    assert (res / "metrics" / "feedback-s0.jsonl").read_text() == (run / "metrics.jsonl").read_text()
    assert (res / "metrics" / "feedback-s0.config.yaml").read_text() == (run / "config.yaml").read_text()
    assert "records" not in json.loads((res / "evals" / "feedback-s0.json").read_text())["results"][0]
    # train=false: the finished run counts, the missing ones are missing (nothing is trained)
    missing = []
    reps = tables.collect(dict(a, train=False), ("feedback", "semi25"), missing=missing)
    assert len(reps["feedback"]) == 1 and reps["semi25"] == [] and missing == ["semi25 s0"]

