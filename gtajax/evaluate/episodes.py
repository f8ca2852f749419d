"""A split's episodes, fully vmapped and jitted: a pool of ``pool`` environments works through
them, each finished episode's slot taking the next one, every episode with its own kitchen,
target and PRNG key (so the numbers do not depend on the pool's size).  :func:`evaluate_split`
gives one split's metrics and per-episode records."""

from __future__ import annotations

import functools
from contextlib import nullcontext
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gtajax import metrics as M
from gtajax import progress as progress_lines
from gtajax.env.bank import split_bank
from gtajax.env.core import EnvConfig, EnvParams, ObjectNavEnv
from gtajax.env.splits import SPLITS, check_split, split_categories
from gtajax.learn import agent
from gtajax.learn.policy import initial_hidden
from gtajax.world.objects import NUM_CATEGORIES, category_id


@functools.lru_cache(maxsize=2)
def _bank(split: str, kitchens: tuple, scenes: str, resolution: int):
    """:func:`gtajax.env.bank.split_bank`, built once per evaluation: both seen and unseen objects
    share the training kitchens, unseen scenes and both unseen the test ones (each build renders
    every pose of every kitchen, tens of seconds)."""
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


def _split_env_config(ecfg, split: str, feedback: str | None, gamma: float) -> tuple[EnvConfig, list[int]]:
    """The env config of a split's bank and its target categories: one config per kitchen set —
    both_seen's (train) or unseen_scenes' (test), or the run's own list — so that the two splits
    over it and η (arguments) share one compile."""
    same = split == ecfg.split
    kitchens = tuple(ecfg.kitchens) if same else ()
    cats = [category_id(c) for c in ecfg.categories] if same and ecfg.categories else split_categories(split)
    bank_split = "both_seen" if SPLITS[split][0] == "train" else "unseen_scenes"
    env_cfg = EnvConfig(split=bank_split, feedback=feedback or ecfg.feedback, resolution=ecfg.resolution,
                        scenes=ecfg.scenes, max_steps=ecfg.max_steps, gamma=float(gamma), kitchens=kitchens)
    return env_cfg, cats


def evaluate_split(cfg, params, pcfg, ecfg, split: str, teacher_present: bool, episodes: int, gamma: float,
                   feedback: str | None = None, greedy: bool = False, seed: int = 0, chunk: int = 50,
                   progress=None, pool: int = 256) -> dict:
    """Evaluate on one split: ``episodes`` per (kitchen, object), ``pool`` envs at a time; returns
    the metrics and the per-episode records (in episode order: kitchen, object, repetition)."""
    split = check_split(split)
    env_cfg, cats = _split_env_config(ecfg, split, feedback, gamma)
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
