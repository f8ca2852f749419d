"""``python -m experiments.trial``: a trial trained and evaluated in a worktree at its commit, resumed
after a stop, reused when done, archived with one index row. The two commands are stood in for by a
fake runner that writes what they write (a finished checkpoint, a report); the git work is real, in
a small repository of the test's own."""
from __future__ import annotations

import json
import os
import subprocess

import pytest

from experiments import trial
from gtajax.checkpoint import FORMAT, save_checkpoint
from gtajax.cli import UserError


def _git(repo, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo, check=True,
                          capture_output=True, text=True).stdout.strip()


@pytest.fixture()
def repo(tmp_path):
    r = tmp_path / "repo"
    r.mkdir()
    _git(r, "init", "-q")
    (r / "code.txt").write_text("the code under trial\n")
    _git(r, "add", "code.txt")
    _git(r, "commit", "-qm", "first")
    first = _git(r, "rev-parse", "HEAD")
    (r / "code.txt").write_text("newer code\n")
    _git(r, "commit", "-qam", "second")
    return r, first


def _report(episodes, sr_present=0.7, sr_absent=0.3):
    res = [{"split": "both_seen", "teacher_present": t, "episodes": 5000,
            "metrics": {"sr": sr, "spl": sr / 2}, "records": {"success": [True] * 3}}
           for t, sr in ((True, sr_present), (False, sr_absent))]
    return {"eval": {"episodes": episodes, "splits": "both_seen", "teacher": "both"}, "results": res}


class FakeCommands:
    """Stands in for gtajax.train / gtajax.evaluate: records each call and writes their files."""

    def __init__(self, fail_train_once=False, rc=1):
        self.calls, self.fail_train_once, self.rc = [], fail_train_once, rc

    def __call__(self, cmd, cwd, log):
        self.calls.append((cmd, cwd))
        kv = dict(c.split("=", 1) for c in cmd if "=" in c)
        if "gtajax.train" in cmd:
            run = kv["out"]
            os.makedirs(run, exist_ok=True)
            with open(os.path.join(run, "config.yaml"), "w") as f:
                f.write(f"curriculum: {kv['curriculum']}\n")
            with open(os.path.join(run, "metrics.jsonl"), "a") as f:
                f.write(json.dumps({"update": 1, "sr": 0.1}) + "\n")
            if self.fail_train_once:
                self.fail_train_once = False
                return self.rc  # stopped before it finished
            save_checkpoint(run, {}, {"format": FORMAT, "finished": True})
        else:
            with open(kv["out"], "w") as f:
                json.dump(_report(int(kv["episodes"])), f)
        return 0


def _args(tmp_path, **kw):
    a = dict(name="T1", commit="HEAD~1", curriculum="semi75", seed=2, train_args="stop_blind_coef=0.5 lr=3e-4",
             episodes=7, splits="both_seen", teacher="both", folder=str(tmp_path / "trials"),
             results=str(tmp_path / "results"))
    a.update(kw)
    return a


def test_a_trial_trains_and_evaluates_at_its_commit_and_is_archived(repo, tmp_path, capsys):
    r, first = repo
    fake = FakeCommands()
    row = trial.run_trial(_args(tmp_path), runner=fake, repo=str(r))
    (train, t_cwd), (ev, e_cwd) = fake.calls
    tree = tmp_path / "trials" / "worktrees" / first[:12]
    assert t_cwd == e_cwd == str(tree) and (tree / "code.txt").read_text() == "the code under trial\n"
    run = str(tmp_path / "trials" / "T1")
    assert train[1:] == ["-m", "gtajax.train", "curriculum=semi75", "seed=2", f"out={run}", "quiet=true",
                         "stop_blind_coef=0.5", "lr=3e-4"]
    assert ev[1:] == ["-m", "gtajax.evaluate", f"run={run}", "episodes=7", "splits=both_seen", "teacher=both",
                      f"out={run}/eval.json", "quiet=true"]
    # the archive: the report without its per-episode records, the curve, one index row
    rep = json.loads((tmp_path / "results" / "T1-eval.json").read_text())
    assert all("records" not in x for x in rep["results"]) and rep["results"][0]["metrics"]["sr"] == 0.7
    assert (tmp_path / "results" / "T1.jsonl").read_text() == (tmp_path / "trials" / "T1" / "metrics.jsonl").read_text()
    rows = [json.loads(x) for x in (tmp_path / "results" / "index.jsonl").read_text().splitlines()]
    assert rows == [row] and row["commit"] == first[:12] and row["resumed"] is False
    assert row["train"] == f"python -m gtajax.train curriculum=semi75 seed=2 out={run} quiet=true stop_blind_coef=0.5 lr=3e-4"
    assert row["results"] == {"both_seen": {"present": {"sr": 0.7, "spl": 0.35, "episodes": 5000},
                                            "absent": {"sr": 0.3, "spl": 0.15, "episodes": 5000}}}
    assert row["train_wall_s"] >= 0 and row["train_peak_rss_mb"] > 0
    assert "T1 both_seen: teacher present SR 70.0 % (SPL 35.0), teacher absent SR 30.0 %" in capsys.readouterr().out

    # the same command again: nothing is retrained or re-evaluated; the trial keeps one row, and
    # its training's figures
    fake2 = FakeCommands()
    row2 = trial.run_trial(_args(tmp_path), runner=fake2, repo=str(r))
    assert fake2.calls == [] and row2["results"] == row["results"] and row2["train_wall_s"] == row["train_wall_s"]
    # ... but other evaluation settings evaluate again; another trial gets a row of its own
    fake3 = FakeCommands()
    trial.run_trial(_args(tmp_path, episodes=9), runner=fake3, repo=str(r))
    assert [c[0][2] for c in fake3.calls] == ["gtajax.evaluate"]
    trial.run_trial(_args(tmp_path, name="T2"), runner=FakeCommands(), repo=str(r))
    names = [json.loads(x)["name"] for x in (tmp_path / "results" / "index.jsonl").read_text().splitlines()]
    assert names == ["T1", "T2"]
    assert json.loads((tmp_path / "trials" / "T1" / "trial.json").read_text()) == {"commit": first, "train": row["train"]}
    # a training that refused its keys (exit 2, no config.yaml) leaves the name free for the mended command
    def refuses(cmd, cwd, log):
        return 2 if "gtajax.train" in cmd else 0

    with pytest.raises(UserError, match=r"training failed \(exit 2\)"):
        trial.run_trial(_args(tmp_path, name="T4", train_args="lr=oops"), runner=refuses, repo=str(r))
    trial.run_trial(_args(tmp_path, name="T4"), runner=FakeCommands(), repo=str(r))
    # the same name with other training keys, or at another commit, is refused, not reused
    for other in (dict(train_args="lr=1e-3"), dict(commit="HEAD")):
        with pytest.raises(UserError, match="holds trial 'T1' of commit .* not this one"):
            trial.run_trial(_args(tmp_path, **other), runner=FakeCommands(), repo=str(r))


def test_a_stopped_trial_resumes_and_mistakes_get_one_line(repo, tmp_path):
    r, first = repo
    fake = FakeCommands(fail_train_once=True)
    with pytest.raises(UserError, match=r"training failed \(exit 1\).*T1.log.*again to resume"):
        trial.run_trial(_args(tmp_path), runner=fake, repo=str(r))
    row = trial.run_trial(_args(tmp_path), runner=fake, repo=str(r))
    assert [c[0][-1] for c in fake.calls] == ["lr=3e-4", "resume=true", "quiet=true"]
    assert row["resumed"] is True
    # interrupted (gtajax.train's exit 130 after Ctrl-C): said so, and resumed the same way
    with pytest.raises(UserError, match="interrupted and saved its checkpoint.*the same command resumes it"):
        trial.run_trial(_args(tmp_path, name="T3"), runner=FakeCommands(fail_train_once=True, rc=130), repo=str(r))

    for bad, words in ((dict(name="a b"), "name='a b'"), (dict(name=""), "name=''"),
                       (dict(commit="no-such-ref"), "commit='no-such-ref' is not a commit"),
                       (dict(episodes=0), "episodes must be a positive integer")):
        with pytest.raises(UserError, match=words):
            trial.run_trial(_args(tmp_path, **bad), runner=fake, repo=str(r))
    # a worktree left at another commit is named, not trained in
    with pytest.raises(UserError, match="checked out at"):
        trial.worktree(str(tmp_path / "trials"), _git(r, "rev-parse", "HEAD"), repo=str(r),
                       tree=str(tmp_path / "trials" / "worktrees" / first[:12]))


def test_trial_command_line_errors():
    """As a user runs it: a bad key value is one line and exit 2, before any git or training."""
    import sys

    r = subprocess.run([sys.executable, "-m", "experiments.trial", "name=x y"], capture_output=True, text=True,
                       cwd=trial.REPO)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "name='x y'" in lines[0] and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "experiments.trial", "--help"], capture_output=True, text=True,
                       cwd=trial.REPO)
    assert r.returncode == 0 and "python -m experiments.trial" in r.stdout and "train_args" in r.stdout


def test_ctrl_c_lets_the_training_finish_saving(tmp_path, monkeypatch):
    """Ctrl-C reaches the training too, which then saves its checkpoint and exits: the trial waits
    for it (subprocess.run would kill it a quarter of a second later) before stopping."""
    import sys

    marker = tmp_path / "saved"
    child = [sys.executable, "-c", f"import time; time.sleep(0.5); open({str(marker)!r}, 'w').write('ok')"]
    real_popen, waits = subprocess.Popen, []

    class CtrlCOnce(real_popen):
        def wait(self, timeout=None):
            waits.append(timeout)
            if len(waits) == 1:
                raise KeyboardInterrupt  # as if Ctrl-C came while the trial waited
            return super().wait(timeout)

    monkeypatch.setattr(trial.subprocess, "Popen", CtrlCOnce)
    with pytest.raises(KeyboardInterrupt):
        trial.run_logged(child, str(tmp_path), str(tmp_path / "log"))
    assert marker.read_text() == "ok" and len(waits) == 2
