"""``python -m experiments.trial`` — one training trial at a fixed commit: trained, evaluated, archived.

How issue 22's trials were run (``experiments/results/trials.md``), as one command:

1. the commit is checked out into a ``git worktree`` (``<folder>/worktrees/<commit>``), so the code
   under trial stays fixed while you keep coding in your checkout;
2. ``python -m gtajax.train curriculum=<c> seed=<s> out=<folder>/<name> quiet=true <train_args>``
   runs there (``resume=true`` if an earlier try stopped; nothing if the run finished), its output
   in ``<folder>/<name>.log``;
3. ``python -m gtajax.evaluate run=<folder>/<name> episodes=<n> splits=<splits> teacher=<teacher>``
   evaluates it there (reused when its report already matches);
4. the report, without its per-episode records, and the learning curve are archived as
   ``<results>/<name>-eval.json`` and ``<results>/<name>.jsonl``, and the trial's row of
   ``<results>/index.jsonl`` (one per name) is written: the two commands, the commit, the
   training's wall time and peak memory, and the success rates.

Run folders and worktrees are not committed (``experiments/trials/`` is ignored); the archive is.
Long trials belong in the background, where a stop is resumed by the same command::

    python -m experiments.trial name=issue22-GB2 commit=a4326c1 curriculum=semi75 seed=2 train_args="goal_aux_coef=0.5 goal_blind=true"
    setsid nohup python -m experiments.trial name=... > /dev/null 2>&1 &     # the log: <folder>/<name>.log

``train_args`` are checked by the commit's own ``gtajax.train`` (a key may exist only there).
Time trials one at a time: two sharing the cores take about twice as long each.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import re
import resource
import shlex
import subprocess
import sys
import time

from gtajax.atomic import copy_file, write_json, write_text
from gtajax.checkpoint import finished
from gtajax.cli import UserError, option, run_cli
from gtajax.evaluate.report import without_records

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass
class TrialArgs:
    """The keys of ``python -m experiments.trial`` (``--help`` prints them)."""

    name: str = option("", "the trial's name (letters, digits, . _ -): its run folder, log and archived files")
    commit: str = option("HEAD", "the commit to train and evaluate at (checked out into a worktree)")
    curriculum: str = option("semi25", "python -m gtajax.train's curriculum")
    seed: int = option(0, "the training seed")
    train_args: str = option("", "more key=value pairs for python -m gtajax.train, space separated")
    episodes: int = option(100, "evaluation episodes per kitchen and object")
    splits: str = option("both_seen", "python -m gtajax.evaluate's splits")
    teacher: str = option("both", "python -m gtajax.evaluate's teacher (present | absent | both)")
    folder: str = option("experiments/trials", "where the run folders, logs and worktrees go (not committed)")
    results: str = option("experiments/results/trials", "where the reports, curves and index.jsonl go (committed)")


def _git(*args, cwd=REPO) -> str:
    r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise UserError(f"git {' '.join(args)} failed: {(r.stderr or r.stdout).strip().splitlines()[0]}")
    return r.stdout.strip()


def resolve_commit(commit: str, repo: str = REPO) -> str:
    """The full hash of ``commit`` in ``repo`` (one line naming it when it is not one)."""
    r = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"], cwd=repo,
                       capture_output=True, text=True)
    if r.returncode != 0 or not r.stdout.strip():
        raise UserError(f"commit={commit!r} is not a commit of {repo}")
    return r.stdout.strip()


def worktree(folder: str, sha: str, repo: str = REPO, tree: str | None = None) -> str:
    """``tree`` (default ``<folder>/worktrees/<sha[:12]>``), a worktree of ``repo`` checked out at
    ``sha``: made once, then reused; one line if it holds another commit."""
    tree = os.path.abspath(tree or os.path.join(folder, "worktrees", sha[:12]))
    if os.path.isdir(tree):
        have = _git("rev-parse", "HEAD", cwd=tree)
        if have != sha:
            raise UserError(f"{tree} is checked out at {have[:12]}, not {sha[:12]}; remove it "
                            f"(git worktree remove --force {tree})")
        return tree
    os.makedirs(os.path.dirname(tree), exist_ok=True)
    _git("worktree", "add", "--detach", tree, sha, cwd=repo)
    return tree


def train_command(a: dict, run: str, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "gtajax.train", f"curriculum={a['curriculum']}", f"seed={a['seed']}",
           f"out={run}", "quiet=true", *shlex.split(a["train_args"])]
    return cmd + ["resume=true"] if resume else cmd


def eval_command(a: dict, run: str, out: str) -> list[str]:
    return [sys.executable, "-m", "gtajax.evaluate", f"run={run}", f"episodes={a['episodes']}",
            f"splits={a['splits']}", f"teacher={a['teacher']}", f"out={out}", "quiet=true"]


def shown(cmd: list[str]) -> str:
    """A command as a user would type it (``python -m …``)."""
    return " ".join(["python"] + [shlex.quote(c) for c in cmd[1:]])


def run_logged(cmd: list[str], cwd: str, log: str) -> int:
    """Run ``cmd`` in ``cwd`` with that tree's ``gtajax`` first on the path, its output appended to ``log``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([cwd] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    with open(log, "a") as f:
        f.write(f"$ {shown(cmd)}   (in {cwd}, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M:%S} UTC)\n")
        f.flush()
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT)
        try:
            return proc.wait()
        except KeyboardInterrupt:
            # Ctrl-C reached the child too: let it finish saving its checkpoint (subprocess.run
            # would kill it a quarter of a second later, losing the updates since the last one)
            proc.wait()
            raise


def matching_report(path: str, a: dict) -> dict | None:
    """The evaluation report at ``path`` when it was made with this trial's settings."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError):
        return None  # half-written or foreign: evaluate again
    ev = rep.get("eval", {}) if isinstance(rep, dict) else {}
    same = all(ev.get(k) == a[k] for k in ("episodes", "splits", "teacher"))
    return rep if same and isinstance(rep.get("results"), list) else None


def summary(rep: dict) -> dict:
    """``{split: {"present"|"absent": {"sr", "spl", "episodes"}}}`` of an evaluation report."""
    out: dict = {}
    for r in rep["results"]:
        m = r["metrics"]
        out.setdefault(r["split"], {})["present" if r["teacher_present"] else "absent"] = {
            "sr": m["sr"], "spl": m["spl"], "episodes": r["episodes"]}
    return out


def archive(a: dict, rep: dict, run: str) -> tuple[str, str]:
    """The report without its per-episode records, and the learning curve, under ``results``."""
    os.makedirs(a["results"], exist_ok=True)
    rep_path = os.path.join(a["results"], f"{a['name']}-eval.json")
    write_json(rep_path, without_records(rep), indent=1)
    curve = os.path.join(a["results"], f"{a['name']}.jsonl")
    copy_file(os.path.join(run, "metrics.jsonl"), curve)
    return rep_path, curve


def read_index(path: str) -> list[dict]:
    """The rows of ``index.jsonl`` (none when it does not exist)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        try:
            return [json.loads(line) for line in f if line.strip()]
        except ValueError:
            raise UserError(f"{path} is not a trial index (a line is not JSON); mend or move it") from None


def run_trial(a: dict, runner=run_logged, repo: str = REPO) -> dict:
    """The trial of the module docstring; returns its row of ``index.jsonl``."""
    if not re.fullmatch(r"[A-Za-z0-9._-]+", a["name"]):
        raise UserError(f"name={a['name']!r}: give the trial a name of letters, digits, '.', '_' and '-'")
    if a["episodes"] <= 0:
        raise UserError(f"episodes must be a positive integer, got {a['episodes']}")
    sha = resolve_commit(a["commit"], repo)
    os.makedirs(a["folder"], exist_ok=True)
    run = os.path.abspath(os.path.join(a["folder"], a["name"]))
    log = os.path.abspath(os.path.join(a["folder"], f"{a['name']}.log"))
    tree = worktree(a["folder"], sha, repo)
    print(f"trial {a['name']}: {a['curriculum']} seed {a['seed']} at {sha[:12]} ({tree}); log {log}", flush=True)

    row = {"name": a["name"], "commit": sha[:12], "train": shown(train_command(a, run, False)),
           "evaluate": shown(eval_command(a, run, os.path.join(run, "eval.json")))}
    # the run folder remembers what it is the trial of (written once its training has taken the
    # keys): the same name with another commit or other keys is another trial, not this one
    # resumed or reused
    stamp = os.path.join(run, "trial.json")
    want = {"commit": sha, "train": row["train"]}
    if os.path.exists(stamp):
        with open(stamp) as f:
            have = json.load(f)
        if have != want:
            raise UserError(f"{run} holds trial {a['name']!r} of commit {have.get('commit', '?')[:12]} trained by "
                            f"`{have.get('train')}`, not this one; give this trial another name or move that folder")
    if finished(run):
        print("trained already", flush=True)
        row.update(train_wall_s=None, train_peak_rss_mb=None, resumed=None)
    else:
        resume = any(os.path.exists(os.path.join(run, n)) for n in ("checkpoint.npz", "config.yaml"))
        cmd = train_command(a, run, resume)
        print(f"training: {shown(cmd)}", flush=True)
        t0 = time.perf_counter()
        rc = runner(cmd, tree, log)
        wall = time.perf_counter() - t0
        if not os.path.exists(stamp) and os.path.exists(os.path.join(run, "config.yaml")):
            write_json(stamp, want, indent=1)  # the training took its keys: the folder is this trial's
        if rc == 130:  # gtajax.train's exit after Ctrl-C (or SIGINT), its checkpoint saved
            raise UserError(f"the training was interrupted and saved its checkpoint ({log}); the same command "
                            "resumes it")
        if rc != 0:
            raise UserError(f"the training failed (exit {rc}); its last lines are in {log}; run the same command "
                            "again to resume it")
        # the largest child so far: the training (git's are small)
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        row.update(train_wall_s=round(wall, 1), train_peak_rss_mb=round(rss), resumed=resume)
        print(f"trained in {wall / 60:.1f} min", flush=True)

    out = os.path.join(run, "eval.json")
    rep = matching_report(out, a)
    if rep is None:
        cmd = eval_command(a, run, out)
        print(f"evaluating: {shown(cmd)}", flush=True)
        rc = runner(cmd, tree, log)
        rep = matching_report(out, a) if rc == 0 else None
        if rep is None:
            raise UserError(f"the evaluation failed (exit {rc}); its last lines are in {log}")
    rep_path, curve = archive(a, rep, run)
    row.update(date=f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
               report=rep_path, curve=curve, results=summary(rep))
    index = os.path.join(a["results"], "index.jsonl")
    rows = read_index(index)
    prev = next((r for r in rows if r.get("name") == a["name"]), None)
    if row["train_wall_s"] is None and prev and prev.get("commit") == row["commit"]:
        for k in ("train_wall_s", "train_peak_rss_mb", "resumed"):  # the training's figures, kept
            row[k] = prev.get(k)
    rows = [r for r in rows if r.get("name") != a["name"]] + [row]  # one row per trial
    write_text(index, "".join(json.dumps(r) + "\n" for r in rows))
    for split, by in row["results"].items():
        cells = ", ".join(f"teacher {k} SR {100 * v['sr']:.1f} % (SPL {100 * v['spl']:.1f})" for k, v in by.items())
        print(f"{a['name']} {split}: {cells}")
    print(f"archived {rep_path} and {curve}; a row in {index}")
    return row


def main(argv=None) -> int:
    def body(a):
        try:
            run_trial(a)
        except KeyboardInterrupt:
            print(f"\ninterrupted (Ctrl-C): a training saves its checkpoint in {a['folder']}/{a['name']}; "
                  "the same command resumes it", file=sys.stderr)
            return 130
        return 0

    return run_cli(__doc__, TrialArgs, argv, body, name="experiments.trial")


if __name__ == "__main__":
    sys.exit(main())
