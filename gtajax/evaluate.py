"""``python -m gtajax.evaluate run=runs/<name> …`` — the paper's evaluation (§IV, DESIGN.md §5).

Loads a trained run (``config.yaml`` + ``checkpoint.npz``) and evaluates it on the four splits —
both seen, unseen scenes, unseen objects, both unseen — with the teacher present and/or absent,
``episodes`` episodes per kitchen and target object (the paper: 100), fully vmapped and jitted: a
pool of ``envs`` environments works through a split's episodes, each finished episode's slot taking
the next one, every episode with its own kitchen, target and PRNG key (so the numbers do not depend
on the pool's size).  Writes ``eval.json`` (every number, the config, the
seed, the commit, γ) and prints the tables.

    python -m gtajax.evaluate run=runs/semi25-s0 baseline=runs/baseline-s0
    python -m gtajax.evaluate run=runs/semi25-s0 episodes=10 splits=both_seen,unseen_scenes teacher=absent
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
import time
from typing import Any, NamedTuple

from gtajax.atomic import write_json
from gtajax.cli import UserError, git_commit, option, run_cli


@dataclasses.dataclass
class EvalArgs:
    """The keys of ``python -m gtajax.evaluate`` (``--help`` prints them)."""

    run: str = option("", "the run folder (required)")
    episodes: int = option(100, "episodes per (kitchen, object) pair (the paper: 100)")
    splits: list[str] = option(["all"], "splits to evaluate (both_seen, unseen_scenes, unseen_objects, both_unseen), "
                                    "or all")
    teacher: str = option("both", "present, absent or both (a Baseline: absent only)")
    noise: bool = option(False, "evaluate a segmentation agent with noisy masks (paper Table IV)")
    baseline: str = option("", "a Baseline run folder: γ = 10 % of its average decrease in uncertainty over all "
                           "actions (both seen, teacher absent), the paper's rule (§IV-A)")
    gamma: float = option(2.0, "fixed γ when no baseline is given (the paper's value)")
    greedy: bool = option(False, "take the most likely action instead of sampling")
    random: bool = option(False, "replace the run's policy by the uniform random one over its actions (the "
                             "'random policy' reference of the learning target; the run gives the action set)")
    seed: int = option(0, "evaluation seed")
    out: str = option("", "where to write eval.json ('' = <run>/eval.json)")
    quiet: bool = option(False, "plain progress lines on stdout instead of bars (also when stderr is not a terminal)")
    chunk: int = option(50, "steps per compiled call between progress updates")
    envs: int = option(256, "environments stepped at once: a pool that works through a split's episodes, each "
                        "finished one replaced by the next; the results do not depend on it")


ALL_SPLITS = ("both_seen", "unseen_scenes", "unseen_objects", "both_unseen")


def load_run(run_dir: str):
    """-> (TrainConfig, policy params (host arrays), PolicyConfig, EnvConfig of training)."""
    import yaml

    from gtajax import checkpoint as ckpt_lib
    from gtajax.learn import trainer as T
    from gtajax.learn.config import config_from_dict
    from gtajax.run.folder import CONFIG

    if not run_dir or not os.path.isdir(run_dir):
        raise UserError(f"run folder {run_dir!r} does not exist")
    cfg_path = os.path.join(run_dir, CONFIG)
    if not os.path.exists(os.path.join(run_dir, ckpt_lib.CHECKPOINT)):
        raise UserError(f"run folder {run_dir!r} has no checkpoint ({ckpt_lib.CHECKPOINT} missing)")
    try:
        with open(cfg_path) as f:
            saved = yaml.safe_load(f)
        cfg = config_from_dict(saved)  # strings literal: a path with ${ in it is a path
    except UserError as e:  # a run this gtajax cannot read (its removed CNN encoder)
        raise UserError(f"{cfg_path}: {e}") from None
    except Exception as e:  # noqa: BLE001 - any unreadable config is the user's folder's problem
        raise UserError(f"unreadable run config {cfg_path}: {type(e).__name__}") from None
    arrays, meta = ckpt_lib.load_checkpoint(run_dir)
    ecfg = T.env_config(cfg)
    pcfg = T.policy_config(cfg, ecfg)
    import jax

    from gtajax.learn.policy import init_policy
    from gtajax.learn.pytree import unflatten_tree

    template = jax.eval_shape(lambda k: init_policy(k, pcfg), jax.random.PRNGKey(0))
    prefix = "train/params/"
    try:
        params = unflatten_tree(template, {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})
    except T.ConfigError as e:
        raise UserError(f"the policy in {run_dir!r} does not fit its config: {e}") from None
    return cfg, params, pcfg, ecfg, meta


class LoadedPolicy:
    """A run's policy for one-env-at-a-time use (the replay tool): ``initial_carry`` / ``act``."""

    def __init__(self, run_dir: str, greedy: bool = False):
        import jax

        from gtajax.learn import agent
        from gtajax.learn.policy import initial_hidden

        self.cfg, self.params, self.pcfg, self.ecfg, _ = load_run(str(run_dir))
        self.env_overrides = {"feedback": self.ecfg.feedback, "resolution": self.ecfg.resolution,
                              "max_steps": self.ecfg.max_steps}
        pcfg, feedback = self.pcfg, self.ecfg.feedback
        self._hidden0 = lambda: initial_hidden(pcfg, 1)

        @jax.jit
        def act(params, key, obs, hidden, reset, embeddings):
            noise = None if greedy else jax.random.gumbel(key, (1, pcfg.num_actions), jax.numpy.float32)
            a, _, _, hidden, _ = agent.act(params, pcfg, agent.compact_obs(obs, feedback), embeddings, hidden,
                                           reset, noise)
            return a, hidden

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


@functools.lru_cache(maxsize=2)
def _bank(split: str, kitchens: tuple, scenes: str, resolution: int):
    """:func:`gtajax.env.bank.split_bank`, built once per evaluation: both seen and unseen objects
    share the training kitchens, unseen scenes and both unseen the test ones (each build renders
    every pose of every kitchen, tens of seconds)."""
    from gtajax.env.bank import split_bank

    return split_bank(split, kitchens, scenes, resolution)


class _Pool(NamedTuple):
    """The evaluator's envs between compiled calls (one row per slot, ``rec`` one per episode)."""

    state: Any  # EnvState of each slot's episode
    obs: dict  # its compact observation
    hidden: Any  # GRU state
    reset: Any  # float [p]: 1 where the slot's episode starts at the next step (GRU reset)
    episode: Any  # int32 [p]: the slot's episode index; ``cap`` = idle
    finished: Any  # int32 []: episodes recorded so far (the next to hand out is min(p, n) + finished)
    rec: dict  # info["episode"] of every finished episode, by episode index


def made_by_pool(report: dict) -> bool:
    """Whether an evaluation report comes from this pooled evaluator (each result names its pool):
    earlier reports drew other episodes, so they neither stand in for a new one nor give γ."""
    return all("pool" in r for r in report.get("results", []))


@functools.lru_cache(maxsize=8)
def _evaluator(env_cfg, pcfg, episodes: int, greedy: bool, chunk: int, pool: int):
    """The env and the compiled ``start``/``advance`` for one bank of kitchens (``env_cfg``'s
    split's, or its ``kitchens``) and up to ``cap`` = kitchens × 7 categories × ``episodes``
    episodes (cached: the splits over the same kitchens, with the teacher present or absent, share
    one compile; the split's episodes and η are arguments).

    A pool of ``pool`` environments works through a split's episodes: when one ends, the next
    episode takes its slot (its first state and frame were made up front by a batched reset).
    Every episode draws its randomness from its own key (the evaluation key folded with the
    episode's index, then with its step), so its trajectory does not depend on the pool size or on
    which episodes shared the pool with it.  A pool of every episode at once would step the
    long-finished envs of a split until its longest episode ends — 1-50 % of the steps useful on
    the seed-0 runs, whose mean episode is 4-250 steps against a longest one of 500."""
    import jax
    import jax.numpy as jnp

    from gtajax.env.core import EnvParams, ObjectNavEnv
    from gtajax.learn import agent
    from gtajax.learn.policy import initial_hidden
    from gtajax.world.objects import NUM_CATEGORIES

    env = ObjectNavEnv(env_cfg, bank=_bank(env_cfg.split, env_cfg.kitchens, env_cfg.scenes, env_cfg.resolution))
    cap = len(env.scenes) * NUM_CATEGORIES * episodes  # room for any split over these kitchens
    p = max(1, min(int(pool), cap))
    axes = EnvParams(bank=None, kitchens=0, categories=0, teacher=None, embeddings=None)
    reset = jax.vmap(env.reset, in_axes=(0, axes))
    # no auto-reset: a finished slot is handed the next episode's prepared first state instead
    step = jax.vmap(functools.partial(env.step, autoreset=False), in_axes=(0, 0, 0, None))
    feedback_mode = env_cfg.feedback

    def pick(take, new, old):  # per slot: the new value where ``take``, else the old one
        return jax.tree.map(lambda a, b: jnp.where(take.reshape(take.shape + (1,) * (a.ndim - 1)), a, b), new, old)

    @jax.jit
    def start(key, per_episode, n):
        """Every episode's first state and frame (``cap`` rows, the first ``n`` real) and the pool."""
        ekeys = jax.vmap(lambda e: jax.random.split(jax.random.fold_in(key, e)))(jnp.arange(cap))
        obs, st0 = reset(ekeys[:, 0], per_episode)
        cobs0 = agent.compact_obs(obs, feedback_mode)
        st, cobs = jax.tree.map(lambda x: x[:p], (st0, cobs0))
        rec = jax.eval_shape(lambda: step(ekeys[:p, 1], st, jnp.zeros((p,), jnp.int32), per_episode)[4])
        rec = jax.tree.map(lambda x: jnp.zeros((cap,) + x.shape[1:], x.dtype), rec["episode"])
        cur = jnp.where(jnp.arange(p) < n, jnp.arange(p), cap).astype(jnp.int32)
        pool = _Pool(st, cobs, initial_hidden(pcfg, p), jnp.ones((p,), jnp.float32), cur, jnp.int32(0), rec)
        return (st0, cobs0, ekeys[:, 1]), pool

    @jax.jit
    def advance(pool, params, prepared, ep, n):  # ep (the bank) an argument, never a baked constant
        st0, cobs0, run_keys = prepared

        def body(c, _):
            st, cobs, h, rst, cur, fin, rec = c
            live = cur < n
            keys = jax.vmap(jax.random.fold_in)(run_keys[jnp.minimum(cur, cap - 1)], st.t)
            keys = jax.vmap(jax.random.split)(keys)
            noise = None if greedy else jax.vmap(lambda k: jax.random.gumbel(k, (pcfg.num_actions,), jnp.float32))(keys[:, 0])
            a, _, _, h, _ = agent.act(params, pcfg, cobs, ep.embeddings, h, rst, noise)
            obs, st, _, done, info = step(keys[:, 1], st, a, ep)
            done = done & live
            rec = jax.tree.map(lambda r, e: r.at[jnp.where(done, cur, cap)].set(e, mode="drop"), rec, info["episode"])
            # the next episodes, in slot order (each finished one has handed its slot on)
            new = jnp.minimum(p, n) + fin + jnp.cumsum(done.astype(jnp.int32)) - 1
            take = done & (new < n)
            first = jax.tree.map(lambda x: x[jnp.minimum(new, cap - 1)], (st0, cobs0))
            st, cobs = pick(take, first, (st, agent.compact_obs(obs, feedback_mode)))
            cur = jnp.where(done, jnp.where(take, new, cap), cur).astype(jnp.int32)
            return _Pool(st, cobs, h, take.astype(jnp.float32), cur, fin + jnp.sum(done.astype(jnp.int32)), rec), None

        pool, _ = jax.lax.scan(body, pool, None, length=chunk)
        return pool

    return env, start, advance, p, cap


_COMPILED: set = set()  # the evaluators (their advance) that have run, so compiled, in this process


def evaluate_split(cfg, params, pcfg, ecfg, split: str, teacher_present: bool, episodes: int, gamma: float,
                   feedback: str | None = None, greedy: bool = False, seed: int = 0, chunk: int = 50,
                   progress=None, pool: int = 256) -> dict:
    """Evaluate on one split: ``episodes`` per (kitchen, object), ``pool`` envs at a time; returns
    the metrics and the per-episode records (in episode order: kitchen, object, repetition)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gtajax import metrics as M
    from gtajax.env.core import EnvConfig
    from gtajax.env.splits import SPLITS, check_split, split_categories
    from gtajax.world.objects import category_id

    split = check_split(split)
    same = split == ecfg.split
    kitchens = tuple(ecfg.kitchens) if same else ()
    cats = [category_id(c) for c in ecfg.categories] if same and ecfg.categories else split_categories(split)
    # one config per kitchen set — both_seen's (train) or unseen_scenes' (test), or the run's own
    # list — so that the two splits over it and η (arguments) share one compile
    bank_split = "both_seen" if SPLITS[split][0] == "train" else "unseen_scenes"
    env_cfg = EnvConfig(split=bank_split, feedback=feedback or ecfg.feedback, resolution=ecfg.resolution,
                        scenes=ecfg.scenes, max_steps=ecfg.max_steps, gamma=float(gamma), kitchens=kitchens)
    env, start, advance, p, cap = _evaluator(env_cfg, pcfg, int(episodes), bool(greedy), int(chunk), int(pool))
    nk = len(env.scenes)
    # one entry per episode: kitchen-major, then object, then repetition (padded to cap)
    kid = np.repeat(np.arange(nk), len(cats) * episodes).astype(np.int32)
    cid = np.tile(np.repeat(np.asarray(cats, np.int32), episodes), nk).astype(np.int32)
    n = len(kid)
    eta = jnp.float32(1.0 if teacher_present else 0.0)
    ep = env.default_params()._replace(teacher=eta)
    per_episode = ep._replace(kitchens=jnp.asarray(np.pad(kid, (0, cap - n)))[:, None],
                              categories=jnp.asarray(np.pad(cid, (0, cap - n)))[:, None])
    from contextlib import nullcontext

    from gtajax import progress as progress_lines

    # the first split of an evaluator compiles its start and advance (tens of seconds): say so
    first = advance not in _COMPILED
    compiling = progress_lines.phase("compiling the evaluator", done="compiled") if first else nullcontext()
    # every episode is handed out by step (ceil(n / p) - 1) · max_steps (by then each busy slot has
    # ended at least that many episodes of at most max_steps), and ends max_steps later at most
    limit = -(-(-(-n // p) * env_cfg.max_steps) // chunk)
    if progress is not None:
        progress(0, n)
    with compiling:  # the first calls compile start and advance
        prepared, slots = start(jax.random.PRNGKey(seed), per_episode, jnp.int32(n))
        slots = advance(slots, params, prepared, ep, jnp.int32(n))
        finished = int(slots.finished)
    _COMPILED.add(advance)
    for i in range(limit):
        if i:
            slots = advance(slots, params, prepared, ep, jnp.int32(n))
            finished = int(slots.finished)
        if progress is not None:
            progress(finished, n)
        if finished == n:
            break
    else:
        raise RuntimeError("some evaluation episodes did not end within max_steps")
    rec = jax.tree.map(lambda x: np.asarray(x)[:n], jax.device_get(slots.rec))
    out = M.aggregate(rec, np.ones(n, bool))
    metrics = {k: float(v) for k, v in out.items() if k != "sums"}
    records = {k: v.tolist() for k, v in rec.items()}
    return {"split": split, "teacher_present": teacher_present, "episodes": n, "episodes_per_pair": episodes,
            "pool": min(p, n), "kitchens": [s.name for s in env.scenes], "gamma": float(gamma), "metrics": metrics,
            "sums": {k: float(v) for k, v in out["sums"].items()}, "records": records}


def baseline_gamma(run_dir: str, episodes: int, seed: int, chunk: int, progress=None,
                   pool: int = 256) -> tuple[float, float, str]:
    """γ = 10 % of the Baseline's average decrease in uncertainty over all actions (§IV-A), and
    where it came from: the Baseline's own ``eval.json`` when that evaluated the same episodes
    (both seen, teacher absent, same count and seed, sampled actions), else an evaluation now."""
    cfg, params, pcfg, ecfg, _ = load_run(run_dir)
    if ecfg.feedback != "none":
        raise UserError(f"baseline={run_dir!r} is a {cfg.curriculum!r} run, not a baseline")
    row = _baseline_row(os.path.join(run_dir, "eval.json"), episodes, seed)
    if row is not None:
        avg = row["metrics"]["all_dlambda"]
        return 0.1 * avg, avg, "its eval.json"
    r = evaluate_split(cfg, params, pcfg, ecfg, "both_seen", False, episodes, 2.0, seed=seed, chunk=chunk,
                       progress=progress, pool=pool)
    avg = r["metrics"]["all_dlambda"]
    return 0.1 * avg, avg, "evaluated now"


def _baseline_row(path: str, episodes: int, seed: int) -> dict | None:
    """The both-seen, teacher-absent result of a Baseline's report at ``path`` if it was made
    with these episodes and seed by the trained, sampling policy and this evaluator (``pool``)."""
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError):
        return None
    e = rep.get("eval", {})
    if (e.get("episodes"), e.get("seed"), e.get("greedy"), e.get("random")) != (episodes, seed, False, False):
        return None
    if not made_by_pool(rep):
        return None
    rows = [r for r in rep.get("results", []) if r.get("split") == "both_seen" and not r.get("teacher_present")
            and r.get("metrics", {}).get("all_dlambda") is not None]
    return rows[0] if rows else None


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
    for k in ("episodes", "envs", "chunk"):
        if a[k] <= 0:
            raise UserError(f"{k} must be a positive integer, got {a[k]}")
    if not a["run"] or not os.path.isdir(a["run"]):
        raise UserError(f"run folder {a['run']!r} does not exist")
    out = a["out"] or os.path.join(a["run"], "eval.json")
    if os.path.isdir(out):
        raise UserError(f"out={out!r} is a folder; give a file path such as eval.json")
    from gtajax.cli import check_writable

    check_writable(os.path.dirname(out) or ".", f"out={out!r}")  # before any work
    cfg, params, pcfg, ecfg, meta = load_run(a["run"])
    if a["random"]:
        if a["greedy"]:
            raise UserError("random=true and greedy=true exclude each other")
        import numpy as np

        # zero policy head: equal logits, so sampling is uniform over the run's actions
        params = dict(params, pi={k: np.zeros_like(v) for k, v in params["pi"].items()})
    splits = _splits(a["splits"])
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
        gamma, baseline_avg, how = baseline_gamma(a["baseline"], a["episodes"], a["seed"], a["chunk"], bar("baseline γ"),
                                                  a["envs"])
        gamma_source = (f"10% of the Baseline's average Δλ over all actions ({a['baseline']}, both_seen, teacher "
                        f"absent; {how})")
    results = []
    t0 = time.time()
    for split in splits:
        for tp in teachers:
            label = f"{split} teacher {'present' if tp else 'absent'}"
            results.append(evaluate_split(cfg, params, pcfg, ecfg, split, tp, a["episodes"], gamma, feedback,
                                          a["greedy"], a["seed"], a["chunk"], bar(label), a["envs"]))
    report = {"run": os.path.abspath(a["run"]), "curriculum": cfg.curriculum, "train_seed": cfg.seed,
              "policy": "uniform random" if a["random"] else "trained",
              "trained_steps": meta.get("env_steps"),
              # the settings as given, but with the γ actually used (a baseline's, when one was given)
              "eval": {**a, "splits": ",".join(a["splits"]), "gamma": gamma},
              "feedback": feedback or ecfg.feedback, "gamma": gamma, "gamma_source": gamma_source,
              "baseline_all_dlambda": baseline_avg, "commit": git_commit(), "seconds": time.time() - t0,
              "results": results}
    try:
        write_json(out, report)
    except OSError as e:
        raise UserError(f"cannot write {out!r}: {e.strerror}") from None
    who = "uniform random policy over the actions of" if a["random"] else ""
    print(f"# {who} {cfg.curriculum} ({a['run']}), γ = {gamma:.3g} [{gamma_source}]".replace("#  ", "# "))
    print(format_tables(results))
    print(f"wrote {out}")
    return report


def _splits(given: list[str]) -> tuple[str, ...]:
    """The splits of ``splits=`` (``all``: the four, in the paper's order), each checked."""
    from gtajax.env.splits import check_split

    if not given:
        raise UserError("splits= is empty; give split names (a,b) or all")
    try:
        return ALL_SPLITS if list(given) == ["all"] else tuple(check_split(s) for s in given)
    except ValueError as e:
        raise UserError(str(e)) from None


LINE_EVERY = 10.0  # seconds between progress lines of one split (quiet=true, or not a terminal)


def _progress(quiet: bool):
    """Progress over each split's episodes: a tqdm bar on a terminal, plain lines on stdout (one
    at the start, one every ``LINE_EVERY`` seconds, one at the end) when ``quiet`` or stderr is
    not a terminal (:mod:`gtajax.progress`)."""
    from gtajax import progress

    mode = progress.configure(quiet=quiet)

    def make(label):
        if mode == "off":
            return None
        state = {"t": None, "last": None, "t0": time.perf_counter()}

        def update(finished, n):
            if mode == "bar":
                if state["t"] is None:
                    from tqdm import tqdm

                    state["t"] = tqdm(total=n, desc=label, unit="episode", leave=False)
                state["t"].update(finished - state["t"].n)
                if finished == n:
                    state["t"].close()
                return
            now = time.perf_counter()
            if state["last"] is None or finished == n or now - state["last"] >= LINE_EVERY:
                state["last"] = now
                print(f"{label}: {finished}/{n} episodes ({now - state['t0']:.0f}s)", flush=True)
        return update
    return make


def main(argv=None) -> int:
    return run_cli(__doc__, EvalArgs, argv, _run)


def _run(a: dict) -> int:
    if not a["run"]:
        raise UserError("run=<folder> is required (a folder written by python -m gtajax.train)")
    # the first line, before JAX is imported (stdout: stderr keeps its one-line errors)
    print(f"gtajax.evaluate: {a['run']}: loading JAX and the run", flush=True)
    from gtajax import compile_cache, progress

    mode = progress.mode_setting()
    try:
        compile_cache.enable()
        run(a)
    finally:
        progress.set_mode(mode)
    return 0


if __name__ == "__main__":
    sys.exit(main())
