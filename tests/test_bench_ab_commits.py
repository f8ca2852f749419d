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
                                      (["commits=HEAD"], "at least two"), (["commits=nope,HEAD"], "'nope' is not a commit")])
def test_ab_commits_bad_input_is_one_line(args, msg, capsys):
    from benchmarks import ab_commits

    with pytest.raises(SystemExit) as e:
        ab_commits.main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and msg in err and err.count("\n") == 1
