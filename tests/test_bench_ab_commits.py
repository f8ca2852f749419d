"""Smoke test of benchmarks/ab_commits.py: two checkouts served by worker processes, alternated.

No timing assertions (the machine is shared): the JSON's structure, and that the worker ran the
checkout it was given (two commits of this repository)."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _in_git_checkout() -> bool:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True).returncode == 0


@pytest.mark.skipif(not _in_git_checkout(), reason="needs a git checkout (worktrees of its commits)")
def test_ab_commits_quick_writes_json(tmp_path, capsys):
    from benchmarks import ab_commits

    out = tmp_path / "ab.json"
    assert ab_commits.main(["commits=HEAD,HEAD", "what=render", "quick=true", f"out={out}"]) == 0
    res = json.loads(out.read_text())
    assert res["benchmark"] == "ab_commits" and len(res["rows"]) == 2
    for r in res["rows"]:
        assert len(r["seconds"]) == res["settings"]["rounds"] == 2 and r["frames_per_s_median"] > 0
    assert "ratio to" in capsys.readouterr().out
    # the worktrees are gone again
    listed = subprocess.run(["git", "worktree", "list"], cwd=REPO, capture_output=True, text=True).stdout
    assert "gtajax-ab-" not in listed


@pytest.mark.parametrize("args,msg", [(["what=physics"], "what='physics'"), (["batches=3"], "unknown key 'batches'"),
                                      (["commits=HEAD"], "at least two"), (["commits=nope,HEAD"], "'nope' is not a commit"),
                                      (["devices=0"], "devices=0; allowed: a positive integer"),
                                      (["devices=2", "what=render"], "only what=env takes devices")])
def test_ab_commits_bad_input_is_one_line(args, msg, capsys):
    from benchmarks import ab_commits

    with pytest.raises(SystemExit) as e:
        ab_commits.main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and msg in err and err.count("\n") == 1


def test_identity_report_names_what_differs(tmp_path, capsys):
    """``what=identity``'s verdict: exit 0 only when every digest of every commit equals the first's;
    otherwise the differing, missing (-) and extra (+) outputs are named."""
    from benchmarks import ab_commits

    a = {**ab_commits.DEFAULTS, "what": "identity", "out": str(tmp_path / "id.json")}
    base = {"env/obs['pixels']": "aa", "train/params['v']['w']": "bb", "env/reward": "cc"}
    assert ab_commits._report_identity(a, ["c1", "c2"], [base, dict(base)], 0.0) == 0
    assert "| c2 | 3 | yes |" in capsys.readouterr().out
    changed = {"env/obs['pixels']": "aa", "train/params['v']['w']": "b2", "env/info['new']": "dd"}
    assert ab_commits._report_identity(a, ["c1", "c2"], [base, changed], 0.0) == 1
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| c2")][0]
    assert "NO" in line and "train/params['v']['w']" in line and "-env/reward" in line and "+env/info['new']" in line
    rows = json.loads((tmp_path / "id.json").read_text())["rows"]
    assert rows[1]["differ"] == ["train/params['v']['w']"] and rows[1]["missing"] == ["env/reward"]


def test_overrides_are_one_entry_per_commit(capsys):
    """``overrides=`` gives each commit's worker its own TrainConfig keys (YAML values); a wrong
    count, an unknown key or another ``what`` is one line."""
    from benchmarks import ab_commits
    from gtajax.cli import UserError

    a = {**ab_commits.DEFAULTS, "what": "train", "overrides": ";update_epochs=2+lr=1e-3"}
    assert ab_commits._overrides(a, 2) == [{}, {"update_epochs": 2, "lr": 1e-3}]
    assert ab_commits._overrides({**a, "overrides": ""}, 3) == [{}, {}, {}]
    for bad, msg in ((dict(a, overrides="update_epochs=2"), "1 entries for 2 commits"),
                     (dict(a, overrides=";epochs=2"), "TrainConfig key"),
                     (dict(a, what="env"), "only what=train")):
        with pytest.raises(UserError, match=msg):
            ab_commits._overrides(bad, 2)
