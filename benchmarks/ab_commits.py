"""A/B of two (or more) commits on the same machine in the same run: env steps/s or frames/s.

The machine is shared and drifts up to 2× within minutes, so a before/after figure is only worth
a ratio measured side by side.  Each commit is checked out into a temporary ``git worktree`` and
served by its own worker process (the same interpreter, ``PYTHONPATH`` = that worktree), which
builds the bench's function from *its* code and compiles it; the workers then take turns, one
timed call each per round, so slow minutes fall on every commit alike::

    python -m benchmarks.ab_commits commits=fab8e3b,HEAD                 # env steps/s, 1024 envs
    python -m benchmarks.ab_commits commits=fab8e3b,HEAD what=render batch=4096
    python -m benchmarks.ab_commits commits=fab8e3b,HEAD batch=4096 devices=2
    python -m benchmarks.ab_commits commits=bb81b52,HEAD what=train batch=512 rounds=6
    python -m benchmarks.ab_commits commits=HEAD,HEAD what=train batch=512 overrides=;update_epochs=2
    python -m benchmarks.ab_commits commits=c31e7e0,HEAD what=identity batch=16 steps=24
    python -m benchmarks.ab_commits quick=true                           # smoke run (tests)

``what=identity`` proves a refactor changed nothing: each commit's worker digests (SHA-256) every
output of ``steps`` env steps of ``batch`` envs with random actions (every observation, info and
reward leaf, and the final state) and of two fused PPO updates of a small Semi-25 training (the
metrics and every parameter), and the table lists what differs from the first commit; the exit
status is 1 when anything does.

``what=env``: ``benchmarks.bench_env.rollout_fn`` (random actions, segmentation feedback, Φ map,
auto-reset; ``steps`` steps per call) on the both_seen kitchens (``kitchens=`` to choose, comma
separated); ``what=render``: ``benchmarks.bench_render.batched_cached(resolution, "packed")``,
the hot-path frame, on ``kitchen_01``; ``what=train``: one fused PPO update of
``gtajax.learn.trainer`` at ``TrainConfig``'s defaults with ``num_envs = batch`` (env steps per
call = ``batch * num_steps``; ``quick``: a 16 px, 8-env, 4-step update; ``overrides=``: other
TrainConfig keys per commit, see ``_overrides``), on one XLA device per core. ``env`` and ``render`` run on one XLA device per worker (``env`` with
``devices=N``: on N, the batch split by ``jax.shard_map`` as bench_env's headline); huge-page malloc on.  Writes
``benchmarks/results/ab_commits.json`` (``out=``) and prints per commit the median and best rate
and the median of the per-round ratios to the first commit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import write_json
from gtajax.cli import UserError, run_cli

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "benchmarks" / "results" / "ab_commits.json"
DEFAULTS = {"commits": "HEAD~1,HEAD", "what": "env", "batch": 1024, "steps": 64, "resolution": 32, "rounds": 8,
            "devices": 1,
            "kitchens": "", "overrides": "", "quick": False, "out": str(DEFAULT_OUT)}
WHATS = ("env", "render", "train", "identity")
QUICK = {"batch": 8, "steps": 4, "resolution": 16, "rounds": 2, "kitchens": "kitchen_06"}

# The worker: builds the timed function from the checkout it runs in, answers "go" with seconds.
WORKER = r'''
import json, sys, time
import jax, numpy as np
a = json.loads(sys.argv[1])
if a["what"] == "env":
    from benchmarks.bench_env import make_env, rollout_fn
    env = make_env("both_seen", tuple(k for k in a["kitchens"].split(",") if k), a["resolution"])
    if a["devices"] > 1:  # the batch split over the devices, as bench_env's headline and the trainer
        from benchmarks.bench_env import prepare_jax
        timed, _ = prepare_jax(env, a["batch"], a["steps"], devices=a["devices"])
        call = lambda r: timed(r)[1]
    else:
        params = env.default_params()
        _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), a["batch"]), params)
        fn = rollout_fn(env, a["steps"])
        call = lambda r: fn(jax.random.PRNGKey(2 + r), states, params)
    per_call = a["batch"] * a["steps"]
elif a["what"] == "train":
    from gtajax.learn.trainer import TrainConfig, make_train
    kw = dict(num_envs=a["batch"], kitchens=[k for k in a["kitchens"].split(",") if k])
    if a["quick"]:
        kw.update(num_steps=4, num_minibatches=2, resolution=16)
    kw.update(a["overrides"])  # this worker's TrainConfig keys (overrides=)
    tr = make_train(TrainConfig(**kw))
    box = [tr.init(np.asarray(jax.random.PRNGKey(0)))]

    def call(r):  # the update donates its state: keep the newest
        box[0], m = tr.update(box[0], tr.env_params)
        return m
    per_call = tr.steps_per_update
elif a["what"] == "identity":  # digests of what the code computes, not how fast
    import hashlib
    from benchmarks.bench_env import make_env
    from gtajax.learn.trainer import TrainConfig, make_train
    kitchens = tuple(k for k in a["kitchens"].split(",") if k)

    def digest(x):
        x = np.ascontiguousarray(np.asarray(x))
        return hashlib.sha256(str((x.dtype, x.shape)).encode() + x.tobytes()).hexdigest()[:16]

    def flat(prefix, tree):
        leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
        return {prefix + jax.tree_util.keystr(p): leaf for p, leaf in leaves}

    out = {}
    env = make_env("both_seen", kitchens, a["resolution"])
    params = env.default_params()
    keys = jax.random.split(jax.random.PRNGKey(0), a["batch"])
    obs, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    seen = [flat("env/reset/obs", obs)]
    key = jax.random.PRNGKey(1)
    for _ in range(a["steps"]):  # a tool, not the hot path: one jitted step per iteration
        key, ka, ks = jax.random.split(key, 3)
        actions = jax.random.randint(ka, (a["batch"],), 0, env.num_actions)
        obs, states, reward, done, info = step(jax.random.split(ks, a["batch"]), states, actions, params)
        seen.append({**flat("env/obs", obs), **flat("env/info", info), "env/reward": reward, "env/done": done})
    for k in sorted(set().union(*seen)):
        out[k] = digest(np.stack([np.asarray(s[k]) for s in seen if k in s]))
    out.update({k: digest(v) for k, v in flat("env/final_state", states).items()})
    kw = dict(num_envs=a["batch"], num_steps=min(a["steps"], 32), num_minibatches=2, curriculum="semi25",
              resolution=a["resolution"], kitchens=list(kitchens))
    tr = make_train(TrainConfig(**kw))
    ts = tr.init(np.asarray(jax.random.PRNGKey(0)))
    for u in range(2):
        ts, m = tr.update(ts, tr.env_params)
        out.update({k: digest(v) for k, v in flat(f"train/update{u}/metrics", m).items()})
    out.update({k: digest(v) for k, v in flat("train/params", ts.params).items()})
    print("digests", json.dumps(out), flush=True)
    sys.exit(0)
else:
    from benchmarks.bench_render import batched_cached, cached_args, random_inputs
    from gtajax.scene import build_scene
    scene = build_scene((a["kitchens"].split(",")[0] or "kitchen_01"), a["resolution"])
    pose, pl = random_inputs(scene, a["batch"])
    fn, mesh = batched_cached(a["resolution"], "packed")
    args = cached_args(scene, pose, pl, mesh)
    call = lambda r: fn(*args)
    per_call = a["batch"]
jax.block_until_ready(call(0))
jax.block_until_ready(call(1))
print("ready", per_call, flush=True)
for r, line in enumerate(sys.stdin):
    t0 = time.perf_counter()
    jax.block_until_ready(call(r))
    print(time.perf_counter() - t0, flush=True)
'''


def _check(a: dict) -> dict:
    if a["what"] not in WHATS:
        raise UserError(f"what={a['what']!r}; allowed: {', '.join(WHATS)}")
    if isinstance(a["devices"], bool) or not isinstance(a["devices"], int) or a["devices"] < 1:
        raise UserError(f"devices={a['devices']!r}; allowed: a positive integer (XLA host devices for what=env)")
    if a["devices"] > 1 and a["what"] != "env":
        raise UserError(f"devices={a['devices']}: only what=env takes devices (train and identity use one per core)")
    if a["quick"]:
        a.update(QUICK)
    return a


def _overrides(a: dict, n: int) -> list[dict]:
    """``overrides=`` for ``what=train``: one entry per commit, ``;`` between them, ``+`` between
    an entry's ``key=value`` pairs (values read as YAML: ``2``, ``1e-3``, ``true``); an empty entry
    is the defaults. ``commits=HEAD,HEAD overrides=;update_epochs=2`` times two configs of one commit."""
    raw = a["overrides"]
    if not raw:
        return [{} for _ in range(n)]
    if a["what"] != "train":
        raise UserError(f"overrides={raw!r}: only what=train takes TrainConfig overrides")
    entries = raw.split(";")
    if len(entries) != n:
        raise UserError(f"overrides={raw!r} has {len(entries)} entries for {n} commits (';' between them)")
    import yaml

    from gtajax.learn.trainer import TrainConfig

    types = {f.name: str(f.type) for f in dataclasses.fields(TrainConfig)}
    out = []
    for e in entries:
        d = {}
        for pair in (p for p in e.split("+") if p):
            k, sep, v = pair.partition("=")
            if not sep or k not in types:
                raise UserError(f"overrides entry {pair!r}: expected key=value with a TrainConfig key")
            val = yaml.safe_load(v)
            try:  # YAML 1.1 reads 1e-3 as text; the key's type decides
                val = float(val) if types[k] == "float" else int(float(val)) if types[k] == "int" else val
            except (TypeError, ValueError):
                raise UserError(f"overrides entry {pair!r}: {v!r} is not a {types[k]}") from None
            d[k] = val
        out.append(d)
    return out


def resolve(commit: str) -> str:
    r = subprocess.run(["git", "rev-parse", "--short", commit], cwd=REPO, capture_output=True, text=True)
    if r.returncode:
        raise UserError(f"{commit!r} is not a commit of {REPO}")
    return r.stdout.strip()


def main(argv=None) -> int:
    return run_cli(__doc__, DEFAULTS, argv, _run)


def _run(a: dict) -> int:
    a = _check(a)
    commits = [resolve(c) for c in a["commits"].split(",") if c]
    if len(commits) < 2:
        raise UserError("give at least two commits, e.g. commits=HEAD~1,HEAD")
    env = dict(os.environ, GTAJAX_NO_REEXEC="1")
    env.setdefault("GLIBC_TUNABLES", "glibc.malloc.hugetlb=1")
    per_worker = _overrides(a, len(commits))
    payload = {k: a[k] for k in ("what", "batch", "steps", "resolution", "kitchens", "quick", "devices")}
    # PPO's update is sharded over the cores, as `python -m gtajax.train` does; env with devices=N
    n_dev = (os.cpu_count() or 1) if a["what"] in ("train", "identity") else a["devices"] if a["what"] == "env" else 1
    if n_dev > 1:
        flags = env.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n_dev}".strip()
    t_start = time.time()
    with tempfile.TemporaryDirectory(prefix="gtajax-ab-") as tmp:
        trees, workers, digests = [], [], []
        try:
            for i, c in enumerate(commits):
                tree = Path(tmp) / f"{i}-{c}"
                subprocess.run(["git", "worktree", "add", "-q", "--detach", str(tree), c], cwd=REPO, check=True)
                trees.append(tree)
                payload_i = json.dumps(dict(payload, overrides=per_worker[i]))
                workers.append(subprocess.Popen([sys.executable, "-c", WORKER, payload_i], cwd=tree, text=True,
                                                env=dict(env, PYTHONPATH=str(tree)), stdin=subprocess.PIPE,
                                                stdout=subprocess.PIPE))
                # compile one at a time: compiling beside a timed worker would skew nothing yet, but
                # two compiles at once double the wait for the first
                ready = workers[-1].stdout.readline().split(maxsplit=1)
                if a["what"] == "identity" and ready and ready[0] == "digests":
                    digests.append(json.loads(ready[1]))
                    continue
                if not ready or ready[0] != "ready":
                    raise SystemExit(f"ab_commits: the worker for {c} failed (see its traceback above)")
                per_call = int(ready[1])
            times = [[] for _ in commits]  # by position: the same commit may be given twice (a null A/A)
            for _ in range(0 if a["what"] == "identity" else a["rounds"]):
                for t, w in zip(times, workers):
                    w.stdin.write("go\n")
                    w.stdin.flush()
                    t.append(float(w.stdout.readline()))
        finally:
            for w in workers:
                if w.stdin:
                    w.stdin.close()
                w.wait()
            for tree in trees:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, capture_output=True)
    if a["what"] == "identity":
        return _report_identity(a, commits, digests, t_start)
    unit = "frames_per_s" if a["what"] == "render" else "steps_per_s"
    base = times[0]
    rows = [{"commit": c, "overrides": o, f"{unit}_median": per_call / statistics.median(t),
             f"{unit}_best": per_call / min(t), "ratio_to_first": statistics.median(b / x for b, x in zip(base, t)),
             "seconds": t} for c, o, t in zip(commits, per_worker, times)]
    result = {"benchmark": "ab_commits", "settings": {k: a[k] for k in DEFAULTS if k != "out"}, "per_call": per_call,
              "load_average_end": os.getloadavg(), "wall_seconds": time.time() - t_start, "rows": rows}
    out = write_json(Path(a["out"]).name, result, Path(a["out"]).parent)
    print(f"| commit | {unit} median | best | ratio to {commits[0]} (median of rounds) |\n| --- | --- | --- | --- |")
    for r in rows:
        label = r["commit"] + "".join(f" {k}={v}" for k, v in r["overrides"].items())
        print(f"| {label} | {r[f'{unit}_median']:,.0f} | {r[f'{unit}_best']:,.0f} | ×{r['ratio_to_first']:.3f} |")
    print(f"wrote {out}")
    return 0


def _report_identity(a: dict, commits: list[str], digests: list[dict], t_start: float) -> int:
    """Each commit's digests against the first's: the outputs that differ, appear or vanish."""
    base = digests[0]
    rows = []
    for c, d in zip(commits, digests):
        rows.append({"commit": c, "outputs": len(d), "differ": sorted(k for k in base if k in d and d[k] != base[k]),
                     "missing": sorted(set(base) - set(d)), "extra": sorted(set(d) - set(base))})
    result = {"benchmark": "ab_commits", "settings": {k: a[k] for k in DEFAULTS if k != "out"},
              "wall_seconds": time.time() - t_start, "rows": rows, "digests": dict(zip(commits, digests))}
    out = write_json(Path(a["out"]).name, result, Path(a["out"]).parent)
    print(f"| commit | outputs | bit-identical to {commits[0]} | differing, missing, extra |\n| --- | --- | --- | --- |")
    same = True
    for r in rows:
        bad = r["differ"] + [f"-{k}" for k in r["missing"]] + [f"+{k}" for k in r["extra"]]
        same &= not bad
        shown = ", ".join(bad[:6]) + (f" … ({len(bad)} in all)" if len(bad) > 6 else "")
        print(f"| {r['commit']} | {r['outputs']} | {'yes' if not bad else 'NO'} | {shown} |")
    print(f"wrote {out}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
