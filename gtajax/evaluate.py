"""``python -m gtajax.evaluate run=runs/<name> …`` — the paper's evaluation (§IV, DESIGN.md §5).

Loads a trained run (``config.yaml`` + ``checkpoint.npz``) and evaluates it on the four splits —
both seen, unseen scenes, unseen objects, both unseen — with the teacher present and/or absent,
``episodes`` episodes per kitchen and target object (the paper: 100).  Every episode of a split
runs at once, fully vmapped and jitted: one environment per episode, each with its own kitchen and
target, stepped until its first episode ends.  Writes ``eval.json`` (every number, the config, the
seed, the commit, γ) and prints the tables.

Keys:

========== ==================================================================================
run        the run folder (required)
episodes   episodes per (kitchen, object) pair (default 100)
splits     comma list of splits or ``all`` (default all)
teacher    ``present``, ``absent`` or ``both`` (default: both; absent only for a Baseline)
noise      ``true``: evaluate a segmentation agent with noisy masks (paper Table IV)
baseline   a Baseline run folder: γ = 10 % of its average decrease in uncertainty over all
           actions (both seen, teacher absent), the paper's rule (§IV-A)
gamma      fixed γ when no baseline is given (default 2.0, the paper's value)
greedy     ``true``: take the most likely action instead of sampling
random     ``true``: replace the run's policy by the uniform random one over its actions (the
           "random policy" reference of the learning target; the run gives the action set)
seed       evaluation seed (default 0)
out        where to write eval.json (default ``<run>/eval.json``)
quiet      no progress bar
========== ==================================================================================
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time

from gtajax.cli import UserError, git_commit, run_cli

DEFAULTS = {"run": "", "episodes": 100, "splits": "all", "teacher": "both", "noise": False, "baseline": "",
            "gamma": 2.0, "greedy": False, "random": False, "seed": 0, "out": "", "quiet": False, "chunk": 50}
ALL_SPLITS = ("both_seen", "unseen_scenes", "unseen_objects", "both_unseen")


def load_run(run_dir: str):
    """-> (TrainConfig, policy params (host arrays), PolicyConfig, EnvConfig of training)."""
    import yaml
    from omegaconf import OmegaConf

    from gtajax import train as train_cli
    from gtajax.learn import trainer as T

    if not run_dir or not os.path.isdir(run_dir):
        raise UserError(f"run folder {run_dir!r} does not exist")
    cfg_path = os.path.join(run_dir, train_cli.CONFIG)
    if not os.path.exists(os.path.join(run_dir, train_cli.CHECKPOINT)):
        raise UserError(f"run folder {run_dir!r} has no checkpoint ({train_cli.CHECKPOINT} missing)")
    try:
        with open(cfg_path) as f:
            saved = yaml.safe_load(f)
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(T.TrainConfig), saved))
    except Exception as e:  # noqa: BLE001 - any unreadable config is the user's folder's problem
        raise UserError(f"unreadable run config {cfg_path}: {type(e).__name__}") from None
    arrays, meta = train_cli.load_checkpoint(run_dir)
    ecfg = T.env_config(cfg)
    pcfg = T.policy_config(cfg, ecfg)
    import jax

    from gtajax.learn.policy import init_policy

    template = jax.eval_shape(lambda k: init_policy(k, pcfg), jax.random.PRNGKey(0))
    names = list(T._flat(template).keys())
    leaves, treedef = jax.tree_util.tree_flatten(template)
    try:
        host = [arrays[f"train/params/{n}"] for n in names]
    except KeyError as e:
        raise UserError(f"checkpoint in {run_dir!r} has no policy parameter {e.args[0]!r}") from None
    for n, a, t in zip(names, host, leaves):
        if tuple(a.shape) != tuple(t.shape):
            raise UserError(f"checkpoint parameter {n!r} has shape {list(a.shape)}, expected {list(t.shape)}")
    return cfg, jax.tree_util.tree_unflatten(treedef, host), pcfg, ecfg, meta


class LoadedPolicy:
    """A run's policy for one-env-at-a-time use (the replay tool): ``initial_carry`` / ``act``."""

    def __init__(self, run_dir: str, greedy: bool = False):
        import jax

        from gtajax.learn import trainer as T
        from gtajax.learn.policy import apply_policy, initial_hidden

        self.cfg, self.params, self.pcfg, self.ecfg, _ = load_run(str(run_dir))
        self.env_overrides = {"feedback": self.ecfg.feedback, "resolution": self.ecfg.resolution,
                              "max_steps": self.ecfg.max_steps}
        pcfg, feedback = self.pcfg, self.ecfg.feedback
        self._hidden0 = lambda: initial_hidden(pcfg, 1)

        @jax.jit
        def act(params, key, obs, hidden, reset, embeddings):
            pobs = T.policy_obs(T.compact_obs(obs, feedback), embeddings, pcfg)
            logits, _, hidden = apply_policy(params, pcfg, pobs, hidden, reset)
            a = jax.numpy.argmax(logits, -1) if greedy else jax.random.categorical(key, logits)
            return a.astype(jax.numpy.int32), hidden

        self._act = act
        from gtajax.env import language

        self._embeddings = jax.numpy.asarray(language.load_language_table().embeddings)

    def initial_carry(self):
        import jax.numpy as jnp

        return self._hidden0(), jnp.ones((1,), jnp.float32)

    def act(self, key, obs_batch, carry):
        import jax.numpy as jnp

        hidden, reset = carry
        a, hidden = self._act(self.params, key, obs_batch, hidden, reset, self._embeddings)
        return a, (hidden, jnp.zeros((1,), jnp.float32))


def load_run_policy(run_dir) -> LoadedPolicy:
    return LoadedPolicy(str(run_dir))


@functools.lru_cache(maxsize=16)
def _evaluator(env_cfg, pcfg, episodes: int, greedy: bool, chunk: int):
    """Env, per-env parameters and the compiled start/advance functions of one evaluation shape
    (cached: repeated evaluations of the same split reuse the compiled code)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gtajax.env.core import EnvParams, ObjectNavEnv
    from gtajax.learn import trainer as T
    from gtajax.learn.policy import apply_policy

    env = ObjectNavEnv(env_cfg)
    ep = env.default_params()
    nk, nc = int(ep.kitchens.shape[0]), int(ep.categories.shape[0])
    # one env per episode: kitchen-major, then object, then repetition
    kid = np.repeat(np.arange(nk), nc * episodes).astype(np.int32)
    cid = np.tile(np.repeat(np.asarray(ep.categories), episodes), nk).astype(np.int32)
    b = len(kid)
    per_env = ep._replace(kitchens=jnp.asarray(kid)[:, None], categories=jnp.asarray(cid)[:, None])
    axes = EnvParams(bank=None, kitchens=0, categories=0, teacher=None, embeddings=None)
    reset = jax.vmap(env.reset, in_axes=(0, axes))
    step = jax.vmap(env.step, in_axes=(0, 0, 0, axes))
    feedback_mode = env_cfg.feedback

    @jax.jit
    def start(key, per_env):
        obs, st = reset(jax.random.split(key, b), per_env)
        rec = jax.eval_shape(lambda: step(jax.random.split(key, b), st, jnp.zeros((b,), jnp.int32), per_env)[4])
        rec = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), rec["episode"])
        return st, T.compact_obs(obs, feedback_mode), rec

    @jax.jit
    def advance(carry, key, params, per_env):
        def body(c, k):
            st, cobs, h, rst, done_once, rec = c
            k_act, k_env = jax.random.split(k)
            pobs = T.policy_obs(cobs, per_env.embeddings, pcfg)
            logits, _, h = apply_policy(params, pcfg, pobs, h, rst)
            a = jnp.argmax(logits, -1) if greedy else jax.random.categorical(k_act, logits)
            obs, st, _, done, info = step(jax.random.split(k_env, b), st, a.astype(jnp.int32), per_env)
            first = done & ~done_once
            rec = jax.tree.map(lambda r, e: jnp.where(first, e, r), rec, info["episode"])
            return (st, T.compact_obs(obs, feedback_mode), h, done.astype(jnp.float32), done_once | done, rec), None

        carry, _ = jax.lax.scan(body, carry, jax.random.split(key, chunk))
        return carry

    return env, per_env, start, advance, b


def evaluate_split(cfg, params, pcfg, ecfg, split: str, teacher_present: bool, episodes: int, gamma: float,
                   feedback: str | None = None, greedy: bool = False, seed: int = 0, chunk: int = 50,
                   progress=None) -> dict:
    """Evaluate on one split: ``episodes`` per (kitchen, object); returns metrics and the records."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gtajax import metrics as M
    from gtajax.env.core import EnvConfig
    from gtajax.learn.policy import initial_hidden

    same = split == ecfg.split
    env_cfg = EnvConfig(split=split, feedback=feedback or ecfg.feedback, teacher=1.0 if teacher_present else 0.0,
                        resolution=ecfg.resolution, scenes=ecfg.scenes, max_steps=ecfg.max_steps, gamma=float(gamma),
                        kitchens=ecfg.kitchens if same else (), categories=ecfg.categories if same else ())
    env, per_env, start, advance, b = _evaluator(env_cfg, pcfg, int(episodes), bool(greedy), int(chunk))
    key = jax.random.PRNGKey(seed)
    k0, key = jax.random.split(key)
    st, cobs, rec0 = start(k0, per_env)
    carry = (st, cobs, initial_hidden(pcfg, b), jnp.ones((b,), jnp.float32), jnp.zeros((b,), bool), rec0)
    n_chunks = -(-env_cfg.max_steps // chunk)
    for i in range(n_chunks):
        carry = advance(carry, jax.random.fold_in(key, i), params, per_env)
        if progress is not None:
            progress(i + 1, n_chunks, b)
        if bool(jnp.all(carry[4])):
            break
    done_once, rec = carry[4], carry[5]
    if not bool(jnp.all(done_once)):
        raise RuntimeError("some evaluation episodes did not end within max_steps")
    out = M.aggregate(rec, done_once)
    metrics = {k: float(v) for k, v in out.items() if k != "sums"}
    records = {k: np.asarray(v).tolist() for k, v in rec.items()}
    return {"split": split, "teacher_present": teacher_present, "episodes": b, "episodes_per_pair": episodes,
            "kitchens": [s.name for s in env.scenes], "gamma": float(gamma), "metrics": metrics,
            "sums": {k: float(v) for k, v in out["sums"].items()}, "records": records}


def baseline_gamma(run_dir: str, episodes: int, seed: int, chunk: int, progress=None) -> tuple[float, float]:
    """γ = 10 % of the Baseline's average decrease in uncertainty over all actions (§IV-A)."""
    cfg, params, pcfg, ecfg, _ = load_run(run_dir)
    if ecfg.feedback != "none":
        raise UserError(f"baseline={run_dir!r} is a {cfg.curriculum!r} run, not a baseline")
    r = evaluate_split(cfg, params, pcfg, ecfg, "both_seen", False, episodes, 2.0, seed=seed, chunk=chunk,
                       progress=progress)
    avg = r["metrics"]["all_dlambda"]
    return 0.1 * avg, avg


def format_tables(results: list[dict]) -> str:
    """The paper's tables for one run (SR/SPL, Δλ, ask statistics) as Markdown."""
    lines = ["| teacher | split | episodes | SR % | SPL % | ask % | consec. % | vapid % | insig. % | Δλ nav | Δλ ask |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["metrics"]
        f = lambda v, s=100.0: "–" if v != v else f"{v * s:.1f}"  # noqa: E731 (NaN -> dash)
        lines.append(f"| {'present' if r['teacher_present'] else 'absent'} | {r['split']} | {r['episodes']} | "
                     f"{f(m['sr'])} | {f(m['spl'])} | {f(m['ask_pct'], 1)} | {f(m['consecutive_pct'], 1)} | "
                     f"{f(m['vapid_pct'], 1)} | {f(m['insignificant_pct'], 1)} | {f(m['nav_dlambda'], 1)} | "
                     f"{f(m['ask_dlambda'], 1)} |")
    return "\n".join(lines)


def run(a: dict) -> dict:
    if a["episodes"] <= 0:
        raise UserError(f"episodes must be a positive integer, got {a['episodes']}")
    cfg, params, pcfg, ecfg, meta = load_run(a["run"])
    if a["random"]:
        if a["greedy"]:
            raise UserError("random=true and greedy=true exclude each other")
        import numpy as np

        # zero policy head: equal logits, so sampling is uniform over the run's actions
        params = dict(params, pi={k: np.zeros_like(v) for k, v in params["pi"].items()})
    splits = ALL_SPLITS if a["splits"] == "all" else tuple(s.strip() for s in a["splits"].split(","))
    from gtajax.env.splits import check_split

    try:
        splits = tuple(check_split(s) for s in splits)
    except ValueError as e:
        raise UserError(str(e)) from None
    if a["teacher"] not in ("present", "absent", "both"):
        raise UserError(f"teacher={a['teacher']!r}; allowed: present, absent, both")
    if ecfg.feedback == "none":
        if a["teacher"] == "present":
            raise UserError(f"run {a['run']!r} is a Baseline (no Ask action): it cannot be evaluated with a teacher")
        teachers = (False,)
    else:
        teachers = {"present": (True,), "absent": (False,), "both": (True, False)}[a["teacher"]]
    feedback = None
    if a["noise"]:
        if ecfg.feedback != "segmentation":
            raise UserError(f"noise=true needs a segmentation-trained agent; {a['run']!r} was trained with "
                            f"feedback {ecfg.feedback!r}")
        feedback = "noisy"
    bar = _progress(a["quiet"])
    gamma, gamma_source = float(a["gamma"]), "fixed (gamma=)"
    baseline_avg = None
    if a["baseline"]:
        gamma, baseline_avg = baseline_gamma(a["baseline"], a["episodes"], a["seed"], a["chunk"], bar("baseline γ"))
        gamma_source = f"10% of the Baseline's average Δλ over all actions ({a['baseline']}, both_seen, teacher absent)"
    results = []
    t0 = time.time()
    for split in splits:
        for tp in teachers:
            label = f"{split} teacher {'present' if tp else 'absent'}"
            results.append(evaluate_split(cfg, params, pcfg, ecfg, split, tp, a["episodes"], gamma, feedback,
                                          a["greedy"], a["seed"], a["chunk"], bar(label)))
    report = {"run": os.path.abspath(a["run"]), "curriculum": cfg.curriculum, "train_seed": cfg.seed,
              "policy": "uniform random" if a["random"] else "trained",
              "trained_steps": meta.get("env_steps"), "eval": {k: v for k, v in a.items()},
              "feedback": feedback or ecfg.feedback, "gamma": gamma, "gamma_source": gamma_source,
              "baseline_all_dlambda": baseline_avg, "commit": git_commit(), "seconds": time.time() - t0,
              "results": results}
    out = a["out"] or os.path.join(a["run"], "eval.json")
    tmp = out + ".tmp"
    try:
        with open(tmp, "w") as f:
            json.dump(report, f)
        os.replace(tmp, out)
    except OSError as e:
        raise UserError(f"cannot write {out!r}: {e.strerror}") from None
    who = "uniform random policy over the actions of" if a["random"] else ""
    print(f"# {who} {cfg.curriculum} ({a['run']}), γ = {gamma:.3g} [{gamma_source}]".replace("#  ", "# "))
    print(format_tables(results))
    print(f"wrote {out}")
    return report


def _progress(quiet: bool):
    def make(label):
        if quiet:
            return None
        from tqdm import tqdm

        bar = {"t": None}

        def update(i, n, b):
            if bar["t"] is None:
                bar["t"] = tqdm(total=n, desc=f"{label} ({b} episodes)", unit="chunk", leave=False)
            bar["t"].update(1)
            if i == n:
                bar["t"].close()
        return update
    return make


def main(argv=None) -> int:
    return run_cli(__doc__, DEFAULTS, argv, _run)


def _run(a: dict) -> int:
    if not a["run"]:
        raise UserError("run=<folder> is required (a folder written by python -m gtajax.train)")
    run(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
